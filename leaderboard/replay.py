"""The agent that plays a submitted trajectories file back, so that a file is scored by exactly
the path an agent is (``navsafe eval``: metric caches, journal, per-token results)."""

from __future__ import annotations

from navsafe.data.scene import AgentInput, Scene, SensorConfig, Trajectory
from navsafe.errors import NavsafeError


class ReplayAgent:
    """Returns the submitted poses of each token (``file``: a submission; ``prediction``: which of a
    NAVSIM pickle's predictions, i.e. which seed). A token the file lacks (a partial submission,
    accepted with ``--allow-partial``) gets no trajectory: eval records it invalid, scoring 0."""

    requires_scene = True  # for the token only: the scene's map, boxes and route are not used

    def __init__(self, file: str, prediction: str | int = 0) -> None:
        self.file = file
        self.prediction = int(prediction)
        self.poses: dict | None = None

    def name(self) -> str:
        return "replay"

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig.none()

    def initialize(self) -> None:
        from leaderboard.submission import read_submission

        subs = read_submission(self.file)
        if not 0 <= self.prediction < len(subs):
            raise NavsafeError(f"{self.file}: has {len(subs)} prediction(s); prediction={self.prediction} does not exist")
        self.poses = subs[self.prediction].poses

    def compute_trajectory(self, agent_input: AgentInput, scene: Scene | None = None) -> Trajectory | None:
        if self.poses is None:
            raise NavsafeError("ReplayAgent: initialize() was not called")
        if scene is None:
            raise NavsafeError("ReplayAgent: needs the scene (for its token)")
        poses = self.poses.get(scene.token)
        if poses is None:
            raise NavsafeError(f"token {scene.token}: not in the submission (partial submission)")
        return Trajectory(poses)
