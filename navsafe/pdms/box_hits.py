"""Which ego boxes touch which tracks, and when first: all (proposal, track) pairs at once.

A *row* is one ego polygon per proposal at one step (NC) or at one (step, look-ahead) pair (TTC);
row r is checked against the occupancy map of observation step ``obs_steps[r]``. NAVSIM asks an
STRtree per step (``query(polygons, predicate="intersects")``): an envelope test, then GEOS
``intersects`` on closed sets (touching counts). NC and TTC only ever use the *first* hit of each
(proposal, track) pair (see ``collisions.py`` / ``ttc.py``), so here:

1. envelope tests run as numpy comparisons, first per (proposal, track) over the whole horizon, then
   per row for the surviving pairs;
2. each pair's candidate rows are tried in order, in doubling blocks, until its first exact hit;
3. the exact test on two parallelograms (ego footprint, track box) is a separating-axis test on their
   four edge normals; a pair whose separation or overlap is within ``SAT_MARGIN_M`` of zero (touching,
   or too close to call in floating point), or a quad that is not a parallelogram, goes to GEOS.

The first hits found are the ones NAVSIM's per-step queries would find.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import shapely

from navsafe.pdms.observation import Observation

_CHUNK_ELEMENTS = 1 << 22
#: Separating-axis margin [m]: separations or overlaps closer to zero than this are left to GEOS.
SAT_MARGIN_M = 1e-7
#: Largest |a0 - a1 + a2 - a3| [m] for which a quad is treated as a parallelogram.
PARALLELOGRAM_TOL_M = 1e-9


def _sat_parallelograms(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """``(P,) int8`` for quads ``(P, 4, 2)``: 1 intersect, 0 disjoint, -1 leave to GEOS."""
    ax0, ay0, ax1, ay1, ax2, ay2, ax3, ay3 = (qa[:, i, k] for i in range(4) for k in range(2))
    bx0, by0, bx1, by1, bx2, by2, bx3, by3 = (qb[:, i, k] for i in range(4) for k in range(2))
    # half edge vectors and centres (a parallelogram is centre +- u +- v)
    aux, auy = (ax0 - ax1) * 0.5, (ay0 - ay1) * 0.5
    avx, avy = (ax1 - ax2) * 0.5, (ay1 - ay2) * 0.5
    bux, buy = (bx0 - bx1) * 0.5, (by0 - by1) * 0.5
    bvx, bvy = (bx1 - bx2) * 0.5, (by1 - by2) * 0.5
    dx = (bx0 + bx2) * 0.5 - (ax0 + ax2) * 0.5
    dy = (by0 + by2) * 0.5 - (ay0 + ay2) * 0.5
    disjoint = np.zeros(len(qa), dtype=bool)
    overlap = np.ones(len(qa), dtype=bool)
    for lx, ly in ((-auy, aux), (-avy, avx), (-buy, bux), (-bvy, bvx)):
        radius = (np.abs(aux * lx + auy * ly) + np.abs(avx * lx + avy * ly)
                  + np.abs(bux * lx + buy * ly) + np.abs(bvx * lx + bvy * ly))
        gap = np.abs(dx * lx + dy * ly) - radius
        tol = SAT_MARGIN_M * np.hypot(lx, ly)
        disjoint |= gap > tol
        overlap &= gap < -tol
    skew_a = np.hypot(ax0 - ax1 + ax2 - ax3, ay0 - ay1 + ay2 - ay3)
    skew_b = np.hypot(bx0 - bx1 + bx2 - bx3, by0 - by1 + by2 - by3)
    regular = (skew_a <= PARALLELOGRAM_TOL_M) & (skew_b <= PARALLELOGRAM_TOL_M)
    verdict = np.where(disjoint, 0, np.where(overlap, 1, -1)).astype(np.int8)
    verdict[~regular] = -1
    return verdict


def quads_intersect(quads_a: np.ndarray, quads_b: np.ndarray) -> np.ndarray:
    """``(P,) bool``: closed quadrilaterals ``(P, 4, 2)`` intersect (touching counts), as GEOS says."""
    if len(quads_a) == 0:
        return np.zeros(0, dtype=bool)
    verdict = _sat_parallelograms(quads_a, quads_b)
    out = verdict == 1
    unsure = np.flatnonzero(verdict == -1)
    if len(unsure):
        qa, qb = quads_a[unsure], quads_b[unsure]
        ring_a = np.concatenate([qa, qa[:, :1]], axis=1)
        ring_b = np.concatenate([qb, qb[:, :1]], axis=1)
        out[unsure] = shapely.intersects(shapely.polygons(ring_a), shapely.polygons(ring_b))
    return out


def quad_bounds(quads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Envelopes ``lo, hi (..., 2)`` of quads ``(..., 4, 2)`` (column-wise min/max, exact)."""
    q = [quads[..., i, :] for i in range(4)]
    lo = np.minimum(np.minimum(q[0], q[1]), np.minimum(q[2], q[3]))
    hi = np.maximum(np.maximum(q[0], q[1]), np.maximum(q[2], q[3]))
    return lo, hi


