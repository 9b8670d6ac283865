"""Which ego boxes touch which tracks, and when first: all (proposal, track) pairs at once.

A *row* is one ego polygon per proposal at one step (NC) or at one (step, look-ahead) pair (TTC);
row r is checked against the occupancy map of observation step ``obs_steps[r]``. NAVSIM asks an
STRtree per step (``query(polygons, predicate="intersects")``): an envelope test, then GEOS
``intersects`` on closed sets (touching counts). NC and TTC only ever use the *first* hit of each
(proposal, track) pair (see ``collisions.py`` / ``ttc.py``), so here:

1. envelope tests run as numpy comparisons, first per track over the whole horizon, then densely
   for every (proposal, near track, row) triple (``_candidates``); rows that come in groups (TTC's
   four look-aheads of one step, :class:`RowGroups`) are tested densely per group first, and row by
   row only inside the groups that pass;
2. each pair's candidate rows are tried in order, in doubling blocks, until its first exact hit;
3. the exact test on two parallelograms (ego footprint, track box) is a separating-axis test on their
   four edge normals; a pair whose separation or overlap is within ``SAT_MARGIN_M`` of zero (touching,
   or too close to call in floating point), or a quad that is not a parallelogram, goes to GEOS.

The first hits found are the ones NAVSIM's per-step queries would find.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import shapely

from navsafe.pdms.observation import Observation

#: Up to this many envelope candidates are decided in one exact pass instead of doubling rounds.
_SINGLE_PASS_CANDIDATES = 4096
#: Separating-axis margin [m]: separations or overlaps closer to zero than this are left to GEOS.
SAT_MARGIN_M = 1e-7
#: Largest |a0 - a1 + a2 - a3| [m] for which a quad is treated as a parallelogram.
PARALLELOGRAM_TOL_M = 1e-9


#: Rows of a parallelogram table (:func:`parallelogram_table`): centre, half edges, ``|u x v|`` and the
#: separation tolerances of the two edge-normal axes.
CX, CY, UX, UY, VX, VY, AREA, TOL_U, TOL_V = range(9)
TABLE_ROWS = 9


def parallelogram_table(quads: np.ndarray) -> np.ndarray:
    """``(9, P)`` separating-axis data of quads ``(..., 4, 2)`` (flattened to P), rows as ``CX .. TOL_V``.

    A parallelogram is ``c +- u +- v`` with ``c = (q0 + q2) / 2``, ``u = (q0 - q1) / 2``,
    ``v = (q1 - q2) / 2``; ``AREA = |u x v|`` is its own radius on both of its edge normals ``perp(u)``,
    ``perp(v)``, and ``TOL_U = SAT_MARGIN_M |u|``, ``TOL_V = SAT_MARGIN_M |v|`` are the margins on
    those (unnormalised) axes. A quad whose fourth corner is off ``c + u - v`` by more than
    ``PARALLELOGRAM_TOL_M`` gets infinite tolerances: every pair with it is left to GEOS.
    """
    q = np.asarray(quads, dtype=np.float64).reshape(-1, 4, 2)
    x0, y0, x1, y1, x2, y2, x3, y3 = (q[:, i, k] for i in range(4) for k in range(2))
    out = np.empty((TABLE_ROWS, len(q)), dtype=np.float64)
    out[CX] = (x0 + x2) * 0.5
    out[CY] = (y0 + y2) * 0.5
    ux, uy, vx, vy = out[UX], out[UY], out[VX], out[VY]
    np.multiply(x0 - x1, 0.5, out=ux)
    np.multiply(y0 - y1, 0.5, out=uy)
    np.multiply(x1 - x2, 0.5, out=vx)
    np.multiply(y1 - y2, 0.5, out=vy)
    np.abs(ux * vy - uy * vx, out=out[AREA])
    np.multiply(np.sqrt(ux * ux + uy * uy), SAT_MARGIN_M, out=out[TOL_U])
    np.multiply(np.sqrt(vx * vx + vy * vy), SAT_MARGIN_M, out=out[TOL_V])
    skew_x = x0 - x1 + x2 - x3
    skew_y = y0 - y1 + y2 - y3
    skewed = skew_x * skew_x + skew_y * skew_y > PARALLELOGRAM_TOL_M**2
    out[TOL_U:, skewed] = np.inf
    return out


def rectangle_table(boxes: np.ndarray) -> np.ndarray:
    """``(9, P)`` table (as :func:`parallelogram_table`) of boxes built as ``c +- u +- v``, filled in place.

    Args:
        boxes: ``(9, ...)`` with rows ``CX .. VY`` set (e.g. :attr:`~navsafe.pdms.footprint.Footprint.boxes`);
            rows ``AREA, TOL_U, TOL_V`` are written. Returned as its ``(9, P)`` view.

    For boxes whose corners were computed as ``c + (+-u +- v)`` in floating point (the ego footprint,
    :func:`~navsafe.pdms.footprint.ego_footprint`): each corner is then within one rounding of the
    coordinate (``ulp(|c|) / 2`` plus that of the edge sum) of ``c +- u +- v``, i.e. below 1e-9 m
    for |coordinates| < 8e6 m and far below ``SAT_MARGIN_M`` for any map, so no skew check is needed.
    """
    out = boxes.reshape(TABLE_ROWS, -1)
    ux, uy, vx, vy = out[UX], out[UY], out[VX], out[VY]
    np.abs(ux * vy - uy * vx, out=out[AREA])
    np.multiply(np.sqrt(ux * ux + uy * uy), SAT_MARGIN_M, out=out[TOL_U])
    np.multiply(np.sqrt(vx * vx + vy * vy), SAT_MARGIN_M, out=out[TOL_V])
    return out


def sat_verdict(ta: np.ndarray, tb: np.ndarray) -> np.ndarray:
    """``(P,) int8`` for parallelogram pairs given as ``(9, P)`` tables: 1 intersect, 0 disjoint, -1 ask GEOS.

    Separating axes are the four edge normals. On ``perp(w)`` the projection of a vector ``z`` is
    ``w x z``; the radius of a parallelogram ``c +- u +- v`` is ``|w x u| + |w x v|`` (``AREA`` on its
    own normals), so the four gaps need the four cross products of the half edges of a and b and the
    four of the centre offset. A gap within the axis tolerance of zero (touching, or too close to call
    in floating point) is left to GEOS; so is every pair with a skewed quad (infinite tolerance).
    """
    aux, auy, avx, avy, a_area, a_tol_u, a_tol_v = ta[UX], ta[UY], ta[VX], ta[VY], ta[AREA], ta[TOL_U], ta[TOL_V]
    bux, buy, bvx, bvy, b_area, b_tol_u, b_tol_v = tb[UX], tb[UY], tb[VX], tb[VY], tb[AREA], tb[TOL_U], tb[TOL_V]
    dx = tb[CX] - ta[CX]
    dy = tb[CY] - ta[CY]
    uu = np.abs(aux * buy - auy * bux)  # |u_a x u_b|
    uv = np.abs(aux * bvy - auy * bvx)
    vu = np.abs(avx * buy - avy * bux)
    vv = np.abs(avx * bvy - avy * bvx)
    gaps = (
        (np.abs(aux * dy - auy * dx) - ((a_area + uu) + uv), a_tol_u),  # axis perp(u_a)
        (np.abs(avx * dy - avy * dx) - ((a_area + vu) + vv), a_tol_v),  # axis perp(v_a)
        (np.abs(bux * dy - buy * dx) - ((b_area + uu) + vu), b_tol_u),  # axis perp(u_b)
        (np.abs(bvx * dy - bvy * dx) - ((b_area + uv) + vv), b_tol_v),  # axis perp(v_b)
    )
    disjoint = gaps[0][0] > gaps[0][1]
    overlap = gaps[0][0] < -gaps[0][1]
    for gap, tol in gaps[1:]:
        disjoint |= gap > tol
        overlap &= gap < -tol
    verdict = overlap.astype(np.int8)
    verdict[~(disjoint | overlap)] = -1
    return verdict


def _geos_intersects(qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """GEOS ``intersects`` of closed quads ``(P, 4, 2)`` (the polygons NAVSIM builds: rings closed by q0)."""
    ring_a = np.concatenate([qa, qa[:, :1]], axis=1)
    ring_b = np.concatenate([qb, qb[:, :1]], axis=1)
    return shapely.intersects(shapely.polygons(ring_a), shapely.polygons(ring_b))


def quads_intersect(quads_a: np.ndarray, quads_b: np.ndarray) -> np.ndarray:
    """``(P,) bool``: closed quadrilaterals ``(P, 4, 2)`` intersect (touching counts), as GEOS says."""
    if len(quads_a) == 0:
        return np.zeros(0, dtype=bool)
    verdict = sat_verdict(parallelogram_table(quads_a), parallelogram_table(quads_b))
    out = verdict == 1
    unsure = np.flatnonzero(verdict == -1)
    if len(unsure):
        out[unsure] = _geos_intersects(quads_a[unsure], quads_b[unsure])
    return out


def track_table(observation: Observation) -> np.ndarray:
    """``(9, S * M)`` parallelogram table of the track boxes (column ``s * M + j``), cached per observation."""
    cache = observation.frame_cache
    if "parallelograms" not in cache:
        table = parallelogram_table(np.asarray(observation.corners))
        table.setflags(write=False)
        cache["parallelograms"] = table
    return cache["parallelograms"]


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

    def table_envelopes(self, table: np.ndarray, quads: np.ndarray) -> Envelopes:
        """Envelopes in this frame of the parallelograms of a ``(9, P)`` :func:`parallelogram_table`.

        Centre in the frame +- the frame extents ``|u_f| + |v_f|`` of the half edges, widened by
        ``FRAME_MARGIN_M`` (far above the few ulps by which a corner differs from ``c +- u +- v``); a
        skewed quad (infinite tolerance in the table) gets the envelope of its corners
        (:meth:`quad_envelopes`). Cheaper than :meth:`quad_envelopes` (one point and two vectors per
        quad instead of four points); both are conservative, which is all the prefilter needs.

        Args:
            table: ``(9, P)`` table of ``quads``.
            quads: ``(..., 4, 2)`` the quads, ``prod(...) = P``.
        Returns:
            ``(lo_x, lo_y, hi_x, hi_y)``, each of shape ``(...)``.
        """
        c, s = self.cos, self.sin
        dx = table[CX] - self.origin[0]
        dy = table[CY] - self.origin[1]
        ux, uy, vx, vy = table[UX], table[UY], table[VX], table[VY]
        ext_x = np.abs(c * ux + s * uy)
        ext_x += np.abs(c * vx + s * vy)
        ext_x += FRAME_MARGIN_M
        ext_y = np.abs(c * uy - s * ux)
        ext_y += np.abs(c * vy - s * vx)
        ext_y += FRAME_MARGIN_M
        fx = c * dx
        fx += s * dy
        fy = c * dy
        fy -= s * dx
        shape = quads.shape[:-2]
        out = [(fx - ext_x).reshape(shape), (fy - ext_y).reshape(shape),
               (fx + ext_x).reshape(shape), (fy + ext_y).reshape(shape)]
        skewed = np.flatnonzero(np.isinf(table[TOL_U]))
        if len(skewed):
            exact = self.quad_envelopes(quads.reshape(-1, 4, 2)[skewed])
            for env, value in zip(out, exact, strict=True):
                env.reshape(-1)[skewed] = value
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
    pair_keys, cand_p = _runs(key)
    pn, pj_local = np.divmod(pair_keys, m_near)
    return pn, near[pj_local], cand_p, rows


def _runs(sorted_keys: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct values of a sorted non-empty ``(C,)`` array and, per element, the index of its run."""
    new_run = np.empty(len(sorted_keys), dtype=bool)
    new_run[0] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=new_run[1:])
    return sorted_keys[new_run], np.cumsum(new_run) - 1


