"""Which ego boxes touch which tracks, and when first: all (proposal, track) pairs at once.

A *row* is one ego polygon per proposal at one step (NC) or at one (step, look-ahead) pair (TTC);
row r is checked against the occupancy map of observation step ``obs_steps[r]``. NAVSIM asks an
STRtree per step (``query(polygons, predicate="intersects")``): an envelope test, then GEOS
``intersects`` on closed sets (touching counts). NC and TTC only ever use the *first* hit of each
(proposal, track) pair (see ``collisions.py`` / ``ttc.py``), so here:

1. envelope tests run as numpy comparisons, first per track over the whole horizon, then densely
   for every (proposal, near track, row) triple (``_candidates``);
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


Envelopes = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
"""``(lo_x, lo_y, hi_x, hi_y)``, each ``(N, R)`` float64: one envelope per proposal and row (NaN: skip)."""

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

    def quad_envelopes(self, quads: np.ndarray) -> Envelopes:
        """Envelopes of quads ``(..., 4, 2)`` in this frame as ``(lo_x, lo_y, hi_x, hi_y)``, each ``(...)``.

        The same bounds as :meth:`quad_bounds` (widened by ``FRAME_MARGIN_M``), computed per
        component without stacking temporaries.
        """
        dx = quads[..., 0] - self.origin[0]  # (..., 4)
        dy = quads[..., 1] - self.origin[1]
        fx = self.cos * dx
        fx += self.sin * dy
        fy = self.cos * dy
        fy -= self.sin * dx
        out = []
        for f in (fx, fy):
            lo = np.minimum(np.minimum(f[..., 0], f[..., 1]), np.minimum(f[..., 2], f[..., 3]))
            lo -= FRAME_MARGIN_M
            out.append(lo)
        for f in (fx, fy):
            hi = np.maximum(np.maximum(f[..., 0], f[..., 1]), np.maximum(f[..., 2], f[..., 3]))
            hi += FRAME_MARGIN_M
            out.append(hi)
        return out[0], out[1], out[2], out[3]

    def track_boxes(self, observation: Observation) -> np.ndarray:
        """``(S, M, 4)`` envelopes of the track boxes in this frame (NaN where absent), cached per frame."""
        cache = observation.frame_cache
        key = ("track_boxes", float(self.origin[0]), float(self.origin[1]), self.cos, self.sin)
        if key not in cache:
            lo, hi = self.quad_bounds(np.asarray(observation.corners))
            boxes = np.concatenate([lo, hi], axis=-1)
            boxes.setflags(write=False)
            cache[key] = boxes
        return cache[key]


def ego_frame(states: np.ndarray) -> EnvelopeFrame:
    """The envelope frame of a batch ``(N, T, 11)`` of rollouts: the initial rear-axle pose (row 0, t = 0)."""
    return EnvelopeFrame(states[0, 0, :2], float(states[0, 0, 2]))


def quad_bounds(quads: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Envelopes ``lo, hi (..., 2)`` of quads ``(..., 4, 2)`` (column-wise min/max, exact)."""
    q = [quads[..., i, :] for i in range(4)]
    lo = np.minimum(np.minimum(q[0], q[1]), np.minimum(q[2], q[3]))
    hi = np.maximum(np.maximum(q[0], q[1]), np.maximum(q[2], q[3]))
    return lo, hi


def _overlap(alx, aly, ahx, ahy, blx, bly, bhx, bhy) -> np.ndarray:
    return (alx <= bhx) & (blx <= ahx) & (aly <= bhy) & (bly <= ahy)


#: Proposal chunk of the dense row test, in (proposal x track x row) elements (keeps it in cache).
_DENSE_CHUNK_ELEMENTS = 1 << 16


