"""Bad weather (BWTH): generator of the embedded world."""

from __future__ import annotations

import numpy as np

from navsafe.world.network import RoadNetwork
from navsafe.world.scenarios.common import (
    ScenarioSpec,
    Setup,
)
from navsafe.world.scenarios.ordinary import ordinary_cruise, ordinary_curves, ordinary_junction


def bad_weather(net: RoadNetwork, rng: np.random.Generator) -> Setup:
    """BWTH: the manoeuvres of ordinary driving (junction turns and queues, winding roads,
    stop-and-go) in rain, fog or at night: degraded sensors, slower, longer headways."""
    pick = rng.uniform()
    base = (ordinary_curves if pick < 0.55 else ordinary_junction if pick < 0.85 else ordinary_cruise)(net, rng)
    base.max_duration_s = min(base.max_duration_s, 26.0)
    kind = str(rng.choice(["rain", "fog", "night", "rain+night"]))
    weather = {"rain": 0.0, "fog": 0.0, "night": 0.0}
    for part in kind.split("+"):
        weather[part] = float(rng.uniform(0.5, 1.0))
    for a in base.sim.actors:
        if a.params is not None and a.walk is None:
            a.params.desired_speed_mps *= 0.85
            a.params.headway_s += 0.4
            a.params.comfort_decel_mps2 *= 0.9
            a.speed_mps *= 0.85
    base.weather = weather
    base.event_window_s = (0.0, base.max_duration_s)
    base.reacts = False  # the weather is the cause, all clip long
    base.notes = {**base.notes, "weather": kind}
    return base



SPECS = [ScenarioSpec("BWTH", "Bad weather", bad_weather, rank=8, log_weight=2.0)]
