"""The vectorised PDMS against the plain reference (tests/pdms_reference.py) on seeded random scenes,
and the exactness of the accelerated geometry kernels against GEOS."""

from __future__ import annotations

import numpy as np
import pytest
import shapely

from navsafe.pdms import tracker
from navsafe.pdms.areas import ego_areas
from navsafe.pdms.box_hits import RowGroups, _candidates, _grouped_candidates, quads_intersect, step_groups
from navsafe.pdms.collisions import CollisionType, at_fault_hits, classify_collisions
from navsafe.pdms.footprint import ego_coords
from navsafe.pdms.interpolation import interpolate_trajectories
from navsafe.pdms.point_in_polygon import PolygonGrid
from navsafe.pdms.scorer import aggregate, score_states
from navsafe.pdms.simulation import simulate
from navsafe.pdms.states import EgoArea
from tests.pdms_reference import reference_pairwise, reference_score, reference_simulate
from tests.pdms_scenes import random_scene

SEEDS = list(range(16))


@pytest.mark.parametrize("seed", SEEDS)
def test_vectorised_equals_reference(seed: int):
    ctx, proposals = random_scene(seed)
    refs = interpolate_trajectories(proposals, ctx.initial_state)
    batch = np.concatenate([ctx.reference_states[None], refs])
    states = simulate(batch, ctx.initial_state)
    np.testing.assert_allclose(states, reference_simulate(batch, ctx.initial_state), atol=1e-9, rtol=0)

    metrics = score_states(states, ctx.observation, ctx.map_context)
    ours = aggregate(metrics)
    ref_metrics = reference_score(states, ctx.observation, ctx.map_context)
    theirs = reference_pairwise(ref_metrics)
    for a, b in (("nc", "no_at_fault_collisions"), ("dac", "drivable_area_compliance"),
                 ("ddc", "driving_direction_compliance"), ("ttc", "time_to_collision_within_bound"),
                 ("c", "comfort")):
        np.testing.assert_array_equal(ours[b], theirs[a], err_msg=a)
    np.testing.assert_allclose(ours["ego_progress"], theirs["ep"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(ours["score"], theirs["score"], atol=1e-9, rtol=0)
    np.testing.assert_allclose(metrics.progress_raw_m, ref_metrics["progress"], atol=1e-9, rtol=0)
    np.testing.assert_array_equal(metrics.collision_time_idx, ref_metrics["nc_time"])
    np.testing.assert_array_equal(metrics.ttc_time_idx, ref_metrics["ttc_time"])


@pytest.mark.parametrize("seed", [3, 4, 6])  # scenes with front-bumper hits
def test_at_fault_verdict_equals_the_collision_type_rule(seed: int):
    """NC's at-fault verdict (front-bumper test only where it decides) equals NAVSIM's rule on the full
    classification, on every (proposal, step, track) triple of a random scene, hit or not."""
    ctx, proposals = random_scene(seed, n_proposals=20)
    refs = interpolate_trajectories(proposals, ctx.initial_state)
    states = simulate(np.concatenate([ctx.reference_states[None], refs]), ctx.initial_state)
    coords = ego_coords(states)
    areas = ego_areas(coords, ctx.map_context)
    n, t, j = (a.ravel() for a in np.meshgrid(np.arange(len(states)), np.arange(states.shape[1]),
                                               np.arange(ctx.observation.num_tracks), indexing="ij"))
    kind = classify_collisions(states, coords, ctx.observation, n, t, j)
    off_lane = areas[n, t, EgoArea.MULTIPLE_LANES] | areas[n, t, EgoArea.NON_DRIVABLE_AREA]
    rule = ((kind == CollisionType.STOPPED_TRACK_COLLISION) | (kind == CollisionType.ACTIVE_FRONT_COLLISION)
            | ((kind == CollisionType.ACTIVE_LATERAL_COLLISION) & off_lane))
    assert (kind == CollisionType.ACTIVE_FRONT_COLLISION).any() and rule.any() and not rule.all()
    np.testing.assert_array_equal(at_fault_hits(states, coords, ctx.observation, n, t, j, off_lane), rule)


def test_random_scenes_exercise_every_outcome():
    seen = {k: set() for k in ("nc", "dac", "ddc", "ttc", "c")}
    for seed in SEEDS:
        ctx, proposals = random_scene(seed)
        refs = interpolate_trajectories(proposals, ctx.initial_state)
        states = simulate(np.concatenate([ctx.reference_states[None], refs]), ctx.initial_state)
        m = score_states(states, ctx.observation, ctx.map_context)
        for key, arr in (("nc", m.no_at_fault_collisions), ("dac", m.drivable_area_compliance),
                         ("ddc", m.driving_direction_compliance), ("ttc", m.time_to_collision_within_bound),
                         ("c", m.comfort)):
            seen[key] |= set(arr.tolist())
    assert seen["nc"] == {0.0, 0.5, 1.0}
    assert seen["ddc"] == {0.0, 0.5, 1.0}
    for key in ("dac", "ttc", "c"):
        assert seen[key] == {0.0, 1.0}, key


def test_structured_curvature_solve_equals_dense():
    ctx, proposals = random_scene(3, n_proposals=40)
    refs = interpolate_trajectories(proposals, ctx.initial_state)
    stopped = refs.copy()
    stopped[..., :3] = refs[:, :1, :3]  # all poses equal: zero speed, singular without the penalties
    poses = np.concatenate([refs, stopped])[..., :3]
    saved = tracker._STRUCTURED_SOLVE_MIN_BATCH
    try:
        tracker._STRUCTURED_SOLVE_MIN_BATCH = 10**9
        v_dense, k_dense = tracker.fit_profiles(poses)
        tracker._STRUCTURED_SOLVE_MIN_BATCH = 1
        v_struct, k_struct = tracker.fit_profiles(poses)
    finally:
        tracker._STRUCTURED_SOLVE_MIN_BATCH = saved
    np.testing.assert_allclose(v_struct, v_dense, atol=1e-10, rtol=0)
    np.testing.assert_allclose(k_struct, k_dense, atol=1e-10, rtol=0)


def test_simulation_does_not_depend_on_batch_size():
    ctx, proposals = random_scene(5, n_proposals=70)  # >= 64: structured solve for the whole batch
    refs = interpolate_trajectories(proposals, ctx.initial_state)
    batch = np.concatenate([ctx.reference_states[None], refs])
    whole = simulate(batch, ctx.initial_state)
    small = np.concatenate([simulate(batch[i:i + 2], ctx.initial_state) for i in range(0, len(batch), 2)])
    np.testing.assert_allclose(whole, small, atol=1e-9, rtol=0)


def test_polygon_grid_equals_geos_including_boundary_points():
    rng = np.random.default_rng(0)
    angle = np.linspace(0, 2 * np.pi, 300, endpoint=False)
    radius = 20 + 5 * np.sin(5 * angle)
    ring = np.stack([radius * np.cos(angle), radius * np.sin(angle)], axis=1) + [312_000.0, 4_420_000.0]
    hole = 0.2 * ring + 0.8 * ring.mean(axis=0)
    poly = shapely.Polygon(ring, [hole[::-1]])
    grid = PolygonGrid(poly, cell_m=0.3)
    lo, hi = ring.min(axis=0) - 3, ring.max(axis=0) + 3
    pts = rng.uniform(lo, hi, size=(200_000, 2))
    mids = (ring + np.roll(ring, -1, axis=0)) / 2
    pts = np.concatenate([pts, ring, mids, hole, ring + 1e-9])
    expected = shapely.contains_xy(poly, pts[:, 0], pts[:, 1])
    np.testing.assert_array_equal(grid.contains_xy(pts[:, 0], pts[:, 1]), expected)
    axis_aligned = shapely.box(0.0, 0.0, 10.0, 5.0)
    edge = np.array([[0.0, 2.0], [10.0, 2.0], [5.0, 0.0], [5.0, 5.0], [5.0, 2.5], [0.0, 0.0]])
    np.testing.assert_array_equal(PolygonGrid(axis_aligned).contains_xy(edge[:, 0], edge[:, 1]),
                                  [False, False, False, False, True, False])


def test_quads_intersect_equals_geos():
    rng = np.random.default_rng(1)
    n = 20_000

    def boxes(size):
        c = rng.uniform(-6, 6, size=(size, 2)) + [5e5, 4e6]
        h = rng.uniform(-np.pi, np.pi, size)
        length, width = rng.uniform(0.3, 6, size), rng.uniform(0.3, 3, size)
        lon = np.stack([length, -length, -length, length], 1) / 2
        lat = np.stack([width, width, -width, -width], 1) / 2
        x = c[:, :1] + lon * np.cos(h)[:, None] - lat * np.sin(h)[:, None]
        y = c[:, 1:] + lon * np.sin(h)[:, None] + lat * np.cos(h)[:, None]
        return np.stack([x, y], -1)

    a, b = boxes(n), boxes(n)
    # touching pairs: b shares a's edge (translated copy of a by one edge vector)
    b[:500] = a[:500] + (a[:500, 0] - a[:500, 1])[:, None, :]
    ring = lambda q: shapely.polygons(np.concatenate([q, q[:, :1]], axis=1))
    np.testing.assert_array_equal(quads_intersect(a, b), shapely.intersects(ring(a), ring(b)))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_grouped_envelope_candidates_equal_the_row_by_row_ones(seed: int):
    """TTC's two-level prefilter (per-step coarse envelopes, then the look-ahead rows of the steps that
    pass) lists exactly the (pair, row) candidates of the dense test on every row, in the same order."""
    rng = np.random.default_rng(seed)
    n, steps, size, tracks = 300, 12, 4, 9
    offsets = np.array([0, 2, 4, 6])
    centre = rng.uniform(-20, 20, size=(n, steps, 2))
    half = rng.uniform(0.5, 3, size=(n, steps, 2))
    shift = rng.normal(0, 4, size=(n, steps, 2))
    dt = np.array([0.0, 0.3, 0.6000000000000001, 0.9])
    base = [centre[..., 0] - half[..., 0], centre[..., 1] - half[..., 1], centre[..., 0] + half[..., 0],
            centre[..., 1] + half[..., 1]]
    base[0][rng.random((n, steps)) < 0.1] = np.nan  # skipped rows
    for b in base[1:]:
        b[np.isnan(base[0])] = np.nan
    rows = [np.stack([shift[..., i % 2] * d + b for d in dt], axis=-1).reshape(n, steps * size) for i, b in enumerate(base)]
    s_count = steps + offsets[-1]
    lo = rng.uniform(-25, 25, size=(s_count, tracks, 2))
    boxes = np.concatenate([lo, lo + rng.uniform(0.5, 6, size=(s_count, tracks, 2))], axis=-1)
    boxes[rng.random((s_count, tracks)) < 0.2] = np.nan  # absent tracks
    obs_steps = (np.arange(steps)[:, None] + offsets[None, :]).reshape(-1)
    coarse = [np.fmin(rows[i][:, ::size], rows[i][:, size - 1 :: size]) if i < 2
              else np.fmax(rows[i][:, ::size], rows[i][:, size - 1 :: size]) for i in range(4)]
    coarse = [np.where(np.isnan(base[0]), np.nan, c) for c in coarse]
    per_step = boxes[obs_steps.reshape(steps, size)]
    coarse_boxes = np.concatenate([np.fmin.reduce(per_step[..., :2], axis=1), np.fmax.reduce(per_step[..., 2:], axis=1)],
                                  axis=-1)

    def exact(nn, gg):  # (size, P) blocks
        cols = gg[None, :] * size + np.arange(size)[:, None]
        return tuple(r[nn[None, :], cols] for r in rows)

    groups = RowGroups(tuple(coarse), coarse_boxes, exact, size)
    expected = _candidates(tuple(rows), obs_steps, boxes)
    got = _grouped_candidates(groups, obs_steps, boxes)
    assert len(expected[2]) > 100  # the scene has candidates to compare
    for e, g in zip(expected, got, strict=True):
        np.testing.assert_array_equal(e, g)


@pytest.mark.parametrize("size", [1, 3, 4])
def test_step_groups_list_the_candidates_of_every_step(size: int):
    """NC's grouped prefilter (groups of steps, padded to a multiple of the group size) lists exactly the
    (pair, step) candidates of the dense test on every step."""
    rng = np.random.default_rng(size)
    n, steps, tracks = 200, 41, 12
    centre = np.cumsum(rng.normal(0, 1.5, size=(n, steps, 2)), axis=1)
    half = rng.uniform(0.5, 2.5, size=(n, steps, 2))
    env = (centre[..., 0] - half[..., 0], centre[..., 1] - half[..., 1], centre[..., 0] + half[..., 0],
           centre[..., 1] + half[..., 1])
    lo = rng.uniform(-15, 15, size=(steps, tracks, 2))
    boxes = np.concatenate([lo, lo + rng.uniform(0.5, 5, size=(steps, tracks, 2))], axis=-1)
    boxes[rng.random((steps, tracks)) < 0.2] = np.nan
    expected = _candidates(env, np.arange(steps), boxes)
    groups, obs_steps = step_groups(env, boxes, size)
    got = _grouped_candidates(groups, obs_steps, boxes)
    assert len(expected[2]) > 100
    for e, g in zip(expected, got, strict=True):
        np.testing.assert_array_equal(e, g)


def test_membership_grid_equals_geos_for_many_polygons():
    from navsafe.pdms.point_in_polygon import MembershipGrid, contains_masks

    rng = np.random.default_rng(2)
    polygons = []
    for _ in range(70):  # > 64: two mask words
        c = rng.uniform(0, 60, size=2) + [3.2e5, 4.1e6]
        a = np.sort(rng.uniform(0, 2 * np.pi, 12))
        r = rng.uniform(2, 9, 12)
        polygons.append(shapely.Polygon(np.stack([c[0] + r * np.cos(a), c[1] + r * np.sin(a)], 1)))
    grid = MembershipGrid(polygons, cell_m=0.4)
    pts = rng.uniform([3.2e5 - 20, 4.1e6 - 20], [3.2e5 + 80, 4.1e6 + 80], size=(100_000, 2))  # some off-grid
    verts = np.concatenate([np.asarray(p.exterior.coords) for p in polygons])
    pts = np.concatenate([pts, verts, (verts[1:] + verts[:-1]) / 2])
    np.testing.assert_array_equal(grid.masks(pts[:, 0], pts[:, 1]), contains_masks(polygons, pts[:, 0], pts[:, 1]))


def test_scalar_and_vector_simulation_paths_agree():
    from navsafe.pdms import simulation

    ctx, proposals = random_scene(8, n_proposals=3)
    batch = np.concatenate([ctx.reference_states[None], interpolate_trajectories(proposals, ctx.initial_state)])
    saved = simulation.SCALAR_MAX_BATCH
    try:
        simulation.SCALAR_MAX_BATCH = 0
        vector = simulate(batch, ctx.initial_state)
        simulation.SCALAR_MAX_BATCH = 100
        scalar = simulate(batch, ctx.initial_state)
    finally:
        simulation.SCALAR_MAX_BATCH = saved
    np.testing.assert_allclose(scalar, vector, atol=1e-9, rtol=0)


def test_comfort_filters_equal_scipy_savgol():
    from scipy.signal import savgol_filter

    from navsafe.pdms.comfort import savgol_matrix

    y = np.random.default_rng(4).normal(size=(64, 41)) * 5
    for window, poly, deriv in ((41, 2, 0), (8, 2, 0), (41, 2, 1), (5, 3, 2), (5, 2, 1)):
        ours = y @ savgol_matrix(41, window, poly, deriv, 0.1).T
        theirs = savgol_filter(y, window_length=window, polyorder=poly, deriv=deriv, delta=0.1, axis=-1)
        np.testing.assert_allclose(ours, theirs, atol=1e-9, rtol=0)


def test_normalize_angle_is_the_principal_value_formula_bit_for_bit():
    """``normalize_angle`` skips angles below 3 rad and, when few exceed it, computes only those: the same
    bits as ``a - 2 pi round(a / 2 pi)`` over the whole array (NaN, -0.0 and 2-D input included)."""
    rng = np.random.default_rng(0)
    for trial in range(300):
        n = int(rng.integers(1, 3000))
        a = rng.normal(0.0, rng.choice([0.5, 2.0, 5.0, 50.0]), n)
        if trial % 5 == 0:
            a[rng.integers(0, n)] = np.nan
        if trial % 3 == 0:
            a[rng.integers(0, n, 5)] = -0.0
        if trial % 11 == 0:
            a = a.reshape(1, -1)
        formula = a - 2.0 * np.pi * np.round(a * (1.0 / (2.0 * np.pi)))
        want = formula if not np.abs(a).max() < 3.0 else a
        got = tracker.normalize_angle(a)
        assert got.shape == a.shape
        assert np.array_equal(got, want, equal_nan=True) and np.array_equal(np.signbit(got), np.signbit(want)), trial
