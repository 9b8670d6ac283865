"""Distillation-target throughput: all vocabulary trajectories of one token, the path
``navsafe centaur targets`` takes per token (read the metric cache, build a fresh scoring context,
score every trajectory), on one core.

Usage::

    .venv/bin/python benchmarks/bench_targets.py --data-root W [--split trainval] [--tokens 20] [--vocab hydra_mdp_8192]
        [--run-length 5] [--stride 2] [--stages]

W must hold metric caches for the split (an embedded world keeps the ones its filtering built in
W/metric_cache). ``--path vocabulary`` (default) scores as the targets job does, with one
``navsafe.pdms.vocabulary_scorer.VocabularyScorer`` (fixed work per truncation pattern, built on the
warm-up token); ``--path api`` with ``score_trajectories`` per token. ``--compare`` runs both on
every token, in alternating order, and prints their ratio and the largest differences per column.
Prints per-token seconds (mean, median, min over the tokens, after one warm-up),
the share of each stage and the per-proposal cost. Issue 9's goal: <= 0.3 s per token for 8192.
Tokens are taken as the targets job meets them: runs of ``--run-length`` tokens in split order, every
``--stride``-th (what one of two workers scores; tokens of one log share their map grid), starting at
random places; ``--run-length 1`` samples single tokens (every map grid then built afresh).
``--stages`` then times the scorer's own stages on the same tokens (interpolation, rollout,
footprint, map grid build and queries, NC, DAC + DDC, TTC, comfort, progress), run one after
another as ``score_trajectories`` runs them, 2048 proposals a batch.
"""

from __future__ import annotations

import argparse
import platform
import time
from pathlib import Path

