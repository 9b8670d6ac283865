"""Trajectory submissions to a leaderboard: reading the three file formats and validating them.

A submission is one planned trajectory per scene token of the board's split: ``(8, 3)`` float64
poses ``(x, y, heading)`` of the rear axle, in the ego frame at the current frame, 0.5 s apart
(4 s), as :class:`navsafe.data.scene.Trajectory` and NAVSIM's agents give them. Formats:

* ``.parquet`` (ours): columns ``token`` (string), ``poses`` (list of 8 lists of 3 float64);
  key-value metadata ``navsafe_submission_version = "1"`` and optional metadata keys (each value
  JSON-encoded). A ``navsafe eval`` run's ``trajectories.parquet`` (no version key) reads as
  version 1 without metadata.
* ``.json`` (ours): ``{"navsafe_submission_version": 1, "team_name": ..., "trajectories":
  {token: [[x, y, heading] x 8]}}``.
* ``.pkl`` / ``.pickle``: NAVSIM's ``submission.pkl``, read by the restricted unpickler of
  :mod:`leaderboard.safe_pickle`; one :class:`Submission` per seed of ``predictions``.

Reading fails with a one-line :class:`SubmissionError` naming the file when the file itself is
unusable; everything wrong with single tokens, poses or metadata is collected by :func:`validate`
into a :class:`ValidationReport`, one line per problem. Nothing is stored here.
"""

from __future__ import annotations

import hashlib
import json
import math
import pickle
import sys
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from leaderboard import safe_pickle
from navsafe import limits
from navsafe.errors import NavsafeError

VERSION_KEY = "navsafe_submission_version"
SUBMISSION_VERSION = "1"
NUM_POSES = 8
INTERVAL_S = 0.5
HORIZON_S = NUM_POSES * INTERVAL_S
#: Farthest a pose may be from the ego (|x| and |y| each) within the 4 s horizon: 200 m in 4 s is
#: 50 m/s = 180 km/h on average, beyond any scene of the benchmark.
MAX_ABS_XY_M = 200.0
#: Farthest one pose may be from the one before (the first from the ego, at the origin): 50 m in
#: 0.5 s = 100 m/s = 360 km/h.
MAX_STEP_M = 50.0
#: Headings must lie in [-pi, pi] (with this tolerance); they are rejected, not wrapped, because a
#: heading outside it is more often a degrees/radians or frame mistake than a deliberate angle.
MAX_ABS_HEADING_RAD = math.pi + 1e-6

FORMATS = {".parquet": "parquet", ".json": "json", ".pkl": "navsim_pickle", ".pickle": "navsim_pickle"}
ACCEPTED_TEXT = ".parquet (navsafe trajectories), .json (navsafe trajectories), .pkl / .pickle (NAVSIM submission.pkl)"
#: Metadata keys with rules; any other key is kept as it is.
METADATA_KEYS = ("team_name", "authors", "email", "institution", "country")
_COLUMNS = ("x", "y", "heading")
#: Parquet key-value metadata that is not submission metadata.
_PARQUET_SYSTEM_KEYS = ("pandas", VERSION_KEY)


class SubmissionError(NavsafeError):
    """A submission file that cannot be read (one line naming the file)."""


@dataclass(frozen=True)
class Submission:
    """One seed of a submitted file, as read.

    ``poses``: token -> poses as read (``(8, 3)`` float64 when well-formed; :func:`validate` says
    what is wrong with the others). ``metadata``: team_name, authors, email, institution, country
    (NAVSIM's ``country / region``) and any extra keys. ``format``: ``parquet``, ``json`` or
    ``navsim_pickle``. ``sha256``: of the file's bytes. ``read_problems``: one line per problem
    found while reading that :func:`validate` reports (duplicate or non-string tokens, a wrong
    ``trajectory_sampling``).
    """

    poses: dict[str, np.ndarray]
    metadata: dict[str, Any]
    format: str
    source: Path
    sha256: str
    seed_index: int = 0
    read_problems: tuple[str, ...] = ()


