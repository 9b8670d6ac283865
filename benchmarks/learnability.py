"""Can a learned planner shortcut the world's categories? Trains the Ego Status MLP and the
Hydra-style scorer on a world's filtered navtrain and scores them on navtest: category tokens
against ordinary ones, per category, beside constant velocity, PDM-Closed and the vocabulary
oracle (the best vocabulary trajectory by its true PDMS: the scenes are solvable).

Usage::

    .venv/bin/python benchmarks/learnability.py --world W [--models ego_status_mlp hydra]
        [--seeds 0 1 2] [--workers 2] [--out DIR]

Everything goes through navsafe's commands (``centaur targets``, ``centaur train``, ``eval``):
targets on navtrain (hydra) and on navtest (for the oracle), training with the ``mini`` preset's
epochs (fixed before this benchmark existed; nothing here is chosen on navtest), evaluation on
navtest and on navval (the validation split, reported beside it). Writes ``OUT/learnability.md``
with the goals of the world issue:

* Ego Status MLP <= 35 on category tokens, <= 50 in every category (paper: 24.1; 8.8-37.7);
* Hydra: category-token PDMS <= 0.75 x its ordinary-token PDMS (paper: 56.5 / 90.3 = 0.63);
* vocabulary oracle >= 95 on category tokens.
Resumable: finished targets, checkpoints and runs are kept (rerun the same command).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

NAVSAFE = [sys.executable, "-m", "navsafe.cli"]


def _run(args: list[str], log: Path) -> None:
    t0 = time.perf_counter()
    print(f"$ navsafe {' '.join(args)}", flush=True)
    with log.open("a") as fh:
        proc = subprocess.run(NAVSAFE + args, stdout=fh, stderr=subprocess.STDOUT)
    if proc.returncode != 0:
        raise SystemExit(f"navsafe {' '.join(args)} failed (exit {proc.returncode}); see {log}")
    print(f"  done in {time.perf_counter() - t0:.0f} s", flush=True)


def _eval(world: Path, agent: str, split: str, out: Path, workers: int, log: Path, args: list[str] = ()) -> Path:
    run = out / "runs" / split / (agent + "".join(f"-{a.split('=')[-1].rsplit('/', 1)[-1]}" for a in args))
    if not (run / "results.parquet").exists():
        extra = [x for a in args for x in ("--agent-arg", a)]
        from navsafe.data.root import SPLIT_LOGS

        _run(["eval", "--agent", agent, "--data-root", str(world), "--split", SPLIT_LOGS[split],
              "--filter", str(world / "scene_filters" / f"{split}.yaml"), "--out", str(run), "--workers", str(workers), *extra], log)
    return run


def _oracle(targets: Path):
    """Per token the PDMS of the best vocabulary trajectory (the targets' max)."""
    import pandas as pd

    from centaur.targets import COLUMNS, Targets

    store = Targets(targets)
    k = COLUMNS.index("PDMS")
    return pd.DataFrame([{"token": t, "pdms": float(np.max(store.load(t)[:, k]))} for t in store.tokens])


def summarise(results, cats: dict[str, str]) -> dict:
    from navsafe.categories import is_ordinary

    df = results.copy()
    df["pdms"] = df["pdms"].fillna(0.0)
    df["category"] = df["token"].map(cats)
    ordinary = df["category"].map(is_ordinary)
    per_cat = {c: 100 * float(g["pdms"].mean()) for c, g in df[~ordinary].groupby("category")}
    return {"category": 100 * float(df.loc[~ordinary, "pdms"].mean()) if (~ordinary).any() else float("nan"),
            "ordinary": 100 * float(df.loc[ordinary, "pdms"].mean()) if ordinary.any() else float("nan"),
            "per_category": per_cat, "n_category": int((~ordinary).sum()), "n": len(df)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--world", type=Path, required=True)
    ap.add_argument("--models", nargs="+", default=["ego_status_mlp", "hydra"])
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=None)
    a = ap.parse_args()
    import pandas as pd

    from navsafe.data.root import DataRoot

    world = a.world
    out = a.out or world.parent / "learnability"
    out.mkdir(parents=True, exist_ok=True)
    log = out / "commands.log"
    cats = DataRoot(world).token_categories() or {}
    timings: dict[str, float] = {}
    rows: dict[str, dict] = {}
    splits = ("navtest", "navval")
    for split in splits:
        for agent in ("constant_velocity", "pdm_closed"):
            rows[f"{agent} ({split})"] = summarise(pd.read_parquet(_eval(world, agent, split, out, a.workers, log)
                                                                   / "results.parquet"), cats)
    for model in a.models:
        if model == "hydra":
            _hydra_targets(world, out, a.workers, log, timings, rows, cats)
        _train_and_eval(model, world, out, a.seeds, a.workers, log, timings, rows, splits,
                        report=lambda: write_report(out, world, rows, a.models, a.seeds, timings))


def _hydra_targets(world, out, workers, log, timings, rows, cats) -> None:
    """Targets on navtrain (hydra's training data) and navtest (the oracle row)."""
    for split, name in (("navtrain", "targets_train"), ("navtest", "targets_test")):
        target_dir = out / name
        if not (target_dir / "manifest.json").exists():
            t0 = time.perf_counter()
            _run(["centaur", "targets", "--data-root", str(world), "--split", "trainval" if split != "navtest" else "test",
                  "--filter", str(world / "scene_filters" / f"{split}.yaml"), "--out", str(target_dir),
                  "--workers", str(workers)], log)
            timings[f"targets {split}"] = time.perf_counter() - t0
    rows["vocabulary oracle (navtest)"] = summarise(_oracle(out / "targets_test"), cats)


def _train_and_eval(model, world, out, seeds, workers, log, timings, rows, splits, report=lambda: None) -> None:
    import pandas as pd

    from navsafe.data.root import DataRoot

    cats = DataRoot(world).token_categories() or {}
    for seed in seeds:
        ckpt = out / "models" / f"{model}-s{seed}"
        if not (ckpt / "model.pt").exists():
            t0 = time.perf_counter()
            extra = ["--targets", str(out / "targets_train")] if model == "hydra" else []
            _run(["centaur", "train", "--model", model, "--data-root", str(world), "--split", "trainval",
                  "--filter", str(world / "scene_filters" / "navtrain.yaml"), "--out", str(ckpt),
                  "--seed", str(seed), "--workers", str(workers), *extra], log)
            timings[f"train {model} s{seed}"] = time.perf_counter() - t0
        for split in splits:
            run = _eval(world, model, split, out, workers, log, [f"checkpoint={ckpt}"])
            rows[f"{model} s{seed} ({split})"] = summarise(pd.read_parquet(run / "results.parquet"), cats)
        report()  # after every seed: a stopped run still leaves its table


def write_report(out: Path, world: Path, rows: dict, models: list[str], seeds: list[int], timings: dict) -> None:
    from navsafe.categories import navsafe_categories
    from navsafe.data.root import DataRoot

    codes = {c.name: c.code for c in navsafe_categories()}
    order = [c.name for c in navsafe_categories()]
    label = DataRoot(world).synthetic_label() or ""
    lines = [f"# Learnability of the world's categories\n\n{label}\n\nworld: `{world}`\n",
             "| planner (split) | category tokens | ordinary tokens | ratio | " + " | ".join(codes[c] for c in order) + " |",
             "|---|---|---|---|" + "---|" * len(order)]
    for name, r in rows.items():
        ratio = r["category"] / r["ordinary"] if r["ordinary"] else float("nan")
        lines.append(f"| {name} | {r['category']:.1f} ({r['n_category']}) | {r['ordinary']:.1f} ({r['n'] - r['n_category']}) | "
                     f"{ratio:.2f} | " + " | ".join(f"{r['per_category'].get(c, float('nan')):.1f}" for c in order) + " |")
    lines.append("")
    for model in models:
        for split in ("navtest", "navval"):
            sel = [rows[f"{model} s{s} ({split})"] for s in seeds if f"{model} s{s} ({split})" in rows]
            if not sel:
                continue
            cat = np.array([r["category"] for r in sel])
            ordi = np.array([r["ordinary"] for r in sel])
            worst = {c: np.mean([r["per_category"].get(c, np.nan) for r in sel]) for c in order}
            worst = {c: v for c, v in worst.items() if v == v}
            lines.append(f"- {model} on {split}, {len(sel)} seeds: category tokens {cat.mean():.1f} +- {cat.std():.1f}, "
                         f"ordinary {ordi.mean():.1f} +- {ordi.std():.1f}, ratio {(cat / ordi).mean():.2f}; highest category "
                         + (f"{codes[max(worst, key=worst.get)]} {max(worst.values()):.1f}" if worst else "-"))
    if timings:
        lines.append("\ntimings: " + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()))
    (out / "learnability.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
