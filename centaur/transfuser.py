"""Trajectory-regression planners: TransFuser and Latent TransFuser (LTF), with evidential heads.

The seed paper's TransFuser rows (Tables 2, 4; supp. A.1, Tables 5, 6, 8), as NAVSIM's baselines
built them, at the size of this project's CPU models:

- perception: the image and lidar-BEV encoders of the Hydra-style planner (``centaur.hydra.
  Perception``: small CNNs, or ResNet-18/34), their tokens *fused* by self-attention layers over
  all image + BEV + ego tokens (TransFuser's transformer fusion of the two modalities);
- ``ltf``: the same with the lidar input replaced by a learned latent ``(1, 2, P, P)`` (NAVSIM's
  ``latent=True``): camera only, the lidar is never read;
- :class:`TrajectoryDecoder`: one learned trajectory query (plus the ego status) attending to the
  fused tokens, an MLP head regressing NAVSIM's 8 poses ``(x, y, heading)`` at 0.5 s, ego frame;
  every one of the 24 scalars gets four evidential outputs (``centaur.evidential``):
  ``(B, 8, 3, 4)`` raw, ``gamma`` is the planned trajectory.

The regression is done in normalised units: ``(pose - target_mean) / target_std`` per scalar, with
the training set's mean and std stored as buffers in the ``state_dict`` (so a checkpoint carries
them). :meth:`TransFuserModel.nig` returns the four parameters in those units, :meth:`plan` the
poses in metres / radians.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch
from torch import nn

from centaur.evidential import nig_from_raw
from centaur.hydra import DecoderLayer, HydraConfig, Perception
from navsafe.user_files import dataclass_from_json

NUM_POSES = 8
POSE_DIMS = 3


@dataclass(frozen=True)
class TransFuserConfig:
    """Model sizes. Defaults: the CPU model."""

    d_model: int = 64
    num_layers: int = 2
    fusion_layers: int = 1
    num_heads: int = 4
    ffn_mult: int = 2
    image_hw: tuple[int, int] = (64, 128)
    bev_px: int = 64
    backbone: str = "small"  # small | resnet18 | resnet34
    max_points_per_px: int = 5
    latent: bool = False  # True: LTF (camera only)
    #: see :attr:`centaur.hydra.HydraConfig.conv_bias`
    conv_bias: bool = False

    def to_json(self) -> dict:
        d = asdict(self)
        d["image_hw"] = list(self.image_hw)
        return d

    @classmethod
    def from_json(cls, d: dict, where: str = "model_config") -> TransFuserConfig:
        """From a checkpoint's config.json, every field's type checked (one line naming ``where``
        and the field); ``conv_bias`` True for checkpoints written before the field existed."""
        return dataclass_from_json(cls, d, where, defaults={"conv_bias": True})

    def perception_config(self) -> HydraConfig:
        return HydraConfig(d_model=self.d_model, num_heads=self.num_heads, image_hw=self.image_hw, bev_px=self.bev_px,
                           backbone=self.backbone, max_points_per_px=self.max_points_per_px, conv_bias=self.conv_bias)


class FusedPerception(nn.Module):
    """Image + BEV (or the learned latent) + ego -> fused scene tokens ``(B, S, d)``."""

    def __init__(self, cfg: TransFuserConfig) -> None:
        super().__init__()
        self.encoders = Perception(cfg.perception_config())
        self.latent = nn.Parameter(torch.zeros(1, 2, cfg.bev_px, cfg.bev_px)) if cfg.latent else None
        if self.latent is not None:
            nn.init.normal_(self.latent, std=1.0)
        layer = nn.TransformerEncoderLayer(cfg.d_model, cfg.num_heads, cfg.ffn_mult * cfg.d_model, dropout=0.0,
                                           batch_first=True)
        self.fusion = nn.TransformerEncoder(layer, cfg.fusion_layers, enable_nested_tensor=False)

    def forward(self, image: torch.Tensor, bev: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
        """``image`` ``(B, 3, H, W)`` in [0, 255]; ``bev`` ``(B, 2, P, P)`` counts (ignored by LTF);
        ``ego`` ``(B, 8)``. Returns ``(B, S, d)``."""
        if self.latent is not None:
            # the Perception divides the BEV by the point maximum: undo it for the latent
            bev = self.latent.expand(image.shape[0], -1, -1, -1) * self.encoders.max_points
        return self.fusion(self.encoders(image, bev, ego))


class TrajectoryDecoder(nn.Module):
    """One trajectory query attending to the scene tokens -> ``(B, 8, 3, 4)`` evidential raw outputs."""

    def __init__(self, cfg: TransFuserConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.query = nn.Parameter(torch.zeros(1, 1, d))
        nn.init.normal_(self.query, std=0.02)
        self.ego_to_query = nn.Linear(8, d)
        self.layers = nn.ModuleList(DecoderLayer(d, cfg.num_heads, cfg.ffn_mult) for _ in range(cfg.num_layers))
        self.head = nn.Sequential(nn.Linear(d, 2 * d), nn.ReLU(), nn.Linear(2 * d, NUM_POSES * POSE_DIMS * 4))

    def forward(self, scene: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
        q = self.query.expand(scene.shape[0], -1, -1) + self.ego_to_query(ego.float()).unsqueeze(1)
        for layer in self.layers:
            q = layer(q, scene)
        return self.head(q[:, 0]).view(-1, NUM_POSES, POSE_DIMS, 4)


class TransFuserModel(nn.Module):
    """Fused perception + trajectory decoder. ``forward(image, bev, ego) -> (B, 8, 3, 4)`` raw
    evidential outputs in normalised units (see the module)."""

    def __init__(self, cfg: TransFuserConfig = TransFuserConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        self.perception = FusedPerception(cfg)
        self.decoder = TrajectoryDecoder(cfg)
        self.register_buffer("target_mean", torch.zeros(NUM_POSES, POSE_DIMS))
        self.register_buffer("target_std", torch.ones(NUM_POSES, POSE_DIMS))

    def set_normalisation(self, mean: torch.Tensor, std: torch.Tensor) -> None:
        """The training set's per-scalar mean and std of the logged futures ``(8, 3)`` each."""
        self.target_mean.copy_(torch.as_tensor(mean, dtype=torch.float32).view(NUM_POSES, POSE_DIMS))
        self.target_std.copy_(torch.as_tensor(std, dtype=torch.float32).clamp_min(1e-3).view(NUM_POSES, POSE_DIMS))

    def forward(self, image: torch.Tensor, bev: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.perception(image, bev, ego), ego)

    def normalise(self, poses: torch.Tensor) -> torch.Tensor:
        """``(..., 8, 3)`` poses (m, rad) -> normalised units."""
        return (poses - self.target_mean) / self.target_std

    def denormalise(self, values: torch.Tensor) -> torch.Tensor:
        """``(..., 8, 3)`` normalised -> poses (m, rad)."""
        return values * self.target_std + self.target_mean

    @staticmethod
    def nig(raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(B, 8, 3, 4)`` -> ``gamma, upsilon, alpha, beta`` each ``(B, 8, 3)`` (normalised units)."""
        return nig_from_raw(raw)

    def plan(self, raw: torch.Tensor) -> torch.Tensor:
        """``(B, 8, 3, 4)`` -> ``(B, 8, 3)`` the planned poses ``denormalise(gamma)`` (m, rad)."""
        return self.denormalise(raw[..., 0])
