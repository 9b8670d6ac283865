"""A slow, plainly written PDMS reference for tests: the vectorised scorer must equal it.

Written the way NAVSIM v1.1 reads (``pdm_scorer.py``, ``pdm_scorer_utils.py``, ``batch_lqr.py``,
``batch_kinematic_bicycle.py``), without any of the reformulations of ``navsafe.pdms``: Python loops
over proposals and time, one shapely call per object, sequential ignore sets, ``pinv`` least squares,
the 10-step LQR composition as explicit 3x3 matrix products.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
from scipy.signal import savgol_filter

from navsafe.pdms.config import DEFAULT_CONFIG as CFG
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.observation import Observation
from navsafe.pdms.states import MapLayer

L = CFG.vehicle_wheel_base_m
DT = 0.1
H = 10


def _norm_angle(a):
    return math.atan2(math.sin(a), math.cos(a))


def _principal(a):
    return (a + math.pi) % (2 * math.pi) - math.pi


# ----------------------------------------------------------------------------------------- simulation
def _fit(poses: np.ndarray):
    """Velocity and curvature profiles of one (T, 3) pose sequence, as batch_lqr_utils (one proposal)."""
    m = len(poses) - 1
    dxy = np.diff(poses[:, :2], axis=0)
    dh = np.array([_norm_angle(poses[k + 1, 2] - poses[k, 2]) for k in range(m)])
    y = dxy.reshape(-1)
    a = np.zeros((2 * m, m))
    for k in range(m):
        for row, trig in ((2 * k, math.cos(poses[k, 2])), (2 * k + 1, math.sin(poses[k, 2]))):
            a[row, 0] = trig * DT
            for j in range(1, k + 1):
                a[row, j] = trig * DT**2
    banded = np.zeros((m - 2, m - 1))
    banded[:, 1:] = np.eye(m - 2)
    banded[:, :-1] = -np.eye(m - 2)  # NAVSIM assigns here (overwriting the +1 entries)
    r = np.hstack([np.zeros((m - 2, 1)), banded])
    x = np.linalg.pinv(a.T @ a + CFG.jerk_penalty * r.T @ r) @ a.T @ y
    v = [x[0]]
    for k in range(1, m):
        v.append(v[-1] + x[k] * DT)
    v = np.array(v)
    a2 = np.zeros((m, m))
    for i in range(m):
        a2[i, 0] = v[i] * DT
        for j in range(1, i + 1):
            a2[i, j] = v[i] * DT**2
    q = CFG.curvature_rate_penalty * np.eye(m)
    q[0, 0] = CFG.initial_curvature_penalty
    x = np.linalg.pinv(a2.T @ a2 + q) @ a2.T @ dh
    kappa = [x[0]]
    for k in range(1, m):
        kappa.append(kappa[-1] + x[k] * DT)
    return v, np.array(kappa)


def reference_simulate(reference_states: np.ndarray, initial_state: np.ndarray) -> np.ndarray:
    """LQR tracker + kinematic bicycle, one proposal and one step at a time."""
    n, t_len, _ = reference_states.shape
    out = np.zeros((n, t_len, 11))
    dt_c = int(DT * 1e6) * 1e-6
    for p in range(n):
        poses = reference_states[p, :, :3]
        v_prof, k_prof = _fit(poses)
        s = np.array(initial_state, dtype=float)
        out[p, 0] = s
        for i in range(t_len - 1):
            xr, yr, hr = poses[i]
            e = -(s[0] - xr) * math.sin(hr) + (s[1] - yr) * math.cos(hr)
            psi = _norm_angle(s[2] - hr)
            ridx = min(i + H, len(v_prof) - 1)
            v_ref = v_prof[ridx]
            curv = [k_prof[min(i + k, ridx)] for k in range(H)]
            if v_ref <= 0.2 and s[3] <= 0.2:
                accel, srate = -0.5 * (s[3] - v_ref), 0.0
            else:
                accel = -(1.0 * 10.0 * (s[3] - v_ref)) / (1.0 * 10.0 * 1.0 + 1.0)
                vel = [s[3] + accel * DT * k for k in range(H)]
                big_a, big_b, g = np.eye(3), np.zeros(3), np.zeros(3)
                for k in range(H):
                    ak = np.array([[1, vel[k] * DT, 0], [0, 1, vel[k] * DT / L], [0, 0, 1]])
                    big_a = ak @ big_a
                    big_b = ak @ big_b + np.array([0, 0, DT])
                    g = ak @ g + np.array([0, -vel[k] * curv[k] * DT, 0])
                free = big_a @ np.array([e, psi, s[7]]) + g
                free[1], free[2] = _norm_angle(free[1]), _norm_angle(free[2])
                qd = np.array([1.0, 10.0, 0.0])
                srate = -(big_b * qd) @ free / ((big_b * qd) @ big_b + 1.0)
            a_old, d_old = s[5], s[7]
            a_new = dt_c / (dt_c + 0.2) * (accel - a_old) + a_old
            d_ideal = dt_c * srate + d_old
            d_upd = dt_c / (dt_c + 0.05) * (d_ideal - d_old) + d_old
            srate_new = (d_upd - d_old) / dt_c
            nxt = s.copy()
            nxt[0] = s[0] + s[3] * math.cos(s[2]) * dt_c
            nxt[1] = s[1] + s[3] * math.sin(s[2]) * dt_c
            nxt[2] = _principal(s[2] + s[3] * math.tan(d_old) / L * dt_c)
            nxt[3] = s[3] + a_new * dt_c
            nxt[4] = 0.0
            nxt[5], nxt[6] = a_new, 0.0
            nxt[7] = min(max(d_old + srate_new * dt_c, -math.pi / 3), math.pi / 3)
            nxt[8] = srate_new
            nxt[9] = nxt[3] * math.tan(nxt[7]) / L
            nxt[10] = (nxt[9] - s[9]) / dt_c
            out[p, i + 1] = s = nxt
    return out


# ----------------------------------------------------------------------------------------- scoring
def _coords(state):
    x, y, h = state[0], state[1], state[2]
    cx, cy = x + CFG.rear_axle_to_center_m * math.cos(h), y + CFG.rear_axle_to_center_m * math.sin(h)

    def tr(lon, lat):
        return (cx + lat * math.cos(h + math.pi / 2) + lon * math.cos(h),
                cy + lat * math.sin(h + math.pi / 2) + lon * math.sin(h))

    hl, hw = CFG.half_length_m, CFG.half_width_m
    return [tr(hl, hw), tr(-hl, hw), tr(-hl, -hw), tr(hl, -hw), (cx, cy)]  # FL, RL, RR, FR, CENTER


def _angle(ex, ey, eh, tx, ty):
    dx, dy = tx - ex, ty - ey
    norm = math.sqrt(dx * dx + dy * dy)
    if norm == 0.0:
        return float("nan")
    dot = math.cos(eh) * (dx / norm) + math.sin(eh) * (dy / norm)
    return math.acos(dot) if -1.0 <= dot <= 1.0 else float("nan")


def _comfort(states):
    n_time = states.shape[1]
    time_s = np.arange(0, n_time).astype(np.float64) * DT
    dx = np.diff(time_s).mean()

    def acc(sig, window):
        return np.round(savgol_filter(sig, polyorder=2, window_length=min(window, n_time), axis=-1), 8)

    def deriv(sig, window, poly, d):
        return savgol_filter(sig, polyorder=poly, window_length=min(window, n_time), deriv=d, delta=dx, axis=-1)

    def unwrap(h):
        adj = np.zeros_like(h)
        adj[..., 1:] = np.cumsum(np.round(np.diff(h, axis=-1) / (2 * np.pi)), axis=-1)
        return h - 2 * np.pi * adj

    ax, ay, hd = states[..., 5], states[..., 6], unwrap(states[..., 2])
    checks = [
        (acc(ax, n_time), -4.05, 2.40),
        (acc(ay, n_time), -4.89, 4.89),
        (np.round(deriv(acc(np.hypot(ax, ay), 8), n_time, 2, 1), 8), -8.37, 8.37),
        (np.round(deriv(acc(ax, 8), n_time, 2, 1), 8), -4.13, 4.13),
        (np.round(deriv(hd, 5, 3, 2), 8), -1.93, 1.93),
        (np.round(deriv(hd, 5, 2, 1), 8), -0.95, 0.95),
    ]
    ok = np.ones(states.shape[0], dtype=bool)
    for values, lo, hi in checks:
        ok &= np.all((values > lo) & (values < hi), axis=-1)
    return ok.astype(float)


def reference_score(states: np.ndarray, obs: Observation, mp: MapContext) -> dict[str, np.ndarray]:
    """Per-rollout metrics (no EP normalisation) computed the plain way."""
    n, t_len, _ = states.shape
    polys = list(mp.polygons)
    types = list(mp.polygon_types)
    drivable = [i for i, t in enumerate(types) if t in (MapLayer.ROADBLOCK, MapLayer.INTERSECTION,
                                                          MapLayer.DRIVABLE_AREA, MapLayer.CARPARK_AREA)]
    lanes = [i for i, t in enumerate(types) if t in (MapLayer.LANE, MapLayer.LANE_CONNECTOR)]
    on_route = [i for i in lanes if mp.polygon_ids[i] in mp.route_lane_ids]
    intersections = [i for i, t in enumerate(types) if t == MapLayer.INTERSECTION]
    track_polys = {}
    for s in range(obs.num_steps):
        for j in range(obs.num_tracks):
            if obs.present[s, j]:
                c = obs.corners[s, j]
                track_polys[s, j] = shapely.Polygon([tuple(p) for p in c])
    is_agent = [t in CFG.agent_types for t in obs.track_types]
    first_speed = [math.hypot(*obs.first_velocity_mps[j]) for j in range(obs.num_tracks)]

    coords = [[_coords(states[p, t]) for t in range(t_len)] for p in range(n)]
    ml = np.zeros((n, t_len), bool)
    nd = np.zeros((n, t_len), bool)
    onc = np.zeros((n, t_len), bool)
    for p in range(n):
        for t in range(t_len):
            pts = [shapely.Point(c) for c in coords[p][t]]
            inside = [[polys[i].contains(pt) for pt in pts] for i in range(len(polys))]
            corner_covered = [any(inside[i][c] for i in drivable) for c in range(4)]
            nd[p, t] = not all(corner_covered)
            touched = sum(1 for i in lanes if any(inside[i][:4]))
            all_four = any(all(inside[i][:4]) for i in lanes)
            ml[p, t] = touched > 1 and not all_four
            onc[p, t] = not any(inside[i][4] for i in on_route)

    nc = np.ones(n)
    nc_time = np.full(n, np.inf)
    for p in range(n):
        ignore = set()
        for t in range(t_len):
            ego_poly = shapely.Polygon(coords[p][t][:4])
            for j in range(obs.num_tracks):
                if not obs.present[t, j] or j in ignore or not ego_poly.intersects(track_polys[t, j]):
                    continue
                st = states[p, t]
                speed = math.hypot(st[3], st[4])
                cen = track_polys[t, j].centroid
                if speed <= 0.05:
                    kind = "stopped_ego"
                elif (not is_agent[j]) or first_speed[j] <= 0.05:
                    kind = "stopped_track"
                elif _angle(st[0], st[1], st[2], cen.x, cen.y) > math.radians(150):
                    kind = "rear"
                elif shapely.LineString([coords[p][t][0], coords[p][t][3]]).intersects(track_polys[t, j]):
                    kind = "front"
                else:
                    kind = "lateral"
                if kind in ("stopped_track", "front") or (kind == "lateral" and (ml[p, t] or nd[p, t])):
                    nc[p] = min(nc[p], 0.0 if is_agent[j] else 0.5)
                    nc_time[p] = min(nc_time[p], t)
                else:
                    ignore.add(j)

    dac = np.array([0.0 if nd[p].any() else 1.0 for p in range(n)])

    ddc = np.ones(n)
    for p in range(n):
        prog = [0.0] + [math.dist(coords[p][t][4], coords[p][t - 1][4]) for t in range(1, t_len)]
        prog = [d if onc[p, t] else 0.0 for t, d in enumerate(prog)]
        worst = max(sum(prog[max(0, t - 10): t + 1]) for t in range(t_len))
        ddc[p] = 1.0 if worst < 2.0 else (0.5 if worst < 6.0 else 0.0)

    ttc = np.ones(n)
    ttc_time = np.full(n, np.inf)
    for p in range(n):
        ignore = set()
        for t in range(t_len):
            st = states[p, t]
            speed = math.hypot(st[3], st[4])
            for k in (0, 3, 6, 9):
                dtk = float(k) * 0.1
                ring = [(c[0] + math.cos(st[2]) * speed * dtk, c[1] + math.sin(st[2]) * speed * dtk)
                        for c in coords[p][t][:4]]
                poly = shapely.Polygon(ring)
                for j in range(obs.num_tracks):
                    if not obs.present[t + k, j] or not poly.intersects(track_polys[t + k, j]):
                        continue
                    if j in ignore or speed < 0.005:
                        continue
                    cen = track_polys[t + k, j].centroid
                    ang = _angle(st[0], st[1], st[2], cen.x, cen.y)
                    in_inter = any(polys[i].contains(shapely.Point(st[0], st[1])) for i in intersections)
                    ahead = ang < math.radians(30)
                    behind = ang > math.radians(150)
                    if ahead or ((ml[p, t] or nd[p, t] or in_inter) and not behind):
                        ttc[p] = 0.0
                        ttc_time[p] = min(ttc_time[p], t)
                    else:
                        ignore.add(j)

    line = shapely.LineString([tuple(p) for p in mp.centerline[:, :2]])
    progress = np.array([max(0.0, line.project(shapely.Point(coords[p][-1][4]))
                             - line.project(shapely.Point(coords[p][0][4]))) for p in range(n)])
    return {"nc": nc, "dac": dac, "ddc": ddc, "ttc": ttc, "c": _comfort(states), "progress": progress,
            "nc_time": nc_time, "ttc_time": ttc_time}


def reference_pairwise(metrics: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """NAVSIM's _aggregate_scores on each pair (row 0, row i), for i >= 1."""
    out = {k: [] for k in ("nc", "dac", "ep", "ttc", "c", "ddc", "score")}
    for i in range(1, len(metrics["nc"])):
        idx = [0, i]
        mult = np.array([metrics["nc"][q] * metrics["dac"][q] for q in idx])
        raw = np.array([metrics["progress"][q] for q in idx]) * mult
        if raw.max() > 5.0:
            ep = raw / raw.max()
        else:
            ep = np.ones(2)
            ep[mult == 0.0] = 0.0
        weighted = (5 * ep[1] + 5 * metrics["ttc"][i] + 2 * metrics["c"][i] + 0 * metrics["ddc"][i]) / 12
        out["nc"].append(metrics["nc"][i])
        out["dac"].append(metrics["dac"][i])
        out["ep"].append(ep[1])
        out["ttc"].append(metrics["ttc"][i])
        out["c"].append(metrics["c"][i])
        out["ddc"].append(metrics["ddc"][i])
        out["score"].append(mult[1] * weighted)
    return {k: np.array(v) for k, v in out.items()}
