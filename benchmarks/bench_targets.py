"""Distillation-target throughput: all vocabulary trajectories of one token, the path
``navsafe centaur targets`` takes per token (read the metric cache, build a fresh scoring context,
score every trajectory), on one core.

Usage::

    .venv/bin/python benchmarks/bench_targets.py --data-root W [--split trainval] [--tokens 20] [--vocab hydra_mdp_8192]

W must hold metric caches for the split (an embedded world keeps the ones its filtering built in
W/metric_cache). Prints per-token seconds (mean, median, min over the tokens, after one warm-up),
the share of each stage and the per-proposal cost. Issue 9's goal: <= 0.3 s per token for 8192.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data-root", type=Path, required=True)
    ap.add_argument("--split", default="trainval")
    ap.add_argument("--tokens", type=int, default=20)
    ap.add_argument("--vocab", default="hydra_mdp_8192")
    ap.add_argument("--cache", type=Path, default=None)
    args = ap.parse_args()

    from navsafe.data.loader import SceneLoader
    from navsafe.pdms.api import limit_blas_for_process, score_trajectories
    from navsafe.pdms.cache_store import MetricCacheStore
    from navsafe.vocab import load_vocabulary

    limit_blas_for_process()
    loader = SceneLoader(args.data_root, args.split)
    store = MetricCacheStore(args.cache or args.data_root / "metric_cache")
    tokens = [t for t in loader.tokens() if store.has(t)]
    if not tokens:
        raise SystemExit(f"{args.data_root}: no metric caches for split {args.split}")
    rng = np.random.default_rng(0)
    tokens = [tokens[i] for i in sorted(rng.choice(len(tokens), min(args.tokens + 1, len(tokens)), replace=False))]
    vocab = load_vocabulary(args.vocab)
    poses = np.asarray(vocab.poses, dtype=np.float64)
    read_s, ctx_s, score_s = [], [], []
    for i, token in enumerate(tokens):
        t0 = time.perf_counter()
        cache = store.load(token)
        t1 = time.perf_counter()
        ctx = cache.scoring_context()
        t2 = time.perf_counter()
        score_trajectories(poses, ctx, interval_s=vocab.interval_s)
        t3 = time.perf_counter()
        if i:  # the first is a warm-up
            read_s.append(t1 - t0)
            ctx_s.append(t2 - t1)
            score_s.append(t3 - t2)
    total = np.array(read_s) + np.array(ctx_s) + np.array(score_s)
    print(f"machine: {_cpu_model()} ({platform.machine()}), {time.strftime('%Y-%m-%d %H:%M')}; one core "
          "(BLAS limited to 1 thread)")
    print(f"vocabulary {vocab.name}: {vocab.size} trajectories x {vocab.num_poses} poses; {len(total)} tokens of "
          f"{args.split} in {args.data_root}")
    print(f"per token: mean {total.mean():.3f} s, median {np.median(total):.3f} s, min {total.min():.3f} s "
          f"(read {np.mean(read_s) * 1e3:.1f} ms, context {np.mean(ctx_s) * 1e3:.1f} ms, "
          f"score {np.mean(score_s):.3f} s); {total.mean() / vocab.size * 1e6:.1f} us per proposal")
    print("goal (issue 9): <= 0.300 s per token for 8192 proposals")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "?"


if __name__ == "__main__":
    main()
