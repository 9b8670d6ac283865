"""Bad weather (BWTH): generator of the embedded world.

Fog, heavy rain, or either at night, on the winding road or the arterial, and in the ego's lane a
hazard that the weather hides until it is close: a broken-down car, the stopped end of a queue,
or a car crawling at walking pace (NHTSA pre-crash scenarios "lead vehicle stopped" and "lead
vehicle moving at lower constant speed", both commoner in adverse weather). The weather sets one
visibility (m of gap) for the sensors (camera contrast falls to 5 % there, lidar returns stop)
and for the human, who drives slower for it and notices the hazard one reaction time after it
comes within sight. A category token is a frame from the hazard coming within sight until the
human's braking shows; the weather alone labels nothing.
"""

from __future__ import annotations

import math

import numpy as np

from navsafe.world.network import RoadNetwork
from navsafe.world.scenarios.common import (
    VEHICLE_SIZES,
    ScenarioSpec,
    Setup,
    vehicle,
)
from navsafe.world.scenarios.ordinary import ordinary_cruise, ordinary_curves
from navsafe.world.traffic import Actor, Path

#: the braking (m/s^2) a careful driver keeps in hand for what comes out of the fog: its desired
#: speed lets it stop within the visibility after its reaction time at this deceleration
SIGHT_BRAKE_MPS2 = 3.0


def visibility_m(weather: dict) -> float:
    """Gap (m) at which a car ahead becomes visible: fog of intensity 0.5-1 gives 47-25 m, heavy rain
    70-45 m, night takes up to a quarter off either."""
    v = math.inf
    if weather.get("fog", 0.0) > 0:
        v = min(v, 70.0 - 45.0 * weather["fog"])
    if weather.get("rain", 0.0) > 0:
        v = min(v, 95.0 - 50.0 * weather["rain"])
    return v * (1.0 - 0.25 * weather.get("night", 0.0))


def sight_speed_mps(visibility: float, reaction_time_s: float, min_gap_m: float,
                    decel_mps2: float = SIGHT_BRAKE_MPS2) -> float:
    """The speed from which a driver stops ``min_gap_m`` short of something first seen at
    ``visibility`` metres: ``v * t_r + v^2 / (2 a) = visibility - min_gap``."""
    room = max(visibility - min_gap_m, 1.0)
    a, t = decel_mps2, reaction_time_s
    return float(-a * t + math.sqrt((a * t) ** 2 + 2.0 * a * room))


def bad_weather(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """BWTH: a hazard in the ego's lane that fog or heavy rain (by day or night) hides until it is close."""
    base = (ordinary_curves if rng.uniform() < 0.55 else ordinary_cruise)(net, rng)
    ego = base.ego
    lane = ego.path.edge_ids[0]
    # the ego keeps its lane (no lane change of the arterial's ordinary driving), nothing of the
    # ordinary set-up drives ahead of it in that lane
    ego.path = Path(net.edges[lane].xy, [lane], np.array([0.0]))
    base.sim.actors = [a for a in base.sim.actors if not a.track_token.startswith("lead-")]
    kind = str(rng.choice(["fog", "rain", "fog+night", "rain+night"], p=[0.35, 0.25, 0.2, 0.2]))
    weather = {"rain": 0.0, "fog": 0.0, "night": 0.0}
    for part in kind.split("+"):
        weather[part] = float(rng.uniform(0.5, 1.0))
    sight = visibility_m(weather)
    weather["visibility_m"] = round(sight, 1)
    for a in base.sim.actors:
        if a.params is not None and a.walk is None and not a.is_ego:
            a.params.desired_speed_mps *= 0.85
            a.params.headway_s += 0.4
            a.speed_mps *= 0.85
    p = ego.params
    p.visibility_m = sight
    p.headway_s += 0.4
    p.desired_speed_mps = min(p.desired_speed_mps * 0.9, sight_speed_mps(sight, p.reaction_time_s, p.min_gap_m))
    ego.speed_mps = p.desired_speed_mps * float(rng.uniform(0.9, 1.0))
    hazard_kind = str(rng.choice(["stopped", "queue", "crawling"], p=[0.45, 0.25, 0.3]))
    v_hazard = float(rng.uniform(1.5, 3.5)) if hazard_kind == "crawling" else 0.0
    # in sight after 4-9 s of driving (>= 4 key frames of history before it)
    t_sight = float(rng.uniform(4.0, 9.0))
    gap0 = sight + max(ego.speed_mps - v_hazard, 1.0) * t_sight
    size = VEHICLE_SIZES[int(rng.integers(len(VEHICLE_SIZES)))]
    s_hazard = min(ego.s_m + 0.5 * (ego.size_m[0] + size[0]) + gap0, ego.path.length_m - 40.0)
    hazard = _slow_car(base.sim, net, lane, ego.path, s_hazard, v_hazard, size, rng, "hazard")
    if hazard_kind == "queue":  # one or two more stopped in front of it
        s_next = s_hazard
        for i in range(int(rng.integers(1, 3))):
            nxt = VEHICLE_SIZES[int(rng.integers(len(VEHICLE_SIZES)))]
            s_next += 0.5 * (size[0] + nxt[0]) + float(rng.uniform(2.0, 4.0))
            _slow_car(base.sim, net, lane, ego.path, s_next, 0.0, nxt, rng, f"queue{i}")
            size = nxt
    # the clip: the approach, the hazard in sight, braking, some 10 s behind it
    base.max_duration_s = min(base.max_duration_s, t_sight + 12.0)
    base.weather = weather
    base.event_visible = (hazard.track_token, sight)
    base.reacts = True
    base.cause_arises = True  # the hazard comes out of the fog; the human brakes a reaction time later
    base.notes = {**base.notes, "weather": kind, "hazard": hazard_kind, "visibility_m": round(sight, 1)}
    return base


def _slow_car(sim, net: RoadNetwork, lane: str, path: Path, s_m: float, speed_mps: float, size_m: tuple,
              rng: np.random.Generator, name: str) -> Actor:
    car = vehicle(sim, net, [lane], s_m, rng, name, path=path, speed0=speed_mps)
    car.size_m = size_m
    car.params.desired_speed_mps = max(speed_mps, 0.5)
    car.stopped_forever = speed_mps == 0.0
    return car


SPECS = [ScenarioSpec("BWTH", "Bad weather", bad_weather, rank=8, log_weight=7.0)]
