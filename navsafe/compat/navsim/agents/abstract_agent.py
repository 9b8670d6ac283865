"""NAVSIM's ``AbstractAgent``: a ``torch.nn.Module`` with NAVSIM's default ``compute_trajectory``.

A subclass implements ``name``, ``get_sensor_config`` and ``initialize``, and either
``compute_trajectory(agent_input)`` itself or, as NAVSIM's learned agents do,
``get_feature_builders`` and ``forward(features) -> {"trajectory": (B, num_poses, 3)}``: the
default then builds the features, adds a batch dimension, runs ``forward`` without gradients and
returns the first trajectory. Training hooks (``compute_loss``, ``get_optimizers``,
``get_target_builders``, ``get_training_callbacks``) exist with NAVSIM's defaults; navsafe's
``eval`` never calls them.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import torch

from navsafe.compat.navsim.common.dataclasses import Trajectory
from navsafe.data.scene import AgentInput, SensorConfig


class AbstractAgent(torch.nn.Module, ABC):
    requires_scene: bool = False

    def __init__(self, requires_scene: bool = False) -> None:
        super().__init__()
        self.requires_scene = requires_scene

    @abstractmethod
    def name(self) -> str: ...

    @abstractmethod
    def get_sensor_config(self) -> SensorConfig: ...

    @abstractmethod
    def initialize(self) -> None: ...

    def forward(self, features: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def get_feature_builders(self) -> list[Any]:
        raise NotImplementedError("No feature builders. Agent does not support training.")

    def get_target_builders(self) -> list[Any]:
        raise NotImplementedError("No target builders. Agent does not support training.")

    def compute_trajectory(self, agent_input: AgentInput) -> Trajectory:
        self.eval()
        features: dict[str, torch.Tensor] = {}
        for builder in self.get_feature_builders():
            features.update(builder.compute_features(agent_input))
        features = {k: v.unsqueeze(0) for k, v in features.items()}
        with torch.no_grad():
            poses = self.forward(features)["trajectory"].squeeze(0).detach().cpu().numpy()
        return Trajectory(poses)

    def compute_loss(self, features, targets, predictions) -> torch.Tensor:
        raise NotImplementedError("No loss. Agent does not support training.")

    def get_optimizers(self):
        raise NotImplementedError("No optimizers. Agent does not support training.")

    def get_training_callbacks(self) -> list[Any]:
        return []
