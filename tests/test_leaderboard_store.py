"""The board store: entries from agents, eval runs and files; no-op resubmission; stale entries."""

from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from leaderboard.board import load_board
from leaderboard.store import submit, submit_runs
from navsafe.cli import build_app
from navsafe.data.loader import SceneLoader
from navsafe.data.scene_filter import SceneFilter, write_scene_filter
from navsafe.evaluate.run import EvalConfig, evaluate
from navsafe.world.generate import Preset, generate_world

WORLD = Preset("lbstore", test_logs_per_category=0, test_ordinary_logs=1, train_logs_per_category=0,
               train_ordinary_logs=0, camera_px=(64, 36), max_clip_s=9.0)
runner = CliRunner()


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    base = tmp_path_factory.mktemp("lbs")
    root = base / "world"
    generate_world(root, WORLD, seed=3, workers=1, split_filter=False)
    tokens = SceneLoader(root, "test").tokens()
    half = base / "half.yaml"
    write_scene_filter(half, SceneFilter(tokens=tuple(tokens[: len(tokens) // 2])))
    return {"root": root, "base": base, "tokens": tokens, "half": half}


def test_agents_and_runs_become_entries_and_resubmission_is_a_no_op(world, tmp_path):
    board = tmp_path / "board"
    (r,) = submit(board, "cv", 0, world["root"], agent="constant_velocity")
    assert not r.skipped and (r.folder / "entry.json").is_file()
    res = pd.read_parquet(r.folder / "results.parquet")
    assert len(res) == len(world["tokens"]) and r.pdms == pytest.approx(res["pdms"].fillna(0).mean())
    (again,) = submit(board, "cv", 0, world["root"], agent="constant_velocity")
    assert again.skipped and again.pdms == r.pdms
    # an eval run of exactly the board's split is taken as it is
    run = evaluate(EvalConfig("human", str(world["root"]), "test"), tmp_path / "runs" / "human").run_dir
    (h,) = submit(board, "human", 0, world["root"], run=run)
    b = load_board(board)
    assert set(b.entries) == {"cv", "human"} and b.entries["human"][0].results["pdms"].mean() > r.pdms
    entry = json.loads((board / "entries" / "human" / "seed-0" / "entry.json").read_text())
    assert entry["kind"] == "eval_run" and entry["split_hash"] == b.info["split_hash"]


def test_a_changed_split_marks_old_entries_stale_and_a_refused_one_changes_nothing(world, tmp_path):
    board = tmp_path / "board"
    submit(board, "cv", 0, world["root"], agent="constant_velocity")
    info_before = (board / "board.json").read_bytes()
    # a run of the half split does not fit the board: refused, nothing written
    half_run = evaluate(EvalConfig("human", str(world["root"]), "test", str(world["half"])), tmp_path / "half").run_dir
    res = runner.invoke(build_app(strict=True), ["leaderboard", "submit", "--run", str(half_run), "--board", str(board),
                                                 "--name", "h", "--data-root", str(world["root"])])
    assert res.exit_code == 1 and "not the board's" in res.output
    assert (board / "board.json").read_bytes() == info_before and not (board / "entries" / "h").exists()
    # the board moves to the half split: the old entry is stale, not mixed in
    (r,) = submit(board, "h", 0, world["root"], scene_filter=world["half"], run=half_run)
    assert r.marked_stale == 1
    b = load_board(board)
    assert set(b.entries) == {"h"} and set(b.stale) == {"cv"}
    assert "split_hash" in b.stale["cv"][0].entry["stale_reason"]


def test_submit_needs_exactly_one_source(world, tmp_path):
    with pytest.raises(ValueError, match="exactly one"):
        submit(tmp_path / "b", "x", 0, world["root"])
    with pytest.raises(ValueError, match="plain name"):
        submit(tmp_path / "b", "a/b", 0, world["root"], agent="constant_velocity")
    assert not (tmp_path / "b").exists()


def _human_poses(world) -> dict:
    """token -> the logged human's (8, 3) poses, for every token of the world's test split."""
    loader = SceneLoader(world["root"], "test")
    return {t: loader.human_trajectory(t).poses for t in world["tokens"]}


def test_a_trajectories_file_scores_like_the_agent_it_came_from(world, tmp_path):
    from leaderboard.submission import write_trajectories_parquet

    poses = _human_poses(world)
    file = write_trajectories_parquet(tmp_path / "human.parquet", poses, {"team_name": "us"})
    board = tmp_path / "board"
    (r,) = submit(board, "human-file", 0, world["root"], file=file)
    human = evaluate(EvalConfig("human", str(world["root"]), "test"), tmp_path / "human").results.set_index("token")
    got = pd.read_parquet(r.folder / "results.parquet").set_index("token")
    # NAVSIM's Trajectory holds float32 poses, so do replayed files: equal up to that rounding
    assert (got["pdms"] - human.loc[got.index, "pdms"]).abs().max() < 1e-3
    assert json.loads((r.folder / "entry.json").read_text())["kind"] == "parquet"
    # partial: refused, unless allowed, then the missing tokens score 0 and are listed
    part = write_trajectories_parquet(tmp_path / "part.parquet", dict(list(poses.items())[:-2]), {})
    with pytest.raises(ValueError, match="missing"):
        submit(board, "part", 0, world["root"], file=part)
    assert not (board / "entries" / "part").exists()
    (p,) = submit(board, "part", 0, world["root"], file=part, allow_partial=True)
    res = pd.read_parquet(p.folder / "results.parquet").set_index("token")
    assert p.missing_tokens == 2 and res.loc[world["tokens"][-2:], "pdms"].fillna(0).eq(0).all()


def test_a_malicious_pickle_is_refused_without_running_and_stores_nothing(world, tmp_path):
    import os
    import pickle

    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {marker}",))

    file = tmp_path / "submission.pkl"
    file.write_bytes(pickle.dumps({"team_name": "x", "predictions": [Evil()]}))
    res = runner.invoke(build_app(strict=True), ["leaderboard", "submit", str(file), "--board", str(tmp_path / "b"),
                                                 "--name", "evil", "--data-root", str(world["root"])])
    assert res.exit_code == 1 and "system" in res.output and len(res.output.strip().splitlines()) == 1
    assert not marker.exists() and not (tmp_path / "b").exists()


def test_seeds_of_one_entry_must_share_their_configuration(world, tmp_path):
    board = tmp_path / "board"
    submit(board, "cv", 0, world["root"], agent="constant_velocity")
    before = sorted(p.relative_to(board) for p in board.rglob("*"))
    # another agent under the same name: refused, saying what differs, and nothing changes
    with pytest.raises(ValueError, match="seeds of one entry share their configuration; agent: seed 0 has "
                                         "'constant_velocity', this one 'human'"):
        submit(board, "cv", 1, world["root"], agent="human")
    from leaderboard.store import _check_seed_configuration

    with pytest.raises(ValueError, match=r"agent_kwargs.x: seed 0 has None, this one '1'"):
        _check_seed_configuration(board, "cv", {1}, {"kind": "agent", "source": "constant_velocity",
                                                     "agent_kwargs": {"x": "1"}})
    assert sorted(p.relative_to(board) for p in board.rglob("*")) == before
    # the same configuration as a second seed is taken; re-submitting seed 0 itself may change it
    (r,) = submit(board, "cv", 1, world["root"], agent="constant_velocity")
    assert not r.skipped and len(load_board(board).entries["cv"]) == 2
    # options that name existing files (a checkpoint per seed) may differ
    from leaderboard.store import configuration

    a = configuration({"kind": "agent", "source": "hydra", "agent_kwargs": {"checkpoint": str(tmp_path), "threads": "1"}})
    b = configuration({"kind": "eval_run", "agent": "hydra", "agent_kwargs": {"checkpoint": str(world["base"]),
                                                                             "threads": "1"}})
    assert a == b and configuration({"kind": "agent", "source": "hydra", "agent_kwargs": {"threads": "2"}}) != a


def _tree(board):
    return {str(p.relative_to(board)): p.read_bytes() for p in sorted(board.rglob("*")) if p.is_file()}


def test_a_failing_or_refused_submission_changes_nothing_on_the_board(world, tmp_path):
    """issue 28: a submission that fails after scoring keeps the entry it would replace; a refused
    one (an agent that cannot start, a name too long, a run with bad columns, another filter)
    leaves every file of the board as it was, board.json and stale marks included."""
    board = tmp_path / "board"
    submit(board, "cv", 0, world["root"], agent="constant_velocity")
    before = _tree(board)
    refusals = [
        dict(agent="no_such_agent_anywhere"),
        dict(agent="constant_velocity", name="x" * 300),
        dict(agent="constant_velocity", name="a\nb"),
        dict(agent="constant_velocity", agent_kwargs={"bad": "1"}),  # the agent takes no such option
    ]
    for kw in refusals:
        name = kw.pop("name", "cv")
        with pytest.raises(ValueError):
            submit(board, name, 0, world["root"], scene_filter=world["half"], **kw)
        assert _tree(board) == before, kw
    # a run whose results were edited by hand: out-of-range scores and a missing column are refused
    run = evaluate(EvalConfig("constant_velocity", str(world["root"]), "test"), tmp_path / "run").run_dir
    res = pd.read_parquet(run / "results.parquet")
    honest = res.copy()
    # in range but not what the scorer gives for that trajectory: the re-scoring refuses it
    res.loc[res.index[0], "pdms"] = 1.0 if res.loc[res.index[0], "pdms"] < 0.5 else 0.0
    res.to_parquet(run / "results.parquet", index=False)
    with pytest.raises(ValueError, match="re-scored gives pdms"):
        submit(board, "cv", 1, world["root"], run=run)
    res = honest.copy()
    res.loc[res.index[0], "pdms"] = 5.0
    res.to_parquet(run / "results.parquet", index=False)
    with pytest.raises(ValueError, match=r"pdms of token .* is 5, outside \[0, 1\]"):
        submit(board, "cv", 1, world["root"], run=run)
    res.drop(columns=["no_at_fault_collisions"]).to_parquet(run / "results.parquet", index=False)
    with pytest.raises(ValueError, match="lacks column"):
        submit(board, "cv", 1, world["root"], run=run)
    assert _tree(board) == before
    honest.to_parquet(run / "results.parquet", index=False)  # the honest run is taken
    (r,) = submit(board, "cv", 1, world["root"], run=run)
    assert not r.skipped and (r.folder / "entry.json").is_file()
    # nothing is left beside the board either
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]  # no staging folder left


def test_a_file_is_read_once_scored_as_validated_and_kept_with_its_entry(world, tmp_path):
    from leaderboard.submission import write_trajectories_parquet

    poses = _human_poses(world)
    path = write_trajectories_parquet(tmp_path / "sub.parquet", poses, {"team_name": "t"})
    board = tmp_path / "board"
    (r,) = submit(board, "file", 0, world["root"], file=path)
    entry = json.loads((r.folder / "entry.json").read_text())
    assert (r.folder / entry["submission_copy"]).read_bytes() == path.read_bytes()
    # a file that fails validation is named as given (not its staged copy), and changes nothing
    bad = dict(poses)
    heading = np.array(poses[world["tokens"][0]], dtype=np.float32)
    heading[:, 2] = 10.0  # a heading validation refuses
    bad[world["tokens"][0]] = heading
    bad_path = write_trajectories_parquet(tmp_path / "bad.parquet", bad, {"team_name": "t"}, check=False)
    before = _tree(board)
    with pytest.raises(ValueError, match=str(bad_path)) as err:
        submit(board, "file", 0, world["root"], file=bad_path)
    assert "staging" not in str(err.value) and _tree(board) == before


def test_epdms_entries_reach_the_report_and_a_forged_epdms_is_refused(world, tmp_path):
    """`submit --score epdms` (agent) and an `eval --score epdms` run carry NAVSIM v2's EPDMS; the report adds
    its table for them (a PDMS-only entry has none); a run whose epdms column was edited is refused."""
    from leaderboard.report import build_report, report_markdown

    board = tmp_path / "board"
    (cv,) = submit(board, "cv", 0, world["root"], agent="constant_velocity", score="epdms")
    assert "epdms" in pd.read_parquet(cv.folder / "results.parquet").columns
    run = evaluate(EvalConfig("human", str(world["root"]), "test", score="epdms"), tmp_path / "runs" / "human").run_dir
    submit(board, "human", 0, world["root"], run=run)
    submit(board, "plain", 0, world["root"], agent="constant_velocity")  # PDMS only
    report = build_report(load_board(board))
    epdms = report.summary[report.summary["metric"] == "EPDMS"]
    assert set(epdms["entry"]) == {"cv", "human"}
    text = report_markdown(report)
    assert "EPDMS (NAVSIM v2" in text
    forged = tmp_path / "forged"
    import shutil

    shutil.copytree(run, forged)
    res = pd.read_parquet(forged / "results.parquet")
    x = float(res["epdms"].iloc[0])
    res.loc[res.index[0], "epdms"] = x + 0.3 if x <= 0.7 else x - 0.3
    res.to_parquet(forged / "results.parquet")
    with pytest.raises(Exception, match="epdms"):
        submit(board, "forged", 0, world["root"], run=forged)
    assert "forged" not in load_board(board).entries


def test_submit_runs_puts_several_runs_on_the_board_as_submit_does_and_all_or_none(world, tmp_path):
    runs = {name: evaluate(EvalConfig(name, str(world["root"]), "test"), tmp_path / "runs" / name).run_dir
            for name in ("human", "constant_velocity")}
    one_by_one, together = tmp_path / "one", tmp_path / "together"
    for name, run in runs.items():
        submit(one_by_one, name, 0, world["root"], run=run)
    res = runner.invoke(build_app(strict=True), ["leaderboard", "submit-runs", *(f"{n}={r}" for n, r in runs.items()),
                                                 "--board", str(together), "--data-root", str(world["root"])])
    assert res.exit_code == 0, res.output
    a, b = load_board(one_by_one), load_board(together)
    assert set(b.entries) == set(runs) and {**a.info, "name": "-"} == {**b.info, "name": "-"}
    for name in runs:
        pd.testing.assert_frame_equal(a.entries[name][0].results, b.entries[name][0].results)
        entry = json.loads((together / "entries" / name / "seed-0" / "entry.json").read_text())
        assert entry["kind"] == "eval_run" and entry["source"] == str(runs[name].resolve())
    # staged side by side, one run per worker process: the same entries
    side = tmp_path / "side"
    staged = submit_runs(side, [(n, 0, r) for n, r in runs.items()], world["root"], workers=2)
    assert [r.name for r in staged] == list(runs)
    c = load_board(side)
    for name in runs:
        pd.testing.assert_frame_equal(a.entries[name][0].results, c.entries[name][0].results)
    # a second time: nothing changes
    (again_h, again_cv) = submit_runs(together, [(n, 0, r) for n, r in runs.items()], world["root"])
    assert again_h.skipped and again_cv.skipped
    # one bad run (another split) refuses the whole batch: the good one is not put on the board
    # either, whether the runs are staged one after the other or side by side
    half = evaluate(EvalConfig("human", str(world["root"]), "test", str(world["half"])), tmp_path / "half").run_dir
    fresh = tmp_path / "fresh"
    for workers in (1, 2):
        with pytest.raises(ValueError, match="not the board's"):
            submit_runs(fresh, [("good", 0, runs["human"]), ("bad", 0, half)], world["root"], workers=workers)
        assert not fresh.exists() and not list(tmp_path.glob(".fresh.staging-*"))
    with pytest.raises(ValueError, match="given twice"):
        submit_runs(fresh, [("h", 0, runs["human"]), ("h", 0, runs["human"])], world["root"])
    bad = runner.invoke(build_app(strict=True), ["leaderboard", "submit-runs", "no-equals-sign", "--board", str(fresh),
                                                 "--data-root", str(world["root"])])
    assert bad.exit_code == 1 and "NAME=RUN_FOLDER" in bad.output and not fresh.exists()
