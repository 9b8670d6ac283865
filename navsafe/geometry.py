"""SE(2) geometry shared by every part of navsafe, vectorised over leading axes.

Frames: *global* is the map frame (UTM metres for real nuPlan maps); *ego* is the rear-axle frame
of a reference pose (x forward, y left, heading counter-clockwise in rad). A pose array has the
last axis ``(x, y, heading)``; any leading shape ``(...)`` is broadcast.
"""

from __future__ import annotations

import numpy as np


def wrap_angle(angle_rad: np.ndarray | float) -> np.ndarray:
    """Wrap angles to ``[-pi, pi)``, as nuplan's ``principal_value``: ``(a + pi) % (2 pi) - pi``.

    Bit for bit that formula; where ``a + pi`` already lies in ``[0, 2 pi)`` (nearly everywhere:
    headings wrapped a step before) the remainder is the identity and is skipped.
    """
    shifted = np.asarray(angle_rad, dtype=np.float64) + np.pi
    if not shifted.ndim or not shifted.size:
        return shifted % (2.0 * np.pi) - np.pi
    if not (shifted.min() >= 0.0 and shifted.max() < 2.0 * np.pi):  # (NaN fails the test too)
        outside = ~((shifted >= 0.0) & (shifted < 2.0 * np.pi))
        shifted[outside] %= 2.0 * np.pi
    shifted -= np.pi
    return shifted


def planar_norm(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``np.hypot(x, y)`` of two same-shape arrays, the same values (``hypot(x, +-0) = |x|`` exactly,
    C99 Annex F), cheaper where ``y`` is mostly zero: simulated rollouts keep ``vy = ay = 0`` after the
    logged first step, and ``hypot`` costs several times ``abs``."""
    x = np.asarray(x, dtype=np.float64)
    y = np.asarray(y, dtype=np.float64)
    if x.shape != y.shape or not x.size:
        return np.hypot(x, y)
    nonzero = np.flatnonzero(y)
    if len(nonzero) > x.size // 4:
        return np.hypot(x, y)
    out = np.abs(x)
    if len(nonzero):
        out.reshape(-1)[nonzero] = np.hypot(x.reshape(-1)[nonzero], y.reshape(-1)[nonzero])
    return out


def rotation_matrix(heading_rad: np.ndarray | float) -> np.ndarray:
    """``(..., 2, 2)`` rotation matrices for headings ``(...)``."""
    h = np.asarray(heading_rad, dtype=np.float64)
    c, s = np.cos(h), np.sin(h)
    return np.stack([np.stack([c, -s], axis=-1), np.stack([s, c], axis=-1)], axis=-2)


def ego_to_global(poses_ego: np.ndarray, origin_global: np.ndarray) -> np.ndarray:
    """Compose poses given in the frame of ``origin`` into the global frame.

    Args:
        poses_ego: ``(..., 3)`` poses (x, y, heading) relative to ``origin``.
        origin_global: ``(3,)`` or broadcastable ``(..., 3)`` global pose of the frame.
    Returns:
        ``(..., 3)`` global poses, heading wrapped to ``[-pi, pi)``.
    """
    p = np.asarray(poses_ego, dtype=np.float64)
    o = np.asarray(origin_global, dtype=np.float64)
    c, s = np.cos(o[..., 2]), np.sin(o[..., 2])
    x = o[..., 0] + c * p[..., 0] - s * p[..., 1]
    y = o[..., 1] + s * p[..., 0] + c * p[..., 1]
    return np.stack([x, y, wrap_angle(o[..., 2] + p[..., 2])], axis=-1)


def global_to_ego(poses_global: np.ndarray, origin_global: np.ndarray) -> np.ndarray:
    """Inverse of :func:`ego_to_global`: ``(..., 3)`` global poses into the ``origin`` frame."""
    p = np.asarray(poses_global, dtype=np.float64)
    o = np.asarray(origin_global, dtype=np.float64)
    c, s = np.cos(o[..., 2]), np.sin(o[..., 2])
    dx, dy = p[..., 0] - o[..., 0], p[..., 1] - o[..., 1]
    return np.stack([c * dx + s * dy, -s * dx + c * dy, wrap_angle(p[..., 2] - o[..., 2])], axis=-1)


def points_ego_to_global(points_ego: np.ndarray, origin_global: np.ndarray) -> np.ndarray:
    """``(..., 2)`` points from the ``origin`` frame to global (rotation + translation)."""
    p = np.asarray(points_ego, dtype=np.float64)
    o = np.asarray(origin_global, dtype=np.float64)
    c, s = np.cos(o[..., 2]), np.sin(o[..., 2])
    return np.stack([o[..., 0] + c * p[..., 0] - s * p[..., 1], o[..., 1] + s * p[..., 0] + c * p[..., 1]], -1)


def vectors_ego_to_global(vectors_ego: np.ndarray, heading_rad: np.ndarray | float) -> np.ndarray:
    """Rotate ``(..., 2)`` vectors (velocities) by ``heading`` (no translation)."""
    v = np.asarray(vectors_ego, dtype=np.float64)
    h = np.asarray(heading_rad, dtype=np.float64)
    c, s = np.cos(h), np.sin(h)
    return np.stack([c * v[..., 0] - s * v[..., 1], s * v[..., 0] + c * v[..., 1]], axis=-1)


def quaternion_to_yaw(quaternion_wxyz: np.ndarray) -> np.ndarray:
    """Yaw of ``(..., 4)`` quaternions (w, x, y, z), as pyquaternion's ``yaw_pitch_roll[0]``.

    pyquaternion normalises the quaternion first and computes
    ``yaw = atan2(2 (w z - x y), 1 - 2 (y^2 + z^2))`` (its z-y'-x'' formula, sign of the ``x y``
    term included); NAVSIM takes the ego heading from exactly this, so we do too.
    """
    q = np.asarray(quaternion_wxyz, dtype=np.float64)
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.arctan2(2.0 * (w * z - x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_to_quaternion(yaw_rad: np.ndarray | float) -> np.ndarray:
    """``(..., 4)`` quaternions (w, x, y, z) of a pure rotation about z."""
    h = np.asarray(yaw_rad, dtype=np.float64)
    zeros = np.zeros_like(h)
    return np.stack([np.cos(h / 2.0), zeros, zeros, np.sin(h / 2.0)], axis=-1)
