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

:class:`MembershipGrid` goes one step further for the points in boundary cells (near lane edges,
where an ego's corners spend much of their time): it lists which edges of the polygon come within
``2 eps`` of each boundary cell. Where that is one edge crossing the cell, or two consecutive edges
both crossing it (a vertex), the cell is split by that chord (wedge) into an inside and an outside
part, and an exactly signed orientation test (a float determinant with a forward error bound far
above Shewchuk's, else GEOS) answers the point; only points in cells with more edges, within
rounding of an edge, or in invalid polygons go to GEOS. Cells whose listed edges all miss them
become inside/outside cells.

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


def _piece_cells(a: np.ndarray, b: np.ndarray, edges: np.ndarray, cell_m: float, eps: float, nx: int,
                 ny: int) -> tuple[np.ndarray, np.ndarray]:
    """Candidate (cell, edge) pairs of an ``(ny, nx)`` grid of ``cell_m`` cells from the origin.

    Each edge ``a[e] -> b[e]`` (local coordinates, ``e`` in ``edges``) is cut into pieces no longer
    than half a cell; a piece lists every cell its bounding box, enlarged by ``eps``, overlaps.
    Returns the flat cell indices and the edge of each, with repeats.
    """
    length = np.hypot(*(b[edges] - a[edges]).T)
    pieces = np.maximum(1, np.ceil(length / (0.5 * cell_m)).astype(np.int64))
    edge = np.repeat(edges, pieces)
    k = np.arange(len(edge)) - np.repeat(np.cumsum(pieces) - pieces, pieces)
    count = np.repeat(pieces, pieces)
    d = b[edge] - a[edge]
    p0 = a[edge] + d * (k / count)[:, None]
    p1 = a[edge] + d * ((k + 1) / count)[:, None]
    lo = np.minimum(p0, p1) - eps
    hi = np.maximum(p0, p1) + eps
    ix0 = np.floor(lo[:, 0] / cell_m).astype(np.int64)
    iy0 = np.floor(lo[:, 1] / cell_m).astype(np.int64)
    ix1 = np.floor(hi[:, 0] / cell_m).astype(np.int64)
    iy1 = np.floor(hi[:, 1] / cell_m).astype(np.int64)
    span = int(max((ix1 - ix0).max(initial=0), (iy1 - iy0).max(initial=0)))
    cell_list, edge_list = [], []
    for dx in range(span + 1):
        for dy in range(span + 1):
            ix = np.minimum(ix0 + dx, ix1)
            iy = np.minimum(iy0 + dy, iy1)
            ok = (ix >= 0) & (ix < nx) & (iy >= 0) & (iy < ny)
            cell_list.append(iy[ok] * nx + ix[ok])
            edge_list.append(edge[ok])
    return np.concatenate(cell_list), np.concatenate(edge_list)


def classify_cells(polygon: shapely.Polygon, x0: float, y0: float, cell_m: float, nx: int, ny: int) -> np.ndarray:
    """``(ny, nx) uint8`` OUTSIDE / INSIDE / BOUNDARY labels of the cells ``[x0 + i h, x0 + (i+1) h) x ...``."""
    state = np.zeros((ny, nx), dtype=np.uint8)
    for ring in _rings(polygon):
        a = ring[:-1] - (x0, y0)
        b = ring[1:] - (x0, y0)
        cells, _ = _piece_cells(a, b, np.arange(len(a)), cell_m, CELL_EPS_M, nx, ny)
        state.ravel()[cells] = BOUNDARY
    _label_free_runs(polygon, state, x0, y0, cell_m)
    return state


def _label_free_runs(polygon: shapely.Polygon, state: np.ndarray, x0: float, y0: float, cell_m: float) -> None:
    """Label the non-BOUNDARY cells of ``state (ny, nx)`` in place, one GEOS test per run of a row."""
    nx = state.shape[1]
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


#: Kinds of a boundary (cell, polygon) pair in :class:`MembershipGrid`: ask GEOS; left of one edge;
#: left of both edges at a convex vertex; left of either at a reflex vertex (interior on the left).
ASK_GEOS, ONE_EDGE, CONVEX_VERTEX, REFLEX_VERTEX = 0, 1, 2, 3

#: Relative forward-error bound of the float orientation determinant (Shewchuk's orient2d bound is
#: 3.3e-16 of the summed magnitudes; this leaves four orders of magnitude of room).
ORIENT_REL_ERR = 1e-12


def _segments_meet_boxes(ax, ay, dx, dy, xlo, ylo, xhi, yhi) -> np.ndarray:
    """Liang-Barsky: does segment ``a + t d, t in [0, 1]`` meet the closed box? All ``(K,)`` arrays."""
    t0 = np.zeros(len(ax))
    t1 = np.ones(len(ax))
    with np.errstate(divide="ignore", invalid="ignore"):
        for start, step, lo, hi in ((ax, dx, xlo, xhi), (ay, dy, ylo, yhi)):
            ta = (lo - start) / step
            tb = (hi - start) / step
            enter, leave = np.minimum(ta, tb), np.maximum(ta, tb)
            flat = step == 0.0
            if flat.any():
                in_slab = (start >= lo) & (start <= hi)
                enter = np.where(flat, np.where(in_slab, -np.inf, np.inf), enter)
                leave = np.where(flat, np.where(in_slab, np.inf, -np.inf), leave)
            np.maximum(t0, enter, out=t0)
            np.minimum(t1, leave, out=t1)
    return t0 <= t1


def _orientation(lines: np.ndarray, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Side of ``(K,)`` points against ``(K, 4)`` lines ``(ax, ay, dx, dy)``: (left, sure).

    ``left`` is the sign of ``dx (py - ay) - dy (px - ax)`` (> 0: strictly left); ``sure`` where its
    magnitude exceeds :data:`ORIENT_REL_ERR` times the magnitudes of the two products, so that the
    sign is the exact one for these doubles (what GEOS's robust predicate returns).
    """
    t1 = lines[:, 2] * (py - lines[:, 1])
    t2 = lines[:, 3] * (px - lines[:, 0])
    det = t1 - t2
    bound = np.abs(t1)
    bound += np.abs(t2)
    bound *= ORIENT_REL_ERR
    return det > 0.0, np.abs(det) > bound


def popcount(words: np.ndarray) -> np.ndarray:
    """Set bits per element of a uint64 array."""
    if hasattr(np, "bitwise_count"):
        return np.bitwise_count(words)
    return np.unpackbits(words[..., None].view(np.uint8), axis=-1).sum(axis=-1)


class _EdgeScratch:
    """Per-cell work arrays of :func:`local_cell_tests`, reused across the polygons of a grid (only the
    listed cells are touched and reset, so a polygon costs its edges, not its bounding box)."""

    def __init__(self, size: int):
        # zeros (pages mapped lazily, only where written): 'after' holds 1 + the largest listed edge,
        # 'before' holds E - the smallest, both 0 where none
        self.after = np.zeros(size, dtype=np.int32)
        self.before = np.zeros(size, dtype=np.int32)
        self.stamp = np.zeros(size, dtype=np.int32)


def local_cell_tests(polygon: shapely.Polygon, x0: float, y0: float, cell_m: float, nx: int, ny: int,
                     scratch: _EdgeScratch | None = None):
    """:func:`classify_cells` plus, per remaining boundary cell, an exact local test.

    Every edge of the polygon is cut into pieces no longer than half a cell; the pieces' boxes,
    enlarged by ``2 eps``, list the (cell, edge) candidates, and per cell the smallest and largest
    candidate edge index are kept. A cell whose candidates are one edge, or two consecutive edges of
    one ring, is tested exactly (Liang-Barsky against the cell, where the float error is far below
    ``eps``): an edge that surely meets the cell is a chord of the ``eps``-enlarged cell (its ends lie
    on edges that come nowhere near it), an edge that surely misses the ``2 eps``-enlarged cell is
    dropped. Chord cells get :data:`ONE_EDGE` / :data:`CONVEX_VERTEX` / :data:`REFLEX_VERTEX` tests
    with the lines oriented so that the interior is on their left; cells left with no edge become
    inside/outside cells; everything else, and every cell of an invalid polygon, is :data:`ASK_GEOS`.

    ``scratch``: work arrays of at least ``nx * ny`` cells to reuse (allocated when absent).

    Returns:
        ``state (ny, nx) uint8`` as :func:`classify_cells`, and for the BOUNDARY cells in row-major
        order: ``kinds (B,) uint8``, ``first (B, 4)`` and ``second (B, 4)`` float64 lines
        ``(ax, ay, dx, dy)`` in the polygon's own (global) coordinates (``second`` repeats ``first``
        for :data:`ONE_EDGE`; zeros for :data:`ASK_GEOS`).
    """
    eps = 2.0 * CELL_EPS_M
    rings = _rings(polygon)
    starts = np.concatenate([r[:-1] for r in rings])  # (E, 2) global
    ends = np.concatenate([r[1:] for r in rings])
    ring_of = np.repeat(np.arange(len(rings)), [len(r) - 1 for r in rings])
    a = starts - (x0, y0)
    b = ends - (x0, y0)
    # only edges whose box comes near the cells are cut (a grid laid over part of a big polygon)
    reach = cell_m + eps
    near = np.flatnonzero((np.maximum(a[:, 0], b[:, 0]) >= -reach) & (np.minimum(a[:, 0], b[:, 0]) <= nx * cell_m + reach)
                          & (np.maximum(a[:, 1], b[:, 1]) >= -reach) & (np.minimum(a[:, 1], b[:, 1]) <= ny * cell_m + reach))
    cand_cells, cand_edges = _piece_cells(a, b, near, cell_m, eps, nx, ny)
    num_edges = len(a)
    if scratch is None or len(scratch.after) < nx * ny:
        scratch = _EdgeScratch(nx * ny)
    after, before, stamp = scratch.after, scratch.before, scratch.stamp
    edges32 = cand_edges.astype(np.int32)
    np.maximum.at(after, cand_cells, edges32 + 1)
    np.maximum.at(before, cand_cells, num_edges - edges32)
    # one representative per listed cell: whichever write to stamp won, exactly one candidate reads it back
    order = np.arange(len(cand_cells), dtype=np.int32)
    stamp[cand_cells] = order
    marked = np.sort(cand_cells[stamp[cand_cells] == order])
    lo_e = num_edges - before[marked].astype(np.int64)
    hi_e = after[marked].astype(np.int64) - 1
    after[marked] = 0  # leave the scratch as found
    before[marked] = 0
    kinds = np.full(len(marked), ASK_GEOS, dtype=np.uint8)
    keep = np.ones(len(marked), dtype=bool)  # still a boundary cell
    line_a = np.zeros((len(marked), 4))
    line_b = np.zeros((len(marked), 4))
    valid = bool(shapely.is_valid(polygon))
    if valid and len(marked):
        # interior on the left of an edge: exterior ring counter-clockwise, or a clockwise hole
        ccw = np.array([bool(shapely.is_ccw(shapely.linearrings(r))) for r in rings])
        left = np.where(np.arange(len(rings)) == 0, ccw, ~ccw)[ring_of]  # (E,)
        sign = np.where(left, 1.0, -1.0)
        oriented = np.where(left[:, None], np.hstack([starts, ends - starts]), np.hstack([ends, starts - ends]))
        single = lo_e == hi_e
        pair = (hi_e == lo_e + 1) & (ring_of[np.minimum(hi_e, num_edges - 1)] == ring_of[np.minimum(lo_e, num_edges - 1)])
        cand = np.flatnonzero(single | pair)
        iy_c, ix_c = np.divmod(marked[cand], nx)
        bx0, by0 = ix_c * cell_m, iy_c * cell_m

        def meets(e: np.ndarray, grow: float) -> np.ndarray:
            return _segments_meet_boxes(a[e, 0], a[e, 1], b[e, 0] - a[e, 0], b[e, 1] - a[e, 1],
                                        bx0 - grow, by0 - grow, bx0 + cell_m + grow, by0 + cell_m + grow)

        e1, e2 = lo_e[cand], hi_e[cand]
        sure1, sure2 = meets(e1, 0.0), meets(e2, 0.0)  # surely meets the eps-enlarged cell
        gone1, gone2 = ~meets(e1, eps), ~meets(e2, eps)  # surely misses it (and the 2 eps-enlarged one)
        is_pair = pair[cand]
        one = np.where(is_pair, (sure1 & gone2) | (sure2 & gone1), sure1)
        only = np.where(sure1, e1, e2)
        both = is_pair & sure1 & sure2
        empty = np.where(is_pair, gone1 & gone2, gone1)
        rows = cand[one]
        kinds[rows] = ONE_EDGE
        line_a[rows] = oriented[only[one]]
        line_b[rows] = line_a[rows]
        rows, w1, w2 = cand[both], e1[both], e2[both]
        # traversal with the interior on the left: w1 then w2 where the ring is so oriented, else reversed
        d1, d2 = ends[w1] - starts[w1], ends[w2] - starts[w2]
        turn = sign[w1] * (d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0])
        kinds[rows] = np.where(turn > 0.0, CONVEX_VERTEX, REFLEX_VERTEX)
        line_a[rows] = oriented[w1]
        line_b[rows] = oriented[w2]
        keep[cand[empty]] = False
    boundary_cells = marked[keep]
    state = np.zeros((ny, nx), dtype=np.uint8)
    state.ravel()[boundary_cells] = BOUNDARY
    _label_free_runs(polygon, state, x0, y0, cell_m)
    return state, kinds[keep], line_a[keep], line_b[keep]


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

    def __init__(self, polygons: Sequence[shapely.Polygon], cell_m: float = 0.125, max_cells: int = 1_500_000,
                 region: tuple[float, float, float, float] | None = None):
        """``cell_m``: the finest cell [m]; coarser where the grid needs more than ``max_cells`` cells.

        ``region``: ``(xmin, ymin, xmax, ymax)`` where the queries are expected; the grid covers only
        its overlap with the polygons (a map patch is often ten times the area an ego's proposals
        reach), and points outside the grid go to GEOS. ``None``: all the polygons.

        The cell size trades memory (``2 * 8 * W`` bytes per cell) and build time for query time
        (points in boundary cells need a local test or GEOS).
        """
        self.polygons = list(polygons)
        bounds = np.array([p.bounds for p in self.polygons]) if self.polygons else np.zeros((1, 4))
        minx, miny = bounds[:, 0].min(), bounds[:, 1].min()
        maxx, maxy = bounds[:, 2].max(), bounds[:, 3].max()
        #: the grid holds every polygon, so points off it are outside all of them
        self.full = True
        #: bounds of all the polygons: a point beyond them is in none
        self.polygon_bounds = (float(minx), float(miny), float(maxx), float(maxy))
        if region is not None:
            rx0, ry0, rx1, ry1 = (float(v) for v in region)
            if rx0 > minx or ry0 > miny or rx1 < maxx or ry1 < maxy:
                self.full = False
                minx, miny, maxx, maxy = max(minx, rx0), max(miny, ry0), min(maxx, rx1), min(maxy, ry1)
                if not (minx < maxx and miny < maxy):  # no overlap: a one-cell grid, every point to GEOS
                    minx, miny = rx0, ry0
                    maxx, maxy = rx0 + cell_m, ry0 + cell_m
        self.region = (float(minx), float(miny), float(maxx), float(maxy))
        cell = max(cell_m, float(np.sqrt(max((maxx - minx) * (maxy - miny), 1e-12) / max_cells)))
        self.cell_m = cell
        self.x0, self.y0 = minx - cell, miny - cell
        self.nx = int(np.ceil((maxx - minx) / cell)) + 3
        self.ny = int(np.ceil((maxy - miny) / cell)) + 3
        self.words = max(1, -(-len(self.polygons) // 64))
        # per cell, the 'inside' words then the 'boundary' words: one gather answers both
        cell_bits = np.zeros((self.ny, self.nx, 2, self.words), dtype=np.uint64)
        inside, boundary = cell_bits[:, :, 0], cell_bits[:, :, 1]
        cells, polys, kinds, firsts, seconds = [], [], [], [], []
        scratch = _EdgeScratch(self.nx * self.ny)
        for p, poly in enumerate(self.polygons):
            px0, py0, px1, py1 = poly.bounds
            ix0 = max(0, int(np.floor((px0 - self.x0) / cell)) - 1)
            iy0 = max(0, int(np.floor((py0 - self.y0) / cell)) - 1)
            ix1 = min(self.nx, int(np.floor((px1 - self.x0) / cell)) + 2)
            iy1 = min(self.ny, int(np.floor((py1 - self.y0) / cell)) + 2)
            if ix1 <= ix0 or iy1 <= iy0:  # beside a partial grid: contains none of its points
                continue
            state, kind, first, second = local_cell_tests(poly, self.x0 + ix0 * cell, self.y0 + iy0 * cell, cell,
                                                          ix1 - ix0, iy1 - iy0, scratch)
            shift = np.uint64(p % 64)
            word = p // 64
            for grid, label in ((inside, INSIDE), (boundary, BOUNDARY)):
                view = grid[iy0:iy1, ix0:ix1, word]
                # OR the polygon's bit into the cells of this label (a shifted 0/1 array: several times
                # faster than ufunc ``where=``)
                view |= np.left_shift((state == label).view(np.uint8), shift, dtype=np.uint64)
            ly, lx = np.divmod(np.flatnonzero(state.ravel() == BOUNDARY), ix1 - ix0)  # row-major, as kind
            cells.append((ly + iy0) * self.nx + (lx + ix0))
            polys.append(np.full(len(ly), p, dtype=np.int64))
            kinds.append(kind)
            firsts.append(first)
            seconds.append(second)
        self._cell_bits = cell_bits.reshape(-1, 2, self.words)
        self.inside = self._cell_bits[:, 0]
        self.boundary = self._cell_bits[:, 1]
        # the boundary (cell, polygon) pairs, ordered by cell then polygon (= bit order), and where each
        # cell's run starts: the k-th set boundary bit of a cell is its k-th pair
        cell_of = np.concatenate(cells) if cells else np.zeros(0, dtype=np.int64)
        order = np.argsort(cell_of, kind="stable")
        self._pair_poly = np.concatenate(polys)[order] if cells else np.zeros(0, dtype=np.int64)
        self._pair_kind = np.concatenate(kinds)[order] if cells else np.zeros(0, dtype=np.uint8)
        self._pair_first = np.concatenate(firsts)[order] if cells else np.zeros((0, 4))
        self._pair_second = np.concatenate(seconds)[order] if cells else np.zeros((0, 4))
        self._pair_bit = np.left_shift(np.uint64(1), (self._pair_poly % 64).astype(np.uint64))
        # index of each boundary cell's first pair (its count is the popcount of its boundary bits);
        # zeros elsewhere, never read there (and, from np.zeros, never touched: pages map on write)
        self._pair_start = np.zeros(self.nx * self.ny, dtype=np.int32 if len(cell_of) < 2**31 else np.int64)
        sorted_cells = cell_of[order]
        if len(sorted_cells):
            new_cell = np.flatnonzero(np.diff(sorted_cells)) + 1
            firsts_at = np.concatenate([[0], new_cell])
            self._pair_start[sorted_cells[firsts_at]] = firsts_at

    def masks(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Exact :func:`contains_masks` of all polygons for 1-D arrays of points.

        Points off a full grid are clamped to its border cells: those lie outside every polygon's
        bounds (the grid has a margin of one cell), so their labels are OUTSIDE, or BOUNDARY (then the
        local test or GEOS decides), both right for a point further out. Off a partial grid (one laid
        over a ``region``) they go to GEOS.
        """
        x = np.asarray(x, dtype=np.float64).ravel()
        y = np.asarray(y, dtype=np.float64).ravel()
        with np.errstate(invalid="ignore", over="ignore"):
            finite = np.isfinite(x.sum()) and np.isfinite(y.sum())
        if not finite:
            return self._masks_nonfinite(x, y)
        out = np.empty((len(x), self.words), dtype=np.uint64)
        unsure_points, unsure_cells, unsure_bits, off_points = [], [], [], []
        # chunks of points: the temporaries stay in cache (and are reused instead of freshly mapped)
        for start in range(0, len(x), _MASK_CHUNK_POINTS):
            stop = min(start + _MASK_CHUNK_POINTS, len(x))
            fx = np.subtract(x[start:stop], self.x0)
            fx /= self.cell_m
            np.floor(fx, out=fx)
            fy = np.subtract(y[start:stop], self.y0)
            fy /= self.cell_m
            np.floor(fy, out=fy)
            # (four reductions decide the common case, every point of the chunk on the grid)
            if not (fx.min() >= 0 and fx.max() <= self.nx - 1 and fy.min() >= 0 and fy.max() <= self.ny - 1):
                if not self.full:
                    off = (fx < 0) | (fx > self.nx - 1) | (fy < 0) | (fy > self.ny - 1)
                    off_points.append(np.flatnonzero(off) + start)
                np.clip(fx, 0, self.nx - 1, out=fx)
                np.clip(fy, 0, self.ny - 1, out=fy)
            fy *= self.nx
            fy += fx  # integers below 2**53: exact
            cells = fy.astype(np.intp)
            both = np.take(self._cell_bits, cells, axis=0)  # (K, 2, W)
            out[start:stop] = both[:, 0]
            bits = both[:, 1]
            # (flatnonzero of a bool array: several times faster than of the strided uint64 column)
            rows = np.flatnonzero(bits.any(axis=1) if self.words > 1 else bits[:, 0] != 0)
            unsure_points.append(rows + start)
            unsure_cells.append(cells[rows])
            unsure_bits.append(bits[rows])
        if unsure_points:
            self._resolve_local(out, np.concatenate(unsure_points), np.concatenate(unsure_cells),
                                np.concatenate(unsure_bits), x, y)
        if off_points:  # outside a partial grid: the clamped cell says nothing
            rest = np.concatenate(off_points)
            bx0, by0, bx1, by1 = self.polygon_bounds
            px, py = x[rest], y[rest]
            near = (px >= bx0) & (px <= bx1) & (py >= by0) & (py <= by1)
            out[rest[~near]] = 0  # beyond every polygon's bounds: in none
            ask = rest[near]
            if len(ask):  # ask GEOS for every polygon
                out[ask] = contains_masks(self.polygons, x[ask], y[ask])
        return out

    def covers_box(self, xmin: float, ymin: float, xmax: float, ymax: float) -> bool:
        """The whole box lies on the grid (so :meth:`covers` holds for every point in it)."""
        if self.full:
            return True
        return bool(self.x0 <= xmin and xmax < self.x0 + self.nx * self.cell_m
                    and self.y0 <= ymin and ymax < self.y0 + self.ny * self.cell_m)

    def answers_box(self, xmin: float, ymin: float, xmax: float, ymax: float) -> bool:
        """Every point of the box is answered without GEOS (:meth:`covers`): its part within the
        polygons' bounds lies on the grid."""
        bx0, by0, bx1, by1 = self.polygon_bounds
        xmin, ymin, xmax, ymax = max(xmin, bx0), max(ymin, by0), min(xmax, bx1), min(ymax, by1)
        if not (xmin <= xmax and ymin <= ymax):
            return True
        return self.covers_box(xmin, ymin, xmax, ymax)

    def covers(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """``(K,) bool``: the grid answers these points without GEOS for all polygons: points on the
        grid, and points beyond every polygon's bounds (a full grid answers every point)."""
        if self.full:
            return np.ones(np.shape(x), dtype=bool)
        x0, y0 = self.x0, self.y0
        x1, y1 = x0 + self.nx * self.cell_m, y0 + self.ny * self.cell_m
        bx0, by0, bx1, by1 = self.polygon_bounds
        on_grid = (x >= x0) & (x < x1) & (y >= y0) & (y < y1)
        beyond = (x < bx0) | (x > bx1) | (y < by0) | (y > by1)
        return on_grid | beyond

    def _resolve_local(self, out: np.ndarray, points: np.ndarray, cells: np.ndarray, bits: np.ndarray,
                       x: np.ndarray, y: np.ndarray) -> None:
        """Set the bits of the polygons that contain ``points`` (indices into x, y and out), each in a
        boundary cell (``cells``, boundary bits ``(U, W)``) of at least one polygon: the cell's local
        tests, else GEOS."""
        if len(points) == 0:
            return
        first = self._pair_start[cells].astype(np.int64)
        counts = popcount(bits).sum(axis=1) if self.words > 1 else popcount(bits[:, 0])
        counts = counts.astype(np.int64)
        group = np.cumsum(counts) - counts  # where each point's pairs start
        pair = np.repeat(first - group, counts) + np.arange(int(counts.sum()))  # pair index per (point, polygon)
        px = np.repeat(x[points], counts)
        py = np.repeat(y[points], counts)
        kind = self._pair_kind[pair]
        inside, sure = _orientation(np.take(self._pair_first, pair, axis=0), px, py)
        sure &= kind != ASK_GEOS
        vertex = np.flatnonzero(kind >= CONVEX_VERTEX)
        if len(vertex):
            left2, sure2 = _orientation(np.take(self._pair_second, pair[vertex], axis=0), px[vertex], py[vertex])
            sure[vertex] &= sure2
            left1 = inside[vertex]
            inside[vertex] = np.where(kind[vertex] == CONVEX_VERTEX, left1 & left2, left1 | left2)
        ask = np.flatnonzero(~sure)
        if len(ask):
            polys = self._pair_poly[pair[ask]]
            order = np.argsort(polys, kind="stable")
            ask, polys = ask[order], polys[order]
            bounds = np.flatnonzero(np.diff(polys)) + 1
            for chunk in np.split(ask, bounds):
                p = int(self._pair_poly[pair[chunk[0]]])
                inside[chunk] = shapely.contains_xy(self.polygons[p], px[chunk], py[chunk])
        bits = np.where(inside, self._pair_bit[pair], np.uint64(0))
        if self.words == 1:
            out[points, 0] |= np.bitwise_or.reduceat(bits, group)
            return
        word = self._pair_poly[pair] // 64
        for w in range(self.words):
            out[points, w] |= np.bitwise_or.reduceat(np.where(word == w, bits, np.uint64(0)), group)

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
