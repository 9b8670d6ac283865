"""NC: no at-fault collisions (NAVSIM ``PDMScorer._calculate_no_at_fault_collision``).

NAVSIM walks t = 0..40, intersects the ego polygon with the occupancy map at t and classifies each
hit; a not-at-fault hit puts the track into the proposal's ignore set for all later steps, an at-fault
hit does not. Per (proposal, track) only the *first* hit can matter: if it is not at fault the track
is ignored afterwards; if it is at fault the proposal already takes that track's penalty (constant
per track) and later hits cannot lower NC further (and cannot raise it). So: compute every hit at
once, keep the first per (proposal, track), classify those; NC = min over at-fault first hits of the
penalty (0 for vehicles, pedestrians, bicycles; 0.5 for static objects), else 1.

Classification (``pdm_scorer_utils.get_collision_type``), in order: ego speed <= 0.05 m/s -> stopped
ego (not at fault); track stopped (static type, or first-sighting speed <= 0.05 m/s) -> at fault;
track centroid behind (relative angle from the rear axle > 150 deg) -> rear (not at fault);
front-bumper segment FL-FR intersects the track -> front (at fault); else lateral, at fault only
when the ego is in multiple lanes or off the drivable area at that step.
"""

from __future__ import annotations

from enum import IntEnum

import numpy as np
import shapely

from navsafe.geometry import planar_norm
from navsafe.pdms.box_hits import (
    Envelopes,
    ego_frame,
    first_hits,
    parallelogram_table,
    relative_angle,
    step_groups,
)
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.observation import Observation
from navsafe.pdms.states import BoxPoint, EgoArea, State

#: Steps per group of NC's first envelope prefilter level (hits are rare: a few percent of the groups
#: pass, and their steps are then tested one by one).
NC_STEP_GROUP = 4


class CollisionType(IntEnum):
    """nuplan ``CollisionType`` values."""

    STOPPED_EGO_COLLISION = 0
    STOPPED_TRACK_COLLISION = 1
    ACTIVE_FRONT_COLLISION = 2
    ACTIVE_LATERAL_COLLISION = 3
    ACTIVE_REAR_COLLISION = 4


