"""Per-token results of a run: a crash-safe journal, the Parquet table and the JSON manifest.

Layout of a run folder (``--out runs/NAME``)::

    journal.jsonl      one JSON object per finished token, appended and flushed at once
    results.parquet    the per-token table (schema :data:`RESULT_SCHEMA`), written at the end
    trajectories.parquet  token, poses: each valid token's trajectory as the agent gave it
    manifest.json      package version, git hash, config hash, filter, counts, data label

A killed run keeps every journal line it flushed; restarted with the same configuration it skips
those tokens and ends with the same table. A truncated last journal line (killed mid-write) is
ignored and that token is simply run again.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import subprocess
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pyarrow as pa
import pyarrow.parquet as pq

from navsafe.errors import NavsafeError
from navsafe.pdms.states import RESULT_COLUMNS

SUBSCORES: tuple[str, ...] = RESULT_COLUMNS[:6]
"""NAVSIM v1.1 ``PDMResults`` columns, in NAVSIM's order (the score is our ``pdms`` column)."""
#: the one order subscores are shown in, in every table and report: NC, DAC, DDC, EP, TTC, C
DISPLAY_ORDER: tuple[str, ...] = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                                  "ego_progress", "time_to_collision_within_bound", "comfort")
SHORT_NAMES: dict[str, str] = {
    "no_at_fault_collisions": "NC", "drivable_area_compliance": "DAC", "ego_progress": "EP",
    "time_to_collision_within_bound": "TTC", "comfort": "C", "driving_direction_compliance": "DDC", "pdms": "PDMS",
}

RESULT_SCHEMA = pa.schema(
    [pa.field("token", pa.string(), nullable=False), pa.field("log_name", pa.string())]
    + [pa.field(name, pa.float64()) for name in (*SUBSCORES, "pdms", "progress_raw_m")]
    + [pa.field("valid", pa.bool_(), nullable=False), pa.field("error", pa.string())]
)

JOURNAL = "journal.jsonl"
RESULTS = "results.parquet"
MANIFEST = "manifest.json"
TRAJECTORIES = "trajectories.parquet"
#: The journal row key holding a valid row's poses (not a results column).
POSES_KEY = "poses"


class RunFolderError(NavsafeError):
    """A run folder that cannot be resumed (another configuration, unreadable files)."""


def invalid_row(token: str, log_name: str | None, reason: str) -> dict[str, Any]:
    """The row of a token whose agent output (or scoring) failed: NaN scores, ``valid = False``."""
    row: dict[str, Any] = {"token": token, "log_name": log_name, "valid": False, "error": reason}
    for name in (*SUBSCORES, "pdms", "progress_raw_m"):
        row[name] = math.nan
    return row


@dataclass
class Journal:
    """Append-only JSON-lines journal of finished tokens, tagged with the run's config hash."""

    path: Path
    config_hash: str

    def load(self) -> dict[str, dict[str, Any]]:
        """Rows already finished under this config; raises if the journal belongs to another."""
        rows: dict[str, dict[str, Any]] = {}
        if not self.path.exists():
            return rows
        with self.path.open("r", encoding="utf-8") as fh:
            for line in fh:
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    continue  # a line cut by a crash: that token runs again
                if rec.get("config_hash") != self.config_hash:
                    raise RunFolderError(
                        f"{self.path}: holds results of another configuration (config hash "
                        f"{rec.get('config_hash')} != {self.config_hash}); use a new --out or --overwrite"
                    )
                rows[rec["row"]["token"]] = rec["row"]
        return rows

    def record_all(self, rows: Iterable[Mapping[str, Any]], done: dict[str, dict[str, Any]], failure_key: str,
                   progress: Callable[[int, int, str], None] | None = None, total: int = 0) -> list[Mapping[str, Any]]:
        """Journal each finished row (and put it in ``done`` by token) as it arrives; rows carrying
        ``failure_key`` (an infrastructure failure, not a result) are not journaled but returned,
        so the caller can stop the run and the next run retries them. ``progress(i, total, token)``
        after every row."""
        failed = []
        for i, row in enumerate(rows):
            if failure_key in row:
                failed.append(row)
                continue
            self.append(row)
            done[row["token"]] = row
            if progress is not None:
                progress(i + 1, total, row["token"])
        return failed

    def append(self, row: Mapping[str, Any]) -> None:
        clean = {k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()}
        line = json.dumps({"config_hash": self.config_hash, "row": clean}, sort_keys=True)
        with self.path.open("ab") as fh:
            if fh.tell() > 0 and not getattr(self, "_ends_clean", False):
                # a line cut by a kill has no newline: end it, so it cannot swallow this row
                with self.path.open("rb") as rd:
                    rd.seek(-1, os.SEEK_END)
                    if rd.read(1) != b"\n":
                        fh.write(b"\n")
            fh.write(line.encode("utf-8") + b"\n")
            fh.flush()
        self._ends_clean = True


