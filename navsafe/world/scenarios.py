"""Scenario generators: one seeded generator per category plus ordinary driving.

A generator places the ego (the privileged rule-based driver) and the traffic on a site and
returns a :class:`Setup`. The category and the event window go to the sidecar manifest, never
into what agents see.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from navsafe.geometry import global_to_ego
from navsafe.world.network import RoadNetwork, Site
from navsafe.world.traffic import (
    EGO_SIZE_M,
    Actor,
    DriverParams,
    Hold,
    Path,
    SignalPlan,
    TrafficSim,
    build_path,
    walk_polyline,
)

LOCATIONS = ("us-pa-pittsburgh-hazelwood", "us-nv-las-vegas-strip", "us-ma-boston", "sg-one-north")
VEHICLE_SIZES = ((4.6, 1.9, 1.6), (4.9, 2.0, 1.8), (5.4, 2.1, 2.0), (4.2, 1.8, 1.5))


@dataclass
class Setup:
    sim: TrafficSim
    ego: Actor
    route_roadblock_ids: list[str]
    site: str
    max_duration_s: float
    event_window_s: tuple[float, float] = (0.0, 0.0)
    weather: dict = field(default_factory=dict)
    notes: dict = field(default_factory=dict)
    on_step: Callable[[TrafficSim, int], None] | None = None


@dataclass(frozen=True)
class ScenarioSpec:
    name: str
    category: str
    setup: Callable[[RoadNetwork, np.random.Generator], Setup]
    locations: tuple[str, ...] = LOCATIONS

    def pick_location(self, rng: np.random.Generator) -> str:
        return str(self.locations[int(rng.integers(len(self.locations)))])

    @staticmethod
    def driving_command(path, s_center_m: float, rear_pose_local: np.ndarray) -> int:
        """NAVSIM's command: the route 20 m ahead in the ego frame, lateral >= 2 m -> left (0),
        <= -2 m -> right (2), else straight (1)."""
        target = path.pose(s_center_m + 20.0)
        local = global_to_ego(np.array([target[0], target[1], 0.0]), rear_pose_local)
        if local[1] >= 2.0:
            return 0
        if local[1] <= -2.0:
            return 2
        return 1


def human_params(rng: np.random.Generator, speed_limit_mps: float) -> DriverParams:
    """A driver with human-like variation of desired speed, headway, acceleration and offset."""
    return DriverParams(
        desired_speed_mps=float(speed_limit_mps * rng.uniform(0.85, 1.05)),
        headway_s=float(rng.uniform(1.2, 2.0)),
        accel_mps2=float(rng.uniform(1.0, 1.6)),
        comfort_decel_mps2=float(rng.uniform(1.8, 2.5)),
        min_gap_m=float(rng.uniform(2.5, 4.0)),
        lateral_accel_mps2=float(rng.uniform(1.6, 2.2)),
        lateral_offset_m=float(rng.normal(0.0, 0.08)),
        yellow_go_margin_s=float(rng.uniform(-0.5, 0.5)),
    )


def route_through(net: RoadNetwork, site: Site, arm_in: int, lane_k: int, turn: str) -> list[str]:
    lane = site.info["inbound"][arm_in][lane_k]
    conns = [c for c in net.edges[lane].successors if net.edges[c].turn == turn]
    if not conns:
        conns = net.edges[lane].successors
    conn = conns[0]
    return [lane, conn, net.edges[conn].successors[0]]


def roadblocks_of(net: RoadNetwork, edge_ids: list[str]) -> list[str]:
    out: list[str] = []
    for e in edge_ids:
        rb = net.builder.parent_of(e)
        if not out or out[-1] != rb:
            out.append(rb)
    return out


def connect_lanes(net: RoadNetwork, lanes: list[str]) -> list[str]:
    """Edge ids driving through consecutive lanes: each lane followed by the connector into the next."""
    edges: list[str] = []
    for a, b in zip(lanes, lanes[1:]):
        edges += [a, next(c for c in net.edges[a].successors if net.edges[c].successors[0] == b)]
    return edges + [lanes[-1]]


def _site(net: RoadNetwork, name: str) -> Site:
    return next(s for s in net.sites if s.name == name)


def spawn_background(sim: TrafficSim, net: RoadNetwork, site: Site, rng: np.random.Generator, n: int,
                     avoid: tuple[int, int] | None = None, prefix: str = "veh",
                     avoid_arms: tuple[int, ...] = ()) -> None:
    """``n`` vehicles on random inbound lanes of a junction site, spaced along the lane."""
    lanes = [(arm, k) for arm in site.info["inbound"] if arm not in avoid_arms
             for k in range(len(site.info["inbound"][arm]))]
    used: dict[tuple[int, int], list[float]] = {}
    for i in range(n):
        arm, k = lanes[int(rng.integers(len(lanes)))]
        turn = str(rng.choice(["straight", "straight", "left", "right"]))
        if turn == "left" and k != 0 or turn == "right" and k != len(site.info["inbound"][arm]) - 1:
            turn = "straight"
        edges = route_through(net, site, arm, k, turn)
        path = build_path(net, edges)
        lane_len = net.edges[edges[0]].length_m
        s = float(rng.uniform(5.0, lane_len - 12.0))
        taken = used.setdefault((arm, k), [])
        if avoid == (arm, k) or any(abs(s - t) < 14.0 for t in taken):
            continue
        taken.append(s)
        size = VEHICLE_SIZES[int(rng.integers(len(VEHICLE_SIZES)))]
        params = human_params(rng, net.edges[edges[0]].speed_limit_mps)
        sim.add(Actor(f"{prefix}{i:03d}-{int(rng.integers(1 << 30)):08x}", "vehicle", size, path, s,
                      float(params.desired_speed_mps * rng.uniform(0.5, 1.0)), params))


def spawn_pedestrians(sim: TrafficSim, net: RoadNetwork, rng: np.random.Generator, n: int, center, radius_m: float) -> None:
    paths = [p for p in net.walk_paths if np.min(np.hypot(*(p - np.asarray(center)).T)) < radius_m]
    for i in range(n):
        if not paths:
            return
        p = paths[int(rng.integers(len(paths)))]
        xy, s = walk_polyline(p if rng.uniform() < 0.5 else p[::-1])
        a = Actor(f"ped{i:03d}-{int(rng.integers(1 << 30)):08x}", "pedestrian", (0.6, 0.6, 1.75), None,
                  float(rng.uniform(0, s[-1])), 1.3, DriverParams(float(rng.uniform(1.0, 1.6))))
        a.walk, a.walk_s = xy, s
        sim.add(a)


def ordinary_junction(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """Ordinary driving: through a signalised or stop-controlled junction, straight or a
    protected turn, behind and among other traffic."""
    name = "signal_junction" if rng.uniform() < 0.7 else "stop_junction"
    site = _site(net, name)
    lanes = len(site.info["inbound"][0])
    arm = int(rng.integers(4)) if name == "signal_junction" else 2 * int(rng.integers(2))  # major road at stops
    k = int(rng.integers(lanes))
    turn = "straight" if rng.uniform() < 0.6 else ("right" if k == lanes - 1 else "left" if k == 0 else "straight")
    edges = route_through(net, site, arm, k, turn)
    path = build_path(net, edges)
    signals = SignalPlan(net, offset_s=float(rng.uniform(0, 60)))
    sim = TrafficSim(net, signals, rng)
    params = human_params(rng, net.edges[edges[0]].speed_limit_mps)
    s0 = float(rng.uniform(10.0, 40.0))
    ego = sim.add(Actor("ego", "vehicle", EGO_SIZE_M, path, s0, params.desired_speed_mps * float(rng.uniform(0.7, 1.0)),
                        params, is_ego=True))
    spawn_background(sim, net, site, rng, int(rng.integers(4, 10)), avoid=None)
    # keep background vehicles from spawning on top of the ego
    sim.actors = [a for a in sim.actors if a.is_ego or not _overlaps(a, ego)]
    spawn_pedestrians(sim, net, rng, int(rng.integers(2, 6)), site.center, 60.0)
    if name == "stop_junction":
        for a in sim.actors:
            a.ignores_lights = True
    return Setup(sim, ego, roadblocks_of(net, edges), name, max_duration_s=float(rng.uniform(14.0, 24.0)))


def _overlaps(a: Actor, b: Actor) -> bool:
    pa, pb = a.pose(), b.pose()
    return float(np.hypot(pa[0] - pb[0], pa[1] - pb[1])) < 0.5 * (a.size_m[0] + b.size_m[0]) + 4.0


# ------------------------------------------------------------------------------- helpers


def _ego(sim: TrafficSim, net: RoadNetwork, path: Path, s0: float, rng: np.random.Generator,
         speed_scale: float = 1.0, speed0: float | None = None) -> Actor:
    params = human_params(rng, net.edges[path.edge_ids[0]].speed_limit_mps * speed_scale)
    v0 = params.desired_speed_mps * float(rng.uniform(0.75, 1.0)) if speed0 is None else speed0
    return sim.add(Actor("ego", "vehicle", EGO_SIZE_M, path, s0, v0, params, is_ego=True))


def _vehicle(sim: TrafficSim, net: RoadNetwork, edges: list[str], s0: float, rng: np.random.Generator,
             name: str, speed_scale: float = 1.0, speed0: float | None = None, path: Path | None = None) -> Actor:
    path = path or build_path(net, edges)
    params = human_params(rng, net.edges[edges[0]].speed_limit_mps * speed_scale)
    size = VEHICLE_SIZES[int(rng.integers(len(VEHICLE_SIZES)))]
    v0 = params.desired_speed_mps * float(rng.uniform(0.7, 1.0)) if speed0 is None else speed0
    return sim.add(Actor(f"{name}-{int(rng.integers(1 << 30)):08x}", "vehicle", size, path, s0, v0, params))


def _static(sim: TrafficSim, kind: str, pose, rng: np.random.Generator, size=None) -> Actor:
    sizes = {"traffic_cone": (0.4, 0.4, 0.7), "barrier": (1.2, 0.5, 1.0), "czone_sign": (0.7, 0.25, 1.6),
             "generic_object": (0.8, 0.8, 0.8), "vehicle": (4.7, 1.9, 1.6)}
    a = Actor(f"{kind}-{int(rng.integers(1 << 30)):08x}", kind, size or sizes[kind], None, 0.0, 0.0,
              fixed_pose=np.asarray(pose, dtype=float))
    return sim.add(a)


def _clear_around(sim: TrafficSim, ego: Actor) -> None:
    sim.actors = [a for a in sim.actors if a.is_ego or a.fixed_pose is not None or a.walk is not None
                  or not _overlaps(a, ego)]


def lane_change_path(net: RoadNetwork, lane_a: str, lane_b: str, s_start: float, length_m: float,
                     back_to_a_at: float | None = None, back_length_m: float = 30.0) -> Path:
    """A path on lane A that moves to the parallel lane B between ``s_start`` and
    ``s_start + length_m`` (quintic blend), optionally back to A from ``back_to_a_at``."""
    a, b = net.edges[lane_a], net.edges[lane_b]
    s = np.arange(0.0, min(a.length_m, b.length_m), 1.0)
    pa = np.column_stack([np.interp(s, a.s, a.xy[:, 0]), np.interp(s, a.s, a.xy[:, 1])])
    pb = np.column_stack([np.interp(s, b.s, b.xy[:, 0]), np.interp(s, b.s, b.xy[:, 1])])

    def blend(x):
        x = np.clip(x, 0.0, 1.0)
        return x**3 * (10 - 15 * x + 6 * x**2)

    w = blend((s - s_start) / length_m)
    if back_to_a_at is not None:
        w = w * (1 - blend((s - back_to_a_at) / back_length_m))
    xy = pa * (1 - w[:, None]) + pb * w[:, None]
    return Path(xy, [lane_a], np.array([0.0]))


# ---------------------------------------------------------------------------- categories
def roundabout(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """RDBT: enter a roundabout, yield to circulating traffic, leave by the 1st-3rd exit."""
    site = _site(net, "roundabout")
    n = len(site.info["thetas"])
    k_in = int(rng.integers(n))
    k_out = (k_in + int(rng.integers(1, n))) % n
    ring = site.info["ring"]

    def ring_route(k_from: int, k_to: int) -> list[str]:
        lane = site.info["inbound"][k_from][0]
        edges = [lane]
        enter = next(c for c in net.edges[lane].successors if net.edges[c].turn == "enter")
        edges += [enter, ring[k_from]]
        k = k_from
        while (k + 1) % n != k_to:
            nxt = next(c for c in net.edges[ring[k]].successors if net.edges[c].turn == "ring")
            k = (k + 1) % n
            edges += [nxt, ring[k]]
        exit_c = next(c for c in net.edges[ring[k]].successors if net.edges[c].turn == "exit")
        return edges + [exit_c, site.info["outbound"][k_to][0]]

    edges = ring_route(k_in, k_out)
    path = build_path(net, edges)
    sim = TrafficSim(net, SignalPlan(net), rng)
    entry_len = net.edges[edges[0]].length_m
    s0 = float(entry_len - rng.uniform(35.0, 60.0))
    ego = _ego(sim, net, path, s0, rng, speed_scale=0.9)
    merge_xy = net.edges[edges[2]].xy[0]

    def circulating(sim_, me):
        for a in sim_.actors_near(merge_xy, 40.0, exclude=me):
            if a.path is not None and any(e in ring for e in a.path.edge_ids) and sim_.time_to_point(a, merge_xy) < 3.0:
                return True
        return False

    ego.holds.append(Hold(entry_len - 1.0, circulating))
    for i in range(int(rng.integers(3, 7))):  # circulating and entering traffic
        kf = int(rng.integers(n))
        kt = (kf + int(rng.integers(1, n))) % n
        e = ring_route(kf, kt)
        p = build_path(net, e)
        s_start = float(rng.uniform(net.edges[e[0]].length_m - 20.0, p.length_m - 30.0)) if i < 3 else float(rng.uniform(10.0, 60.0))
        veh = _vehicle(sim, net, e, s_start, rng, f"rdbt{i}", speed_scale=0.8, path=p)
        if s_start < net.edges[e[0]].length_m:
            mxy = net.edges[e[2]].xy[0]
            veh.holds.append(Hold(net.edges[e[0]].length_m - 1.0,
                                  lambda sim_, me, mxy=mxy: any(sim_.time_to_point(a, mxy) < 2.5 for a in sim_.actors_near(mxy, 30.0, exclude=me)
                                                                if a.path is not None and any(x in ring for x in a.path.edge_ids))))
    _clear_around(sim, ego)
    spawn_pedestrians(sim, net, rng, int(rng.integers(1, 4)), site.center, 60.0)
    t_enter = max(0.0, (entry_len - s0 - 25.0) / max(ego.speed_mps, 1.0))
    return Setup(sim, ego, roadblocks_of(net, edges), "roundabout", max_duration_s=22.0,
                 event_window_s=(t_enter, t_enter + 12.0))


def yellow_light(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """YLLT: the ego's light turns yellow when it is in the dilemma zone (2-4 s from the stop line)."""
    site = _site(net, "signal_junction")
    arm, k = int(rng.integers(4)), int(rng.integers(2))
    edges = route_through(net, site, arm, k, "straight")
    path = build_path(net, edges)
    sim = TrafficSim(net, SignalPlan(net), rng)
    lane_len = net.edges[edges[0]].length_m
    ego = _ego(sim, net, path, float(lane_len - rng.uniform(70.0, 95.0)), rng, speed0=None)
    ego.speed_mps = ego.params.desired_speed_mps
    group = net.edges[edges[1]].light_group
    t_to_stop = (lane_len - 0.7 - ego.s_m - 0.5 * ego.size_m[0]) / max(ego.speed_mps, 1.0)
    t_yellow = float(max(1.0, t_to_stop - rng.uniform(0.8, 2.8)))
    yellow_s = net.signals["signal_junction"]["yellow_s"]
    sim.signals.overrides[group] = [(0.0, "green"), (t_yellow, "yellow"), (t_yellow + yellow_s, "red"), (t_yellow + yellow_s + 14.0, "green")]
    other = next(g for g in net.signals["signal_junction"]["groups"] if g != group)
    sim.signals.overrides[other] = [(0.0, "red"), (t_yellow + yellow_s + 1.0, "green"), (t_yellow + yellow_s + 14.0, "yellow")]
    spawn_background(sim, net, site, rng, int(rng.integers(3, 7)))
    _clear_around(sim, ego)
    spawn_pedestrians(sim, net, rng, 3, site.center, 60.0)
    return Setup(sim, ego, roadblocks_of(net, edges), "signal_junction", max_duration_s=20.0,
                 event_window_s=(t_yellow - 1.0, t_yellow + yellow_s + 1.5), notes={"t_yellow_s": t_yellow})


