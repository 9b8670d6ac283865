"""A leaderboard's folder and what reports read from it.

Layout of a board ``B/``::

    B/board.json                 name, data_root, split, scene_filter (path + sha256), split_hash
                                 (sha256 of the sorted token list), categories file sha256,
                                 pdms_config hash, navsafe version, synthetic label (or null)
    B/categories.csv             token, category (the category names of the board's split;
                                 'ordinary' = not in a navsafe category; older boards'
                                 'none' / '(uncategorised)' / missing read as ordinary)
    B/entries/<name>/seed-<n>/   one evaluation of one submission: a `navsafe eval` run folder
        results.parquet          per-token scores (navsafe.evaluate.results.RESULT_SCHEMA)
        trajectories.parquet     token, poses (K x [x, y, heading], ego frame, 0.5 s)
        manifest.json            the eval run's manifest
        entry.json               name, seed, kind (agent | trajectories | navsim_pickle),
                                 source (agent spec or submitted file path), submission_sha256,
                                 split_hash, pdms_config, navsafe_version, date, stale (bool),
                                 stale_reason, missing_tokens (partial submissions: scored 0)

An entry is *stale* when the board's split hash or the scorer's config hash differ from those it
was scored with; reports leave stale entries out and say so, instead of mixing them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pandas as pd

from navsafe.categories import LEGACY_ORDINARY, ORDINARY, normalise
from navsafe.errors import NavsafeError

BOARD_FILE = "board.json"
CATEGORIES_FILE = "categories.csv"
ENTRIES = "entries"
ENTRY_FILE = "entry.json"
#: Category values that mean "not in a navsafe category" (navsafe.categories.is_ordinary decides;
#: kept for old imports).
NOT_A_CATEGORY = (ORDINARY, *LEGACY_ORDINARY)


class BoardError(NavsafeError):
    """A board folder that cannot be read (one line naming the file)."""


@dataclass(frozen=True)
class EntryRun:
    """One seed of one entry."""

    name: str
    seed: int
    folder: Path
    results: pd.DataFrame  # results.parquet as read, one row per token
    entry: dict[str, Any]  # entry.json
    manifest: dict[str, Any]  # the eval run's manifest.json

    @property
    def stale(self) -> bool:
        return bool(self.entry.get("stale", False))


@dataclass(frozen=True)
class Board:
    path: Path
    info: dict[str, Any]  # board.json
    categories: dict[str, str]  # token -> category name
    entries: dict[str, list[EntryRun]] = field(default_factory=dict)  # name -> runs sorted by seed (not stale)
    stale: dict[str, list[EntryRun]] = field(default_factory=dict)  # name -> stale runs

    @property
    def synthetic_label(self) -> str | None:
        return self.info.get("synthetic_label")

    @property
    def data_root(self) -> Path:
        return Path(self.info["data_root"])


def _json(path: Path) -> dict[str, Any]:
    from navsafe.user_files import read_json

    if not path.is_file():
        raise BoardError(f"{path}: missing")
    return read_json(path, "board file")


def load_board(path: str | Path) -> Board:
    """Read a board folder: its info, categories and every entry run (stale ones apart)."""
    path = Path(path)
    if not (path / BOARD_FILE).is_file():
        raise BoardError(f"{path}: not a leaderboard (no {BOARD_FILE}; make one with `navsafe leaderboard submit`)")
    info = _json(path / BOARD_FILE)
    cats_path = path / CATEGORIES_FILE
    categories: dict[str, str] = {}
    if cats_path.is_file():
        frame = pd.read_csv(cats_path, dtype=str)
        categories = {str(t): normalise(c) for t, c in zip(frame["token"], frame["category"])}
    entries: dict[str, list[EntryRun]] = {}
    stale: dict[str, list[EntryRun]] = {}
    root = path / ENTRIES
    for seed_dir in sorted(root.glob("*/seed-*")) if root.is_dir() else []:
        if not (seed_dir / ENTRY_FILE).is_file() or not (seed_dir / "results.parquet").is_file():
            continue  # an entry still being scored (or one that failed): not on the board
        entry = _json(seed_dir / ENTRY_FILE)
        manifest = _json(seed_dir / "manifest.json") if (seed_dir / "manifest.json").is_file() else {}
        run = EntryRun(str(entry["name"]), int(entry["seed"]), seed_dir, pd.read_parquet(seed_dir / "results.parquet"),
                       entry, manifest)
        (stale if run.stale else entries).setdefault(run.name, []).append(run)
    for d in (entries, stale):
        for runs in d.values():
            runs.sort(key=lambda r: r.seed)
    return Board(path, info, categories, entries, stale)
