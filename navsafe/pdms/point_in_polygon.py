"""Exact point-in-polygon for many points: a cell grid that answers most points with one gather.

``shapely.contains_xy`` (GEOS prepared geometry) costs ~0.1 us per point for the 500-vertex lane and
roadblock polygons of a map patch; at 8192 proposals x 41 steps x 5 points that dominates scoring.
:class:`PolygonGrid` classifies the cells of a grid over a polygon's bounds once:

* a cell is *boundary* if its closed, ``eps``-enlarged square may touch the polygon boundary (every
  edge is cut into pieces no longer than half a cell and each piece marks the cells its enlarged
  bounding box overlaps);
* every other cell lies entirely inside or entirely outside. Consecutive non-boundary cells of a row
  form a connected boundary-free region, so one exact ``contains_xy`` test of a cell centre per run
  labels the whole run.

A query point in an inside/outside cell takes that label (the point lies within ``eps`` of its
computed cell even after floating-point rounding, and the enlarged cell is on one side of the
boundary); points in boundary cells, and only those, go to ``contains_xy``. The answer is therefore
the same as ``contains_xy`` for every point: boundary points are outside, as in
``shapely.vectorized.contains``.
"""

from __future__ import annotations

import numpy as np
import shapely

OUTSIDE, INSIDE, BOUNDARY = 0, 1, 2

#: Enlargement of every cell [m] when deciding whether it may touch the boundary.
CELL_EPS_M = 1e-6


class PolygonGrid:
    """Inside / outside / boundary labels of the cells of a grid over one polygon."""

    def __init__(self, polygon: shapely.Polygon, cell_m: float = 0.25, max_cells: int = 400_000):
        self.polygon = shapely.Polygon(polygon)
        shapely.prepare(self.polygon)
        minx, miny, maxx, maxy = self.polygon.bounds
        width, height = maxx - minx, maxy - miny
        cell = max(cell_m, float(np.sqrt(max(width * height, 1e-12) / max_cells)))
        self.cell_m = cell
        self.x0, self.y0 = minx - cell, miny - cell
        self.nx = int(np.ceil(width / cell)) + 3
        self.ny = int(np.ceil(height / cell)) + 3
        state = np.zeros((self.ny, self.nx), dtype=np.uint8)
        self._mark_boundary(state)
        self._label_runs(state)
        self.state = state

    def _rings(self) -> list[np.ndarray]:
        rings = [np.asarray(self.polygon.exterior.coords)]
        rings += [np.asarray(r.coords) for r in self.polygon.interiors]
        return rings

    def _mark_boundary(self, state: np.ndarray) -> None:
        cell = self.cell_m
        eps = CELL_EPS_M
        for ring in self._rings():
            a = ring[:-1] - (self.x0, self.y0)
            b = ring[1:] - (self.x0, self.y0)
            length = np.hypot(*(b - a).T)
            pieces = np.maximum(1, np.ceil(length / (0.5 * cell)).astype(np.int64))
            edge = np.repeat(np.arange(len(a)), pieces)
            first = np.repeat(np.cumsum(pieces) - pieces, pieces)
            k = np.arange(len(edge)) - first
            frac0 = k / pieces[edge]
            frac1 = (k + 1) / pieces[edge]
            d = b[edge] - a[edge]
            p0 = a[edge] + d * frac0[:, None]
            p1 = a[edge] + d * frac1[:, None]
            lo = np.minimum(p0, p1) - eps
            hi = np.maximum(p0, p1) + eps
            ix0 = np.floor(lo[:, 0] / cell).astype(np.int64)
            iy0 = np.floor(lo[:, 1] / cell).astype(np.int64)
            ix1 = np.floor(hi[:, 0] / cell).astype(np.int64)
            iy1 = np.floor(hi[:, 1] / cell).astype(np.int64)
            # pieces span at most two cells per axis, but be safe for any span
            span = int(max((ix1 - ix0).max(initial=0), (iy1 - iy0).max(initial=0)))
            for dx in range(span + 1):
                for dy in range(span + 1):
                    ix = np.minimum(ix0 + dx, ix1)
                    iy = np.minimum(iy0 + dy, iy1)
                    ok = (ix >= 0) & (ix < self.nx) & (iy >= 0) & (iy < self.ny)
                    state[iy[ok], ix[ok]] = BOUNDARY

    def _label_runs(self, state: np.ndarray) -> None:
        free = state != BOUNDARY
        flat = free.ravel()
        # a run starts at a free cell whose left neighbour (same row) is not free
        start = flat.copy()
        start[1:] &= ~flat[:-1]
        start[:: self.nx] = flat[:: self.nx]
        run_id = np.cumsum(start) - 1
        starts = np.flatnonzero(start)
        if len(starts) == 0:
            return
        iy, ix = np.divmod(starts, self.nx)
        cx = self.x0 + (ix + 0.5) * self.cell_m
        cy = self.y0 + (iy + 0.5) * self.cell_m
        inside = shapely.contains_xy(self.polygon, cx, cy)
        labels = np.where(inside, INSIDE, OUTSIDE).astype(np.uint8)
        out = state.ravel()
        out[flat] = labels[run_id[flat]]

    def contains_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``shapely.contains_xy(polygon, x, y)`` for arrays of points."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            fx = np.floor((x - self.x0) / self.cell_m)
            fy = np.floor((y - self.y0) / self.cell_m)
        in_grid = (fx >= 0) & (fx < self.nx) & (fy >= 0) & (fy < self.ny)
        out = np.zeros(x.shape, dtype=bool)
        idx = np.flatnonzero(in_grid)
        if len(idx) == 0:
            return out
        labels = self.state[fy.ravel()[idx].astype(np.intp), fx.ravel()[idx].astype(np.intp)]
        flat_out = out.ravel()
        flat_out[idx] = labels == INSIDE
        unsure = idx[labels == BOUNDARY]
        if len(unsure):
            flat_out[unsure] = shapely.contains_xy(self.polygon, x.ravel()[unsure], y.ravel()[unsure])
        return out
