"""The membership grid's local boundary tests and partial grids against GEOS, point for point.

The grid answers most points near polygon edges with its own orientation tests (one edge, or two
at a vertex) and lays itself over the queried region only; both must give exactly GEOS's
``contains_xy`` (boundary points outside) on the hard cases: points on edges and vertices, a hair
off them, thin spikes narrower than a cell, holes, clockwise rings, invalid polygons, UTM-sized
coordinates.
"""

from __future__ import annotations

import numpy as np
import shapely
import shapely.affinity

from navsafe.pdms import map_context
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.point_in_polygon import (
    ASK_GEOS,
    CONVEX_VERTEX,
    ONE_EDGE,
    REFLEX_VERTEX,
    MembershipGrid,
    contains_masks,
)
from navsafe.pdms.states import MapLayer

ORIGIN = np.array([664_123.37, 3_997_401.91])  # nuPlan-like UTM coordinates


def _star(center, r_out, r_in, spikes, phase=0.0):
    a = phase + np.arange(2 * spikes) * np.pi / spikes
    r = np.where(np.arange(2 * spikes) % 2 == 0, r_out, r_in)
    return np.stack([center[0] + r * np.cos(a), center[1] + r * np.sin(a)], axis=1)


def _polygons() -> list[shapely.Polygon]:
    o = ORIGIN
    ring = o + np.array([[0.0, 0.0], [30.0, 0.0], [30.0, 12.0], [0.0, 12.0]])  # axis-aligned lane
    star_ccw = _star(o + [50.0, 8.0], 9.0, 3.5, 7)  # concave, counter-clockwise
    star_cw = _star(o + [75.0, 8.0], 8.0, 2.0, 5, 0.3)[::-1]  # concave, clockwise
    outer = _star(o + [20.0, 35.0], 14.0, 11.0, 12)
    hole_cw = _star(o + [20.0, 35.0], 6.0, 4.0, 6)[::-1]
    hole_ccw = _star(o + [20.0, 35.0], 1.6, 0.8, 3) + [8.5, 0.0]  # a second hole, counter-clockwise
    spike = o + np.array([[45.0, 25.0], [70.0, 25.05], [45.0, 25.12], [44.0, 26.0], [44.0, 24.0]])
    dup = o + np.array([[60.0, 30.0], [66.0, 30.0], [66.0, 30.0], [66.0, 36.0], [60.0, 36.0], [60.0, 30.0]])
    bowtie = o + np.array([[80.0, 25.0], [90.0, 35.0], [90.0, 25.0], [80.0, 35.0]])  # invalid
    polys = [shapely.Polygon(ring), shapely.Polygon(star_ccw), shapely.Polygon(star_cw),
             shapely.Polygon(outer, [hole_cw, hole_ccw]), shapely.Polygon(spike), shapely.Polygon(dup),
             shapely.Polygon(bowtie)]
    assert not polys[-1].is_valid and all(p.is_valid for p in polys[:-1])
    return polys


def _hard_points(polygons, rng) -> np.ndarray:
    """Uniform points plus vertices, edge points, and points a hair (1e-7 .. 1e-12 m) off edges."""
    lo = np.min([p.bounds[:2] for p in polygons], axis=0) - 3
    hi = np.max([p.bounds[2:] for p in polygons], axis=0) + 3
    pts = [rng.uniform(lo, hi, size=(150_000, 2))]
    for poly in polygons:
        for ring in [poly.exterior, *poly.interiors]:
            c = np.asarray(ring.coords)
            a, b = c[:-1], c[1:]
            pts.append(c)
            t = rng.uniform(0, 1, size=(len(a), 40, 1))
            on = a[:, None] + t * (b - a)[:, None]
            pts.append(on.reshape(-1, 2))
            d = b - a
            length = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-300)[:, None]
            normal = np.stack([-d[:, 1], d[:, 0]], axis=1) / length
            for eps in (1e-7, 1e-9, 1e-12):
                for sign in (1.0, -1.0):
                    pts.append((on + sign * eps * normal[:, None]).reshape(-1, 2))
    return np.concatenate(pts)


