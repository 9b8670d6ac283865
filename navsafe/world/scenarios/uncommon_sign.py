"""Uncommon traffic sign (UNTS): road works on the arterial, signed with a construction-zone
sign, that force a lane change, a lane shift or a stop:

* ``lane_closure``: a cone taper (with an arrow-board trailer in it) closes the ego's lane ahead
  of a work truck and barriers; the driver merges late into the next lane, in a gap of its
  traffic, and returns after the zone;
* ``lane_shift``: works on the right edge (a work truck, then cones) push the lane 1.8-2.4 m
  to the left; the driver straddles the lane line past them;
* ``flagger``: a road worker with a STOP paddle stands in the lane; the driver stops until he
  steps aside.

The route stays in the ego's lane (as a map without the works would have it), so PDM-Closed
brakes for the works and extrapolating the history runs into them.
"""

from __future__ import annotations

import math

import numpy as np

from navsafe.world.network import RoadNetwork
from navsafe.world.scenarios.common import (
    ScenarioSpec,
    Setup,
    clear_around,
    ego_actor,
    gap_needed,
    lane_change_path,
    roadblocks_of,
    site_named,
    static_object,
    traffic_from_behind,
    vehicle,
)
from navsafe.world.traffic import Actor, DriverParams, Hold, Path, SignalPlan, TrafficSim, walk_polyline

WORK_TRUCK_SIZE_M = (6.8, 2.4, 2.8)
ARROW_BOARD_SIZE_M = (3.2, 2.0, 2.6)


