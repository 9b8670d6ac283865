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
from navsafe.pdms.states import BoxPoint, EgoArea


def _unique_rows(coords: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Flatten ``(N, T, P, 2)`` to the distinct (n, t) rows: step 0 is shared when all rows agree."""
    n, t = coords.shape[:2]
    if n > 1 and np.array_equal(coords[:, 0], np.broadcast_to(coords[:1, 0], coords[:, 0].shape)):
        rows = np.concatenate([coords[:1, 0], coords[:, 1:].reshape(n * (t - 1), *coords.shape[2:])])
        index = np.zeros((n, t), dtype=np.intp)
        index[:, 1:] = 1 + np.arange(n * (t - 1)).reshape(n, t - 1)
        return rows, index
    return coords.reshape(n * t, *coords.shape[2:]), np.arange(n * t).reshape(n, t)


def ego_areas(coords: np.ndarray, map_context: MapContext) -> np.ndarray:
    """Area flags.

    Args:
        coords: ``(N, T, len(BoxPoint), 2)`` ego footprint points, global frame.
    Returns:
        ``(N, T, len(EgoArea)) bool``.
    """
    rows, index = _unique_rows(coords)
    corners = rows[:, : BoxPoint.CENTER]  # (R, 4, 2)
    cx, cy = corners[..., 0].ravel(), corners[..., 1].ravel()
    r = len(rows)

    # NON_DRIVABLE_AREA: test each drivable polygon only on corners not yet covered
    covered = np.zeros(r * 4, dtype=bool)
    for i in map_context.drivable_indices:
        todo = np.flatnonzero(~covered)
        if len(todo) == 0:
            break
        covered[todo] = map_context.contains_xy(int(i), cx[todo], cy[todo])
    non_drivable = ~covered.reshape(r, 4).all(axis=1)

    # MULTIPLE_LANES: corners per lane
    lanes_touched = np.zeros(r, dtype=np.int64)
    any_lane_all_corners = np.zeros(r, dtype=bool)
    for i in map_context.lane_indices:
        inside = map_context.contains_xy(int(i), cx, cy).reshape(r, 4)
        lanes_touched += inside.any(axis=1)
        any_lane_all_corners |= inside.all(axis=1)
    multiple_lanes = (lanes_touched > 1) & ~any_lane_all_corners

    # ONCOMING_TRAFFIC: centre in no on-route lane
    center = rows[:, BoxPoint.CENTER]
    in_route = np.zeros(r, dtype=bool)
    for i in map_context.on_route_lane_indices:
        todo = np.flatnonzero(~in_route)
        if len(todo) == 0:
            break
        in_route[todo] = map_context.contains_xy(int(i), center[todo, 0], center[todo, 1])

    flags = np.zeros((r, len(EgoArea)), dtype=bool)
    flags[:, EgoArea.MULTIPLE_LANES] = multiple_lanes
    flags[:, EgoArea.NON_DRIVABLE_AREA] = non_drivable
    flags[:, EgoArea.ONCOMING_TRAFFIC] = ~in_route
    return flags[index]
