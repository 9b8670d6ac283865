"""Ego-area flags per proposal and step (NAVSIM ``PDMScorer._calculate_ego_area``).

* NON_DRIVABLE_AREA: some corner lies in no ROADBLOCK / INTERSECTION / CARPARK_AREA polygon (different
  corners may be covered by different polygons; lanes do not count);
* MULTIPLE_LANES: more than one LANE / LANE_CONNECTOR polygon holds at least one corner, and no single
  one holds all four;
* ONCOMING_TRAFFIC: the centre is in no on-route lane polygon.

Point-in-polygon is ``shapely.vectorized.contains`` semantics (``contains_xy``): a point on a boundary
is outside. Points of step 0 are the same for every proposal (the logged initial state) and are tested
once.
"""

from __future__ import annotations

import numpy as np

from navsafe.pdms.map_context import MapContext
from navsafe.pdms.point_in_polygon import popcount as _popcount
from navsafe.pdms.states import BoxPoint, EgoArea


def _unique_points(coords: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The footprint points of the distinct (n, t) rows, point-major.

    Step 0 is shared when all rows agree (the logged initial state) and is then tested once, unless
    the points are already point-major (:func:`~navsafe.pdms.footprint.ego_footprint`): then they are
    used as they are, without a copy.

    Args:
        coords: ``(N, T, P, 2)`` footprint points.
    Returns:
        ``x, y`` of shape ``(P, R)`` (point p of row r) and ``index (N, T)``, the row of each (n, t),
        or None when ``R = N T`` in (n, t) order.
    """
    n, t, n_points = coords.shape[:3]
    x = coords[..., 0].transpose(2, 0, 1)  # (P, N, T) views
    y = coords[..., 1].transpose(2, 0, 1)
    if x.flags.c_contiguous and y.flags.c_contiguous:
        return x.reshape(n_points, n * t), y.reshape(n_points, n * t), None
    if n > 1 and np.array_equal(coords[:, 0], np.broadcast_to(coords[:1, 0], coords[:, 0].shape)):
        r = 1 + n * (t - 1)
        xs, ys = np.empty((n_points, r)), np.empty((n_points, r))
        for out, src in ((xs, x), (ys, y)):
            out[:, 0] = src[:, 0, 0]
            out[:, 1:].reshape(n_points, n, t - 1)[:] = src[:, :, 1:]
        index = np.zeros((n, t), dtype=np.intp)
        index[:, 1:] = 1 + np.arange(n * (t - 1)).reshape(n, t - 1)
        return xs, ys, index
    return (np.ascontiguousarray(x).reshape(n_points, n * t), np.ascontiguousarray(y).reshape(n_points, n * t),
            np.arange(n * t).reshape(n, t))


def ego_areas(coords: np.ndarray, map_context: MapContext) -> np.ndarray:
    """Area flags.

    Every footprint point gets a bit mask of the polygons that contain it
    (:meth:`MapContext.membership`); the flags are bit operations on those masks, one 64-polygon
    word at a time on ``(R,)`` arrays (reductions over the tiny corner and word axes are slow in numpy).

    Args:
        coords: ``(N, T, len(BoxPoint), 2)`` ego footprint points, global frame.
    Returns:
        ``(N, T, len(EgoArea)) bool``.
    """
    xs, ys, index = _unique_points(coords)
    n_points, r = xs.shape
    masks = map_context.membership(xs.ravel(), ys.ravel()).reshape(n_points, r, -1)  # (P, R, W)
    drivable = map_context.layer_bits(map_context.drivable_indices)
    lanes = map_context.layer_bits(map_context.lane_indices)
    on_route = map_context.layer_bits(map_context.on_route_lane_indices)
    corners = range(BoxPoint.CENTER)

    covered = np.zeros((len(corners), r), dtype=bool)  # some drivable polygon holds the corner
    n_touched = np.zeros(r, dtype=np.int64)  # lanes holding at least one corner
    one_lane_holds_all = np.zeros(r, dtype=bool)
    on_route_center = np.zeros(r, dtype=bool)
    for w in range(masks.shape[2]):
        word = masks[:, :, w]  # (P, R)
        for c in corners:
            covered[c] |= (word[c] & drivable[w]) != 0
        lane_corners = [word[c] & lanes[w] for c in corners]
        touched = (lane_corners[0] | lane_corners[1]) | (lane_corners[2] | lane_corners[3])
        all_four = (lane_corners[0] & lane_corners[1]) & (lane_corners[2] & lane_corners[3])
        n_touched += _popcount(touched)
        one_lane_holds_all |= all_four != 0
        on_route_center |= (word[BoxPoint.CENTER] & on_route[w]) != 0

    flags = np.empty((r, len(EgoArea)), dtype=bool)
    flags[:, EgoArea.MULTIPLE_LANES] = (n_touched > 1) & ~one_lane_holds_all
    flags[:, EgoArea.NON_DRIVABLE_AREA] = ~((covered[0] & covered[1]) & (covered[2] & covered[3]))
    flags[:, EgoArea.ONCOMING_TRAFFIC] = ~on_route_center
    return flags.reshape(coords.shape[:2] + (len(EgoArea),)) if index is None else flags[index]