@dataclass(frozen=True)
class ValidationReport:
    """What :func:`validate` found: ``ok`` when ``problems`` is empty. One report covers one seed,
    or (from :func:`load_and_validate`) every seed of a file (``n_seeds``; a problem of one seed
    only starts with ``seed <i>:``)."""

    ok: bool
    problems: list[str]
    n_tokens: int  # tokens in the submission
    n_missing: int  # tokens of the board's split the submission lacks
    n_extra: int  # tokens of the submission not in the board's split
    missing: tuple[str, ...] = ()
    extra: tuple[str, ...] = ()
    source: Path | None = None
    seed_index: int = 0  # the (first) seed
    split: str | None = None
    n_seeds: int = 1

    def summary(self, max_problems: int = 10) -> str:
        """One line of verdict, then up to ``max_problems`` problem lines."""
        seeds = f"seed {self.seed_index}" if self.n_seeds == 1 else f"{self.n_seeds} seeds"
        where = f"{self.source.name if self.source else 'submission'} ({seeds})"
        of = f" of split {self.split}" if self.split else ""
        if self.ok:
            partial = f", {self.n_missing} missing (partial: scored 0)" if self.n_missing else ""
            return f"{where}: OK, {self.n_tokens} tokens{of}{partial}"
        lines = [f"{where}: {len(self.problems)} problem(s), {self.n_tokens} tokens, {self.n_missing} missing, "
                 f"{self.n_extra} extra{of}"]
        lines += [f"  {p}" for p in self.problems[:max_problems]]
        if len(self.problems) > max_problems:
            lines.append(f"  ... and {len(self.problems) - max_problems} more")
        return "\n".join(lines)

    def one_line(self, max_problems: int = 3) -> str:
        """The verdict and the first problems, on one line (for an error message)."""
        if self.ok:
            return self.summary()
        shown = "; ".join(self.problems[:max_problems])
        more = f" (and {len(self.problems) - max_problems} more)" if len(self.problems) > max_problems else ""
        return f"{self.source or 'submission'}: {len(self.problems)} problem(s): {shown}{more}"


class InvalidSubmission(SubmissionError):
    """A readable submission that fails validation; ``report`` holds every problem."""

    def __init__(self, report: ValidationReport) -> None:
        super().__init__(report.one_line())
        self.report = report


# ------------------------------------------------------------------------------------- writing
def _checked_lists(poses: Mapping[str, Any], check: bool) -> dict[str, list]:
    out = {}
    for token, value in poses.items():
        if check:
            arr = np.asarray(value, dtype=np.float64)
            problem = pose_problem(arr)
            if problem is not None:
                raise NavsafeError(f"token {token}: {problem}")
            out[str(token)] = arr.tolist()
        else:
            out[token] = value.tolist() if isinstance(value, np.ndarray) else value
    return out


