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


def _popcount(words: np.ndarray) -> np.ndarray:
    if hasattr(np, "bitwise_count"):
        return np.bitwise_count(words).sum(axis=-1)
    return np.unpackbits(words.view(np.uint8), axis=-1).sum(axis=-1)


def ego_areas(coords: np.ndarray, map_context: MapContext) -> np.ndarray:
    """Area flags.

    Every footprint point gets a bit mask of the polygons that contain it
    (:meth:`MapContext.membership`); the flags are bit operations on those masks.

    Args:
        coords: ``(N, T, len(BoxPoint), 2)`` ego footprint points, global frame.
    Returns:
        ``(N, T, len(EgoArea)) bool``.
    """
    rows, index = _unique_rows(coords)
    r = len(rows)
    masks = map_context.membership(rows[..., 0].ravel(), rows[..., 1].ravel()).reshape(r, len(BoxPoint), -1)
    corners = masks[:, : BoxPoint.CENTER]  # (R, 4, W)
    center = masks[:, BoxPoint.CENTER]  # (R, W)
    drivable = map_context.layer_bits(map_context.drivable_indices)
    lanes = map_context.layer_bits(map_context.lane_indices)
    on_route = map_context.layer_bits(map_context.on_route_lane_indices)

    covered = ((corners & drivable) != 0).any(axis=-1)  # (R, 4): some drivable polygon holds the corner
    non_drivable = ~covered.all(axis=1)
    lane_corners = corners & lanes
    touched = np.bitwise_or.reduce(lane_corners, axis=1)  # lanes holding at least one corner
    all_four = np.bitwise_and.reduce(lane_corners, axis=1)  # lanes holding all four corners
    multiple_lanes = (_popcount(touched) > 1) & ~(all_four != 0).any(axis=-1)
    oncoming = ~((center & on_route) != 0).any(axis=-1)

    flags = np.zeros((r, len(EgoArea)), dtype=bool)
    flags[:, EgoArea.MULTIPLE_LANES] = multiple_lanes
    flags[:, EgoArea.NON_DRIVABLE_AREA] = non_drivable
    flags[:, EgoArea.ONCOMING_TRAFFIC] = oncoming
    return flags[index]
