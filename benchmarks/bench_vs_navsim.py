"""navsafe beside NAVSIM v1.1 in one interleaved run: metric cache, eval per token, N proposals.

Usage::

    .venv/bin/python benchmarks/bench_vs_navsim.py [--oracle-python ORACLE/venv/bin/python]
        [--world W] [--work DIR] [--seed 2412] [--tokens 40] [--write-docs]

What it needs: NAVSIM v1.1 built by ``../shared/oracle/setup.sh`` (its venv's python given by
``--oracle-python`` or ``$NAVSAFE_ORACLE_PYTHON``). Where that is missing it prints one line
saying so and exits 0 (a skip, not a failure).

What it does, each step through navsafe's public entry points:

1. a world: ``--world``, or ``navsafe world generate --preset quick --seed SEED`` (its filtering
   builds navsafe's metric caches: ``W/metric_cache``);
2. NAVSIM's metric caches of the picked tokens (``../shared/oracle/fidelity.py cache``);
3. two long-lived workers, NAVSIM's (``../shared/oracle/speed.py worker-navsim``) and navsafe's
   (this file's ``worker`` mode), get the same requests token by token, alternating which goes
   first; each times its own work with ``perf_counter`` (no IPC in the numbers), BLAS threads 1:

   ``cache``   one token's metric cache. navsafe: :class:`navsafe.pdms.cache_store.CacheBuilder`
               ``.build(token)`` (scene without sensors, input digest, PDM-Closed, ``.nsmc``
               written), the body of ``navsafe pdms cache``. NAVSIM: the body of its
               ``cache_single_scenario`` (scene, scenario, ``compute_metric_cache``, lzma pickle).
   ``eval``    one token of ``navsafe eval`` with the cache present, human agent:
               :class:`navsafe.evaluate.run.TokenEvaluator` ``.evaluate(token)`` (digest check,
               agent input, agent, validation, cache read, scoring context, scoring, result row).
               NAVSIM: the loop body of ``run_pdm_score``.
   ``scoreN``  N proposals of the hydra_mdp_8192 vocabulary (8 poses at 0.5 s) for one token, the
               cache read already: :func:`navsafe.pdms.api.score_trajectories` on a fresh
               ``scoring_context()`` (its time reported apart as ``ctx``; the ratio is of the
               scoring alone, and of context + scoring in its own column), and for N = 8192 also
               :class:`navsafe.pdms.vocabulary_scorer.VocabularyScorer`. NAVSIM: what ``pdm_score``
               does for its proposals (interpolation, ``simulate_proposals``, ``score_proposals``).

   Every scored proposal's discrete subscores (NC, DAC, DDC, TTC, C) are compared between the two.
4. ``OUT/speed_summary.json`` (speed.py's summary of ``timings.jsonl``), ``OUT/table.md``, and with
   ``--write-docs`` the table in docs/benchmarks.md between its ``bench_vs_navsim`` markers, with the
   machine and the load.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

from docs_report import machine, write_between_markers

REPO = Path(__file__).resolve().parents[1]
ORACLE_SCRIPTS = REPO.parent / "shared" / "oracle"
DOCS = REPO / "docs" / "benchmarks.md"
START, END = "<!-- bench_vs_navsim:start -->", "<!-- bench_vs_navsim:end -->"
THREAD_VARS = ["OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "NUMEXPR_NUM_THREADS",
               "VECLIB_MAXIMUM_THREADS", "BLIS_NUM_THREADS"]
#: the goals, as ratios of medians (NAVSIM / navsafe)
GOALS = {"cache": 30.0, "eval": 30.0, "score1": 30.0, "score50": 60.0, "score8192": 300.0}
SUBSCORE_COLUMNS = {"NC": "no_at_fault_collisions", "DAC": "drivable_area_compliance",
                    "DDC": "driving_direction_compliance", "TTC": "time_to_collision_within_bound",
                    "C": "comfort", "EP": "ego_progress", "score": "score"}


# ----------------------------------------------------------------------------- navsafe worker
def _reply(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def worker(a: argparse.Namespace) -> None:
    """navsafe's side: answers speed.py's requests (``cache``, ``eval``, ``score``) on stdin."""
    import numpy as np

    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter
    from navsafe.evaluate.run import EvalConfig, TokenEvaluator
    from navsafe.pdms.api import limit_blas_for_process, score_trajectories
    from navsafe.pdms.cache_store import CacheBuilder, MetricCacheStore
    from navsafe.pdms.vocabulary_scorer import VocabularyScorer

    limit_blas_for_process()
    world = Path(a.world)
    build_dir = Path(a.out) / "navsafe_speed_cache"
    build_dir.mkdir(parents=True, exist_ok=True)
    builder = CacheBuilder(SceneLoader(world, "test", read_scene_filter(a.filter_yaml)), build_dir)
    evaluator = TokenEvaluator(EvalConfig(agent="human", data_root=str(world), scene_filter=a.filter_yaml,
                                          cache_dir=a.navsafe_cache))
    store = MetricCacheStore(a.navsafe_cache)
    v40 = np.load(a.vocab, allow_pickle=False).astype(np.float64)
    v8 = np.ascontiguousarray(v40[:, 4::5, :])
    t0 = time.perf_counter()
    vs8 = VocabularyScorer(v8, interval_s=0.5)
    init_s = time.perf_counter() - t0
    scores_dir = Path(a.out) / "scores"
    scores_dir.mkdir(parents=True, exist_ok=True)
    _reply({"ready": True, "vocab_scorer_init_s": {"8@0.5": init_s}})
    for line in sys.stdin:
        if not line.strip():
            continue
        req = json.loads(line)
        op, token = req["op"], req.get("token")
        try:
            if op == "quit":
                _reply({"bye": True})
                return
            if op == "cache":
                t0 = time.perf_counter()
                err = builder.build(token)[3]
                _reply({"ms": 1e3 * (time.perf_counter() - t0), "error": err})
            elif op == "eval":
                t0 = time.perf_counter()
                row = evaluator.evaluate(token)
                ms = 1e3 * (time.perf_counter() - t0)
                _reply({"ms": ms, "pdms": row.get("pdms"), "error": row.get("_infrastructure_error") or row.get("error")})
            elif op == "score":
                idx = np.asarray(req["idx"], dtype=int)
                cache = store.load(token)
                t0 = time.perf_counter()
                ctx = cache.scoring_context()
                out = {"ctx_ms": 1e3 * (time.perf_counter() - t0)}
                t0 = time.perf_counter()
                df = score_trajectories(v8[idx], ctx, interval_s=0.5)
                out["ms"] = 1e3 * (time.perf_counter() - t0)
                np.savez(scores_dir / f"navsafe_{token}_{len(idx)}.npz",
                         **{k: df[c].to_numpy() for k, c in SUBSCORE_COLUMNS.items()})
                if len(idx) == len(v8):
                    ctx = cache.scoring_context()
                    t0 = time.perf_counter()
                    dfv = vs8.score(ctx)
                    out["vocab8_ms"] = 1e3 * (time.perf_counter() - t0)
                    np.savez(scores_dir / f"navsafeVS_{token}_{len(idx)}.npz",
                             **{k: dfv[c].to_numpy() for k, c in SUBSCORE_COLUMNS.items()})
                _reply(out)
            else:
                _reply({"error": f"unknown op {op}"})
        except Exception as exc:  # noqa: BLE001 - the coordinator reports it with the token
            import traceback

            _reply({"error": f"{type(exc).__name__}: {exc}", "tb": traceback.format_exc()[-2000:]})


# -------------------------------------------------------------------------------- coordinator
class Side:
    """One long-lived worker process answering one JSON line per request."""

    def __init__(self, name: str, argv: list[str], env: dict, log: Path):
        self.name = name
        self.logf = open(log, "w")  # noqa: SIM115 - open for the worker's life
        self.p = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.logf,
                                  env=env, text=True, bufsize=1)
        self.hello = self.read()

    def read(self) -> dict:
        while True:
            line = self.p.stdout.readline()
            if not line:
                raise RuntimeError(f"the {self.name} worker died (see {self.logf.name})")
            line = line.strip()
            if line.startswith("{"):
                try:
                    return json.loads(line)
                except json.JSONDecodeError:
                    pass
            self.logf.write(f"[stdout] {line}\n")

    def ask(self, req: dict) -> dict:
        self.p.stdin.write(json.dumps(req) + "\n")
        self.p.stdin.flush()
        r = self.read()
        if r.get("error") and "ms" not in r:
            raise RuntimeError(f"{self.name}: {req['op']} {req.get('token')}: {r['error']}\n{r.get('tb', '')}")
        return r

    def close(self) -> None:
        try:
            self.ask({"op": "quit"})
        except (RuntimeError, OSError, BrokenPipeError):
            pass
        self.p.wait(timeout=60)


def oracle_python(given: str | None) -> str | None:
    """The oracle venv's python if it imports navsim and nuplan, else None."""
    python = given or os.environ.get("NAVSAFE_ORACLE_PYTHON")
    if not python or not Path(python).is_file():
        return None
    ok = subprocess.run([python, "-c", "import navsim, nuplan"], capture_output=True).returncode == 0
    return python if ok else None