def write_trajectories_parquet(path: str | Path, poses: Mapping[str, Any], metadata: Mapping[str, Any] | None = None,
                               *, check: bool = True) -> Path:
    """Write ``token -> (8, 3)`` poses (and metadata, each value JSON-encoded) as our Parquet
    format. With ``check`` (default) every trajectory must pass :func:`pose_problem`."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    lists = _checked_lists(poses, check)
    kv = {VERSION_KEY: SUBMISSION_VERSION, **{str(k): json.dumps(v) for k, v in (metadata or {}).items()}}
    poses_type = pa.list_(pa.list_(pa.float64(), 3)) if check else None
    table = pa.table({"token": pa.array(list(lists), pa.string() if check else None),
                      "poses": pa.array(list(lists.values()), poses_type)})
    table = table.replace_schema_metadata(kv)
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)
    return path


def write_trajectories_json(path: str | Path, poses: Mapping[str, Any], metadata: Mapping[str, Any] | None = None,
                            *, check: bool = True) -> Path:
    """Write ``token -> (8, 3)`` poses and metadata as our JSON format (checked as the Parquet
    writer does)."""
    data = {VERSION_KEY: int(SUBMISSION_VERSION), **dict(metadata or {}), "trajectories": _checked_lists(poses, check)}
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data) + "\n")
    tmp.replace(path)
    return path


# ------------------------------------------------------------------------------------- reading
_MAGIC = ((b"\x89PNG", "a PNG image"), (b"PAR1", "a Parquet file"), (b"\xff\xd8\xff", "a JPEG image"),
          (b"PK\x03\x04", "a zip archive"), (b"\x1f\x8b", "a gzip file"), (b"%PDF", "a PDF"))


def _looks_like(data: bytes) -> str | None:
    for magic, what in _MAGIC:
        if data.startswith(magic):
            return what
    if data[:1] == b"\x80" and data[1:2] in (b"\x02", b"\x03", b"\x04", b"\x05"):
        return "a pickle"
    head = data[:4096].lstrip()
    if head[:1] in (b"{", b"["):
        return "JSON"
    if b"," in head.split(b"\n", 1)[0] and head.count(b"\n") >= 1:
        return "CSV text"
    return None


def _as_pose_array(value: Any) -> np.ndarray:
    """``value`` as an array: real numbers as float64, ragged nesting as a 1-D object array,
    anything not array-like as a 0-d object array (:func:`pose_problem` says what it is)."""
    try:
        arr = np.asarray(value)
    except (ValueError, TypeError):
        arr = None
    if arr is not None:
        return arr.astype(np.float64) if arr.dtype.kind in "fiu" else arr
    if isinstance(value, (list, tuple)):
        arr = np.empty(len(value), dtype=object)
        arr[:] = list(value)
        return arr
    out = np.empty((), dtype=object)
    out[()] = value
    return out


def read_submission(path: str | Path, seed_index: int = 0) -> list[Submission]:
    """Read a submission file: one :class:`Submission` per seed (NAVSIM pickles may hold several;
    Parquet and JSON files hold one, numbered ``seed_index``). Raises :class:`SubmissionError`."""
    path = Path(path)
    fmt = FORMATS.get(path.suffix.lower())
    if fmt is None:
        raise SubmissionError(f"{path}: unknown extension {path.suffix or '(none)'!r}; accepted: {ACCEPTED_TEXT}")
    try:
        data = limits.read_bytes(path, "submission")
    except FileNotFoundError:
        raise SubmissionError(f"{path}: no such file") from None
    except OSError as exc:
        raise SubmissionError(f"{path}: cannot be read ({exc.strerror or exc})") from None
    if not data:
        raise SubmissionError(f"{path}: empty file (0 bytes)")
    sha = hashlib.sha256(data).hexdigest()
    reader = {"parquet": _read_parquet, "json": _read_json, "navsim_pickle": _read_pickle}[fmt]
    return reader(path, data, sha, seed_index)


def _a(value: Any) -> str:
    """``a dict``, ``an int``: the type of ``value`` with its article."""
    name = type(value).__name__
    return f"{'an' if name[0].lower() in 'aeiou' else 'a'} {name}"


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:300]


def _not_a(path: Path, data: bytes, fmt: str, exc: BaseException | None = None) -> SubmissionError:
    what = _looks_like(data)
    own = {"Parquet": "a Parquet file", "JSON": "JSON", "pickle": "a pickle"}[fmt]
    if what is not None and what != own:
        return SubmissionError(f"{path}: not a {fmt} file (it looks like {what})")
    detail = f": {_one_line(exc)}" if exc is not None else ""
    return SubmissionError(f"{path}: not a readable {fmt} file (truncated or corrupt{detail})")


def _check_version(path: Path, version: Any) -> None:
    if str(version) != SUBMISSION_VERSION or isinstance(version, (bool, float)):
        raise SubmissionError(f"{path}: {VERSION_KEY} {version!r} is not supported (this navsafe reads "
                              f"{SUBMISSION_VERSION})")


def _read_parquet(path: Path, data: bytes, sha: str, seed_index: int) -> list[Submission]:
    import pyarrow as pa
    import pyarrow.parquet as pq

    try:
        footer = pq.ParquetFile(pa.BufferReader(data)).metadata
    except Exception as exc:  # noqa: BLE001 - arrow raises several types for bad files
        raise _not_a(path, data, "Parquet", exc) from None
    # from the footer, before a row is decoded: a few KB of repeated rows can expand to GB
    limits.check("rows", str(path), footer.num_rows)
    leaf_values = sum(footer.row_group(g).column(c).num_values for g in range(footer.num_row_groups)
                      for c in range(footer.num_columns))
    limits.check("rows", f"{path} (counted from its values, {NUM_POSES * 3 + 1} a row)",
                 leaf_values // (NUM_POSES * 3 + 1))
    try:
        table = pq.read_table(pa.BufferReader(data))
    except Exception as exc:  # noqa: BLE001 - arrow raises several types for bad files
        raise _not_a(path, data, "Parquet", exc) from None
    kv = {k.decode("utf-8", "replace"): v.decode("utf-8", "replace") for k, v in (table.schema.metadata or {}).items()}
    if VERSION_KEY in kv:
        _check_version(path, kv[VERSION_KEY])
    for name in ("token", "poses"):
        if name not in table.column_names:
            raise SubmissionError(f"{path}: no {name!r} column (columns: {', '.join(table.column_names) or 'none'}; "
                                  "expected token, poses)")
    token_type = table.schema.field("token").type
    if pa.types.is_dictionary(token_type):
        token_type = token_type.value_type
    if not (pa.types.is_string(token_type) or pa.types.is_large_string(token_type)):
        raise SubmissionError(f"{path}: column 'token' has type {token_type}, expected string")
    metadata: dict[str, Any] = {}
    for key, value in kv.items():
        if key in _PARQUET_SYSTEM_KEYS or key.startswith("ARROW:"):
            continue
        limits.check("string_chars", f"{path}: metadata {key[:40]!r}", len(value))
        try:
            metadata[key] = json.loads(value)
        except json.JSONDecodeError:
            metadata[key] = value  # a hand-written plain string
    tokens = table.column("token").to_pylist()
    values = table.column("poses").to_pylist()
    poses: dict[str, np.ndarray] = {}
    problems = []
    for row, (token, value) in enumerate(zip(tokens, values)):
        if token is None:
            problems.append(f"row {row}: token is null")
            continue
        poses.setdefault(token, _as_pose_array(value))
    problems += [f"token {t}: {n} rows (duplicate token)" for t, n in Counter(t for t in tokens if t is not None).items()
                 if n > 1]
    return [Submission(poses, _normalise_metadata(metadata), "parquet", path, sha, seed_index, tuple(problems))]


class _PairsDict(dict):
    """A JSON object that remembers which keys it had more than once."""

    duplicates: dict[str, int]


def _pairs(pairs: list[tuple[str, Any]]) -> _PairsDict:
    out = _PairsDict(pairs)
    counts = Counter(k for k, _ in pairs)
    out.duplicates = {k: n for k, n in counts.items() if n > 1}
    return out


def _plain(value: Any) -> Any:
    """JSON values with plain dicts (no :class:`_PairsDict`)."""
    if isinstance(value, dict):
        return {k: _plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_plain(v) for v in value]
    return value


def _read_json(path: Path, data: bytes, sha: str, seed_index: int) -> list[Submission]:
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        raise _not_a(path, data, "JSON") from None
    try:
        doc = json.loads(text, object_pairs_hook=_pairs)
    except RecursionError:
        raise limits.over("depth", f"{path}: JSON nested deeper than Python reads", sys.getrecursionlimit()) from None
    except json.JSONDecodeError as exc:
        what = _looks_like(data)
        if what not in (None, "JSON"):
            raise SubmissionError(f"{path}: not a JSON file (it looks like {what})") from None
        cut = " (truncated?)" if exc.pos >= len(text.rstrip()) else ""
        raise SubmissionError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno}){cut}") from None
    except ValueError as exc:  # e.g. an integer of more than 4300 digits
        raise SubmissionError(f"{path}: not readable JSON ({_one_line(exc)})") from None
    if not isinstance(doc, dict):
        raise SubmissionError(f"{path}: the JSON is {_a(doc)}, expected an object with "
                              f"{VERSION_KEY} and trajectories")
    if VERSION_KEY not in doc:
        raise SubmissionError(f"{path}: no {VERSION_KEY} key (expected {VERSION_KEY}: {SUBMISSION_VERSION})")
    _check_version(path, doc[VERSION_KEY])
    if "trajectories" not in doc:
        raise SubmissionError(f"{path}: no 'trajectories' key (expected an object token -> 8 x [x, y, heading])")
    trajectories = doc["trajectories"]
    if not isinstance(trajectories, dict):
        raise SubmissionError(f"{path}: 'trajectories' is {_a(trajectories)}, expected an object "
                              "token -> 8 x [x, y, heading]")
    limits.check("rows", f"{path}: trajectories", len(trajectories))
    problems = [f"key {k!r}: appears {n} times in the file (duplicate key)" for k, n in doc.duplicates.items()]
    problems += [f"token {t}: appears {n} times in 'trajectories' (duplicate token)"
                 for t, n in trajectories.duplicates.items()]
    poses = {token: _as_pose_array(_plain(value)) for token, value in trajectories.items()}
    metadata = {k: _plain(v) for k, v in doc.items() if k not in (VERSION_KEY, "trajectories")}
    limits.check_value(metadata, f"{path}: metadata")
    return [Submission(poses, _normalise_metadata(metadata), "json", path, sha, seed_index, tuple(problems))]


def _read_pickle(path: Path, data: bytes, sha: str, seed_index: int) -> list[Submission]:
    for magic, what in _MAGIC:  # before unpickling: their bytes can read as pickle opcodes
        if data.startswith(magic):
            raise SubmissionError(f"{path}: not a pickle file (it looks like {what})")
    try:
        doc = safe_pickle.safe_loads(data)
    except (safe_pickle.UnsafePickleError, limits.LimitError) as exc:
        raise SubmissionError(f"{path}: {exc}") from None
    except RecursionError:
        raise limits.over("depth", f"{path}: pickle nested deeper than Python reads", sys.getrecursionlimit()) from None
    except (pickle.UnpicklingError, EOFError) as exc:
        what = _looks_like(data)
        if what not in (None, "a pickle"):
            raise SubmissionError(f"{path}: not a pickle file (it looks like {what})") from None
        if isinstance(exc, EOFError) or "truncated" in str(exc):
            raise SubmissionError(f"{path}: not a readable pickle (truncated: {_one_line(exc) or 'ends early'})") from None
        raise SubmissionError(f"{path}: not a readable pickle ({_one_line(exc)})") from None
    except Exception as exc:  # noqa: BLE001 - a malformed stream can make any constructor raise
        raise SubmissionError(f"{path}: not a readable pickle ({type(exc).__name__}: {_one_line(exc)})") from None
    if not isinstance(doc, dict):
        raise SubmissionError(f"{path}: the pickle holds {_a(doc)}, expected NAVSIM's submission dict "
                              "(team_name, ..., predictions)")
    if "predictions" not in doc:
        raise SubmissionError(f"{path}: no 'predictions' key (NAVSIM's submission.pkl has predictions: a list of "
                              "token -> Trajectory dicts, one per seed)")
    predictions = doc["predictions"]
    if not isinstance(predictions, list):
        raise SubmissionError(f"{path}: 'predictions' is {_a(predictions)}, expected a list of "
                              "token -> Trajectory dicts (one per seed)")
    if not predictions:
        raise SubmissionError(f"{path}: 'predictions' is an empty list (expected one token -> Trajectory dict per seed)")
    limits.check("seeds", f"{path}: 'predictions'", len(predictions))
    for i, seed in enumerate(predictions):
        if not isinstance(seed, dict):
            raise SubmissionError(f"{path}: predictions[{i}] is {_a(seed)}, expected a token -> "
                                  "Trajectory dict")
    for i, seed in enumerate(predictions):
        limits.check("rows", f"{path}: trajectories of predictions[{i}]", len(seed))
    first = set(predictions[0])
    for i, seed in enumerate(predictions[1:], start=1):
        if set(seed) != first:
            extra, lacks = sorted(map(str, set(seed) - first)), sorted(map(str, first - set(seed)))
            diff = "; ".join(f"{len(names)} {what}, e.g. {', '.join(names[:3])}" for what, names in
                             (("tokens more", extra), ("tokens fewer", lacks)) if names)
            raise SubmissionError(
                f"{path}: predictions[{i}] covers other tokens than predictions[0] ({diff}); every seed must cover "
                "the same token set, as NAVSIM's run_merge_submission_pickles requires")
    metadata = _normalise_metadata({k: v for k, v in doc.items() if k != "predictions"})
    limits.check_value(metadata, f"{path}: metadata")
    out = []
    for i, seed in enumerate(predictions):
        poses: dict[str, np.ndarray] = {}
        problems: list[str] = []
        samplings: dict[str, list[str]] = {}
        for token, value in seed.items():
            if not isinstance(token, str):
                problems.append(f"token {token!r}: is {_a(token)}, not a string")
                continue
            if isinstance(value, safe_pickle.PickledTrajectory):
                poses[token] = _as_pose_array(value.poses)
                issue = _sampling_problem(value.trajectory_sampling)
                if issue is not None:
                    samplings.setdefault(issue, []).append(token)
            else:
                poses[token] = _as_pose_array(value)
                problems.append(f"token {token}: prediction is {_a(value)}, expected a NAVSIM Trajectory")
        for issue, tokens in samplings.items():
            problems.append(f"token {tokens[0]}: trajectory_sampling {issue}, expected num_poses={NUM_POSES}, "
                            f"interval_length={INTERVAL_S} s" + (f" (and {len(tokens) - 1} more tokens)"
                                                                  if len(tokens) > 1 else ""))
        out.append(Submission(poses, dict(metadata), "navsim_pickle", path, sha, i, tuple(problems)))
    return out


def _sampling_problem(sampling: Any) -> str | None:
    if sampling is None:
        return None  # NAVSIM's default sampling (8 x 0.5 s) when the field is absent
    if not isinstance(sampling, safe_pickle.PickledTrajectorySampling):
        return f"is {_a(sampling)}, not a nuPlan TrajectorySampling"
    n, interval, horizon = sampling.num_poses, sampling.interval_length, sampling.time_horizon
    try:
        if interval is None and n and horizon is not None:
            interval = float(horizon) / int(n)
        if n is None and interval and horizon is not None:
            n = int(float(horizon) / float(interval))
        good = int(n) == NUM_POSES and abs(float(interval) - INTERVAL_S) < 1e-9
    except (TypeError, ValueError):
        good = False
    return None if good else f"is num_poses={n}, interval_length={interval}"


def _normalise_metadata(metadata: Mapping[str, Any]) -> dict[str, Any]:
    out = dict(metadata)
    if "country / region" in out:  # NAVSIM's key
        region = out.pop("country / region")
        out.setdefault("country", region)
    return out


# ----------------------------------------------------------------------------------- validation
def pose_problem(arr: np.ndarray) -> str | None:
    """What is wrong with one trajectory's poses (one line starting with ``poses``), or None.

    Rules: a real numeric dtype (float or int; not bool, complex, strings or objects); shape
    ``(8, 3)``; finite; ``|x|, |y| <= MAX_ABS_XY_M``; ``|heading| <= pi`` (+1e-6, not wrapped);
    each pose within ``MAX_STEP_M`` of the one before (the first of the ego at the origin).
    """
    kind = arr.dtype.kind
    if arr.ndim == 0 and kind == "O" and arr.item() is None:
        return "poses are null"
    if arr.ndim == 0 and kind == "O":
        return f"poses are {_a(arr.item())}, not an ({NUM_POSES}, 3) array"
    if kind == "O":
        items = list(arr.reshape(-1))
        if any(v is None for v in items):
            return "poses contain null values"
        lengths = sorted({len(v) for v in items if isinstance(v, (list, tuple, np.ndarray))})
        if len(lengths) > 1:
            return f"poses are ragged (rows of lengths {', '.join(map(str, lengths))}), expected {NUM_POSES} rows of 3"
        return "poses have dtype object (mixed or non-numeric values), expected float"
    if kind == "b":
        return "poses have dtype bool (true/false values), expected float"
    if kind == "c":
        return f"poses have dtype {arr.dtype} (complex numbers), expected float"
    if kind in "USa":
        return f"poses have dtype {arr.dtype} (strings), expected float"
    if kind not in "fiu":
        return f"poses have dtype {arr.dtype}, expected float"
    if arr.size == 0:
        return f"poses are empty (shape {arr.shape}), expected ({NUM_POSES}, 3)"
    if arr.ndim == 0:
        return f"poses are a single number, expected ({NUM_POSES}, 3)"
    if arr.ndim == 1:
        return f"poses are 1-D (shape {arr.shape}), expected ({NUM_POSES}, 3) x, y, heading"
    if arr.ndim > 2:
        return f"poses have {arr.ndim} dimensions (shape {arr.shape}), expected ({NUM_POSES}, 3)"
    if arr.shape[1] != 3:
        return f"poses have {arr.shape[1]} columns, expected 3 (x, y, heading)"
    if arr.shape[0] != NUM_POSES:
        return f"{arr.shape[0]} poses, expected {NUM_POSES} ({HORIZON_S:g} s at {INTERVAL_S} s)"
    arr = arr.astype(np.float64)
    bad = ~np.isfinite(arr)
    if bad.any():
        i, j = (int(v) for v in np.argwhere(bad)[0])
        v = arr[i, j]
        what = "NaN" if np.isnan(v) else ("+inf" if v > 0 else "-inf")
        return f"poses contain {what} (first at pose {i}, {_COLUMNS[j]})"
    far = np.abs(arr[:, :2]) > MAX_ABS_XY_M
    if far.any():
        i, j = (int(v) for v in np.argwhere(far)[0])
        return (f"poses: pose {i} has {_COLUMNS[j]} = {arr[i, j]:.1f} m, beyond +-{MAX_ABS_XY_M:g} m of the ego "
                f"({MAX_ABS_XY_M:g} m in {HORIZON_S:g} s is {MAX_ABS_XY_M / HORIZON_S * 3.6:g} km/h)")
    heading = np.abs(arr[:, 2]) > MAX_ABS_HEADING_RAD
    if heading.any():
        i = int(np.argmax(heading))
        return (f"poses: heading {arr[i, 2]:.3f} rad at pose {i} is outside [-pi, pi] (headings are rejected, "
                "not wrapped)")
    xy = np.vstack([np.zeros((1, 2)), arr[:, :2]])
    step = np.hypot(*np.diff(xy, axis=0).T)
    if (step > MAX_STEP_M).any():
        i = int(np.argmax(step > MAX_STEP_M))
        before = "the ego (origin)" if i == 0 else f"pose {i - 1}"
        return (f"poses: pose {i} is {step[i]:.1f} m from {before}, more than {MAX_STEP_M:g} m in {INTERVAL_S} s "
                f"({MAX_STEP_M / INTERVAL_S * 3.6:g} km/h)")
    return None


def metadata_problems(metadata: Mapping[str, Any], fmt: str) -> list[str]:
    """Rules: ``team_name`` a non-empty string (required for NAVSIM pickles, as NAVSIM's server
    needs it; optional in our formats, where the entry is named at submit time); ``authors`` a
    string or a list of non-empty strings; ``email`` a string ``local@domain`` (one ``@``, no
    spaces, a dot in the domain); ``institution``, ``country`` strings. Other keys: anything."""
    out = []
    if "team_name" not in metadata:
        if fmt == "navsim_pickle":
            out.append("metadata team_name: missing (NAVSIM's submission.pkl requires it)")
    elif not isinstance(metadata["team_name"], str) or not metadata["team_name"].strip():
        out.append(f"metadata team_name: {metadata['team_name']!r} is not a non-empty string")
    if "authors" in metadata:
        authors = metadata["authors"]
        if isinstance(authors, (list, tuple)):
            if not all(isinstance(a, str) and a.strip() for a in authors):
                out.append(f"metadata authors: {authors!r} is not a list of non-empty strings")
        elif not isinstance(authors, str):
            out.append(f"metadata authors: is {_a(authors)}, expected a string or a list of strings")
    if "email" in metadata:
        email = metadata["email"]
        if not isinstance(email, str):
            out.append(f"metadata email: is {_a(email)}, expected a string")
        else:
            local, _, domain = email.partition("@")
            if (email.count("@") != 1 or not local or "." not in domain.strip(".") or any(c.isspace() for c in email)):
                out.append(f"metadata email: {email!r} is not an address (local@domain)")
    for key in ("institution", "country"):
        if key in metadata and not isinstance(metadata[key], str):
            out.append(f"metadata {key}: is {_a(metadata[key])}, expected a string")
    return out


def validate(sub: Submission, expected_tokens: Sequence[str], allow_partial: bool = False, *,
             split: str | None = None, known_tokens: Mapping[str, str] | None = None) -> ValidationReport:
    """Check a submission against the tokens of a board's split.

    Args:
        expected_tokens: the board's split tokens (all must be present unless ``allow_partial``,
            with which missing ones are counted in ``n_missing`` and scored 0 by the board).
        split: the board split's name, for messages.
        known_tokens: token -> why it is not a scene of the board (e.g. ``"belongs to split
            trainval, not to split test (the board's)"``), said instead of "unknown token".
    """
    expected = list(dict.fromkeys(expected_tokens))
    expected_set = set(expected)
    known_tokens = known_tokens or {}
    problems = list(sub.read_problems)
    problems += metadata_problems(sub.metadata, sub.format)
    if not sub.poses:
        problems.append("the file holds no trajectories")
    extra = []
    board = f"split {split}" if split else "the board's split"
    for token, arr in sub.poses.items():
        if not isinstance(token, str):
            problems.append(f"token {token!r}: is {_a(token)}, not a string")
            continue
        if token == "" or not token.strip():
            problems.append(f"token {token!r}: empty token")
            extra.append(token)
            continue
        if token not in expected_set:
            extra.append(token)
            problems.append(f"token {token}: {known_tokens.get(token) or f'unknown token (not a scene of {board})'}")
            continue
        problem = pose_problem(arr)
        if problem is not None:
            problems.append(f"token {token}: {problem}")
    missing = tuple(t for t in expected if t not in sub.poses)
    if missing and not allow_partial:
        more = ", ..." if len(missing) > 3 else ""
        problems.append(f"token {missing[0]}: missing ({len(missing)} of the {len(expected)} tokens of {board} are "
                        f"missing: {', '.join(missing[:3])}{more}); submit all, or allow a partial submission "
                        "(missing tokens score 0)")
    return ValidationReport(not problems, problems, len(sub.poses), len(missing), len(extra), missing, tuple(extra),
                            sub.source, sub.seed_index, split)


def _token_origins(data_root: Path, split: str, extra: set[str]) -> dict[str, str]:
    """Why each of the ``extra`` tokens is not a scene of the board: a frame of the board's split
    its scene filter does not select, or a frame of another split."""
    from navsafe.data.loader import SceneLoader, available_splits
    from navsafe.data.scene_filter import SceneFilter

    every_frame = SceneFilter(num_history_frames=1, num_future_frames=0, frame_interval=1, has_route=False)
    out: dict[str, str] = {}
    for other in [split] + [s for s in available_splits(data_root) if s != split]:
        try:
            tokens = SceneLoader(data_root, other, every_frame).tokens()
        except ValueError:
            continue
        for token in extra.intersection(tokens):
            out.setdefault(token, f"a frame of split {split} that the board's scene filter does not select"
                           if other == split else f"belongs to split {other}, not to split {split} (the board's)")
    return out


def load_and_validate(path: str | Path, data_root: str | Path, split: str, scene_filter: Any = None,
                      allow_partial: bool = False, seed_index: int = 0, *,
                      raise_invalid: bool = True) -> tuple[list[Submission], ValidationReport]:
    """Read ``path`` and validate every seed against the tokens of ``split`` under ``data_root``
    (as :class:`navsafe.data.loader.SceneLoader` selects them with ``scene_filter``: a
    :class:`SceneFilter`, a path to a filter YAML, or None for the default).

    Returns the seeds and one report for all of them. Raises :class:`SubmissionError` (one line
    naming the file) when the file cannot be read, and :class:`InvalidSubmission` (its
    ``report`` has every problem) when it fails validation, unless ``raise_invalid`` is False.
    Nothing is stored.
    """
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter

    if isinstance(scene_filter, (str, Path)):
        scene_filter = read_scene_filter(scene_filter)
    subs = read_submission(path, seed_index)
    expected = SceneLoader(data_root, split, scene_filter).tokens()
    expected_set = set(expected)
    extra = {t for s in subs for t in s.poses if isinstance(t, str) and t and t not in expected_set}
    known = _token_origins(Path(data_root), split, extra) if extra else {}
    reports = [validate(s, expected, allow_partial, split=split, known_tokens=known) for s in subs]
    report = _merge(reports)
    if raise_invalid and not report.ok:
        raise InvalidSubmission(report)
    return subs, report


def _merge(reports: list[ValidationReport]) -> ValidationReport:
    """One report for the seeds of a file: a problem every seed has once, others per seed."""
    if len(reports) == 1:
        return reports[0]
    common = set(reports[0].problems).intersection(*(r.problems for r in reports[1:]))
    problems = list(dict.fromkeys(p for r in reports for p in r.problems if p in common))
    problems += [f"seed {r.seed_index}: {p}" for r in reports for p in r.problems if p not in common]
    first = reports[0]  # seeds cover the same token set (read_submission checks)
    return ValidationReport(not problems, problems, first.n_tokens, first.n_missing, first.n_extra, first.missing,
                            first.extra, first.source, first.seed_index, first.split, len(reports))
