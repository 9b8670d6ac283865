"""Exit ramp (EXR): generator of the embedded world."""

from __future__ import annotations

import numpy as np

from navsafe.world.network import RoadNetwork
from navsafe.world.scenarios.common import (
    ScenarioSpec,
    Setup,
    clear_around,
    connect_lanes,
    ego_actor,
    highway_vehicles,
    roadblocks_of,
    site_named,
)
from navsafe.world.traffic import (
    SignalPlan,
    TrafficSim,
    build_path,
)


def exit_ramp(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """EXR: leave the highway by the exit ramp from the right-most lane."""
    site = site_named(net, "highway")
    segs = site.info["segments"]
    right = site.info["lanes"] - 1
    full = connect_lanes(net, [segs[0][right], segs[1][right], segs[2][right]])
    full += [site.info["exit_conn"], site.info["ramp_out"]]
    path = build_path(net, full)
    sim = TrafficSim(net, SignalPlan(net), rng)
    s_exit = sum(net.edges[e].length_m for e in full[:-2])
    # the clip starts 1.6-3.5 s before the window (4 frames of history, as NAVSIM needs)
    s0 = float(max(5.0, s_exit - rng.uniform(165.0, 205.0)))
    ego = ego_actor(sim, net, path, s0, rng)
    ego.speed_mps = ego.params.desired_speed_mps * 0.95
    ego.params.lateral_accel_mps2 = 2.0
    highway_vehicles(sim, net, site, rng, int(rng.integers(4, 9)), exclude_s={right: [s0]})
    clear_around(sim, ego)
    t_exit = (s_exit - s0) / max(ego.speed_mps, 1.0)
    return Setup(sim, ego, roadblocks_of(net, full), "highway", max_duration_s=22.0,
                 event_window_s=(max(0.0, t_exit - 6.0), t_exit + 9.0))



SPECS = [ScenarioSpec("EXR", "Exit ramp", exit_ramp, rank=2, log_weight=1.5)]
