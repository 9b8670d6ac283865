"""What every scenario generator shares: the set-up it returns, its registry entry, the
human-like driver parameters, routes through sites, and helpers that place the ego, traffic,
pedestrians and static objects.

Frames: local map metres of one location (x east, y north); headings in rad; ``s`` is arc length
along a path (m).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from navsafe.geometry import global_to_ego
from navsafe.world.network import RoadNetwork, Site
from navsafe.world.traffic import (
    EGO_SIZE_M,
    Actor,
    DriverParams,
    Path,
    TrafficSim,
    build_path,
    walk_polyline,
)

LOCATIONS = ("us-pa-pittsburgh-hazelwood", "us-nv-las-vegas-strip", "us-ma-boston", "sg-one-north")


VEHICLE_SIZES = ((4.6, 1.9, 1.6), (4.9, 2.0, 1.8), (5.4, 2.1, 2.0), (4.2, 1.8, 1.5))


@dataclass
class Setup:
    """What a generator returns: the simulation with the ego in it, the route (roadblock ids, as
    NAVSIM logs carry them), the site, the clip length and the event window (s from clip start)
    in which the category's situation happens."""

    sim: TrafficSim
    ego: Actor
    route_roadblock_ids: list[str]
    site: str
    max_duration_s: float
    event_window_s: tuple[float, float] = (0.0, 0.0)
    weather: dict = field(default_factory=dict)
    notes: dict = field(default_factory=dict)
    #: the event defined by place instead of time: while the ego's centre is between these arc
    #: lengths of its path (e.g. from 35 m before a crosswalk until its front has crossed it);
    #: replaces ``event_window_s`` once the clip is simulated
    event_path_s_m: tuple[float, float] | None = None
    #: with ``event_path_s_m``: the event also ends when the ego first comes to a standstill in it
    #: (the decision to stop has been made; waiting and moving off again follow)
    event_ends_at_standstill: bool = False
    #: whether the human reacts to the cause (by braking, or from ``reaction_path_s_m``); a
    #: category token is an event frame before the reaction shows. False: the cause stays (weather)
    reacts: bool = True
    #: where (ego path arc length, m) a steering reaction begins (the pull-out of an overtake)
    reaction_path_s_m: float | None = None
    #: the cause arises at a moment inside the window (a pedestrian stepping out, the car ahead
    #: braking for the yellow, the gap closing, a hazard out of the fog) and the human answers it
    #: by braking a reaction time later: the category tokens are the window's frames from one
    #: reaction time before the reaction to the reaction (before it, the cause has not arisen yet)
    cause_arises: bool = False
    #: the event defined by sight instead: ``(track token, gap m)``, from the first key frame at
    #: which that actor is within this gap of the ego's front (bad weather: the hazard comes out of
    #: the fog) to the clip's end or the ego's first standstill; replaces ``event_window_s``
    event_visible: tuple[str, float] | None = None
    #: the cause stands in view from the window's start (the car to pass, the works, the aisle's
    #: obstacles): its actors' track tokens. The category tokens begin at the first key frame at
    #: which one of them is within NAVSIM's scoring horizon of the ego at its closing speed
    #: (:func:`navsafe.world.generate.cause_in_horizon_s`): before that, driving on as if it were not
    #: there scores as well as the human, and the frame is ordinary
    cause_tracks: tuple[str, ...] = ()


@dataclass(frozen=True)
class ScenarioSpec:
    """A registry entry: ``name`` (the category code, e.g. ``RDBT``, or an ordinary generator's
    name), the category it produces (``ordinary`` for none), the generator and where it may run.
    ``rank`` orders the categories in tables (the seed paper's ten are 0-9; new ones sort after).
    ``log_weight`` scales a preset's logs per category for this one: a category whose clips keep
    few tokens through NAVSIM's filtering gets more clips, so every category ends up with enough."""

    name: str
    category: str
    setup: Callable[[RoadNetwork, np.random.Generator], Setup]
    locations: tuple[str, ...] = LOCATIONS
    rank: int = 100
    log_weight: float = 1.0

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



def site_named(net: RoadNetwork, name: str) -> Site:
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



def overlaps(a: Actor, b: Actor) -> bool:
    pa, pb = a.pose(), b.pose()
    return float(np.hypot(pa[0] - pb[0], pa[1] - pb[1])) < 0.5 * (a.size_m[0] + b.size_m[0]) + 4.0



