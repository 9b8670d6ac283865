"""Quality of the embedded world after NAVSIM's split filtering, measured with the PDMS harness.

Usage::

    .venv/bin/python benchmarks/world_quality.py [--preset mini] [--seeds 0 1 2] [--workers 2] [--out DIR]
        [--pictures docs/img/world]

For every seed: generates the world (timed, filtering included), evaluates the human (log
replay), constant velocity and PDM-Closed on the filtered synthetic navtest through ``navsafe
eval`` (reusing the caches the world kept), and checks the targets of the issue:

* constant velocity <= 30 mean PDMS on the filtered navtest, <= 10 on category tokens, <= 25 in
  every category;
* human >= 90 overall and >= 85 in every category; human tokens colliding at fault or leaving the
  drivable area <= 0.5 %, listed;
* at least 20 filtered test tokens in every category and 4,000 filtered train tokens (mini);
* PDM-Closed beside them (privileged, so no upper bound).

Writes ``OUT/world_quality.md`` (all seeds, per-category tables of the first) and, with
``--pictures``, ``futures_spread.png``: how the human futures spread (lateral end point and
speed change over the 4 s) next to constant velocity's, which has neither.
"""

from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import numpy as np

AGENTS = ("human", "constant_velocity", "pdm_closed")


def _dir_size_mb(path: Path) -> float:
    return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 2**20


def measure_seed(preset: str, seed: int, workers: int, out: Path, keep: bool) -> dict:
    from navsafe.evaluate.categories import category_table
    from navsafe.evaluate.run import EvalConfig, evaluate, world_categories
    from navsafe.world.filtering import read_filter_table
    from navsafe.world.generate import generate_world

    root = out / f"seed{seed}" / "world"
    info: dict = {"seed": seed}
    if not (keep and root.exists()):
        shutil.rmtree(root.parent, ignore_errors=True)
        t0 = time.perf_counter()
        stages: dict = {}
        manifest = generate_world(root, preset, seed=seed, workers=workers, progress=_printer(f"seed {seed}", stages))
        info["generation_s"] = time.perf_counter() - t0
        ends = sorted(stages.items(), key=lambda kv: kv[1][1])
        info["stages_s"] = {name: end - (ends[i - 1][1][1] if i else 0.0) for i, (name, (_, end)) in enumerate(ends)}
        info["logs"] = len(manifest["logs"])
        info["frames"] = sum(len(r["tokens"]) for r in manifest["logs"])
        info["size_mb"] = _dir_size_mb(root)
    table = read_filter_table(root)
    for name in ("navtest", "navtrain", "navval"):
        part = table[table["split"] == name]
        info[f"{name}_candidates"] = len(part)
        info[f"{name}_kept"] = int(part["kept"].sum())
    info["tail"] = tail_table(root)
    cats = world_categories(root)
    info["results"], info["tables"] = {}, {}
    for agent in AGENTS:
        res = evaluate(EvalConfig(agent=agent, data_root=str(root), scene_filter=str(root / "scene_filters" / "navtest.yaml")),
                       out / f"seed{seed}" / "runs" / agent, workers=workers, categories=cats)
        info["results"][agent] = res.results
        info["tables"][agent] = category_table(res.results, cats)
    info["root"] = root
    return info


def _printer(label: str, stages: dict | None = None):
    """Progress lines every 10 s; with ``stages``, the seconds each stage ("logs", "navtest:
    metric caches", ...) took, from its first report to its last."""
    last = [0.0]
    start = time.monotonic()

    def progress(done: int, total: int, what: str) -> None:
        now = time.monotonic()
        if stages is not None:
            # "logs NAME", "navtest: metric caches TOKEN", "train_categories_0: ...", "train top-up 1: logs NAME",
            # "test_categories_0: ...", "test top-up 1: logs NAME"
            stage = what.rsplit(" ", 1)[0] if what.startswith(("logs", "nav", "train", "test")) else what
            first, _ = stages.get(stage, (now - start, 0.0))
            stages[stage] = (first, now - start)
        if now - last[0] > 10.0 or done == total:
            last[0] = now
            print(f"  [{label}] {done}/{total} {what}", flush=True)

    return progress


