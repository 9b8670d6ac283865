"""Unprotected left (UNPL): generator of the embedded world."""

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
    vehicle,
)
from navsafe.world.traffic import (
    Hold,
    SignalPlan,
    TrafficSim,
    build_path,
)


def unprotected_left(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """UNPL: turn left on a green ball across oncoming traffic, into a gap of it, or waiting in
    the box for one (always behind another left-turner)."""
    site = site_named(net, "signal_junction")
    arm = int(rng.integers(4))
    edges = route_through(net, site, arm, 0, "left")
    path = build_path(net, edges)
    sim = TrafficSim(net, SignalPlan(net), rng)
    group = net.edges[edges[1]].light_group
    sim.signals.overrides[group] = [(0.0, "green")]
    other = next(g for g in net.signals["signal_junction"]["groups"] if g != group)
    sim.signals.overrides[other] = [(0.0, "red")]
    lane_len = net.edges[edges[0]].length_m
    s0 = float(max(2.0, lane_len - rng.uniform(58.0, 75.0)))  # the window starts after 4 frames of history
    ego = ego_actor(sim, net, path, s0, rng, speed_scale=0.9)
    ego.params.accel_mps2 = float(rng.uniform(2.0, 2.8))  # a brisk start into the gap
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
    lead = None
    if rng.uniform() < 0.6:  # another left-turner ahead, yielding in the box first
        lead = vehicle(sim, net, edges, float(min(s0 + rng.uniform(12.0, 24.0), lane_len - 4.0)), rng, "left-ahead",
                       path=path)
    # oncoming traffic timed round the ego's arrival at the conflict point (at about 6 m/s through
    # the turn): a gap it can turn into without stopping, or (a third of the time, or behind a
    # left-turner) none, so it waits in the box
    conn_len = net.edges[edges[1]].length_m
    t_conflict = (lane_len - s0) / max(ego.speed_mps, 1.0) + 0.45 * conn_len / 6.0 + 1.0
    must_wait = lead is not None or rng.uniform() < 0.33
    arrivals = [t_conflict - float(rng.uniform(2.5, 5.0)) - j * float(rng.uniform(2.0, 3.5)) for j in range(2)]
    arrivals += [t_conflict + float(rng.uniform(4.5, 6.5)) + j * float(rng.uniform(2.0, 3.5)) for j in range(3)]
    if must_wait:
        arrivals += [t_conflict + float(rng.uniform(-0.5, 1.5))]
    for i, t_arrive in enumerate(arrivals):
        e = route_through(net, site, opposite, int(rng.integers(2)), "straight")
        onc_path = build_path(net, e)
        v = net.edges[e[0]].speed_limit_mps * float(rng.uniform(0.85, 1.0))
        s_conf = float(onc_path.s[int(np.argmin(np.hypot(*(onc_path.xy - conflict).T)))])
        s_start = s_conf - v * t_arrive
        if s_start > 2.0:
            car = vehicle(sim, net, e, s_start, rng, f"onc{i}", speed0=v, path=onc_path)
            car.params.desired_speed_mps = v
    # background only on the ego's own arm: oncoming right-turners would share its exit road
    spawn_background(sim, net, site, rng, 3, avoid=(arm, 0), avoid_arms=(opposite, (arm + 1) % 4, (arm + 3) % 4))
    clear_around(sim, ego)
    return Setup(sim, ego, roadblocks_of(net, edges), "signal_junction", max_duration_s=22.0,
                 # from 18 m before the box until the ego's front reaches the point where it waits
                 # for its gap, 5 m into the box, or it first stands still (behind a left-turner):
                 # extrapolating a standstill into the gap is not what this tests
                 event_path_s_m=(lane_len - 45.0, lane_len + 4.5 - 0.5 * ego.size_m[0]), event_ends_at_standstill=True,
                 cause_arises=True)



SPECS = [ScenarioSpec("UNPL", "Unprotected left", unprotected_left, rank=3, log_weight=10.0)]
