"""The agent protocol, mirroring NAVSIM v1.1's ``AbstractAgent`` (spec §2).

An agent returns 8 rear-axle poses (x, y, heading) at 0.5 s in the current ego frame. It sees an
:class:`~navsafe.data.scene.AgentInput` (history ego statuses, the sensors it asked for) and no
map, boxes or route. An agent that needs the privileged scene (``requires_scene = True``, e.g.
log replay) is given it as a second argument; as in NAVSIM such agents are for local evaluation
only and cannot be submitted.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from navsafe.data.scene import AgentInput, Scene, SensorConfig, Trajectory
from navsafe.errors import NavsafeError


class AgentError(NavsafeError):
    """An agent that cannot be found or built."""


@runtime_checkable
class Agent(Protocol):
    requires_scene: bool

    def name(self) -> str: ...

    def get_sensor_config(self) -> SensorConfig: ...

    def initialize(self) -> None:
        """Load weights etc.; called once per worker before the first trajectory."""

    def compute_trajectory(self, agent_input: AgentInput, scene: Scene | None = None) -> Trajectory: ...


class SensorlessAgent:
    """Base of agents that read no sensors and load nothing (the baselines, PDM-Closed)."""

    requires_scene: bool = False

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig.none()

    def initialize(self) -> None:
        return None

    def _need_scene(self, scene: Scene | None) -> Scene:
        if scene is None:
            raise NavsafeError(f"{type(self).__name__}.compute_trajectory: needs the scene (requires_scene = True)")
        return scene
