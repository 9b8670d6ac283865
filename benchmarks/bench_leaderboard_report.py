"""Time of `navsafe leaderboard report` for a board of E entries on a navtest-sized split.

Usage::

    .venv/bin/python benchmarks/bench_leaderboard_report.py [--entries 10] [--seeds 3] [--tokens 12146]

Writes a board in the layout of ``leaderboard.board`` with synthetic per-token results (each
entry's PDMS a random draw; 2 % of the tokens in the ten categories, as navtest's share of
navsafe frames), then times ``build_report`` (statistics: means, std over seeds, bootstrap
intervals) and ``write_report`` for md, csv, tex and html without the failure gallery (its
thumbnails need real scenes: about 0.7 s each, drawn once and cached). The board is scored by
nothing: only the report's cost is measured.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

CATEGORIES = ["Roundabout", "Yellow light", "Exit ramp", "Unprotected left", "Enter ramp", "Uncommon traffic sign",
              "Overtaking with lane change", "No lane area", "Bad weather", "Yielding"]
SUBSCORES = ["no_at_fault_collisions", "drivable_area_compliance", "ego_progress", "time_to_collision_within_bound",
             "comfort", "driving_direction_compliance"]


def make_board(root: Path, entries: int, seeds: int, n_tokens: int, rng: np.random.Generator) -> None:
    tokens = [f"{i:016x}" for i in range(n_tokens)]
    cats = np.where(rng.random(n_tokens) < 0.02, rng.choice(CATEGORIES, n_tokens), "ordinary")
    root.mkdir(parents=True)
    (root / "board.json").write_text(json.dumps({"name": "bench", "data_root": str(root), "split": "test",
                                                 "split_hash": "bench", "pdms_config": "bench",
                                                 "synthetic_label": None, "n_tokens": n_tokens}))
    pd.DataFrame({"token": tokens, "category": cats}).to_csv(root / "categories.csv", index=False)
    for e in range(entries):
        skill = rng.uniform(0.5, 0.9)
        for s in range(seeds if e else 1):
            folder = root / "entries" / f"planner{e:02d}" / f"seed-{s}"
            folder.mkdir(parents=True)
            sub = {c: (rng.random(n_tokens) < skill + 0.08).astype(float) for c in SUBSCORES[:2]}
            sub.update({c: np.clip(rng.normal(skill, 0.2, n_tokens), 0, 1) for c in SUBSCORES[2:]})
            pdms = sub[SUBSCORES[0]] * sub[SUBSCORES[1]] * sub["ego_progress"]
            pd.DataFrame({"token": tokens, "log_name": [f"log{i // 40}" for i in range(n_tokens)], "valid": True,
                          "pdms": pdms, "error": None, **sub}).to_parquet(folder / "results.parquet")
            (folder / "manifest.json").write_text("{}")
            (folder / "entry.json").write_text(json.dumps({"name": f"planner{e:02d}", "seed": s, "stale": False}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--entries", type=int, default=10)
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--tokens", type=int, default=12146)
    args = ap.parse_args()

    from leaderboard.board import load_board
    from leaderboard.report import build_report, write_report

    with tempfile.TemporaryDirectory() as tmp:
        board = Path(tmp) / "board"
        make_board(board, args.entries, args.seeds, args.tokens, np.random.default_rng(0))
        t0 = time.perf_counter()
        b = load_board(board)
        t1 = time.perf_counter()
        report = build_report(b)
        t2 = time.perf_counter()
        write_report(report, Path(tmp) / "out", ("md", "csv", "tex", "html"), gallery_k=0)
        t3 = time.perf_counter()
    print(f"machine: {platform.machine()}, {platform.processor() or '?'}")
    print(f"{args.entries} entries ({args.seeds} seeds each but the first), {args.tokens} tokens: load {t1 - t0:.1f} s, "
          f"statistics {t2 - t1:.1f} s, write md+csv+tex+html with plots {t3 - t2:.1f} s, total {t3 - t0:.1f} s")


if __name__ == "__main__":
    main()
