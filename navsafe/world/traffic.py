"""The traffic simulation of the embedded world (10 Hz): vehicles and cyclists following lane
paths with IDM, traffic lights with yellow phases, pedestrians on sidewalks and crosswalks,
static objects, and the privileged rule-based ego driver whose log is the human trajectory.

All positions are box centres in the local map frame (m); headings in rad; speeds along the
path (m/s). The ego's logged pose is its rear axle, 1.461 m behind the centre (nuPlan Pacifica).
"""

from __future__ import annotations

import bisect
import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from navsafe.world.network import RoadNetwork

DT_S = 0.1
REAR_AXLE_TO_CENTER_M = 1.461
EGO_SIZE_M = (5.176, 2.297, 1.777)


@dataclass
class Path:
    """A polyline through consecutive edges; ``s`` is arc length (m)."""

    xy: np.ndarray
    edge_ids: list[str]
    edge_start_s: np.ndarray

    def __post_init__(self) -> None:
        seg = np.hypot(*np.diff(self.xy, axis=0).T)
        self.s = np.concatenate([[0.0], np.cumsum(seg)])
        # tangent from central differences: smooth headings for interpolation
        d = np.gradient(self.xy, axis=0)
        self.heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        dh = np.gradient(self.heading) / np.maximum(np.gradient(self.s), 1e-6)
        self.curvature = np.abs(dh)
        self._knots = (self.s.tolist(), self.xy[:, 0].tolist(), self.xy[:, 1].tolist(), self.heading.tolist())

    @property
    def length_m(self) -> float:
        return float(self.s[-1])

    def pose(self, s: float | np.ndarray, lateral_m: float | np.ndarray = 0.0) -> np.ndarray:
        """``(..., 3)`` x, y, heading at arc length ``s`` offset ``lateral_m`` to the left."""
        if isinstance(s, float | int) and isinstance(lateral_m, float | int):
            return self._pose_at(float(s), float(lateral_m))
        s = np.clip(s, 0.0, self.length_m)
        x = np.interp(s, self.s, self.xy[:, 0])
        y = np.interp(s, self.s, self.xy[:, 1])
        h = np.interp(s, self.s, self.heading)
        return np.stack([x - np.sin(h) * lateral_m, y + np.cos(h) * lateral_m, h], axis=-1)

    def _pose_at(self, s: float, lateral_m: float) -> np.ndarray:
        """:meth:`pose` of one arc length without arrays: the same arithmetic as ``np.interp``
        (``slope * (s - s_j) + v_j`` on the segment with ``s_j <= s < s_j+1``), so the same bits."""
        knots, xs, ys, hs = self._knots
        s = min(max(s, 0.0), knots[-1])
        j = bisect.bisect_right(knots, s) - 1
        if j >= len(knots) - 1:
            x, y, h = xs[-1], ys[-1], hs[-1]
        else:
            d = s - knots[j]
            span = knots[j + 1] - knots[j]
            x = (xs[j + 1] - xs[j]) / span * d + xs[j]
            y = (ys[j + 1] - ys[j]) / span * d + ys[j]
            h = (hs[j + 1] - hs[j]) / span * d + hs[j]
        return np.array([x - math.sin(h) * lateral_m, y + math.cos(h) * lateral_m, h])

    def edge_at(self, s: float) -> int:
        return int(np.searchsorted(self.edge_start_s, s, side="right") - 1)


def build_path(net: RoadNetwork, edge_ids: list[str]) -> Path:
    pieces, starts, total = [], [], 0.0
    for i, eid in enumerate(edge_ids):
        xy = net.edges[eid].xy
        if i > 0:
            xy = xy[1:] if np.hypot(*(xy[0] - pieces[-1][-1])) < 0.3 else xy
        starts.append(total)
        seg = np.hypot(*np.diff(np.vstack([pieces[-1][-1:], xy]) if pieces else xy, axis=0).T)
        total += float(seg.sum())
        pieces.append(xy)
    return Path(np.vstack(pieces), list(edge_ids), np.array(starts))


