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
#: Up to this many envelope candidates are decided in one exact pass instead of doubling rounds.
_SINGLE_PASS_CANDIDATES = 4096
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


#: Margin [m] added to envelopes computed in a rotated frame (rounding of the rotation is far smaller).
FRAME_MARGIN_M = 1e-6


class EnvelopeFrame:
    """A rotated frame for the envelope prefilter: road-aligned boxes get tight envelopes in it.

    Axis-aligned envelopes of boxes rotated by 45 deg are twice their area, and cars in adjacent lanes
    then always overlap; in the frame of the ego's initial heading they rarely do. The exact test
    (separating axes / GEOS) still runs on global coordinates, so only the candidate set changes.
    """

    def __init__(self, origin_xy: np.ndarray, heading_rad: float):
        self.origin = np.asarray(origin_xy, dtype=np.float64)
        self.cos, self.sin = float(np.cos(heading_rad)), float(np.sin(heading_rad))

    def points(self, xy: np.ndarray) -> np.ndarray:
        dx = xy[..., 0] - self.origin[0]
        dy = xy[..., 1] - self.origin[1]
        return np.stack([self.cos * dx + self.sin * dy, -self.sin * dx + self.cos * dy], axis=-1)

    def vectors(self, v: np.ndarray) -> np.ndarray:
        return np.stack([self.cos * v[..., 0] + self.sin * v[..., 1], -self.sin * v[..., 0] + self.cos * v[..., 1]],
                        axis=-1)

    def quad_bounds(self, quads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = quad_bounds(self.points(quads))
        return lo - FRAME_MARGIN_M, hi + FRAME_MARGIN_M

    def track_boxes(self, observation: Observation) -> np.ndarray:
        """``(S, M, 4)`` envelopes of the track boxes in this frame (NaN where absent)."""
        lo, hi = self.quad_bounds(np.asarray(observation.corners))
        return np.concatenate([lo, hi], axis=-1)


def quad_bounds(quads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Envelopes ``lo, hi (..., 2)`` of quads ``(..., 4, 2)`` (column-wise min/max, exact)."""
    q = [quads[..., i, :] for i in range(4)]
    lo = np.minimum(np.minimum(q[0], q[1]), np.minimum(q[2], q[3]))
    hi = np.maximum(np.maximum(q[0], q[1]), np.maximum(q[2], q[3]))
    return lo, hi


def _overlap(alx, aly, ahx, ahy, blx, bly, bhx, bhy) -> np.ndarray:
    return (alx <= bhx) & (blx <= ahx) & (aly <= bhy) & (bly <= ahy)


def _blocks(a: np.ndarray, block: int, op) -> np.ndarray:
    """Reduce the last axis of ``(..., R)`` in blocks of ``block`` (R is a multiple of block).

    Written as ``block - 1`` elementwise ops on strided slices: numpy reductions over a tiny inner
    axis are slow."""
    out = a[..., 0::block]
    for i in range(1, block):
        out = op(out, a[..., i::block])
    return out


def _candidates(ego_lo: np.ndarray, ego_hi: np.ndarray, obs_steps: np.ndarray, track_boxes: np.ndarray,
                block: int = 4) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Envelope candidates: pair arrays ``(pn, pj)`` and flat ``(cand_pair, cand_row)`` sorted by pair, row.

    Three levels, each conservative: tracks whose whole-horizon envelope meets the envelope of all
    ego rows; blocks of ``block`` rows per (proposal, track); single rows. Empty envelopes (absent
    tracks, skipped rows: lo = +inf, hi = -inf) never overlap.
    """
    n_rows = ego_lo.shape[1]
    pad = -n_rows % block
    inf = np.inf

    def rows_of(a: np.ndarray, fill: float) -> np.ndarray:  # (X, R) -> (X, R + pad), contiguous
        out = np.full((a.shape[0], n_rows + pad), fill)
        out[:, :n_rows] = a
        out[np.isnan(out)] = fill
        return out

    ego = [rows_of(ego_lo[..., 0], inf), rows_of(ego_lo[..., 1], inf),
           rows_of(ego_hi[..., 0], -inf), rows_of(ego_hi[..., 1], -inf)]
    boxes = track_boxes[obs_steps]  # (R, M, 4), NaN where absent
    trk = [rows_of(boxes[..., 0].T, inf), rows_of(boxes[..., 1].T, inf),  # (M, R)
           rows_of(boxes[..., 2].T, -inf), rows_of(boxes[..., 3].T, -inf)]
    empty = np.zeros(0, np.intp)
    lo_min, hi_max = np.minimum.reduce, np.maximum.reduce
    reducers = (lo_min, lo_min, hi_max, hi_max)
    union = [f(a, axis=None) for a, f in zip(ego, reducers, strict=True)]
    trk_all = [f(a, axis=1) for a, f in zip(trk, reducers, strict=True)]
    near = np.flatnonzero(_overlap(*union, *trk_all))
    if len(near) == 0:
        return empty, empty, empty, empty
    trk = [np.ascontiguousarray(a[near]) for a in trk]
    ops = (np.minimum, np.minimum, np.maximum, np.maximum)
    e_blocks = [_blocks(a, block, f) for a, f in zip(ego, ops, strict=True)]  # (N, B)
    t_blocks = [_blocks(a, block, f)[None] for a, f in zip(trk, ops, strict=True)]  # (1, M', B)
    width = n_rows + pad
    flat_e = [a.ravel() for a in ego]
    flat_t = [a.ravel() for a in trk]
    m_near = len(near)
    keys, rows_out = [], []
    step = max(1, _CHUNK_ELEMENTS // (m_near * e_blocks[0].shape[1]))
    for start in range(0, ego[0].shape[0], step):
        sl = slice(start, start + step)
        hit_blocks = _overlap(*(a[sl, None] for a in e_blocks), *t_blocks)  # (n, M', B)
        bn, bj, bb = np.nonzero(hit_blocks)
        if len(bn) == 0:
            continue
        bn = bn + start
        rows = (bb[:, None] * block + np.arange(block)[None, :]).ravel()
        bn4, bj4 = np.repeat(bn, block), np.repeat(bj, block)
        hit = _overlap(*(a[bn4 * width + rows] for a in flat_e), *(a[bj4 * width + rows] for a in flat_t))
        keys.append(bn4[hit] * m_near + bj4[hit])
        rows_out.append(rows[hit])
    if not keys:
        return empty, empty, empty, empty
    key = np.concatenate(keys)
    rows = np.concatenate(rows_out)
    pair_keys, cand_p = np.unique(key, return_inverse=True)
    pn, pj_local = np.divmod(pair_keys, m_near)
    return pn, near[pj_local], cand_p.ravel(), rows


def first_box_track_hits(
    ego_lo: np.ndarray,
    ego_hi: np.ndarray,
    ego_quads: Callable[[np.ndarray, np.ndarray], np.ndarray],
    obs_steps: np.ndarray,
    observation: Observation,
    track_boxes: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The first intersecting row of every (proposal, track) pair that intersects at all.

    Args:
        ego_lo, ego_hi: ``(N, R, 2)`` envelopes of the ego polygons (NaN rows are skipped), in the
            frame of ``track_boxes``; they only need to be conservative.
        track_boxes: ``(S, M, 4)`` envelopes (xmin, ymin, xmax, ymax) of the track boxes in the same
            frame (default: ``observation.aabbs``, global frame).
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
    boxes = observation.aabbs if track_boxes is None else track_boxes
    pn, pj, cand_p, cand_r = _candidates(ego_lo, ego_hi, obs_steps, boxes)
    if len(cand_p) == 0:
        return empty
    if len(cand_p) <= _SINGLE_PASS_CANDIDATES:  # small problems: one exact pass over all candidates
        rows = cand_r
        hit = quads_intersect(ego_quads(pn[cand_p], rows), observation.corners[obs_steps[rows], pj[cand_p]])
        hp, hr = cand_p[hit], rows[hit]
        first = np.ones(len(hp), dtype=bool)  # candidates are sorted by (pair, row)
        first[1:] = hp[1:] != hp[:-1]
        n, j, r = pn[hp[first]], pj[hp[first]], hr[first]
        order = np.lexsort((j, n))
        return n[order], r[order], j[order]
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
