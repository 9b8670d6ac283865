"""Exact point-in-polygon for many points: cell grids that answer most points with one gather.

``shapely.contains_xy`` (GEOS prepared geometry) costs ~0.1 us per point for the 500-vertex lane and
roadblock polygons of a map patch; at 8192 proposals x 41 steps x 5 points x P polygons that would
dominate scoring. The cells of a grid over a polygon's bounds are classified once:

* a cell is *boundary* if its closed, ``eps``-enlarged square may touch the polygon boundary (every
  edge is cut into pieces no longer than half a cell and each piece marks the cells its enlarged
  bounding box overlaps);
* every other cell lies entirely inside or entirely outside. Consecutive non-boundary cells of a row
  form a connected boundary-free region, so one exact ``contains_xy`` test of a cell centre per run
  labels the whole run.

A query point in an inside/outside cell takes that label (the point lies within ``eps`` of its
computed cell even after floating-point rounding, and the enlarged cell is on one side of the
boundary); points in boundary cells, and only those, go to ``contains_xy``. The answers are therefore
the same as ``contains_xy`` for every point: boundary points are outside, as in
``shapely.vectorized.contains``.

:class:`PolygonGrid` does this for one polygon; :class:`MembershipGrid` stacks all polygons of a map
patch on one shared grid as bit masks, so that one gather answers every polygon at once.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely

OUTSIDE, INSIDE, BOUNDARY = 0, 1, 2

#: Enlargement of every cell [m] when deciding whether it may touch the boundary.
CELL_EPS_M = 1e-6


def _rings(polygon: shapely.Polygon) -> list[np.ndarray]:
    return [np.asarray(polygon.exterior.coords)] + [np.asarray(r.coords) for r in polygon.interiors]


def classify_cells(polygon: shapely.Polygon, x0: float, y0: float, cell_m: float, nx: int, ny: int) -> np.ndarray:
    """``(ny, nx) uint8`` OUTSIDE / INSIDE / BOUNDARY labels of the cells ``[x0 + i h, x0 + (i+1) h) x ...``."""
    state = np.zeros((ny, nx), dtype=np.uint8)
    eps = CELL_EPS_M
    for ring in _rings(polygon):
        a = ring[:-1] - (x0, y0)
        b = ring[1:] - (x0, y0)
        length = np.hypot(*(b - a).T)
        pieces = np.maximum(1, np.ceil(length / (0.5 * cell_m)).astype(np.int64))
        edge = np.repeat(np.arange(len(a)), pieces)
        first = np.repeat(np.cumsum(pieces) - pieces, pieces)
        k = np.arange(len(edge)) - first
        d = b[edge] - a[edge]
        p0 = a[edge] + d * (k / pieces[edge])[:, None]
        p1 = a[edge] + d * ((k + 1) / pieces[edge])[:, None]
        lo = np.minimum(p0, p1) - eps
        hi = np.maximum(p0, p1) + eps
        ix0 = np.floor(lo[:, 0] / cell_m).astype(np.int64)
        iy0 = np.floor(lo[:, 1] / cell_m).astype(np.int64)
        ix1 = np.floor(hi[:, 0] / cell_m).astype(np.int64)
        iy1 = np.floor(hi[:, 1] / cell_m).astype(np.int64)
        span = int(max((ix1 - ix0).max(initial=0), (iy1 - iy0).max(initial=0)))
        for dx in range(span + 1):
            for dy in range(span + 1):
                ix = np.minimum(ix0 + dx, ix1)
                iy = np.minimum(iy0 + dy, iy1)
                ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
                state[iy[ok], ix[ok]] = BOUNDARY
    free = (state != BOUNDARY).ravel()
    start = free.copy()  # a run starts at a free cell whose left neighbour (same row) is not free
    start[1:] &= ~free[:-1]
    start[::nx] = free[::nx]
    starts = np.flatnonzero(start)
    if len(starts):
        iy, ix = np.divmod(starts, nx)
        inside = shapely.contains_xy(polygon, x0 + (ix + 0.5) * cell_m, y0 + (iy + 0.5) * cell_m)
        labels = np.where(inside, INSIDE, OUTSIDE).astype(np.uint8)
        # every cell from one run start to the next gets that run's label: right for the free cells (the
        # only ones written; the others in between are boundary cells), and far cheaper than a cumsum
        painted = np.full(len(free), BOUNDARY, dtype=np.uint8)
        painted[starts[0] :] = np.repeat(labels, np.diff(np.append(starts, len(free))))
        np.copyto(state.ravel(), painted, where=free)
    return state


def _cell_indices(x: np.ndarray, y: np.ndarray, x0: float, y0: float, cell_m: float, nx: int, ny: int):
    with np.errstate(invalid="ignore"):
        fx = np.floor((x - x0) / cell_m)
        fy = np.floor((y - y0) / cell_m)
    in_grid = (fx >= 0) & (fx < nx) & (fy >= 0) & (fy < ny)
    idx = np.flatnonzero(in_grid)
    return idx, fy[idx].astype(np.intp) * nx + fx[idx].astype(np.intp)


class PolygonGrid:
    """Inside / outside / boundary labels of the cells of a grid over one polygon."""

    def __init__(self, polygon: shapely.Polygon, cell_m: float = 0.25, max_cells: int = 400_000):
        self.polygon = shapely.Polygon(polygon)
        shapely.prepare(self.polygon)
        minx, miny, maxx, maxy = self.polygon.bounds
        cell = max(cell_m, float(np.sqrt(max((maxx - minx) * (maxy - miny), 1e-12) / max_cells)))
        self.cell_m = cell
        self.x0, self.y0 = minx - cell, miny - cell
        self.nx = int(np.ceil((maxx - minx) / cell)) + 3
        self.ny = int(np.ceil((maxy - miny) / cell)) + 3
        self.state = classify_cells(self.polygon, self.x0, self.y0, cell, self.nx, self.ny)

    def contains_xy(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``shapely.contains_xy(polygon, x, y)`` for 1-D arrays of points."""
        x = np.asarray(x, dtype=np.float64).ravel()
        y = np.asarray(y, dtype=np.float64).ravel()
        out = np.zeros(x.shape, dtype=bool)
        idx, cells = _cell_indices(x, y, self.x0, self.y0, self.cell_m, self.nx, self.ny)
        labels = self.state.ravel()[cells]
        out[idx] = labels == INSIDE
        unsure = idx[labels == BOUNDARY]
        if len(unsure):
            out[unsure] = shapely.contains_xy(self.polygon, x[unsure], y[unsure])
        return out


