"""NAVSIM v1.1 PDM Score, vectorised: interpolation, LQR + bicycle simulation and the six subscores.

The public entry point is :func:`score_trajectories` with a :class:`ScoringContext`; see
``docs/metrics.md``.
"""

from navsafe.pdms.api import ScoringContext, score_trajectories
from navsafe.pdms.config import PDMSConfig, config_hash
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.observation import Observation
from navsafe.pdms.states import BoxPoint, EgoArea, MapLayer, State, make_state

__all__ = [
    "BoxPoint",
    "EgoArea",
    "MapContext",
    "MapLayer",
    "Observation",
    "PDMSConfig",
    "ScoringContext",
    "State",
    "config_hash",
    "make_state",
    "score_trajectories",
]
