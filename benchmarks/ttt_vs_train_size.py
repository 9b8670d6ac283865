"""Does test-time training help more when the base planner learned from less? TTT's gain (Centaur
minus Hydra, paired by token) against the training-set size and against the base planner's PDMS.

Usage::

    .venv/bin/python benchmarks/ttt_vs_train_size.py --world W --targets T_TRAIN --val-targets T_VAL
        --choices V/choices.json [--fractions 0.25 0.5 1.0] [--full-model M] [--workers 2] [--out DIR]
        [--navtrain-world W2 --navtrain-targets T2 --navtrain-val-targets V2 [--navtrain-epochs N]]

For each fraction f of navtrain's *logs* (the first f of them in a fixed shuffled order, seed 0,
so a smaller set is a subset of a larger one), hydra is trained with the mini preset and early
stopping on navval (``--epochs 30 --patience 4``, as ``reproduce --epochs 30`` trains it; ``--full-model``
reuses a checkpoint for f = 1), then Hydra and Centaur are run once on navtest with the settings
chosen on navval (``--choices``: ``navsafe centaur validate``'s file; nothing is chosen here).
``--navtrain-world`` adds one more size: a world of the ``navtrain`` preset (about six times the
mini navtrain; it has no navtest of its own), hydra trained on all of its navtrain and
early-stopped on its own navval, then run on ``--world``'s navtest like the others (the same
generator, another seed: the same distribution, no token shared).
Writes ``OUT/ttt_vs_train_size.md`` (gain per size with its by-log 95 % interval, overall and on
the category tokens; the gain per category beside the base PDMS there) and
``OUT/ttt_vs_train_size.png``. Resumable: finished checkpoints and runs are kept.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from learnability import _run  # noqa: E402 - the benchmarks' one way to run a navsafe command and log it


def _subset_filter(world: Path, fraction: float, out: Path) -> tuple[Path, int, int]:
    """A navtrain filter of the first ``fraction`` of its logs (fixed shuffle): path, logs, tokens."""
    import dataclasses

    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter, write_scene_filter

    base = read_scene_filter(world / "scene_filters" / "navtrain.yaml")
    loader = SceneLoader(world, "trainval", base)
    tokens = loader.tokens()
    log_of = {t: loader.log_of(t) for t in tokens}
    logs = sorted(set(log_of.values()))
    order = [logs[i] for i in np.random.default_rng(0).permutation(len(logs))]
    keep = set(order[: max(1, round(fraction * len(logs)))])
    picked = tuple(t for t in tokens if log_of[t] in keep)
    out.mkdir(parents=True, exist_ok=True)
    path = out / f"navtrain_{fraction:g}.yaml"
    write_scene_filter(path, dataclasses.replace(base, tokens=picked, log_names=tuple(sorted(keep))))
    return path, len(keep), len(picked)


def _world_seed(world: Path) -> str:
    """The seed a synthetic world was generated with (its marker), or "?"."""
    from navsafe.data.root import DataRoot

    return str((DataRoot(world).marker() or {}).get("seed", "?"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--world", type=Path, required=True)
    ap.add_argument("--targets", type=Path, required=True, help="targets of the whole filtered navtrain")
    ap.add_argument("--val-targets", type=Path, required=True, help="targets of navval")
    ap.add_argument("--choices", type=Path, required=True, help="choices.json of `navsafe centaur validate`")
    ap.add_argument("--fractions", type=float, nargs="+", default=[0.25, 0.5, 1.0])
    ap.add_argument("--full-model", type=Path, help="a hydra checkpoint trained on all of navtrain (f = 1)")
    ap.add_argument("--navtrain-world", type=Path, help="a world of the navtrain preset: one more, larger size")
    ap.add_argument("--navtrain-targets", type=Path, help="targets of that world's filtered navtrain")
    ap.add_argument("--navtrain-val-targets", type=Path, help="targets of that world's navval")
    ap.add_argument("--navtrain-epochs", type=int, default=30,
                    help="most epochs for the navtrain-preset training (early stopping, patience 4, as the others)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("ttt_vs_train_size"))
    a = ap.parse_args(argv)
    import pandas as pd

    from centaur.validation import read_choices, ttt_kwargs
    from navsafe.data.root import DataRoot
    from navsafe.evaluate.stats import paired_difference, scores_by_token

    choices = read_choices(a.choices)
    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    log = out / "commands.log"
    world = a.world
    val = world / "scene_filters" / "navval.yaml"
    test = world / "scene_filters" / "navtest.yaml"
    chosen = {**ttt_kwargs(choices), "tau": f"{choices['tau']:g}"}
    base_kw = {"clusters": chosen["clusters"], "temperature": chosen["temperature"], "tau": chosen["tau"]}
    categories = DataRoot(world).token_categories()
    if a.navtrain_world and not (a.navtrain_targets and a.navtrain_val_targets):
        ap.error("--navtrain-world needs --navtrain-targets and --navtrain-val-targets")
    sizes = []  # (label, key, train root, train filter, targets, val filter, val targets, epochs, model, logs, tokens)
    for f in a.fractions:
        flt, n_logs, n_tokens = _subset_filter(world, f, out)
        model = a.full_model if (f == 1.0 and a.full_model) else out / "models" / f"hydra-f{f:g}"
        sizes.append((f"{f:.0%}", f"f{f:g}", world, flt, a.targets, val, a.val_targets, 30, model, n_logs, n_tokens))
    if a.navtrain_world:
        nt = a.navtrain_world
        flt, n_logs, n_tokens = _subset_filter(nt, 1.0, out / "navtrain_preset")
        sizes.append((f"navtrain preset (seed {_world_seed(nt)})", "navtrain-preset", nt, flt, a.navtrain_targets,
                      nt / "scene_filters" / "navval.yaml", a.navtrain_val_targets, a.navtrain_epochs,
                      out / "models" / "hydra-navtrain-preset", n_logs, n_tokens))
    rows = []
    for label, key, root, flt, targets, val_flt, val_targets, epochs, model, n_logs, n_tokens in sizes:
        if not (model / "config.json").is_file() or not json.loads((model / "config.json").read_text()).get("finished"):
            _run(["centaur", "train", "--model", "hydra", "--data-root", str(root), "--filter", str(flt),
                  "--targets", str(targets), "--val-filter", str(val_flt), "--val-targets", str(val_targets),
                  "--epochs", str(epochs), "--patience", "4", "--seed", "0", "--preset", "mini", "--out", str(model),
                  "--workers", str(a.workers)], log)
        runs = {}
        for agent, kw in (("hydra", base_kw), ("centaur", {**chosen, "record_base": "false"})):
            run = out / "runs" / f"{agent}-{key}"
            if not (run / "results.parquet").is_file():
                args = [x for k, v in {"checkpoint": str(model), "threads": "1", **kw}.items()
                        for x in ("--agent-arg", f"{k}={v}")]
                _run(["eval", "--agent", agent, "--data-root", str(world), "--split", "test", "--filter", str(test),
                      "--out", str(run), "--workers", str(a.workers), *args], log)
            runs[agent] = scores_by_token(pd.read_parquet(run / "results.parquet"))
        h, c = runs["hydra"], runs["centaur"].reindex(runs["hydra"].index)
        logs = h["log_name"].astype(str).tolist()
        cat = pd.Series({t: categories.get(t, "ordinary") for t in h.index})
        in_cat = (cat != "ordinary").to_numpy()
        config = json.loads((model / "config.json").read_text())
        selected = config.get("selected", {})
        losses = json.loads((model / "losses.json").read_text()) if (model / "losses.json").is_file() else []
        kept = [e for e in losses if e.get("epoch") == selected.get("epoch")]
        row = {"size": label, "logs": n_logs, "train_tokens": n_tokens, "best_epoch": selected.get("epoch"),
               "epochs_run": len(losses), "max_epochs": config.get("epochs"),
               "val_pdms": 100 * kept[0]["val_pdms"] if kept and "val_pdms" in kept[0] else float("nan"),
               "hydra": 100 * h["pdms"].mean(), "centaur": 100 * c["pdms"].mean(),
               "hydra_cat": 100 * h["pdms"][in_cat].mean(), "centaur_cat": 100 * c["pdms"][in_cat].mean(),
               "changed": float((h["agent_choice"] != c["agent_choice"]).mean())}
        iv = paired_difference(100 * c["pdms"].to_numpy(), 100 * h["pdms"].to_numpy(), logs)
        ivc = paired_difference(100 * c["pdms"].to_numpy()[in_cat], 100 * h["pdms"].to_numpy()[in_cat],
                                [lg for lg, k in zip(logs, in_cat) if k])
        row.update(gain=iv.mean, low=iv.low, high=iv.high, gain_cat=ivc.mean, low_cat=ivc.low, high_cat=ivc.high)
        per_cat = {}
        for name in sorted(set(cat[in_cat])):
            sel = (cat == name).to_numpy()
            per_cat[name] = (100 * h["pdms"][sel].mean(), 100 * (c["pdms"][sel] - h["pdms"][sel]).mean(), int(sel.sum()))
        row["per_category"] = per_cat
        rows.append(row)
    label = DataRoot(world).synthetic_label()
    text = ["# TTT's gain against the training-set size\n", f"_{label}_\n" if label else "",
            f"Hydra (mini preset, seed 0, early-stopped on navval) trained on a fraction of navtrain's logs; Centaur "
            f"with the settings chosen on navval (`{json.dumps(choices['settings'])}`, tau {choices['tau']}); "
            f"navtest ({len(h)} tokens, {int(in_cat.sum())} in a category), run once. Gain = Centaur - Hydra, paired "
            "by token, by-log 95 % interval."
            + (f" The row \"navtrain preset\": Hydra trained on all of the filtered navtrain of a world of the navtrain "
               f"preset (`{a.navtrain_world.name}`, seed {_world_seed(a.navtrain_world)}), early-stopped on that world's "
               f"navval (at most {a.navtrain_epochs} epochs), run on the same navtest." if a.navtrain_world else "")
            + "\n",
            "| training set | logs | tokens | kept epoch (of run, of allowed) | its navval PDMS | Hydra | Centaur | "
            "gain [95 % CI] | Hydra, category tokens | gain on category tokens [95 % CI] | choice changed |",
            "|---" * 11 + "|"]
    for r in rows:
        text.append(f"| {r['size']} | {r['logs']} | {r['train_tokens']} | {r['best_epoch']} ({r['epochs_run']}, "
                    f"{r['max_epochs']}) | {r['val_pdms']:.1f} | {r['hydra']:.1f} | "
                    f"{r['centaur']:.1f} | {r['gain']:+.2f} [{r['low']:+.2f}, {r['high']:+.2f}] | {r['hydra_cat']:.1f} | "
                    f"{r['gain_cat']:+.2f} [{r['low_cat']:+.2f}, {r['high_cat']:+.2f}] | {r['changed']:.1%} |")
    names = sorted({n for r in rows for n in r["per_category"]})
    text += ["\n## Gain per category beside the base PDMS there (Hydra PDMS / gain, tokens)\n",
             "| category | " + " | ".join(r["size"] for r in rows) + " |", "|---" * (len(rows) + 1) + "|"]
    for n in names:
        cells = [f"{r['per_category'][n][0]:.1f} / {r['per_category'][n][1]:+.1f} ({r['per_category'][n][2]})"
                 if n in r["per_category"] else "-" for r in rows]
        text.append(f"| {n} | " + " | ".join(cells) + " |")
    (out / "ttt_vs_train_size.md").write_text("\n".join(text) + "\n")
    (out / "ttt_vs_train_size.json").write_text(json.dumps(rows, indent=1))
    _plot(rows, out / "ttt_vs_train_size.png")
    print("\n".join(text))
    return 0


def _plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (left, right) = plt.subplots(1, 2, figsize=(10, 4))
    x = [r["train_tokens"] for r in rows]
    for key, lab in (("", "all navtest tokens"), ("_cat", "category tokens")):
        y = [r[f"gain{key}"] for r in rows]
        err = [[r[f"gain{key}"] - r[f"low{key}"] for r in rows], [r[f"high{key}"] - r[f"gain{key}"] for r in rows]]
        left.errorbar(x, y, yerr=err, marker="o", capsize=3, label=lab)
    left.axhline(0, color="grey", lw=0.8)
    left.set_xlabel("navtrain tokens trained on")
    left.set_ylabel("Centaur - Hydra PDMS (by-log 95 % CI)")
    left.legend()
    for r in rows:
        base = [v[0] for v in r["per_category"].values()]
        gain = [v[1] for v in r["per_category"].values()]
        right.scatter(base, gain, label=r["size"] if r["size"].startswith("navtrain") else f"{r['size']} of navtrain")
    right.axhline(0, color="grey", lw=0.8)
    right.set_xlabel("Hydra PDMS in the category")
    right.set_ylabel("gain in the category")
    right.legend()
    fig.suptitle("TTT's gain against training-set size and base PDMS (synthetic world)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
