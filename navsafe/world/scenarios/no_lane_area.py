"""No lane area (NLA): generator of the embedded world."""

from __future__ import annotations

import math

import numpy as np

from navsafe.world.network import RoadNetwork
from navsafe.world.scenarios.common import (
    ScenarioSpec,
    Setup,
    ego_actor,
    roadblocks_of,
    site_named,
    static_object,
)
from navsafe.world.traffic import (
    Actor,
    DriverParams,
    Path,
    SignalPlan,
    TrafficSim,
    walk_polyline,
)

#: parked cars stand perpendicular to the aisle, their stall centres this far either side of it
STALL_OFFSET_M = 6.0
#: half the ego's width plus the clearance the driver keeps from an obstacle in the aisle
EGO_CLEARANCE_M = 1.15 + 0.8


def _bump(x: np.ndarray, x0: float, x1: float, ramp_m: float) -> np.ndarray:
    """1 on [x0, x1], raised-cosine ramps of ``ramp_m`` either side, 0 elsewhere."""
    up = np.clip((x - (x0 - ramp_m)) / ramp_m, 0.0, 1.0)
    down = np.clip(((x1 + ramp_m) - x) / ramp_m, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(math.pi * np.minimum(up, down))


def no_lane_area(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """NLA: along the aisle of a car park (no lanes) between two rows of parked cars, swerving
    round what stands in the aisle: a car backing out of its stall, a delivery van at the side,
    a trolley; pedestrians walk between the cars."""
    site = site_named(net, "parking_lot")
    u, n = site.info["u"], site.info["n"]
    start = site.info["aisle_start"]
    L = site.info["length_m"]
    heading_n = math.atan2(n[1], n[0])
    sim = TrafficSim(net, SignalPlan(net), rng)
    x_aisle = np.arange(0.0, L - 6.0, 1.0)
    lateral = np.zeros_like(x_aisle)
    obstacles = []  # (x from, x to) of each aisle obstacle, kept clear of parking
    # the first obstacle 30-40 m in: in view (lidar, camera) from the start, swerved round only
    # after some seconds of driving straight at it
    x = float(rng.uniform(30.0, 40.0))
    swerve_at = None
    first_obstacle = ""
    while x < L - 20.0:
        side = 1.0 if rng.uniform() < 0.5 else -1.0
        edge_m = float(rng.uniform(0.4, 0.9))  # the obstacle's aisle-side edge, from the aisle centre
        kind = str(rng.choice(["backing_car", "van", "trolley"], p=[0.45, 0.35, 0.2]))
        if kind == "backing_car":
            c = start + u * x + n * side * (edge_m + 2.3)
            obj = static_object(sim, "vehicle", [c[0], c[1], heading_n + (0 if side > 0 else math.pi)], rng,
                                size=(4.6, 1.9, 1.5))
            half_len = 1.0
        elif kind == "van":
            c = start + u * x + n * side * (edge_m + 1.05)
            obj = static_object(sim, "vehicle", [c[0], c[1], math.atan2(u[1], u[0])], rng, size=(5.4, 2.1, 2.2))
            half_len = 2.7
        else:
            c = start + u * x + n * side * (edge_m + 0.4)
            obj = static_object(sim, "generic_object", [c[0], c[1], 0.0], rng, size=(0.9, 0.6, 1.0))
            half_len = 0.5
        # swerve gently (the whole offset 2 m before it), as people do at walking pace
        ramp = float(rng.uniform(8.0, 12.0))
        lateral -= side * (EGO_CLEARANCE_M - edge_m) * _bump(x_aisle, x - half_len - 2.0, x + half_len + 1.5, ramp)
        if swerve_at is None:
            swerve_at = x - half_len - 2.0 - ramp
            first_obstacle = obj.track_token
        obstacles.append((x - half_len - 2.0, x + half_len + 2.0))
        x += float(rng.uniform(30.0, 42.0))
    xy = start + np.outer(x_aisle + 4.0, u) + np.outer(lateral, n)
    path = Path(xy, [site.info["road"]], np.array([0.0]))
    ego = ego_actor(sim, net, path, 0.0, rng, speed0=float(rng.uniform(2.5, 4.0)))
    ego.params.desired_speed_mps = float(rng.uniform(3.5, 5.0))
    ego.params.headway_s = 2.0
    ego.params.pedestrian_margin_m = 1.5
    for row in (-1, 1):  # parked cars in two rows either side of the aisle
        for xs in np.arange(6.0, L - 4.0, 2.7):
            if any(a - 3.0 < xs < b + 3.0 for a, b in obstacles) or rng.uniform() > 0.7:
                continue
            c = start + u * xs + n * row * STALL_OFFSET_M
            static_object(sim, "vehicle", [c[0], c[1], heading_n + (0 if row > 0 else math.pi)], rng,
                          size=(4.6, 1.9, 1.5))
    for i in range(int(rng.integers(0, 3))):  # pedestrians walking between the rows
        xp = float(rng.uniform(20.0, L - 20.0))
        a_pt = start + u * xp + n * (STALL_OFFSET_M + 3.5)
        b_pt = start + u * (xp + rng.uniform(-10, 10)) - n * (STALL_OFFSET_M + 3.5)
        walk, ws = walk_polyline([a_pt, b_pt] if rng.uniform() < 0.5 else [b_pt, a_pt])
        ped = Actor(f"ped{i}-{int(rng.integers(1 << 30)):08x}", "pedestrian", (0.6, 0.6, 1.75), None, 0.0, 1.2,
                    DriverParams(float(rng.uniform(1.0, 1.4))))
        ped.walk, ped.walk_s = walk, ws
        ped.wait_until_s = float(rng.uniform(0.0, 20.0))
        sim.add(ped)
    # the cause (what stands in the aisle) is in view all clip long; the reaction is the first
    # swerve (the aisle runs straight until then, so the path's arc length is the aisle's x); the
    # labels begin once the first obstacle is within the scoring horizon
    return Setup(sim, ego, roadblocks_of(net, [site.info["road"]]), "parking_lot", max_duration_s=28.0,
                 event_window_s=(0.0, 28.0), reaction_path_s_m=swerve_at,
                 cause_tracks=(first_obstacle,) if swerve_at is not None else ())


SPECS = [ScenarioSpec("NLA", "No lane area", no_lane_area, rank=7, log_weight=4.0)]