@dataclass
class DriverParams:
    """IDM parameters with human-like variation."""

    desired_speed_mps: float
    headway_s: float = 1.5
    accel_mps2: float = 1.4
    comfort_decel_mps2: float = 2.2
    min_gap_m: float = 2.5
    lateral_accel_mps2: float = 2.0
    lateral_offset_m: float = 0.0
    yellow_go_margin_s: float = 0.0
    pedestrian_margin_m: float = 0.6
    #: how long after a light changes, or a conditional stop (a hold: someone stepping onto the
    #: crosswalk, a gap closing) becomes needed, the driver acts on it (s; 0: at once); the ego
    #: also notices the car ahead slowing only this long after it began (see ``_perceived_leader``)
    reaction_time_s: float = 0.0
    #: how far ahead the driver sees (m of gap; fog, heavy rain, night): a car on the path beyond
    #: it is not there to them, and one coming within it is noticed ``reaction_time_s`` later
    visibility_m: float = math.inf


@dataclass
class Actor:
    track_token: str
    kind: str  # vehicle | pedestrian | bicycle | traffic_cone | barrier | czone_sign | generic_object
    size_m: tuple[float, float, float]
    path: Path | None
    s_m: float
    speed_mps: float
    params: DriverParams | None = None
    active: bool = True
    is_ego: bool = False
    fixed_pose: np.ndarray | None = None  # static objects
    walk: np.ndarray | None = None  # pedestrians: (K, 2) polyline
    walk_s: np.ndarray | None = None
    wait_until_s: float = 0.0
    ignores_lights: bool = False
    stopped_forever: bool = False
    holds: list = field(default_factory=list)  # [Hold]: conditional stop points along the path
    history: list = field(default_factory=list)
    #: (t_s, gap_m, leader_speed_mps, own s_m) of the last reaction time: what the ego saw of its leader
    leader_seen: list = field(default_factory=list)

    def pose(self) -> np.ndarray:
        if self.fixed_pose is not None:
            return self.fixed_pose
        if self.walk is not None:
            return _walk_pose(self.walk, self.walk_s, self.s_m)
        lat = self.params.lateral_offset_m if self.params else 0.0
        return self.path.pose(self.s_m, lat)

    def velocity_xy(self) -> np.ndarray:
        h = self.pose()[2]
        return self.speed_mps * np.array([math.cos(h), math.sin(h)])


def _walk_pose(xy, s_arr, s):
    s = min(max(s, 0.0), float(s_arr[-1]))
    i = min(int(np.searchsorted(s_arr, s, side="right") - 1), len(xy) - 2)
    t = (s - s_arr[i]) / max(s_arr[i + 1] - s_arr[i], 1e-9)
    p = xy[i] + t * (xy[i + 1] - xy[i])
    d = xy[i + 1] - xy[i]
    return np.array([p[0], p[1], math.atan2(d[1], d[0])])


def walk_polyline(points) -> tuple[np.ndarray, np.ndarray]:
    xy = np.asarray(points, dtype=float)
    return xy, np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(xy, axis=0).T))])


#: a closing car ahead nearer than this time to collision is braked for at once (s), whatever the
#: driver's reaction time: the instinctive response to a looming obstacle
INSTINCT_TTC_S = 1.2


@dataclass
class Hold:
    """A conditional stop point: while ``blocked(sim, actor)`` is true (and the actor's front has
    not passed ``s_stop_m`` by more than a metre), the point acts as a standing obstacle.
    ``min_wait_s`` forces a full stop first (stop signs)."""

    s_stop_m: float
    blocked: Callable
    min_wait_s: float = 0.0
    waited_s: float = 0.0
    released: bool = False
    #: the stop becomes needed all of a sudden (someone stepping onto the crosswalk): the driver acts
    #: on it only ``reaction_time_s`` after it became blocked. Gap acceptance (roundabouts, merges,
    #: yields) is watched for, and acted on at once
    sudden: bool = False
    #: since when ``blocked`` has been true without a break (s; None: not blocked)
    blocked_since_s: float | None = None


