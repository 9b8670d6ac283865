"""NAVSIM v2's Extended PDM Score: navsafe against NAVSIM v2's own numbers (tests/fixtures/epdms_parity,
SOURCE in its README), and properties of the parts."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from navsafe.pdms.epdms import (
    DEFAULT_EPDMS,
    SUBSCORES,
    EPDMSContext,
    adjacent_previous,
    final_score,
    history_states,
    score_epdms_first_stage,
    two_frame_extended_comfort,
)
from navsafe.pdms.metric_cache import MetricCache

FIXTURE = Path(__file__).parent / "fixtures" / "epdms_parity"


@pytest.fixture(scope="module")
def parity():
    ref = json.loads((FIXTURE / "navsim_v2_scores.json").read_text())
    agents = json.loads((FIXTURE / "agents.json").read_text())
    caches = {t: MetricCache.load(FIXTURE / "cache" / f"{t}.nsmc") for t in ref["tokens"]}
    return ref, agents, caches


def _score_agent(poses_by_token, caches):
    rows, states = {}, {}
    for token, cache in caches.items():
        table, st = score_epdms_first_stage(np.asarray(poses_by_token[token])[None], EPDMSContext.from_cache(cache))
        rows[token], states[token] = table.iloc[0].to_dict(), st[0]
    prev = adjacent_previous(list(caches), [c.log_name for c in caches.values()],
                             [c.timestamp_us for c in caches.values()])
    ec = {t: two_frame_extended_comfort(states[t], states[p], gap) for t, (p, gap) in prev.items()}
    return rows, prev, ec


def test_every_subscore_and_epdms_equal_navsim_v2(parity):
    ref, agents, caches = parity
    assert len(ref["tokens"]) >= 8 and len(agents) >= 10
    n_rows = 0
    for name, poses in agents.items():
        rows, prev, ec = _score_agent(poses, caches)
        assert {t: p for t, (p, _) in prev.items()} == ref["agents"][name]["previous"], name
        for token in ref["tokens"]:
            theirs = ref["agents"][name]["rows"][token]
            for sub in SUBSCORES:
                assert rows[token][sub] == pytest.approx(theirs[sub], abs=1e-6), (name, token, sub)
            ours_ec = ec.get(token, math.nan)
            assert (theirs["two_frame_extended_comfort"] is None) == math.isnan(ours_ec), (name, token)
            if not math.isnan(ours_ec):
                assert ours_ec == theirs["two_frame_extended_comfort"], (name, token)
            assert final_score(rows[token], ours_ec) == pytest.approx(theirs["score"], abs=1e-6), (name, token)
            n_rows += 1
    assert n_rows == len(agents) * len(ref["tokens"])


def test_the_cases_exercise_every_subscore(parity):
    """Each subscore fails somewhere in the reference cases, so agreement is not agreement on 1.0."""
    ref, _, _ = parity
    failing = {sub: 0 for sub in (*SUBSCORES, "two_frame_extended_comfort")}
    for agent in ref["agents"].values():
        for row in agent["rows"].values():
            for sub in failing:
                if row[sub] is not None and row[sub] < 1:
                    failing[sub] += 1
    assert all(n > 0 for n in failing.values()), failing


def test_ec_weight_drops_without_a_previous_frame():
    row = {"ego_progress": 0.5, "time_to_collision_within_bound": 1.0, "lane_keeping": 1.0, "history_comfort": 0.0,
           "multiplicative_metrics_prod": 1.0}
    assert final_score(row, math.nan) == pytest.approx((5 * 0.5 + 5 + 2) / 14)
    assert final_score(row, 1.0) == pytest.approx((5 * 0.5 + 5 + 2 + 2) / 16)
    assert final_score({**row, "multiplicative_metrics_prod": 0.5}, 0.0) == pytest.approx(0.5 * 9.5 / 16)


def test_adjacency_is_per_log_and_within_055_s():
    prev = adjacent_previous(["a", "b", "c", "d", "e"], ["L", "L", "L", "M", "L"],
                             [0, 500_000, 1_600_000, 500_000, 2_100_000])
    assert prev == {"b": ("a", 0.5), "e": ("c", 0.5)}


def test_ec_of_a_rollout_against_itself_shifted_is_one(parity):
    _, agents, caches = parity
    token = next(iter(caches))
    _, st = score_epdms_first_stage(np.asarray(agents["human"][token])[None], EPDMSContext.from_cache(caches[token]))
    assert two_frame_extended_comfort(st[0], st[0], 0.1) in (0.0, 1.0)
    # the same states: the overlap compares a rollout with itself shifted by 5 steps; a steady rollout passes
    steady = np.zeros((41, st.shape[-1]))
    steady[:, 0] = np.arange(41) * 1.0
    steady[:, 3] = 10.0
    assert two_frame_extended_comfort(steady, steady, 0.5) == 1.0
    jerky = steady.copy()
    jerky[::2, 5] = 3.0  # acceleration flips every step in one of the two frames only
    assert two_frame_extended_comfort(jerky, steady, 0.5) == 0.0
    with pytest.raises(Exception, match="0.55"):
        two_frame_extended_comfort(steady, steady, 0.6)


def test_history_is_14_states_ending_02_s_before_now(parity):
    _, _, caches = parity
    cache = next(iter(caches.values()))
    hist = history_states(cache.epdms, cache.timestamp_us)
    assert hist.shape[0] == 14
    past = cache.epdms.past_states
    np.testing.assert_allclose(hist[0, :2], past[0, :2])  # t - 1.5 s is a knot
    np.testing.assert_allclose(hist[10, :2], past[2, :2])  # t - 0.5 s is a knot
    assert cache.epdms.past_times_us[-1] == cache.timestamp_us


def test_human_penalty_filter_exempts_exactly_what_the_human_scores_0_on(parity, monkeypatch):
    """pdm_score.py: a subscore the human scores 0 on is set to 1 for the agent (0.5 is not exempt), and the
    multiplier is recomputed; the logged humans here fail none, so the human's result is stood in for."""
    import navsafe.pdms.epdms as epdms_mod

    _, agents, caches = parity
    token = "454ba6d0f44ac59c"  # vocab rows are off-road (DAC 0) and against traffic (DDC 0.5) here
    ctx = EPDMSContext.from_cache(caches[token])
    poses = np.asarray([agents[f"vocab_{r}"][token] for r in (11, 777, 2048, 4095)])
    plain = score_epdms_first_stage(poses, ctx)[0]
    assert (plain["drivable_area_compliance"] == 0).any() and (plain["driving_direction_compliance"] < 1).any()
    human = dict.fromkeys(SUBSCORES, 1.0)
    human.update(drivable_area_compliance=0.0, driving_direction_compliance=0.5)
    monkeypatch.setattr(epdms_mod, "human_metrics", lambda ctx, epdms=DEFAULT_EPDMS: human)
    filtered = score_epdms_first_stage(poses, ctx)[0]
    assert (filtered["drivable_area_compliance"] == 1.0).all()
    np.testing.assert_array_equal(filtered["driving_direction_compliance"], plain["driving_direction_compliance"])
    expected = (filtered[["no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                          "traffic_light_compliance"]].prod(axis=1))
    np.testing.assert_allclose(filtered["multiplicative_metrics_prod"], expected)
    from dataclasses import replace

    off = score_epdms_first_stage(poses, ctx, epdms=replace(DEFAULT_EPDMS, human_penalty_filter=False))[0]
    np.testing.assert_array_equal(off["drivable_area_compliance"], plain["drivable_area_compliance"])


def test_stored_human_subscores_are_the_computed_ones(parity):
    """The cache stores the human's filter subscores (they depend on the token only); scoring reads them and
    gives what computing them gives."""
    import dataclasses

    from navsafe.pdms.epdms import compute_human_metrics, human_metrics

    _, agents, caches = parity
    for token, cache in caches.items():
        assert cache.epdms.human_subscores is not None and cache.epdms.human_config_hash == DEFAULT_EPDMS.human_metrics_hash()
        ctx = EPDMSContext.from_cache(cache)
        bare = EPDMSContext(ctx.base, ctx.observation, dataclasses.replace(ctx.inputs, human_subscores=None))
        assert human_metrics(ctx) == compute_human_metrics(bare)
        poses = np.asarray(agents["vocab_2048"][token])[None]
        assert score_epdms_first_stage(poses, ctx)[0].equals(score_epdms_first_stage(poses, bare)[0])


def test_before_the_issue_151_fix_the_exemption_did_not_reach_the_score(parity, monkeypatch):
    """NAVSIM v2.0 .. v2.2 set an exempted subscore to 1 but kept the unfiltered multiplier and weighted
    metrics; main recomputes them (359c7f7). Both are reproduced."""
    from dataclasses import replace

    import navsafe.pdms.epdms as epdms_mod
    from navsafe.pdms.epdms import first_stage_rows

    _, agents, caches = parity
    token = "454ba6d0f44ac59c"
    ctx = EPDMSContext.from_cache(caches[token])
    off = replace(DEFAULT_EPDMS, human_penalty_filter=False)
    def only_offroad(r):
        row = first_stage_rows(np.asarray([agents[f"vocab_{r}"][token]]), ctx, epdms=off)[0][0]
        others = ("no_at_fault_collisions", "driving_direction_compliance", "traffic_light_compliance")
        return row["drivable_area_compliance"] == 0 and all(row[k] > 0 for k in others)

    offroad = [r for r in (11, 777, 2048, 4095, 5000, 6001, 7777, 8190) if only_offroad(r)]
    assert offroad, "the cases have a trajectory failing DAC alone"
    poses = np.asarray([agents[f"vocab_{offroad[0]}"][token]])
    human = dict.fromkeys(SUBSCORES, 1.0)
    human["drivable_area_compliance"] = 0.0
    monkeypatch.setattr(epdms_mod, "human_metrics", lambda ctx, epdms=DEFAULT_EPDMS: human)
    plain = first_stage_rows(poses, ctx, epdms=off)[0][0]
    now = first_stage_rows(poses, ctx)[0][0]
    before = first_stage_rows(poses, ctx, epdms=replace(DEFAULT_EPDMS, human_filter_reaches_score=False))[0][0]
    assert plain["drivable_area_compliance"] == 0.0 and plain["epdms_without_ec"] == 0.0
    assert now["drivable_area_compliance"] == before["drivable_area_compliance"] == 1.0
    assert now["epdms_without_ec"] > 0.0  # main: the exemption lifts the score
    assert before["epdms_without_ec"] == plain["epdms_without_ec"] == 0.0  # v2.2: it did not
    assert final_score(before, 1.0) == 0.0
