"""DDC: driving direction compliance (NAVSIM v1.1 ``_calculate_driving_direction_compliance``, weight 0).

Per step the distance travelled by the box centre counts only where the centre is in no on-route
lane (ONCOMING_TRAFFIC). The worst sum over any window of 1.0 s (11 samples, fewer at the start)
gives 1 below 2 m, 0.5 below 6 m, else 0.
"""

from __future__ import annotations

import numpy as np

from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.states import BoxPoint, EgoArea


def driving_direction_compliance(coords: np.ndarray, areas: np.ndarray,
                                 config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """``(N,)`` DDC in {0, 0.5, 1} from footprint points ``(N, T, 5, 2)`` and areas ``(N, T, 3)``."""
    center = coords[:, :, BoxPoint.CENTER]
    n_prop, n_steps = center.shape[:2]
    progress = np.zeros((n_prop, n_steps), dtype=np.float64)
    progress[:, 1:] = np.linalg.norm(center[:, 1:] - center[:, :-1], axis=-1)
    progress[~areas[..., EgoArea.ONCOMING_TRAFFIC]] = 0.0
    horizon = int(config.driving_direction_horizon_s / config.interval_s)
    # window sums over indices max(0, t - horizon) .. t; zero padding in front changes nothing
    padded = np.concatenate([np.zeros((n_prop, horizon)), progress], axis=1)
    worst = _window_sums(padded, horizon + 1).max(axis=-1)
    return np.where(worst < config.driving_direction_compliance_threshold_m, 1.0,
                    np.where(worst < config.driving_direction_violation_threshold_m, 0.5, 0.0))


def _window_sums(padded: np.ndarray, width: int) -> np.ndarray:
    """``(N, S - width + 1)`` sums of the sliding windows of ``width`` along axis 1 of ``padded (N, S)``.

    Bit for bit ``sliding_window_view(padded, width, axis=1).sum(axis=-1)``: numpy sums each window
    with its pairwise scheme, which for 8 <= width <= 128 is eight running partial sums (elements
    j, j + 8, ...), combined as ``((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))``, then the
    ``width % 8`` remaining elements added in order. Written as whole-column operations (one per
    window element instead of one reduction call per window); other widths use numpy's sum.
    """
    n_out = padded.shape[1] - width + 1
    if not 8 <= width <= 128:
        return np.lib.stride_tricks.sliding_window_view(padded, width, axis=1).sum(axis=-1)
    column = [padded[:, i : i + n_out] for i in range(width)]
    blocked = width - width % 8
    partial = [column[j].copy() for j in range(8)]
    for i in range(8, blocked, 8):
        for j in range(8):
            partial[j] += column[i + j]
    out = ((partial[0] + partial[1]) + (partial[2] + partial[3])) + ((partial[4] + partial[5]) + (partial[6] + partial[7]))
    for i in range(blocked, width):
        out += column[i]
    return out
