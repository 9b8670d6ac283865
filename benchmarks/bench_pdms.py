"""PDMS throughput: proposals per second for N = 1, 100, 1000, 8192 on one parity case.

Simulation (interpolation + LQR/bicycle rollout) and scoring (all subscores + pairwise EP) are timed
apart; for small N the plain reference scorer of ``tests/pdms_reference.py`` is timed as well and the
ratio printed. Peak memory is measured in a separate pass with ``tracemalloc`` (numpy reports its
allocations there). Targets: <= 2 ms per token for the agent + reference pair (N = 1), <= 0.04 ms per
proposal at N = 1000.

    python benchmarks/bench_pdms.py [--case PATH] [--n 1 100 1000 8192] [--reference-n 1 10]
"""

from __future__ import annotations

import argparse
import gc
import sys
import time
import tracemalloc
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEFAULT_CASE = REPO.parent / "shared" / "pdms-parity" / "cases" / "v036_dense_curve_right_rand.json"


def proposals(base: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """``n`` varied trajectories around a case's proposal (row 0 is the proposal itself)."""
    rng = np.random.default_rng(seed)
    out = np.repeat(base[None], n, axis=0)
    ramp = np.linspace(0.1, 1.0, base.shape[0])[None, :, None]
    out[1:, :, :2] += rng.normal(0.0, 1.5, size=(n - 1, base.shape[0], 2)) * ramp
    out[1:, :, :2] *= rng.uniform(0.3, 1.3, size=(n - 1, 1, 1))
    return out


def best_of(fn, repeat: int) -> float:
    """Best wall time of ``repeat`` runs, garbage collector off while timing (as ``timeit``)."""
    times = []
    gc.collect()
    gc.disable()
    try:
        for _ in range(repeat):
            start = time.perf_counter()
            fn()
            times.append(time.perf_counter() - start)
    finally:
        gc.enable()
    return min(times)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--case", type=Path, default=DEFAULT_CASE)
    parser.add_argument("--n", type=int, nargs="+", default=[1, 100, 1000, 8192])
    parser.add_argument("--reference-n", type=int, nargs="+", default=[1, 10])
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)

    sys.path.insert(0, str(REPO))
    from navsafe.pdms import score_trajectories
    from navsafe.pdms.api import _blas_limit
    from navsafe.pdms.interpolation import interpolate_trajectories
    from navsafe.pdms.parity import load_case
    from navsafe.pdms.scorer import aggregate, score_states
    from navsafe.pdms.simulation import simulate

    case = load_case(args.case)
    ctx = case.context
    print(f"case {case.case_id}: {ctx.observation.num_tracks} tracks, {len(ctx.map_context.polygons)} map polygons")
    print(f"{'N':>6} {'sim ms':>9} {'score ms':>9} {'total ms':>9} {'ms/prop':>9} {'prop/s':>10} {'peak MiB':>9}")

    rows = {}
    for n in args.n:
        traj = proposals(case.proposal_poses, n)

        def sim(traj=traj):
            refs = interpolate_trajectories(traj, ctx.initial_state, case.proposal_interval_s)
            return simulate(np.concatenate([ctx.reference_states[None], refs]), ctx.initial_state)

        states = sim()

        def score(states=states):
            return aggregate(score_states(states, ctx.observation, ctx.map_context))

        def total(traj=traj):
            return score_trajectories(traj, ctx, interval_s=case.proposal_interval_s)

        total()  # warm caches (grids, prepared polygons) as a long-running evaluator would have them
        repeat = args.repeat if n <= 1000 else max(1, args.repeat // 2)
        with _blas_limit():  # as score_trajectories runs them
            t_sim, t_score = best_of(sim, repeat), best_of(score, repeat)
        t_total = best_of(total, repeat)
        tracemalloc.start()
        total()
        peak = tracemalloc.get_traced_memory()[1] / 2**20
        tracemalloc.stop()
        rows[n] = t_total
        print(f"{n:>6} {t_sim * 1e3:>9.2f} {t_score * 1e3:>9.2f} {t_total * 1e3:>9.2f} {t_total / n * 1e3:>9.4f} "
              f"{n / t_total:>10.0f} {peak:>9.1f}")

    from tests.pdms_reference import reference_pairwise, reference_score, reference_simulate

    print("\nplain reference scorer (tests/pdms_reference.py) vs vectorised, same proposals")
    print(f"{'N':>6} {'ref sim ms':>11} {'ref score ms':>13} {'ref total ms':>13} {'vectorised ms':>14} {'speed-up':>9}")
    for n in args.reference_n:
        traj = proposals(case.proposal_poses, n)
        refs = interpolate_trajectories(traj, ctx.initial_state, case.proposal_interval_s)
        batch = np.concatenate([ctx.reference_states[None], refs])
        with _blas_limit():
            t_rsim = best_of(lambda batch=batch: reference_simulate(batch, ctx.initial_state), 1)
            states = simulate(batch, ctx.initial_state)
            t_rscore = best_of(lambda states=states: reference_pairwise(
                reference_score(states, ctx.observation, ctx.map_context)), 1)
        t_vec = rows.get(n) or best_of(lambda traj=traj: score_trajectories(traj, ctx), args.repeat)
        ref_total = t_rsim + t_rscore
        print(f"{n:>6} {t_rsim * 1e3:>11.1f} {t_rscore * 1e3:>13.1f} {ref_total * 1e3:>13.1f} {t_vec * 1e3:>14.2f} "
              f"{ref_total / t_vec:>8.0f}x")
    if 1 in rows:
        print(f"\nper token (agent + reference pair, N = 1): {rows[1] * 1e3:.2f} ms (target <= 2 ms)")
    if 1000 in rows:
        print(f"per proposal at N = 1000: {rows[1000] / 1000 * 1e3:.4f} ms (target <= 0.04 ms)")


if __name__ == "__main__":
    main()
