"""NAVSIM v1.1 PDM Score, vectorised: interpolation, LQR + bicycle simulation and the six subscores.

The public entry point is :func:`score_trajectories` with a :class:`ScoringContext`, and
:class:`VocabularyScorer` for one fixed set of trajectories scored in many scenes; see ``docs/metrics.md``. The names below are imported on first use (PEP 562), so importing a
submodule such as ``navsafe.pdms.cli`` does not pull in scipy and the scorer (CLI start-up).
"""

from __future__ import annotations

import importlib
from typing import Any

_WHERE = {
    "ScoringContext": "navsafe.pdms.api",
    "score_trajectories": "navsafe.pdms.api",
    "PDMSConfig": "navsafe.pdms.config",
    "config_hash": "navsafe.pdms.config",
    "MapContext": "navsafe.pdms.map_context",
    "Observation": "navsafe.pdms.observation",
    "BoxPoint": "navsafe.pdms.states",
    "EgoArea": "navsafe.pdms.states",
    "MapLayer": "navsafe.pdms.states",
    "State": "navsafe.pdms.states",
    "make_state": "navsafe.pdms.states",
    "VocabularyScorer": "navsafe.pdms.vocabulary_scorer",
}

__all__ = sorted(_WHERE)


def __getattr__(name: str) -> Any:
    if name not in _WHERE:
        raise AttributeError(f"module 'navsafe.pdms' has no attribute {name!r}")
    value = getattr(importlib.import_module(_WHERE[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_WHERE))