def test_local_boundary_tests_equal_geos_on_hard_polygons():
    rng = np.random.default_rng(11)
    polygons = _polygons()
    pts = _hard_points(polygons, rng)
    expected = contains_masks(polygons, pts[:, 0], pts[:, 1])
    for cell_m in (0.05, 0.125, 0.4):
        grid = MembershipGrid(polygons, cell_m=cell_m)
        np.testing.assert_array_equal(grid.masks(pts[:, 0], pts[:, 1]), expected, err_msg=f"cell {cell_m}")
        kinds = grid._pair_kind[grid._pair_poly < len(polygons) - 1]  # the valid polygons
        local = np.isin(kinds, [ONE_EDGE, CONVEX_VERTEX, REFLEX_VERTEX]).mean()
        assert local > 0.8, f"cell {cell_m}: only {local:.0%} of boundary cells have a local test"
        assert {CONVEX_VERTEX, REFLEX_VERTEX} <= set(np.unique(kinds).tolist())
        # the invalid polygon's boundary cells all ask GEOS
        assert (grid._pair_kind[grid._pair_poly == len(polygons) - 1] == ASK_GEOS).all()


def test_partial_grid_equals_geos_inside_and_outside_its_region():
    rng = np.random.default_rng(5)
    polygons = _polygons()
    pts = _hard_points(polygons, rng)
    expected = contains_masks(polygons, pts[:, 0], pts[:, 1])
    region = (ORIGIN[0] + 10.0, ORIGIN[1] - 5.0, ORIGIN[0] + 55.0, ORIGIN[1] + 30.0)
    grid = MembershipGrid(polygons, cell_m=0.1, region=region)
    assert not grid.full
    np.testing.assert_array_equal(grid.masks(pts[:, 0], pts[:, 1]), expected)
    far = np.array([[ORIGIN[0] - 500.0, ORIGIN[1]], [ORIGIN[0] + 5.0, ORIGIN[1] + 1.0]])
    np.testing.assert_array_equal(grid.covers(far[:, 0], far[:, 1]), [True, False])  # beyond all / off-grid


def _context(polygons) -> MapContext:
    return MapContext(polygon_ids=[str(i) for i in range(len(polygons))], polygon_types=[MapLayer.LANE] * len(polygons),
                      polygons=polygons, route_lane_ids=[], centerline=np.array([ORIGIN, ORIGIN + [1.0, 0.0]]))


def test_map_membership_keeps_its_grid_for_queries_in_the_hinted_region(monkeypatch):
    monkeypatch.setattr(map_context, "GRID_SHARE_MARGIN_M", 0.0)  # a grid over the hint only, not the map
    monkeypatch.setattr(map_context, "_SHARED_GRIDS", type(map_context._SHARED_GRIDS)())
    polygons = _polygons()[:6]
    ctx = MapContext(polygon_ids=[str(i) for i in range(6)], polygon_types=[MapLayer.LANE] * 6,
                     polygons=polygons, route_lane_ids=[], centerline=np.array([ORIGIN, ORIGIN + [1.0, 0.0]]))
    rng = np.random.default_rng(3)
    ctx.expect_membership_queries(ORIGIN[0], ORIGIN[1] - 2.0, ORIGIN[0] + 60.0, ORIGIN[1] + 20.0)
    first = rng.uniform(ORIGIN + [0.0, -2.0], ORIGIN + [30.0, 20.0], size=(60_000, 2))
    second = rng.uniform(ORIGIN + [30.0, -2.0], ORIGIN + [60.0, 20.0], size=(60_000, 2))
    beyond = rng.uniform(ORIGIN + [1000.0, 0.0], ORIGIN + [1100.0, 10.0], size=(60_000, 2))
    ctx.membership(first[:, 0], first[:, 1])
    grid = ctx.membership_grid
    assert grid is not None and not grid.full
    for pts in (second, beyond):
        got = ctx.membership(pts[:, 0], pts[:, 1])
        np.testing.assert_array_equal(got, contains_masks(polygons, pts[:, 0], pts[:, 1]))
    assert ctx.membership_grid is grid  # no rebuild: the hint covered the second, the third is beyond the map


