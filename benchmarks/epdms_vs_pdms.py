"""EPDMS (NAVSIM v2, one stage) and PDMS (NAVSIM v1.1) side by side for the baselines and planners on an
embedded world's navtest and navsafe splits, per category.

    .venv/bin/python benchmarks/epdms_vs_pdms.py --world W --work DIR [--agents human,constant_velocity,...]
        [--hydra-checkpoint models/hydra] [--workers 2] [--write-docs]

Each agent runs ``navsafe eval --score epdms`` on the world's filtered navtest (the navsafe split is its
category tokens, ``navsafe.yaml``, so its rows come from the same run). Learned planners use
``--hydra-checkpoint`` (default: the shipped ``hydra-mini``, trained on the mini world of seed 84, fetched
with ``navsafe centaur pretrained``); nothing is tuned here. Writes ``DIR/epdms_vs_pdms.md`` (and with
``--write-docs`` the block between the markers in docs/metrics.md).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
MARKERS = ("<!-- epdms_vs_pdms:start -->", "<!-- epdms_vs_pdms:end -->")
LEARNED = ("hydra", "centaur", "hydra_se", "hydra_fallback")


def run_eval(world: Path, agent: str, out: Path, workers: int, checkpoint: Path | None) -> float:
    cmd = [sys.executable, "-m", "navsafe", "eval", "--agent", agent, "--data-root", str(world), "--filter",
           str(world / "scene_filters" / "navtest.yaml"), "--out", str(out), "--score", "epdms", "--workers",
           str(workers), "--json"]
    if agent in LEARNED:
        cmd += ["--agent-arg", f"checkpoint={checkpoint}", "--agent-arg", "threads=1"]
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return time.perf_counter() - t0


def run_two_stage(world: Path, agent: str, mapping: Path, out: Path, workers: int, checkpoint: Path | None) -> dict:
    cmd = [sys.executable, "-m", "navsafe", "eval", "--agent", agent, "--data-root", str(world), "--two-stage",
           str(mapping), "--out", str(out), "--workers", str(workers), "--json"]
    if agent in LEARNED:
        cmd += ["--agent-arg", f"checkpoint={checkpoint}", "--agent-arg", "threads=1"]
    if not (out / "two_stage_summary.json").is_file():
        subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    return json.loads((out / "two_stage_summary.json").read_text())


def two_stage_table(summaries: dict[str, dict]) -> str:
    first = next(iter(summaries.values()))
    lines = [f"Two stages (`navsafe eval --two-stage`, {first['n_mappings']} first-stage frames of the navsafe split, "
             f"{first['n_second_stage_scenes']} second-stage scenes rendered by the world):", "",
             "| agent | stage one EPDMS | stage two EPDMS | two-stage EPDMS (combined) | combined EP / TTC / LK / EC |",
             "|---|---|---|---|---|"]
    for agent, s in summaries.items():
        c = s["combined"]
        lines.append(f"| {agent} | {100 * s['stage_one']['score']:.1f} | {100 * s['stage_two']['score']:.1f} | "
                     f"{100 * s['extended_pdm_score_combined']:.1f} | {100 * c['ego_progress']:.1f} / "
                     f"{100 * c['time_to_collision_within_bound']:.1f} / {100 * c['lane_keeping']:.1f} / "
                     f"{100 * c['two_frame_extended_comfort']:.1f} |")
    cats = sorted({k for s in summaries.values() for k in s.get("per_category", {}) if k != "overall"})
    if cats:
        lines += ["", "| category | frames | " + " | ".join(summaries) + " |", "|---|---|" + "---|" * len(summaries)]
        for cat in cats:
            n = next(s["per_category"][cat]["n_mappings"] for s in summaries.values() if cat in s.get("per_category", {}))
            cells = [f"{100 * s['per_category'][cat]['epdms_two_stage']:.1f}" if cat in s.get("per_category", {}) else "-"
                     for s in summaries.values()]
            lines.append(f"| {cat} | {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def tables(world: Path, runs: dict[str, Path]) -> str:
    from navsafe.evaluate.categories import EPDMS_TABLE_COLUMNS, category_table
    from navsafe.evaluate.results import read_results
    from navsafe.evaluate.run import world_categories

    cats = world_categories(world) or {}
    per_agent = {}
    for agent, run in runs.items():
        df = read_results(run)
        pd_t = category_table(df, cats)
        ep_t = category_table(df, cats, columns=EPDMS_TABLE_COLUMNS)
        per_agent[agent] = (pd_t, ep_t)
    head = ["| agent | navtest PDMS | navtest EPDMS | navsafe PDMS | navsafe EPDMS | navsafe EP / TLC / LK / HC / EC |",
            "|---|---|---|---|---|---|"]
    micro = "overall (navsafe micro)"
    for agent, (p, e) in per_agent.items():
        sub = " / ".join(f"{100 * e.loc[micro, c]:.1f}" if micro in e.index else "-" for c in
                         ("epdms_ego_progress", "epdms_traffic_light_compliance", "epdms_lane_keeping",
                          "epdms_history_comfort", "epdms_two_frame_extended_comfort"))
        nav = lambda t, c, row: f"{100 * t.loc[row, c]:.1f}" if row in t.index else "-"  # noqa: E731
        head.append(f"| {agent} | {nav(p, 'pdms', 'overall')} | {nav(e, 'epdms', 'overall')} | "
                    f"{nav(p, 'pdms', micro)} | {nav(e, 'epdms', micro)} | {sub} |")
    first = next(iter(per_agent.values()))[0]
    rows = [r for r in first.index if r not in ("overall", "overall (macro)", micro)]
    cat = ["| category | tokens | " + " | ".join(f"{a} PDMS / EPDMS" for a in per_agent) + " |",
           "|---|---|" + "---|" * len(per_agent)]
    for r in rows:
        cells = []
        for p, e in per_agent.values():
            cells.append(f"{100 * p.loc[r, 'pdms']:.1f} / {100 * e.loc[r, 'epdms']:.1f}" if r in p.index else "-")
        cat.append(f"| {r} | {int(first.loc[r, 'n_tokens'])} | " + " | ".join(cells) + " |")
    return "\n".join(head) + "\n\nPer category (filtered navtest; invalid tokens count 0):\n\n" + "\n".join(cat) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--world", type=Path, required=True)
    ap.add_argument("--work", type=Path, required=True)
    ap.add_argument("--agents", default="human,constant_velocity,pdm_closed,hydra,centaur")
    ap.add_argument("--hydra-checkpoint", type=Path, help="default: the shipped hydra-mini")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--two-stage", type=Path, help="a mapping of `navsafe world second-stage` to score both stages on")
    ap.add_argument("--write-docs", action="store_true")
    a = ap.parse_args()
    from benchmarks.docs_report import machine, write_between_markers

    work = a.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    world = a.world.resolve()
    agents = [s for s in a.agents.split(",") if s]
    checkpoint = a.hydra_checkpoint
    if checkpoint is None and any(x in LEARNED for x in agents):
        checkpoint = work / "hydra-mini"
        if not (checkpoint / "config.json").is_file():
            subprocess.run([sys.executable, "-m", "navsafe", "centaur", "pretrained", "hydra-mini", "--out",
                            str(checkpoint)], check=True, stdout=subprocess.DEVNULL)
    runs, seconds = {}, {}
    for agent in agents:
        out = work / "runs" / agent
        if not (out / "results.parquet").is_file():
            print(f"eval {agent}", flush=True)
            seconds[agent] = run_eval(world, agent, out, a.workers, checkpoint)
        runs[agent] = out
    two = {}
    if a.two_stage is not None:
        for agent in agents:
            print(f"two-stage {agent}", flush=True)
            t0 = time.perf_counter()
            two[agent] = run_two_stage(world, agent, a.two_stage.resolve(), work / "two_stage" / agent, a.workers,
                                       checkpoint)
            seconds[f"{agent} two-stage"] = time.perf_counter() - t0
    label = json.loads((world / "SYNTHETIC.json").read_text()) if (world / "SYNTHETIC.json").is_file() else {}
    text = (f"Measured {time.strftime('%Y-%m-%d')} on {machine()}: world preset `{label.get('preset', '?')}`, seed "
            f"{label.get('seed', '?')} (synthetic; never tuned on), `navsafe eval --score epdms`, planners from "
            f"`{checkpoint.name if checkpoint else '-'}`; eval wall times "
            + ", ".join(f"{k} {v:.0f} s" for k, v in seconds.items()) + ".\n\n" + tables(world, runs)
            + ("\n" + two_stage_table(two) if two else ""))
    (work / "epdms_vs_pdms.md").write_text(text)
    print(text)
    if a.write_docs:
        write_between_markers(REPO / "docs" / "metrics.md", *MARKERS, text, "EPDMS and PDMS side by side")


if __name__ == "__main__":
    main()