class SignalPlan:
    """Fixed-time signal plans: each group cycles green -> yellow -> red with all-red gaps."""

    def __init__(self, net: RoadNetwork, offset_s: float = 0.0) -> None:
        self.net = net
        self.offset_s = offset_s
        self.overrides: dict[str, list[tuple[float, str]]] = {}  # group -> [(time_s, state)] sorted

    def state(self, group: str, t_s: float) -> str:
        if group in self.overrides:
            state = "green"
            for t0, st in self.overrides[group]:
                if t_s >= t0:
                    state = st
            return state
        site = group.split("/")[0]
        sig = self.net.signals[site]
        groups = sig["groups"]
        g, y, r = sig["green_s"], sig["yellow_s"], sig["all_red_s"]
        cycle = len(groups) * (g + y + r)
        k = groups.index(group)
        tc = (t_s + self.offset_s + sig.get("phase_offset_s", 0.0)) % cycle - k * (g + y + r)
        if 0 <= tc < g:
            return "green"
        if g <= tc < g + y:
            return "yellow"
        return "red"

    def traffic_lights(self, t_s: float) -> list[tuple[int, bool]]:
        """NAVSIM's (lane_connector_id, is_red) list; yellow is not red (nuPlan's status)."""
        out = []
        for group, conns in self.net.light_groups.items():
            red = self.state(group, t_s) == "red"
            out.extend((int(c), red) for c in conns)
        return sorted(out)

    def time_to_change(self, group: str, t_s: float, horizon_s: float = 30.0) -> float:
        now = self.state(group, t_s)
        for k in range(1, int(horizon_s / DT_S)):
            if self.state(group, t_s + k * DT_S) != now:
                return k * DT_S
        return horizon_s


