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


def raw_progress(coords: np.ndarray, map_context: MapContext) -> np.ndarray:
    """``(N,)`` clipped centre progress [m] along the centerline between the first and last step."""
    line = map_context.centerline_linestring
    start = coords[:, 0, BoxPoint.CENTER]
    end = coords[:, -1, BoxPoint.CENTER]
    if len(start) > 1 and np.array_equal(start, np.broadcast_to(start[:1], start.shape)):
        start_m = np.full(len(start), shapely.line_locate_point(line, shapely.points(start[:1]))[0])
    else:
        start_m = shapely.line_locate_point(line, shapely.points(start))
    end_m = shapely.line_locate_point(line, shapely.points(end))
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
