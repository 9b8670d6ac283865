"""Leaderboard submissions: the three formats, the restricted unpickler, and validation.

NAVSIM pickles are made without NAVSIM or nuPlan: stand-in classes carry NAVSIM's module paths,
and fake modules are in ``sys.modules`` only while dumping, so the bytes are what NAVSIM writes.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import math
import os
import pickle
import re
import subprocess
import sys
import types
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from leaderboard import safe_pickle
from leaderboard.submission import (
    MAX_ABS_XY_M,
    MAX_STEP_M,
    VERSION_KEY,
    InvalidSubmission,
    Submission,
    SubmissionError,
    load_and_validate,
    read_submission,
    validate,
    write_trajectories_json,
    write_trajectories_parquet,
)
from navsafe.data.loader import SceneLoader
from navsafe.data.scene_filter import SceneFilter
from navsafe.evaluate.results import trajectories_table, write_table
from navsafe.world.generate import Preset, generate_world

WORLD = Preset("lb", test_logs_per_category=0, test_ordinary_logs=1, train_logs_per_category=0, train_ordinary_logs=1,
               camera_px=(64, 36), max_clip_s=9.0)
META = {"team_name": "Team A", "authors": ["Ada", "Bo"], "email": "ada@example.org", "institution": "Uni",
        "country": "DE"}


# ------------------------------------------------------------------------- NAVSIM stand-ins
@dataclass
class _Sampling:
    num_poses: int | None = None
    time_horizon: float | None = None
    interval_length: float | None = None


@dataclass
class _Trajectory:
    poses: np.ndarray
    trajectory_sampling: _Sampling


_Sampling.__module__, _Sampling.__qualname__ = "nuplan.planning.simulation.trajectory.trajectory_sampling", "TrajectorySampling"
_Trajectory.__module__, _Trajectory.__qualname__ = "navsim.common.dataclasses", "Trajectory"


@contextlib.contextmanager
def _navsim_modules():
    """Fake navsim / nuplan modules, present only while dumping."""
    added = []
    for cls in (_Trajectory, _Sampling):
        parts = cls.__module__.split(".")
        for i in range(1, len(parts) + 1):
            name = ".".join(parts[:i])
            if name not in sys.modules:
                sys.modules[name] = types.ModuleType(name)
                added.append(name)
        setattr(sys.modules[cls.__module__], cls.__qualname__, cls)
    try:
        yield
    finally:
        for name in added:
            del sys.modules[name]


def _dump(path: Path, obj, protocol: int = 4) -> Path:
    with _navsim_modules():
        data = pickle.dumps(obj, protocol=protocol)
    assert "navsim" not in sys.modules and "nuplan" not in sys.modules
    path.write_bytes(data)
    return path


def _navsim_submission(seeds, metadata=None, sampling=(8, 4.0, 0.5), dtype=np.float32):
    meta = {"team_name": "Team A", "authors": ["Ada"], "email": "ada@example.org", "institution": "Uni",
            "country / region": "DE"} if metadata is None else metadata
    preds = [{t: _Trajectory(np.asarray(p).astype(dtype) if dtype is not None else p, _Sampling(*sampling))
              for t, p in seed.items()} for seed in seeds]
    return {**meta, "predictions": preds}


def _pickle(path: Path, seeds, protocol: int = 4, **kw) -> Path:
    return _dump(path, _navsim_submission(seeds, **kw), protocol)


class _Evil:
    def __init__(self, command):
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


class _Popen:
    def __reduce__(self):
        return (subprocess.Popen, (["true"],))


class _Eval:
    def __reduce__(self):
        return (eval, ("1 + 1",))


# ---------------------------------------------------------------------------------- the world
@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("lbsub") / "world"
    generate_world(root, WORLD, seed=3, workers=1, split_filter=False)
    test, train = SceneLoader(root, "test"), SceneLoader(root, "trainval")
    human = {t: test.human_trajectory(t).poses.astype(np.float64) for t in test.tokens()}
    return {"root": root, "tokens": test.tokens(), "train_tokens": train.tokens(), "human": human}


def _check(world, path, **kw):
    [sub], report = load_and_validate(path, world["root"], "test", raise_invalid=False, **kw)
    return sub, report


def _json_doc(world, trajectories=None, **top):
    trajs = {t: p.tolist() for t, p in world["human"].items()} if trajectories is None else trajectories
    return {VERSION_KEY: 1, **META, **top, "trajectories": trajs}


def _write_json(path: Path, doc) -> Path:
    path.write_text(json.dumps(doc))
    return path


# ------------------------------------------------------------------------------ good files
def test_parquet_round_trip_validates_and_keeps_metadata(world, tmp_path):
    path = write_trajectories_parquet(tmp_path / "sub.parquet", world["human"], {**META, "extra": {"k": 1}})
    [sub] = read_submission(path, seed_index=2)
    assert sub.format == "parquet" and sub.seed_index == 2 and sub.source == path
    assert sub.sha256 == hashlib.sha256(path.read_bytes()).hexdigest()
    assert sub.metadata == {**META, "extra": {"k": 1}}
    assert pq.read_schema(path).metadata[VERSION_KEY.encode()] == b"1"
    for t, p in world["human"].items():
        assert sub.poses[t].dtype == np.float64 and sub.poses[t].shape == (8, 3)
        np.testing.assert_array_equal(sub.poses[t], p)
    report = validate(sub, world["tokens"], split="test")
    assert report.ok and report.problems == [] and report.n_tokens == len(world["tokens"])
    assert report.n_missing == report.n_extra == 0
    assert "OK, 6 tokens of split test" in report.summary()


def test_json_round_trip_validates(world, tmp_path):
    path = write_trajectories_json(tmp_path / "sub.json", world["human"], META)
    sub, report = _check(world, path)
    assert report.ok, report.summary()
    assert sub.format == "json" and sub.metadata == META
    np.testing.assert_array_equal(sub.poses[world["tokens"][0]], world["human"][world["tokens"][0]])


def test_eval_run_trajectories_parquet_is_accepted_without_metadata(world, tmp_path):
    rows = [{"token": t, "poses": p.tolist()} for t, p in world["human"].items()]
    path = write_table(tmp_path / "trajectories.parquet", trajectories_table(rows))
    assert VERSION_KEY.encode() not in (pq.read_schema(path).metadata or {})
    sub, report = _check(world, path)
    assert report.ok, report.summary()
    assert sub.metadata == {}


@pytest.mark.parametrize("protocol", [2, 3, 4, 5])
def test_navsim_pickle_of_every_protocol_reads_as_navsim_writes_it(world, tmp_path, protocol):
    path = _pickle(tmp_path / "submission.pkl", [world["human"]], protocol=protocol)
    [sub], report = load_and_validate(path, world["root"], "test")
    assert report.ok, report.summary()
    assert sub.format == "navsim_pickle" and sub.metadata["country"] == "DE" and "country / region" not in sub.metadata
    t = world["tokens"][0]
    assert sub.poses[t].dtype == np.float64
    np.testing.assert_allclose(sub.poses[t], world["human"][t], rtol=1e-6)


def test_navsim_pickle_with_numpy_1_module_paths(world, tmp_path):
    with _navsim_modules():
        data = pickle.dumps(_navsim_submission([world["human"]]), protocol=2)
    old = data.replace(b"cnumpy._core.multiarray\n", b"cnumpy.core.multiarray\n")
    assert old != data and b"numpy._core" not in old
    path = tmp_path / "submission.pkl"
    path.write_bytes(old)
    _, report = load_and_validate(path, world["root"], "test")
    assert report.ok, report.summary()


def test_navsim_pickle_with_three_seeds_gives_three_submissions(world, tmp_path):
    seeds = [{t: p + [0.1 * i, 0, 0] for t, p in world["human"].items()} for i in range(3)]
    path = _pickle(tmp_path / "submission.pkl", seeds, metadata={**META, "score": np.float64(1.5)})
    subs, report = load_and_validate(path, world["root"], "test")
    assert [s.seed_index for s in subs] == [0, 1, 2]
    assert report.ok and report.n_seeds == 3 and "(3 seeds): OK, 6 tokens" in report.summary()
    assert len({s.sha256 for s in subs}) == 1
    t = world["tokens"][0]
    np.testing.assert_allclose(subs[2].poses[t][:, 0], world["human"][t][:, 0] + 0.2, rtol=1e-5)
    assert subs[0].metadata["score"] == 1.5


def test_a_problem_of_one_seed_names_the_seed_and_invalid_files_raise(world, tmp_path):
    seeds = [_human(world), _human(world)]
    seeds[1][world["tokens"][0]] = np.full((8, 3), np.nan)
    path = _pickle(tmp_path / "submission.pkl", seeds, metadata={"authors": 3})
    with pytest.raises(InvalidSubmission) as info:
        load_and_validate(path, world["root"], "test")
    problems = info.value.report.problems
    assert problems[0].startswith("metadata team_name: missing") and sum("metadata" in p for p in problems) == 2
    assert problems[2] == f"seed 1: token {world['tokens'][0]}: poses contain NaN (first at pose 0, x)"
    assert "\n" not in str(info.value) and str(path) in str(info.value) and "3 problem(s)" in str(info.value)


def test_partial_submission_is_ok_only_when_allowed(world, tmp_path):
    half = dict(list(world["human"].items())[:2])
    path = write_trajectories_json(tmp_path / "sub.json", half, META)
    _, strict = _check(world, path)
    assert not strict.ok and strict.n_missing == 4 and any("missing" in p for p in strict.problems)
    _, partial = _check(world, path, allow_partial=True)
    assert partial.ok and partial.n_missing == 4 and partial.missing == tuple(world["tokens"][2:])
    assert "4 missing (partial" in partial.summary()


def test_tokens_outside_the_board_scene_filter_say_so(world, tmp_path):
    path = write_trajectories_json(tmp_path / "sub.json", world["human"], META)
    _, report = _check(world, path, scene_filter=SceneFilter(frame_interval=1, tokens=world["tokens"][:3]))
    assert report.n_extra == 3
    assert sum("the board's scene filter does not select" in p for p in report.problems) == 3


def test_writers_check_poses_by_default(world, tmp_path):
    bad = {world["tokens"][0]: np.full((8, 3), np.nan)}
    with pytest.raises(ValueError, match="NaN"):
        write_trajectories_parquet(tmp_path / "a.parquet", bad)
    with pytest.raises(ValueError, match="7 poses"):
        write_trajectories_json(tmp_path / "a.json", {"t": np.zeros((7, 3))})


def test_summary_lists_problems(world, tmp_path):
    trajs = {t: p.tolist() for t, p in world["human"].items()}
    trajs["nope"] = world["human"][world["tokens"][0]].tolist()
    _, report = _check(world, _write_json(tmp_path / "s.json", _json_doc(world, trajs)))
    text = report.summary()
    assert "1 problem(s)" in text and "unknown token" in text and report.n_extra == 1


def test_library_never_calls_pickle_load_directly():
    root = Path(safe_pickle.__file__).parent
    for name in ("safe_pickle.py", "submission.py"):
        src = (root / name).read_text()
        assert "pickle.load(" not in src and "pickle.loads(" not in src


def test_stand_ins_keep_state_and_run_nothing():
    unpickler = safe_pickle.SubmissionUnpickler(io.BytesIO(b""))
    traj = unpickler.find_class("navsim.common.dataclasses", "Trajectory")
    with pytest.raises(safe_pickle.UnsafePickleError, match="refuses to load class os.system"):
        unpickler.find_class("os", "system")
    obj = traj.__new__(traj)
    obj.__setstate__({"poses": [1], "__class__": "x", "trajectory_sampling": None})
    assert obj.poses == [1] and type(obj) is safe_pickle.PickledTrajectory


# ------------------------------------------------------------------------- malformed files
def _human(world):
    return {t: p.copy() for t, p in world["human"].items()}


def _one_bad(world, value):
    """The human poses with the first token's replaced by ``value`` (JSON-able)."""
    trajs = {t: p.tolist() for t, p in world["human"].items()}
    trajs[world["tokens"][0]] = value
    return trajs


