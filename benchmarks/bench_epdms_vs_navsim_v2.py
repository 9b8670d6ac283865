"""navsafe's EPDMS beside NAVSIM v2's own, on one embedded world: fidelity token by token, and speed in one
interleaved run.

    .venv/bin/python benchmarks/bench_epdms_vs_navsim_v2.py --oracle-v2-python /work/scratch/oracle_v2/venv/bin/python \\
        --world W --work /tmp/bev2 [--tokens 0] [--write-docs]

The NAVSIM v2 venv is built by ``../shared/oracle/setup.sh`` with ``NAVSIM_REV=0a380a9`` (see
tests/fixtures/epdms_parity/README.md); without it the script prints one line and exits 0.

1. **Fidelity**: navsafe builds fresh metric caches of the world's filtered navtest tokens (``--tokens`` of
   them, 0 = all); NAVSIM v2 scores the logged human and constant velocity at every token from the world's
   files with its own ``MetricCacheProcessor``, ``pdm_score`` (log replay, human filter) and one-stage
   aggregation (``tests/fixtures/epdms_parity/make_with_navsim_v2.py``); every subscore, EC and EPDMS are
   compared.
2. **Speed**: two long-lived workers, NAVSIM v2 (``benchmarks/epdms_navsim_v2_worker.py``) and navsafe in this
   process, get the same token in turn, alternating who goes first, one BLAS/OpenMP thread each. Timed per
   token, with the token's metric cache in memory on both sides: NAVSIM's ``pdm_score`` of the human's
   trajectory (interpolation, simulation, log replay, scoring, the human filter's second simulation and
   scoring); navsafe's ``EPDMSContext.from_cache`` plus ``score_epdms_first_stage`` of the same poses.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
THREAD_VARS = ["OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS"]
for _v in THREAD_VARS:
    os.environ.setdefault(_v, "1")
MARKERS = ("<!-- epdms_vs_navsim_v2:start -->", "<!-- epdms_vs_navsim_v2:end -->")


def oracle_ok(python: str | None) -> bool:
    if not python or not Path(python).is_file():
        return False
    code = "import navsim, nuplan; from navsim.planning.simulation.planner.pdm_planner.scoring.scene_aggregator import SceneAggregator"
    return subprocess.run([python, "-c", code], capture_output=True).returncode == 0


def navsafe_rows(tokens, caches, agents):
    """navsafe's one-stage EPDMS rows per agent: {agent: {token: row with EC and score}}."""
    from navsafe.pdms.epdms import (
        EPDMSContext,
        adjacent_previous,
        final_score,
        score_epdms_first_stage,
        two_frame_extended_comfort,
    )

    out = {}
    for name, poses in agents.items():
        rows, states = {}, {}
        for t in tokens:
            table, st = score_epdms_first_stage(np.asarray(poses[t])[None], EPDMSContext.from_cache(caches[t]))
            rows[t], states[t] = table.iloc[0].to_dict(), st[0]
        prev = adjacent_previous(tokens, [caches[t].log_name for t in tokens], [caches[t].timestamp_us for t in tokens])
        for t in tokens:
            ec = two_frame_extended_comfort(states[t], states[prev[t][0]], prev[t][1]) if t in prev else math.nan
            rows[t]["two_frame_extended_comfort"] = ec
            rows[t]["score"] = final_score(rows[t], ec)
        out[name] = rows
    return out


def compare(ours, theirs, tokens) -> dict:
    from navsafe.pdms.epdms import SUBSCORES

    per = {}
    for name, rows in ours.items():
        ref = theirs["agents"][name]["rows"]
        unequal = {s: 0 for s in (*SUBSCORES, "two_frame_extended_comfort")}
        worst, means = 0.0, {"navsafe": [], "navsim": []}
        for t in tokens:
            for s in SUBSCORES:
                unequal[s] += abs(rows[t][s] - ref[t][s]) > 1e-6
            ec, rec = rows[t]["two_frame_extended_comfort"], ref[t]["two_frame_extended_comfort"]
            unequal["two_frame_extended_comfort"] += (rec is None) != math.isnan(ec) or (rec is not None and rec != ec)
            worst = max(worst, abs(rows[t]["score"] - ref[t]["score"]))
            means["navsafe"].append(rows[t]["score"])
            means["navsim"].append(ref[t]["score"])
        per[name] = {"tokens": len(tokens), "unequal": unequal, "max_abs_epdms_diff": worst,
                     "epdms_mean_navsafe": float(np.mean(means["navsafe"])),
                     "epdms_mean_navsim": float(np.mean(means["navsim"]))}
    return per


