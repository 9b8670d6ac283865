"""The model families that ``navsafe centaur train`` trains, one registry entry each.

A family says everything the training loop (:func:`centaur.train.train`) and ``reproduce`` need
to know about a model, so that the loop has no model branches:

* ``targets``: what it needs of ``navsafe centaur targets`` (``required``: trained on them;
  ``average``: only each vocabulary trajectory's mean target is copied, for candidates at
  inference; ``none``);
* ``keys``: the feature arrays a dataset item holds (the Ego Status MLP reads no sensors);
* ``build(ctx) -> (model, model_json)``; ``prepare(ctx)``: per-run precomputation (hydra's
  required queries per token);
* ``step(net, model, batch, ctx, items, rng, has_items) -> (output, loss, parts)``: one training
  step's forward and loss (``loss``/``parts`` None for a data-parallel rank without items, which
  still runs the forward);
* ``validate(model, batch, ctx, rng) -> (parts, picked_pdms)``: the training loss on validation
  tokens and, for a scoring planner, the true PDMS of what it picks;
* ``loss_parts``: the names of the parts ``step`` reports (every rank reduces the same);
* ``planner``: the ``navsafe eval`` agent of a checkpoint; ``ttt_agent``: its test-time-training
  agent (None without one).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn

from centaur.features import FEATURE_KEYS
from navsafe.errors import NavsafeError


@dataclass
class TrainContext:
    """What a family's functions read besides the batch (filled by the training loop)."""

    config: Any  # centaur.train.TrainConfig
    preset: Any  # centaur.train.TrainPreset
    feat_cfg: Any  # centaur.features.FeatureConfig
    device: torch.device
    vocab: Any = None  # navsafe.vocab.Vocabulary (families that need targets)
    features: Any = None  # centaur.features.FeatureCache
    tokens: list[str] = field(default_factory=list)
    extra: dict[str, Any] = field(default_factory=dict)  # per-family precomputation (prepare)


@dataclass(frozen=True)
class ModelFamily:
    name: str
    targets: str  # required | average | none
    keys: tuple[str, ...]
    loss_parts: Callable[[], tuple[str, ...]]
    build: Callable[[TrainContext], tuple[nn.Module, dict]]
    step: Callable[..., tuple[torch.Tensor, torch.Tensor | None, dict[str, float] | None]]
    validate: Callable[..., tuple[dict[str, float], list[float]]]
    planner: str
    ttt_agent: str | None = None
    prepare: Callable[[TrainContext, Any], None] | None = None


# ---------------------------------------------------------------------------------- hydra
def _hydra_parts() -> tuple[str, ...]:
    from centaur.hydra import HEADS

    return (*HEADS[1:], "imitation", "kd", "total")


def _hydra_build(ctx: TrainContext) -> tuple[nn.Module, dict]:
    from centaur.hydra import HydraConfig, HydraModel

    cfg = HydraConfig(d_model=ctx.preset.d_model, num_layers=ctx.preset.num_layers, image_hw=ctx.feat_cfg.image_hw,
                      bev_px=ctx.feat_cfg.bev_px, vocab_poses=ctx.vocab.num_poses,
                      max_points_per_px=ctx.feat_cfg.max_points_per_px)
    return HydraModel(cfg), cfg.to_json()


def _hydra_vocab(ctx: TrainContext) -> tuple[torch.Tensor, torch.Tensor]:
    if "vocab_t" not in ctx.extra:
        ctx.extra["vocab_t"] = torch.from_numpy(np.array(ctx.vocab.poses)).to(ctx.device)
        ctx.extra["vocab_xy"] = torch.from_numpy(np.array(ctx.vocab.navsim_poses()[..., :2])).to(ctx.device)
    return ctx.extra["vocab_t"], ctx.extra["vocab_xy"]


def _hydra_prepare(ctx: TrainContext, dataset) -> None:
    from centaur.train import _required_queries

    _, vocab_xy = _hydra_vocab(ctx)
    ctx.extra["nearest_all"], ctx.extra["best_all"] = _required_queries(dataset, vocab_xy, ctx.device,
                                                                        ctx.preset.batch_size)


def _hydra_step(net, model, batch, ctx: TrainContext, items, rng, has_items: bool):
    from centaur.hydra import hydra_loss
    from centaur.train import select_queries

    vocab_t, vocab_xy = _hydra_vocab(ctx)
    human_xy = batch["human"][..., :2]
    # the queries of the whole global batch, the same draw on every rank
    nearest, best = ctx.extra["nearest_all"][items].reshape(-1), ctx.extra["best_all"][items].reshape(-1)
    idx = torch.from_numpy(select_queries(rng, ctx.vocab.size, ctx.preset.queries, nearest, best)).to(ctx.device)
    logits = net(batch["image"], batch["bev"], batch["ego"], vocab_t[idx])
    if not has_items:
        return logits, None, None
    loss, parts = hydra_loss(logits, vocab_xy[idx], human_xy, batch["targets"][:, idx])
    return logits, loss, parts


