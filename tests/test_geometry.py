import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from navsafe.geometry import (
    ego_to_global,
    global_to_ego,
    planar_norm,
    quaternion_to_yaw,
    wrap_angle,
    yaw_to_quaternion,
)

finite = st.floats(-1e4, 1e4, allow_nan=False)
angle = st.floats(-10, 10, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(x=finite, y=finite, h=angle, ox=finite, oy=finite, oh=angle)
def test_global_ego_global_is_identity(x, y, h, ox, oy, oh):
    pose = np.array([x, y, h])
    origin = np.array([ox, oy, oh])
    back = ego_to_global(global_to_ego(pose, origin), origin)
    assert np.allclose(back[:2], pose[:2], atol=1e-6)
    assert abs(wrap_angle(back[2] - h)) < 1e-9


def test_vectorised_over_leading_axes():
    rng = np.random.default_rng(0)
    poses = rng.normal(size=(5, 7, 3))
    origin = np.array([1.0, -2.0, 0.7])
    out = global_to_ego(poses, origin)
    assert out.shape == (5, 7, 3)
    assert np.allclose(out[2, 3], global_to_ego(poses[2, 3], origin))


def test_known_transform():
    # a point 1 m ahead of an ego heading +90 deg at (10, 0) is (10, 1) globally
    g = ego_to_global(np.array([1.0, 0.0, 0.0]), np.array([10.0, 0.0, np.pi / 2]))
    assert np.allclose(g[:2], [10.0, 1.0])


def test_planar_norm_equals_hypot_bit_for_bit():
    rng = np.random.default_rng(0)
    x = rng.normal(0, 10, size=(50, 41))
    for fill in (0.0, 0.01, 0.9):  # mostly zero (the fast path), some, and mostly non-zero
        y = np.where(rng.random(x.shape) < fill, rng.normal(0, 3, size=x.shape), 0.0)
        y[0, 0] = -0.0
        x[1, 1], y[1, 1] = np.nan, 0.0
        x[2, 2], y[2, 2] = -np.inf, 0.0
        np.testing.assert_array_equal(planar_norm(x, y), np.hypot(x, y))
        assert planar_norm(x[:, 0], y[:, 0]).shape == (50,)


def test_wrap_range():
    a = wrap_angle(np.linspace(-20, 20, 1001))
    assert (a >= -np.pi).all() and (a < np.pi).all()
    assert wrap_angle(np.pi) == -np.pi


def test_quaternion_yaw_round_trip_and_pyquaternion_formula():
    yaws = np.linspace(-3.1, 3.1, 13)
    assert np.allclose(quaternion_to_yaw(yaw_to_quaternion(yaws)), yaws)
    # with pitch and roll, pyquaternion's yaw is atan2(2(wz - xy), 1 - 2(y^2 + z^2)) of the normalised q
    q = np.array([0.9, 0.1, 0.2, 0.3])
    qn = q / np.linalg.norm(q)
    w, x, y, z = qn
    assert np.isclose(quaternion_to_yaw(q), np.arctan2(2 * (w * z - x * y), 1 - 2 * (y * y + z * z)))