def ego_actor(sim: TrafficSim, net: RoadNetwork, path: Path, s0: float, rng: np.random.Generator,
         speed_scale: float = 1.0, speed0: float | None = None) -> Actor:
    params = human_params(rng, net.edges[path.edge_ids[0]].speed_limit_mps * speed_scale)
    v0 = params.desired_speed_mps * float(rng.uniform(0.75, 1.0)) if speed0 is None else speed0
    # people see a light change 0.7-1.5 s before they act on it
    params.reaction_time_s = float(rng.uniform(0.7, 1.5))
    return sim.add(Actor("ego", "vehicle", EGO_SIZE_M, path, s0, v0, params, is_ego=True))



def vehicle(sim: TrafficSim, net: RoadNetwork, edges: list[str], s0: float, rng: np.random.Generator,
             name: str, speed_scale: float = 1.0, speed0: float | None = None, path: Path | None = None) -> Actor:
    path = path or build_path(net, edges)
    params = human_params(rng, net.edges[edges[0]].speed_limit_mps * speed_scale)
    size = VEHICLE_SIZES[int(rng.integers(len(VEHICLE_SIZES)))]
    v0 = params.desired_speed_mps * float(rng.uniform(0.7, 1.0)) if speed0 is None else speed0
    return sim.add(Actor(f"{name}-{int(rng.integers(1 << 30)):08x}", "vehicle", size, path, s0, v0, params))



def static_object(sim: TrafficSim, kind: str, pose, rng: np.random.Generator, size=None) -> Actor:
    sizes = {"traffic_cone": (0.4, 0.4, 0.7), "barrier": (1.2, 0.5, 1.0), "czone_sign": (0.7, 0.25, 1.6),
             "generic_object": (0.8, 0.8, 0.8), "vehicle": (4.7, 1.9, 1.6)}
    a = Actor(f"{kind}-{int(rng.integers(1 << 30)):08x}", kind, size or sizes[kind], None, 0.0, 0.0,
              fixed_pose=np.asarray(pose, dtype=float))
    return sim.add(a)



def clear_around(sim: TrafficSim, ego: Actor) -> None:
    sim.actors = [a for a in sim.actors if a.is_ego or a.fixed_pose is not None or a.walk is not None
                  or not overlaps(a, ego)]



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



def highway_vehicles(sim, net, site, rng, n, exclude_s=None, lanes=None):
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
        vehicle(sim, net, full, s0, rng, f"hwy{i}", path=p)




def traffic_from_behind(sim: TrafficSim, net: RoadNetwork, lane: str, s_ego_m: float, rng: np.random.Generator,
                        n: int, name: str = "fast") -> list[Actor]:
    """Up to ``n`` vehicles on ``lane`` (parallel to the ego's, same arc length) starting 10-160 m
    behind ``s_ego_m`` at about the limit: the traffic a lane change must find a gap in."""
    e = net.edges[lane]
    path = Path(e.xy, [lane], np.array([0.0]))
    v = e.speed_limit_mps
    out: list[Actor] = []
    for i in range(n):
        s = float(s_ego_m - rng.uniform(10.0, 160.0))
        if any(abs(s - f.s_m) < 18.0 for f in out):
            continue
        out.append(vehicle(sim, net, [lane], s, rng, f"{name}{i}", path=path, speed0=v * 1.05))
        out[-1].params.desired_speed_mps = v * float(rng.uniform(1.0, 1.15))
    return out


def gap_needed(vehicles: list[Actor], ahead_s: float = 6.0, behind_time_s: float = 3.0):
    """A hold condition: blocked while one of ``vehicles`` (on the parallel target lane) is beside
    the ego or would close to it within ``behind_time_s``, plus up to 3 s more the slower the ego
    is than it (a lane change from a standstill takes about 6 s to get up to speed)."""

    def blocked(sim: TrafficSim, me: Actor) -> bool:
        for f in vehicles:
            if not f.active:
                continue
            deficit = max(0.0, 1.0 - me.speed_mps / max(f.speed_mps, 1.0))
            if -2.0 * ahead_s < me.s_m - f.s_m < ahead_s + f.speed_mps * (behind_time_s + 3.0 * deficit):
                return True
        return False

    return blocked