def _poses_with(world, fn):
    p = world["human"][world["tokens"][0]].copy()
    fn(p)
    return p.tolist()


def _set(i, j, v):
    def fn(p):
        p[i, j] = v
    return fn


def _dup_parquet(world, path):
    tokens = world["tokens"] + [world["tokens"][0]]
    poses = [world["human"][t].tolist() for t in tokens]
    pq.write_table(pa.table({"token": tokens, "poses": poses}), path)
    return path


def _dup_json(world, path):
    body = ", ".join(f'"{t}": {json.dumps(p.tolist())}' for t, p in world["human"].items())
    t0 = world["tokens"][0]
    path.write_text(f'{{"{VERSION_KEY}": 1, "trajectories": {{{body}, "{t0}": {json.dumps(world["human"][t0].tolist())}}}}}')
    return path


def _parquet_table(world, path, token=None, poses=None, metadata=None):
    tokens = world["tokens"] if token is None else token
    table = pa.table({"token": tokens, "poses": [world["human"][t].tolist() for t in world["tokens"]]
                      if poses is None else poses})
    if metadata is not None:
        table = table.replace_schema_metadata(metadata)
    pq.write_table(table, path)
    return path


def _pickle_with(world, path, fn, **kw):
    seed = _human(world)
    fn(seed)
    return _pickle(path, [seed], **kw)


