"""LQR tracker + kinematic bicycle rollout (NAVSIM ``simulation/pdm_simulator.py``), vectorised over N.

The rollout is sequential in time by nature (40 steps of 0.1 s); every step is a handful of array
operations over all N proposals. The bicycle model follows ``batch_kinematic_bicycle.py``: first-order
lags on acceleration (0.2 s) and steering (0.05 s), Euler integration with the *old* speed and steering
angle for the pose, ``ay = vy = 0`` after the first step. NAVSIM integrates with the step length taken
from int microseconds (``100000 * 1e-6``, one ulp below 0.1) while the tracker uses ``0.1``; so do we.
"""

from __future__ import annotations

import math

import numpy as np

from navsafe.errors import NavsafeError
from navsafe.geometry import wrap_angle
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.states import State
from navsafe.pdms.tracker import _NORMALIZE_IDENTITY_RAD, BatchLQRTracker

#: Batches up to this size run the same step equations on Python floats (numpy's per-call overhead
#: dominates for a handful of rollouts, e.g. NAVSIM's reference + agent pair).
SCALAR_MAX_BATCH = 4


def simulate(reference_states: np.ndarray, initial_state: np.ndarray,
             config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Track the references from the initial state (:func:`simulate_with_trig` without the trigonometry).

    Args:
        reference_states: ``(N, T, len(State))`` interpolated references, or their ``(N, T, 3)`` poses
            (x, y, heading: all that is used), global frame, rear axle; ``T = num_poses + 1``.
        initial_state: ``(len(State),)`` the logged initial ego state (row 0 of every rollout).
    Returns:
        ``(N, T, len(State)) float64`` simulated states, global frame, rear axle.
    """
    return simulate_with_trig(reference_states, initial_state, config)[0]


def simulate_with_trig(reference_states: np.ndarray, initial_state: np.ndarray,
                       config: PDMSConfig = DEFAULT_CONFIG) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`simulate`, plus ``cos`` and ``sin`` of the simulated headings, each ``(N, T)``: the
    rollout computes them anyway (the Euler step), and the footprint needs them again."""
    refs = np.asarray(reference_states, dtype=np.float64)
    if refs.ndim != 3 or refs.shape[-1] not in (3, len(State)):
        raise NavsafeError(f"reference_states must have shape (N, T, {len(State)}) or (N, T, 3), got {refs.shape}")
    n, t_len, _ = refs.shape
    init = np.asarray(initial_state, dtype=np.float64)
    tracker = BatchLQRTracker(refs, config)
    if n <= SCALAR_MAX_BATCH:
        states = _simulate_scalar(tracker, init, t_len, config)
        return states, np.cos(states[..., State.HEADING]), np.sin(states[..., State.HEADING])
    steps, trig = rollout_steps(tracker, init, config)
    return _channel_major(steps, init, n, t_len), np.ascontiguousarray(trig[0].T), np.ascontiguousarray(trig[1].T)


def rollout_steps(tracker: BatchLQRTracker, initial_state: np.ndarray,
                  config: PDMSConfig = DEFAULT_CONFIG) -> tuple[np.ndarray, np.ndarray]:
    """The batched step loop of :func:`simulate_with_trig`, step-major, for a tracker built already.

    Args:
        tracker: the LQR tracker of the ``N`` references (``T = tracker.poses.shape[1]`` poses each).
        initial_state: ``(len(State),)`` the initial ego state, in the references' frame, rear axle.
    Returns:
        ``steps (9, T - 1, N)``: the written channels of steps 1..T-1 in the order of
        ``_SCALAR_COLUMNS`` (x, y, heading, vx, ax, steering angle, steering rate, yaw rate, yaw
        acceleration), and ``trig (2, T, N)``: cos and sin of the heading at steps 0..T-1.
    """
    init = np.asarray(initial_state, dtype=np.float64)
    n, t_len = tracker.poses.shape[:2]
    dt_control = int(config.interval_s * 1e6) * 1e-6  # TimeDuration between iterations, in seconds
    alpha_accel = dt_control / (dt_control + config.accel_time_constant_s)
    alpha_steer = dt_control / (dt_control + config.steering_angle_time_constant_s)
    wheel_base = config.vehicle_wheel_base_m
    max_steer = config.max_steering_angle_rad

    # the nine written channels, step-major: each step writes contiguous rows
    steps = np.empty((len(_SCALAR_COLUMNS), max(t_len - 1, 0), n), dtype=np.float64)
    x = np.full(n, init[State.X])
    y = np.full(n, init[State.Y])
    heading = np.full(n, init[State.HEADING])
    vx = np.full(n, init[State.VELOCITY_X])
    accel = np.full(n, init[State.ACCELERATION_X])
    steering = np.full(n, init[State.STEERING_ANGLE])
    yaw_rate = np.full(n, init[State.ANGULAR_VELOCITY])
    tan_steering = np.tan(steering)  # carried over: the new step's tan is the next step's old one

    trig = np.empty((2, t_len, n), dtype=np.float64)  # cos, sin of the heading, step-major
    tmp = np.empty(n, dtype=np.float64)
    step_len = dt_control / wheel_base
    for step in range(t_len - 1):
        cos_h = np.cos(heading, out=trig[0, step])
        sin_h = np.sin(heading, out=trig[1, step])
        accel_cmd, steering_rate_cmd = tracker.commands(step, x, y, heading, vx, steering)
        row = steps[:, step]  # x, y, heading, vx, ax, steering, steering rate, yaw rate, yaw accel
        # _update_commands: low-pass filtered acceleration and steering
        accel_new = np.subtract(accel_cmd, accel, out=row[4])
        accel_new *= alpha_accel
        accel_new += accel
        ideal_steering = np.multiply(steering_rate_cmd, dt_control, out=tmp)
        ideal_steering += steering
        ideal_steering -= steering  # (dt rate + s) - s, as NAVSIM computes it: the sum's rounding stays
        ideal_steering *= alpha_steer
        ideal_steering += steering  # the filtered steering angle
        steering_rate_new = np.subtract(ideal_steering, steering, out=row[6])
        steering_rate_new /= dt_control
        # propagate_state: Euler step with the old speed and steering angle
        np.multiply(vx, cos_h, out=tmp)
        tmp *= dt_control
        x = np.add(x, tmp, out=row[0])
        np.multiply(vx, sin_h, out=tmp)
        tmp *= dt_control
        y = np.add(y, tmp, out=row[1])
        np.multiply(vx, tan_steering, out=tmp)
        tmp *= step_len
        tmp += heading
        heading = wrap_angle(tmp)
        row[2] = heading
        heading = row[2]
        np.multiply(accel_new, dt_control, out=tmp)
        vx = np.add(vx, tmp, out=row[3])
        np.multiply(steering_rate_new, dt_control, out=tmp)
        tmp += steering
        np.maximum(tmp, -max_steer, out=tmp)  # np.clip's values (NaN propagates), without its dispatch cost
        steering = np.minimum(tmp, max_steer, out=row[5])
        tan_steering = np.tan(steering)
        yaw_rate_new = np.multiply(vx, tan_steering, out=row[7])
        yaw_rate_new /= wheel_base
        np.subtract(yaw_rate_new, yaw_rate, out=row[8])
        row[8] /= dt_control
        accel, yaw_rate = accel_new, yaw_rate_new
    np.cos(heading, out=trig[0, t_len - 1])
    np.sin(heading, out=trig[1, t_len - 1])
    return steps, trig


def _channel_major(steps: np.ndarray, init: np.ndarray, n: int, t_len: int, reference: np.ndarray | None = None,
                   replaced: dict[int, np.ndarray] | None = None) -> np.ndarray:
    """``(N, T, len(State))`` states from the ``(9, T - 1, N)`` written channels: a view of a
    channel-major ``(len(State), N, T)`` array, so that ``states[..., c]`` (what every metric reads)
    is one contiguous ``(N, T)`` block rather than a stride-11 gather over the whole batch.

    ``reference``: an optional ``(T, len(State))`` row put first (the result then has ``N + 1`` rows);
    ``replaced``: ``{column: (T - 1, N)}`` written instead of that channel of ``steps``."""
    first = 0 if reference is None else 1
    out = np.empty((len(State), n + first, t_len), dtype=np.float64)
    if reference is not None:
        out[:, 0] = reference.T
    body = out[:, first:]
    body[:, :, 0] = init[:, None]
    for column in _UNWRITTEN_COLUMNS:  # 0 after step 0 (vy, ay)
        body[column, :, 1:] = 0.0
    for k, column in enumerate(_SCALAR_COLUMNS):
        body[column, :, 1:] = (replaced or {}).get(column, steps[k]).T
    return out.transpose(1, 2, 0)


def _simulate_scalar(tracker: BatchLQRTracker, init: np.ndarray, t_len: int, config: PDMSConfig) -> np.ndarray:
    """The loop of :func:`simulate` on Python floats, one rollout at a time (same equations)."""
    cfg = config
    dt = cfg.interval_s
    h = cfg.tracking_horizon
    dt_control = int(cfg.interval_s * 1e6) * 1e-6
    alpha_accel = dt_control / (dt_control + cfg.accel_time_constant_s)
    alpha_steer = dt_control / (dt_control + cfg.steering_angle_time_constant_s)
    wheel_base = cfg.vehicle_wheel_base_m
    max_steer = cfg.max_steering_angle_rad
    q_e, q_psi = cfg.q_lateral[0], cfg.q_lateral[1]
    c = tracker._sums
    s1, s2, c0, c1, c2, d0, d1, d2 = (c[k] for k in ("s1", "s2", "c0", "c1", "c2", "d0", "d1", "d2"))
    b_lon = h * dt
    inverse = -1.0 / (b_lon * cfg.q_longitudinal * b_lon + cfg.r_longitudinal)
    stop_v = cfg.stopping_velocity_mps
    gain = cfg.stopping_proportional_gain
    dt2_l = dt * dt / wheel_base
    dt3_l = dt**3 / wheel_base
    two_pi, pi = 2.0 * math.pi, math.pi
    ident = _NORMALIZE_IDENTITY_RAD  # normalize_angle, as the batch path computes it
    per_step = [arr.T.tolist() for arr in (tracker._ref_x, tracker._ref_y, tracker._ref_h, tracker._sin_r,
                                           tracker._cos_r, tracker._v_ref, tracker._k0, tracker._k1,
                                           tracker._kn, tracker._km, tracker._ks)]
    n = len(per_step[0])
    out = np.zeros((n, t_len, len(State)), dtype=np.float64)
    out[:, 0] = init
    for p in range(n):
        ref_x, ref_y, ref_h, sin_r, cos_r, v_refs, k0, k1, kn, km, ks = (arr[p] for arr in per_step)
        x, y, heading = float(init[State.X]), float(init[State.Y]), float(init[State.HEADING])
        vx, accel = float(init[State.VELOCITY_X]), float(init[State.ACCELERATION_X])
        steering, yaw_rate = float(init[State.STEERING_ANGLE]), float(init[State.ANGULAR_VELOCITY])
        rows = []  # per step: x, y, heading, vx, ax, steering, steering rate, yaw rate, yaw acceleration
        for step in range(t_len - 1):
            # --- tracker (BatchLQRTracker.commands)
            lateral_error = -(x - ref_x[step]) * sin_r[step] + (y - ref_y[step]) * cos_r[step]
            d_h = heading - ref_h[step]
            heading_error = d_h if -ident < d_h < ident else d_h - two_pi * round(d_h / two_pi)
            v_ref = v_refs[step]
            stop = v_ref <= stop_v and vx <= stop_v
            if stop:
                accel_cmd = -gain * (vx - v_ref)
                steering_rate_cmd = 0.0
            else:
                accel_cmd = inverse * b_lon * cfg.q_longitudinal * (vx - v_ref)
                alpha = accel_cmd * dt
                vv, va, aa = vx * vx, vx * alpha, alpha * alpha
                a01 = dt * (h * vx + s1 * alpha)
                a12 = a01 / wheel_base
                a02 = dt2_l * (c0 * vv + c1 * va + c2 * aa)
                g1 = -dt * (vx * k0[step] + alpha * k1[step])
                g0 = -dt * dt * (vv * kn[step] + va * km[step] + aa * ks[step])
                b1 = dt2_l * (s1 * vx + s2 * alpha)
                b0 = dt3_l * (d0 * vv + d1 * va + d2 * aa)
                free_e = lateral_error + a01 * heading_error + a02 * steering + g0
                f_psi = heading_error + a12 * steering + g1
                free_psi = f_psi if -ident < f_psi < ident else f_psi - two_pi * round(f_psi / two_pi)
                inv = -1.0 / (q_e * b0 * b0 + q_psi * b1 * b1 + cfg.r_lateral)
                steering_rate_cmd = inv * (q_e * b0 * free_e + q_psi * b1 * free_psi)
            # --- bicycle (BatchKinematicBicycleModel.propagate_state)
            accel_new = alpha_accel * (accel_cmd - accel) + accel
            ideal_steering = dt_control * steering_rate_cmd + steering
            filtered_steering = alpha_steer * (ideal_steering - steering) + steering
            steering_rate_new = (filtered_steering - steering) / dt_control
            x = x + vx * math.cos(heading) * dt_control
            y = y + vx * math.sin(heading) * dt_control
            heading = (heading + vx * math.tan(steering) / wheel_base * dt_control + pi) % two_pi - pi
            vx = vx + accel_new * dt_control
            steering = min(max(steering + steering_rate_new * dt_control, -max_steer), max_steer)
            yaw_rate_new = vx * math.tan(steering) / wheel_base
            rows.append((x, y, heading, vx, accel_new, steering, steering_rate_new, yaw_rate_new,
                         (yaw_rate_new - yaw_rate) / dt_control))
            accel, yaw_rate = accel_new, yaw_rate_new
        if rows:
            out[p][1:, _SCALAR_COLUMNS] = np.array(rows, dtype=np.float64)
    return out


#: State columns of the per-step tuples of :func:`_simulate_scalar` (the others stay 0 after step 0).
_SCALAR_COLUMNS = [State.X, State.Y, State.HEADING, State.VELOCITY_X, State.ACCELERATION_X, State.STEERING_ANGLE,
                   State.STEERING_RATE, State.ANGULAR_VELOCITY, State.ANGULAR_ACCELERATION]
#: The state columns the rollout leaves at 0 after step 0.
_UNWRITTEN_COLUMNS = [c for c in range(len(State)) if c not in _SCALAR_COLUMNS]
