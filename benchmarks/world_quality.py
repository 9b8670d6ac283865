"""Quality of the embedded world, measured with the PDMS harness (issue: the embedded world).

Usage::

    .venv/bin/python benchmarks/world_quality.py [--preset mini] [--seed 0] [--workers 2] [--out DIR]

Generates the world (timed), evaluates the human (log replay) and constant-velocity agents on
the synthetic navtest, and prints (and writes to ``OUT/world_quality.md``):

* human mean PDMS on navtest (goal >= 90) and per category (goal >= 85 in every one);
* constant velocity on category tokens vs ordinary tokens;
* the human tokens that collide at fault or leave the drivable area (goal <= 1 % of tokens);
* generation time and size.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path


def _dir_size_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 2**20


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="mini")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/out/world_quality"))
    ap.add_argument("--keep", action="store_true", help="Keep an existing world in OUT/world.")
    args = ap.parse_args()

    from navsafe.evaluate.categories import category_table, to_markdown
    from navsafe.evaluate.run import EvalConfig, evaluate, world_categories
    from navsafe.world.generate import generate_world

    out = args.out
    root = out / "world"
    lines: list[str] = []
    if not (args.keep and root.exists()):
        shutil.rmtree(out, ignore_errors=True)
        t0 = time.perf_counter()
        manifest = generate_world(root, args.preset, seed=args.seed, workers=args.workers)
        gen_s = time.perf_counter() - t0
        n_frames = sum(len(r["tokens"]) for r in manifest["logs"])
        lines.append(f"generation: preset '{args.preset}', seed {args.seed}, {args.workers} workers: "
                     f"{gen_s:.1f} s, {len(manifest['logs'])} logs, {n_frames} key frames, {_dir_size_mb(root):.0f} MiB")
    cats = world_categories(root)
    tables = {}
    for agent in ("human", "constant_velocity"):
        res = evaluate(EvalConfig(agent=agent, data_root=str(root), cache_dir=str(out / "metric_cache")),
                       out / "runs" / agent, workers=args.workers, categories=cats)
        tables[agent] = (res.results, category_table(res.results, cats))
    human, htab = tables["human"]
    cv, ctab = tables["constant_velocity"]
    lines.append(f"synthetic navtest: {len(human)} tokens")
    lines.append(f"human mean PDMS: {100 * human['pdms'].fillna(0).mean():.1f} (goal >= 90)")
    per_cat = htab.drop(index=["overall", "ordinary"], errors="ignore")["pdms"]
    lines.append(f"human worst category: {per_cat.idxmin()} {100 * per_cat.min():.1f} (goal >= 85 in every category)")
    is_cat = cv["token"].map(cats).fillna("ordinary") != "ordinary"
    lines.append(f"constant velocity PDMS: category tokens {100 * cv.loc[is_cat, 'pdms'].fillna(0).mean():.1f} vs "
                 f"ordinary tokens {100 * cv.loc[~is_cat, 'pdms'].fillna(0).mean():.1f}")
    bad = human[(human["no_at_fault_collisions"] < 1) | (human["drivable_area_compliance"] < 1)]
    lines.append(f"human at-fault collision or off drivable area: {len(bad)} of {len(human)} tokens "
                 f"({100 * len(bad) / max(len(human), 1):.2f} %, goal <= 1 %)")
    for _, row in bad.iterrows():
        lines.append(f"  - {row['token']} ({row['log_name']}): NC {row['no_at_fault_collisions']}, "
                     f"DAC {row['drivable_area_compliance']}")
    report = "\n".join(ln if ln.startswith("  ") else f"- {ln}" for ln in lines) + "\n\n" + to_markdown(htab, title="human (log replay) per category", note="SYNTHETIC DATA") \
        + "\n" + to_markdown(ctab, title="constant velocity per category", note="SYNTHETIC DATA")
    out.mkdir(parents=True, exist_ok=True)
    (out / "world_quality.md").write_text(report)
    print(report)


if __name__ == "__main__":
    main()
