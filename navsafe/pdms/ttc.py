"""TTC: time to collision within bound (NAVSIM ``PDMScorer._calculate_ttc``).

For t = 0..40 and look-aheads k in {0, 3, 6, 9} steps, the ego polygon at t is shifted by
``speed_t (cos, sin)(heading_t) k 0.1 s`` (not rotated) and intersected with the occupancy map at
t + k. Hits while the ego is slower than 0.005 m/s are skipped. A hit is a violation when the track
centroid (at t + k) is ahead of the rear axle (relative angle < 30 deg), or when the ego is in
multiple lanes, off the drivable area or with its rear axle inside an intersection polygon and the
track is not behind (angle <= 150 deg). A non-violating hit puts the track into the proposal's TTC
ignore set (separate from NC's) for every later (t, k).

As for NC, only the first valid hit per (proposal, track) in (t, k) order matters: if it violates,
TTC = 0; if not, the track is ignored from then on. TTC = 0 iff some track's first hit violates.
"""

from __future__ import annotations

import numpy as np

from navsafe.geometry import planar_norm
from navsafe.pdms.box_hits import (
    CX,
    CY,
    FRAME_MARGIN_M,
    Envelopes,
    RowGroups,
    ego_frame,
    first_hits,
    parallelogram_table,
    relative_angle,
    union_boxes,
)
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.observation import Observation
from navsafe.pdms.states import BoxPoint, EgoArea, MapLayer, State