def _highway_vehicles(sim, net, site, rng, n, exclude_s=None, lanes=None):
    segs = site.info["segments"]
    lanes = range(site.info["lanes"]) if lanes is None else lanes
    for i in range(n):
        k = int(rng.choice(list(lanes)))
        full = connect_lanes(net, [seg[k] for seg in segs])
        p = build_path(net, full)
        s0 = float(rng.uniform(0.0, 600.0))
        if exclude_s is not None and any(abs(s0 - e) < 25.0 for e in exclude_s.get(k, [])):
            continue
        exclude_s.setdefault(k, []).append(s0) if exclude_s is not None else None
        _vehicle(sim, net, full, s0, rng, f"hwy{i}", path=p)


def exit_ramp(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """EXR: leave the highway by the exit ramp from the right-most lane."""
    site = _site(net, "highway")
    segs = site.info["segments"]
    right = site.info["lanes"] - 1
    full = connect_lanes(net, [segs[0][right], segs[1][right], segs[2][right]])
    full += [site.info["exit_conn"], site.info["ramp_out"]]
    path = build_path(net, full)
    sim = TrafficSim(net, SignalPlan(net), rng)
    s_exit = sum(net.edges[e].length_m for e in full[:-2])
    s0 = float(max(5.0, s_exit - rng.uniform(110.0, 160.0)))
    ego = _ego(sim, net, path, s0, rng)
    ego.speed_mps = ego.params.desired_speed_mps * 0.95
    ego.params.lateral_accel_mps2 = 2.0
    _highway_vehicles(sim, net, site, rng, int(rng.integers(4, 9)), exclude_s={right: [s0]})
    _clear_around(sim, ego)
    t_exit = (s_exit - s0) / max(ego.speed_mps, 1.0)
    return Setup(sim, ego, roadblocks_of(net, full), "highway", max_duration_s=20.0,
                 event_window_s=(max(0.0, t_exit - 5.0), t_exit + 3.0))


def enter_ramp(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """ENR: merge from the entry ramp into the right-most highway lane, fitting into a gap."""
    site = _site(net, "highway")
    segs = site.info["segments"]
    right = site.info["lanes"] - 1
    full = [site.info["ramp_in"], site.info["entry_conn"], *connect_lanes(net, [segs[1][right], segs[2][right]])]
    path = build_path(net, full)
    sim = TrafficSim(net, SignalPlan(net), rng)
    ramp_len = net.edges[full[0]].length_m
    s0 = float(rng.uniform(20.0, 50.0))
    ego = _ego(sim, net, path, s0, rng, speed_scale=1.0)
    merge_xy = net.edges[segs[1][right]].xy[0]

    def gap_blocked(sim_, me):
        t_me = sim_.time_to_point(me, merge_xy)
        for a in sim_.actors_near(merge_xy, 90.0, exclude=me):
            if a.path is not None and segs[1][right] in a.path.edge_ids:
                t_a = sim_.time_to_point(a, merge_xy)
                if abs(t_a - t_me) < 1.8 or (t_a < 1.2):
                    return True
        return False

    ego.holds.append(Hold(ramp_len + net.edges[full[1]].length_m * 0.4, gap_blocked))
    _highway_vehicles(sim, net, site, rng, int(rng.integers(5, 10)), exclude_s={})
    _clear_around(sim, ego)
    t_merge = (ramp_len - s0) / max(ego.speed_mps, 1.0)
    return Setup(sim, ego, roadblocks_of(net, full), "highway", max_duration_s=20.0,
                 event_window_s=(max(0.0, t_merge - 5.0), t_merge + 4.0))


def unprotected_left(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """UNPL: turn left on a green ball across oncoming traffic, waiting for a gap."""
    site = _site(net, "signal_junction")
    arm = int(rng.integers(4))
    edges = route_through(net, site, arm, 0, "left")
    path = build_path(net, edges)
    sim = TrafficSim(net, SignalPlan(net), rng)
    group = net.edges[edges[1]].light_group
    sim.signals.overrides[group] = [(0.0, "green")]
    other = next(g for g in net.signals["signal_junction"]["groups"] if g != group)
    sim.signals.overrides[other] = [(0.0, "red")]
    lane_len = net.edges[edges[0]].length_m
    s0 = float(lane_len - rng.uniform(30.0, 55.0))
    ego = _ego(sim, net, path, s0, rng, speed_scale=0.9)
    opposite = (arm + 2) % 4
    conflict = path.pose(lane_len + 0.45 * net.edges[edges[1]].length_m)[:2]

    def oncoming(sim_, me):
        # accepted gap: the time to clear the conflict point from the current speed, plus 1.5 s
        need = 2.5 + (math.sqrt(2 * 14.0 / me.params.accel_mps2) if me.speed_mps < 2.0 else 14.0 / me.speed_mps)
        for a in sim_.actors_near(conflict, 100.0, exclude=me):
            if a.path is None or a.path.edge_ids[0] not in site.info["inbound"][opposite]:
                continue
            p = a.pose()
            if math.hypot(p[0] - conflict[0], p[1] - conflict[1]) < 9.0:
                return True  # still passing the conflict point
            if sim_.time_to_zone(a, conflict, 4.0) < need:
                return True
        return False

    ego.holds.append(Hold(lane_len - 0.5 + 5.0, oncoming))  # wait inside the box, past the stop line
    for i in range(int(rng.integers(3, 6))):
        k = int(rng.integers(2))
        e = route_through(net, site, opposite, k, "straight")
        gap = rng.uniform(25.0, 40.0) if i < 2 else rng.uniform(60.0, 110.0)
        _vehicle(sim, net, e, float(lane_len - 10.0 - i * gap), rng, f"onc{i}")
    # background only on the ego's own arm: oncoming right-turners would share its exit road
    spawn_background(sim, net, site, rng, 3, avoid=(arm, 0), avoid_arms=(opposite, (arm + 1) % 4, (arm + 3) % 4))
    _clear_around(sim, ego)
    t0 = max(0.0, (lane_len - s0 - 20.0) / max(ego.speed_mps, 1.0))
    return Setup(sim, ego, roadblocks_of(net, edges), "signal_junction", max_duration_s=22.0,
                 event_window_s=(t0, t0 + 11.0))


def uncommon_sign(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """UNTS: a construction zone closes the ego's lane (barriers, cones, a czone sign): detour
    into the next lane; or a temporary stop sign the driver must stop at."""
    site = _site(net, "arterial")
    fwd = site.info["fwd"]
    sim = TrafficSim(net, SignalPlan(net), rng)
    variant = "lane_closure" if rng.uniform() < 0.75 else "temporary_stop"
    lane = fwd[1] if variant == "lane_closure" else fwd[int(rng.integers(2))]
    e = net.edges[lane]
    s_zone = float(rng.uniform(150.0, 200.0))
    if variant == "lane_closure":
        path = lane_change_path(net, fwd[1], fwd[0], s_zone - 55.0, 35.0, back_to_a_at=s_zone + 45.0)
        for d in np.arange(-3.0, 40.0, 6.0):
            p = Path(e.xy, [lane], np.array([0.0])).pose(s_zone + d)
            _static(sim, "barrier" if d >= 0 else "traffic_cone", [p[0], p[1], p[2] + math.pi / 2], rng)
        ps = Path(e.xy, [lane], np.array([0.0])).pose(s_zone - 25.0)
        right = np.array([math.sin(ps[2]), -math.cos(ps[2])])
        _static(sim, "czone_sign", [*(ps[:2] + right * (net.params["lane_width_m"] / 2 + 0.8)), ps[2] + math.pi], rng)
    else:
        path = Path(e.xy, [lane], np.array([0.0]))
        ps = path.pose(s_zone)
        right = np.array([math.sin(ps[2]), -math.cos(ps[2])])
        _static(sim, "czone_sign", [*(ps[:2] + right * (net.params["lane_width_m"] / 2 + 0.8)), ps[2] + math.pi], rng)
    s0 = float(s_zone - rng.uniform(90.0, 120.0))
    ego = _ego(sim, net, path, s0, rng)
    if variant == "temporary_stop":
        ego.holds.append(Hold(s_zone - 1.0, lambda sim_, me: False, min_wait_s=float(rng.uniform(0.5, 1.5))))
    for i in range(int(rng.integers(1, 4))):  # oncoming traffic on the other carriageway
        b = site.info["bwd"][int(rng.integers(2))]
        _vehicle(sim, net, [b], float(rng.uniform(0, 900)), rng, f"bwd{i}")
    if variant == "lane_closure":
        f0 = net.edges[fwd[0]]
        _vehicle(sim, net, [fwd[0]], float(s0 + rng.uniform(60.0, 90.0)), rng, "lead", path=Path(f0.xy, [fwd[0]], np.array([0.0])))
    _clear_around(sim, ego)
    t_event = (s_zone - 40.0 - s0) / max(ego.speed_mps, 1.0)
    return Setup(sim, ego, roadblocks_of(net, [lane]), "arterial", max_duration_s=22.0,
                 event_window_s=(max(0.0, t_event - 2.0), t_event + 8.0), notes={"variant": variant})


def overtaking(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """OTLC: a slow or stopped vehicle in the ego's lane; overtake it by a lane change."""
    site = _site(net, "arterial")
    fwd = site.info["fwd"]
    sim = TrafficSim(net, SignalPlan(net), rng)
    e_right = net.edges[fwd[1]]
    s_slow = float(rng.uniform(110.0, 150.0))
    stopped = rng.uniform() < 0.4
    slow_path = Path(e_right.xy, [fwd[1]], np.array([0.0]))
    slow = _vehicle(sim, net, [fwd[1]], s_slow, rng, "slow", path=slow_path, speed0=0.0 if stopped else float(rng.uniform(2.5, 4.5)))
    slow.params.desired_speed_mps = max(slow.speed_mps, 0.5)
    if stopped:
        slow.stopped_forever = True
    s0 = float(s_slow - rng.uniform(75.0, 100.0))
    v_ego = net.edges[fwd[1]].speed_limit_mps
    t_reach = (s_slow - s0 - 35.0) / v_ego
    lc_start = s0 + v_ego * max(1.0, t_reach)
    path = lane_change_path(net, fwd[1], fwd[0], lc_start - 10.0, 35.0,
                            back_to_a_at=s_slow + (0.0 if stopped else 4.0 * 8.0) + 30.0 if rng.uniform() < 0.6 else None)
    ego = _ego(sim, net, path, s0, rng)
    ego.speed_mps = ego.params.desired_speed_mps * 0.95
    for i in range(int(rng.integers(1, 4))):
        b = site.info["bwd"][int(rng.integers(2))]
        _vehicle(sim, net, [b], float(rng.uniform(0, 900)), rng, f"bwd{i}")
    f0 = net.edges[fwd[0]]
    _vehicle(sim, net, [fwd[0]], float(s0 + rng.uniform(70.0, 110.0)), rng, "lead", path=Path(f0.xy, [fwd[0]], np.array([0.0])))
    _clear_around(sim, ego)
    t_event = (lc_start - 10.0 - s0) / max(ego.speed_mps, 1.0)
    return Setup(sim, ego, roadblocks_of(net, [fwd[1]]), "arterial", max_duration_s=22.0,
                 event_window_s=(max(0.0, t_event - 2.0), t_event + 9.0), notes={"stopped": bool(stopped)})


def no_lane_area(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """NLA: drive along the aisle of a car park (no lanes) between parked cars."""
    site = _site(net, "parking_lot")
    u, n = site.info["u"], site.info["n"]
    start = site.info["aisle_start"]
    L, D = site.info["length_m"], site.info["depth_m"]
    wiggle = float(rng.uniform(-1.0, 1.0))
    s = np.arange(0.0, L - 8.0, 1.0)
    lateral = wiggle * np.sin(s / L * 2 * math.pi * rng.uniform(0.5, 1.0))
    xy = start + np.outer(s + 4.0, u) + np.outer(lateral, n)
    path = Path(xy, [site.info["road"]], np.array([0.0]))
    sim = TrafficSim(net, SignalPlan(net), rng)
    ego = _ego(sim, net, path, 0.0, rng, speed0=float(rng.uniform(2.0, 4.0)))
    ego.params.desired_speed_mps = float(rng.uniform(3.5, 5.0))
    ego.params.headway_s = 2.0
    ego.params.pedestrian_margin_m = 1.5
    for row in (-1, 1):  # parked cars in two rows either side of the aisle
        for x in np.arange(6.0, L - 4.0, 2.9):
            if rng.uniform() < 0.55:
                c = start + u * x + n * row * (D / 2 - 3.5)
                _static(sim, "vehicle", [c[0], c[1], math.atan2(n[1], n[0]) + (0 if row > 0 else math.pi)], rng,
                        size=(4.6, 1.9, 1.5))
    for i in range(int(rng.integers(1, 4))):  # pedestrians walking between cars
        x = float(rng.uniform(20.0, L - 20.0))
        a_pt = start + u * x + n * (D / 2 - 1.0)
        b_pt = start + u * (x + rng.uniform(-10, 10)) - n * (D / 2 - 1.0)
        walk, ws = walk_polyline([a_pt, b_pt] if rng.uniform() < 0.5 else [b_pt, a_pt])
        ped = Actor(f"ped{i}-{int(rng.integers(1 << 30)):08x}", "pedestrian", (0.6, 0.6, 1.75), None, 0.0, 1.2,
                    DriverParams(float(rng.uniform(1.0, 1.4))))
        ped.walk, ped.walk_s = walk, ws
        ped.wait_until_s = float(rng.uniform(0.0, 15.0))
        sim.add(ped)
    return Setup(sim, ego, roadblocks_of(net, [site.info["road"]]), "parking_lot", max_duration_s=26.0,
                 event_window_s=(0.0, 26.0))


def bad_weather(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """BWTH: ordinary driving in rain, fog or at night: degraded sensors, slower, longer headways."""
    base = ordinary_junction(net, rng) if rng.uniform() < 0.6 else ordinary_cruise(net, rng)
    kind = str(rng.choice(["rain", "fog", "night", "rain+night"]))
    weather = {"rain": 0.0, "fog": 0.0, "night": 0.0}
    for part in kind.split("+"):
        weather[part] = float(rng.uniform(0.5, 1.0))
    for a in base.sim.actors:
        if a.params is not None and a.walk is None:
            a.params.desired_speed_mps *= 0.75
            a.params.headway_s += 0.6
            a.params.comfort_decel_mps2 *= 0.85
            a.speed_mps *= 0.8
    base.weather = weather
    base.event_window_s = (0.0, base.max_duration_s)
    base.notes = {**base.notes, "weather": kind}
    return base


def yielding(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """YLD: yield to pedestrians (or a cyclist) crossing the ego's path at a crosswalk."""
    site = _site(net, "stop_junction" if rng.uniform() < 0.5 else "signal_junction")
    lanes = len(site.info["inbound"][0])
    arm = int(rng.integers(4)) if site.name == "signal_junction" else 2 * int(rng.integers(2))
    turn = "right" if rng.uniform() < 0.5 else "straight"
    k = lanes - 1 if turn == "right" else int(rng.integers(lanes))
    edges = route_through(net, site, arm, k, turn)
    path = build_path(net, edges)
    sim = TrafficSim(net, SignalPlan(net), rng)
    if site.name == "signal_junction":
        group = net.edges[edges[1]].light_group
        sim.signals.overrides[group] = [(0.0, "green")]
        other = next(g for g in net.signals["signal_junction"]["groups"] if g != group)
        sim.signals.overrides[other] = [(0.0, "red")]
    else:
        pass
    lane_len = net.edges[edges[0]].length_m
    s0 = float(lane_len - rng.uniform(40.0, 60.0))
    ego = _ego(sim, net, path, s0, rng, speed_scale=0.9)
    ego.ignores_lights = site.name == "stop_junction"
    # the crosswalk the ego meets: after the turn (on the exit arm) or before the box
    cw_s = lane_len + net.edges[edges[1]].length_m - 3.0 if turn == "right" else lane_len + 3.0
    p = path.pose(cw_s)
    nrm = np.array([-math.sin(p[2]), math.cos(p[2])])
    half = lanes * net.params["lane_width_m"] + 2.5
    n_peds = int(rng.integers(1, 4))
    t_arrive = (cw_s - s0) / max(ego.speed_mps, 1.0)
    for i in range(n_peds):
        side = 1 if rng.uniform() < 0.5 else -1
        a_pt, b_pt = p[:2] + side * nrm * half, p[:2] - side * nrm * half
        along = np.array([math.cos(p[2]), math.sin(p[2])]) * (1 if turn == "right" else -1)
        walk, ws = walk_polyline([a_pt, b_pt, b_pt - side * nrm * 1.5 + along * 12.0])  # then off along the sidewalk
        cyclist = rng.uniform() < 0.2
        ped = Actor(f"{'cyc' if cyclist else 'ped'}{i}-{int(rng.integers(1 << 30)):08x}",
                    "bicycle" if cyclist else "pedestrian", (1.8, 0.6, 1.7) if cyclist else (0.6, 0.6, 1.75), None, 0.0,
                    0.0, DriverParams(float(rng.uniform(3.5, 5.0)) if cyclist else float(rng.uniform(1.0, 1.5))))
        ped.walk, ped.walk_s = walk, ws
        ped.wait_until_s = float(max(0.0, t_arrive - rng.uniform(2.5, 5.0) + i * rng.uniform(0.5, 2.0)))
        sim.add(ped)
    crossers = [a for a in sim.actors if a.walk is not None]

    def someone_crossing(sim_, me):
        for ped in crossers:
            if sim_.t_s < ped.wait_until_s - 0.5 or ped.s_m >= ped.walk_s[-1] - 0.5:
                continue
            q = ped.pose()
            lateral = (q[0] - p[0]) * nrm[0] + (q[1] - p[1]) * nrm[1]
            corridor = 0.5 * net.params["lane_width_m"] + 1.5
            if abs(lateral) < corridor:
                return True  # in front of the ego
            speed = ped.params.desired_speed_mps if ped.params else 1.3
            walking_in = np.sign(ped.walk[-1] - ped.walk[0]) @ nrm * np.sign(lateral) < 0
            if walking_in and abs(lateral) - speed * 2.5 < corridor:
                return True  # about to step in front of the ego

        return False

    ego.holds.append(Hold(cw_s - 2.0, someone_crossing, min_wait_s=1.0 if site.name == "stop_junction" else 0.0))
    exit_arm = {"right": (arm + 1) % 4, "straight": (arm + 2) % 4}[turn]
    spawn_background(sim, net, site, rng, 3, avoid=(arm, k), avoid_arms=(exit_arm,))
    _clear_around(sim, ego)
    for a in sim.actors:
        if site.name == "stop_junction":
            a.ignores_lights = True
    return Setup(sim, ego, roadblocks_of(net, edges), site.name, max_duration_s=22.0,
                 event_window_s=(max(0.0, t_arrive - 4.0), t_arrive + 6.0), notes={"turn": turn})


def ordinary_cruise(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """Ordinary driving on an arterial or the highway: cruise, car following, stop-and-go."""
    kind = str(rng.choice(["arterial", "arterial", "highway"]))
    sim = TrafficSim(net, SignalPlan(net), rng)
    if kind == "arterial":
        site = _site(net, "arterial")
        k = int(rng.integers(2))
        lane = site.info["fwd"][k]
        e = net.edges[lane]
        path = Path(e.xy, [lane], np.array([0.0]))
        s0 = float(rng.uniform(5.0, 60.0))
        ego = _ego(sim, net, path, s0, rng)
        lead = None
        if rng.uniform() < 0.6:  # car following, sometimes stop-and-go
            lead = _vehicle(sim, net, [lane], s0 + float(rng.uniform(20.0, 40.0)), rng, "lead", path=path)
            if rng.uniform() < 0.5:
                lead.params.desired_speed_mps *= 0.6
        for i in range(int(rng.integers(1, 4))):
            b = site.info["bwd"][int(rng.integers(2))]
            _vehicle(sim, net, [b], float(rng.uniform(0, 900)), rng, f"bwd{i}")
        edges = [lane]
        _arterial_extras(sim, net, site, ego, rng, lead)
    else:
        site = _site(net, "highway")
        segs = site.info["segments"]
        k = int(rng.integers(site.info["lanes"] - 1))
        edges = connect_lanes(net, [seg[k] for seg in segs])
        path = build_path(net, edges)
        ego = _ego(sim, net, path, float(rng.uniform(5.0, 40.0)), rng)
        _highway_vehicles(sim, net, site, rng, int(rng.integers(3, 8)), exclude_s={k: [ego.s_m]})
    _clear_around(sim, ego)
    return Setup(sim, ego, roadblocks_of(net, edges), site.name, max_duration_s=70.0)


def _arterial_extras(sim: TrafficSim, net: RoadNetwork, site: Site, ego: Actor, rng: np.random.Generator,
                     lead: Actor | None) -> None:
    """Life on the arterial: stop-and-go for the lead, a lane-changing car and a cyclist on the
    other carriageway, and now and then a jaywalker crossing well ahead of the ego."""
    bwd = site.info["bwd"]
    if lead is not None and rng.uniform() < 0.5:  # stop-and-go: the lead stops for a few seconds
        s_stop = lead.s_m + float(rng.uniform(60.0, 120.0))
        t_go = float(rng.uniform(8.0, 14.0))
        lead.holds.append(Hold(s_stop, lambda sim_, me, t_go=t_go: sim_.t_s < t_go))
    if rng.uniform() < 0.5:  # a lane change on the other carriageway
        s_lc = float(rng.uniform(200.0, 700.0))
        a, b = (bwd[0], bwd[1]) if rng.uniform() < 0.5 else (bwd[1], bwd[0])
        _vehicle(sim, net, [a], s_lc - float(rng.uniform(60.0, 120.0)), rng, "lc",
                 path=lane_change_path(net, a, b, s_lc, 40.0))
    if rng.uniform() < 0.4:  # a cyclist in the right lane of the other carriageway
        e = net.edges[bwd[1]]
        params = DriverParams(float(rng.uniform(4.0, 5.5)), headway_s=1.0, accel_mps2=0.8)
        sim.add(Actor(f"cyc-{int(rng.integers(1 << 30)):08x}", "bicycle", (1.8, 0.6, 1.7),
                      Path(e.xy, [bwd[1]], np.array([0.0])), float(rng.uniform(0, 900)), params.desired_speed_mps,
                      params))
    if rng.uniform() < 0.3:  # a jaywalker crossing 90-140 m ahead, gone before the ego arrives
        p = ego.path.pose(ego.s_m + float(rng.uniform(90.0, 140.0)))
        nrm = np.array([-math.sin(p[2]), math.cos(p[2])])
        half = 2 * net.params["lane_width_m"] + 2.0
        side = 1 if rng.uniform() < 0.5 else -1
        walk, ws = walk_polyline([p[:2] + side * nrm * half, p[:2] - side * nrm * half])
        ped = Actor(f"jay-{int(rng.integers(1 << 30)):08x}", "pedestrian", (0.6, 0.6, 1.75), None, 0.0, 0.0,
                    DriverParams(float(rng.uniform(1.3, 1.8))))
        ped.walk, ped.walk_s = walk, ws
        ped.wait_until_s = float(rng.uniform(0.0, 2.0))
        sim.add(ped)


CATEGORY_CODES: dict[str, str] = {
    "Roundabout": "RDBT", "Yellow light": "YLLT", "Exit ramp": "EXR", "Unprotected left": "UNPL",
    "Enter ramp": "ENR", "Uncommon traffic sign": "UNTS", "Overtaking with lane change": "OTLC",
    "No lane area": "NLA", "Bad weather": "BWTH", "Yielding": "YLD",
}

SCENARIOS: dict[str, ScenarioSpec] = {
    "RDBT": ScenarioSpec("RDBT", "Roundabout", roundabout),
    "YLLT": ScenarioSpec("YLLT", "Yellow light", yellow_light),
    "EXR": ScenarioSpec("EXR", "Exit ramp", exit_ramp),
    "UNPL": ScenarioSpec("UNPL", "Unprotected left", unprotected_left),
    "ENR": ScenarioSpec("ENR", "Enter ramp", enter_ramp),
    "UNTS": ScenarioSpec("UNTS", "Uncommon traffic sign", uncommon_sign),
    "OTLC": ScenarioSpec("OTLC", "Overtaking with lane change", overtaking),
    "NLA": ScenarioSpec("NLA", "No lane area", no_lane_area),
    "BWTH": ScenarioSpec("BWTH", "Bad weather", bad_weather),
    "YLD": ScenarioSpec("YLD", "Yielding", yielding),
    "ordinary_junction": ScenarioSpec("ordinary_junction", "ordinary", ordinary_junction),
    "ordinary_cruise": ScenarioSpec("ordinary_cruise", "ordinary", ordinary_cruise),
}
CATEGORY_SCENARIOS: list[str] = ["RDBT", "YLLT", "EXR", "UNPL", "ENR", "UNTS", "OTLC", "NLA", "BWTH", "YLD"]
ORDINARY_SCENARIOS: list[str] = ["ordinary_junction", "ordinary_cruise", "ordinary_cruise"]


# ------------------------------------------------------------------------ right of way
def apply_right_of_way(sim: TrafficSim, net: RoadNetwork) -> None:
    """Junction rules for every vehicle that crosses a four-way junction on its path:

    * stop-controlled junctions are two-way stops: arms 1 and 3 (minor road) stop and wait until
      the box is clear and no major-road vehicle is within 4 s; arms 0 and 2 (major) have priority;
    * left turns at signalised junctions yield to oncoming traffic (3.5 s gap).
    """
    sites = {s.name: s for s in net.sites if s.kind == "four_way"}
    for a in sim.actors:
        if a.path is None or a.walk is not None or a.fixed_pose is not None:
            continue
        for i, eid in enumerate(a.path.edge_ids):
            edge = net.edges[eid]
            if edge.kind != "connector" or i == 0:
                continue
            lane = a.path.edge_ids[i - 1]
            site = next((s for s in sites.values() if any(lane in v for v in s.info["inbound"].values())), None)
            if site is None:
                continue
            arm = next(k for k, v in site.info["inbound"].items() if lane in v)
            s_conn = float(a.path.edge_start_s[i])
            center = np.asarray(site.center)
            r_box = float(site.info["r0"])
            if not site.info["signalized"] and arm % 2 == 1:
                a.holds.append(Hold(s_conn - 0.7, _minor_road_blocked(site, center, r_box), min_wait_s=0.8))
            elif site.info["signalized"] and edge.turn == "left" and not any(h.s_stop_m > s_conn for h in a.holds):
                opposite = (arm + 2) % 4
                conflict = a.path.pose(s_conn + 0.45 * edge.length_m)[:2]
                a.holds.append(Hold(s_conn + 4.0, _oncoming_blocked(site, opposite, conflict, 5.5)))


def _minor_road_blocked(site: Site, center: np.ndarray, r_box: float):
    def blocked(sim: TrafficSim, me: Actor) -> bool:
        for other in sim.actors_near(center, r_box + 60.0, exclude=me):
            p = other.pose()
            if math.hypot(p[0] - center[0], p[1] - center[1]) < r_box + 1.0:
                return True  # the box is not clear
            if other.path is None:
                continue
            first = other.path.edge_ids[other.path.edge_at(other.s_m)]
            arm = next((k for k, v in site.info["inbound"].items() if first in v), None)
            if arm is not None and arm % 2 == 0 and sim.time_to_zone(other, center, r_box + 2.0) < 5.0:
                return True  # a major-road vehicle is coming
        return False

    return blocked


def _oncoming_blocked(site: Site, opposite: int, conflict: np.ndarray, gap_s: float):
    def blocked(sim: TrafficSim, me: Actor) -> bool:
        for other in sim.actors_near(conflict, 90.0, exclude=me):
            if other.path is None or other.path.edge_ids[0] not in site.info["inbound"][opposite]:
                continue
            if sim.time_to_zone(other, conflict, 4.0) < gap_s:
                return True
        return False

    return blocked
