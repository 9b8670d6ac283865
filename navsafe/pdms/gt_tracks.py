"""The scoring observation's ground truth (spec §3 item 4): the annotated boxes of the scene's
2 Hz frames interpolated to 10 Hz per track, as NAVSIM's ``_interpolate_gt_observation``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from navsafe.data.scene import Scene
from navsafe.geometry import wrap_angle
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.interpolation import sample_times_us
from navsafe.pdms.metric_cache import MetricCacheError
from navsafe.pdms.pdm_closed import (
    frame_tracks,
)
from navsafe.pdms.route import normalize_angle
from navsafe.pdms.states import State

#: _interpolate_gt_observation: 5 s of ground truth at 2 Hz, interpolated to 10 Hz
GT_HORIZON_S = 5.0
GT_RESOLUTION_S = 0.5
GT_INTERPOLATE_S = 0.1


def _interp_rows(x: np.ndarray, y: np.ndarray, x_new: np.ndarray) -> np.ndarray:
    """scipy ``interp1d(x, y, axis=0)`` (linear, ``_call_linear``), ``x`` ascending, ``y (K, D)``."""
    order = np.argsort(x, kind="mergesort")
    x, y = x[order], y[order]
    idx = np.searchsorted(x, x_new).clip(1, len(x) - 1)
    lo, hi = idx - 1, idx
    slope = (y[hi] - y[lo]) / (x[hi] - x[lo])[:, None]
    return slope * (x_new - x[lo])[:, None] + y[lo]


def sample_pose_trajectory(
    poses: np.ndarray, times_us: np.ndarray, timestamp_us: int, config: PDMSConfig = DEFAULT_CONFIG
) -> np.ndarray:
    """NAVSIM's ``get_trajectory_as_array`` of an ``InterpolatedTrajectory`` of pose-only states.

    Args:
        poses: ``(K, 3)`` global rear-axle poses at ``times_us (K,)`` (ascending).
        timestamp_us: the initial time the 0.1 s samples start from.
    Returns:
        ``(num_poses + 1, len(State))`` states, poses filled, everything else 0.
    """
    t_knots = np.asarray(times_us, dtype=np.int64)
    t_new = sample_times_us(int(t_knots[0]), int(t_knots[-1]), config, int(timestamp_us)).astype(np.float64)
    x = t_knots.astype(np.float64)
    xy = _interp_rows(x, np.asarray(poses[:, :2], dtype=np.float64), t_new)
    heading = _interp_rows(x, np.unwrap(np.asarray(poses[:, 2], dtype=np.float64))[:, None], t_new)[:, 0]
    out = np.zeros((len(t_new), len(State)), dtype=np.float64)
    out[:, State.X] = xy[:, 0]
    out[:, State.Y] = xy[:, 1]
    out[:, State.HEADING] = wrap_angle(heading)
    return out


@dataclass(frozen=True, eq=False)
class InterpolatedTracks:
    """The scoring observation as arrays (see :class:`MetricCache` for shapes)."""

    track_ids: tuple[str, ...]
    track_types: tuple[str, ...]
    present: np.ndarray
    centers_xy: np.ndarray
    headings_rad: np.ndarray
    velocities_mps: np.ndarray
    lengths_m: np.ndarray
    widths_m: np.ndarray
    heights_m: np.ndarray


def interpolate_gt_tracks(scene: Scene, horizon_s: float = GT_HORIZON_S) -> InterpolatedTracks:
    """``MetricCacheProcessor._interpolate_gt_observation``: 2 Hz boxes of iterations 0..10 -> 51 steps
    (NAVSIM v1.1's 5 s; NAVSIM v2 interpolates its proposal horizon, ``horizon_s=4.0``: iterations 0..8
    -> 41 steps, so a track first or last seen later than 4 s is interpolated differently).

    Raises:
        MetricCacheError: fewer than 10 future frames, or frames without annotations.
    """
    h = scene.metadata.num_history_frames
    n_iter = int(horizon_s / GT_RESOLUTION_S) + 1
    if len(scene.frames) < h - 1 + n_iter:
        raise MetricCacheError(
            f"scene {scene.token}: the observation needs {n_iter - 1} future frames "
            f"(0..{horizon_s} s), the scene has {len(scene.frames) - h}"
        )
    rel_time_s = np.arange(0, horizon_s / GT_RESOLUTION_S + 1, 1, dtype=float) * GT_RESOLUTION_S
    samples: dict[str, list[np.ndarray]] = {}
    first: dict[str, tuple[str, float, float, float]] = {}
    for k, time_s in enumerate(rel_time_s):
        frame = scene.frames[h - 1 + k]
        if frame.annotations is None:
            raise MetricCacheError(
                f"scene {scene.token}: frame {frame.token} has no annotations (test split "
                "written without anns?)"
            )
        tracks = frame_tracks(frame)
        for i, token in enumerate(tracks.tokens):
            state = np.array(
                [time_s, *tracks.centers_xy[i], tracks.headings_rad[i], *tracks.velocities_mps[i]]
            )
            if token not in samples:
                samples[token] = [state]
                first[token] = (tracks.types[i], tracks.lengths_m[i], tracks.widths_m[i], tracks.heights_m[i])
            else:
                samples[token].append(state)
    steps = np.arange(0, int(horizon_s / GT_INTERPOLATE_S) + 1, 1, dtype=float) * GT_INTERPOLATE_S
    ids = list(samples)
    m, s = len(ids), len(steps)
    present = np.zeros((s, m), dtype=bool)
    centers = np.zeros((s, m, 2))
    headings = np.zeros((s, m))
    velocities = np.zeros((s, m, 2))
    for j, token in enumerate(ids):
        states = np.array(samples[token], dtype=np.float64)
        t, values = states[:, 0], states[:, 1:].copy()
        if t[0] == t[-1]:  # seen once: the first sighting, unchanged, in every step
            present[:, j] = True
            centers[:, j] = values[0, :2]
            headings[:, j] = values[0, 2]
            velocities[:, j] = values[0, 3:5]
            continue
        values[:, 2] = np.unwrap(values[:, 2], axis=0)
        inside = (t[0] <= steps) & (steps <= t[-1])
        out = _interp_rows(t, values, steps[inside])
        present[inside, j] = True
        centers[inside, j] = out[:, :2]
        headings[inside, j] = normalize_angle(out[:, 2])
        velocities[inside, j] = out[:, 3:5]
    return InterpolatedTracks(
        tuple(ids),
        tuple(first[t][0] for t in ids),
        present,
        centers,
        headings,
        velocities,
        np.array([first[t][1] for t in ids], dtype=np.float64),
        np.array([first[t][2] for t in ids], dtype=np.float64),
        np.array([first[t][3] for t in ids], dtype=np.float64),
    )