import numpy as np
from docs_report import cpu_model


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data-root", type=Path, required=True)
    ap.add_argument("--split", default="trainval")
    ap.add_argument("--tokens", type=int, default=20)
    ap.add_argument("--vocab", default="hydra_mdp_8192")
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--run-length", type=int, default=5, help="consecutive tokens per run (1: independent tokens)")
    ap.add_argument("--stride", type=int, default=2, help="take every STRIDE-th token within a run (workers)")
    ap.add_argument("--stages", action="store_true", help="also time the scorer's stages")
    ap.add_argument("--path", choices=("vocabulary", "api"), default="vocabulary",
                    help="VocabularyScorer (what `navsafe centaur targets` runs) or score_trajectories")
    ap.add_argument("--compare", action="store_true", help="also time the other path on the same tokens")
    args = ap.parse_args()

    from navsafe.data.loader import SceneLoader
    from navsafe.pdms.api import limit_blas_for_process, score_trajectories
    from navsafe.pdms.cache_store import MetricCacheStore
    from navsafe.pdms.vocabulary_scorer import VocabularyScorer
    from navsafe.vocab import load_vocabulary

    limit_blas_for_process()
    loader = SceneLoader(args.data_root, args.split)
    store = MetricCacheStore(args.cache or args.data_root / "metric_cache")
    tokens = [t for t in loader.tokens() if store.has(t)]
    if not tokens:
        raise SystemExit(f"{args.data_root}: no metric caches for split {args.split}")
    tokens = _sample_runs(tokens, args.tokens + 1, max(1, args.run_length), max(1, args.stride))
    vocab = load_vocabulary(args.vocab)
    poses = np.asarray(vocab.poses, dtype=np.float64)
    scorer = VocabularyScorer(poses, vocab.interval_s)
    paths = {"vocabulary": lambda ctx: scorer.score(ctx).to_numpy(),
             "api": lambda ctx: score_trajectories(poses, ctx, interval_s=vocab.interval_s).to_numpy()}
    other = "api" if args.path == "vocabulary" else "vocabulary"
    read_s, ctx_s, score_s, other_s = [], [], [], []
    worst = None
    for i, token in enumerate(tokens):
        t0 = time.perf_counter()
        cache = store.load(token)
        t1 = time.perf_counter()
        ctx = cache.scoring_context()
        t2 = time.perf_counter()
        if args.compare and i % 2:  # the other path first on odd tokens: both meet warm and cold map grids
            t_other = time.perf_counter()
            b = paths[other](store.load(token).scoring_context())
            other_seconds = time.perf_counter() - t_other
            t2 = time.perf_counter()
        a = paths[args.path](ctx)
        t3 = time.perf_counter()
        if args.compare and not i % 2:
            t_other = time.perf_counter()
            b = paths[other](store.load(token).scoring_context())
            other_seconds = time.perf_counter() - t_other
        if args.compare:
            diff = np.abs(a - b).max(axis=0)
            worst = diff if worst is None else np.maximum(worst, diff)
        if i:  # the first is a warm-up (and builds the vocabulary path's plan)
            read_s.append(t1 - t0)
            ctx_s.append(t2 - t1 - (other_seconds if args.compare and i % 2 else 0.0))
            score_s.append(t3 - t2)
            if args.compare:
                other_s.append(other_seconds)
    total = np.array(read_s) + np.array(ctx_s) + np.array(score_s)
    print(f"machine: {cpu_model()} ({platform.machine()}), {time.strftime('%Y-%m-%d %H:%M')}; one core "
          "(BLAS limited to 1 thread)")
    print(f"vocabulary {vocab.name}: {vocab.size} trajectories x {vocab.num_poses} poses; {len(total)} tokens of "
          f"{args.split} in {args.data_root} (runs of {args.run_length}, every {args.stride}. token); path "
          f"{args.path} ({scorer.plans_built} plan(s) built)")
    print(f"per token: mean {total.mean():.3f} s, median {np.median(total):.3f} s, min {total.min():.3f} s "
          f"(read {np.mean(read_s) * 1e3:.1f} ms, context {np.mean(ctx_s) * 1e3:.1f} ms, "
          f"score {np.mean(score_s):.3f} s); {total.mean() / vocab.size * 1e6:.1f} us per proposal")
    print("goal (issue 9): <= 0.300 s per token for 8192 proposals")
    if args.compare:
        from navsafe.pdms.states import RESULT_COLUMNS

        print(f"path {other} on the same tokens: score {np.mean(other_s):.3f} s per token; {args.path} / {other} = "
              f"{np.mean(score_s) / np.mean(other_s):.3f}")
        print("largest |difference| per column: " + ", ".join(f"{c} {v:.2g}" for c, v in zip(RESULT_COLUMNS, worst)))
    if args.stages:
        stage_times(store, tokens[1:], poses, vocab.interval_s, args.path)


