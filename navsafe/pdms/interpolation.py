"""Agent poses (ego frame, 2 Hz) -> the 41 global reference states the tracker follows.

Reproduces ``navsim/evaluate/pdm_score.py`` (``transform_trajectory`` + ``get_trajectory_as_array``)
and nuplan's ``InterpolatedTrajectory`` to the bit where cheap:

* knot times ``arange(0, horizon, interval) + interval + t0`` truncated to int microseconds;
* poses composed with the initial rear-axle pose as 3x3 SE(2) matrices (nuplan
  ``relative_to_absolute_poses``; the heading, ``atan2`` of the product there, as the wrapped sum);
* the *true* initial ego state (with its velocity, acceleration and steering angle) is the t = 0 knot,
  the agent knots carry zero velocity / acceleration / steering;
* sample times ``arange(0, 4.0 + 0.1, 0.1) + t0`` truncated to int microseconds and clipped to the
  trajectory's ``[start, end]``;
* linear interpolation with scipy ``interp1d``'s formula (``slope * (t - t_lo) + y_lo``, left
  bracket), heading ``np.unwrap``-ed over the knots and wrapped back with nuplan's ``principal_value``;
* the output carries steering rate, yaw rate and yaw acceleration 0 (``EgoState.from_split_state``).
"""

from __future__ import annotations

import numpy as np

from navsafe.errors import NavsafeError
from navsafe.geometry import wrap_angle
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.states import State
from navsafe.pdms.tracker import normalize_angle


def knot_times_us(num_poses: int, interval_s: float, timestamp_us: int = 0) -> np.ndarray:
    """``(K,)`` int64 knot times of the agent poses (nuplan ``_get_fixed_timesteps`` + ``int(t * 1e6)``)."""
    horizon_s = num_poses * interval_s
    times_s = np.arange(0.0, horizon_s, interval_s) + interval_s
    times_s = times_s + timestamp_us * 1e-6
    return np.array([int(t * 1e6) for t in times_s.tolist()], dtype=np.int64)


def sample_times_us(start_us: int, end_us: int, config: PDMSConfig = DEFAULT_CONFIG,
                    timestamp_us: int = 0) -> np.ndarray:
    """``(num_poses + 1,)`` int64 sample times, truncated to int us and clipped to ``[start, end]``."""
    times_s = np.arange(0.0, config.horizon_s + config.interval_s, config.interval_s)
    times_s = times_s + timestamp_us * 1e-6
    times_us = np.array([int(t * 1e6) for t in times_s.tolist()], dtype=np.int64)
    return np.clip(times_us, start_us, end_us)


def _interp1d_linear(x_knots: np.ndarray, y_knots: np.ndarray, x_new: np.ndarray) -> np.ndarray:
    """scipy ``interp1d(kind='linear')`` along axis 1 of ``y_knots (N, K, D)`` at ``x_new (S,)``."""
    idx = np.searchsorted(x_knots, x_new).clip(1, len(x_knots) - 1)
    lo, hi = idx - 1, idx
    x_lo, x_hi = x_knots[lo], x_knots[hi]
    y_lo, y_hi = y_knots[:, lo], y_knots[:, hi]
    slope = (y_hi - y_lo) / (x_hi - x_lo)[None, :, None]
    return slope * (x_new - x_lo)[None, :, None] + y_lo


def _unwrap_knots(angles: np.ndarray) -> np.ndarray:
    """``np.unwrap(angles, axis=1)`` of ``(N, K)`` angles: rows where no step reaches pi are left as
    they are (unwrap changes nothing there), the others go through ``np.unwrap``; the same values."""
    steps = np.abs(np.diff(angles, axis=1))
    if not steps.size or steps.max() < np.pi:
        return angles
    rows = np.flatnonzero((steps >= np.pi).any(axis=1))
    out = angles.copy()
    out[rows] = np.unwrap(angles[rows], axis=1)
    return out