@dataclass(frozen=True)
class RowGroups:
    """Ego rows in groups of ``size`` consecutive rows (row ``g size + k`` is member ``k`` of group
    ``g``), for a two-level envelope prefilter: the dense test runs on one coarse envelope per group,
    and the exact row envelopes are only computed and tested for the (proposal, track) pairs of the
    groups that pass. The candidates are then the same as those of the dense test on every row, as
    long as the coarse envelopes cover their rows' envelopes and the coarse track boxes cover the boxes
    of their rows' observation steps.

    Attributes:
        coarse: ``(N, G)`` envelope components ``(lo_x, lo_y, hi_x, hi_y)`` covering each group's rows.
        coarse_boxes: ``(G, M, 4)`` track envelopes covering each group's observation steps (NaN: absent
            at all of them).
        rows: ``(n, g) -> (lo_x, lo_y, hi_x, hi_y)``, each ``(size, P)``: the exact envelopes of the rows
            of groups ``g`` of proposals ``n`` (the values the one-level test would compare), member-major.
        size: rows per group.
    """

    coarse: Envelopes
    coarse_boxes: np.ndarray
    rows: Callable[[np.ndarray, np.ndarray], Envelopes]
    size: int


def union_boxes(track_boxes: np.ndarray, steps: np.ndarray) -> np.ndarray:
    """``(G, M, 4)`` union of the ``(S, M, 4)`` track envelopes over each row of ``steps (G, K)`` (the
    observation steps of a group of rows); ``fmin`` / ``fmax`` skip absent (NaN) steps."""
    boxes = track_boxes[steps]  # (G, K, M, 4)
    out = np.empty((steps.shape[0],) + track_boxes.shape[1:], dtype=np.float64)
    np.fmin.reduce(boxes[..., :2], axis=1, out=out[..., :2])
    np.fmax.reduce(boxes[..., 2:], axis=1, out=out[..., 2:])
    return out


