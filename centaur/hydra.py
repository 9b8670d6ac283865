"""The Hydra-style trajectory-scoring planner (the seed paper's Hydra-MDP row), in torch.

Parts, kept separable for test-time training (which updates only the decoder):

- :class:`Perception`: an image encoder on CAM_F0 ``(3, H, W)`` and a BEV encoder on the lidar
  histogram ``(2, B, B)`` (small CNNs by default; torchvision ResNet-18/34 selectable), plus the
  ego status ``(8,)`` through an MLP, fused into ``S`` scene tokens ``(batch, S, d)`` with learned
  position embeddings.
- :class:`ScoreDecoder`: one query per vocabulary trajectory, an MLP embedding of its ``(T, 3)``
  ego-frame poses, attending to the scene tokens (cross-attention + feed-forward layers; no
  self-attention among the queries: with 8192 of them it does not fit a CPU), and six heads:
  imitation and NC, DAC, EP, TTC, C (logits; the subscores through a sigmoid).
- :func:`aggregate`: Hydra-MDP's weighted log aggregation of the heads (see its docstring), the
  trajectory with the largest value is driven.

Shapes: ``logits`` ``(batch, K, 6)`` in :data:`HEADS` order for the K queried trajectories.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from navsafe.user_files import dataclass_from_json

#: output columns of the decoder
HEADS = ("imitation", "NC", "DAC", "EP", "TTC", "C")
#: the targets (centaur.targets.COLUMNS) each subscore head learns
HEAD_TARGET = {"NC": 0, "DAC": 1, "EP": 4, "TTC": 3, "C": 5}


@dataclass(frozen=True)
class HydraConfig:
    """Model sizes. Defaults: the CPU model (about 0.5 M parameters)."""

    d_model: int = 64
    num_layers: int = 2
    num_heads: int = 4
    ffn_mult: int = 2
    image_hw: tuple[int, int] = (64, 128)
    bev_px: int = 64
    backbone: str = "small"  # small | resnet18 | resnet34
    vocab_poses: int = 40
    max_points_per_px: int = 5
    #: a bias on the small CNN's convolutions, each of which feeds a batch norm that removes it (no
    #: effect but Adam's amplified noise on a near-zero gradient: a run's weights then depend on
    #: rounding, e.g. across data-parallel ranks). False since 2026-12-24; checkpoints without the
    #: field have them
    conv_bias: bool = False
    #: Hydra-MDP aggregation weights (see :func:`aggregate`)
    weights: dict = field(default_factory=lambda: {"imitation": 0.05, "NC": 0.5, "DAC": 0.5, "tpc": 8.0,
                                                    "TTC": 5.0, "C": 2.0, "EP": 5.0})

    def to_json(self) -> dict:
        d = asdict(self)
        d["image_hw"] = list(self.image_hw)
        return d

    @classmethod
    def from_json(cls, d: dict, where: str = "model_config") -> HydraConfig:
        """From a checkpoint's config.json, every field's type checked (one line naming ``where``
        and the field); ``conv_bias`` True for checkpoints written before the field existed."""
        return dataclass_from_json(cls, d, where, defaults={"conv_bias": True})


def _small_cnn(in_ch: int, d: int, bias: bool = False) -> nn.Sequential:
    """Four stride-2 conv blocks (convolution, batch norm, ReLU): (in_ch, H, W) -> (d, H/16, W/16)."""
    chans = [in_ch, 16, 32, 48, d]
    layers: list[nn.Module] = []
    for a, b in zip(chans[:-1], chans[1:]):
        layers += [nn.Conv2d(a, b, 3, stride=2, padding=1, bias=bias), nn.BatchNorm2d(b), nn.ReLU(inplace=True)]
    return nn.Sequential(*layers)


def _resnet(name: str, in_ch: int, d: int) -> nn.Module:
    import torchvision

    net = getattr(torchvision.models, name)(weights=None)
    if in_ch != 3:
        net.conv1 = nn.Conv2d(in_ch, 64, 7, stride=2, padding=3, bias=False)
    body = nn.Sequential(*list(net.children())[:-3])  # to layer3: stride 16, 256 channels
    return nn.Sequential(body, nn.Conv2d(256, d, 1))


class Perception(nn.Module):
    """Image + BEV + ego status -> scene tokens ``(batch, S, d)``."""

    def __init__(self, cfg: HydraConfig) -> None:
        super().__init__()
        make = ((lambda i, d: _small_cnn(i, d, cfg.conv_bias)) if cfg.backbone == "small"
                else (lambda i, d: _resnet(cfg.backbone, i, d)))
        self.image_encoder = make(3, cfg.d_model)
        self.bev_encoder = make(2, cfg.d_model)
        self.ego_encoder = nn.Sequential(nn.Linear(8, cfg.d_model), nn.ReLU(), nn.Linear(cfg.d_model, cfg.d_model))
        h, w = cfg.image_hw
        n_img = -(-h // 16) * -(-w // 16)
        n_bev = (-(-cfg.bev_px // 16)) ** 2
        self.num_tokens = n_img + n_bev + 1
        self.position = nn.Parameter(torch.zeros(1, self.num_tokens, cfg.d_model))
        nn.init.normal_(self.position, std=0.02)
        self.max_points = float(cfg.max_points_per_px)

    def forward(self, image: torch.Tensor, bev: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
        """``image`` ``(B, 3, H, W)`` uint8 or float in [0, 255]; ``bev`` ``(B, 2, P, P)`` counts;
        ``ego`` ``(B, 8)``. Returns ``(B, S, d)``."""
        img = self.image_encoder(image.float() / 255.0).flatten(2).transpose(1, 2)
        bv = self.bev_encoder(bev.float() / self.max_points).flatten(2).transpose(1, 2)
        eg = self.ego_encoder(ego.float()).unsqueeze(1)
        return torch.cat([img, bv, eg], dim=1) + self.position


class DecoderLayer(nn.Module):
    def __init__(self, d: int, heads: int, ffn_mult: int) -> None:
        super().__init__()
        self.cross = nn.MultiheadAttention(d, heads, batch_first=True)
        self.norm1 = nn.LayerNorm(d)
        self.ffn = nn.Sequential(nn.Linear(d, ffn_mult * d), nn.ReLU(), nn.Linear(ffn_mult * d, d))
        self.norm2 = nn.LayerNorm(d)

    def forward(self, q: torch.Tensor, scene: torch.Tensor) -> torch.Tensor:
        q = self.norm1(q + self.cross(q, scene, scene, need_weights=False)[0])
        return self.norm2(q + self.ffn(q))


class ScoreDecoder(nn.Module):
    """Vocabulary queries attending to scene tokens -> ``(B, K, 6)`` logits."""

    def __init__(self, cfg: HydraConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.embed = nn.Sequential(nn.Linear(cfg.vocab_poses * 3, 2 * d), nn.ReLU(), nn.Linear(2 * d, d))
        self.ego_to_query = nn.Linear(8, d)
        self.layers = nn.ModuleList(DecoderLayer(d, cfg.num_heads, cfg.ffn_mult) for _ in range(cfg.num_layers))
        self.heads = nn.Linear(d, len(HEADS))

    def query_embedding(self, vocab: torch.Tensor) -> torch.Tensor:
        """``(K, d)`` embedding of the ``(K, T, 3)`` vocabulary. It depends on the vocabulary and the
        embedding's weights only, not on the scene, so inference (no gradient) reuses the last one
        while the same vocabulary tensor and the same weights (same objects, unchanged versions: any
        in-place update, e.g. an optimiser or test-time step, changes them) come back; about a
        quarter of a planning step of the CPU model."""
        if torch.is_grad_enabled() or torch.is_inference_mode_enabled() or vocab.is_inference():
            return self.embed(vocab.flatten(1).float())  # (inference tensors carry no version)
        state = [(vocab, vocab._version)] + [(p, p._version) for p in self.embed.parameters()]
        cached = self.__dict__.get("_query_cache")
        if cached is not None and len(cached[0]) == len(state) and all(
                a is b and va == vb for (a, va), (b, vb) in zip(cached[0], state)):
            return cached[1]
        out = self.embed(vocab.flatten(1).float())
        self.__dict__["_query_cache"] = (state, out)
        return out

    def forward(self, scene: torch.Tensor, vocab: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
        """``scene`` ``(B, S, d)``; ``vocab`` ``(K, T, 3)`` poses (ego frame, m / rad); ``ego``
        ``(B, 8)``. Returns ``(B, K, 6)`` logits."""
        b = scene.shape[0]
        q = self.query_embedding(vocab).unsqueeze(0) + self.ego_to_query(ego.float()).unsqueeze(1)
        q = q.expand(b, -1, -1) if q.shape[0] == 1 else q
        for layer in self.layers:
            q = layer(q, scene)
        return self.heads(q)


class HydraModel(nn.Module):
    """Perception + score decoder. ``forward(batch, vocab) -> (B, K, 6)`` logits."""

    def __init__(self, cfg: HydraConfig = HydraConfig()) -> None:
        super().__init__()
        self.cfg = cfg
        self.perception = Perception(cfg)
        self.decoder = ScoreDecoder(cfg)

    def forward(self, image: torch.Tensor, bev: torch.Tensor, ego: torch.Tensor, vocab: torch.Tensor) -> torch.Tensor:
        return self.decoder(self.perception(image, bev, ego), vocab, ego)


def aggregate(logits: torch.Tensor, weights: dict | None = None) -> torch.Tensor:
    """Hydra-MDP's weighted log aggregation ``(B, K, 6) -> (B, K)``:

    ``w_im log softmax_K(imitation) + w_nc log sigma(NC) + w_dac log sigma(DAC)
    + w_tpc log(w_ttc sigma(TTC) + w_c sigma(C) + w_ep sigma(EP))``

    with the weights of the public Hydra-MDP NAVSIM code's "standard" setting (its weight-search
    script: imitation 0.05, NC 0.5, DAC 0.5, 8.0 on the log of 5 TTC + 2 C + 5 EP, the PDMS's own
    weights). Differentiable; larger is better.
    """
    w = weights or HydraConfig().weights
    log_sig = torch.nn.functional.logsigmoid
    sig = torch.sigmoid
    imi = torch.log_softmax(logits[..., 0], dim=-1)
    tpc = w["TTC"] * sig(logits[..., 4]) + w["C"] * sig(logits[..., 5]) + w["EP"] * sig(logits[..., 3])
    return (w["imitation"] * imi + w["NC"] * log_sig(logits[..., 1]) + w["DAC"] * log_sig(logits[..., 2])
            + w["tpc"] * torch.log(tpc))


def subscores(logits: torch.Tensor) -> torch.Tensor:
    """``(B, K, 6) -> (B, K, 5)`` predicted NC, DAC, EP, TTC, C in (0, 1) (non-negative scores)."""
    return torch.sigmoid(logits[..., 1:])


def hydra_loss(logits: torch.Tensor, vocab_navsim_xy: torch.Tensor, human_xy: torch.Tensor,
               targets: torch.Tensor) -> tuple[torch.Tensor, dict[str, float]]:
    """The paper's supp. Eq. 12 on the queried trajectories.

    Args:
        logits: ``(B, K, 6)``.
        vocab_navsim_xy: ``(K, 8, 2)`` the queried trajectories at NAVSIM's 8 poses (x, y).
        human_xy: ``(B, 8, 2)`` the logged futures.
        targets: ``(B, K, 7)`` (centaur.targets.COLUMNS) of the queried trajectories.
    Returns:
        total loss, and its parts: imitation = cross-entropy between softmax(-L2 distance to the
        human trajectory) over the K queries and the imitation head's softmax; kd = binary
        cross-entropy of each subscore head against its target, summed over the five heads.
    """
    dist = torch.linalg.vector_norm(vocab_navsim_xy[None] - human_xy[:, None], dim=-1).sum(-1)  # (B, K)
    target_im = torch.softmax(-dist, dim=-1)
    imitation = -(target_im * torch.log_softmax(logits[..., 0], dim=-1)).sum(-1).mean()
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    parts = {}
    kd = logits.new_zeros(())
    for j, name in enumerate(HEADS[1:], start=1):
        term = bce(logits[..., j], targets[..., HEAD_TARGET[name]])
        parts[name] = float(term.detach())
        kd = kd + term
    total = imitation + kd
    parts.update(imitation=float(imitation.detach()), kd=float(kd.detach()), total=float(total.detach()))
    return total, parts