def tail_table(root: Path):
    """Per category and split (navtest, navtrain, navval): filtered tokens, their share of the split,
    and the mean seconds between the cause becoming visible and the labelled frame."""
    import pandas as pd

    from navsafe.world.filtering import read_filter_table

    table = read_filter_table(root)
    tc = pd.read_csv(root / "navsafe_world" / "token_categories.csv", dtype={"token": str})
    kept = table[table["kept"]].merge(tc[["token", "since_cause_s"]], on="token", how="left")
    rows = []
    for (split, category), part in kept.groupby(["split", "category"]):
        total = int((kept["split"] == split).sum())
        rows.append({"split": split, "category": category, "tokens": len(part),
                     "share_pct": 100.0 * len(part) / max(total, 1),
                     "since_cause_s": float(part["since_cause_s"].mean()) if category != "ordinary" else float("nan")})
    return pd.DataFrame(rows)


def check_lines(info: dict, cats: dict[str, str]) -> list[str]:
    lines = []
    human, cv = info["results"]["human"], info["results"]["constant_velocity"]
    htab, ctab, ptab = (info["tables"][a] for a in AGENTS)
    categories = [c for c in htab.index if c != "ordinary" and not str(c).startswith("overall")]
    is_cat = cv["token"].map(cats).fillna("ordinary") != "ordinary"
    cv_all = 100 * cv["pdms"].fillna(0).mean()
    cv_cat = 100 * cv.loc[is_cat, "pdms"].fillna(0).mean()
    if not categories:
        lines.append("no category tokens in this world")
        return lines
    worst_cv = ctab.loc[categories, "pdms"].astype(float)
    lines.append(f"constant velocity: {cv_all:.1f} on the filtered navtest (goal <= 30), {cv_cat:.1f} on its "
                 f"{int(is_cat.sum())} category tokens (goal <= 10), worst category {worst_cv.idxmax()} "
                 f"{100 * worst_cv.max():.1f} (goal <= 25 in every one)")
    h_all = 100 * human["pdms"].fillna(0).mean()
    worst_h = htab.loc[categories, "pdms"].astype(float)
    lines.append(f"human: {h_all:.1f} (goal >= 90), worst category {worst_h.idxmin()} {100 * worst_h.min():.1f} (goal >= 85)")
    lines.append(f"PDM-Closed (privileged): {100 * info['results']['pdm_closed']['pdms'].fillna(0).mean():.1f}")
    counts = htab.loc[categories, "n_tokens"].astype(int)
    lines.append(f"filtered navtest: {len(human)} tokens ({info['navtest_candidates']} candidates), "
                 f"{int(is_cat.sum())} in categories ({100 * is_cat.mean():.1f} %); fewest in a category: "
                 f"{counts.idxmin()} {counts.min()} (goal >= 20)")
    lines.append(f"filtered navtrain: {info['navtrain_kept']} tokens of {info['navtrain_candidates']} (goal >= 4000); "
                 f"navval (held-out train logs): {info['navval_kept']} of {info['navval_candidates']}")
    tail = info["tail"]
    for split in ("navtrain", "navval", "navtest"):
        part = tail[(tail["split"] == split) & (tail["category"] != "ordinary")]
        share = part["share_pct"].sum()
        fewest = part.sort_values("tokens").head(1)
        missing = sorted(set(categories) - set(part["category"])) if split != "navtest" else []
        lines.append(f"{split}: categories {share:.2f} % of the filtered tokens"
                     + (" (goal <= 3 %, each >= 0.1 %)" if split != "navtest" else "")
                     + (f", fewest {fewest['category'].iloc[0]} {int(fewest['tokens'].iloc[0])} tokens "
                        f"({fewest['share_pct'].iloc[0]:.2f} %)" if len(fewest) else "")
                     + (f", missing: {', '.join(missing)}" if missing else ""))
    bad = human[(human["no_at_fault_collisions"] < 1) | (human["drivable_area_compliance"] < 1)]
    lines.append(f"human at-fault collision or off drivable area on the filtered navtest: {len(bad)} of {len(human)} "
                 f"tokens ({100 * len(bad) / max(len(human), 1):.2f} %, goal <= 0.5 %; 0 by construction: such a "
                 "token scores 0 and the filter drops it)")
    # the world's own quality: the same on every candidate token, before filtering
    import pandas as pd

    every = pd.read_parquet(info["root"] / "navsafe_world" / "filter_scores.parquet")
    every = every[(every["split"] == "navtest") & (every["agent"] == "human")]
    bad = every[(every["no_at_fault_collisions"] < 1) | (every["drivable_area_compliance"] < 1)]
    lines.append(f"... and on all {len(every)} candidate navtest tokens before filtering: {len(bad)} "
                 f"({100 * len(bad) / max(len(every), 1):.2f} %)")
    for _, row in bad.head(25).iterrows():
        lines.append(f"  - {row['token']} ({row['log_name']}, {cats.get(row['token'], 'ordinary')}): "
                     f"NC {row['no_at_fault_collisions']}, DAC {row['drivable_area_compliance']}")
    if len(bad) > 25:
        lines.append(f"  - ... {len(bad) - 25} more (navsafe_world/split_filter.csv lists every token)")
    if "generation_s" in info:
        lines.insert(0, f"generation with filtering: {info['generation_s']:.0f} s, {info['logs']} logs, "
                        f"{info['frames']} key frames, {info['size_mb']:.0f} MiB (goal <= 480 s)"
                        + (" - " + ", ".join(f"{k} {v:.0f} s" for k, v in info["stages_s"].items())
                           if info.get("stages_s") else ""))
    return lines


