# A constant-velocity agent in NAVSIM v1.1's API shape (written for these tests from NAVSIM's
# documented interface), with only the import prefixes changed: navsim. -> navsafe.compat.navsim.,
# nuplan. -> navsafe.compat.nuplan.
import numpy as np

from navsafe.compat.navsim.agents.abstract_agent import AbstractAgent
from navsafe.compat.navsim.common.dataclasses import AgentInput, SensorConfig, Trajectory
from navsafe.compat.nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling


class ConstantVelocityAgent(AbstractAgent):
    requires_scene = False

    def __init__(self, trajectory_sampling: TrajectorySampling = TrajectorySampling(time_horizon=4, interval_length=0.5)):
        super().__init__()
        self._trajectory_sampling = trajectory_sampling

    def name(self) -> str:
        return self.__class__.__name__

    def initialize(self) -> None:
        pass

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig.build_no_sensors()

    def compute_trajectory(self, agent_input: AgentInput) -> Trajectory:
        ego_velocity_2d = agent_input.ego_statuses[-1].ego_velocity
        ego_speed = (ego_velocity_2d**2).sum(-1) ** 0.5
        num_poses, dt = self._trajectory_sampling.num_poses, self._trajectory_sampling.interval_length
        poses = np.array([[(i + 1) * dt * ego_speed, 0.0, 0.0] for i in range(num_poses)], dtype=np.float32)
        return Trajectory(poses, self._trajectory_sampling)