def _cut(path: Path) -> Path:
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    return path


def _seeds_differ(world, path):
    a = _human(world)
    b = _human(world)
    del b[world["tokens"][0]]
    return _pickle(path, [a, b])


def _malicious(world, path):
    marker = path.parent / "PWNED"
    doc = _navsim_submission([world["human"]])
    doc["team_name"] = _Evil(f"touch {marker}")
    return _dump(path, doc)


def _png(path):
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 64)
    return path


def _csv(path):
    path.write_text("token,x,y,heading\nabc,1.0,0.0,0.0\n")
    return path


# (id, file name, builder(world, path) -> path, expected substring)
VALIDATION_CASES = [
    ("missing_tokens", "s.json", lambda w, p: write_trajectories_json(p, dict(list(w["human"].items())[1:]), META),
     "missing (1 of the 6 tokens of split test are missing"),
    ("extra_unknown_token", "s.json", lambda w, p: _write_json(p, _json_doc(w, {**_one_bad(w, w["human"][w["tokens"][0]].tolist()), "0000deadbeef0000": w["human"][w["tokens"][0]].tolist()})),
     "token 0000deadbeef0000: unknown token (not a scene of split test)"),
    ("token_of_other_split", "s.json", lambda w, p: _write_json(p, _json_doc(w, {**_one_bad(w, w["human"][w["tokens"][0]].tolist()), w["train_tokens"][0]: w["human"][w["tokens"][0]].tolist()})),
     "belongs to split trainval, not to split test"),
    ("duplicate_parquet_rows", "s.parquet", _dup_parquet, "2 rows (duplicate token)"),
    ("duplicate_json_keys", "s.json", _dup_json, "appears 2 times in 'trajectories' (duplicate token)"),
    ("nan", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, _poses_with(w, _set(3, 2, math.nan))))),
     "poses contain NaN (first at pose 3, heading)"),
    ("pos_inf", "s.parquet", lambda w, p: write_trajectories_parquet(p, {**_human(w), w["tokens"][0]: np.array(_poses_with(w, _set(1, 0, math.inf)))}, check=False),
     "poses contain +inf (first at pose 1, x)"),
    ("neg_inf", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, _poses_with(w, _set(2, 1, -math.inf))))),
     "poses contain -inf (first at pose 2, y)"),
    ("seven_poses", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, w["human"][w["tokens"][0]][:7].tolist()))),
     "7 poses, expected 8"),
    ("nine_poses", "s.parquet", lambda w, p: write_trajectories_parquet(p, {**_human(w), w["tokens"][0]: np.zeros((9, 3))}, check=False),
     "9 poses, expected 8"),
    ("two_columns", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, np.zeros((8, 2)).tolist()))),
     "poses have 2 columns, expected 3"),
    ("four_columns", "s.parquet", lambda w, p: write_trajectories_parquet(p, {**_human(w), w["tokens"][0]: np.zeros((8, 4))}, check=False),
     "poses have 4 columns, expected 3"),
    ("one_d_poses", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, list(range(24))))), "poses are 1-D (shape (24,))"),
    ("three_d_poses", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, np.zeros((2, 8, 3)).tolist()))), "poses have 3 dimensions"),
    ("empty_poses", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, []))), "poses are empty"),
    ("scalar_poses", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, 5))), "poses are a single number"),
    ("string_poses", "s.parquet", lambda w, p: _parquet_table(w, p, poses=[[["a", "b", "c"]] * 8] * len(w["tokens"])),
     "(strings), expected float"),
    ("null_poses_parquet", "s.parquet", lambda w, p: _parquet_table(w, p, poses=[None] + [w["human"][t].tolist() for t in w["tokens"][1:]]),
     "poses are null"),
    ("poses_an_object", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, {"x": [1.0] * 8}))), "poses are a dict, not an (8, 3) array"),
    ("null_in_poses", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, [[0.0, None, 0.0]] * 8))), "poses contain null values"),
    ("ragged_poses", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, [[0.0, 0.0, 0.0]] * 7 + [[0.0, 0.0]]))),
     "poses are ragged (rows of lengths 2, 3)"),
    ("object_poses", "submission.pkl", lambda w, p: _pickle_with(w, p, lambda s: s.__setitem__(w["tokens"][0], np.array([{"a": 1}] * 24, dtype=object).reshape(8, 3)), dtype=None),
     "poses have dtype object"),
    ("bool_poses", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, [[True, False, True]] * 8))), "poses have dtype bool"),
    ("complex_poses", "submission.pkl", lambda w, p: _pickle_with(w, p, lambda s: s.__setitem__(w["tokens"][0], np.zeros((8, 3), complex)), dtype=None),
     "(complex numbers)"),
    ("pose_too_far", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, _poses_with(w, _set(7, 1, MAX_ABS_XY_M + 50))))),
     f"beyond +-{MAX_ABS_XY_M:g} m of the ego"),
    ("heading_out_of_range", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, _poses_with(w, _set(4, 2, 4.0))))),
     "heading 4.000 rad at pose 4 is outside [-pi, pi]"),
    ("pose_jump", "s.json", lambda w, p: _write_json(p, _json_doc(w, _one_bad(w, [[0.0, 0, 0]] * 3 + [[MAX_STEP_M + 10, 0, 0]] * 5))),
     f"pose 3 is 60.0 m from pose 2, more than {MAX_STEP_M:g} m in 0.5 s"),
    ("token_not_a_string_pickle", "submission.pkl", lambda w, p: _pickle_with(w, p, lambda s: s.__setitem__(17, s[w["tokens"][0]])),
     "token 17: is an int, not a string"),
    ("empty_token", "s.json", lambda w, p: _write_json(p, _json_doc(w, {**_one_bad(w, w["human"][w["tokens"][0]].tolist()), "": w["human"][w["tokens"][0]].tolist()})),
     "token '': empty token"),
    ("null_token_parquet", "s.parquet", lambda w, p: _parquet_table(w, p, token=w["tokens"][:-1] + [None]), "row 5: token is null"),
    ("no_trajectories", "s.json", lambda w, p: _write_json(p, _json_doc(w, {})), "the file holds no trajectories"),
    ("team_name_not_string", "s.json", lambda w, p: _write_json(p, _json_doc(w, team_name=123)), "metadata team_name: 123 is not a non-empty string"),
    ("team_name_not_string_parquet", "s.parquet", lambda w, p: write_trajectories_parquet(p, w["human"], {"team_name": ["x"]}),
     "metadata team_name: ['x'] is not a non-empty string"),
    ("authors_wrong_type", "s.json", lambda w, p: _write_json(p, _json_doc(w, authors=5)), "metadata authors: is an int, expected a string or a list"),
    ("authors_list_of_non_strings", "s.json", lambda w, p: _write_json(p, _json_doc(w, authors=["Ada", 3])), "metadata authors: ['Ada', 3] is not a list of non-empty strings"),
    ("email_without_at", "s.json", lambda w, p: _write_json(p, _json_doc(w, email="ada.example.org")), "metadata email: 'ada.example.org' is not an address"),
    ("institution_not_string", "s.json", lambda w, p: _write_json(p, _json_doc(w, institution={"a": 1})), "metadata institution: is a dict"),
    ("pickle_missing_team_name", "submission.pkl", lambda w, p: _pickle(p, [w["human"]], metadata={"authors": ["Ada"]}),
     "metadata team_name: missing (NAVSIM's submission.pkl requires it)"),
    ("sampling_num_poses_10", "submission.pkl", lambda w, p: _pickle(p, [w["human"]], sampling=(10, 5.0, 0.5)), "trajectory_sampling is num_poses=10"),
    ("sampling_interval_0_1", "submission.pkl", lambda w, p: _pickle(p, [w["human"]], sampling=(8, 0.8, 0.1)), "interval_length=0.1, expected"),
    ("prediction_not_a_trajectory", "submission.pkl", lambda w, p: _dump(p, {**_navsim_submission([w["human"]]), "predictions": [{t: v.tolist() for t, v in w["human"].items()}]}),
     "prediction is a list, expected a NAVSIM Trajectory"),
]

