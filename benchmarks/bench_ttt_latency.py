"""Latency of Centaur's variants against the base planner on the CPU, in one process, on the same
tokens (issue 10: base, +TTT synchronous, +TTT asynchronous, +fallback, as ratios to the base).

Usage::

    .venv/bin/python benchmarks/bench_ttt_latency.py --checkpoint models/hydra-s0 --data-root W [--tokens 30]

Every agent plans every token (interleaved, so that drift of a shared machine hits all alike) with
one torch thread; the agent's own ``latency_ms`` is used (features of the current frame + forward +
choice, plus TTT; the history frames' sensor decoding is excluded, as a deployed planner did it at
their own time). Rows:

* ``hydra`` (base), ``hydra_fallback`` (cluster entropy, 0.5 ln 5);
* ``centaur`` synchronous (F = 4, the current frame included, as in Table 1);
* ``centaur strict`` synchronous (the 3 history frames only) and ``strict + asynchronous`` (the
  history gradients in a background thread while the current frame's perception runs: it gains
  only where that thread has a free core: run this with nothing else on the machine);
* ``amortised``: strict + asynchronous minus the time the current frame waited for the history
  gradients (``agent_ttt_wait_ms``). Those need only past frames, so a deployed planner computes them
  in the 0.5 s between frames; what remains on the critical path is the current frame's forward,
  the step and the second choice.

Prints the median per row and its ratio to the base, and the machine.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
from pathlib import Path

import torch


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--data-root", type=Path, required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--tokens", type=int, default=30)
    args = ap.parse_args()

    from centaur.agents import CentaurAgent, HydraAgent, HydraFallbackAgent
    from navsafe.data.loader import SceneLoader

    torch.set_num_threads(1)
    ck = str(args.checkpoint)
    agents = {
        "hydra (base)": HydraAgent(checkpoint=ck, threads=1),
        "hydra_fallback (cluster)": HydraFallbackAgent(checkpoint=ck, threads=1),
        "centaur, synchronous (F=4)": CentaurAgent(checkpoint=ck, threads=1),
        "centaur strict, synchronous": CentaurAgent(checkpoint=ck, threads=1, strict=True),
        "centaur strict, asynchronous": CentaurAgent(checkpoint=ck, threads=1, strict=True, asynchronous=True),
    }
    for agent in agents.values():
        agent.initialize()
    sensor = agents["centaur, synchronous (F=4)"].get_sensor_config()
    loader = SceneLoader(args.data_root, args.split, sensor_config=sensor)
    tokens = loader.tokens()[: args.tokens + 1]
    samples: dict[str, list[float]] = {name: [] for name in agents}
    samples["centaur strict, asynchronous, amortised"] = []
    for i, token in enumerate(tokens):
        ai = loader.agent_input(token)
        for name, agent in agents.items():
            agent.compute_trajectory(ai)
            if i == 0:  # warm-up
                continue
            ms = agent.last_extras["latency_ms"]
            samples[name].append(ms)
            if name == "centaur strict, asynchronous":
                samples[name + ", amortised"].append(ms - agent.last_extras["ttt_wait_ms"])
        print(f"token {i + 1}/{len(tokens)}", flush=True)
    base = statistics.median(samples["hydra (base)"])
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores; torch {torch.__version__}, 1 thread per agent, CPU")
    print(f"checkpoint {ck}; {len(tokens) - 1} tokens of {args.split} after one warm-up; median latency per token")
    print("| row | median ms | x base |")
    print("|---|---|---|")
    for name, values in samples.items():
        med = statistics.median(values)
        print(f"| {name} | {med:.1f} | {med / base:.2f} |")


if __name__ == "__main__":
    main()
