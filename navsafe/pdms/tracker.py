"""Batch LQR tracker (NAVSIM ``simulation/batch_lqr.py`` + ``batch_lqr_utils.py``), vectorised over N.

Two least-squares fits run once per proposal on the 41 reference poses:

* velocity: ``dp_k ~ (cos th_k, sin th_k) dt v_k`` with ``v_k = v0 + dt sum_{j<k} a_j`` and a jerk
  penalty (NAVSIM's banded matrix, quirk included: see ``_velocity_fit_operator``). The normal matrix ``A^T A + lambda R^T R`` does not depend on the headings
  (``cos^2 + sin^2 = 1``), so it is inverted once (``pinv``, as NAVSIM) and shared by all proposals;
  ``A^T y`` reduces to suffix sums of the along-heading displacements.
* curvature: ``dth_i ~ v_i dt kappa_i`` with ``kappa_i = kappa0 + dt sum_{j<i} kappadot_j``, a
  curvature-rate penalty and a tiny penalty on ``kappa0``. Its normal matrix depends on the fitted
  speeds, so it is built in closed form from suffix sums and solved batched (``np.linalg.solve``; the
  matrix is symmetric positive definite, where NAVSIM's ``pinv`` gives the same minimiser).

Each control step then runs the stopping P-controller or the one-step longitudinal and lateral LQRs;
the lateral system's 10-step composition ``A_k ... A_0`` is written as cumulative sums (the matrices are
unit upper triangular), which is the same algebra without a Python loop over the horizon.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig


def normalize_angle(angle_rad: np.ndarray) -> np.ndarray:
    """NAVSIM's ``normalize_angle``: ``atan2(sin, cos)``, range ``[-pi, pi]``."""
    return np.arctan2(np.sin(angle_rad), np.cos(angle_rad))


@lru_cache(maxsize=8)
def _velocity_fit_operator(num_displacements: int, dt_s: float, jerk_penalty: float) -> np.ndarray:
    """``pinv(A^T A + jerk_penalty R^T R)`` for the velocity fit, ``(M, M)`` (heading independent)."""
    m = num_displacements
    coeff = np.zeros((m, m), dtype=np.float64)  # row k: how v0, a_0.. enter displacement k
    coeff[:, 0] = dt_s
    coeff[:, 1:] = dt_s**2
    coeff[np.triu(np.ones((m, m), dtype=bool), k=1)] = 0.0
    ata = coeff.T @ coeff
    banded = np.zeros((m - 2, m - 1), dtype=np.float64)
    eye = np.eye(m - 2)
    banded[:, 1:] = eye
    # NAVSIM's _make_banded_difference_matrix assigns (not adds) -eye here, which overwrites the +1
    # entries left of the last column: the "jerk" penalty is in fact a penalty on a_0..a_{M-4} and on
    # one last difference. Reproduced as is.
    banded[:, :-1] = -eye
    r = np.hstack([np.zeros((m - 2, 1)), banded])
    out = np.linalg.pinv(ata + jerk_penalty * (r.T @ r))
    out.setflags(write=False)
    return out


