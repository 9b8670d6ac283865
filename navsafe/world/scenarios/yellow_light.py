"""Yellow light (YLLT): generator of the embedded world."""

from __future__ import annotations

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
    spawn_pedestrians,
    vehicle,
)
from navsafe.world.traffic import (
    SignalPlan,
    TrafficSim,
    build_path,
)


def yellow_light(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """YLLT: the light turns yellow when stopping and going are both plausible for the first car of
    the ego's lane (the ego, or one of up to two cautious cars ahead of it, whose stop makes the
    ego stop behind it); cross traffic is timed to reach the junction as its green starts, so
    whoever goes in on red meets it."""
    site = site_named(net, "signal_junction")
    arm, k = int(rng.integers(4)), int(rng.integers(2))
    turn = "right" if k == 1 and rng.uniform() < 0.25 else "straight"
    edges = route_through(net, site, arm, k, turn)
    path = build_path(net, edges)
    sim = TrafficSim(net, SignalPlan(net), rng)
    lane_len = net.edges[edges[0]].length_m
    stop_line_s = lane_len - 0.7
    ego = ego_actor(sim, net, path, float(lane_len - rng.uniform(70.0, 100.0)), rng, speed0=None)
    ego.speed_mps = ego.params.desired_speed_mps
    group = net.edges[edges[1]].light_group
    # cars ahead in the ego's lane (usually one or two); the first of the lane meets the yellow
    leads = []
    s_lead = ego.s_m
    for i in range(int(rng.choice([0, 1, 1, 1, 2, 2]))):
        s_lead += float(rng.uniform(14.0, 28.0))
        if s_lead > stop_line_s - 12.0:
            break
        lead = vehicle(sim, net, edges, s_lead, rng, f"lead{i}", path=path, speed0=ego.speed_mps)
        lead.params.desired_speed_mps = ego.params.desired_speed_mps * float(rng.uniform(0.97, 1.03))
        lead.params.yellow_go_margin_s = float(rng.uniform(-1.0, 0.0))  # a cautious driver
        lead.params.reaction_time_s = float(rng.uniform(0.5, 1.2))
        leads.append(lead)
    first = leads[-1] if leads else ego
    t_to_stop = (stop_line_s - first.s_m - 0.5 * first.size_m[0]) / max(first.speed_mps, 1.0)
    sig = net.signals["signal_junction"]
    # onset in the dilemma zone of the first car: from 1.2 s less than the yellow's length before
    # its stop line (go) to 2.5 s more (stop)
    t_yellow = float(max(1.5, t_to_stop - sig["yellow_s"] + rng.uniform(-1.2, 2.5)))
    t_red = t_yellow + sig["yellow_s"]
    t_cross_green = t_red + sig["all_red_s"]
    sim.signals.overrides[group] = [(0.0, "green"), (t_yellow, "yellow"), (t_red, "red"), (t_red + 16.0, "green")]
    other = next(g for g in sig["groups"] if g != group)
    sim.signals.overrides[other] = [(0.0, "red"), (t_cross_green, "green"), (t_cross_green + 14.0, "yellow")]
    for side in (1, 3):  # cross traffic reaching the stop line as its green starts
        cross_arm = (arm + side) % 4
        for lane_k in range(len(site.info["inbound"][cross_arm])):
            e = route_through(net, site, cross_arm, lane_k, "straight")
            v = net.edges[e[0]].speed_limit_mps * float(rng.uniform(0.85, 1.0))
            s_first = net.edges[e[0]].length_m - 0.7 - 2.5 - v * (t_cross_green + float(rng.uniform(-0.3, 0.8)))
            for j in range(int(rng.integers(1, 3))):
                s_c = s_first - j * float(rng.uniform(18.0, 30.0))
                if s_c > 5.0:
                    car = vehicle(sim, net, e, s_c, rng, f"cross{cross_arm}{lane_k}{j}", speed0=v)
                    car.params.desired_speed_mps = v
    spawn_background(sim, net, site, rng, int(rng.integers(1, 4)), avoid=(arm, k),
                     avoid_arms=((arm + 1) % 4, (arm + 3) % 4))
    clear_around(sim, ego)
    spawn_pedestrians(sim, net, rng, 3, site.center, 60.0)
    return Setup(sim, ego, roadblocks_of(net, edges), "signal_junction", max_duration_s=22.0,
                 event_window_s=(t_yellow, t_red + 4.0), cause_arises=True,
                 notes={"t_yellow_s": t_yellow, "turn": turn, "cars_ahead": len(leads)})


SPECS = [ScenarioSpec("YLLT", "Yellow light", yellow_light, rank=1, log_weight=16.0)]
