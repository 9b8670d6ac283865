"""NAVSIM v1.1's ``navsim.common.dataclasses`` names: navsafe's own scene classes (which carry
NAVSIM's attribute names), and ``Trajectory`` taking ``trajectory_sampling=``."""

from __future__ import annotations

from navsafe.data.scene import (
    DEFAULT_SAMPLING,
    AgentInput,
    Annotations,
    Camera,
    Cameras,
    EgoStatus,
    Frame,
    Lidar,
    Scene,
    SceneMetadata,
    SensorConfig,
    TrajectorySampling,
)
from navsafe.data.scene import Trajectory as _Trajectory


class Trajectory(_Trajectory):
    """``Trajectory(poses, trajectory_sampling=TrajectorySampling(time_horizon=4, interval_length=0.5))``:
    ``poses`` ``(num_poses, 3)`` x, y, heading in the current ego frame, as NAVSIM's."""

    def __init__(self, poses, trajectory_sampling: TrajectorySampling = DEFAULT_SAMPLING) -> None:
        super().__init__(poses, trajectory_sampling)


__all__ = ["AgentInput", "Annotations", "Camera", "Cameras", "EgoStatus", "Frame", "Lidar", "Scene", "SceneMetadata",
           "SensorConfig", "Trajectory", "TrajectorySampling"]