def speed(python: str, world: Path, tokens, caches, human, log: Path) -> dict:
    from navsafe.pdms.epdms import EPDMSContext, score_epdms_first_stage

    env = dict(os.environ, **{v: "1" for v in THREAD_VARS})
    with open(log, "w") as logf:
        p = subprocess.Popen([python, str(REPO / "benchmarks" / "epdms_navsim_v2_worker.py"), "--world", str(world)],
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=logf, text=True, bufsize=1, env=env)

        def ask(req):
            p.stdin.write(json.dumps(req) + "\n")
            p.stdin.flush()
            while True:
                line = p.stdout.readline()
                if not line:
                    raise RuntimeError(f"the NAVSIM v2 worker died (see {log})")
                if line.startswith("{"):
                    return json.loads(line)

        assert json.loads(p.stdout.readline()).get("ready")
        for t in tokens:  # warm: NAVSIM builds its caches, both sides import and fill their memos
            ask({"token": t, "poses": human[t], "all_tokens": tokens})
            score_epdms_first_stage(np.asarray(human[t])[None], EPDMSContext.from_cache(caches[t]))
        nav, ns, ratios, loads = [], [], [], []
        for i, t in enumerate(tokens):
            loads.append(os.getloadavg()[0])

            def ours():
                t0 = time.perf_counter()
                score_epdms_first_stage(np.asarray(human[t])[None], EPDMSContext.from_cache(caches[t]))
                return time.perf_counter() - t0

            if i % 2 == 0:
                a = ask({"token": t, "poses": human[t]})["seconds"]
                b = ours()
            else:
                b = ours()
                a = ask({"token": t, "poses": human[t]})["seconds"]
            nav.append(a)
            ns.append(b)
            ratios.append(a / b)
        p.stdin.write(json.dumps({"quit": True}) + "\n")
        p.stdin.flush()
        p.wait(timeout=60)
    return {"tokens": len(tokens), "navsim_ms_median": 1e3 * statistics.median(nav),
            "navsafe_ms_median": 1e3 * statistics.median(ns),
            "ratio_of_medians": statistics.median(nav) / statistics.median(ns),
            "per_token_ratio_range": [min(ratios), max(ratios)], "load_1min_range": [min(loads), max(loads)]}


def two_stage_fidelity(python: str, world: Path, mapping_path: Path, n_mappings: int, work: Path) -> dict:
    """NAVSIM v2's two-stage aggregate (its own run_pdm_score.py functions) beside navsafe's, for the logged
    human and constant velocity on the first ``n_mappings`` mappings of a `navsafe world second-stage` set."""
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import SceneFilter
    from navsafe.data.two_stage import SYNTHETIC_SPLIT, TwoStage, read_two_stage
    from navsafe.evaluate.run import epdms_row
    from navsafe.evaluate.two_stage import SCORE_COLUMNS, aggregate_two_stage
    from navsafe.pdms.cache_build import build_metric_cache

    full = read_two_stage(mapping_path)
    two = TwoStage(full.mapping[:n_mappings], full.offsets_m)
    caches = {}
    for split, tokens in (("test", two.first_stage_tokens), (SYNTHETIC_SPLIT, two.second_stage_tokens)):
        loader = SceneLoader(world, split, SceneFilter(frame_interval=1, tokens=tokens))
        for t in tokens:
            caches[t] = build_metric_cache(loader.load(t))
    steps = np.arange(1, 9) * 0.5
    agents = {"human": {t: c.epdms.human_poses.tolist() for t, c in caches.items()},
              "constant_velocity": {t: np.stack([float(np.hypot(*c.initial_state[3:5])) * steps, 0 * steps, 0 * steps],
                                                1).tolist() for t, c in caches.items()}}
    cases = work / "two_stage_cases.json"
    cases.write_text(json.dumps({"mapping": [[a, b, [list(p) for p in c]] for a, b, c in two.mapping], "agents": agents}))
    out = work / "navsim_v2_two_stage.json"
    subprocess.run([python, str(REPO / "tests" / "fixtures" / "epdms_two_stage" / "make_with_navsim_v2.py"), "--world",
                    str(world), "--cases", str(cases), "--out", str(out)], check=True, stdout=subprocess.DEVNULL,
                   stderr=open(work / "navsim_v2_two_stage.log", "w"))  # noqa: SIM115
    ref = json.loads(out.read_text())
    result = {"mappings": len(two.mapping), "second_stage_scenes": len(two.second_stage_tokens), "agents": {}}
    for name, poses in agents.items():
        rows = {t: {"token": t, "valid": True, "poses": np.asarray(poses[t]), **epdms_row(np.asarray(poses[t]), c)}
                for t, c in caches.items()}
        tokens, _, summary = aggregate_two_stage(two, rows, caches)
        theirs = ref["agents"][name]
        worst = max(abs(summary[st][c] - theirs[st][c]) for st in ("combined", "stage_one", "stage_two")
                    for c in SCORE_COLUMNS)
        by = tokens.set_index("token")
        wdiff = max(abs(by.loc[t, "weight"] - r["weight"]) for t, r in theirs["rows"].items())
        result["agents"][name] = {"max_abs_diff_stage_scores": worst, "max_abs_diff_weights": wdiff,
                                  "combined_navsafe": summary["extended_pdm_score_combined"],
                                  "combined_navsim": theirs["combined"]["score"]}
    return result


