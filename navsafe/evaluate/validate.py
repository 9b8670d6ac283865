"""Checking what an agent returned before it is scored.

Bad output never stops a run: it becomes that token's row with ``valid = False`` and the reason
(see :func:`navsafe.evaluate.results.invalid_row`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from navsafe.data.scene import DEFAULT_SAMPLING, Trajectory, TrajectorySampling
from navsafe.errors import NavsafeError


class InvalidAgentOutput(NavsafeError):
    """The reason an agent's output cannot be scored."""


def trajectory_poses(output: Any, sampling: TrajectorySampling = DEFAULT_SAMPLING) -> np.ndarray:
    """``(num_poses, 3)`` float64 poses from an agent's output, or :class:`InvalidAgentOutput`.

    Accepts a :class:`Trajectory` or a NAVSIM one (``poses``, ``trajectory_sampling``; its sampling
    must match) or an array-like of shape
    ``(num_poses, 3)``. Rejects None, non-numeric dtypes, wrong shapes, NaN and inf.
    """
    if output is None:
        raise InvalidAgentOutput("agent returned None")
    if isinstance(output, Trajectory):
        if output.sampling.num_poses != sampling.num_poses or abs(output.sampling.interval_s - sampling.interval_s) > 1e-9:
            raise InvalidAgentOutput(
                f"trajectory sampling {output.sampling.num_poses} x {output.sampling.interval_s} s, "
                f"expected {sampling.num_poses} x {sampling.interval_s} s"
            )
        poses = output.poses
    elif hasattr(output, "poses") and hasattr(output, "trajectory_sampling"):  # a NAVSIM Trajectory
        theirs = output.trajectory_sampling
        interval = getattr(theirs, "interval_length", getattr(theirs, "interval_s", None))
        if getattr(theirs, "num_poses", None) != sampling.num_poses or interval is None or \
                abs(float(interval) - sampling.interval_s) > 1e-9:
            raise InvalidAgentOutput(f"trajectory sampling {getattr(theirs, 'num_poses', '?')} x {interval} s, "
                                     f"expected {sampling.num_poses} x {sampling.interval_s} s")
        poses = output.poses
    else:
        poses = getattr(output, "poses", output)
    try:
        arr = np.asarray(poses)
    except Exception as exc:  # noqa: BLE001 - anything an agent may hand back
        raise InvalidAgentOutput(f"output is not array-like ({type(output).__name__}: {exc})") from None
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.floating) or np.issubdtype(arr.dtype, np.integer)):
        raise InvalidAgentOutput(f"poses have dtype {arr.dtype}, expected a float array")
    if arr.shape != (sampling.num_poses, 3):
        raise InvalidAgentOutput(f"poses have shape {arr.shape}, expected ({sampling.num_poses}, 3)")
    arr = arr.astype(np.float64)
    if not np.isfinite(arr).all():
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise InvalidAgentOutput(f"poses contain NaN or inf (first at pose {bad[0]}, column {bad[1]})")
    return arr
