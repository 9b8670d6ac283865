"""NAVSIM v2's two-stage pseudo-simulation: navsafe's aggregate against NAVSIM v2's own on second-stage scenes
the embedded world rendered (tests/fixtures/epdms_two_stage, SOURCE in its README), and the kernel weights."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from navsafe.data.two_stage import TwoStage, is_synthetic_token
from navsafe.evaluate.run import epdms_row
from navsafe.evaluate.two_stage import SCORE_COLUMNS, aggregate_two_stage, gaussian_weights
from navsafe.pdms.metric_cache import MetricCache

FIXTURE = Path(__file__).parent / "fixtures" / "epdms_two_stage"


@pytest.fixture(scope="module")
def cases():
    doc = json.loads((FIXTURE / "cases.json").read_text())
    ref = json.loads((FIXTURE / "navsim_v2_two_stage.json").read_text())
    two = TwoStage(tuple((now, prev, tuple(tuple(p) for p in pairs)) for now, prev, pairs in doc["mapping"]), ())
    caches = {p.stem: MetricCache.load(p) for p in (FIXTURE / "cache").glob("*.nsmc")}
    return two, doc["agents"], ref, caches


def _rows(poses_by_token, caches):
    rows = {}
    for t, cache in caches.items():
        poses = np.asarray(poses_by_token[t])
        rows[t] = {"token": t, "valid": True, "poses": poses, **epdms_row(poses, cache)}
    return rows


def test_two_stage_aggregate_equals_navsim_v2(cases):
    two, agents, ref, caches = cases
    assert len(two.mapping) == 2 and len(two.second_stage_tokens) == 12
    assert all(is_synthetic_token(t) for t in two.second_stage_tokens)
    assert not any(is_synthetic_token(t) for t in two.first_stage_tokens)
    for name, poses in agents.items():
        tokens, _, summary = aggregate_two_stage(two, _rows(poses, caches), caches)
        theirs = ref["agents"][name]
        for stage in ("combined", "stage_one", "stage_two"):
            for col in SCORE_COLUMNS:
                assert summary[stage][col] == pytest.approx(theirs[stage][col], abs=1e-6), (name, stage, col)
        by_token = tokens.set_index("token")
        for t, row in theirs["rows"].items():
            assert by_token.loc[t, "weight"] == pytest.approx(row["weight"], abs=1e-9), (name, t)
            assert by_token.loc[t, "two_frame_extended_comfort"] == row["two_frame_extended_comfort"], (name, t)
            assert by_token.loc[t, "score"] == pytest.approx(row["score"], abs=1e-6), (name, t)


def test_the_cases_weigh_second_stages_unevenly_and_score_below_one(cases):
    """The reference is not trivially uniform: some agent puts most weight on one synthetic scene, and the
    second stage changes the score."""
    _, _, ref, _ = cases
    weights = [r["weight"] for a in ref["agents"].values() for t, r in a["rows"].items() if is_synthetic_token(t)]
    assert max(weights) > 0.9 and min(weights) < 0.1
    assert any(abs(a["combined"]["score"] - a["stage_one"]["score"]) > 0.01 for a in ref["agents"].values())


def test_gaussian_weights():
    starts = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 3.0]])
    w = gaussian_weights(np.array([0.0, 0.0]), starts)
    assert w.sum() == pytest.approx(1.0) and w[0] > w[1] > w[2]
    assert w[1] / w[0] == pytest.approx(np.exp(-1.0 / 0.2))
    np.testing.assert_allclose(gaussian_weights(np.array([100.0, 100.0]), starts), 1 / 3)  # all ~0: uniform
    np.testing.assert_allclose(gaussian_weights(None, starts), 1 / 3)


def test_a_broken_or_huge_mapping_is_refused_naming_the_file_and_entry(tmp_path):
    from navsafe.data import two_stage as ts
    from navsafe.errors import NavsafeError

    bad = tmp_path / "m.yaml"
    for text, needle in (("reactive_all_mapping: []\n", "non-empty list"),
                         ("reactive_all_mapping:\n- [a, b]\n", r"reactive_all_mapping\[0\]"),
                         ("reactive_all_mapping:\n- [a, b, [[x, [y]]]]\n", r"reactive_all_mapping\[0\]"),
                         ("reactive_all_mapping: [[a, b, [[x, y]]]\n", "not a readable"),
                         ("- just\n- a list\n", "non-empty list")):
        bad.write_text(text)
        with pytest.raises(NavsafeError, match=needle):
            ts.read_two_stage(bad)
    big = tmp_path / "big.yaml"
    big.write_bytes(b"#" * (ts.MAX_MAPPING_BYTES + 1))
    with pytest.raises(NavsafeError, match="more than a mapping may have"):
        ts.read_two_stage(big)