def step_groups(envelopes: Envelopes, track_boxes: np.ndarray, size: int) -> tuple[RowGroups, np.ndarray]:
    """:class:`RowGroups` of ``size`` consecutive steps for rows that are steps (NC: row t is checked
    against observation step t), and the observation step of each (padded) row.

    The ``(N, T)`` envelopes are padded with NaN rows (never candidates) to a multiple of ``size``; a
    group's coarse envelope is the NaN-skipping union of its rows', its coarse track boxes the union
    over its steps.
    """
    n, t = envelopes[0].shape
    groups = -(-t // size)
    padded = []
    for env in envelopes:
        p = np.full((n, groups * size), np.nan)
        p[:, :t] = env
        padded.append(p)
    coarse = []
    for i, p in enumerate(padded):
        f = np.fmin if i < 2 else np.fmax
        c = p[:, 0::size]
        for k in range(1, size):
            c = f(c, p[:, k::size])
        coarse.append(c)
    obs_steps = np.minimum(np.arange(groups * size), t - 1)
    member = np.arange(size)[:, None]

    def rows(nn: np.ndarray, gg: np.ndarray) -> Envelopes:
        idx = (nn * (groups * size) + gg * size)[None, :] + member  # (size, P)
        out = [np.take(p, idx) for p in padded]
        return out[0], out[1], out[2], out[3]

    coarse_boxes = union_boxes(track_boxes, obs_steps.reshape(groups, size))
    return RowGroups((coarse[0], coarse[1], coarse[2], coarse[3]), coarse_boxes, rows, size), obs_steps


def _grouped_candidates(groups: RowGroups, obs_steps: np.ndarray,
                        track_boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """:func:`_candidates` of the rows of ``groups``: the dense test on the groups, then each row of
    the candidate groups against its own observation step. Same output, same order.

    The second level runs on ``(size, P)`` blocks (P candidate groups): one gather per group, and the
    transposed mask read in (group, member) order keeps the (pair, row) order of the groups."""
    empty = np.zeros(0, np.intp)
    n_groups = groups.coarse[0].shape[1]
    size = groups.size
    gn, gj, gp, gr = _candidates(groups.coarse, np.arange(n_groups), groups.coarse_boxes)
    if len(gp) == 0:
        return empty, empty, empty, empty
    n_tracks = track_boxes.shape[1]
    # (4, size, G * M): component c of the box of member k of group g for track j, at [c, k, g * M + j];
    # blocks are (size, P) with P innermost (numpy is slow on a short innermost axis)
    per_row = track_boxes[obs_steps.reshape(n_groups, size)].transpose(3, 1, 0, 2).reshape(4, size, n_groups * n_tracks)
    box = np.take(per_row, gr * n_tracks + gj[gp], axis=2)  # (4, size, P)
    lo_x, lo_y, hi_x, hi_y = groups.rows(gn[gp], gr)
    hit = np.less_equal(lo_x, box[2])
    hit &= np.less_equal(box[0], hi_x)
    hit &= np.less_equal(lo_y, box[3])
    hit &= np.less_equal(box[1], hi_y)
    flat = np.flatnonzero(hit.T)  # (P, size) order: by group, then member
    if len(flat) == 0:
        return empty, empty, empty, empty
    member, k = np.divmod(flat, size)
    cand = gp[member]
    rows = gr[member] * size
    rows += k
    pairs, cand_p = _runs(cand)
    return gn[pairs], gj[pairs], cand_p, rows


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
    ego: Envelopes | RowGroups,
    ego_quads: Callable[[np.ndarray, np.ndarray], np.ndarray],
    obs_steps: np.ndarray,
    observation: Observation,
    track_boxes: np.ndarray | None = None,
    ego_table: Callable[[np.ndarray, np.ndarray], np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`first_box_track_hits` with the ego envelopes as four ``(N, R)`` component arrays.

    ``ego_table``: optional ``(n, r) -> (9, P)`` :func:`parallelogram_table` of the same polygons as
    ``ego_quads`` (default: built from ``ego_quads``); the separating-axis test runs on it and
    ``ego_quads`` is then only asked for the few pairs left to GEOS. ``ego`` may be :class:`RowGroups`
    (``track_boxes`` then in the frame of its envelopes): the same hits, with a cheaper prefilter.
    """
    empty = (np.zeros(0, np.intp),) * 3
    shape = ego.coarse[0].shape if isinstance(ego, RowGroups) else ego[0].shape
    if observation.num_tracks == 0 or shape[0] == 0 or shape[1] == 0:
        return empty
    obs_steps = np.asarray(obs_steps, dtype=np.intp)
    boxes = observation.aabbs if track_boxes is None else track_boxes
    if isinstance(ego, RowGroups):
        pn, pj, cand_p, cand_r = _grouped_candidates(ego, obs_steps, boxes)
    else:
        pn, pj, cand_p, cand_r = _candidates(ego, obs_steps, boxes)
    if len(cand_p) == 0:
        return empty
    tracks = track_table(observation)
    n_tracks = observation.num_tracks

    def intersects(nn: np.ndarray, rr: np.ndarray, jj: np.ndarray) -> np.ndarray:
        """``(P,) bool``: ego polygon of row ``rr`` of proposal ``nn`` meets track ``jj`` at its step."""
        steps = obs_steps[rr]
        ta = ego_table(nn, rr) if ego_table is not None else parallelogram_table(ego_quads(nn, rr))
        verdict = sat_verdict(ta, tracks[:, steps * n_tracks + jj])
        out = verdict == 1
        unsure = np.flatnonzero(verdict == -1)
        if len(unsure):
            out[unsure] = _geos_intersects(ego_quads(nn[unsure], rr[unsure]),
                                           observation.corners[steps[unsure], jj[unsure]])
        return out

    if len(cand_p) <= _SINGLE_PASS_CANDIDATES:  # small problems: one exact pass over all candidates
        rows = cand_r
        hit = intersects(pn[cand_p], rows, pj[cand_p])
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
        pair = cand_p[flat]
        hit_flat = intersects(pn[pair], cand_r[flat], pj[pair])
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