def _candidates(ego_lo: np.ndarray, ego_hi: np.ndarray, obs_steps: np.ndarray,
                observation: Observation) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Envelope candidates: pair arrays ``(pn, pj)`` and flat ``(cand_pair, cand_row)`` sorted by pair, row."""
    track_box = observation.aabbs[obs_steps]  # (R, M, 4), NaN where absent
    track_lo, track_hi = track_box[..., :2], track_box[..., 2:]
    all_lo, all_hi = np.fmin.reduce(ego_lo, axis=1), np.fmax.reduce(ego_hi, axis=1)  # (N, 2)
    trk_lo, trk_hi = np.fmin.reduce(track_lo, axis=0), np.fmax.reduce(track_hi, axis=0)  # (M, 2)
    pair = (
        (all_lo[:, None, 0] <= trk_hi[None, :, 0]) & (trk_lo[None, :, 0] <= all_hi[:, None, 0])
        & (all_lo[:, None, 1] <= trk_hi[None, :, 1]) & (trk_lo[None, :, 1] <= all_hi[:, None, 1])
    )
    pn, pj = np.nonzero(pair)
    n_rows = ego_lo.shape[1]
    cand_p, cand_r = [], []
    step = max(1, _CHUNK_ELEMENTS // n_rows)
    for start in range(0, len(pn), step):
        sl = slice(start, start + step)
        elo, ehi = ego_lo[pn[sl]], ego_hi[pn[sl]]  # (P, R, 2)
        tlo, thi = track_lo[:, pj[sl]].swapaxes(0, 1), track_hi[:, pj[sl]].swapaxes(0, 1)
        hit = (
            (elo[..., 0] <= thi[..., 0]) & (tlo[..., 0] <= ehi[..., 0])
            & (elo[..., 1] <= thi[..., 1]) & (tlo[..., 1] <= ehi[..., 1])
        )
        p_idx, r_idx = np.nonzero(hit)
        cand_p.append(p_idx + start)
        cand_r.append(r_idx)
    if not cand_p:
        return pn, pj, np.zeros(0, np.intp), np.zeros(0, np.intp)
    return pn, pj, np.concatenate(cand_p), np.concatenate(cand_r)


def first_box_track_hits(
    ego_lo: np.ndarray,
    ego_hi: np.ndarray,
    ego_quads: Callable[[np.ndarray, np.ndarray], np.ndarray],
    obs_steps: np.ndarray,
    observation: Observation,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first intersecting row of every (proposal, track) pair that intersects at all.

    Args:
        ego_lo, ego_hi: ``(N, R, 2)`` envelopes of the ego polygons (NaN rows are skipped).
        ego_quads: ``(n, r) -> (P, 4, 2)`` corners FL, RL, RR, FR of the ego polygons of those rows,
            global frame (the polygon NAVSIM builds is this ring closed by FL).
        obs_steps: ``(R,)`` observation step each row is checked against.
        observation: the tracks.
    Returns:
        ``(n, r, j)`` int arrays, one entry per intersecting pair, sorted by (n, j).
    """
    empty = (np.zeros(0, np.intp),) * 3
    if observation.num_tracks == 0 or ego_lo.shape[0] == 0 or ego_lo.shape[1] == 0:
        return empty
    obs_steps = np.asarray(obs_steps, dtype=np.intp)
    pn, pj, cand_p, cand_r = _candidates(ego_lo, ego_hi, obs_steps, observation)
    if len(cand_p) == 0:
        return empty
    # groups of candidates per pair (cand_p is sorted); try each group's rows in doubling blocks
    groups, starts, counts = np.unique(cand_p, return_index=True, return_counts=True)
    found = np.full(len(groups), -1, dtype=np.intp)  # candidate index of the first hit
    offset = np.zeros(len(groups), dtype=np.intp)
    active = np.arange(len(groups))
    block = 2
    while len(active):
        width = min(block, int((counts[active] - offset[active]).max()))
        idx = starts[active, None] + offset[active, None] + np.arange(width)[None, :]  # (G, B)
        ok = idx < (starts[active] + counts[active])[:, None]
        flat = idx[ok]
        rows = cand_r[flat]
        n_flat, j_flat = pn[cand_p[flat]], pj[cand_p[flat]]
        hit_flat = quads_intersect(ego_quads(n_flat, rows), observation.corners[obs_steps[rows], j_flat])
        hit = np.zeros(idx.shape, dtype=bool)
        hit[ok] = hit_flat
        any_hit = hit.any(axis=1)
        found[active[any_hit]] = idx[any_hit, hit[any_hit].argmax(axis=1)]
        offset[active] += width
        active = active[~any_hit & (offset[active] < counts[active])]
        block *= 2
    done = found >= 0
    first = found[done]
    pairs = groups[done]
    n, j, r = pn[pairs], pj[pairs], cand_r[first]
    order = np.lexsort((j, n))
    return n[order], r[order], j[order]


def relative_angle(ego_x: np.ndarray, ego_y: np.ndarray, ego_heading: np.ndarray,
                   target_xy: np.ndarray) -> np.ndarray:
    """nuplan ``get_agent_relative_angle``: ``arccos`` of the unit heading . unit offset (NaN if degenerate)."""
    dx = target_xy[..., 0] - ego_x
    dy = target_xy[..., 1] - ego_y
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.sqrt(dx * dx + dy * dy)
        dot = np.cos(ego_heading) * (dx / norm) + np.sin(ego_heading) * (dy / norm)
        return np.arccos(dot)
