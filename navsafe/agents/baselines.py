"""Privileged and trivial baselines: constant velocity and the logged human (spec §2)."""

from __future__ import annotations

import numpy as np

from navsafe.agents.base import SensorlessAgent
from navsafe.data.scene import (
    DEFAULT_SAMPLING,
    AgentInput,
    Scene,
    Trajectory,
    TrajectorySampling,
)


class ConstantVelocityAgent(SensorlessAgent):
    """Straight ahead at the current speed ``|(vx, vy)|``: poses ``((k + 1) dt v, 0, 0)``."""

    requires_scene = False

    def __init__(self, sampling: TrajectorySampling = DEFAULT_SAMPLING) -> None:
        self.sampling = sampling

    def name(self) -> str:
        return "constant_velocity"

    def compute_trajectory(self, agent_input: AgentInput, scene: Scene | None = None) -> Trajectory:
        speed_mps = float(np.hypot(*agent_input.current.ego_velocity_mps))
        poses = np.zeros((self.sampling.num_poses, 3))
        poses[:, 0] = self.sampling.times_s * speed_mps
        return Trajectory(poses, self.sampling)


class HumanAgent(SensorlessAgent):
    """Log replay: the recorded future of the scene (NAVSIM's HumanAgent, privileged)."""

    requires_scene = True

    def __init__(self, sampling: TrajectorySampling = DEFAULT_SAMPLING) -> None:
        self.sampling = sampling

    def name(self) -> str:
        return "human"

    def compute_trajectory(self, agent_input: AgentInput, scene: Scene | None = None) -> Trajectory:
        return self._need_scene(scene).get_future_trajectory(self.sampling.num_poses)
