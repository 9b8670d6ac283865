"""Latency of the Hydra-style planner on the CPU: forward on the whole vocabulary for one token
(batch 1), the agent's whole step (features from the sensors + forward + choice), and one training
step of the mini preset (batch 16, 512 queried trajectories, forward + backward + AdamW).

Usage::

    .venv/bin/python benchmarks/bench_hydra.py --checkpoint models/hydra-s0 --data-root W [--tokens 20] [--threads 1]

W's navtest tokens give the inputs. Prints median and mean over the tokens after one warm-up.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time
from pathlib import Path

import numpy as np
import torch


def _ms(samples: list[float]) -> str:
    return f"median {1000 * statistics.median(samples):.1f} ms, mean {1000 * statistics.fmean(samples):.1f} ms"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--checkpoint", type=Path, required=True)
    ap.add_argument("--data-root", type=Path, required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--tokens", type=int, default=20)
    ap.add_argument("--threads", type=int, default=1)
    args = ap.parse_args()

    from centaur.agents import HydraAgent
    from centaur.hydra import hydra_loss
    from navsafe.data.loader import SceneLoader

    torch.set_num_threads(args.threads)
    agent = HydraAgent(checkpoint=str(args.checkpoint), threads=args.threads)
    agent.initialize()
    loader = SceneLoader(args.data_root, args.split, sensor_config=agent.get_sensor_config())
    tokens = loader.tokens()[: args.tokens + 1]
    inputs = [loader.agent_input(t) for t in tokens]
    feats = [{k: v[None] for k, v in agent.features(ai).items()} for ai in inputs]
    k = len(agent.vocab.poses)

    forward, step = [], []
    for i, (ai, f) in enumerate(zip(inputs, feats)):
        t0 = time.perf_counter()
        agent.choose(f)
        t1 = time.perf_counter()
        agent.compute_trajectory(ai)
        t2 = time.perf_counter()
        if i:  # the first is the warm-up
            forward.append(t1 - t0)
            step.append(t2 - t1)

    model = agent.model.train()
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    rng = np.random.default_rng(0)
    batch = {key: torch.as_tensor(np.concatenate([feats[i % len(feats)][key] for i in range(16)]))
             for key in ("image", "bev", "ego")}
    vocab = torch.from_numpy(np.array(agent.vocab.poses, dtype=np.float32))
    train = []
    for i in range(6):
        q = torch.as_tensor(rng.choice(k, min(512, k), replace=False))
        targets = torch.rand(16, len(q), 7)
        human = vocab[q[:16], 4::5, :2]
        t0 = time.perf_counter()
        logits = model(batch["image"], batch["bev"], batch["ego"], vocab[q])
        loss, _ = hydra_loss(logits, vocab[q][:, 4::5, :2], human, targets)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if i:
            train.append(time.perf_counter() - t0)

    print(f"machine: {platform.machine()}, {platform.processor() or '?'}; torch {torch.__version__}, "
          f"{args.threads} thread(s), CPU")
    print(f"checkpoint {args.checkpoint}: {sum(p.numel() for p in model.parameters()):,} parameters, vocabulary {k}")
    print(f"forward, batch 1, all {k} trajectories + aggregation + argmax: {_ms(forward)} ({len(forward)} tokens)")
    print(f"agent step (features from CAM_F0 and lidar + forward + choice): {_ms(step)}")
    print(f"training step (batch 16, {len(q)} queries, forward + backward + AdamW): {_ms(train)}")


if __name__ == "__main__":
    main()
