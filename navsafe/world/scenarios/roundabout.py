"""Roundabout (RDBT): generator of the embedded world."""

from __future__ import annotations

import numpy as np

from navsafe.world.network import RoadNetwork
from navsafe.world.scenarios.common import (
    ScenarioSpec,
    Setup,
    clear_around,
    ego_actor,
    roadblocks_of,
    site_named,
    spawn_pedestrians,
    vehicle,
)
from navsafe.world.traffic import (
    Hold,
    SignalPlan,
    TrafficSim,
    build_path,
)


def roundabout(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """RDBT: enter a roundabout, yield to circulating traffic, leave by the 1st-3rd exit."""
    site = site_named(net, "roundabout")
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
    # from far enough back that the window starts after NAVSIM's 4 frames of history
    s0 = float(max(2.0, entry_len - rng.uniform(72.0, 86.0)))
    ego = ego_actor(sim, net, path, s0, rng, speed_scale=0.9)
    merge_xy = net.edges[edges[2]].xy[0]

    def circulating(sim_, me):
        # a 3 s gap when rolling in, up to 5 s from a standstill (getting going takes that long)
        need_s = 3.0 + 2.0 * max(0.0, 1.0 - me.speed_mps / 4.0)
        for a in sim_.actors_near(merge_xy, 40.0, exclude=me):
            if a.path is not None and any(e in ring for e in a.path.edge_ids) and sim_.time_to_point(a, merge_xy) < need_s:
                return True
        return False

    ego.holds.append(Hold(entry_len - 1.0, circulating))
    for i in range(int(rng.integers(3, 7))):  # circulating and entering traffic
        kf = int(rng.integers(n))
        kt = (kf + int(rng.integers(1, n))) % n
        e = ring_route(kf, kt)
        p = build_path(net, e)
        s_start = float(rng.uniform(net.edges[e[0]].length_m - 20.0, p.length_m - 30.0)) if i < 3 else float(rng.uniform(10.0, 60.0))
        veh = vehicle(sim, net, e, s_start, rng, f"rdbt{i}", speed_scale=0.8, path=p)
        if s_start < net.edges[e[0]].length_m:
            mxy = net.edges[e[2]].xy[0]
            # entering traffic yields to circulating traffic (the ego included) 4 s away
            veh.holds.append(Hold(net.edges[e[0]].length_m - 1.0,
                                  lambda sim_, me, mxy=mxy: any(sim_.time_to_point(a, mxy) < 4.0 for a in sim_.actors_near(mxy, 40.0, exclude=me)
                                                                if a.path is not None and any(x in ring for x in a.path.edge_ids))))
    clear_around(sim, ego)
    spawn_pedestrians(sim, net, rng, int(rng.integers(1, 4)), site.center, 60.0)
    t_enter = max(0.0, (entry_len - s0 - 25.0) / max(ego.speed_mps, 1.0))
    return Setup(sim, ego, roadblocks_of(net, edges), "roundabout", max_duration_s=22.0,
                 event_window_s=(max(0.0, t_enter - 4.0), t_enter + 12.0))



SPECS = [ScenarioSpec("RDBT", "Roundabout", roundabout, rank=0, log_weight=1.5)]
