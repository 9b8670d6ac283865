"""Vocabulary-scoring time of two checkouts, token by token in alternation on one core.

Usage::

    .venv/bin/python benchmarks/ab_targets.py --a CHECKOUT_A --b CHECKOUT_B --data-root W [--tokens 41]

Each checkout runs in a process of its own (``PYTHONPATH`` = the checkout, pinned to one core with
``taskset`` where it exists) that loads the vocabulary once and then scores the tokens it is sent, as
``bench_targets.py`` does (read the metric cache, fresh context, all 8192 trajectories): with
``VocabularyScorer`` where the checkout has it (what its targets job runs), else ``score_trajectories``. Token ``i`` is
scored by A then B (B then A for odd ``i``), so both see the same machine: on a shared VM whose speed
drifts by 20 % within minutes, runs one after the other compare the drift, not the code. Tokens are
``bench_targets.py``'s runs of 5, every second one (``--run-length``, ``--stride``; ``--run-length 1``:
independent tokens); the first is a warm-up. Prints per-token means and
the ratio B / A.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

_WORKER = r'''
import sys, time
import numpy as np
sys.path.insert(0, {bench!r})
from bench_targets import _sample_runs
from pathlib import Path
from navsafe.data.loader import SceneLoader
from navsafe.pdms.api import limit_blas_for_process, score_trajectories
from navsafe.pdms.cache_store import MetricCacheStore
from navsafe.vocab import load_vocabulary
limit_blas_for_process()
root = Path({root!r})
store = MetricCacheStore(root / "metric_cache")
tokens = _sample_runs([t for t in SceneLoader(root, {split!r}).tokens() if store.has(t)], {n}, {run_length}, {stride})
vocab = load_vocabulary({vocab!r})
poses = np.asarray(vocab.poses, dtype=np.float64)
try:  # the targets job's scorer where the checkout has it
    from navsafe.pdms.vocabulary_scorer import VocabularyScorer
    score = VocabularyScorer(poses, vocab.interval_s).score
except ImportError:
    def score(ctx):
        return score_trajectories(poses, ctx, interval_s=vocab.interval_s)
print("ready", len(tokens), flush=True)
for line in sys.stdin:
    t0 = time.perf_counter()
    score(store.load(tokens[int(line)]).scoring_context())
    print(f"{{time.perf_counter() - t0:.6f}}", flush=True)
'''


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--a", type=Path, required=True, help="checkout A (its root: navsafe/ inside)")
    ap.add_argument("--b", type=Path, required=True, help="checkout B")
    ap.add_argument("--data-root", type=Path, required=True)
    ap.add_argument("--split", default="trainval")
    ap.add_argument("--tokens", type=int, default=41)
    ap.add_argument("--vocab", default="hydra_mdp_8192")
    ap.add_argument("--core", type=int, default=0)
    ap.add_argument("--run-length", type=int, default=5, help="consecutive tokens per run (1: independent tokens)")
    ap.add_argument("--stride", type=int, default=2, help="take every STRIDE-th token within a run")
    args = ap.parse_args()
    code = _WORKER.format(bench=str(Path(__file__).resolve().parent), root=str(args.data_root.resolve()),
                          split=args.split, n=args.tokens, vocab=args.vocab, run_length=max(1, args.run_length),
                          stride=max(1, args.stride))
    pin = ["taskset", "-c", str(args.core)] if shutil.which("taskset") else []
    procs = {}
    for name, checkout in (("A", args.a), ("B", args.b)):
        if not (checkout / "navsafe" / "__init__.py").is_file():
            raise SystemExit(f"{checkout}: not a navsafe checkout (no navsafe/__init__.py)")
        env = {**os.environ, "PYTHONPATH": str(checkout.resolve()), "PYTHONDONTWRITEBYTECODE": "1"}
        p = subprocess.Popen([*pin, sys.executable, "-c", code], cwd=checkout, env=env, stdin=subprocess.PIPE,
                             stdout=subprocess.PIPE, text=True)
        head = p.stdout.readline().split()
        if not head or head[0] != "ready":
            raise SystemExit(f"checkout {name} ({checkout}) did not start")
        procs[name] = p
    n = int(head[1])
    times: dict[str, list[float]] = {"A": [], "B": []}
    for i in range(n):
        for name in ("A", "B") if i % 2 == 0 else ("B", "A"):
            procs[name].stdin.write(f"{i}\n")
            procs[name].stdin.flush()
            times[name].append(float(procs[name].stdout.readline()))
        if sys.stderr.isatty():
            print(f"\rtoken {i + 1}/{n}", end="", file=sys.stderr, flush=True)
        elif (i + 1) % 10 == 0 or i + 1 == n:  # a log gets a line every 10 tokens
            print(f"token {i + 1}/{n}", file=sys.stderr, flush=True)
    if sys.stderr.isatty():
        print(file=sys.stderr)
    for p in procs.values():
        p.stdin.close()
        p.wait()
    a, b = np.array(times["A"][1:]), np.array(times["B"][1:])
    for name, checkout, t in (("A", args.a, a), ("B", args.b, b)):
        print(f"{name} {checkout}: mean {t.mean():.3f} s, median {np.median(t):.3f} s, min {t.min():.3f} s per token")
    r = b / a
    print(f"B / A: ratio of means {b.mean() / a.mean():.3f}; per token median {np.median(r):.3f} "
          f"(range {r.min():.2f}-{r.max():.2f}), {len(a)} tokens after a warm-up")


if __name__ == "__main__":
    main()
