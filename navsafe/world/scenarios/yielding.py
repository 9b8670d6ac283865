"""Yielding (YLD): generator of the embedded world."""

from __future__ import annotations

import math

import numpy as np

from navsafe.world.network import RoadNetwork
from navsafe.world.scenarios.common import (
    ScenarioSpec,
    Setup,
    clear_around,
    ego_actor,
    roadblocks_of,
    route_through,
    site_named,
    spawn_background,
)
from navsafe.world.traffic import (
    Actor,
    DriverParams,
    Hold,
    SignalPlan,
    TrafficSim,
    build_path,
    walk_polyline,
)


def yielding(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """YLD: yield to pedestrians (or a cyclist) crossing the ego's path at a crosswalk."""
    site = site_named(net, "stop_junction" if rng.uniform() < 0.5 else "signal_junction")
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
    s0 = float(max(2.0, lane_len - rng.uniform(68.0, 84.0)))  # the window starts after 4 frames of history
    ego = ego_actor(sim, net, path, s0, rng, speed_scale=0.9)
    ego.ignores_lights = site.name == "stop_junction"
    # the crosswalk the ego meets: after the turn (on the exit arm) or before the box
    cw_s = lane_len + net.edges[edges[1]].length_m - 3.0 if turn == "right" else lane_len + 3.0
    p = path.pose(cw_s)
    nrm = np.array([-math.sin(p[2]), math.cos(p[2])])
    half = lanes * net.params["lane_width_m"] + 2.5
    n_peds = int(rng.integers(1, 5))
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
        # step into the ego's lane 1.5-3.5 s before the ego (at its approach speed) would reach
        # the crossing, a group one after the other: the driver must brake, then wait
        to_lane_s = (half - (0.5 * net.params["lane_width_m"] + 1.5)) / ped.params.desired_speed_mps
        ped.wait_until_s = float(max(0.0, t_arrive - rng.uniform(1.5, 3.5) - to_lane_s + i * rng.uniform(0.4, 1.2)))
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

    ego.holds.append(Hold(cw_s - 2.0, someone_crossing, min_wait_s=1.0 if site.name == "stop_junction" else 0.0,
                          sudden=True))
    exit_arm = {"right": (arm + 1) % 4, "straight": (arm + 2) % 4}[turn]
    spawn_background(sim, net, site, rng, 3, avoid=(arm, k), avoid_arms=(exit_arm,))
    clear_around(sim, ego)
    for a in sim.actors:
        if site.name == "stop_junction":
            a.ignores_lights = True
    return Setup(sim, ego, roadblocks_of(net, edges), site.name, max_duration_s=22.0,
                 # the yielding: from 35 m out until the ego's front is 3 m from the crosswalk (where
                 # it stops if someone is crossing; moving off again is no longer yielding)
                 event_path_s_m=(cw_s - 55.0, cw_s - 4.5 - 0.5 * ego.size_m[0]), event_ends_at_standstill=True,
                 cause_arises=True, notes={"turn": turn})



SPECS = [ScenarioSpec("YLD", "Yielding", yielding, rank=9, log_weight=18.0)]
