"""Batch LQR tracker (NAVSIM ``simulation/batch_lqr.py`` + ``batch_lqr_utils.py``), vectorised over N.

Two least-squares fits run once per proposal on the 41 reference poses:

* velocity: ``dp_k ~ (cos th_k, sin th_k) dt v_k`` with ``v_k = v0 + dt sum_{j<k} a_j`` and NAVSIM's
  "jerk" penalty (its banded matrix, quirk included: see ``_velocity_fit_operator``). The normal
  matrix ``A^T A + lambda R^T R`` does not depend on the headings (``cos^2 + sin^2 = 1``), so it is
  inverted once (``pinv``, as NAVSIM) and shared by all proposals; ``A^T y`` reduces to suffix sums of
  the along-heading displacements.
* curvature: ``dth_i ~ v_i dt kappa_i`` with ``kappa_i = kappa0 + dt sum_{j<i} kappadot_j``, a
  curvature-rate penalty and a tiny penalty on ``kappa0``. Its normal matrix depends on the fitted
  speeds: it is built from suffix sums and solved by batched LU, or, for large batches, by an O(M)
  tridiagonal-plus-one-row solve. The matrix is symmetric positive definite, so both give the
  minimiser NAVSIM's ``pinv`` gives.

Each control step then runs the stopping P-controller or the one-step longitudinal and lateral LQRs;
the lateral system's 10-step composition is written in closed form (see :class:`BatchLQRTracker`),
the same algebra without a loop over the horizon.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from navsafe.errors import NavsafeError
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig

#: Below this magnitude :func:`normalize_angle` returns its input: ``atan2(sin a, cos a)`` is ``a`` there.
_NORMALIZE_IDENTITY_RAD = 3.0


def normalize_angle(angle_rad: np.ndarray) -> np.ndarray:
    """NAVSIM's ``normalize_angle``: ``atan2(sin, cos)``, range ``[-pi, pi]``.

    The exact value of ``atan2(sin a, cos a)`` is the principal value of ``a``; numpy's three rounded
    transcendentals return it to within an ulp or two. Here ``|a| < 3`` (nearly all heading errors of
    a tracked reference) is returned as it is, and other angles as ``a - 2 pi round(a / 2 pi)``: the
    same angle to within 1e-15 rad, without three transcendental passes over the batch (a tenth of
    the rollout, more for headings near +-pi). This trades NAVSIM's last bit for speed.
    """
    a = np.asarray(angle_rad, dtype=np.float64)
    if not a.size:
        return a.copy()
    if a.max() < _NORMALIZE_IDENTITY_RAD and a.min() > -_NORMALIZE_IDENTITY_RAD:
        return a
    turns = np.multiply(a, 1.0 / (2.0 * np.pi))
    np.round(turns, out=turns)
    turns *= 2.0 * np.pi
    return np.subtract(a, turns, out=turns)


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


#: Batch size from which the curvature fit uses the O(M) structured solve instead of dense LU.
_STRUCTURED_SOLVE_MIN_BATCH = 64


def _solve_curvature_dense(w: np.ndarray, u: np.ndarray, y: np.ndarray, config: PDMSConfig) -> np.ndarray:
    """Normal equations of the curvature fit, built from suffix sums and solved by batched LU."""
    n, m = w.shape
    suffix_wu = np.cumsum((w * u)[:, ::-1], axis=1)[:, ::-1]
    suffix_uu = np.cumsum((u * u)[:, ::-1], axis=1)[:, ::-1]
    suffix_uy = np.cumsum((u * y)[:, ::-1], axis=1)[:, ::-1]
    jj = np.arange(1, m)
    gram = np.empty((n, m, m), dtype=np.float64)
    gram[:, 0, 0] = np.sum(w * w, axis=1) + config.initial_curvature_penalty
    gram[:, 0, 1:] = suffix_wu[:, 1:]
    gram[:, 1:, 0] = suffix_wu[:, 1:]
    gram[:, 1:, 1:] = suffix_uu[:, np.maximum(jj[:, None], jj[None, :])]
    gram[:, jj, jj] += config.curvature_rate_penalty
    rhs = np.empty((n, m), dtype=np.float64)
    rhs[:, 0] = np.sum(w * y, axis=1)
    rhs[:, 1:] = suffix_uy[:, 1:]
    return np.linalg.solve(gram, rhs[..., None])[..., 0]


def _solve_curvature_structured(w: np.ndarray, u: np.ndarray, y: np.ndarray, config: PDMSConfig) -> np.ndarray:
    """The same minimiser in O(M) per proposal.

    With ``z_i = sum_{j<=i} kappadot_j`` the cost is ``sum_i (y_i - w_i kappa0 - u_i z_i)^2
    + p0 kappa0^2 + p sum_i (z_i - z_{i-1})^2`` (``z_0 = 0``): the ``z`` block of the normal equations
    is tridiagonal, coupled to ``kappa0`` by one row; a Schur complement and two Thomas sweeps solve it.
    """
    n, m = w.shape
    lam = config.curvature_rate_penalty
    # tridiagonal T over z_1..z_{m-1}: diag u_i^2 + lam * (2, ..., 2, 1), off-diagonal -lam
    diag = u[:, 1:] ** 2 + 2.0 * lam
    diag[:, -1] -= lam
    b = w[:, 1:] * u[:, 1:]
    d = u[:, 1:] * y[:, 1:]
    size = m - 1
    # Thomas sweeps for two right-hand sides (d and b), step-major (size, N) so that every step of the
    # sweep reads and writes contiguous rows; the elementwise arithmetic is unchanged
    diag_t = np.ascontiguousarray(diag.T)
    # both right-hand sides in one (size, 2, N) array: one operation per step for the two sweeps
    c_prime = np.empty((size, 1, n))
    rhs = np.empty((size, 2, n))
    rhs[:, 0] = d.T
    rhs[:, 1] = b.T
    denom = diag_t[0]
    c_prime[0] = -lam / denom
    rhs[0] /= denom
    for i in range(1, size):
        denom = diag_t[i] + lam * c_prime[i - 1, 0]
        c_prime[i] = -lam / denom
        row = rhs[i]
        row += lam * rhs[i - 1]
        row /= denom
    for i in range(size - 2, -1, -1):
        rhs[i] -= c_prime[i] * rhs[i + 1]
    rhs_d = np.ascontiguousarray(rhs[:, 0].T)  # back to (N, size): the sums below reduce along rows as before
    rhs_b = np.ascontiguousarray(rhs[:, 1].T)
    a = np.sum(w * w, axis=1) + config.initial_curvature_penalty
    c = np.sum(w * y, axis=1)
    kappa0 = (c - np.sum(b * rhs_d, axis=1)) / (a - np.sum(b * rhs_b, axis=1))
    z = rhs_d - kappa0[:, None] * rhs_b
    sol = np.empty((n, m))
    sol[:, 0] = kappa0
    sol[:, 1] = z[:, 0]
    sol[:, 2:] = z[:, 1:] - z[:, :-1]
    return sol


def fit_profiles(poses: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG,
                 heading_trig: tuple[np.ndarray, np.ndarray] | None = None,
                 structured: bool | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Velocity and curvature profiles from reference poses.

    Args:
        poses: ``(N, T, 3)`` reference rear-axle poses (x, y, heading), global frame, ``T = num_poses + 1``.
        heading_trig: optional ``(cos, sin)`` of ``poses[:, :-1, 2]``, each ``(N, T - 1)`` (computed if absent).
        structured: the curvature fit's solver: the O(M) structured solve (True) or batched LU (False);
            by default the structured one from ``_STRUCTURED_SOLVE_MIN_BATCH`` proposals on (the two
            give the same minimiser, rounded differently).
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
    cos_h, sin_h = (np.cos(headings), np.sin(headings)) if heading_trig is None else heading_trig
    along = cos_h * dxy[..., 0] + sin_h * dxy[..., 1]  # (N, M)
    suffix = np.cumsum(along[:, ::-1], axis=1)[:, ::-1]
    aty = np.empty((n, m), dtype=np.float64)
    aty[:, 0] = dt * suffix[:, 0]
    aty[:, 1:] = dt**2 * suffix[:, 1:]
    op = _velocity_fit_operator(m, dt, config.jerk_penalty)
    x = aty @ op.T
    velocity = np.empty((n, m), dtype=np.float64)
    velocity[:, 0] = x[:, 0]
    velocity[:, 1:] = x[:, :1] + np.cumsum(x[:, 1:] * dt, axis=1)

    # --- curvature: columns w = v dt (kappa0) and u_i = v_i dt^2 [j <= i] (kappadot_{j-1})
    w = velocity * dt
    u = velocity * dt**2
    u[:, 0] = 0.0  # row 0 has no curvature-rate terms
    if structured if structured is not None else n >= _STRUCTURED_SOLVE_MIN_BATCH:
        sol = _solve_curvature_structured(w, u, dheading, config)
    else:
        sol = _solve_curvature_dense(w, u, dheading, config)
    curvature = np.empty((n, m), dtype=np.float64)
    curvature[:, 0] = sol[:, 0]
    curvature[:, 1:] = sol[:, :1] + np.cumsum(sol[:, 1:] * dt, axis=1)
    return velocity, curvature


def _horizon_sums(h: int) -> dict[str, float]:
    """Constant sums over the look-ahead k = 0..h-1 used by the closed-form lateral LQR."""
    k = np.arange(h, dtype=np.float64)
    jj, kk = np.triu_indices(h, 1)  # all j < k
    return {
        "s1": float(k.sum()), "s2": float((k * k).sum()),
        "c0": float(len(jj)), "c1": float((jj + kk).sum()), "c2": float((jj * kk).sum()),
        "d0": float(jj.sum()), "d1": float((jj * (jj + kk)).sum()), "d2": float((jj * jj * kk).sum()),
    }


def _window_weights(h: int) -> np.ndarray:
    """``(4, h)`` weights of the curvature window: sum, k-weighted, and the three g0 weights."""
    j = np.arange(h, dtype=np.float64)
    n_after = h - 1 - j  # number of k > j
    s_after = np.array([np.arange(i + 1, h).sum() for i in range(h)], dtype=np.float64)  # sum of k > j
    return np.stack([np.ones(h), j, n_after, s_after + j * n_after, j * s_after])


@lru_cache(maxsize=8)
def _window_sum_matrix(num: int, h: int) -> np.ndarray:
    """``(num, 5 num)``: ``kappa (N, num) @ W`` gives, in column ``w num + s``, the sum over the
    look-ahead k of ``_window_weights(h)[w, k] * kappa[min(s + k, ref_s)]`` (``ref_s = min(s + h, num - 1)``)."""
    steps = np.arange(num)
    ref_idx = np.minimum(steps + h, num - 1)
    window_idx = np.minimum(steps[:, None] + np.arange(h)[None, :], ref_idx[:, None])  # (num, h)
    weights = _window_weights(h)  # (5, h)
    out = np.zeros((num, 5 * num))
    for w in range(5):
        np.add.at(out, (window_idx, w * num + steps[:, None]), weights[w][None, :])
    out.setflags(write=False)
    return out


class BatchLQRTracker:
    """Acceleration and steering-rate commands for N proposals, one control step at a time.

    The lateral problem composes ``x_{k+1} = A_k x_k + b u + g_k`` over the 10-step look-ahead with
    ``A_k = [[1, v_k dt, 0], [0, 1, v_k dt / L], [0, 0, 1]]``, ``g_k = [0, -v_k kappa_k dt, 0]`` and
    ``v_k = v + a dt k``. Because the ``A_k`` are unit upper triangular, the composed ``A``, ``B`` and
    ``g`` are polynomials in ``(v, a dt)`` whose coefficients are fixed sums over k (and, for ``g``,
    weighted sums of the curvature window, computed once for all steps). The one-step LQR then is
    ``u = -(B^T Q x_free) / (B^T Q B + R)`` with ``Q = diag(1, 10, 0)``, as in NAVSIM.
    """

    def __init__(self, reference_states: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG,
                 structured_fit: bool | None = None):
        """``reference_states``: ``(N, T, len(State))`` interpolated reference (or its ``(N, T, 3)`` poses), global
        frame, rear axle; ``structured_fit``: the curvature fit's solver (see :func:`fit_profiles`)."""
        self.config = config
        poses = np.asarray(reference_states[..., :3], dtype=np.float64)
        self.poses = poses
        q = config.q_lateral
        if q[2] != 0.0:
            raise NavsafeError("q_lateral[2] (steering angle weight) must be 0 for the closed-form lateral LQR")
        h = config.tracking_horizon
        num = poses.shape[1] - 1
        # per step, (N,) arrays: reference pose and sin/cos of its heading (the latter shared with the fit)
        self._ref_x = poses[:, :num, 0].T.copy()
        self._ref_y = poses[:, :num, 1].T.copy()
        self._ref_h = poses[:, :num, 2].T.copy()
        self._sin_r = np.sin(self._ref_h)
        self._cos_r = np.cos(self._ref_h)
        self.velocity_profile, self.curvature_profile = fit_profiles(poses, config, (self._cos_r.T, self._sin_r.T),
                                                                     structured_fit)
        steps = np.arange(num)
        ref_idx = np.minimum(steps + h, num - 1)
        # per step, (N,) arrays: v_ref, and the five weighted sums of the curvature window
        # kappa[i : ref_idx] padded with kappa[ref_idx], all steps in one product kappa @ W
        self._v_ref = self.velocity_profile[:, ref_idx].T.copy()
        # (5, num, N): the product taken transposed, W^T kappa^T, lands step-major without a transposing copy
        sums = (_window_sum_matrix(num, h).T @ self.curvature_profile.T).reshape(5, num, len(poses))
        self._k0, self._k1, self._kn, self._km, self._ks = sums
        self._sums = _horizon_sums(h)
        # the closed-form lateral terms as products over the monomials m = (v, alpha, v^2, v alpha, alpha^2):
        # rows a01, a02, b1, b0, a12 share constant coefficients (one small matrix product per step);
        # g1 = -dt (v k0 + alpha k1) and g0 = -dt^2 (v^2 kn + v alpha km + alpha^2 ks) carry per-proposal ones
        dt = config.interval_s
        wheel_base = config.vehicle_wheel_base_m
        c = self._sums
        dt2l, dt3l = dt * dt / wheel_base, dt**3 / wheel_base
        self._lat_coef = np.array([
            [dt * h, dt * c["s1"], 0.0, 0.0, 0.0],
            [0.0, 0.0, dt2l * c["c0"], dt2l * c["c1"], dt2l * c["c2"]],
            [dt2l * c["s1"], dt2l * c["s2"], 0.0, 0.0, 0.0],
            [0.0, 0.0, dt3l * c["d0"], dt3l * c["d1"], dt3l * c["d2"]],
            [dt * h / wheel_base, dt * c["s1"] / wheel_base, 0.0, 0.0, 0.0],
        ])
        scale = np.array([-dt, -dt, -dt * dt, -dt * dt, -dt * dt])
        self._g_coef = sums * scale[:, None, None]  # (5, num, N): step s is the (5, N) block [:, s]
        self._ref_slow = self._v_ref <= config.stopping_velocity_mps
        b_lon = h * dt
        inverse = -1.0 / (b_lon * config.q_longitudinal * b_lon + config.r_longitudinal)
        self._lon_gain = inverse * b_lon * config.q_longitudinal
        self._monomials = np.empty((5, poses.shape[0]), dtype=np.float64)

    def commands(self, step: int, x: np.ndarray, y: np.ndarray, heading: np.ndarray, vx: np.ndarray,
                 steering: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(accel_mps2, steering_rate_radps)`` commands, each ``(N,)``, at control step ``step``.

        NAVSIM's one-step longitudinal LQR (B = horizon * dt) or the stopping P-controller, then the
        lateral LQR in the closed form of the class docstring; the lateral coefficients come from one
        ``(5, 5) @ (5, N)`` product over the monomials in ``v`` and ``alpha = accel * dt``.
        """
        cfg = self.config
        lateral_error = (y - self._ref_y[step]) * self._cos_r[step]
        lateral_error -= (x - self._ref_x[step]) * self._sin_r[step]
        heading_error = normalize_angle(heading - self._ref_h[step])
        speed_error = vx - self._v_ref[step]
        stop = self._ref_slow[step] & (vx <= cfg.stopping_velocity_mps)
        any_stop = bool(stop.any())
        accel = self._lon_gain * speed_error
        if any_stop:
            accel = np.where(stop, -cfg.stopping_proportional_gain * speed_error, accel)

        m = self._monomials
        m[0] = vx
        np.multiply(accel, cfg.interval_s, out=m[1])
        np.multiply(vx, vx, out=m[2])
        np.multiply(vx, m[1], out=m[3])
        np.multiply(m[1], m[1], out=m[4])
        a01, a02, b1, b0, a12 = self._lat_coef @ m
        g = m * self._g_coef[:, step]
        g1 = g[0] + g[1]
        g0 = g[2] + g[3]
        g0 += g[4]
        free_e = a01 * heading_error
        free_e += lateral_error
        free_e += a02 * steering
        free_e += g0
        free_psi = a12 * steering
        free_psi += heading_error
        free_psi += g1
        free_psi = normalize_angle(free_psi)
        qb0 = cfg.q_lateral[0] * b0  # B^T Q, shared by the gain and the feedback
        qb1 = cfg.q_lateral[1] * b1
        denom = qb0 * b0
        denom += qb1 * b1
        denom += cfg.r_lateral
        steering_rate = qb0 * free_e
        steering_rate += qb1 * free_psi
        steering_rate /= denom
        np.negative(steering_rate, out=steering_rate)
        if any_stop:
            steering_rate[stop] = 0.0
        return accel, steering_rate
