"""Fixed cost of one evaluation: a `navsafe eval` of a handful of tokens on N workers, repeated.

Usage::

    .venv/bin/python benchmarks/bench_pool_start.py --data-root DIR [--tokens 6] [--workers 2]
        [--repeats 3] [--agent human] [--agent-arg key=value ...] [--start-method forkserver|spawn]

Every call of ``evaluate`` starts a pool of worker processes, each of which builds its loader and
agent. ``reproduce`` makes about 23 such calls, the test suite hundreds. The first call of a
process also starts the fork server (and imports the heavy modules there once); the later calls
show what each further pool costs. ``--start-method spawn`` times the old way (every worker imports
numpy, scipy, torch ... again) in the same script, for an A/B on the same machine state.
Without ``--data-root`` the ``tiny`` embedded world is generated in a temporary folder.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import tempfile
import time
from datetime import datetime
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data-root", type=Path)
    ap.add_argument("--tokens", type=int, default=6)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--agent", default="human")
    ap.add_argument("--agent-arg", action="append", default=[], help="key=value, as navsafe eval takes it")
    ap.add_argument("--start-method", choices=("forkserver", "spawn"), default="forkserver")
    args = ap.parse_args()

    import navsafe.parallel as parallel
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import SceneFilter, read_scene_filter, write_scene_filter
    from navsafe.evaluate.run import EvalConfig, evaluate

    if args.start_method == "spawn":
        import multiprocessing as mp

        parallel._context = lambda *functions: mp.get_context("spawn")  # the code before 2026-12-21 night
    tmp = Path(tempfile.mkdtemp(prefix="navsafe-bench-pool-"))
    root = args.data_root
    if root is None:
        from navsafe.world.generate import generate_world

        root = tmp / "world"
        generate_world(root, "tiny", seed=0, workers=1)
    filters = sorted((root / "scene_filters").glob("navtest.yaml")) if (root / "scene_filters").is_dir() else []
    base = read_scene_filter(filters[0]) if filters else SceneFilter(frame_interval=1)
    tokens = SceneLoader(root, "test", base).tokens()[: args.tokens]
    sf_path = tmp / "tokens.yaml"
    write_scene_filter(sf_path, dataclasses.replace(base, tokens=tuple(tokens)))
    kwargs = dict(a.split("=", 1) for a in args.agent_arg)
    if "checkpoint" in kwargs or args.agent not in ("human", "constant_velocity", "pdm_closed"):
        import torch  # noqa: F401 - as reproduce and the eval CLI have it before their first pool

    from bench_targets import _cpu_model  # benchmarks/ is this script's folder, first on sys.path

    print(f"machine: {_cpu_model()} ({platform.machine()}), "
          f"{datetime.now():%Y-%m-%d %H:%M}; start method {args.start_method}")
    times = []
    for i in range(args.repeats):
        t0 = time.perf_counter()
        evaluate(EvalConfig(args.agent, str(root), "test", str(sf_path), agent_kwargs=kwargs), tmp / f"run{i}",
                 workers=args.workers)
        times.append(time.perf_counter() - t0)
        print(f"call {i + 1}: {times[-1]:.2f} s ({len(tokens)} tokens, {args.workers} workers, agent {args.agent})")
    if len(times) > 1:
        later = sorted(times[1:])
        first = " (starts the fork server)" if args.start_method == "forkserver" else ""
        print(f"first call {times[0]:.2f} s{first}; later calls median {later[len(later) // 2]:.2f} s")


if __name__ == "__main__":
    main()