def tail_markdown(tail) -> str:
    """The per-category table: filtered tokens per split and seconds since the cause was visible."""
    if tail is None or not len(tail):
        return ""
    wide = tail.pivot_table(index="category", columns="split", values="tokens", aggfunc="sum").fillna(0).astype(int)
    since = tail[tail["split"] == "navtest"].set_index("category")["since_cause_s"]
    lines = ["| category | navtest | navtrain | navval | s since the cause (navtest, mean) |", "|---|---|---|---|---|"]
    for cat in wide.index:
        s = since.get(cat, float("nan"))
        lines.append(f"| {cat} | " + " | ".join(str(int(wide.loc[cat].get(c, 0))) for c in ("navtest", "navtrain", "navval"))
                     + f" | {'' if s != s else f'{s:.1f}'} |")
    return "\n".join(lines) + "\n"


def futures_picture(root: Path, path: Path) -> None:
    """Histograms of the human futures on the filtered navtest: lateral end point (ego frame, m)
    and speed change over the 4 s (m/s), with constant velocity's (0 and 0) marked."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter
    from navsafe.world.labels import synthetic_label

    loader = SceneLoader(root, "test", read_scene_filter(root / "scene_filters" / "navtest.yaml"))
    lateral, dv = [], []
    for token in loader.tokens():
        scene = loader.load(token)
        poses = scene.get_future_trajectory(8).poses
        v_now = float(np.hypot(*loader.agent_input(token).current.ego_velocity_mps))
        v_end = float(np.hypot(*(poses[-1, :2] - poses[-2, :2]))) / 0.5
        lateral.append(float(poses[-1, 1]))
        dv.append(v_end - v_now)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    for ax, values, label in ((axes[0], lateral, "lateral end point after 4 s (m, left +)"),
                              (axes[1], dv, "speed change over 4 s (m/s)")):
        ax.hist(values, bins=40, color="tab:orange", alpha=0.85, label=f"human ({len(values)} tokens)")
        ax.axvline(0.0, color="tab:blue", lw=2.5, label="constant velocity (always 0)")
        ax.set_xlabel(label)
        ax.legend(fontsize=8)
    axes[0].set_ylabel("tokens")
    fig.suptitle(f"{synthetic_label(root)}: filtered navtest futures", fontsize=9, color="#a05a00")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="mini")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/out/world_quality"))
    ap.add_argument("--keep", action="store_true", help="Reuse worlds already in OUT/seedN/world.")
    ap.add_argument("--pictures", type=Path, default=None, help="Write futures_spread.png here (first seed).")
    args = ap.parse_args()

    from navsafe.evaluate.categories import to_markdown
    from navsafe.evaluate.run import world_categories

    report = []
    first = None
    for seed in args.seeds:
        info = measure_seed(args.preset, seed, args.workers, args.out, args.keep)
        cats = world_categories(info["root"])
        lines = check_lines(info, cats)
        report.append(f"### preset '{args.preset}', seed {seed}\n\n" + "\n".join(
            ln if ln.startswith("  ") else f"- {ln}" for ln in lines) + "\n\n" + tail_markdown(info["tail"]))
        print(report[-1], flush=True)
        first = first or info
    for agent, title in zip(AGENTS, ("human (log replay)", "constant velocity", "PDM-Closed (privileged)")):
        report.append(to_markdown(first["tables"][agent], title=f"{title} per category, seed {first['seed']}",
                                  note="SYNTHETIC DATA, filtered navtest"))
    text = "\n".join(report)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "world_quality.md").write_text(text)
    if args.pictures is not None:
        futures_picture(first["root"], args.pictures / "futures_spread.png")
    print(text)


if __name__ == "__main__":
    main()
