"""Hypothesis properties of the PDMS: ranges, rigid-transform invariance, a stationary ego is never at
fault, more progress never lowers EP."""

from __future__ import annotations

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from navsafe.pdms import score_trajectories
from navsafe.pdms.progress import pairwise_ego_progress
from tests.pdms_scenes import random_scene

FAST = settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FAST
@given(seed=st.integers(0, 10_000))
def test_scores_stay_in_range(seed: int):
    ctx, proposals = random_scene(seed, n_proposals=6)
    df = score_trajectories(proposals, ctx)
    assert set(df["no_at_fault_collisions"]) <= {0.0, 0.5, 1.0}
    assert set(df["driving_direction_compliance"]) <= {0.0, 0.5, 1.0}
    for col in ("drivable_area_compliance", "time_to_collision_within_bound", "comfort"):
        assert set(df[col]) <= {0.0, 1.0}, col
    assert df["ego_progress"].between(0.0, 1.0).all()
    assert df["score"].between(0.0, 1.0).all()
    assert (df["progress_raw_m"] >= 0.0).all()
    weighted = (5 * df["ego_progress"] + 5 * df["time_to_collision_within_bound"] + 2 * df["comfort"]) / 12
    np.testing.assert_allclose(df["score"], df["no_at_fault_collisions"] * df["drivable_area_compliance"] * weighted,
                               atol=1e-12)


@FAST
@given(seed=st.integers(0, 10_000), rotation=st.floats(-np.pi, np.pi), dx=st.floats(-2e4, 2e4),
       dy=st.floats(-2e4, 2e4))
def test_rigid_transform_of_the_scene_changes_nothing(seed: int, rotation: float, dx: float, dy: float):
    ctx_a, proposals = random_scene(seed, n_proposals=6, rotation_rad=0.0, shift_xy=(0.0, 0.0))
    ctx_b, _ = random_scene(seed, n_proposals=6, rotation_rad=rotation, shift_xy=(dx, dy))
    a, b = score_trajectories(proposals, ctx_a), score_trajectories(proposals, ctx_b)
    for col in ("no_at_fault_collisions", "drivable_area_compliance", "time_to_collision_within_bound",
                "comfort", "driving_direction_compliance"):
        np.testing.assert_array_equal(a[col], b[col], err_msg=col)
    for col in ("ego_progress", "score", "progress_raw_m"):
        np.testing.assert_allclose(a[col], b[col], atol=1e-6, err_msg=col)


@FAST
@given(seed=st.integers(0, 10_000))
def test_a_stationary_ego_is_never_at_fault(seed: int):
    ctx, _ = random_scene(seed, n_tracks=12, ego_speed_mps=0.0)
    df = score_trajectories(np.zeros((3, 8, 3)), ctx)
    assert (df["no_at_fault_collisions"] == 1.0).all()
    assert (df["time_to_collision_within_bound"] == 1.0).all()  # TTC skips hits below 0.005 m/s


@settings(max_examples=200, deadline=None)
@given(reference=st.floats(0.0, 200.0), low=st.floats(0.0, 200.0), extra=st.floats(0.0, 50.0))
def test_more_progress_never_lowers_ep(reference: float, low: float, extra: float):
    ep = pairwise_ego_progress(reference, np.array([low, low + extra]), np.ones(2))
    assert ep[1] >= ep[0]
    assert 0.0 <= ep[0] <= 1.0 and 0.0 <= ep[1] <= 1.0


@FAST
@given(seed=st.integers(0, 10_000), reach=st.floats(0.1, 3.0))
def test_lane_keeping_distance_is_shapely_s_within_reach(seed: int, reach: float):
    """``centerline_distance_m`` sends GEOS only the centerline's segments near the points: every
    point within ``reach`` gets shapely's distance to the whole centerline bit for bit, every other
    point a distance above ``reach`` (lane keeping's test at 0.5 m is unchanged)."""
    import shapely

    from navsafe.pdms.epdms import centerline_distance_m

    rng = np.random.default_rng(seed)
    steps = rng.normal(0, 0.35, 300).cumsum()  # a winding line of 300 1-m steps, sometimes doubling back
    xy = np.column_stack([np.cos(steps), np.sin(steps)]).cumsum(axis=0) * rng.uniform(0.5, 3.0)
    ctx, _ = random_scene(seed, n_proposals=2)
    mc = type(ctx.map_context)(ctx.map_context.polygon_ids, ctx.map_context.polygon_types, ctx.map_context.polygons,
                               ctx.map_context.route_lane_ids, np.column_stack([xy, np.zeros(len(xy))]))
    centre = xy[rng.integers(len(xy))]
    points = centre + rng.normal(0, rng.uniform(0.5, 20.0), (200, 2))
    points[:40] = xy[rng.integers(len(xy), size=40)] + rng.normal(0, 0.4, (40, 2))  # some right beside it
    full = shapely.distance(shapely.points(points), shapely.linestrings(xy))
    fast = centerline_distance_m(points, mc, reach_m=reach)
    within = full <= reach
    assert within.any()
    np.testing.assert_array_equal(fast[within], full[within])
    assert (fast[~within] > reach).all()


@FAST
@given(seed=st.integers(0, 10_000))
def test_v2_metrics_reusing_v1_s_arrays_change_nothing(seed: int):
    """PDM-Closed's v2 choice reuses ``score_states``' areas, NC, DAC and progress of the same rollouts."""
    from navsafe.pdms.epdms import v2_metrics
    from navsafe.pdms.interpolation import interpolate_poses
    from navsafe.pdms.scorer import score_states
    from navsafe.pdms.simulation import simulate

    ctx, proposals = random_scene(seed, n_proposals=6)
    refs = interpolate_poses(proposals, ctx.initial_state, 0.5, ctx.timestamp_us, ctx.config)
    states = simulate(refs, ctx.initial_state, ctx.config)
    base = score_states(states, ctx.observation, ctx.map_context, ctx.config)
    a = v2_metrics(states, ctx.observation, ctx.map_context, [], None, ctx.config)
    b = v2_metrics(states, ctx.observation, ctx.map_context, [], None, ctx.config, base=base)
    for name in a.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
