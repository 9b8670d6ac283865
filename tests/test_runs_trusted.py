"""Regressions for the faults that used to give silent wrong results (one test each): mixed worlds,
stale caches, broken maps, crashed workers, sloppy scene filters, non-finite logs, markup in
errors, cut journal lines, horizons that do not match NAVSIM's."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from navsafe.cli import build_app
from navsafe.data.loader import SceneLoader
from navsafe.data.logs import LogFormatError, read_log, write_log
from navsafe.data.scene_filter import SceneFilter, SceneFilterError, read_scene_filter, write_scene_filter
from navsafe.evaluate.results import Journal
from navsafe.evaluate.run import EvalConfig, EvalInputError, evaluate
from navsafe.world.generate import Preset, generate_world

runner = CliRunner()
WORLD = Preset("trusted", test_logs_per_category=0, test_ordinary_logs=2, train_logs_per_category=0,
               train_ordinary_logs=0, camera_px=(64, 36), max_clip_s=12.0)


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("trusted") / "world"
    generate_world(root, WORLD, seed=3, workers=1, split_filter=False)
    return root


@pytest.fixture
def world_copy(world: Path, tmp_path: Path) -> Path:
    dst = tmp_path / "world"
    shutil.copytree(world, dst)
    return dst


# 1. generating into a folder that holds a world
def test_generate_refuses_a_folder_that_is_not_empty_unless_overwrite(world_copy: Path):
    before = sorted(p.name for p in (world_copy / "navsim_logs" / "test").iterdir())
    result = runner.invoke(build_app(), ["world", "generate", "--preset", "tiny", "--out", str(world_copy)])
    assert result.exit_code == 1 and "not empty" in result.output and "--overwrite" in result.output
    assert sorted(p.name for p in (world_copy / "navsim_logs" / "test").iterdir()) == before  # untouched
    generate_world(world_copy, WORLD, seed=4, workers=1, split_filter=False, overwrite=True)
    marker = json.loads((world_copy / "SYNTHETIC.json").read_text())
    assert marker["seed"] == 4 and not (world_copy / "metric_cache").exists()  # cleared, not mixed


def test_bad_option_values_name_the_option(tmp_path: Path):
    for args, option in ((["--workers", "0"], "--workers"), (["--seed", "-1"], "--seed")):
        result = runner.invoke(build_app(), ["world", "generate", "--out", str(tmp_path / "w"), *args])
        assert result.exit_code == 2 and option in result.output


# 2. a cache built from other data is never used
def test_cache_of_changed_log_is_rebuilt_not_reused(world_copy: Path, tmp_path: Path):
    config = EvalConfig(agent="constant_velocity", data_root=str(world_copy), cache_dir=str(tmp_path / "cache"))
    first = evaluate(config, tmp_path / "run1").results.set_index("token")
    log = sorted((world_copy / "navsim_logs" / "test").glob("*.pkl"))[0]
    frames = read_log(log)
    for f in frames:  # every box of the log moves 1.5 m to the left of where it was
        if len(f["anns"]["gt_boxes"]):
            f["anns"]["gt_boxes"][:, 1] += 1.5
    write_log(log, frames)
    second = evaluate(config, tmp_path / "run2")
    assert second.manifest["timing_s"]["metric_cache"] > 0.0
    changed = second.results.set_index("token")
    tokens = [t for t in changed.index if changed.loc[t, "log_name"] == log.stem]
    fresh = evaluate(EvalConfig(agent="constant_velocity", data_root=str(world_copy),
                                cache_dir=str(tmp_path / "fresh")), tmp_path / "run3").results.set_index("token")
    assert changed.loc[tokens, "pdms"].equals(fresh.loc[tokens, "pdms"])  # as if the cache had never existed
    assert set(first.index) == set(changed.index)


# 3. a broken map is not a result
def test_broken_map_fails_the_run_and_a_fixed_map_is_then_scored(world_copy: Path, tmp_path: Path):
    gpkg = next((world_copy / "maps").rglob("map.gpkg"))
    good = gpkg.read_bytes()
    gpkg.write_bytes(b"this is not a geopackage")
    out = tmp_path / "run"
    result = runner.invoke(build_app(), ["eval", "--agent", "constant_velocity", "--data-root", str(world_copy),
                                         "--out", str(out)])
    assert result.exit_code == 1
    assert "metric caches could not be built" in result.output and "Traceback" not in result.output
    journal = out / "journal.jsonl"
    assert not journal.exists() or journal.read_text() == ""  # nothing journaled as a score
    gpkg.write_bytes(good)
    result = runner.invoke(build_app(), ["eval", "--agent", "constant_velocity", "--data-root", str(world_copy),
                                         "--out", str(out)])
    assert result.exit_code == 0, result.output
    import pandas as pd

    df = pd.read_parquet(out / "results.parquet")
    assert df["valid"].all() and df["pdms"].gt(0).any()


# 4. workers that die, agents that cannot start
def test_a_worker_that_dies_is_retried_then_recorded_and_the_run_finishes(world: Path, tmp_path: Path):
    config = EvalConfig(agent="tests.fixtures.bad_agents:ExitingAgent", data_root=str(world),
                        cache_dir=str(tmp_path / "cache"))
    res = evaluate(config, tmp_path / "run", workers=2, backend="process")
    df = res.results
    crashed = df[~df["valid"]]
    assert len(crashed) >= 1 and (crashed["error"] == "worker crashed: exit code 3").all()
    assert df["valid"].sum() >= 1  # the others were scored


def test_an_agent_whose_initialize_raises_is_one_line_exit_1(world: Path, tmp_path: Path):
    result = runner.invoke(build_app(), ["eval", "--agent", "tests.fixtures.bad_agents:FailingInitAgent",
                                         "--data-root", str(world), "--out", str(tmp_path / "run")])
    assert result.exit_code == 1
    assert "initialize() raised RuntimeError: no weights here" in result.output and "Traceback" not in result.output
    with pytest.raises(EvalInputError):
        evaluate(EvalConfig(agent="tests.fixtures.bad_agents:FailingInitAgent", data_root=str(world)), tmp_path / "r2")


# 5. scene filters
def test_scene_filter_unknown_key_and_non_boolean(tmp_path: Path):
    path = tmp_path / "f.yaml"
    path.write_text("num_history_frame: 4\n")
    with pytest.raises(SceneFilterError, match="num_history_frame.*did you mean 'num_history_frames'"):
        read_scene_filter(path)
    path.write_text('has_route: "no"\n')
    with pytest.raises(SceneFilterError, match="has_route: expected true or false"):
        read_scene_filter(path)


def test_listed_tokens_that_are_absent_warn_and_zero_tokens_is_an_error(world: Path, tmp_path: Path):
    path = write_scene_filter(tmp_path / "other.yaml", SceneFilter(frame_interval=1, tokens=("0123456789abcdef",)))
    loader = SceneLoader(world, "test", read_scene_filter(path))
    assert len(loader) == 0
    assert loader.filter_warnings() and "1 of the 1 tokens" in loader.filter_warnings()[0]
    result = runner.invoke(build_app(), ["eval", "--agent", "human", "--data-root", str(world), "--filter", str(path),
                                         "--out", str(tmp_path / "run")])
    assert result.exit_code == 1
    assert "selects 0 tokens" in result.output and "warning: 1 of the 1 tokens" in result.output


# 6. non-finite values
def test_loader_rejects_non_finite_values_naming_file_frame_token_field(world_copy: Path):
    log = sorted((world_copy / "navsim_logs" / "test").glob("*.pkl"))[0]
    frames = read_log(log)
    frames[2]["ego2global_translation"] = np.array([np.nan, 1.0, 0.0])
    with pytest.raises(LogFormatError) as err:
        write_log(log, frames)
    msg = str(err.value)
    assert str(log) in msg and "frame 2" in msg and frames[2]["token"] in msg and "ego2global_translation" in msg
    frames[2]["ego2global_translation"] = np.array([1.0, 1.0, 0.0])
    frames[3]["anns"]["gt_boxes"] = np.full((1, 7), np.inf)
    with pytest.raises(LogFormatError, match="anns.gt_boxes"):
        write_log(log, frames)


# 7. plain-text errors
def test_errors_are_plain_one_line_text_even_with_markup_in_paths(tmp_path: Path):
    weird = tmp_path / "a[/x]b" / "[bold]world"
    result = runner.invoke(build_app(), ["world", "stats", str(weird)])
    assert result.exit_code == 1
    assert "[/x]" in result.output and "[bold]world" in result.output
    assert len([ln for ln in result.output.splitlines() if ln.strip()]) == 1
    gpkg_root = tmp_path / "maps"
    (gpkg_root / "us-ma-boston" / "9.1").mkdir(parents=True)
    from navsafe.data.map_api import MapFormatError, load_map
    from navsafe.data.map_gpkg import write_map_versions

    write_map_versions(gpkg_root, {"us-ma-boston": "9.1"})
    (gpkg_root / "us-ma-boston" / "9.1" / "map.gpkg").write_bytes(b"garbage")
    with pytest.raises(MapFormatError, match="not a readable GeoPackage"):
        load_map(gpkg_root, "us-ma-boston")


# 8. small ones
def test_a_journal_line_cut_by_a_kill_does_not_swallow_the_next_row(tmp_path: Path):
    journal = Journal(tmp_path / "journal.jsonl", "abc")
    journal.append({"token": "t1", "pdms": 1.0})
    with journal.path.open("a") as fh:
        fh.write('{"config_hash": "abc", "row": {"tok')  # killed mid-write
    again = Journal(tmp_path / "journal.jsonl", "abc")
    again.append({"token": "t2", "pdms": 0.5})
    assert set(again.load()) == {"t1", "t2"}


def test_category_tables_include_ddc():
    import pandas as pd

    from navsafe.evaluate.categories import category_table, to_markdown

    df = pd.DataFrame({"token": ["a", "b"], "valid": [True, True], "no_at_fault_collisions": [1.0, 1.0],
                       "drivable_area_compliance": [1.0, 1.0], "driving_direction_compliance": [0.5, 1.0],
                       "ego_progress": [1.0, 1.0], "time_to_collision_within_bound": [1.0, 1.0],
                       "comfort": [1.0, 1.0], "pdms": [1.0, 1.0]})
    table = category_table(df, {"a": "X", "b": "Y"})
    assert table.loc["overall", "driving_direction_compliance"] == 0.75
    assert "| DDC |" in to_markdown(table)


def test_score_trajectories_refuses_a_sampling_that_does_not_span_navsims_horizon():
    from navsafe.pdms import score_trajectories
    from tests.pdms_scenes import context, straight_road

    ctx = context(straight_road(), [], speed_mps=5.0)
    vocabulary_like = np.zeros((2, 40, 3))
    with pytest.raises(ValueError, match="40 poses at interval_s=0.5 span 20 s.*pass interval_s=0.1"):
        score_trajectories(vocabulary_like, ctx)
    assert len(score_trajectories(vocabulary_like, ctx, interval_s=0.1)) == 2


def test_a_resumed_build_leaves_no_orphan_tmp_files(world: Path, tmp_path: Path):
    from navsafe.pdms.cache_store import MetricCacheStore

    cache = tmp_path / "cache"
    dead = cache / "somelog" / ".0123456789abcdef.nsmc.999999999.tmp"  # no such process
    dead.parent.mkdir(parents=True)
    dead.write_bytes(b"half a file")
    mine = cache / f".manifest.json.{__import__('os').getppid()}.tmp"  # a live process (our parent)
    mine.write_text("{}")
    loader = SceneLoader(world, "test")
    MetricCacheStore(cache).build(loader, loader.tokens()[:1], backend="sequential")
    assert not dead.exists() and mine.exists()  # the killed build's file went, a live process's stays