#: prefix of the per-token columns an agent adds (its ``last_extras``, e.g. ``agent_uncertainty``)
AGENT_COLUMN_PREFIX = "agent_"
#: NAVSIM v2's columns of a run with ``--score epdms``: ``epdms`` and ``epdms_<subscore>``
EPDMS_COLUMN_PREFIX = "epdms"


def rows_to_table(rows: Iterable[Mapping[str, Any]]) -> pa.Table:
    """The rows as a table of :data:`RESULT_SCHEMA`, plus one float64 column for every
    ``agent_*`` and ``epdms*`` key any row has (NaN where a row lacks it), sorted by name."""
    rows = list(rows)
    extra = sorted({k for row in rows for k in row
                    if k.startswith(AGENT_COLUMN_PREFIX) or k.startswith(EPDMS_COLUMN_PREFIX)})
    schema = pa.schema(list(RESULT_SCHEMA) + [pa.field(name, pa.float64()) for name in extra])
    cols: dict[str, list[Any]] = {f.name: [] for f in schema}
    for row in rows:
        for name in cols:
            v = row.get(name)
            if v is None and schema.field(name).type == pa.float64():
                v = math.nan
            cols[name].append(v)
    return pa.table(cols, schema=schema)


def trajectories_table(rows: Iterable[Mapping[str, Any]]) -> pa.Table:
    """``token, poses``: each valid row's trajectory as the agent gave it, ``poses`` a list of
    ``[x, y, heading]`` (rear axle, ego frame at the current frame, 0.5 s apart); rows without one
    (invalid, or journaled by a navsafe that did not keep them) are left out."""
    tokens, poses = [], []
    for row in rows:
        if row.get(POSES_KEY) is not None:
            tokens.append(row["token"])
            poses.append(row[POSES_KEY])
    return pa.table({"token": pa.array(tokens, pa.string()),
                     "poses": pa.array(poses, pa.list_(pa.list_(pa.float64(), 3)))})


def read_trajectories(run_dir: str | Path) -> dict[str, Any]:
    """``token -> (K, 3) float64`` poses of a finished run ({} for runs without ``trajectories.parquet``)."""
    import numpy as np

    path = Path(run_dir) / TRAJECTORIES
    if not path.exists():
        return {}
    table = pq.read_table(path).to_pydict()
    return {t: np.asarray(p, dtype=np.float64) for t, p in zip(table["token"], table["poses"])}


def write_table(path: Path, table: pa.Table) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    pq.write_table(table, tmp)
    tmp.replace(path)
    return path


def read_results(run_dir: str | Path):
    """The per-token table of a finished run as a pandas DataFrame."""
    path = Path(run_dir) / RESULTS
    if not path.exists():
        raise RunFolderError(f"{path}: no results table (run not finished?)")
    return pq.read_table(path).to_pandas()


def write_json(path: Path, data: Mapping[str, Any]) -> Path:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True, default=str) + "\n")
    tmp.replace(path)
    return path


def stable_hash(data: Any) -> str:
    """sha256 (first 16 hex) of the canonical JSON of ``data``."""
    return hashlib.sha256(json.dumps(data, sort_keys=True, default=str).encode()).hexdigest()[:16]


def git_hash() -> str | None:
    """The commit of the navsafe checkout, if it is one (None for an installed wheel)."""
    root = Path(__file__).resolve().parents[2]
    try:
        out = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, timeout=5).stdout.strip()
    return out.stdout.strip() + ("-dirty" if dirty else "")