def _candidates(ego: Envelopes, obs_steps: np.ndarray,
                track_boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Envelope candidates: pair arrays ``(pn, pj)`` and flat ``(cand_pair, cand_row)`` sorted by pair, row.

    Two levels, both conservative: tracks whose whole-horizon envelope meets the envelope of all ego
    rows; then every (proposal, near track, row) triple at once, as a dense broadcast comparison in
    proposal chunks (a few comparisons per element are cheaper than gathering candidate blocks).
    NaN envelopes (absent tracks, skipped rows) never overlap. ``np.flatnonzero`` of the dense
    ``(n, track, row)`` mask lists the candidates already sorted by (proposal, track, row).

    Args:
        ego: ``(N, R)`` envelope components of the ego rows.
        obs_steps: ``(R,)`` observation step of each row.
        track_boxes: ``(S, M, 4)`` track envelopes (xmin, ymin, xmax, ymax), NaN where absent.
    """
    empty = np.zeros(0, np.intp)
    n_prop, n_rows = ego[0].shape
    boxes = track_boxes[obs_steps]  # (R, M, 4)
    # whole-horizon unions; fmin / fmax skip NaN (an all-NaN union stays NaN and meets nothing)
    union = [np.fmin.reduce(ego[0], axis=None), np.fmin.reduce(ego[1], axis=None),
             np.fmax.reduce(ego[2], axis=None), np.fmax.reduce(ego[3], axis=None)]
    trk_lo = np.fmin.reduce(boxes[..., :2], axis=0)  # (M, 2)
    trk_hi = np.fmax.reduce(boxes[..., 2:], axis=0)
    near = np.flatnonzero(_overlap(*union, trk_lo[:, 0], trk_lo[:, 1], trk_hi[:, 0], trk_hi[:, 1]))
    if len(near) == 0:
        return empty, empty, empty, empty
    m_near = len(near)
    trk = [np.ascontiguousarray(boxes[:, near, c].T)[None] for c in range(4)]  # (1, M', R)
    ego_lo_x, ego_lo_y, ego_hi_x, ego_hi_y = (a[:, None, :] for a in ego)  # (N, 1, R) views
    step = max(1, _DENSE_CHUNK_ELEMENTS // (m_near * n_rows))
    hit = np.empty((min(step, n_prop), m_near, n_rows), dtype=bool)
    tmp = np.empty_like(hit)
    flats = []
    for start in range(0, n_prop, step):
        sl = slice(start, start + step)
        h, t = hit[: len(ego[0][sl])], tmp[: len(ego[0][sl])]
        np.less_equal(ego_lo_x[sl], trk[2], out=h)
        np.less_equal(trk[0], ego_hi_x[sl], out=t)
        h &= t
        np.less_equal(ego_lo_y[sl], trk[3], out=t)
        h &= t
        np.less_equal(trk[1], ego_hi_y[sl], out=t)
        h &= t
        flat = np.flatnonzero(h)
        if len(flat):
            flats.append(flat + start * m_near * n_rows)
    if not flats:
        return empty, empty, empty, empty
    flat = np.concatenate(flats)
    key, rows = np.divmod(flat, n_rows)  # key = n * M' + j_local, sorted
    new_pair = np.empty(len(key), dtype=bool)
    new_pair[0] = True
    np.not_equal(key[1:], key[:-1], out=new_pair[1:])
    pair_keys = key[new_pair]
    cand_p = np.cumsum(new_pair) - 1
    pn, pj_local = np.divmod(pair_keys, m_near)
    return pn, near[pj_local], cand_p, rows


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
    ego = (np.ascontiguousarray(ego_lo[..., 0]), np.ascontiguousarray(ego_lo[..., 1]),
           np.ascontiguousarray(ego_hi[..., 0]), np.ascontiguousarray(ego_hi[..., 1]))
    return first_hits(ego, ego_quads, obs_steps, observation, track_boxes)


def first_hits(
    ego: Envelopes,
    ego_quads: Callable[[np.ndarray, np.ndarray], np.ndarray],
    obs_steps: np.ndarray,
    observation: Observation,
    track_boxes: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`first_box_track_hits` with the ego envelopes as four ``(N, R)`` component arrays."""
    empty = (np.zeros(0, np.intp),) * 3
    if observation.num_tracks == 0 or ego[0].shape[0] == 0 or ego[0].shape[1] == 0:
        return empty
    obs_steps = np.asarray(obs_steps, dtype=np.intp)
    boxes = observation.aabbs if track_boxes is None else track_boxes
    pn, pj, cand_p, cand_r = _candidates(ego, obs_steps, boxes)
    if len(cand_p) == 0:
        return empty
    if len(cand_p) <= _SINGLE_PASS_CANDIDATES:  # small problems: one exact pass over all candidates
        rows = cand_r
        hit = quads_intersect(ego_quads(pn[cand_p], rows), observation.corners[obs_steps[rows], pj[cand_p]])
        hp, hr = cand_p[hit], rows[hit]
        first = np.ones(len(hp), dtype=bool)  # candidates are sorted by (pair, row)
        first[1:] = hp[1:] != hp[:-1]
        # pairs are sorted by (n, j): so are the first hits
        return pn[hp[first]], hr[first], pj[hp[first]]
    # groups of candidates per pair (cand_p is sorted); try each group's rows in doubling blocks
    n_pairs = len(pn)
    starts = np.searchsorted(cand_p, np.arange(n_pairs))
    ends = np.append(starts[1:], len(cand_p))
    found = np.full(n_pairs, -1, dtype=np.intp)  # candidate index of the first hit
    pos = starts.copy()  # next candidate to try, per pair
    active = np.arange(n_pairs)
    block = 2
    while len(active):
        width = min(block, int((ends[active] - pos[active]).max()))
        idx = pos[active, None] + np.arange(width)[None, :]  # (G, B)
        ok = idx < ends[active, None]
        flat = idx[ok]
        rows = cand_r[flat]
        pair = cand_p[flat]
        hit_flat = quads_intersect(ego_quads(pn[pair], rows), observation.corners[obs_steps[rows], pj[pair]])
        hit = np.zeros(idx.shape, dtype=bool)
        hit[ok] = hit_flat
        any_hit = hit.any(axis=1)
        found[active[any_hit]] = idx[any_hit, hit[any_hit].argmax(axis=1)]
        pos[active] += width
        active = active[~any_hit & (pos[active] < ends[active])]
        block *= 2
    done = np.flatnonzero(found >= 0)  # pairs are sorted by (n, j)
    return pn[done], cand_r[found[done]], pj[done]


def relative_angle(ego_x: np.ndarray, ego_y: np.ndarray, ego_heading: np.ndarray,
                   target_xy: np.ndarray) -> np.ndarray:
    """nuplan ``get_agent_relative_angle``: ``arccos`` of the unit heading . unit offset (NaN if degenerate)."""
    dx = target_xy[..., 0] - ego_x
    dy = target_xy[..., 1] - ego_y
    with np.errstate(invalid="ignore", divide="ignore"):
        norm = np.sqrt(dx * dx + dy * dy)
        dot = np.cos(ego_heading) * (dx / norm) + np.sin(ego_heading) * (dy / norm)
        return np.arccos(dot)
