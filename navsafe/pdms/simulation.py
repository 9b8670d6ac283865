"""LQR tracker + kinematic bicycle rollout (NAVSIM ``simulation/pdm_simulator.py``), vectorised over N.

The rollout is sequential in time by nature (40 steps of 0.1 s); every step is a handful of array
operations over all N proposals. The bicycle model follows ``batch_kinematic_bicycle.py``: first-order
lags on acceleration (0.2 s) and steering (0.05 s), Euler integration with the *old* speed and steering
angle for the pose, ``ay = vy = 0`` after the first step. NAVSIM integrates with the step length taken
from int microseconds (``100000 * 1e-6``, one ulp below 0.1) while the tracker uses ``0.1``; so do we.
"""

from __future__ import annotations

import numpy as np

from navsafe.geometry import wrap_angle
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.states import State
from navsafe.pdms.tracker import BatchLQRTracker


def simulate(reference_states: np.ndarray, initial_state: np.ndarray,
             config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Track the references from the initial state.

    Args:
        reference_states: ``(N, T, len(State))`` interpolated references (only poses are used),
            global frame, rear axle; ``T = num_poses + 1``.
        initial_state: ``(len(State),)`` the logged initial ego state (row 0 of every rollout).
    Returns:
        ``(N, T, len(State)) float64`` simulated states, global frame, rear axle.
    """
    refs = np.asarray(reference_states, dtype=np.float64)
    if refs.ndim != 3 or refs.shape[-1] != len(State):
        raise ValueError(f"reference_states must have shape (N, T, {len(State)}), got {refs.shape}")
    n, t_len, _ = refs.shape
    init = np.asarray(initial_state, dtype=np.float64)
    tracker = BatchLQRTracker(refs, config)

    dt_control = int(config.interval_s * 1e6) * 1e-6  # TimeDuration between iterations, in seconds
    alpha_accel = dt_control / (dt_control + config.accel_time_constant_s)
    alpha_steer = dt_control / (dt_control + config.steering_angle_time_constant_s)
    wheel_base = config.vehicle_wheel_base_m
    max_steer = config.max_steering_angle_rad

    out = np.zeros((n, t_len, len(State)), dtype=np.float64)
    out[:, 0] = init
    x = np.full(n, init[State.X])
    y = np.full(n, init[State.Y])
    heading = np.full(n, init[State.HEADING])
    vx = np.full(n, init[State.VELOCITY_X])
    accel = np.full(n, init[State.ACCELERATION_X])
    steering = np.full(n, init[State.STEERING_ANGLE])
    yaw_rate = np.full(n, init[State.ANGULAR_VELOCITY])

    for step in range(t_len - 1):
        accel_cmd, steering_rate_cmd = tracker.commands(step, x, y, heading, vx, steering)
        # _update_commands: low-pass filtered acceleration and steering
        accel_new = alpha_accel * (accel_cmd - accel) + accel
        ideal_steering = dt_control * steering_rate_cmd + steering
        filtered_steering = alpha_steer * (ideal_steering - steering) + steering
        steering_rate_new = (filtered_steering - steering) / dt_control
        # propagate_state: Euler step with the old speed and steering angle
        x = x + vx * np.cos(heading) * dt_control
        y = y + vx * np.sin(heading) * dt_control
        heading = wrap_angle(heading + vx * np.tan(steering) / wheel_base * dt_control)
        vx = vx + accel_new * dt_control
        steering = np.clip(steering + steering_rate_new * dt_control, -max_steer, max_steer)
        yaw_rate_new = vx * np.tan(steering) / wheel_base
        row = out[:, step + 1]
        row[:, State.X] = x
        row[:, State.Y] = y
        row[:, State.HEADING] = heading
        row[:, State.VELOCITY_X] = vx
        row[:, State.ACCELERATION_X] = accel_new
        row[:, State.STEERING_ANGLE] = steering
        row[:, State.STEERING_RATE] = steering_rate_new
        row[:, State.ANGULAR_VELOCITY] = yaw_rate_new
        row[:, State.ANGULAR_ACCELERATION] = (yaw_rate_new - yaw_rate) / dt_control
        accel, yaw_rate = accel_new, yaw_rate_new
    return out