READ_CASES = [
    ("empty_parquet", "s.parquet", lambda w, p: (p.write_bytes(b""), p)[1], "empty file (0 bytes)"),
    ("empty_json", "s.json", lambda w, p: (p.write_bytes(b""), p)[1], "empty file (0 bytes)"),
    ("empty_pickle", "submission.pkl", lambda w, p: (p.write_bytes(b""), p)[1], "empty file (0 bytes)"),
    ("truncated_parquet", "s.parquet", lambda w, p: _cut(write_trajectories_parquet(p, w["human"], META)), "not a readable Parquet file (truncated or corrupt"),
    ("truncated_json", "s.json", lambda w, p: _cut(write_trajectories_json(p, w["human"], META)), "not valid JSON"),
    ("truncated_pickle", "submission.pkl", lambda w, p: _cut(_pickle(p, [w["human"]])), "not a readable pickle (truncated"),
    ("png_as_parquet", "s.parquet", lambda w, p: _png(p), "not a Parquet file (it looks like a PNG image)"),
    ("png_as_pickle", "submission.pkl", lambda w, p: _png(p), "not a pickle file (it looks like a PNG image)"),
    ("csv_as_json", "s.json", lambda w, p: _csv(p), "not a JSON file (it looks like CSV text)"),
    ("pickle_as_json", "s.json", lambda w, p: _pickle(p, [w["human"]]), "not a JSON file (it looks like a pickle)"),
    ("unknown_extension", "s.csv", lambda w, p: _csv(p), "unknown extension '.csv'; accepted: .parquet"),
    ("no_such_file", "absent.json", lambda w, p: p, "no such file"),
    ("json_missing_version", "s.json", lambda w, p: _write_json(p, {"trajectories": {}}), f"no {VERSION_KEY} key"),
    ("json_wrong_version", "s.json", lambda w, p: _write_json(p, {**_json_doc(w), VERSION_KEY: 2}), f"{VERSION_KEY} 2 is not supported"),
    ("json_missing_trajectories", "s.json", lambda w, p: _write_json(p, {VERSION_KEY: 1, **META}), "no 'trajectories' key"),
    ("json_trajectories_not_object", "s.json", lambda w, p: _write_json(p, {VERSION_KEY: 1, "trajectories": [1, 2]}), "'trajectories' is a list"),
    ("json_top_level_array", "s.json", lambda w, p: _write_json(p, [1, 2]), "the JSON is a list, expected an object"),
    ("parquet_missing_poses", "s.parquet", lambda w, p: (pq.write_table(pa.table({"token": w["tokens"], "traj": [1.0] * 6}), p), p)[1],
     "no 'poses' column (columns: token, traj"),
    ("parquet_token_not_string", "s.parquet", lambda w, p: _parquet_table(w, p, token=list(range(6))), "column 'token' has type int64, expected string"),
    ("parquet_wrong_version", "s.parquet", lambda w, p: _parquet_table(w, p, metadata={VERSION_KEY: "2"}), f"{VERSION_KEY} '2' is not supported"),
    ("pickle_predictions_not_list", "submission.pkl", lambda w, p: _dump(p, {**_navsim_submission([w["human"]]), "predictions": {}}), "'predictions' is a dict, expected a list"),
    ("pickle_predictions_empty", "submission.pkl", lambda w, p: _dump(p, {**_navsim_submission([w["human"]]), "predictions": []}), "'predictions' is an empty list"),
    ("pickle_seed_not_dict", "submission.pkl", lambda w, p: _dump(p, {**_navsim_submission([w["human"]]), "predictions": [[1]]}), "predictions[0] is a list"),
    ("pickle_no_predictions", "submission.pkl", lambda w, p: _dump(p, dict(META)), "no 'predictions' key"),
    ("pickle_not_a_dict", "submission.pkl", lambda w, p: _dump(p, [1, 2]), "the pickle holds a list"),
    ("pickle_seeds_differ", "submission.pkl", _seeds_differ, "every seed must cover the same token set"),
    ("pickle_os_system", "submission.pkl", _malicious, f"refuses to load class {os.system.__module__}.system (only NAVSIM Trajectory"),
    ("pickle_popen", "submission.pkl", lambda w, p: _dump(p, {**_navsim_submission([w["human"]]), "x": _Popen()}), "refuses to load class subprocess.Popen"),
    ("pickle_ordered_dict", "submission.pkl", lambda w, p: _dump(p, OrderedDict(_navsim_submission([w["human"]]))), "refuses to load class collections.OrderedDict"),
    ("pickle_builtins_eval", "submission.pkl", lambda w, p: _dump(p, {**_navsim_submission([w["human"]]), "x": _Eval()}), "refuses to load class builtins.eval"),
]


