"""Enter ramp (ENR): generator of the embedded world."""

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
    Hold,
    SignalPlan,
    TrafficSim,
    build_path,
)


def enter_ramp(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """ENR: merge from the entry ramp into the right-most highway lane, fitting into a gap."""
    site = site_named(net, "highway")
    segs = site.info["segments"]
    right = site.info["lanes"] - 1
    full = [site.info["ramp_in"], site.info["entry_conn"], *connect_lanes(net, [segs[1][right], segs[2][right]])]
    path = build_path(net, full)
    sim = TrafficSim(net, SignalPlan(net), rng)
    ramp_len = net.edges[full[0]].length_m
    s0 = float(rng.uniform(2.0, 15.0))  # the window starts after 4 frames of history
    ego = ego_actor(sim, net, path, s0, rng, speed_scale=1.0)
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
    highway_vehicles(sim, net, site, rng, int(rng.integers(5, 10)), exclude_s={})
    clear_around(sim, ego)
    t_merge = (ramp_len - s0) / max(ego.speed_mps, 1.0)
    return Setup(sim, ego, roadblocks_of(net, full), "highway", max_duration_s=20.0,
                 event_window_s=(max(0.0, t_merge - 5.0), t_merge + 4.0))



SPECS = [ScenarioSpec("ENR", "Enter ramp", enter_ramp, rank=4, log_weight=2.0)]
