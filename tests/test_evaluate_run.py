"""End-to-end evaluation runs: NAVSIM's own scores on the real-format sample, resumability,
invalid agent outputs, per-category tables, the CLI."""

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from navsafe.cli import build_app
from navsafe.evaluate.results import JOURNAL
from navsafe.evaluate.run import EvalConfig, evaluate
from tests.conftest import REALFORMAT

runner = CliRunner()
EXPECTED = json.loads((REALFORMAT / "expected" / "real_reader_outputs.json").read_text()) if REALFORMAT.is_dir() else {}
COLS = ("no_at_fault_collisions", "drivable_area_compliance", "ego_progress", "time_to_collision_within_bound",
        "comfort", "driving_direction_compliance")


@pytest.fixture(scope="module")
def sample(tmp_path_factory) -> Path:
    if not EXPECTED:
        pytest.skip("shared realformat-sample missing")
    dst = tmp_path_factory.mktemp("rf") / "realformat"
    shutil.copytree(REALFORMAT, dst)
    return dst


@pytest.mark.parametrize(("agent", "key"), [("human", "pdm_score_human"), ("constant_velocity", "pdm_score_constant_velocity")])
def test_eval_cli_matches_navsim_on_realformat_sample(sample: Path, tmp_path: Path, agent: str, key: str):
    out = tmp_path / "runs" / agent
    result = runner.invoke(build_app(), ["eval", "--agent", agent, "--data-root", str(sample), "--filter",
                                         str(sample / "scene_filter" / "realformat_sample.yaml"), "--out", str(out),
                                         "--backend", "sequential"])
    assert result.exit_code == 0, result.output
    df = pd.read_parquet(out / "results.parquet").set_index("token")
    assert list(df.index) == EXPECTED["filter"]["selected_tokens"]
    for token, row in df.iterrows():
        want = EXPECTED["metric_cache"][token][key]
        assert row["valid"]
        assert row["pdms"] == pytest.approx(want["score"], abs=1e-3), token
        for col in COLS:
            assert row[col] == pytest.approx(want[col], abs=1e-3), (token, col)
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["n_scenes"] == 5 and manifest["n_failed"] == 0 and not manifest["synthetic"]
    assert manifest["config_hash"] and manifest["navsafe_version"]


def test_pdm_closed_agent_runs_end_to_end(sample: Path, tmp_path: Path):
    import numpy as np

    from navsafe.agents import load_agent
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter
    from navsafe.geometry import global_to_ego
    from navsafe.pdms.cache_store import MetricCacheStore

    cfg = EvalConfig(agent="pdm_closed", data_root=str(sample),
                     scene_filter=str(sample / "scene_filter" / "realformat_sample.yaml"))
    res = evaluate(cfg, tmp_path / "runs" / "pdm", backend="sequential")
    assert res.results["valid"].all() and len(res.results) == 5
    assert res.results["pdms"].between(0.0, 1.0).all()
    # the agent's 8 poses are the cached PDM-Closed plan at 0.5 s steps, in the ego frame
    loader = SceneLoader(sample, "test", read_scene_filter(sample / "scene_filter" / "realformat_sample.yaml"))
    store = MetricCacheStore(tmp_path / "runs" / "metric_cache")
    agent = load_agent("pdm_closed")
    for token in loader.tokens()[:2]:
        scene = loader.load(token)
        poses = agent.compute_trajectory(loader.agent_input(token), scene).poses
        cache = store.load(token)
        want = global_to_ego(cache.trajectory_poses[5::5][:8], scene.current_frame.ego_status.ego_pose)
        assert np.allclose(poses, want, atol=1e-4)