def _interpolate(poses_ego: np.ndarray, initial_state: np.ndarray, interval_s: float, timestamp_us: int,
                 config: PDMSConfig) -> tuple[np.ndarray, np.ndarray]:
    """Interpolated ``(N, T, 3)`` poses and the ``(T, 5)`` proposal-independent channels (vx, vy, ax, ay,
    steering angle) of :func:`interpolate_trajectories`."""
    poses = np.asarray(poses_ego, dtype=np.float64)
    if poses.ndim == 2:
        poses = poses[None]
    if poses.ndim != 3 or poses.shape[-1] != 3 or poses.shape[1] < 1:
        raise NavsafeError(f"poses_ego must have shape (N, K, 3), got {np.shape(poses_ego)}")
    init = np.asarray(initial_state, dtype=np.float64)
    if init.shape != (len(State),):
        raise NavsafeError(f"initial_state must have shape ({len(State)},), got {init.shape}")
    n, k, _ = poses.shape

    knots_us = knot_times_us(k, interval_s, timestamp_us)
    k_used = min(k, len(knots_us))  # NAVSIM zips poses with time steps
    poses, knots_us = poses[:, :k_used], knots_us[:k_used]
    t_knots = np.concatenate([[timestamp_us], knots_us]).astype(np.float64)

    # knots per channel (x, y, heading), each (N, K + 1) with the initial state in column 0, channel-major
    # so that every operation runs on contiguous rows; x, y as nuplan's matrix product computes them,
    # the heading (atan2 of the product's rotation block there) as the wrapped sum, which is the same
    # angle to within 1e-15 rad without three transcendental passes over every pose
    c0, s0 = np.cos(init[State.HEADING]), np.sin(init[State.HEADING])
    px, py = poses[..., 0], poses[..., 1]
    knots = np.empty((3, n, k_used + 1), dtype=np.float64)
    knots[:, :, 0] = init[: State.HEADING + 1, None]
    kx = np.multiply(px, c0, out=knots[0, :, 1:])
    kx += (-s0) * py
    kx += init[State.X]
    ky = np.multiply(px, s0, out=knots[1, :, 1:])
    ky += c0 * py
    ky += init[State.Y]
    knots[2, :, 1:] = normalize_angle(poses[..., 2] + init[State.HEADING])
    headings = _unwrap_knots(knots[2])
    # linear split state: x, y, vx, vy, ax, ay, steering (time is interpolated by nuplan too, unused).
    # Only x, y differ between proposals: the other channels are the initial state at knot 0 and 0 at
    # the agent knots for every proposal, so they are interpolated once and broadcast (same arithmetic).
    linear_rest = np.zeros((1, k_used + 1, 5), dtype=np.float64)
    linear_rest[:, 0] = init[[State.VELOCITY_X, State.VELOCITY_Y, State.ACCELERATION_X, State.ACCELERATION_Y,
                              State.STEERING_ANGLE]]

    t_new = sample_times_us(int(t_knots[0]), int(t_knots[-1]), config, timestamp_us).astype(np.float64)
    # scipy interp1d's formula, slope * (t - t_lo) + y_lo, channel by channel on (N, T) rows
    idx = np.searchsorted(t_knots, t_new).clip(1, len(t_knots) - 1)
    lo, hi = idx - 1, idx
    span = t_knots[hi] - t_knots[lo]
    offset = t_new - t_knots[lo]
    out = np.empty((3, n, len(t_new)), dtype=np.float64)
    for channel, source in enumerate((knots[0], knots[1], headings)):
        y_lo = np.take(source, lo, axis=1)
        value = np.take(source, hi, axis=1, out=out[channel])
        value -= y_lo
        value /= span
        value *= offset
        value += y_lo
    out[2] = wrap_angle(out[2])
    # (N, T, 3) view of the channel-major array: poses[..., c] is one contiguous (N, T) block
    return out.transpose(1, 2, 0), _interp1d_linear(t_knots, linear_rest, t_new)[0]


def interpolate_poses(
    poses_ego: np.ndarray,
    initial_state: np.ndarray,
    interval_s: float = 0.5,
    timestamp_us: int = 0,
    config: PDMSConfig = DEFAULT_CONFIG,
) -> np.ndarray:
    """The poses of :func:`interpolate_trajectories` alone, ``(N, num_poses + 1, 3)`` (x, y, heading).

    All the tracker uses (:func:`~navsafe.pdms.simulation.simulate` accepts them directly); skips
    writing the other state channels.
    """
    return _interpolate(poses_ego, initial_state, interval_s, timestamp_us, config)[0]


def interpolate_trajectories(
    poses_ego: np.ndarray,
    initial_state: np.ndarray,
    interval_s: float = 0.5,
    timestamp_us: int = 0,
    config: PDMSConfig = DEFAULT_CONFIG,
) -> np.ndarray:
    """Reference states the tracker follows.

    Args:
        poses_ego: ``(N, K, 3)`` (or ``(K, 3)``) rear-axle poses (x, y, heading) in the ego frame at
            ``t = interval_s, 2 interval_s, ..., K interval_s``.
        initial_state: ``(len(State),)`` initial ego state, global frame, rear axle.
        interval_s: spacing of the poses (NAVSIM: 0.5 s).
        timestamp_us: time of the initial state (enters the int-us truncation).
    Returns:
        ``(N, num_poses + 1, len(State)) float64``, global frame, rear axle.
    """
    poses, lin_rest = _interpolate(poses_ego, initial_state, interval_s, timestamp_us, config)
    out = np.zeros(poses.shape[:2] + (len(State),), dtype=np.float64)
    out[..., : State.HEADING + 1] = poses
    for i, column in enumerate((State.VELOCITY_X, State.VELOCITY_Y, State.ACCELERATION_X, State.ACCELERATION_Y,
                                State.STEERING_ANGLE)):
        out[..., column] = lin_rest[:, i]
    return out
