"""NAVSIM's feature and target builders of learned agents."""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

from navsafe.data.scene import AgentInput, Scene


class AbstractFeatureBuilder(ABC):
    """Builds named tensors from an agent input (what the agent's ``forward`` reads)."""

    @abstractmethod
    def get_unique_name(self) -> str: ...

    @abstractmethod
    def compute_features(self, agent_input: AgentInput) -> dict[str, Any]: ...


class AbstractTargetBuilder(ABC):
    """Builds named training targets from a scene."""

    @abstractmethod
    def get_unique_name(self) -> str: ...

    @abstractmethod
    def compute_targets(self, scene: Scene) -> dict[str, Any]: ...