def test_resumed_run_loses_nothing_and_ends_equal(sample: Path, tmp_path: Path):
    cfg = EvalConfig(agent="constant_velocity", data_root=str(sample),
                     scene_filter=str(sample / "scene_filter" / "realformat_sample.yaml"))
    full = evaluate(cfg, tmp_path / "full", backend="sequential").results
    # a "killed" run: the journal holds two finished tokens and a line cut mid-write
    part = tmp_path / "part"
    evaluate(cfg, part, backend="sequential")
    lines = (part / JOURNAL).read_text().splitlines()
    (part / JOURNAL).write_text("\n".join(lines[:2]) + "\n" + lines[2][: len(lines[2]) // 2])
    (part / "results.parquet").unlink()
    resumed = evaluate(cfg, part, backend="sequential")
    assert resumed.manifest["n_resumed"] == 2
    pd.testing.assert_frame_equal(resumed.results, full)
    # a finished run read back starts no agent (reproduce reads back dozens of finished runs)
    import navsafe.evaluate.run as run_module

    def no_agent(config):
        raise AssertionError("a finished run started its agent")

    original = run_module.start_agent
    run_module.start_agent = no_agent
    try:
        again = evaluate(cfg, part, backend="sequential")
    finally:
        run_module.start_agent = original
    assert again.manifest["n_resumed"] == len(full)
    pd.testing.assert_frame_equal(again.results, full)
    # every valid token's trajectory is kept, the same after the resume: the human's own poses here
    from navsafe.data.loader import SceneLoader
    from navsafe.evaluate.results import read_trajectories

    kept = read_trajectories(part)
    assert set(kept) == set(full.loc[full["valid"], "token"])
    loader = SceneLoader(sample, "test")
    human = evaluate(EvalConfig(agent="human", data_root=str(sample),
                                scene_filter=str(sample / "scene_filter" / "realformat_sample.yaml")),
                     tmp_path / "human", backend="sequential")
    for token, poses in read_trajectories(human.run_dir).items():
        np.testing.assert_allclose(poses, loader.human_trajectory(token).poses, atol=1e-12)
    assert poses.shape == (8, 3)
    # another configuration refuses to resume into the same folder
    other = EvalConfig(agent="human", data_root=str(sample),
                       scene_filter=str(sample / "scene_filter" / "realformat_sample.yaml"))
    with pytest.raises(ValueError, match="another configuration"):
        evaluate(other, part, backend="sequential")


def test_bad_agent_outputs_become_invalid_rows(sample: Path, tmp_path: Path):
    cfg = EvalConfig(agent="tests.fixtures.bad_agents:RotatingBadAgent", data_root=str(sample),
                     scene_filter=str(sample / "scene_filter" / "realformat_sample.yaml"))
    res = evaluate(cfg, tmp_path / "bad", backend="sequential", categories={})
    df = res.results
    assert len(df) == 5
    bad = df[~df["valid"]]
    assert len(bad) >= 1 and bad["error"].notna().all() and bad["pdms"].isna().all()
    reasons = " ".join(bad["error"])
    assert any(k in reasons for k in ("None", "NaN", "shape", "dtype", "raised"))
    assert res.manifest["n_failed"] == len(bad)
    # the category table scores invalid tokens 0 and counts them
    assert res.category_table.loc["overall", "n_invalid"] == len(bad)
    assert res.category_table.loc["overall", "pdms"] == pytest.approx(df["pdms"].fillna(0).mean())


def test_eval_on_the_embedded_world_gives_a_category_table(tmp_path: Path):
    from navsafe.world.generate import generate_world

    root = tmp_path / "world"
    generate_world(root, "tiny", seed=1)
    result = runner.invoke(build_app(), ["eval", "--agent", "constant_velocity", "--data-root", str(root),
                                         "--out", str(tmp_path / "runs" / "cv"), "--workers", "2"])
    assert result.exit_code == 0, result.output
    assert "SYNTHETIC DATA" in result.output
    assert (tmp_path / "runs" / "cv" / "categories.md").read_text().count("|") > 10
    manifest = json.loads((tmp_path / "runs" / "cv" / "manifest.json").read_text())
    assert manifest["synthetic"] and manifest["n_scenes"] > 0


def test_unknown_agent_fails_fast_with_suggestion(sample: Path, tmp_path: Path):
    result = runner.invoke(build_app(), ["eval", "--agent", "humen", "--data-root", str(sample), "--out", str(tmp_path / "x")])
    assert result.exit_code == 1 and "did you mean human" in result.output


def test_missing_maps_fail_fast_with_what_to_set(tmp_path: Path, monkeypatch):
    if not EXPECTED:
        pytest.skip("shared realformat-sample missing")
    monkeypatch.delenv("NUPLAN_MAPS_ROOT", raising=False)
    root = tmp_path / "nomaps"
    shutil.copytree(REALFORMAT, root, ignore=shutil.ignore_patterns("maps"))
    with pytest.raises(ValueError, match="NUPLAN_MAPS_ROOT"):
        evaluate(EvalConfig(agent="human", data_root=str(root)), tmp_path / "run", backend="sequential")


def test_one_worker_digests_each_tokens_inputs_once(sample: Path, tmp_path: Path, monkeypatch):
    """The up-front pass (which caches are missing or stale) and the scoring share one input
    digest per token in the run's own process: reading every log and map twice cost ~10 % of a
    token's evaluation."""
    from navsafe.evaluate.run import EvalConfig, evaluate
    from navsafe.pdms.cache_store import MetricCacheStore

    calls: list[str] = []
    original = MetricCacheStore.inputs_of

    def counted(self, loader, token):
        calls.append(token)
        return original(self, loader, token)

    monkeypatch.setattr(MetricCacheStore, "inputs_of", counted)
    cfg = EvalConfig(agent="human", data_root=str(sample),
                     scene_filter=str(sample / "scene_filter" / "realformat_sample.yaml"))
    evaluate(cfg, tmp_path / "first", workers=1)  # builds the metric caches (which digests them too)
    calls.clear()
    evaluate(cfg, tmp_path / "run", workers=1)  # the path of every later run: caches present
    tokens = pd.read_parquet(tmp_path / "run" / "results.parquet")["token"].tolist()
    assert len(tokens) > 0
    assert sorted(calls) == sorted(tokens)  # once each


def test_eval_score_epdms_adds_navsim_v2_columns_and_keeps_pdms(sample: Path, tmp_path: Path):
    import math

    from navsafe.pdms.epdms import SUBSCORES as V2
    from navsafe.pdms.epdms import final_score

    filt = str(sample / "scene_filter" / "realformat_sample.yaml")
    args = ["eval", "--agent", "constant_velocity", "--data-root", str(sample), "--filter", filt,
            "--backend", "sequential"]
    plain = runner.invoke(build_app(), [*args, "--out", str(tmp_path / "pdms")])
    both = runner.invoke(build_app(), [*args, "--out", str(tmp_path / "epdms"), "--score", "epdms"])
    assert plain.exit_code == 0 and both.exit_code == 0, both.output
    assert "EPDMS" in both.output and "EPDMS" not in plain.output
    a = pd.read_parquet(tmp_path / "pdms" / "results.parquet").set_index("token")
    b = pd.read_parquet(tmp_path / "epdms" / "results.parquet").set_index("token")
    assert not any(c.startswith("epdms") for c in a.columns)
    pd.testing.assert_frame_equal(a, b[a.columns])  # PDMS is what it was
    for token, row in b.iterrows():
        first = {name: row[f"epdms_{name}"] for name in V2}
        first["multiplicative_metrics_prod"] = row["epdms_multiplicative_metrics_prod"]
        ec = row["epdms_two_frame_extended_comfort"]
        assert row["epdms"] == pytest.approx(final_score(first, ec)), token
        assert math.isnan(ec) or ec in (0.0, 1.0)
        assert 0.0 <= row["epdms"] <= 1.0
    manifest = json.loads((tmp_path / "epdms" / "manifest.json").read_text())
    assert manifest["score"] == "epdms" and manifest["config"]["score"] == "epdms"
    assert "score" not in json.loads((tmp_path / "pdms" / "manifest.json").read_text())["config"]
    assert (tmp_path / "epdms" / "categories_epdms.md").read_text().count("EPDMS") >= 1
    bad = runner.invoke(build_app(), [*args, "--out", str(tmp_path / "bad"), "--score", "pdms2"])
    assert bad.exit_code != 0 and "--score must be one of pdms, epdms" in bad.output