def fit_profiles(poses: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and curvature profiles from reference poses.

    Args:
        poses: ``(N, T, 3)`` reference rear-axle poses (x, y, heading), global frame, ``T = num_poses + 1``.
    Returns:
        ``velocity_mps (N, T - 1)`` and ``curvature_1pm (N, T - 1)``.
    """
    dt = config.interval_s
    diffs = np.diff(poses, axis=1)  # (N, M, 3)
    dxy = diffs[..., :2]
    dheading = normalize_angle(diffs[..., 2])
    headings = poses[:, :-1, 2]
    n, m = dheading.shape

    # --- velocity: x = P @ A^T y, A^T y = [dt * sum_k p_k, dt^2 * sum_{k>=j} p_k (j >= 1)]
    along = np.cos(headings) * dxy[..., 0] + np.sin(headings) * dxy[..., 1]  # (N, M)
    suffix = np.cumsum(along[:, ::-1], axis=1)[:, ::-1]
    aty = np.empty((n, m), dtype=np.float64)
    aty[:, 0] = dt * suffix[:, 0]
    aty[:, 1:] = dt**2 * suffix[:, 1:]
    op = _velocity_fit_operator(m, dt, config.jerk_penalty)
    x = aty @ op.T
    velocity = np.empty((n, m), dtype=np.float64)
    velocity[:, 0] = x[:, 0]
    velocity[:, 1:] = x[:, :1] + np.cumsum(x[:, 1:] * dt, axis=1)

    # --- curvature: columns w = v dt (kappa0) and v_i dt^2 [j <= i] (kappadot_{j-1})
    w = velocity * dt
    u = velocity * dt**2
    u[:, 0] = 0.0  # row 0 has no curvature-rate terms
    suffix_wu = np.cumsum((w * u)[:, ::-1], axis=1)[:, ::-1]
    suffix_uu = np.cumsum((u * u)[:, ::-1], axis=1)[:, ::-1]
    suffix_uy = np.cumsum((u * dheading)[:, ::-1], axis=1)[:, ::-1]
    jj = np.arange(1, m)
    gram = np.empty((n, m, m), dtype=np.float64)
    gram[:, 0, 0] = np.sum(w * w, axis=1) + config.initial_curvature_penalty
    gram[:, 0, 1:] = suffix_wu[:, 1:]
    gram[:, 1:, 0] = suffix_wu[:, 1:]
    gram[:, 1:, 1:] = suffix_uu[:, np.maximum(jj[:, None], jj[None, :])]
    gram[:, jj, jj] += config.curvature_rate_penalty
    rhs = np.empty((n, m), dtype=np.float64)
    rhs[:, 0] = np.sum(w * dheading, axis=1)
    rhs[:, 1:] = suffix_uy[:, 1:]
    sol = np.linalg.solve(gram, rhs[..., None])[..., 0]
    curvature = np.empty((n, m), dtype=np.float64)
    curvature[:, 0] = sol[:, 0]
    curvature[:, 1:] = sol[:, :1] + np.cumsum(sol[:, 1:] * dt, axis=1)
    return velocity, curvature


class BatchLQRTracker:
    """Acceleration and steering-rate commands for N proposals, one control step at a time."""

    def __init__(self, reference_states: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG):
        """``reference_states``: ``(N, T, len(State))`` interpolated reference, global frame, rear axle."""
        self.config = config
        self.poses = np.ascontiguousarray(reference_states[..., :3], dtype=np.float64)
        self.velocity_profile, self.curvature_profile = fit_profiles(self.poses, config)
        h = config.tracking_horizon
        self._steps = np.arange(h)
        q = config.q_lateral
        self._q_e, self._q_psi = q[0], q[1]
        if q[2] != 0.0:
            raise ValueError("q_lateral[2] (steering angle weight) must be 0 for the closed-form lateral LQR")

    def commands(self, step: int, x: np.ndarray, y: np.ndarray, heading: np.ndarray, vx: np.ndarray,
                 steering: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(accel_mps2, steering_rate_radps)`` commands, each ``(N,)``, at control step ``step``."""
        cfg = self.config
        dt = cfg.interval_s
        h = cfg.tracking_horizon
        ref = self.poses[:, step]
        sin_r, cos_r = np.sin(ref[:, 2]), np.cos(ref[:, 2])
        lateral_error = -(x - ref[:, 0]) * sin_r + (y - ref[:, 1]) * cos_r
        heading_error = normalize_angle(heading - ref[:, 2])

        num = self.velocity_profile.shape[1]
        ref_idx = min(step + h, num - 1)
        v_ref = self.velocity_profile[:, ref_idx]
        length = ref_idx - step
        if length == h:
            curv = self.curvature_profile[:, step:ref_idx]
        else:
            curv = np.empty((len(x), h), dtype=np.float64)
            curv[:, :length] = self.curvature_profile[:, step:ref_idx]
            curv[:, length:] = self.curvature_profile[:, ref_idx, None]

        stop = (v_ref <= cfg.stopping_velocity_mps) & (vx <= cfg.stopping_velocity_mps)
        # longitudinal one-step LQR, B = horizon * dt (batch_lqr._solve_one_step_longitudinal_lqr)
        b_lon = h * dt
        inverse = -1.0 / (b_lon * cfg.q_longitudinal * b_lon + cfg.r_longitudinal)
        accel = inverse * b_lon * cfg.q_longitudinal * (vx - v_ref)
        accel = np.where(stop, -cfg.stopping_proportional_gain * (vx - v_ref), accel)

        # lateral LQR over the horizon with velocities v_k = vx + a dt k
        v_k = vx[:, None] + np.concatenate(
            [np.zeros((len(x), 1)), np.cumsum(np.repeat(accel[:, None] * dt, h - 1, axis=1), axis=1)], axis=1
        )
        a_k = v_k * dt  # d(lateral error)/d(heading error)
        b_k = v_k * dt / cfg.vehicle_wheel_base_m  # d(heading error)/d(steering)
        c_k = -v_k * curv * dt  # affine heading-error term
        sum_b_before = np.cumsum(b_k, axis=1) - b_k
        sum_c_before = np.cumsum(c_k, axis=1) - c_k
        a01 = a_k.sum(axis=1)
        a12 = b_k.sum(axis=1)
        a02 = (a_k * sum_b_before).sum(axis=1)
        g0 = (a_k * sum_c_before).sum(axis=1)
        g1 = c_k.sum(axis=1)
        free_e = lateral_error + a01 * heading_error + a02 * steering + g0
        free_psi = normalize_angle(heading_error + a12 * steering + g1)
        # input response: B2 = (k+1) dt after step k; B1 += b_k * (k dt); B0 += a_k * B1_before
        b2_before = self._steps * dt
        b1_after = np.cumsum(b_k * b2_before, axis=1)
        b1_before = b1_after - b_k * b2_before
        big_b0 = (a_k * b1_before).sum(axis=1)
        big_b1 = b1_after[:, -1]
        inv = -1.0 / (self._q_e * big_b0 * big_b0 + self._q_psi * big_b1 * big_b1 + cfg.r_lateral)
        steering_rate = inv * (self._q_e * big_b0 * free_e + self._q_psi * big_b1 * free_psi)
        steering_rate = np.where(stop, 0.0, steering_rate)
        return accel, steering_rate
