"""Overtaking with lane change (OTLC): a stopped or slow vehicle blocks the ego's lane of the
arterial. The route stays in that lane, so passing needs a change into the next lane, which the
driver takes only in a gap of that lane's traffic (coming from behind), and a return after it.

What defeats extrapolation: arriving at speed behind a stopped car (the driver brakes late, as
people do), the sharp pull-out at low speed and the return across the lane edge.
"""

from __future__ import annotations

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
    traffic_from_behind,
    vehicle,
)
from navsafe.world.traffic import Hold, Path, SignalPlan, TrafficSim


def overtaking(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """OTLC: brake behind a stopped (double-parked, broken-down) or slow vehicle, wait for a gap in
    the left lane, pull out, pass, return."""
    site = site_named(net, "arterial")
    left, right = site.info["fwd"][0], site.info["fwd"][1]
    sim = TrafficSim(net, SignalPlan(net), rng)
    e_right = net.edges[right]
    lane_path = Path(e_right.xy, [right], np.array([0.0]))
    stopped = rng.uniform() < 0.65
    s_block = float(rng.uniform(150.0, 220.0))
    v_block = 0.0 if stopped else float(rng.uniform(2.0, 4.0))
    blocker = vehicle(sim, net, [right], s_block, rng, "blocker", path=lane_path, speed0=v_block)
    blocker.params.desired_speed_mps = max(v_block, 0.5)
    blocker.stopped_forever = stopped
    v_limit = e_right.speed_limit_mps
    s0 = float(s_block - rng.uniform(85.0, 120.0))
    # where the ego is stuck behind the blocker: at once for a stopped one, after catching up for a slow one
    t_catch = 0.0 if stopped else max(0.0, (s_block - s0 - 40.0) / max(v_limit - v_block, 1.0))
    s_blocker_then = s_block + v_block * t_catch
    # the lane change is all but done (98 %) when level with the blocker's rear: NAVSIM's ego box
    # (2.3 m wide) then clears it by about 0.8 m. Round a slow car: 2-2.5 s at the approach speed
    # (>= 16 m). Round a stopped one people pull out short and slowly (the curve-speed rule slows
    # the ego to about 6 m/s), so the wait for a gap is some 7-12 m behind it, not 15-20 m
    lc_len = (max(14.0, v_limit * float(rng.uniform(1.1, 1.5))) if stopped
              else max(16.0, v_limit * float(rng.uniform(2.0, 2.5))))
    s_lc = s_blocker_then - 0.5 * blocker.size_m[0] - 0.9 * lc_len
    pass_len = (0.0 if stopped else v_block * 6.0) + blocker.size_m[0] + float(rng.uniform(6.0, 14.0))
    back_at = s_lc + lc_len + pass_len if rng.uniform() < 0.8 else None
    back_len = float(rng.uniform(20.0, 30.0))
    path = lane_change_path(net, right, left, s_lc, lc_len, back_to_a_at=back_at, back_length_m=back_len)
    path.edge_ids = [right]
    ego = ego_actor(sim, net, path, s0, rng)
    ego.speed_mps = ego.params.desired_speed_mps * float(rng.uniform(0.9, 1.0))
    ego.params.comfort_decel_mps2 = float(rng.uniform(2.2, 3.0))
    # left-lane traffic coming from behind: the pull-out waits for a gap
    fast = traffic_from_behind(sim, net, left, s0, rng, int(rng.integers(2, 5)))
    # waiting for it nosed out a quarter into the pull-out (0.5 m across), as drivers do to see past
    ego.holds.append(Hold(s_lc + 0.25 * lc_len + 0.5 * ego.size_m[0], gap_needed(fast)))
    for i in range(int(rng.integers(1, 4))):  # oncoming traffic on the other carriageway
        b = site.info["bwd"][int(rng.integers(2))]
        vehicle(sim, net, [b], float(rng.uniform(0, 900)), rng, f"bwd{i}")
    clear_around(sim, ego)
    s_done = (back_at + back_len) if back_at is not None else s_lc + lc_len + pass_len
    return Setup(sim, ego, roadblocks_of(net, [right]), "arterial", max_duration_s=26.0,
                 # from 20 m (about 2 s) before the pull-out until back in the lane (or past the
                 # blocker); a wait for the gap ends it (the decision to stop has been made)
                 event_path_s_m=(s_lc - 40.0, s_done), event_ends_at_standstill=True, reaction_path_s_m=s_lc,
                 cause_tracks=(blocker.track_token,), notes={"stopped": bool(stopped)})


SPECS = [ScenarioSpec("OTLC", "Overtaking with lane change", overtaking, rank=6, log_weight=6.0)]