def table(summary: dict) -> str:
    from benchmarks.docs_report import machine

    lines = [f"Measured {summary['date']} on {machine()}, the {summary['world']}, NAVSIM v2 at "
             f"`{summary['navsim_commit'][:7]}`, navsafe at `{summary['navsafe_commit'][:7]}`, by "
             "`benchmarks/bench_epdms_vs_navsim_v2.py --oracle-v2-python ORACLE_V2 --world W --speed-tokens 80`.", "",
             "| agent | tokens | unequal subscores (NC DAC DDC TLC EP TTC LK HC EC) | max \\|dEPDMS\\| | "
             "EPDMS navsafe | EPDMS NAVSIM v2 |", "|---|---|---|---|---|---|"]
    for name, e in summary["fidelity"].items():
        u = " ".join(str(v) for v in e["unequal"].values())
        lines.append(f"| {name} | {e['tokens']} | {u} | {e['max_abs_epdms_diff']:.1e} | "
                     f"{100 * e['epdms_mean_navsafe']:.2f} | {100 * e['epdms_mean_navsim']:.2f} |")
    s = summary["speed"]
    lines += ["", "| one token's EPDMS (human trajectory, cache in memory) | NAVSIM v2 | navsafe | ratio of medians | "
              "per-token ratios |", "|---|---|---|---|---|",
              f"| {s['tokens']} tokens, interleaved | {s['navsim_ms_median']:.1f} ms | {s['navsafe_ms_median']:.2f} ms | "
              f"{s['ratio_of_medians']:.1f}x | {s['per_token_ratio_range'][0]:.1f}x - {s['per_token_ratio_range'][1]:.1f}x |",
              "", f"1-min load during the timing: {s['load_1min_range'][0]:.2f} - {s['load_1min_range'][1]:.2f}.", ""]
    t2 = summary.get("two_stage")
    if t2:
        lines += [f"Two stages, {t2['mappings']} first-stage frames with {t2['second_stage_scenes']} second-stage scenes the "
                  "world rendered, aggregated by NAVSIM v2's own `run_pdm_score.py` functions:", "",
                  "| agent | two-stage EPDMS navsafe | NAVSIM v2 | max \\|d\\| of the stage scores | max \\|d\\| of the weights |",
                  "|---|---|---|---|---|"]
        for name, e in t2["agents"].items():
            lines.append(f"| {name} | {100 * e['combined_navsafe']:.2f} | {100 * e['combined_navsim']:.2f} | "
                         f"{e['max_abs_diff_stage_scores']:.1e} | {e['max_abs_diff_weights']:.1e} |")
        lines.append("")
    return "\n".join(lines)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--oracle-v2-python", default=os.environ.get("NAVSAFE_ORACLE_V2_PYTHON"))
    ap.add_argument("--world", type=Path, help="an embedded world (default: a quick world of --seed in --work)")
    ap.add_argument("--seed", type=int, default=2412)
    ap.add_argument("--work", type=Path, default=Path("/tmp/navsafe-bench-epdms-v2"))
    ap.add_argument("--tokens", type=int, default=0, help="filtered navtest tokens to use (0: all)")
    ap.add_argument("--speed-tokens", type=int, default=60)
    ap.add_argument("--two-stage", type=Path, help="a `navsafe world second-stage` mapping of the world: compare the "
                                                    "two-stage aggregate too")
    ap.add_argument("--two-stage-mappings", type=int, default=20)
    ap.add_argument("--write-docs", action="store_true")
    a = ap.parse_args()
    if not oracle_ok(a.oracle_v2_python):
        print("skipped: NAVSIM v2 is not built here (NAVSIM_REV=0a380a9 bash ../shared/oracle/setup.sh ...; then "
              "--oracle-v2-python ORACLE/venv/bin/python or NAVSAFE_ORACLE_V2_PYTHON)")
        return
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter
    from navsafe.pdms.cache_store import CacheBuilder
    from navsafe.pdms.metric_cache import MetricCache

    work = a.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    world = a.world.resolve() if a.world else work / "W"
    if not (world / "navsim_logs").is_dir():
        subprocess.run([sys.executable, "-m", "navsafe", "world", "generate", "--preset", "quick", "--seed",
                        str(a.seed), "--workers", "2", "--out", str(world), "--overwrite"], check=True)
    loader = SceneLoader(world, "test", read_scene_filter(world / "scene_filters" / "navtest.yaml"))
    tokens = loader.tokens()
    tokens = tokens[: a.tokens] if a.tokens else tokens
    cache_dir = work / "navsafe_cache"
    builder = CacheBuilder(loader, cache_dir)
    caches = {}
    for t in tokens:
        builder.build(t)
        caches[t] = MetricCache.load(cache_dir / loader.log_of(t) / f"{t}.nsmc")
    tokens = [t for t in tokens if caches[t].epdms is not None]
    human = {t: caches[t].epdms.human_poses.tolist() for t in tokens}
    steps = np.arange(1, 9) * 0.5
    cv = {t: np.stack([float(np.hypot(*caches[t].initial_state[3:5])) * steps, 0 * steps, 0 * steps], 1).tolist()
          for t in tokens}
    agents = {"human": human, "constant_velocity": cv}
    (work / "tokens.txt").write_text("\n".join(tokens) + "\n")
    (work / "agents.json").write_text(json.dumps(agents))
    print(f"NAVSIM v2 scores {len(tokens)} tokens x {len(agents)} agents", flush=True)
    subprocess.run([a.oracle_v2_python, str(REPO / "tests" / "fixtures" / "epdms_parity" / "make_with_navsim_v2.py"),
                    "--world", str(world), "--tokens", str(work / "tokens.txt"), "--agents", str(work / "agents.json"),
                    "--out", str(work / "navsim_v2_scores.json")], check=True, stdout=subprocess.DEVNULL,
                   stderr=open(work / "navsim_v2.log", "w"))  # noqa: SIM115
    theirs = json.loads((work / "navsim_v2_scores.json").read_text())
    fidelity = compare(navsafe_rows(tokens, caches, agents), theirs, tokens)
    print(json.dumps(fidelity, indent=1), flush=True)
    sp_tokens = tokens[: a.speed_tokens]
    print(f"timing {len(sp_tokens)} tokens, interleaved", flush=True)
    sp = speed(a.oracle_v2_python, world, sp_tokens, caches, human, work / "worker.log")
    git = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    marker = json.loads((world / "SYNTHETIC.json").read_text()) if (world / "SYNTHETIC.json").is_file() else {}
    name = f"{marker['preset']} world of seed {marker['seed']} (synthetic)" if marker else str(world)
    summary = {"date": time.strftime("%Y-%m-%d"), "world": name, "navsim_commit": theirs["meta"]["navsim_commit"],
               "navsafe_commit": git or "unknown", "fidelity": fidelity, "speed": sp}
    if a.two_stage is not None:
        print("two-stage aggregate beside NAVSIM v2", flush=True)
        summary["two_stage"] = two_stage_fidelity(a.oracle_v2_python, world, a.two_stage, a.two_stage_mappings, work)
    (work / "summary.json").write_text(json.dumps(summary, indent=1))
    text = table(summary)
    print(text)
    if a.write_docs:
        from benchmarks.docs_report import write_between_markers

        write_between_markers(REPO / "docs" / "benchmarks.md", *MARKERS, text, "EPDMS beside NAVSIM v2")


if __name__ == "__main__":
    main()
