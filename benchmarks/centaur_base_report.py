"""Issue 9's measured report: the scoring planner and the baselines per category on one world.

Usage::

    .venv/bin/python benchmarks/centaur_base_report.py --data-root W --out report.md \\
        --run human=RUN --run constant_velocity=RUN --run pdm_closed=RUN \\
        --run hydra=RUN_S0 --run hydra=RUN_S1 --run hydra=RUN_S2 --run ego_status_mlp=RUN \\
        [--oracle TARGETS_OF_THE_TEST_SPLIT] [--model models/hydra-s0 ...]

Every ``--run NAME=DIR`` is a ``navsafe eval`` run folder (``results.parquet``); a name given
several times is several seeds of one planner and is reported as mean +- std (sample std, ddof 1)
over them, per category. ``--oracle`` is a ``navsafe centaur targets`` folder computed on the
*same* test tokens: its per-token best vocabulary PDMS is the ceiling of any scoring planner on
that vocabulary. ``--model`` folders add their training time and final losses (from
``config.json`` / ``losses.json``). Writes Markdown (and a CSV beside it); prints it too.
"""

from __future__ import annotations

import argparse
import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pandas as pd


def _table(results: pd.DataFrame, categories: dict[str, str] | None) -> pd.DataFrame:
    from navsafe.evaluate.categories import category_table

    return category_table(results, categories)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data-root", type=Path, required=True)
    ap.add_argument("--run", action="append", default=[], metavar="NAME=DIR")
    ap.add_argument("--oracle", type=Path, default=None)
    ap.add_argument("--model", action="append", default=[], type=Path)
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()

    from navsafe.evaluate.run import world_categories
    from navsafe.world.labels import synthetic_label

    categories = world_categories(args.data_root)
    runs: dict[str, list[Path]] = defaultdict(list)
    for spec in args.run:
        name, _, folder = spec.partition("=")
        if not folder:
            raise SystemExit(f"--run {spec!r}: expected NAME=DIR")
        runs[name].append(Path(folder))
    tokens_ref: set[str] | None = None
    pdms: dict[str, pd.DataFrame] = {}
    for name, folders in runs.items():
        per_seed = []
        for folder in folders:
            res = pd.read_parquet(folder / "results.parquet")
            toks = set(res["token"])
            if tokens_ref is None:
                tokens_ref = toks
            elif toks != tokens_ref:
                raise SystemExit(f"{folder}: scores {len(toks)} tokens, not the same as the other runs ({len(tokens_ref)})")
            per_seed.append(_table(res, categories)["pdms"] * 100.0)
        pdms[name] = pd.concat(per_seed, axis=1)
    counts = _table(pd.read_parquet(next(iter(runs.values()))[0] / "results.parquet"), categories)["n_tokens"]
    if args.oracle is not None:
        oracle = pd.read_parquet(args.oracle / "oracle.parquet")
        missing = tokens_ref - set(oracle["token"]) if tokens_ref else set()
        if missing:
            raise SystemExit(f"{args.oracle}: no oracle for {len(missing)} of the runs' tokens")
        o = oracle[oracle["token"].isin(tokens_ref)] if tokens_ref else oracle
        fake = pd.DataFrame({"token": o["token"], "log_name": "", "valid": True, "pdms": o["best_pdms"]})
        for c in ("NC", "DAC", "DDC", "TTC", "EP", "C"):
            fake[c] = np.nan
        table = fake.assign(category=fake["token"].map(categories or {}).fillna("ordinary"))
        per = table.groupby("category")["pdms"].mean() * 100.0
        per["overall"] = table["pdms"].mean() * 100.0
        pdms["vocabulary oracle"] = per.to_frame()

    rows = list(counts.index)
    cols = list(pdms)
    lines = []
    label = synthetic_label(args.data_root)
    if label:
        lines.append(f"_{label}_\n")
    lines.append("Mean PDMS (%) per category; several runs of a planner (seeds) as mean +- std.\n")
    lines.append("| category | " + " | ".join(f"{c} ({pdms[c].shape[1]})" if pdms[c].shape[1] > 1 else c for c in cols)
                 + " | tokens |")
    lines.append("|---" * (len(cols) + 2) + "|")
    csv_rows = []
    for r in rows:
        cells = []
        for c in cols:
            v = pdms[c].loc[r].to_numpy(dtype=float) if r in pdms[c].index else np.array([np.nan])
            if len(v) > 1:
                cells.append(f"{v.mean():.1f} +- {v.std(ddof=1):.1f}")
            else:
                cells.append(f"{v[0]:.1f}")
            csv_rows.append({"category": r, "planner": c, "mean": float(np.mean(v)),
                             "std": float(np.std(v, ddof=1)) if len(v) > 1 else np.nan, "n_seeds": len(v),
                             "per_seed": json.dumps([round(float(x), 3) for x in v])})
        lines.append(f"| {r} | " + " | ".join(cells) + f" | {int(counts.loc[r])} |")
    if args.model:
        lines.append("\nTraining (from each checkpoint's config.json / losses.json):\n")
        lines.append("| checkpoint | model | seed | epochs | train tokens | features s | training s | s per epoch | final total loss |")
        lines.append("|---|---|---|---|---|---|---|---|---|")
        for m in args.model:
            cfg = json.loads((m / "config.json").read_text())
            history = json.loads((m / "losses.json").read_text()) if (m / "losses.json").exists() else []
            t = cfg.get("timing_s") or {}
            per_epoch = float(np.mean(t["epochs"])) if t.get("epochs") else float("nan")
            final = history[-1]["total"] if history else float("nan")
            lines.append(f"| {m.name} | {cfg.get('model')} | {cfg.get('seed')} | {len(history)} | {cfg.get('n_tokens')} | "
                         f"{t.get('features', float('nan')):.0f} | {t.get('training', float('nan')):.0f} | "
                         f"{per_epoch:.0f} | {final:.4f} |")
    text = "\n".join(lines) + "\n"
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(text)
    pd.DataFrame(csv_rows).to_csv(args.out.with_suffix(".csv"), index=False)
    print(text)


if __name__ == "__main__":
    main()