def _hydra_validate(model, batch, ctx: TrainContext, rng):
    from centaur.hydra import aggregate, hydra_loss

    vocab_t, vocab_xy = _hydra_vocab(ctx)
    logits = model(batch["image"], batch["bev"], batch["ego"], vocab_t)  # the whole vocabulary
    idx = torch.from_numpy(np.sort(rng.choice(ctx.vocab.size, size=min(ctx.preset.queries, ctx.vocab.size),
                                              replace=False))).to(ctx.device)
    _, parts = hydra_loss(logits[:, idx], vocab_xy[idx], batch["human"][..., :2], batch["targets"][:, idx])
    choice = aggregate(logits).argmax(dim=1)
    return parts, batch["targets"][torch.arange(len(choice)), choice, -1].tolist()


# ----------------------------------------------------------------------- transfuser / ltf
def _regression_parts() -> tuple[str, ...]:
    return ("nll", "regulariser", "total")


def _regression_build(latent: bool) -> Callable[[TrainContext], tuple[nn.Module, dict]]:
    def build(ctx: TrainContext) -> tuple[nn.Module, dict]:
        from centaur.train import _future_statistics
        from centaur.transfuser import TransFuserConfig, TransFuserModel

        cfg = TransFuserConfig(d_model=ctx.preset.d_model, num_layers=ctx.preset.num_layers,
                               image_hw=ctx.feat_cfg.image_hw, bev_px=ctx.feat_cfg.bev_px,
                               max_points_per_px=ctx.feat_cfg.max_points_per_px, latent=latent)
        model = TransFuserModel(cfg)
        mean, std = _future_statistics(ctx.features, ctx.tokens)
        model.set_normalisation(torch.from_numpy(mean), torch.from_numpy(std))
        return model, cfg.to_json()

    return build


def _evidential_coeff(ctx: TrainContext) -> float:
    from centaur.train import EVIDENTIAL_COEFF

    return float(ctx.config.extra.get("evidential_coeff", EVIDENTIAL_COEFF))


def _regression_step(net, model, batch, ctx: TrainContext, items, rng, has_items: bool):
    from centaur.evidential import evidential_loss

    raw = net(batch["image"], batch["bev"], batch["ego"])
    if not has_items:
        return raw, None, None
    loss, parts = evidential_loss(model.normalise(batch["human"]), raw, _evidential_coeff(ctx))
    return raw, loss, parts


def _regression_validate(model, batch, ctx: TrainContext, rng):
    from centaur.evidential import evidential_loss

    _, parts = evidential_loss(model.normalise(batch["human"]), model(batch["image"], batch["bev"], batch["ego"]),
                               _evidential_coeff(ctx))
    return parts, []


# --------------------------------------------------------------------------- ego status MLP
def _ego_build(ctx: TrainContext) -> tuple[nn.Module, dict]:
    from centaur.train import EgoStatusMLP

    return EgoStatusMLP(), {"hidden": 512}


def _ego_step(net, model, batch, ctx: TrainContext, items, rng, has_items: bool):
    pred = net(batch["ego"])
    if not has_items:
        return pred, None, None
    loss = torch.nn.functional.l1_loss(pred, batch["human"])
    return pred, loss, {"l1": float(loss.detach()), "total": float(loss.detach())}


def _ego_validate(model, batch, ctx: TrainContext, rng):
    loss = torch.nn.functional.l1_loss(model(batch["ego"]), batch["human"])
    return {"l1": float(loss), "total": float(loss)}, []


FAMILIES: dict[str, ModelFamily] = {
    "hydra": ModelFamily("hydra", "required", FEATURE_KEYS, _hydra_parts, _hydra_build, _hydra_step, _hydra_validate,
                         planner="hydra", ttt_agent="centaur", prepare=_hydra_prepare),
    "ego_status_mlp": ModelFamily("ego_status_mlp", "none", ("ego", "human"), lambda: ("l1", "total"), _ego_build,
                                  _ego_step, _ego_validate, planner="ego_status_mlp"),
    "transfuser": ModelFamily("transfuser", "average", FEATURE_KEYS, _regression_parts, _regression_build(False),
                              _regression_step, _regression_validate, planner="transfuser", ttt_agent="transfuser_se"),
    "ltf": ModelFamily("ltf", "average", FEATURE_KEYS, _regression_parts, _regression_build(True), _regression_step,
                       _regression_validate, planner="ltf", ttt_agent="transfuser_se"),
}


def family(name: str) -> ModelFamily:
    """The registered family ``name``; a one-line error naming the choices otherwise."""
    try:
        return FAMILIES[name]
    except KeyError:
        raise NavsafeError(f"--model {name!r}: choose {', '.join(FAMILIES)}") from None