@pytest.mark.parametrize("name, filename, build, expected", VALIDATION_CASES, ids=[c[0] for c in VALIDATION_CASES])
def test_malformed_content_is_a_specific_problem(world, tmp_path, name, filename, build, expected):
    path = build(world, tmp_path / filename)
    _, report = load_and_validate(path, world["root"], "test", raise_invalid=False)
    assert not report.ok
    assert all("\n" not in p for p in report.problems)
    assert any(expected in p for p in report.problems), report.problems
    assert any(expected in line for line in report.summary(100).splitlines())
    with pytest.raises(InvalidSubmission, match=re.escape(report.problems[0])):
        load_and_validate(path, world["root"], "test")


@pytest.mark.parametrize("name, filename, build, expected", READ_CASES, ids=[c[0] for c in READ_CASES])
def test_unreadable_file_is_a_one_line_error_naming_it(world, tmp_path, name, filename, build, expected):
    path = build(world, tmp_path / filename)
    with pytest.raises(SubmissionError) as info:
        load_and_validate(path, world["root"], "test")
    message = str(info.value)
    assert expected in message
    assert "\n" not in message and str(path) in message
    assert isinstance(info.value, ValueError)
    assert not (tmp_path / "PWNED").exists()


def test_malicious_pickle_never_runs(world, tmp_path):
    path = _malicious(world, tmp_path / "submission.pkl")
    assert b"system" in path.read_bytes() and b"touch" in path.read_bytes()
    with pytest.raises(SubmissionError, match=r"submission\.pkl: refuses to load class \w+\.system"):
        read_submission(path)
    assert not (tmp_path / "PWNED").exists()


def test_partial_missing_count_is_reported_even_with_other_problems(world, tmp_path):
    sub = Submission({world["tokens"][0]: np.zeros((8, 3))}, {}, "json", tmp_path / "x.json", "0" * 64)
    report = validate(sub, world["tokens"], allow_partial=True)
    assert report.ok and report.n_missing == 5 and report.n_tokens == 1