def time_to_collision(
    states: np.ndarray,
    coords: np.ndarray,
    areas: np.ndarray,
    observation: Observation,
    map_context: MapContext,
    config: PDMSConfig = DEFAULT_CONFIG,
    envelopes: Envelopes | None = None,
    ego_table: np.ndarray | None = None,
    heading_trig: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """TTC per proposal.

    Args:
        states: ``(N, T, len(State))`` simulated states; coords ``(N, T, 5, 2)`` footprint points;
            areas ``(N, T, len(EgoArea))``.
        envelopes: optional ``(N, T)`` envelope components of the footprints in
            :func:`~navsafe.pdms.box_hits.ego_frame` ``(states)`` (shared with NC; computed if absent).
        ego_table: optional ``(9, N * T)`` :func:`~navsafe.pdms.box_hits.parallelogram_table` of the
            footprints (shared with NC; computed if absent).
        heading_trig: optional ``(cos, sin)`` of the headings, each ``(N, T)`` (from the footprint).
    Returns:
        ``ttc (N,)`` in {0, 1} and ``ttc_time_idx (N,)`` (first violating step, inf if none).
    """
    n_prop, n_steps = states.shape[:2]
    offsets = np.asarray(config.ttc_future_steps, dtype=np.intp)
    k_len = len(offsets)
    ttc = np.ones(n_prop, dtype=np.float64)
    first_time = np.full(n_prop, np.inf)
    if observation.num_tracks == 0:
        return ttc, first_time
    quads = coords[:, :, : BoxPoint.CENTER]  # (N, T, 4, 2)
    frame = ego_frame(states)
    if envelopes is None:
        envelopes = frame.quad_envelopes(quads)
    # the look-ahead shift of row (t, k), without an (N, T, K, 2) array: dxy[t] * delta_t[k]
    speeds = planar_norm(states[..., State.VELOCITY_X], states[..., State.VELOCITY_Y])
    heading = states[..., State.HEADING]
    dxy = np.empty((n_prop, n_steps, 2), dtype=np.float64)
    cos, sin = (np.cos(heading), np.sin(heading)) if heading_trig is None else heading_trig
    np.multiply(cos, speeds, out=dxy[..., 0])
    np.multiply(sin, speeds, out=dxy[..., 1])
    delta_t = np.array([float(k) * config.interval_s for k in config.ttc_future_steps])
    moving = speeds >= config.ttc_stopped_speed_threshold_mps  # slower: hits are skipped
    # row (t, k) envelope: the envelope at t shifted by the frame image of the shift (shifting a point
    # set shifts its envelope); rounding of the rotated shift is far below FRAME_MARGIN_M. Component i of
    # row (t, k) is frame_dxy[i % 2][t] * delta_t[k] + base[i][t]; it is only computed for the rows of the
    # steps whose coarse envelope (all four look-aheads) meets a track (RowGroups). Rounding is monotone,
    # so over k it lies between its values at the smallest and the largest delta_t: the coarse bounds.
    frame_dxy = (frame.cos * dxy[..., 0] + frame.sin * dxy[..., 1], frame.cos * dxy[..., 1] - frame.sin * dxy[..., 0])
    dt_lo, dt_hi = float(delta_t.min()), float(delta_t.max())
    base, coarse = [], []
    for i, (env, margin) in enumerate(zip(envelopes, (-FRAME_MARGIN_M,) * 2 + (FRAME_MARGIN_M,) * 2, strict=True)):
        b = np.where(moving, env, np.nan)  # (N, T)
        b += margin
        base.append(b)
        at_lo = np.multiply(frame_dxy[i % 2], dt_lo)
        at_lo += b
        at_hi = np.multiply(frame_dxy[i % 2], dt_hi)
        at_hi += b
        coarse.append(np.minimum(at_lo, at_hi, out=at_lo) if i < 2 else np.maximum(at_lo, at_hi, out=at_lo))
    row_t = np.repeat(np.arange(n_steps), k_len)
    row_k = np.tile(np.arange(k_len), n_steps)

    def shifted_quads(nn: np.ndarray, rr: np.ndarray) -> np.ndarray:
        t, k = row_t[rr], row_k[rr]
        return quads[nn, t] + (dxy[nn, t] * delta_t[k][:, None])[:, None, :]

    if ego_table is None:
        ego_table = parallelogram_table(quads)

    def shifted_table(nn: np.ndarray, rr: np.ndarray) -> np.ndarray:
        # the footprint's table with the centre moved by the shift: the half edges do not change, and the
        # shifted corners differ from centre + shift +- u +- v by a few ulps (far below SAT_MARGIN_M)
        t, k = row_t[rr], row_k[rr]
        src = nn * n_steps + t
        table = ego_table[:, src]
        table[CX] += dxy[nn, t, 0] * delta_t[k]
        table[CY] += dxy[nn, t, 1] * delta_t[k]
        return table

    def row_envelopes(nn: np.ndarray, tt: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(K, P)`` envelope components of the look-ahead rows of steps ``tt`` of proposals ``nn``."""
        src = nn * n_steps
        src += tt
        shift_x, shift_y = (np.multiply(delta_t[:, None], f.reshape(-1)[src]) for f in frame_dxy)
        lo_x, lo_y, hi_x, hi_y = (b.reshape(-1)[src] for b in base)
        return shift_x + lo_x, shift_y + lo_y, shift_x + hi_x, shift_y + hi_y

    obs_steps = row_t + offsets[row_k]
    boxes = frame.track_boxes(observation)
    groups = RowGroups(tuple(coarse), union_boxes(boxes, obs_steps.reshape(n_steps, k_len)), row_envelopes,
                       k_len)
    n, r, j = first_hits(groups, shifted_quads, obs_steps, observation, boxes, shifted_table)
    if len(n) == 0:
        return ttc, first_time
    t = row_t[r]
    s = states[n, t]
    angle = relative_angle(s[:, State.X], s[:, State.Y], s[:, State.HEADING],
                           observation.centroids_of(t + offsets[row_k[r]], j))
    ahead = angle < np.deg2rad(config.ahead_angle_tolerance_deg)
    behind = angle > np.deg2rad(config.behind_angle_tolerance_deg)
    in_intersection = map_context.in_layer(s[:, State.X], s[:, State.Y], [MapLayer.INTERSECTION])
    risky_area = areas[n, t, EgoArea.MULTIPLE_LANES] | areas[n, t, EgoArea.NON_DRIVABLE_AREA] | in_intersection
    violation = ahead | (risky_area & ~behind)
    ttc[n[violation]] = 0.0
    np.minimum.at(first_time, n[violation], t[violation].astype(np.float64))
    return ttc, first_time