def _sample_runs(tokens: list[str], count: int, run_length: int, stride: int) -> list[str]:
    """``count`` tokens: runs of ``run_length`` tokens ``stride`` apart in split order, at seeded random
    starts (``np.random.default_rng(0)``), runs disjoint and in order."""
    span = (run_length - 1) * stride + 1
    n_runs = -(-count // run_length)
    if n_runs * span > len(tokens):
        return tokens[:count]
    rng = np.random.default_rng(0)
    # disjoint runs: n_runs sorted slots in the tokens left after reserving the runs' spans
    slots = np.sort(rng.choice(len(tokens) - n_runs * span + n_runs, n_runs, replace=False))
    starts = slots + np.arange(n_runs) * (span - 1)
    picked = [tokens[s + k * stride] for s in starts for k in range(run_length)]
    return picked[:count]


def stage_times(store, tokens: list[str], poses: np.ndarray, interval_s: float, path: str = "vocabulary",
                batch_size: int = 2048) -> None:
    """Per-token time of each stage of ``VocabularyScorer.score`` (``path="vocabulary"``) or of
    ``score_trajectories`` (``"api"``): the same calls, timed one by one."""
    from navsafe.pdms import map_context
    from navsafe.pdms.api import hint_query_region, with_reference
    from navsafe.pdms.areas import _unique_points, ego_areas
    from navsafe.pdms.box_hits import ego_frame, rectangle_table
    from navsafe.pdms.collisions import no_at_fault_collisions
    from navsafe.pdms.comfort import comfort
    from navsafe.pdms.dac import drivable_area_compliance
    from navsafe.pdms.ddc import driving_direction_compliance
    from navsafe.pdms.footprint import ego_footprint
    from navsafe.pdms.interpolation import interpolate_poses
    from navsafe.pdms.progress import raw_progress
    from navsafe.pdms.simulation import simulate_with_trig
    from navsafe.pdms.states import BoxPoint
    from navsafe.pdms.ttc import time_to_collision
    from navsafe.pdms.vocabulary_scorer import VocabularyScorer

    scorer = VocabularyScorer(poses, interval_s, batch_size)
    if path == "vocabulary":  # its plan is built once per pattern (on the warm-up token in main): not timed
        scorer._plan(store.load(tokens[0]).scoring_context().timestamp_us)

    getattr(map_context, "_SHARED_GRIDS", {}).clear()  # the timed pass above left its grids: start as it did
    spent: dict[str, float] = {}

    clock = [time.perf_counter()]

    def tick(name: str) -> None:
        """Charge the time since the last tick to ``name``."""
        now = time.perf_counter()
        spent[name] = spent.get(name, 0.0) + now - clock[0]
        clock[0] = now

    def api_rollouts(ctx):
        for start in range(0, len(poses), batch_size):
            refs = interpolate_poses(poses[start : start + batch_size], ctx.initial_state, interval_s,
                                     ctx.timestamp_us, ctx.config)
            poses_with_reference = with_reference(refs, ctx)
            tick("interpolation")
            states, cos, sin = simulate_with_trig(poses_with_reference, ctx.initial_state, ctx.config)
            tick("rollout (tracker + bicycle)")
            yield states, cos, sin

    def vocabulary_rollouts(ctx):
        for _rows, states, cos, sin in scorer.rollouts(ctx):
            tick("rollouts (reference, planned + placed, standstill rows)")
            yield states, cos, sin

    rollouts = vocabulary_rollouts if path == "vocabulary" else api_rollouts
    for token in tokens:
        clock[0] = time.perf_counter()
        ctx = store.load(token).scoring_context()
        cfg, mc = ctx.config, ctx.map_context
        hint_query_region(scorer._hull_xy if path == "vocabulary" else poses, ctx)
        tick("read + context")
        for states, cos, sin in rollouts(ctx):
            footprint = ego_footprint(states, cfg, (cos, sin))
            coords = footprint.coords
            tick("footprint")
            if mc.membership_grid is None:
                xs, ys, _ = _unique_points(coords)
                mc._membership_grid_for(xs.ravel(), ys.ravel())
                tick("map grid build")
            areas = ego_areas(coords, mc)
            tick("map grid queries + area flags")
            table = rectangle_table(footprint.boxes)
            envelopes = ego_frame(states).table_envelopes(table, coords[:, :, : BoxPoint.CENTER])
            tick("envelopes")
            no_at_fault_collisions(states, coords, areas, ctx.observation, cfg, envelopes, table)
            tick("NC")
            drivable_area_compliance(areas)
            driving_direction_compliance(coords, areas, cfg)
            tick("DAC + DDC")
            time_to_collision(states, coords, areas, ctx.observation, mc, cfg, envelopes, table,
                              (footprint.cos, footprint.sin))
            tick("TTC")
            comfort(states, cfg)
            tick("comfort")
            raw_progress(coords, mc)
            tick("progress")
    total = sum(spent.values())
    print(f"stages ({len(tokens)} tokens, {batch_size} proposals a batch):")
    for name, seconds in spent.items():
        print(f"  {name:32s} {seconds / len(tokens) * 1e3:7.1f} ms per token  {seconds / total * 100:5.1f} %")
    print(f"  {'total':32s} {total / len(tokens) * 1e3:7.1f} ms per token")


if __name__ == "__main__":
    main()