class TrafficSim:
    """Steps all actors at 10 Hz. Vehicles: IDM toward the nearest obstacle in their corridor
    (actors, red or yellow-stop lines, curves ahead); pedestrians walk their polyline and wait
    at crosswalks while vehicles are close."""

    def __init__(self, net: RoadNetwork, signals: SignalPlan, rng: np.random.Generator) -> None:
        self.net = net
        self.signals = signals
        self.rng = rng
        self.actors: list[Actor] = []
        self.t_s = 0.0
        self.stop_zones: list[tuple[np.ndarray, float, float]] = []  # (xy, radius, until_s): temporary stops

    def actors_near(self, xy, radius_m: float, kinds: tuple[str, ...] = ("vehicle", "bicycle"),
                    exclude: Actor | None = None) -> list[Actor]:
        out = []
        for a in self.actors:
            if a is exclude or not a.active or a.kind not in kinds:
                continue
            p = a.pose()
            if math.hypot(p[0] - xy[0], p[1] - xy[1]) < radius_m:
                out.append(a)
        return out

    def time_to_point(self, actor: Actor, xy) -> float:
        """Seconds until ``actor`` reaches the point nearest ``xy`` on its path (inf if behind / none)."""
        if actor.path is None:
            return math.inf
        d = np.hypot(actor.path.xy[:, 0] - xy[0], actor.path.xy[:, 1] - xy[1])
        j = int(d.argmin())
        if d[j] > 3.0:
            return math.inf
        ahead = actor.path.s[j] - actor.s_m
        if ahead < -0.5 * actor.size_m[0] - 2.0:
            return math.inf
        return max(ahead, 0.0) / max(actor.speed_mps, 0.5)

    def time_to_zone(self, actor: Actor, center, radius_m: float) -> float:
        """Seconds until ``actor``'s path (from its position on) first comes within ``radius_m``
        of ``center``; 0 if it is inside now, inf if its path never does."""
        if actor.path is None:
            return math.inf
        p = actor.pose()
        if math.hypot(p[0] - center[0], p[1] - center[1]) < radius_m:
            return 0.0
        ahead = actor.path.s > actor.s_m
        d = np.hypot(actor.path.xy[:, 0] - center[0], actor.path.xy[:, 1] - center[1])
        inside = np.flatnonzero(ahead & (d < radius_m))
        if inside.size == 0:
            return math.inf
        return float(actor.path.s[inside[0]] - actor.s_m) / max(actor.speed_mps, 0.5)

    def add(self, actor: Actor) -> Actor:
        self.actors.append(actor)
        return actor

    def step(self) -> None:
        poses = np.array([a.pose() for a in self.actors]) if self.actors else np.zeros((0, 3))
        active = np.array([a.active for a in self.actors], dtype=bool)
        accel = np.zeros(len(self.actors))
        for i, a in enumerate(self.actors):
            if not a.active or a.fixed_pose is not None:
                continue
            if a.walk is not None:
                continue
            if a.stopped_forever:
                accel[i] = -min(4.0, a.speed_mps / DT_S)
                continue
            accel[i] = self._idm(i, a, poses, active)
        for i, a in enumerate(self.actors):
            if not a.active or a.fixed_pose is not None:
                continue
            if a.walk is not None:
                self._walk(a, poses, active)
                continue
            v_new = max(0.0, a.speed_mps + accel[i] * DT_S)
            a.s_m += 0.5 * (a.speed_mps + v_new) * DT_S
            a.last_accel_mps2 = (v_new - a.speed_mps) / DT_S
            a.speed_mps = v_new
            if a.path is not None and a.s_m >= a.path.length_m - 0.5 and not a.is_ego:
                a.active = False
        self.t_s += DT_S

    # ------------------------------------------------------------------------------------ IDM
    def _idm(self, i: int, a: Actor, poses: np.ndarray, active: np.ndarray) -> float:
        p = a.params
        path = a.path
        v = a.speed_mps
        look = max(40.0, v * 5.0)
        gap, v_lead = self._leader(i, a, poses, active, look)
        if gap > p.visibility_m:
            gap, v_lead = 1e9, 0.0
        if a.is_ego and p.reaction_time_s > 0.0:
            gap, v_lead = self._perceived_leader(a, gap, v_lead)
        # stop lines are IDM obstacles (as PDM-Closed treats red lights); the IDM keeps
        # ``min_gap_m`` to an obstacle, so shift the line by it to stop half a metre before it
        stop_gap = self._stop_line_gap(a)
        if stop_gap is not None and stop_gap + p.min_gap_m - 0.5 < gap:
            gap, v_lead = stop_gap + p.min_gap_m - 0.5, 0.0
        hold_gap = self._hold_gap(a)
        # curve speed: the slowest admissible speed ahead, reachable by comfortable braking
        s_ahead = np.linspace(a.s_m, min(a.s_m + look, path.length_m), 25)
        kappa = np.interp(s_ahead, path.s, path.curvature)
        v_curve = np.sqrt(p.lateral_accel_mps2 / np.maximum(kappa, 1e-4))
        v_allow = np.sqrt(v_curve**2 + 2 * p.comfort_decel_mps2 * (s_ahead - a.s_m))
        v0 = max(0.5, min(p.desired_speed_mps, float(v_allow.min())))
        s_star = p.min_gap_m + max(0.0, v * p.headway_s + v * (v - v_lead) / (2 * math.sqrt(p.accel_mps2 * p.comfort_decel_mps2)))
        free = 1.0 - (v / v0) ** 4
        inter = (s_star / max(gap, 0.1)) ** 2 if gap < 200 else 0.0
        acc = p.accel_mps2 * (free - inter)
        # what the road alone asks for (desired speed, curves, the path's end): no leader, light or hold
        # (min(max(.)) is np.clip on one float, NaN included, without its dispatch)
        a.road_accel_mps2 = float(min(max(min(p.accel_mps2 * free, 0.0) if a.is_ego and path.length_m - a.s_m < 15.0
                                          else p.accel_mps2 * free, -6.0), p.accel_mps2))
        if hold_gap is not None:
            # yielding (holds): brake late, as people do, at the constant deceleration that stops
            # half a metre before the point, once that deceleration reaches 2 m/s^2; up to 4 m/s^2,
            # and up to 6 (an emergency stop) when a late reaction left less room
            room = max(hold_gap - 0.5, 0.05)
            need = v * v / (2.0 * room)
            cap = 6.0 if p.reaction_time_s > 0.0 and any(h.sudden for h in a.holds) else 4.0
            if need > 2.0 or hold_gap < 1.0:
                acc = min(acc, -min(need, cap) if v > 0.05 else -v / DT_S)
        if a.is_ego and path.length_m - a.s_m < 15.0:
            acc = min(acc, 0.0)
        return float(min(max(acc, -6.0), p.accel_mps2))

    def _perceived_leader(self, a: Actor, gap_m: float, v_lead_mps: float) -> tuple[float, float]:
        """The gap and leader speed the human driver acts on: a car ahead that starts to slow is
        noticed only ``reaction_time_s`` later (until then the driver assumes it kept the speed it
        had then), and so is something that comes into the path ahead where there was nothing
        (the end of a queue, a stopped car, the cones of road works), unless it is already close
        and closing (a time to collision under :data:`INSTINCT_TTC_S`, or inside the minimum gap
        plus a metre), which is acted on at once. A leader that goes faster than assumed is taken
        as it is."""
        seen = a.leader_seen
        seen.append((self.t_s, gap_m, v_lead_mps, a.s_m))
        tau = a.params.reaction_time_s
        while len(seen) > 1 and seen[1][0] <= self.t_s - tau + 1e-9:
            seen.pop(0)
        t0, gap0, v0, s0 = seen[0]
        if self.t_s - t0 < tau - 1e-9 or gap_m >= 1e8:
            return gap_m, v_lead_mps
        closing = a.speed_mps - v_lead_mps
        if gap_m < a.params.min_gap_m + 1.0 or (closing > 0.0 and gap_m < INSTINCT_TTC_S * closing):
            return gap_m, v_lead_mps
        if gap0 >= 1e8:  # nothing was ahead a reaction time ago: not noticed yet
            return 1e9, 0.0
        assumed = gap0 + v0 * (self.t_s - t0) - (a.s_m - s0)
        if assumed <= gap_m:
            return gap_m, v_lead_mps
        return assumed, max(v0, v_lead_mps)

    def _leader(self, i: int, a: Actor, poses: np.ndarray, active: np.ndarray, look: float) -> tuple[float, float]:
        path = a.path
        mask = active.copy()
        mask[i] = False
        if not mask.any():
            return 1e9, 0.0
        pts_s = np.arange(a.s_m, min(a.s_m + look, path.length_m) + 1e-9, 1.0)
        if len(pts_s) < 2:
            return 1e9, 0.0
        lat = a.params.lateral_offset_m if a.params else 0.0
        pts = path.pose(pts_s, lat)
        idx = np.flatnonzero(mask)
        others = poses[idx, :2]
        d = np.hypot(others[:, None, 0] - pts[None, :, 0], others[:, None, 1] - pts[None, :, 1])
        j = d.argmin(axis=1)
        dmin = d[np.arange(len(idx)), j]
        best_gap, best_v = 1e9, 0.0
        for k, actor_index in enumerate(idx):
            other = self.actors[actor_index]
            # people on foot get a wider berth (wider still where there are no lanes: car parks)
            margin = a.params.pedestrian_margin_m if other.walk is not None else 0.2
            half_w = 0.5 * (a.size_m[1] + other.size_m[1]) + margin
            if dmin[k] > half_w or j[k] == 0 and pts_s[0] == a.s_m and dmin[k] > 0.5 * a.size_m[0]:
                continue
            ahead = pts_s[j[k]] - a.s_m
            if ahead <= 0.0:
                continue
            # heading agreement: crossing pedestrians and oncoming traffic count as standing
            h_rel = abs((poses[actor_index, 2] - pts[j[k], 2] + math.pi) % (2 * math.pi) - math.pi)
            v_along = other.speed_mps * math.cos(h_rel) if h_rel < math.pi / 3 else 0.0
            gap = ahead - 0.5 * (a.size_m[0] + other.size_m[0])
            if gap < best_gap:
                best_gap, best_v = gap, v_along
        return best_gap, best_v

    def _hold_gap(self, a: Actor) -> float | None:
        best = None
        front = a.s_m + 0.5 * a.size_m[0]
        for h in a.holds:
            if h.released:
                continue
            dist = h.s_stop_m - front
            if dist < -1.0:
                h.released = True
                continue
            if dist < 1.5 and a.speed_mps < 0.3:
                h.waited_s += DT_S
            blocked = h.waited_s < h.min_wait_s or bool(h.blocked(self, a))
            if not blocked and h.waited_s >= h.min_wait_s and dist < 1.5:
                h.released = True
                continue
            if not blocked:
                h.blocked_since_s = None
            elif h.blocked_since_s is None:  # blocked from the clip's start: known all along
                h.blocked_since_s = self.t_s if self.t_s > 0.0 else -math.inf
            if blocked and h.sudden and self.t_s - h.blocked_since_s < a.params.reaction_time_s:
                continue  # not yet acted on
            if blocked:
                best = max(dist, 0.0) if best is None else min(best, max(dist, 0.0))
        return best

    def _stop_line_gap(self, a: Actor) -> float | None:
        """Gap to the end of the current or next lane when its connector's light says stop."""
        if a.ignores_lights:
            return None
        path = a.path
        e = path.edge_at(a.s_m)
        for k in (e, e + 1):
            if k + 1 >= len(path.edge_ids):
                return None
            edge = self.net.edges[path.edge_ids[k]]
            nxt = self.net.edges[path.edge_ids[k + 1]]
            if edge.kind != "lane" or nxt.light_group is None:
                continue
            end_s = path.edge_start_s[k + 1] - 0.7  # the stop line at the lane's end
            dist = end_s - (a.s_m + 0.5 * a.size_m[0])
            if dist < -1.0:
                return None  # already past the stop line: go on
            state = self.signals.state(nxt.light_group, self.t_s)
            if state == "green":
                return None
            if a.params.reaction_time_s > 0 and self.signals.state(
                    nxt.light_group, self.t_s - a.params.reaction_time_s) == "green":
                return None  # the change is not yet acted on (what is left of the yellow is real)
            if state == "yellow":
                # dilemma zone (permissive yellow): go if the stop line is reached before red or a
                # comfortable stop is impossible, else stop
                t_left = self.signals.time_to_change(nxt.light_group, self.t_s)
                # who sees the yellow late brakes harder to stop (4.5 m/s^2 instead of 3)
                can_stop = a.speed_mps**2 / (2 * (4.5 if a.params.reaction_time_s > 0 else 3.0)) < dist
                will_clear = dist / max(a.speed_mps, 0.1) < t_left + a.params.yellow_go_margin_s
                if will_clear or not can_stop:
                    return None
            return max(dist, 0.0)
        return None

    # ------------------------------------------------------------------------------ pedestrians
    def _walk(self, a: Actor, poses: np.ndarray, active: np.ndarray) -> None:
        if self.t_s < a.wait_until_s:
            a.speed_mps = 0.0
            return
        speed = a.params.desired_speed_mps if a.params else 1.3
        # pedestrians do not walk into cars: wait while the next 1.5 m of the walk is blocked
        ahead = _walk_pose(a.walk, a.walk_s, a.s_m + 1.5)
        for other, pose, on in zip(self.actors, poses, active):
            if not on or other is a or other.kind not in ("vehicle", "bicycle") or other.walk is not None:
                continue
            c, s_ = math.cos(pose[2]), math.sin(pose[2])
            dx, dy = ahead[0] - pose[0], ahead[1] - pose[1]
            if abs(c * dx + s_ * dy) < 0.5 * other.size_m[0] + 0.8 and abs(-s_ * dx + c * dy) < 0.5 * other.size_m[1] + 0.8:
                a.speed_mps = 0.0
                return
        a.speed_mps = speed
        a.s_m += speed * DT_S
        if a.s_m >= a.walk_s[-1]:
            a.s_m = float(a.walk_s[-1])
            a.speed_mps = 0.0
