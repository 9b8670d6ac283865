"""Data-parallel training on torch.distributed (``navsafe centaur train --devices N``).

One process per device (rank). Every rank builds the same model from the same seed and draws the
same epoch order and training queries; each takes its contiguous share of every global batch
(``shard``), and DDP averages the gradients. Two things make N ranks give the weights of one
process with the same global batch, within float tolerance:

* the loss of a rank is scaled by ``n_rank * N / n_global`` (``loss_scale``), so that DDP's mean
  over ranks is the global batch's mean even where the last batch does not split evenly;
* batch normalisation takes its statistics over the global batch (:class:`GlobalBatchNorm2d`, a
  differentiable all-reduce of the per-channel sums), as one process computes them; torch's
  ``SyncBatchNorm`` does the same on GPUs only.

Backends: ``gloo`` on CPU, ``nccl`` on CUDA (rank r on ``cuda:r``). Launched by ``torchrun``
(the environment's ``RANK`` / ``WORLD_SIZE`` / ``MASTER_ADDR`` are used) or by :func:`launch`,
which spawns the ranks itself with a rendezvous file in a fresh temporary folder.
"""

from __future__ import annotations

import os
import tempfile
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn


@dataclass(frozen=True)
class Rank:
    """This process's place: ``rank`` of ``world_size`` (1: no process group)."""

    rank: int = 0
    world_size: int = 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    @property
    def distributed(self) -> bool:
        return self.world_size > 1


SINGLE = Rank()


def backend_for(device: torch.device) -> str:
    return "nccl" if device.type == "cuda" else "gloo"


def shard(items: np.ndarray, rank: Rank) -> np.ndarray:
    """This rank's contiguous share of a global batch's ``items`` (the first ranks take one more
    where it does not split evenly; a rank may get none)."""
    return np.array_split(np.asarray(items), rank.world_size)[rank.rank]


def loss_scale(n_rank: int, n_global: int, rank: Rank) -> float:
    """The factor on a rank's mean loss that makes DDP's mean over ranks the global batch mean."""
    return n_rank * rank.world_size / n_global


def all_reduce_mean(values: dict[str, float], weight: float, rank: Rank) -> dict[str, float]:
    """``sum_r w_r v_r / sum_r w_r`` of each value over the ranks (the loss parts for the log)."""
    if not rank.distributed:
        return dict(values)
    keys = sorted(values)
    t = torch.tensor([weight] + [weight * values[k] for k in keys], dtype=torch.float64)
    dist.all_reduce(t)
    return {k: float(t[i + 1] / t[0]) for i, k in enumerate(keys)}


class GlobalBatchNorm2d(nn.BatchNorm2d):
    """``BatchNorm2d`` whose training statistics are those of the global batch across the ranks
    (sums all-reduced with autograd); in eval, or without a process group, exactly ``BatchNorm2d``."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not (self.training and dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1):
            return super().forward(x)
        from torch.distributed.nn.functional import all_reduce

        count = torch.tensor([x.shape[0] * x.shape[2] * x.shape[3]], dtype=x.dtype, device=x.device)
        stats = torch.cat([x.sum(dim=(0, 2, 3)), (x * x).sum(dim=(0, 2, 3)), count])
        with warnings.catch_warnings():  # deprecated in favour of a private module; kept within the pin
            warnings.simplefilter("ignore", FutureWarning)
            stats = all_reduce(stats)
        c = x.shape[1]
        n = stats[-1]
        mean = stats[:c] / n
        var = stats[c:2 * c] / n - mean * mean  # biased, as BatchNorm normalises with
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked += 1
                momentum = self.momentum if self.momentum is not None else 1.0 / float(self.num_batches_tracked)
                self.running_mean.mul_(1 - momentum).add_(momentum * mean.detach())
                self.running_var.mul_(1 - momentum).add_(momentum * var.detach() * n / (n - 1))
        y = (x - mean[None, :, None, None]) / torch.sqrt(var[None, :, None, None] + self.eps)
        if self.affine:
            y = y * self.weight[None, :, None, None] + self.bias[None, :, None, None]
        return y


def global_batchnorm(module: nn.Module) -> nn.Module:
    """``module`` with every ``BatchNorm2d`` replaced by :class:`GlobalBatchNorm2d` (parameters and
    buffers kept; the state dict's keys do not change)."""
    for name, child in module.named_children():
        if type(child) is nn.BatchNorm2d:
            new = GlobalBatchNorm2d(child.num_features, child.eps, child.momentum, child.affine,
                                    child.track_running_stats)
            new.load_state_dict(child.state_dict())
            new.to(next(child.buffers()).device if list(child.buffers()) else "cpu")
            setattr(module, name, new)
        else:
            global_batchnorm(child)
    return module


def rank_from_env() -> Rank | None:
    """The rank ``torchrun`` gave this process, if it did."""
    if "RANK" in os.environ and "WORLD_SIZE" in os.environ:
        return Rank(int(os.environ["RANK"]), int(os.environ["WORLD_SIZE"]))
    return None


def init_process_group(rank: Rank, device: torch.device, init_file: str | None = None) -> None:
    """Join the process group: by ``init_file`` (what :func:`launch` passes) or torchrun's environment."""
    if dist.is_initialized():
        return
    method = f"file://{init_file}" if init_file else "env://"
    dist.init_process_group(backend_for(device), init_method=method, rank=rank.rank, world_size=rank.world_size)


def device_of(device: torch.device, rank: Rank) -> torch.device:
    """Rank r's device: ``cuda:r`` (of the local devices, torchrun's ``LOCAL_RANK`` first) or the CPU."""
    if device.type == "cuda" and rank.distributed:
        local = int(os.environ.get("LOCAL_RANK", rank.rank))
        return torch.device("cuda", local)
    return device


def barrier(rank: Rank) -> None:
    if rank.distributed:
        dist.barrier()


def _spawned(index: int, world_size: int, init_file: str, fn: Callable[..., Any], args: tuple) -> None:
    fn(*args, rank=Rank(index, world_size), init_file=init_file)


def launch(fn: Callable[..., Any], world_size: int, *args: Any) -> None:
    """Run ``fn(*args, rank=Rank(r, world_size), init_file=F)`` in ``world_size`` spawned processes
    and wait for them (an exception in any rank is raised here)."""
    import torch.multiprocessing as mp

    with tempfile.TemporaryDirectory(prefix="navsafe-ddp-") as tmp:
        init_file = str(Path(tmp) / "rendezvous")
        mp.spawn(_spawned, args=(world_size, init_file, fn, args), nprocs=world_size, join=True)