def _hit_conditions(states: np.ndarray, observation: Observation, n: np.ndarray, t: np.ndarray, j: np.ndarray,
                    config: PDMSConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(ego_stopped, track_stopped, behind)``, each ``(H,) bool``, of the hits ``(n, t, j)``."""
    s = states[n, t]
    speed = planar_norm(s[:, State.VELOCITY_X], s[:, State.VELOCITY_Y])
    ego_stopped = speed <= config.collision_ego_stopped_speed_threshold_mps
    track_stopped = observation.is_stopped(config)[j]
    angle = relative_angle(s[:, State.X], s[:, State.Y], s[:, State.HEADING], observation.centroids_of(t, j))
    return ego_stopped, track_stopped, angle > np.deg2rad(config.behind_angle_tolerance_deg)


def _front_hits(coords: np.ndarray, observation: Observation, n: np.ndarray, t: np.ndarray, j: np.ndarray) -> np.ndarray:
    """``(H,) bool``: the front-bumper segment FL-FR of the ego at ``(n, t)`` meets track ``j`` (GEOS)."""
    bumper = shapely.linestrings(coords[n, t][:, [BoxPoint.FRONT_LEFT, BoxPoint.FRONT_RIGHT]])
    return shapely.intersects(bumper, observation.polygons_of(t, j))


def classify_collisions(states: np.ndarray, coords: np.ndarray, observation: Observation,
                        n: np.ndarray, t: np.ndarray, j: np.ndarray,
                        config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """``(H,)`` :class:`CollisionType` of the hits ``(n, t, j)``."""
    ego_stopped, track_stopped, behind = _hit_conditions(states, observation, n, t, j, config)
    front = _front_hits(coords, observation, n, t, j)
    kind = np.full(len(n), CollisionType.ACTIVE_LATERAL_COLLISION, dtype=np.int64)
    kind[front] = CollisionType.ACTIVE_FRONT_COLLISION
    kind[behind] = CollisionType.ACTIVE_REAR_COLLISION
    kind[track_stopped] = CollisionType.STOPPED_TRACK_COLLISION
    kind[ego_stopped] = CollisionType.STOPPED_EGO_COLLISION
    return kind


def at_fault_hits(states: np.ndarray, coords: np.ndarray, observation: Observation, n: np.ndarray, t: np.ndarray,
                  j: np.ndarray, off_lane: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """``(H,) bool``: the hits ``(n, t, j)`` NAVSIM counts as at fault, given ``off_lane (H,)`` (ego in
    multiple lanes or off the drivable area at the hit).

    The same verdict as :func:`classify_collisions` followed by NAVSIM's rule (stopped track, front, or
    lateral while off lane): ``~stopped_ego & (stopped_track | (~behind & (front | off_lane)))``. The
    front-bumper test (GEOS, the costly part) runs only on the hits whose verdict it decides.
    """
    ego_stopped, track_stopped, behind = _hit_conditions(states, observation, n, t, j, config)
    front_or_off_lane = off_lane.copy()
    ask = np.flatnonzero(~ego_stopped & ~track_stopped & ~behind & ~off_lane)
    if len(ask):
        front_or_off_lane[ask] = _front_hits(coords, observation, n[ask], t[ask], j[ask])
    return ~ego_stopped & (track_stopped | (~behind & front_or_off_lane))


def no_at_fault_collisions(
    states: np.ndarray,
    coords: np.ndarray,
    areas: np.ndarray,
    observation: Observation,
    config: PDMSConfig = DEFAULT_CONFIG,
    envelopes: Envelopes | None = None,
    ego_table: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """NC per proposal.

    Args:
        states: ``(N, T, len(State))`` simulated states; coords ``(N, T, 5, 2)`` footprint points;
            areas ``(N, T, len(EgoArea))``.
        envelopes: optional ``(N, T)`` envelope components of the footprints in
            :func:`~navsafe.pdms.box_hits.ego_frame` ``(states)`` (shared with TTC; computed if absent).
        ego_table: optional ``(9, N * T)`` :func:`~navsafe.pdms.box_hits.parallelogram_table` of the
            footprints (shared with TTC; computed if absent).
    Returns:
        ``nc (N,)`` in {0, 0.5, 1} and ``collision_time_idx (N,)`` (first at-fault step, inf if none).
    """
    n_prop, n_steps = states.shape[:2]
    nc = np.ones(n_prop, dtype=np.float64)
    first_time = np.full(n_prop, np.inf)
    quads = coords[:, :, : BoxPoint.CENTER]
    frame = ego_frame(states)
    if envelopes is None:
        envelopes = frame.quad_envelopes(quads)
    if ego_table is None:
        ego_table = parallelogram_table(quads)
    boxes = frame.track_boxes(observation)
    # a first prefilter level on groups of NC_STEP_GROUP steps, then the steps of the groups that pass
    groups, obs_steps = step_groups(envelopes, boxes, NC_STEP_GROUP)
    n, t, j = first_hits(groups, lambda nn, rr: quads[nn, rr], obs_steps, observation, boxes,
                         lambda nn, rr: ego_table[:, nn * n_steps + rr])
    if len(n) == 0:
        return nc, first_time
    off_lane = areas[n, t, EgoArea.MULTIPLE_LANES] | areas[n, t, EgoArea.NON_DRIVABLE_AREA]
    at_fault = at_fault_hits(states, coords, observation, n, t, j, off_lane, config)
    penalty = np.where(observation.is_agent(config)[j], config.at_fault_agent_penalty,
                       config.at_fault_static_penalty)
    np.minimum.at(nc, n[at_fault], penalty[at_fault])
    np.minimum.at(first_time, n[at_fault], t[at_fault].astype(np.float64))
    return nc, first_time
