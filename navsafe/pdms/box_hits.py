"""Which ego boxes touch which tracks: all (proposal, row, track) hits at once.

A row is one ego polygon per proposal at one step (NC) or one (step, look-ahead) pair (TTC); each row
is checked against the occupancy map of one observation step. NAVSIM asks an STRtree per step
(``query(polygons, predicate="intersects")``), i.e. an envelope test followed by GEOS ``intersects``;
here the envelope tests run as numpy comparisons (first per (proposal, track) over the whole horizon,
then per row) and only the surviving pairs go to ``shapely.intersects``. The hits are the same set.
"""

from __future__ import annotations

import numpy as np
import shapely

from navsafe.pdms.observation import Observation

_CHUNK_ELEMENTS = 1 << 22


def _aabb(rings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    return rings.min(axis=-2), rings.max(axis=-2)


def box_track_hits(
    rings: np.ndarray,
    obs_steps: np.ndarray,
    observation: Observation,
    valid: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All intersecting (proposal, row, track) triples.

    Args:
        rings: ``(N, R, 5, 2)`` closed ego polygon rings, global frame.
        obs_steps: ``(R,)`` observation step each row is checked against.
        observation: the tracks.
        valid: optional ``(N, R) bool``; rows that are False are not checked.
    Returns:
        ``(n, r, j)`` int arrays of the hits, sorted by (n, j, r).
    """
    n_prop, n_rows = rings.shape[:2]
    m = observation.num_tracks
    empty = (np.zeros(0, np.intp),) * 3
    if m == 0 or n_prop == 0 or n_rows == 0:
        return empty
    obs_steps = np.asarray(obs_steps, dtype=np.intp)
    ego_lo, ego_hi = _aabb(rings)  # (N, R, 2)
    if valid is not None:
        ego_lo = np.where(valid[..., None], ego_lo, np.nan)
        ego_hi = np.where(valid[..., None], ego_hi, np.nan)
    track_box = observation.aabbs[obs_steps]  # (R, M, 4), NaN where absent
    track_lo, track_hi = track_box[..., :2], track_box[..., 2:]

    # level 1: whole-horizon envelopes per proposal and per track (NaN-aware reductions)
    all_lo = np.fmin.reduce(ego_lo, axis=1)  # (N, 2)
    all_hi = np.fmax.reduce(ego_hi, axis=1)
    trk_lo = np.fmin.reduce(track_lo, axis=0)  # (M, 2)
    trk_hi = np.fmax.reduce(track_hi, axis=0)
    pair = (
        (all_lo[:, None, 0] <= trk_hi[None, :, 0]) & (trk_lo[None, :, 0] <= all_hi[:, None, 0])
        & (all_lo[:, None, 1] <= trk_hi[None, :, 1]) & (trk_lo[None, :, 1] <= all_hi[:, None, 1])
    )
    pn, pj = np.nonzero(pair)
    if len(pn) == 0:
        return empty

    # level 2: per row, for the candidate (proposal, track) pairs, in chunks
    cand_p, cand_r = [], []
    step = max(1, _CHUNK_ELEMENTS // n_rows)
    for start in range(0, len(pn), step):
        sl = slice(start, start + step)
        elo, ehi = ego_lo[pn[sl]], ego_hi[pn[sl]]  # (P, R, 2)
        tlo, thi = track_lo[:, pj[sl]].swapaxes(0, 1), track_hi[:, pj[sl]].swapaxes(0, 1)  # (P, R, 2)
        hit = (
            (elo[..., 0] <= thi[..., 0]) & (tlo[..., 0] <= ehi[..., 0])
            & (elo[..., 1] <= thi[..., 1]) & (tlo[..., 1] <= ehi[..., 1])
        )
        p_idx, r_idx = np.nonzero(hit)
        cand_p.append(p_idx + start)
        cand_r.append(r_idx)
    p_all = np.concatenate(cand_p)
    r_all = np.concatenate(cand_r)
    if len(p_all) == 0:
        return empty
    n_all, j_all = pn[p_all], pj[p_all]

    # exact: GEOS intersects (closed sets, touching counts)
    ego_polys = shapely.polygons(rings[n_all, r_all])
    track_polys = observation.polygons[obs_steps[r_all], j_all]
    exact = shapely.intersects(ego_polys, track_polys)
    n_hit, r_hit, j_hit = n_all[exact], r_all[exact], j_all[exact]
    order = np.lexsort((r_hit, j_hit, n_hit))
    return n_hit[order], r_hit[order], j_hit[order]


def first_per_pair(n: np.ndarray, j: np.ndarray) -> np.ndarray:
    """Indices of the first entry of every (n, j) group in arrays sorted by (n, j, ...)."""
    if len(n) == 0:
        return np.zeros(0, dtype=np.intp)
    new = np.ones(len(n), dtype=bool)
    new[1:] = (n[1:] != n[:-1]) | (j[1:] != j[:-1])
    return np.flatnonzero(new)


def relative_angle(ego_x: np.ndarray, ego_y: np.ndarray, ego_heading: np.ndarray,
                   target_xy: np.ndarray) -> np.ndarray:
    """nuplan ``get_agent_relative_angle``: ``arccos`` of the unit heading . unit offset (NaN if degenerate)."""
    dx = target_xy[..., 0] - ego_x
    dy = target_xy[..., 1] - ego_y
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.sqrt(dx * dx + dy * dy)
        dot = np.cos(ego_heading) * (dx / norm) + np.sin(ego_heading) * (dy / norm)
        return np.arccos(dot)