def test_contexts_with_the_same_polygons_share_a_grid_and_answer_the_same(monkeypatch):
    """The tokens of a log carry the same map patch: the first context of a polygon set gets a grid over
    its hinted region; the second, whose region lies off it, one widened by GRID_SHARE_MARGIN_M, which
    serves the next context with equal polygons whose region lies on it; a context with other polygons,
    or a region off the grid, builds its own. Answers equal GEOS either way."""
    monkeypatch.setattr(map_context, "_SHARED_GRIDS", type(map_context._SHARED_GRIDS)())
    monkeypatch.setattr(map_context, "GRID_SHARE_MARGIN_M", 15.0)
    rng = np.random.default_rng(5)
    polygons = [shapely.Polygon(_star(ORIGIN + [40.0 * i, 0.0], 18.0, 9.0, 6)) for i in range(5)]  # 0..180 m wide

    def query(ctx, x0):
        ctx.expect_membership_queries(ORIGIN[0] + x0, ORIGIN[1] - 10.0, ORIGIN[0] + x0 + 20.0, ORIGIN[1] + 10.0)
        pts = rng.uniform(ORIGIN + [x0, -10.0], ORIGIN + [x0 + 20.0, 10.0], size=(50_000, 2))
        got = ctx.membership(pts[:, 0], pts[:, 1])
        np.testing.assert_array_equal(got, contains_masks(ctx.polygons, pts[:, 0], pts[:, 1]))
        return ctx.membership_grid

    tight = query(_context(polygons), 0.0)
    assert not tight.full
    first = query(_context(polygons), 4.0)  # the same polygons again, off the tight grid: a widened one
    assert first is not tight and first.region[2] - first.region[0] > tight.region[2] - tight.region[0] + 20.0
    assert query(_context([shapely.Polygon(p) for p in polygons]), 8.0) is first  # equal polygons, 8 m on
    assert query(_context(polygons), 80.0) is not first  # beyond the widened grid
    moved = [shapely.affinity.translate(polygons[0], 0.5, 0.0)] + polygons[1:]
    assert query(_context(moved), 0.0) is not first  # other polygons
    assert len(map_context._SHARED_GRIDS) == map_context.GRID_SHARED_MAX


def test_points_within_rounding_of_an_edge_go_to_geos():
    """Near the origin the float orientation of points rounded onto an edge has the wrong sign for
    about a third of them; the error bound must send every such point to GEOS."""
    rng = np.random.default_rng(0)
    a, b, c = np.array([0.1, 0.3]), np.array([50.7, 23.9]), np.array([-20.0, 40.0])
    polygons = [shapely.Polygon([a, b, c]), shapely.Polygon([a, c, [-30.0, -5.0]])]  # sharing edge a-c
    t = rng.uniform(0, 1, size=(60_000, 1))
    on_edges = np.concatenate([a + t * (b - a), a + t * (c - a), b + t * (c - b)])
    expected = contains_masks(polygons, on_edges[:, 0], on_edges[:, 1])
    d = b - a
    naive = d[0] * (on_edges[:60_000, 1] - a[1]) - d[1] * (on_edges[:60_000, 0] - a[0]) > 0
    assert (naive != expected[:60_000, 0].astype(bool)).mean() > 0.1  # the case is a hard one
    grid = MembershipGrid(polygons, cell_m=0.25)
    np.testing.assert_array_equal(grid.masks(on_edges[:, 0], on_edges[:, 1]), expected)
