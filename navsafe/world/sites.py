"""The sites placed on every map location of the embedded world.

Each location holds the same kinds of site at fixed places, with that location's lane widths,
speeds and signal timings; ``rng`` varies arm lengths and rotations.
"""

from __future__ import annotations

import math

import numpy as np

from navsafe.world.network import RoadNetwork


def add_sites(net: RoadNetwork, rng: np.random.Generator) -> None:
    arm = float(rng.uniform(110.0, 140.0))
    net.add_four_way((0.0, 0.0), "signal_junction", arm, lanes=2, signalized=True,
                     rotation_rad=float(rng.uniform(-0.3, 0.3)))
    net.add_four_way((800.0, 0.0), "stop_junction", arm, lanes=1, signalized=False,
                     rotation_rad=float(rng.uniform(-0.3, 0.3)) + math.pi / 7)
