"""Draw docs/img/architecture.png: navsafe's layers (tests/test_layers.py) and the data flow.

    .venv/bin/python scripts/architecture_picture.py [--out docs/img/architecture.png]

The layer boxes and their modules are read from tests/test_layers.py's LAYERS, so the picture
says what the test checks; the data-flow arrows are drawn by hand below.
"""

from __future__ import annotations

import argparse
import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _layers() -> list[tuple[str, tuple[str, ...]]]:
    tree = ast.parse((ROOT / "tests" / "test_layers.py").read_text())
    for node in tree.body:
        if isinstance(node, ast.AnnAssign) and getattr(node.target, "id", "") == "LAYERS":
            return ast.literal_eval(node.value)
    raise SystemExit("tests/test_layers.py has no LAYERS")


WHAT = {
    "data": "NAVSIM formats, scenes, maps, data root,\ncategories, vocabularies",
    "agents": "agent protocol, registry, baselines,\nNAVSIM names (navsafe.compat)",
    "pdms": "PDM Score (NAVSIM v1.1), metric caches,\nPDM-Closed",
    "evaluate": "eval runs, results, statistics core",
    "world": "embedded synthetic world, pictures",
    "cli": "navsafe command line, demo",
}
PLUGINS = (("centaur", "Hydra, Centaur, TTT, reproduce"), ("curation", "rank, label queue, CLIP, split"),
           ("leaderboard", "submissions, board, reports"))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "img" / "architecture.png")
    a = ap.parse_args(argv)
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import FancyArrowPatch, FancyBboxPatch

    layers = _layers()
    fig, ax = plt.subplots(figsize=(12, 7.5))
    ax.set_xlim(0, 12)
    ax.set_ylim(0, 9.6)
    ax.axis("off")
    h, gap, x0, w = 0.95, 0.25, 3.2, 5.6
    ys = {}
    for i, (name, modules) in enumerate(layers):
        y = 0.4 + i * (h + gap)
        ys[name] = y
        ax.add_patch(FancyBboxPatch((x0, y), w, h, boxstyle="round,pad=0.02", fc="#e8f0fb", ec="#3b6ea8"))
        ax.text(x0 + 0.15, y + h - 0.2, f"{i}  {name}", fontsize=11, fontweight="bold", va="top")
        ax.text(x0 + 0.15, y + 0.12, WHAT.get(name, ""), fontsize=8, va="bottom")
        shown = ", ".join(m.replace("navsafe.", "") for m in modules[:5]) + (" ..." if len(modules) > 5 else "")
        ax.text(x0 + w - 0.1, y + h - 0.2, shown, fontsize=7, ha="right", va="top", color="#555555")
    top = 0.4 + len(layers) * (h + gap)
    for j, (name, what) in enumerate(PLUGINS):
        px = x0 + j * (w / 3)
        ax.add_patch(FancyBboxPatch((px + 0.05, top), w / 3 - 0.1, h, boxstyle="round,pad=0.02", fc="#fdf0e0",
                                    ec="#b8731f"))
        ax.text(px + 0.15, top + h - 0.2, name, fontsize=11, fontweight="bold", va="top")
        ax.text(px + 0.15, top + 0.12, what, fontsize=7.5, va="bottom")
    ax.text(x0 + w / 2, top + h + 0.15, "plugins: import navsafe, never each other (entry points navsafe.cli, "
            "navsafe.agents)", ha="center", fontsize=8.5)
    ax.annotate("", xy=(x0 - 0.15, 0.4), xytext=(x0 - 0.15, top + h),
                arrowprops=dict(arrowstyle="->", color="#3b6ea8", lw=1.5))
    ax.text(x0 - 0.3, (top + h) / 2, "imports point down only\n(tests/test_layers.py)", rotation=90, ha="right",
            va="center", fontsize=8.5, color="#3b6ea8")

    def box(x, y, text, color):
        ax.add_patch(FancyBboxPatch((x, y), 2.3, 0.8, boxstyle="round,pad=0.02", fc=color, ec="#666666"))
        ax.text(x + 1.15, y + 0.4, text, ha="center", va="center", fontsize=8)

    box(0.2, ys["data"], "real NAVSIM data\n(OpenScene logs, nuPlan maps)", "#eeeeee")
    box(0.2, ys["world"], "embedded world\n(written in NAVSIM formats)", "#eeeeee")
    box(9.4, ys["evaluate"], "results.parquet,\nmanifest.json, categories.md", "#eef7ee")
    box(9.4, top, "reports: tables.md, board\n(md, csv, tex, html)", "#eef7ee")
    box(9.4, ys["pdms"], "metric caches\n(per token)", "#eef7ee")
    for (xa, ya), (xb, yb) in (((2.5, ys["data"] + 0.4), (x0, ys["data"] + 0.4)),
                               ((1.35, ys["world"]), (1.35, ys["data"] + 0.8)),
                               ((x0 + w, ys["pdms"] + 0.4), (9.4, ys["pdms"] + 0.4)),
                               ((x0 + w, ys["evaluate"] + 0.4), (9.4, ys["evaluate"] + 0.4)),
                               ((10.55, ys["evaluate"] + 0.8), (10.55, top))):
        ax.add_patch(FancyArrowPatch((xa, ya), (xb, yb), arrowstyle="->", mutation_scale=12, color="#444444"))
    ax.text(1.35, (ys["world"] + ys["data"]) / 2 + 0.4, "same files", fontsize=7.5, ha="left", rotation=90)
    ax.set_title("navsafe: layers and data flow", fontsize=13)
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
