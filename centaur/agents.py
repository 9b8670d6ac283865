"""Agents of the trained planners, for ``navsafe eval --agent hydra --agent-arg checkpoint=DIR``.

Registered with navsafe through the ``navsafe.agents`` entry point (navsafe never imports centaur).
A checkpoint folder is what ``navsafe centaur train`` writes: ``config.json`` + ``model.pt``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from navsafe.agents.base import AgentError
from navsafe.data.scene import AgentInput, SensorConfig, Trajectory, TrajectorySampling


def _checkpoint(checkpoint: str | None, agent: str, model: str) -> tuple[Path, dict]:
    if not checkpoint:
        raise AgentError(f"agent {agent} needs a checkpoint: --agent-arg checkpoint=DIR (a folder written by "
                         f"`navsafe centaur train --model {model}`)")
    folder = Path(checkpoint)
    cfg_path = folder / "config.json"
    if not cfg_path.is_file() or not (folder / "model.pt").is_file():
        raise AgentError(f"agent {agent}: {folder} holds no config.json and model.pt (train one with "
                         f"`navsafe centaur train --model {model} --out {folder}`)")
    cfg = json.loads(cfg_path.read_text())
    if cfg.get("model") != model:
        raise AgentError(f"agent {agent}: {folder} is a {cfg.get('model')!r} checkpoint, not {model!r}")
    return folder, cfg


class HydraAgent:
    """The Hydra-style scoring planner: scores the whole vocabulary, drives the best trajectory."""

    requires_scene = False

    def __init__(self, checkpoint: str | None = None, device: str = "cpu", threads: str | int | None = None) -> None:
        self.checkpoint = checkpoint
        self.device_name = device
        self.threads = int(threads) if threads else None
        self.model = None

    def name(self) -> str:
        return "hydra"

    def get_sensor_config(self) -> SensorConfig:
        from centaur.features import sensor_config

        return sensor_config()

    def initialize(self) -> None:
        from centaur.features import FeatureConfig
        from centaur.hydra import HydraConfig, HydraModel
        from centaur.train import load_state_dict, resolve_device
        from navsafe.vocab import load_vocabulary

        folder, cfg = _checkpoint(self.checkpoint, "hydra", "hydra")
        if self.threads:
            torch.set_num_threads(self.threads)
        self.device = resolve_device(self.device_name)
        self.vocab = load_vocabulary(cfg["vocab"])
        if self.vocab.sha256 != cfg["vocab_sha256"]:
            raise AgentError(f"agent hydra: vocabulary {cfg['vocab']} differs from the one {folder} was trained with")
        self.features_cfg = FeatureConfig(**{**cfg["features"], "image_hw": tuple(cfg["features"]["image_hw"])})
        self.model_cfg = HydraConfig.from_json(cfg["model_config"])
        model = HydraModel(self.model_cfg)
        model.load_state_dict(load_state_dict(folder / "model.pt"))
        self.model = model.to(self.device).eval()
        self._vocab_t = torch.from_numpy(np.array(self.vocab.poses)).to(self.device)
        self._navsim = self.vocab.navsim_poses()

    def features(self, agent_input: AgentInput) -> dict[str, np.ndarray]:
        from centaur.features import build_features

        return build_features(agent_input, self.features_cfg)

    @torch.no_grad()
    def predict_logits(self, batch: dict[str, np.ndarray]) -> torch.Tensor:
        """``(B, K, 6)`` logits for a batch of features (``image`` ``(B, 3, H, W)``, ``bev``, ``ego``)."""
        t = {k: torch.as_tensor(batch[k]).to(self.device) for k in ("image", "bev", "ego")}
        return self.model(t["image"], t["bev"], t["ego"], self._vocab_t)

    def predict_scores(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        """``(B, K, 6)`` float32: the imitation softmax over the vocabulary and the predicted NC, DAC,
        EP, TTC, C in (0, 1) of every vocabulary trajectory, for a batch of tokens' features."""
        logits = self.predict_logits(batch)
        out = torch.cat([torch.softmax(logits[..., :1], dim=1), torch.sigmoid(logits[..., 1:])], dim=-1)
        return out.cpu().numpy().astype(np.float32)

    def choose(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        """``(B,)`` the index of the trajectory with the best aggregated score, per token."""
        from centaur.hydra import aggregate

        return aggregate(self.predict_logits(batch), self.model_cfg.weights).argmax(dim=-1).cpu().numpy()

    def compute_trajectory(self, agent_input: AgentInput, scene=None) -> Trajectory:
        if self.model is None:
            raise AgentError("agent hydra: initialize() was not called")
        f = self.features(agent_input)
        best = int(self.choose({k: v[None] for k, v in f.items()})[0])
        return Trajectory(self._navsim[best].astype(np.float32), TrajectorySampling(num_poses=8, interval_s=0.5))


class EgoStatusMLPAgent:
    """NAVSIM's Ego Status MLP: the ego status alone -> 8 poses."""

    requires_scene = False

    def __init__(self, checkpoint: str | None = None, device: str = "cpu") -> None:
        self.checkpoint = checkpoint
        self.device_name = device
        self.model = None

    def name(self) -> str:
        return "ego_status_mlp"

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig.none()

    def initialize(self) -> None:
        from centaur.train import EgoStatusMLP, load_state_dict, resolve_device

        folder, cfg = _checkpoint(self.checkpoint, "ego_status_mlp", "ego_status_mlp")
        self.device = resolve_device(self.device_name)
        model = EgoStatusMLP(**cfg["model_config"])
        model.load_state_dict(load_state_dict(folder / "model.pt"))
        self.model = model.to(self.device).eval()

    @torch.no_grad()
    def compute_trajectory(self, agent_input: AgentInput, scene=None) -> Trajectory:
        from centaur.features import ego_features

        if self.model is None:
            raise AgentError("agent ego_status_mlp: initialize() was not called")
        ego = torch.from_numpy(ego_features(agent_input))[None].to(self.device)
        poses = self.model(ego)[0].cpu().numpy().astype(np.float32)
        return Trajectory(poses, TrajectorySampling(num_poses=8, interval_s=0.5))
