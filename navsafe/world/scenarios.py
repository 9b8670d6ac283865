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
from navsafe.world.traffic import EGO_SIZE_M, Actor, DriverParams, SignalPlan, TrafficSim, build_path, walk_polyline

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


def _site(net: RoadNetwork, name: str) -> Site:
    return next(s for s in net.sites if s.name == name)


def spawn_background(sim: TrafficSim, net: RoadNetwork, site: Site, rng: np.random.Generator, n: int,
                     avoid: tuple[int, int] | None = None, prefix: str = "veh") -> None:
    """``n`` vehicles on random inbound lanes of a junction site, spaced along the lane."""
    lanes = [(arm, k) for arm in site.info["inbound"] for k in range(len(site.info["inbound"][arm]))]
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
    arm = int(rng.integers(4))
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


SCENARIOS: dict[str, ScenarioSpec] = {
    "ordinary_junction": ScenarioSpec("ordinary_junction", "ordinary", ordinary_junction),
}
CATEGORY_SCENARIOS: list[str] = []
ORDINARY_SCENARIOS: list[str] = ["ordinary_junction"]
