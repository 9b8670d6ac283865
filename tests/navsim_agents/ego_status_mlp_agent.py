# An ego-status MLP in NAVSIM v1.1's learned-agent shape (a feature builder, forward returning
# {"trajectory": (B, 8, 3)}, NAVSIM's default compute_trajectory), import prefixes changed only.
# Its network is navsafe's Ego Status MLP's (same layers, heading through tanh), so that with the
# same weights it must drive as the built-in.
import math

import torch

from navsafe.compat.navsim.agents.abstract_agent import AbstractAgent
from navsafe.compat.navsim.common.dataclasses import AgentInput, SensorConfig
from navsafe.compat.navsim.planning.training.abstract_feature_target_builder import AbstractFeatureBuilder


class EgoStatusFeatureBuilder(AbstractFeatureBuilder):
    def get_unique_name(self) -> str:
        return "ego_status_feature"

    def compute_features(self, agent_input: AgentInput) -> dict[str, torch.Tensor]:
        ego_status = agent_input.ego_statuses[-1]
        velocity = torch.tensor(ego_status.ego_velocity)
        acceleration = torch.tensor(ego_status.ego_acceleration)
        driving_command = torch.tensor(ego_status.driving_command)
        return {"ego_status": torch.cat([velocity, acceleration, driving_command.float()], dim=-1)}


class EgoStatusMLPAgent(AbstractAgent):
    def __init__(self, checkpoint_path: str = None, hidden_layer_dim: int = 512, num_poses: int = 8):
        super().__init__()
        self._checkpoint_path = checkpoint_path
        self._num_poses = num_poses
        self.net = torch.nn.Sequential(
            torch.nn.Linear(8, hidden_layer_dim), torch.nn.ReLU(),
            torch.nn.Linear(hidden_layer_dim, hidden_layer_dim), torch.nn.ReLU(),
            torch.nn.Linear(hidden_layer_dim, hidden_layer_dim), torch.nn.ReLU(),
            torch.nn.Linear(hidden_layer_dim, num_poses * 3),
        )

    def name(self) -> str:
        return self.__class__.__name__

    def initialize(self) -> None:
        state = torch.load(self._checkpoint_path, map_location="cpu", weights_only=True)
        self.load_state_dict({k.replace("model.", "", 1): v for k, v in state.items()})

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig.build_no_sensors()

    def get_feature_builders(self):
        return [EgoStatusFeatureBuilder()]

    def forward(self, features: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = self.net(features["ego_status"].float()).reshape(-1, self._num_poses, 3)
        return {"trajectory": torch.cat([out[..., :2], torch.tanh(out[..., 2:]) * math.pi], dim=-1)}