def _row(name: str, e: dict, goal_key: str | None, extra: str = "") -> str:
    nav, ns = e["navsim_ms_median"], e["navsafe_ms_median"]
    ratio = e["ratio_of_medians"]
    lo, hi = e["per_token_ratio_range"]
    goal = GOALS.get(goal_key or "")
    met = "" if goal is None else (f">= {goal:.0f}x: {'yes' if ratio >= goal else 'no'}")
    ctx = e.get("navsafe_ctx_ms_median")
    with_ctx = f"{nav / (ns + ctx):.1f}x" if ctx is not None else "-"
    ctx_s = f"{ctx:.2f}" if ctx is not None else "-"
    return (f"| {name} | {e['n']} | {nav:.1f} | {ns:.2f} | {ctx_s} | **{ratio:.1f}x** | {with_ctx} | "
            f"{lo:.1f}-{hi:.1f}x | {met}{extra} |")


def table(summary: dict, meta: dict) -> str:
    """The Markdown table of one run's summary."""
    names = {"cache": "metric-cache build per token", "eval": "eval per token, cache present (human)"}
    lines = [f"Measured {meta['date']} on {meta['machine']}; load (1 min) {meta['load']}; world {meta['world']}; "
             f"NAVSIM v1.1 at navsim `3e8291b`, nuplan-devkit v1.2 (`../shared/oracle`), one interleaved run, "
             f"{summary['tokens']} tokens, BLAS threads 1.", "",
             "| work | tokens | NAVSIM ms (median) | navsafe ms (median) | navsafe context ms | ratio | ratio with context "
             "| per-token ratios | goal |", "|---|---|---|---|---|---|---|---|---|"]
    phases = [p for p in summary if p in ("cache", "eval") or (p.startswith("score") and p[5:].isdigit())]
    for ph in sorted(phases, key=lambda p: (p[:5], int(p[5:]) if p[5:].isdigit() else 0)):
        e = summary[ph]
        if "navsafe_ms_median" not in e:
            continue
        name = names.get(ph, f"{ph[5:]} proposal{'s' if ph[5:] != '1' else ''}")
        extra = ""
        if "ratio_vs_VocabularyScorer8_of_medians" in e:
            r8 = e["ratio_vs_VocabularyScorer8_of_medians"]
            extra = (f"; VocabularyScorer {e['navsafe_vocab8_ms_median']:.0f} ms: {r8:.0f}x "
                     f"({'yes' if r8 >= GOALS['score8192'] else 'no'})")
        lines.append(_row(name, e, ph if ph in GOALS else None, extra))
    agree = summary.get("discrete_unequal_on_proposals")
    if isinstance(agree, dict) and agree:
        parts = [f"{k}: {v['proposals']} proposals, unequal NC {v['NC']}, DAC {v['DAC']}, DDC {v['DDC']}, "
                 f"TTC {v['TTC']}, C {v['C']}" for k, v in sorted(agree.items())]
        lines += ["", "Discrete subscores of every scored proposal against NAVSIM's: " + "; ".join(parts) + "."]
    return "\n".join(lines) + "\n"