def contains_masks(polygons: Sequence[shapely.Polygon], x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """``(K, W) uint64`` bit masks: bit p of word p // 64 is ``contains_xy(polygons[p], x, y)``."""
    words = max(1, -(-len(polygons) // 64))
    out = np.zeros((len(x), 8 * words), dtype=np.uint8)
    if len(polygons) and len(x):
        geoms = np.empty(len(polygons), dtype=object)
        geoms[:] = list(polygons)
        x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        # only (polygon, point) pairs inside the polygon's bounding box (edges included) can be
        # 'contains' (most are not: a point lies in the boxes of a few polygons of the patch); those
        # go to GEOS in one call, the others are outside
        b = shapely.bounds(geoms)
        candidate = ((x[None, :] >= b[:, 0, None]) & (x[None, :] <= b[:, 2, None])
                     & (y[None, :] >= b[:, 1, None]) & (y[None, :] <= b[:, 3, None]))  # (P, K)
        inside = np.zeros(candidate.shape, dtype=bool)
        pi, ki = np.nonzero(candidate)
        if len(pi):
            inside[pi, ki] = shapely.contains_xy(geoms[pi], x[ki], y[ki])
        packed = np.packbits(inside.T, axis=1, bitorder="little")
        out[:, : packed.shape[1]] = packed
    return out.view("<u8").astype(np.uint64, copy=False)


#: Points per chunk of :meth:`MembershipGrid.masks`.
_MASK_CHUNK_POINTS = 1 << 15


class MembershipGrid:
    """All polygons of a map patch on one grid: per cell, bit masks of 'inside' and 'boundary'."""

    def __init__(self, polygons: Sequence[shapely.Polygon], cell_m: float = 0.125, max_cells: int = 1_500_000):
        """``cell_m``: the finest cell [m]; coarser where the patch needs more than ``max_cells`` cells.

        Points in boundary cells go to GEOS, so the cell size trades memory (``2 * 8 * W`` bytes per
        cell) for query time: for a 95 m x 100 m patch of 7 polygons, 0.125 m cells (9 MiB) send half
        as many points to GEOS as 0.25 m cells (2 MiB), and build in ~13 ms.
        """
        self.polygons = list(polygons)
        bounds = np.array([p.bounds for p in self.polygons]) if self.polygons else np.zeros((1, 4))
        minx, miny = bounds[:, 0].min(), bounds[:, 1].min()
        maxx, maxy = bounds[:, 2].max(), bounds[:, 3].max()
        cell = max(cell_m, float(np.sqrt(max((maxx - minx) * (maxy - miny), 1e-12) / max_cells)))
        self.cell_m = cell
        self.x0, self.y0 = minx - cell, miny - cell
        self.nx = int(np.ceil((maxx - minx) / cell)) + 3
        self.ny = int(np.ceil((maxy - miny) / cell)) + 3
        self.words = max(1, -(-len(self.polygons) // 64))
        inside = np.zeros((self.ny, self.nx, self.words), dtype=np.uint64)
        boundary = np.zeros((self.ny, self.nx, self.words), dtype=np.uint64)
        for p, poly in enumerate(self.polygons):
            px0, py0, px1, py1 = poly.bounds
            ix0 = max(0, int(np.floor((px0 - self.x0) / cell)) - 1)
            iy0 = max(0, int(np.floor((py0 - self.y0) / cell)) - 1)
            ix1 = min(self.nx, int(np.floor((px1 - self.x0) / cell)) + 2)
            iy1 = min(self.ny, int(np.floor((py1 - self.y0) / cell)) + 2)
            state = classify_cells(poly, self.x0 + ix0 * cell, self.y0 + iy0 * cell, cell, ix1 - ix0, iy1 - iy0)
            bit = np.uint64(1) << np.uint64(p % 64)
            word = p // 64
            inside[iy0:iy1, ix0:ix1, word][state == INSIDE] |= bit
            boundary[iy0:iy1, ix0:ix1, word][state == BOUNDARY] |= bit
        self.inside = inside.reshape(-1, self.words)
        self.boundary = boundary.reshape(-1, self.words)

    def masks(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Exact :func:`contains_masks` of all polygons for 1-D arrays of points.

        Points off the grid are clamped to its border cells: those lie outside every polygon's bounds
        (the grid has a margin of one cell), so their labels are OUTSIDE, or BOUNDARY (then GEOS
        decides), both right for a point further out.
        """
        x = np.asarray(x, dtype=np.float64).ravel()
        y = np.asarray(y, dtype=np.float64).ravel()
        with np.errstate(invalid="ignore", over="ignore"):
            finite = np.isfinite(x.sum()) and np.isfinite(y.sum())
        if not finite:
            return self._masks_nonfinite(x, y)
        out = np.empty((len(x), self.words), dtype=np.uint64)
        unsure_points, unsure_bits = [], []
        # chunks of points: the temporaries stay in cache (and are reused instead of freshly mapped)
        for start in range(0, len(x), _MASK_CHUNK_POINTS):
            stop = min(start + _MASK_CHUNK_POINTS, len(x))
            fx = np.subtract(x[start:stop], self.x0)
            fx /= self.cell_m
            np.floor(fx, out=fx)
            fy = np.subtract(y[start:stop], self.y0)
            fy /= self.cell_m
            np.floor(fy, out=fy)
            np.clip(fx, 0, self.nx - 1, out=fx)
            np.clip(fy, 0, self.ny - 1, out=fy)
            fy *= self.nx
            fy += fx  # integers below 2**53: exact
            cells = fy.astype(np.intp)
            np.take(self.inside, cells, axis=0, out=out[start:stop])
            bits = self.boundary[cells]
            rows = np.flatnonzero(bits.any(axis=1)) if self.words > 1 else np.flatnonzero(bits[:, 0])
            unsure_points.append(rows + start)
            unsure_bits.append(bits[rows])
        if unsure_points:
            self._resolve_points(out, np.concatenate(unsure_points), np.concatenate(unsure_bits), x, y)
        return out

    def _masks_nonfinite(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """:meth:`masks` for inputs with non-finite coordinates (those are sent to GEOS)."""
        out = np.zeros((len(x), self.words), dtype=np.uint64)
        idx, cells = _cell_indices(x, y, self.x0, self.y0, self.cell_m, self.nx, self.ny)
        out[idx] = self.inside[cells]
        outside = np.ones(len(x), dtype=bool)
        outside[idx] = False
        rest = np.flatnonzero(outside)  # off the grid: ask GEOS for every polygon
        if len(rest):
            out[rest] = contains_masks(self.polygons, x[rest], y[rest])
        self._resolve_boundary(out, self.boundary[cells], idx, x, y)
        return out

    def _resolve_boundary(self, out: np.ndarray, unsure_bits: np.ndarray, idx: np.ndarray, x: np.ndarray,
                          y: np.ndarray) -> None:
        """Ask GEOS, per polygon, for the points ``idx`` whose cell is a boundary cell of that polygon."""
        rows = np.flatnonzero(unsure_bits.any(axis=1)) if self.words > 1 else np.flatnonzero(unsure_bits[:, 0])
        self._resolve_points(out, idx[rows], unsure_bits[rows], x, y)

    def _resolve_points(self, out: np.ndarray, points: np.ndarray, bits: np.ndarray, x: np.ndarray,
                        y: np.ndarray) -> None:
        """Ask GEOS, per polygon, for the ``points`` (indices into x, y and out) whose ``(U, W)`` bits are set."""
        if len(points) == 0:
            return
        unpacked = np.unpackbits(bits.view(np.uint8), axis=1, bitorder="little")  # (U, 64 W)
        for p in np.flatnonzero(unpacked[:, : len(self.polygons)].any(axis=0)):
            pts = points[unpacked[:, p].astype(bool)]
            inside = shapely.contains_xy(self.polygons[p], x[pts], y[pts])
            word, bit = p // 64, np.uint64(1) << np.uint64(p % 64)
            out[pts[inside], word] |= bit
