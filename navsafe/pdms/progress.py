"""EP: ego progress (NAVSIM ``_calculate_progress`` and the normalisation in ``_aggregate_scores``).

Raw progress is the arc length of the box centre's projection (shapely ``LineString.project``) onto
the route centerline at t = 40 minus that at t = 0, clipped at 0. NAVSIM scores the pair
(PDM-Closed reference, agent) together: both raw values are masked by their own NC * DAC, and the
agent's EP is its masked progress over the larger of the two when that exceeds 5 m; otherwise EP is
1 (0 where NC * DAC = 0). With N proposals, proposal i gets exactly the value of the pair
(reference, i).
"""

from __future__ import annotations

import numpy as np
import shapely

from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.states import BoxPoint

#: Query points per chunk of :func:`locate_on_polyline` (each chunk prunes the segments on its own bounds).
_LOCATE_CHUNK = 256
#: Cell size [m] of the order the points are chunked in (a snake over cells: compact chunks).
_LOCATE_CELL_M = 4.0
#: Relative and absolute slack [m] of the pruning bound (far above the rounding of the distances).
_PRUNE_SLACK = 1e-9


def _point_segment_distance(px, py, ax, ay, bx, by) -> np.ndarray:
    """GEOS ``Distance::pointToSegment`` with its arithmetic, broadcast over points and segments."""
    dx, dy = bx - ax, by - ay
    len2 = dx * dx + dy * dy
    with np.errstate(invalid="ignore", divide="ignore"):
        r = ((px - ax) * dx + (py - ay) * dy) / len2
        s = ((ay - py) * dx - (ax - px) * dy) / len2
        perp = np.abs(s) * np.sqrt(len2)
    to_a = np.sqrt((px - ax) * (px - ax) + (py - ay) * (py - ay))
    to_b = np.sqrt((px - bx) * (px - bx) + (py - by) * (py - by))
    out = np.where(r <= 0.0, to_a, np.where(r >= 1.0, to_b, perp))
    return np.where((ax == bx) & (ay == by), to_a, out)


def locate_on_polyline(vertices: np.ndarray, points: np.ndarray) -> np.ndarray:
    """GEOS ``LengthIndexedLine::project`` (shapely ``line_locate_point``) for a simple polyline, in numpy.

    GEOS walks the segments in order, keeps the first one with the strictly smallest
    ``pointToSegment`` distance and returns its start measure (the running sum of segment lengths)
    plus ``projectionFactor * length`` clamped to the segment. The same formulas run here, elementwise,
    on the segments that can be nearest: per chunk of points, a segment whose envelope is farther from
    the chunk's envelope than some vertex is from every point of the chunk is never the nearest.

    Args:
        vertices: ``(V, 2)`` polyline vertices (V >= 2).
        points: ``(K, 2)`` query points.
    Returns:
        ``(K,)`` measures along the line [m].
    """
    a, b = vertices[:-1], vertices[1:]
    ax, ay, bx, by = a[:, 0], a[:, 1], b[:, 0], b[:, 1]
    seg_dx, seg_dy = bx - ax, by - ay
    seg_len = np.sqrt(seg_dx * seg_dx + seg_dy * seg_dy)  # Coordinate::distance
    start_measure = np.zeros(len(a))
    if len(a) > 1:
        start_measure[1:] = np.cumsum(seg_len[:-1])  # sequential, as GEOS's running sum
    seg_lo = np.minimum(a, b)
    seg_hi = np.maximum(a, b)
    out = np.empty(len(points))
    # chunks of points close to each other prune better: walk the cells of a coarse grid column by
    # column, up one column and down the next, so that consecutive points are near in both axes
    cells = np.floor((points - points.min(axis=0)) / _LOCATE_CELL_M).astype(np.int64)
    column, row = cells[:, 0], cells[:, 1]
    order = np.argsort(column * (int(row.max(initial=0)) + 1) + np.where(column % 2 == 0, row, row.max(initial=0) - row),
                       kind="stable")
    sorted_pts = points[order]
    for start in range(0, len(points), _LOCATE_CHUNK):
        pts = sorted_pts[start : start + _LOCATE_CHUNK]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        # every point of the chunk is within `bound` of some vertex, hence of some segment
        far = np.maximum(np.abs(vertices - lo), np.abs(vertices - hi))
        bound = np.sqrt((far * far).sum(axis=1).min())
        gap = np.maximum(np.maximum(seg_lo - hi, lo - seg_hi), 0.0)
        near = np.flatnonzero(np.sqrt((gap * gap).sum(axis=1)) <= bound * (1.0 + _PRUNE_SLACK) + _PRUNE_SLACK)
        px, py = pts[:, :1], pts[:, 1:]
        dist = _point_segment_distance(px, py, ax[near], ay[near], bx[near], by[near])  # (k, S')
        best = near[np.argmin(dist, axis=1)]  # first minimum, as GEOS's strict '<'
        qx, qy = pts[:, 0], pts[:, 1]
        dx, dy = seg_dx[best], seg_dy[best]
        with np.errstate(invalid="ignore", divide="ignore"):
            factor = ((qx - ax[best]) * dx + (qy - ay[best]) * dy) / (dx * dx + dy * dy)
        factor = np.where((qx == ax[best]) & (qy == ay[best]), 0.0,
                          np.where((qx == bx[best]) & (qy == by[best]), 1.0, factor))
        measure = start_measure[best] + factor * seg_len[best]
        measure = np.where(factor <= 0.0, start_measure[best],
                           np.where(factor <= 1.0, measure, start_measure[best] + seg_len[best]))
        out[order[start : start + len(pts)]] = measure
    return out


#: From this many points the centerline projection runs in numpy (:func:`locate_on_polyline`).
LOCATE_NUMPY_MIN_POINTS = 16


def _locate(map_context: MapContext, points: np.ndarray) -> np.ndarray:
    """``(K,)`` shapely ``line_locate_point`` of ``(K, 2)`` points on the centerline (same bits either way)."""
    if len(points) >= LOCATE_NUMPY_MIN_POINTS:
        return locate_on_polyline(map_context.centerline[:, :2], points)
    return shapely.line_locate_point(map_context.centerline_linestring, shapely.points(points))


def raw_progress(coords: np.ndarray, map_context: MapContext) -> np.ndarray:
    """``(N,)`` clipped centre progress [m] along the centerline between the first and last step."""
    start = coords[:, 0, BoxPoint.CENTER]
    end = coords[:, -1, BoxPoint.CENTER]
    if len(start) > 1 and np.array_equal(start, np.broadcast_to(start[:1], start.shape)):
        start_m = np.full(len(start), _locate(map_context, start[:1])[0])
    else:
        start_m = _locate(map_context, start)
    end_m = _locate(map_context, end)
    return np.clip(end_m - start_m, 0.0, None)


def pairwise_ego_progress(reference_masked_m: float, proposals_masked_m: np.ndarray,
                          proposals_multiplier: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """EP of each proposal, normalised against the reference as in a NAVSIM (reference, proposal) pair.

    Args:
        reference_masked_m: reference raw progress times its NC * DAC.
        proposals_masked_m: ``(N,)`` proposals' raw progress times their NC * DAC.
        proposals_multiplier: ``(N,)`` proposals' NC * DAC.
    """
    max_m = np.maximum(reference_masked_m, proposals_masked_m)
    above = max_m > config.progress_distance_threshold_m
    with np.errstate(invalid="ignore", divide="ignore"):
        normalised = proposals_masked_m / max_m
    fallback = np.where(proposals_multiplier == 0.0, 0.0, 1.0)
    return np.where(above, normalised, fallback)