def write_docs(text: str) -> None:
    write_between_markers(DOCS, START, END, text, "Beside NAVSIM v1.1 (benchmarks/bench_vs_navsim.py)")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("mode", nargs="?", default="run", choices=["run", "worker"])
    ap.add_argument("--oracle-python", help="NAVSIM v1.1's venv python (default $NAVSAFE_ORACLE_PYTHON)")
    ap.add_argument("--oracle-scripts", type=Path, default=ORACLE_SCRIPTS, help="the oracle's speed.py / fidelity.py")
    ap.add_argument("--world", type=Path, help="an embedded world (default: a quick world of --seed in --work)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/navsafe-bench-vs-navsim"))
    ap.add_argument("--seed", type=int, default=2412, help="the world's seed (one nobody tuned on)")
    ap.add_argument("--tokens", type=int, default=40)
    ap.add_argument("--tokens-per-n", default="1:40,50:40,1000:10,8192:5", help="N:tokens for each scoreN phase")
    ap.add_argument("--phases", default="cache,eval,score1,score50,score1000,score8192")
    ap.add_argument("--write-docs", action="store_true", help="put the table into docs/benchmarks.md")
    # worker-mode arguments (the coordinator passes them)
    ap.add_argument("--out")
    ap.add_argument("--filter-yaml")
    ap.add_argument("--navsafe-cache")
    ap.add_argument("--vocab", default=str(REPO / "navsafe" / "resources" / "vocab" / "hydra_mdp_8192.npy"))
    a = ap.parse_args()
    if a.mode == "worker":
        worker(a)
        return
    python = oracle_python(a.oracle_python)
    if python is None or not (a.oracle_scripts / "speed.py").is_file():
        print("skipped: NAVSIM v1.1 is not built here (build it with ../shared/oracle/setup.sh, then pass "
              "--oracle-python ORACLE/venv/bin/python or set NAVSAFE_ORACLE_PYTHON)")
        return
    sys.path.insert(0, str(a.oracle_scripts))
    import speed  # the oracle's coordinator helpers: token pick and summary

    work = a.work.resolve()
    work.mkdir(parents=True, exist_ok=True)
    world = a.world.resolve() if a.world else work / "W"
    if not (world / "navsim_logs").is_dir():
        print(f"generating the quick world of seed {a.seed} in {world}", flush=True)
        subprocess.run([sys.executable, "-m", "navsafe", "world", "generate", "--preset", "quick", "--seed",
                        str(a.seed), "--workers", "2", "--out", str(world), "--overwrite"], check=True)
    navsim_out = work / "navsim"
    navsim_cache = navsim_out / "metric_cache"
    env = dict(os.environ, **{v: "1" for v in THREAD_VARS})
    cats = world / "navsafe_world" / "token_categories.csv"
    test_tokens = [r.split(",")[0] for r in cats.read_text().splitlines()[1:] if r.split(",")[1] == "test"]
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter

    navtest = world / "scene_filters" / "navtest.yaml"
    filtered = set(SceneLoader(world, "test", read_scene_filter(navtest)).tokens())
    tokens = speed.pick_tokens(world, filtered & set(test_tokens), a.tokens, 11)
    have = {p.parent.name for p in navsim_cache.rglob("metric_cache.pkl")} if navsim_cache.is_dir() else set()
    if set(tokens) - have:
        sample = work / "tokens.txt"
        sample.write_text("\n".join(tokens) + "\n")
        print(f"NAVSIM: metric caches of {len(tokens)} tokens", flush=True)
        subprocess.run([python, str(a.oracle_scripts / "fidelity.py"), "cache", "--world", str(world), "--out",
                        str(navsim_out), "--workers", "1", "--sample-tokens", str(sample)], check=True, env=env,
                       stdout=subprocess.DEVNULL)
        have = {p.parent.name for p in navsim_cache.rglob("metric_cache.pkl")}
        tokens = [t for t in tokens if t in have]
    import yaml

    out = work / "run"
    out.mkdir(exist_ok=True)
    for old in (out / "scores").glob("*.npz") if (out / "scores").is_dir() else []:
        old.unlink()
    base = yaml.safe_load(navtest.read_text())
    base["tokens"] = tokens
    filt = out / "speed_tokens.yaml"
    filt.write_text(yaml.safe_dump(base))
    common = ["--world", str(world), "--out", str(out), "--filter-yaml", str(filt), "--vocab", a.vocab]
    load = [speed.loadavg()[0]]
    sides = {"navsim": Side("navsim", [python, str(a.oracle_scripts / "speed.py"), "worker-navsim", *common,
                                       "--navsim-cache", str(navsim_cache)], env, out / "worker_navsim.log"),
             "navsafe": Side("navsafe", [sys.executable, __file__, "worker", *common,
                                         "--navsafe-cache", str(world / "metric_cache")], env,
                             out / "worker_navsafe.log")}
    rec = open(out / "timings.jsonl", "w")  # noqa: SIM115

    def both(i: int, req: dict, tag: str) -> None:
        for side in (["navsim", "navsafe"] if i % 2 == 0 else ["navsafe", "navsim"]):
            r = sides[side].ask(req)
            load.append(speed.loadavg()[0])
            rec.write(json.dumps({"phase": tag, "side": side, "token": req.get("token"), "i": i,
                                  "load1": load[-1], **{k: v for k, v in r.items() if k != "tb"}}) + "\n")
        rec.flush()

    for t in tokens[:4]:  # warm-up, not recorded: imports, maps, first calls
        for s in sides.values():
            s.ask({"op": "cache", "token": t})
            s.ask({"op": "eval", "token": t})
            s.ask({"op": "score", "token": t, "idx": [0]})
    per_n = {int(k): int(v) for k, v in (x.split(":") for x in a.tokens_per_n.split(","))}
    import random

    rng = random.Random(12)
    for phase in a.phases.split(","):
        t_phase = time.time()
        if phase in ("cache", "eval"):
            for i, t in enumerate(tokens):
                both(i, {"op": phase, "token": t}, phase)
        else:
            n = int(phase[5:])
            idx = list(range(8192)) if n >= 8192 else sorted(rng.sample(range(8192), n))
            for i, t in enumerate(tokens[: per_n.get(n, len(tokens))]):
                both(i, {"op": "score", "token": t, "idx": idx if n > 1 else [rng.randrange(8192)]}, phase)
        print(f"{phase}: {time.time() - t_phase:.0f} s, load {speed.loadavg()[0]:.2f}", flush=True)
    for s in sides.values():
        s.close()
    rec.close()
    summary = speed.summarize(out, tokens)
    meta = {"date": time.strftime("%Y-%m-%d"), "machine": machine(), "load": f"{min(load):.2f}-{max(load):.2f}",
            "world": f"quick, seed {a.seed}" if a.world is None else str(a.world)}
    summary["meta"] = meta
    (out / "speed_summary.json").write_text(json.dumps(summary, indent=1))
    text = table(summary, meta)
    (out / "table.md").write_text(text)
    print(text)
    if a.write_docs:
        write_docs(text)
        print(f"written into {DOCS}")


if __name__ == "__main__":
    main()
