"""The regression planners' report (issue 13) from finished ``navsafe eval`` runs.

    python benchmarks/regression_report.py --runs RUNS --data-root W --out report.md [--hydra-runs H]

``RUNS`` holds run folders named ``<row>-s<seed>``: ``transfuser-s0``, ``ltf-s0``,
``transfuser_se-s0``, and for seed 0 the supp. Table 7 block ``tf_fallback_evidential-s0``,
``tf_fallback_semantic-s0``, ``tf_ttt_evidential-s0``, ``tf_se_svd-s0``. ``--hydra-runs`` (optional)
a folder with ``hydra-s<seed>`` runs of the same test split, for the TransFuser-vs-hydra rows.
The tables are those of ``navsafe centaur reproduce`` (same code: ``centaur.tables``).
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

import pandas as pd

FOLDERS = {"transfuser": "TransFuser", "ltf": "LTF", "transfuser_se": "TransFuser-SE (TTT, Semantic Entropy)",
           "tf_fallback_evidential": "TransFuser, Fallback, Evidential",
           "tf_fallback_semantic": "TransFuser, Fallback, Semantic Entropy",
           "tf_ttt_evidential": "TransFuser, TTT, Evidential", "tf_se_svd": "TransFuser-SE, TTT* (SVD)",
           "hydra": "Hydra (base)", "human": "Human", "constant_velocity": "Constant velocity"}


def load_runs(*folders: Path) -> dict[str, dict[int | None, pd.DataFrame]]:
    from centaur.tables import scores

    results: dict[str, dict[int | None, pd.DataFrame]] = {}
    for folder in folders:
        for run in sorted(p for p in folder.iterdir() if (p / "results.parquet").is_file()):
            m = re.fullmatch(r"(.+?)(?:-s(\d+))?", run.name)
            name = FOLDERS.get(m.group(1))
            if name is None:
                continue
            seed = int(m.group(2)) if m.group(2) is not None else None
            results.setdefault(name, {})[seed] = scores(pd.read_parquet(run / "results.parquet"))
    return results


def main(argv: list[str] | None = None) -> int:
    from centaur import reproduce as rp
    from centaur import tables
    from navsafe.evaluate.run import world_categories
    from navsafe.world.labels import synthetic_label

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--hydra-runs", type=Path)
    ap.add_argument("--data-root", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--bootstrap", type=int, default=2000)
    a = ap.parse_args(argv)
    results = load_runs(*[p for p in (a.runs, a.hydra_runs) if p is not None])
    if "TransFuser" not in results:
        print(f"{a.runs}: no transfuser-s<seed> runs", file=sys.stderr)
        return 2
    seeds = tuple(sorted(s for s in results["TransFuser"] if s is not None))
    cfg = rp.ReproduceConfig(data_root=str(a.data_root), out=str(a.out.parent), seeds=seeds, bootstrap=a.bootstrap)
    if "Human" not in results:  # Table 4 counts the tokens of the human row
        print(f"{a.runs}: no 'human' run (navsafe eval --agent human on the same split)", file=sys.stderr)
        return 2
    label = synthetic_label(a.data_root)
    text = [f"# Regression planners on {'the embedded world' if label else a.data_root}\n",
            f"_{label}_\n" if label else "", f"Seeds {', '.join(map(str, seeds))}; "
            f"{len(results['TransFuser'][seeds[0]])} filtered test tokens; ours in percent, the paper's (real "
            "navtest / navsafe, A100s) in the `paper` columns.\n"]
    text += tables.table2(results, cfg)
    text += tables.table4(results, cfg, world_categories(a.data_root))
    text += tables.supp_table6(results, cfg)
    text += tables.supp_table7(results, cfg)
    text += tables.table8_regression(results, cfg, a.out.parent)
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text("\n".join(text))
    print("\n".join(text))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