def uncommon_sign(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    site = site_named(net, "arterial")
    left, right = site.info["fwd"]
    w = net.params["lane_width_m"]
    sim = TrafficSim(net, SignalPlan(net), rng)
    variant = str(rng.choice(["lane_closure", "lane_shift", "flagger"], p=[0.45, 0.3, 0.25]))
    lane_path = Path(net.edges[right].xy, [right], np.array([0.0]))
    s_zone = float(rng.uniform(160.0, 220.0))
    s0 = float(s_zone - rng.uniform(80.0, 110.0))

    works: list[str] = []  # the track tokens of the works (the cause), the sign ahead of them not counted

    def place(kind: str, s_m: float, lateral_m: float, size=None, along: bool = False) -> None:
        p = lane_path.pose(s_m, lateral_m)
        a = static_object(sim, kind, [p[0], p[1], p[2] if along else p[2] + math.pi / 2], rng, size=size)
        if kind != "czone_sign":
            works.append(a.track_token)

    sign_s = s_zone - float(rng.uniform(35.0, 60.0))
    place("czone_sign", sign_s, -(w / 2 + 0.9))
    fast: list[Actor] = []
    worker: Actor | None = None
    steer_s: float | None = None  # where the human's path begins to leave the lane's centre
    if variant == "lane_closure":
        taper_m = float(rng.uniform(14.0, 22.0))
        for d in np.arange(0.0, taper_m + 0.1, taper_m / 6):
            place("traffic_cone", s_zone + d, -w / 2 + (w - 0.3) * d / taper_m)
        # an arrow-board trailer in the closed lane a third into the taper, the work truck after it
        place("vehicle", s_zone + 0.3 * taper_m + 0.5 * ARROW_BOARD_SIZE_M[0], 0.0, ARROW_BOARD_SIZE_M, along=True)
        place("vehicle", s_zone + taper_m + 6.0, 0.0, WORK_TRUCK_SIZE_M, along=True)
        for d in np.arange(taper_m + 14.0, taper_m + 40.0, 5.0):
            place("barrier", s_zone + d, 0.0)
        lc_len = float(rng.uniform(18.0, 26.0))
        s_lc = s_zone - lc_len * float(rng.uniform(0.7, 1.1))
        steer_s = s_lc
        path = lane_change_path(net, right, left, s_lc, lc_len, back_to_a_at=s_zone + taper_m + 50.0,
                                back_length_m=float(rng.uniform(25.0, 35.0)))
        fast = traffic_from_behind(sim, net, left, s0, rng, int(rng.integers(1, 4)))
    elif variant == "lane_shift":
        shift_m = float(rng.uniform(1.8, 2.4))
        place("vehicle", s_zone + 4.0, -w / 2 + shift_m - 0.35 - WORK_TRUCK_SIZE_M[1] / 2, WORK_TRUCK_SIZE_M, along=True)
        for d in np.arange(10.0, 60.0, 5.0):
            place("traffic_cone", s_zone + d, -w / 2 + shift_m - 0.35)
        ramp_m = float(rng.uniform(18.0, 26.0))
        steer_s = s_zone - 2.0 - ramp_m
        offset = _shift_profile(lane_path.s, s_zone - 2.0, s_zone + 62.0, shift_m - 0.1, ramp_m)
        path = Path(lane_path.pose(lane_path.s, offset)[:, :2], [right], np.array([0.0]))
    else:
        path = lane_path
        for d in (-8.0, -4.0, 4.0):
            place("traffic_cone", s_zone + d, -w / 2 + 0.3)
        stand = lane_path.pose(s_zone, 0.0)[:2]
        aside = lane_path.pose(s_zone + 1.0, -(w / 2 + 1.2))[:2]
        walk, ws = walk_polyline([stand, aside])
        worker = Actor(f"worker-{int(rng.integers(1 << 30)):08x}", "pedestrian", (0.6, 0.6, 1.8), None, 0.0, 0.0,
                       DriverParams(float(rng.uniform(0.8, 1.2))))
        worker.walk, worker.walk_s = walk, ws
        sim.add(worker)
        works.append(worker.track_token)
    ego = ego_actor(sim, net, path, s0, rng)
    ego.speed_mps = ego.params.desired_speed_mps * float(rng.uniform(0.9, 1.0))
    ego.params.comfort_decel_mps2 = float(rng.uniform(2.2, 3.0))
    t_arrive = (s_zone - s0) / max(ego.speed_mps, 1.0)
    if worker is not None:  # steps aside a few seconds after the ego has arrived
        worker.wait_until_s = t_arrive + float(rng.uniform(4.0, 8.0))
    if fast:
        ego.holds.append(Hold(s_lc + 0.5 * ego.size_m[0] + 1.0, gap_needed(fast)))
    for i in range(int(rng.integers(1, 4))):  # oncoming traffic on the other carriageway
        b = site.info["bwd"][int(rng.integers(2))]
        vehicle(sim, net, [b], float(rng.uniform(0, 900)), rng, f"bwd{i}")
    clear_around(sim, ego)
    return Setup(sim, ego, roadblocks_of(net, [right]), "arterial", max_duration_s=26.0,
                 # from the ego's front 38 m (about 3 s) before the works to 50 m into them; a stop
                 # (behind the flagger, for a gap to merge into) ends it
                 event_path_s_m=(s_zone - 55.0 - 0.5 * ego.size_m[0], s_zone + 50.0), event_ends_at_standstill=True,
                 # steering round the works is a reaction, as braking for them is; the labels begin
                 # once the works are within the scoring horizon
                 reaction_path_s_m=steer_s, cause_tracks=tuple(works), notes={"variant": variant})


def _shift_profile(s: np.ndarray, s_from: float, s_to: float, shift_m: float, ramp_m: float) -> np.ndarray:
    """Lateral offset (left positive): 0, a raised-cosine ramp to ``shift_m`` ending at
    ``s_from``, ``shift_m`` up to ``s_to``, a ramp back."""
    up = np.clip((s - (s_from - ramp_m)) / ramp_m, 0.0, 1.0)
    down = np.clip(((s_to + ramp_m) - s) / ramp_m, 0.0, 1.0)
    return shift_m * (0.5 - 0.5 * np.cos(math.pi * np.minimum(up, down)))


SPECS = [ScenarioSpec("UNTS", "Uncommon traffic sign", uncommon_sign, rank=5, log_weight=4.0)]
