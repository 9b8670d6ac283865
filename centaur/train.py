"""Training of the planners: ``navsafe centaur train --model hydra|ego_status_mlp``.

The learning side of the agent protocol, as NAVSIM users know it: a feature builder (``centaur.features``),
a target builder (the logged human future; for ``hydra`` also the PDMS targets of
``navsafe centaur targets``), ``forward``, ``compute_loss`` and an optimizer, driven by :func:`train`.

A checkpoint folder holds ``config.json`` (model, feature and training settings, the vocabulary
hash), ``model.pt`` (the ``state_dict``, loadable with ``torch.load(..., weights_only=True)``),
``last.pt`` (model + optimizer + epoch, for resuming), ``losses.json`` and ``loss_curve.png``.
Same seed, same data, CPU: same weights (deterministic algorithms, seeded sampling, one thread
order; ``--threads`` does not change results on CPU).
"""

from __future__ import annotations

import json
import math
import random
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from centaur.distributed import SINGLE, Rank, all_reduce_mean, loss_scale
from centaur.families import FAMILIES, TrainContext, family
from centaur.features import FEATURE_KEYS
from navsafe import __version__
from navsafe.data.root import DataRoot
from navsafe.errors import NavsafeError

MODELS = tuple(FAMILIES)
#: the trajectory-regression planners (evidential heads; centaur.transfuser)
REGRESSION_MODELS = tuple(name for name, f in FAMILIES.items() if f.targets == "average")
#: A training set whose features and (compact) targets take at most this many bytes is read into memory
#: once (the mini world's 4,622 train tokens: about 0.5 GB); a larger one is read per item.
IN_MEMORY_MAX_BYTES = 2 * 1024**3


@dataclass(frozen=True)
class TrainPreset:
    """Training budget. ``tiny``: tests (seconds); ``mini``: the mini world (<= 20 min, 2 cores)."""

    name: str
    epochs: int
    batch_size: int
    queries: int  # vocabulary trajectories per step (hydra)
    lr: float = 1e-4
    d_model: int = 64
    num_layers: int = 2
    max_tokens: int | None = None
    #: with a validation split (early stopping) and no ``--epochs``: at most this many epochs
    #: (``None``: ``epochs``). Hydra on the mini world of seed 2422, early-stopped on navval with
    #: patience 4 and 30 allowed, kept epoch 14 / 21 / 18 on 25 / 50 / 100 % of navtrain's logs and
    #: scored 79.6 on navtest against 78.8 when stopped at 12 (docs/centaur.md): 12 under-trains.
    max_epochs: int | None = None


PRESETS = {
    "tiny": TrainPreset("tiny", epochs=3, batch_size=4, queries=64, lr=1e-3, d_model=32, num_layers=1, max_tokens=16),
    "mini": TrainPreset("mini", epochs=12, batch_size=16, queries=512, lr=1e-4, max_epochs=30),
}


def default_epochs(preset: TrainPreset, early_stopping: bool) -> int:
    """The epochs a run of ``preset`` gets without ``--epochs``: ``preset.max_epochs`` (at most) when it
    stops early on a validation split, else ``preset.epochs``."""
    return preset.max_epochs if early_stopping and preset.max_epochs is not None else preset.epochs


#: in a hydra checkpoint folder: each vocabulary trajectory's mean train target (K, 7), copied from the targets
VOCAB_AVERAGE = "vocab_average.npy"
#: per step, the queried trajectories always include these many nearest the human and best by target
NEAREST_HUMAN = 16
BEST_BY_TARGET = 16
#: weight of the evidential regulariser for transfuser / ltf (Amini et al.'s examples use 1e-2)
EVIDENTIAL_COEFF = 0.01


class TrainError(NavsafeError):
    """A training run that cannot start or resume (one line)."""


def seed_everything(seed: int) -> None:
    random.seed(seed)
    np.random.seed(seed % (2**32))
    torch.manual_seed(seed)
    torch.use_deterministic_algorithms(True, warn_only=True)


# ------------------------------------------------------------------------------ data
class PlannerDataset(torch.utils.data.Dataset):
    """Tokens of a split with cached features (and, for hydra, targets ``(K, 7)``).

    ``keys``: the feature arrays an item holds (a model that reads only the ego status need not load
    images); ``in_memory``: read the features and the targets (in their compact encoding) of every token
    once at construction, so that epochs cost no file reads, else read per item. ``None``: in memory
    when :meth:`memory_bytes` stays within :data:`IN_MEMORY_MAX_BYTES`.
    """

    def __init__(self, features, tokens: list[str], targets=None, keys: tuple[str, ...] = FEATURE_KEYS,
                 in_memory: bool | None = None) -> None:
        self.features = features
        self.tokens = list(tokens)
        self.targets = targets
        self.keys = tuple(keys)
        if in_memory is None:
            in_memory = bool(self.tokens) and self.memory_bytes() <= IN_MEMORY_MAX_BYTES
        self._memory = [self._read(t) for t in self.tokens] if in_memory else None
        self._encoded = [targets.load_encoded(t) for t in self.tokens] if in_memory and targets is not None else None

    def memory_bytes(self) -> int:
        """Estimated bytes of all tokens in memory (from the first token's arrays)."""
        first = self.features.load(self.tokens[0], self.keys)
        per_token = sum(a.nbytes for a in first.values())
        if self.targets is not None:
            per_token += sum(a.nbytes for a in self.targets.load_encoded(self.tokens[0]))
        return per_token * len(self.tokens)

    def _read(self, token: str) -> dict[str, torch.Tensor]:
        f = self.features.load(token, self.keys)
        return {k: torch.from_numpy(f[k]) for k in self.keys}

    def __len__(self) -> int:
        return len(self.tokens)

    def __getitem__(self, i: int) -> dict[str, Any]:
        token = self.tokens[i]
        item = dict(self._memory[i]) if self._memory is not None else self._read(token)
        if self._encoded is not None:
            from centaur.targets import decode

            item["targets"] = torch.from_numpy(decode(*self._encoded[i]))
        elif self.targets is not None:
            item["targets"] = torch.from_numpy(self.targets.load(token))
        return item


def _collate(items: list[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


# ------------------------------------------------------------------------------ models
class EgoStatusMLP(nn.Module):
    """NAVSIM's Ego Status MLP: ego status ``(B, 8)`` -> MLP -> ``(B, 8, 3)`` poses (x, y, heading)."""

    def __init__(self, hidden: int = 512) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(8, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(),
                                 nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 8 * 3))

    def forward(self, ego: torch.Tensor) -> torch.Tensor:
        out = self.net(ego.float()).view(-1, 8, 3)
        return torch.cat([out[..., :2], torch.tanh(out[..., 2:]) * math.pi], dim=-1)


def select_queries(rng: np.random.Generator, k_total: int, n: int, nearest: np.ndarray, best: np.ndarray) -> np.ndarray:
    """``n`` vocabulary indices for one step: the given nearest-to-human and best-by-target ones,
    the rest drawn uniformly without replacement (sorted, unique)."""
    must = np.unique(np.concatenate([nearest, best]))
    if len(must) >= n:
        return np.sort(must[:n])
    pool = np.setdiff1d(np.arange(k_total), must, assume_unique=False)
    extra = rng.choice(pool, size=n - len(must), replace=False)
    return np.sort(np.concatenate([must, extra]))


@dataclass
class TrainConfig:
    model: str
    data_root: str
    out: str
    seed: int = 0
    preset: str = "mini"
    epochs: int | None = None
    device: str = "cpu"
    split: str = "trainval"
    scene_filter: str | None = None
    targets: str | None = None
    vocab: str = "hydra_mdp_8192"
    features: str | None = None
    workers: int = 1
    threads: int | None = None
    #: data-parallel processes (``centaur.distributed``): 1 trains in this process
    devices: int = 1
    #: validation tokens (a scene filter of the same split, e.g. the world's ``navval.yaml``): their
    #: loss after every epoch, and ``model.pt`` is the best epoch's (early stopping)
    val_filter: str | None = None
    #: hydra: targets of the validation tokens (``navsafe centaur targets`` on them), for their loss
    #: and the PDMS of the trajectory the planner picks; the epoch with the best PDMS is kept
    val_targets: str | None = None
    #: stop after this many epochs without a better validation score (None: run every epoch)
    patience: int | None = None
    extra: dict = field(default_factory=dict)


def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name == "cuda" and not torch.cuda.is_available():
        raise TrainError("--device cuda: no CUDA device is available here (use --device cpu or auto)")
    if name not in ("cpu", "cuda"):
        raise TrainError(f"--device {name!r}: choose cpu, cuda or auto")
    return torch.device(name)


def _plot_losses(history: list[dict[str, float]], path: Path) -> None:
    """Training (solid) and validation (dashed) losses per epoch, log scale; the validation PDMS
    (hydra) on the right axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from centaur.plots import save_figure

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=110)
    epochs = [h["epoch"] for h in history]
    keys = [k for k in history[0] if k not in ("epoch", "seconds", "steps", "val_pdms")]
    for key in keys:
        ax.plot(epochs, [h.get(key, float("nan")) for h in history], marker="o", markersize=3,
                linestyle="--" if key.startswith("val_") else "-", label=key)
    ax.set_xlabel("epoch")
    ax.set_ylabel("loss (mean over the epoch / the validation tokens)")
    ax.set_yscale("log")
    ax.legend(fontsize=6, ncol=2)
    ax.grid(alpha=0.3)
    if any("val_pdms" in h for h in history):
        right = ax.twinx()
        right.plot(epochs, [100 * h.get("val_pdms", float("nan")) for h in history], color="black", marker="s",
                   label="validation PDMS")
        right.set_ylabel("validation PDMS of the pick")
        right.legend(fontsize=6, loc="lower right")
    save_figure(plt, fig, path)


def load_state_dict(path: Path) -> dict:
    """``torch.load(path, weights_only=True)``: a file holding pickled objects is refused."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # noqa: BLE001 - torch raises UnpicklingError, RuntimeError, ...
        raise TrainError(f"{path}: not a plain weights file ({type(exc).__name__}: "
                         f"{str(exc).splitlines()[0][:160]})") from None


def train(config: TrainConfig, progress=None, log=print, rank: Rank | None = None, init_file: str | None = None) -> Path:
    """Train one model; resumable from its last finished epoch. Returns the checkpoint folder.

    ``config.devices`` > 1: data-parallel (:mod:`centaur.distributed`). Under ``torchrun`` this
    process is the rank its environment names; otherwise the ranks are spawned here, and only
    rank 0 logs (plain lines) and writes the checkpoint."""
    from centaur.distributed import launch, rank_from_env

    if config.devices < 1:
        raise TrainError(f"--devices must be >= 1, got {config.devices}")
    if rank is None and config.devices > 1:
        rank = rank_from_env()
        if rank is None:
            launch(_train_spawned, config.devices, config)
            return Path(config.out)
        if rank.world_size != config.devices:
            raise TrainError(f"--devices {config.devices}, but torchrun started {rank.world_size} processes")
        if not rank.is_main:  # one log and one progress display: rank 0's
            progress, log = None, (lambda m: None)
    return _train(config, progress, log, rank or SINGLE, init_file)


def _train_spawned(config: TrainConfig, rank: Rank, init_file: str) -> None:
    _train(config, None, lambda m: print(m, flush=True) if rank.is_main else None, rank, init_file)


def _train(config: TrainConfig, progress, log, rank: Rank, init_file: str | None) -> Path:
    from centaur.distributed import barrier, device_of, global_batchnorm, init_process_group, shard
    from centaur.features import FeatureCache, FeatureConfig, build_feature_cache
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter

    if config.model not in MODELS:
        raise TrainError(f"--model {config.model!r}: choose {', '.join(MODELS)}")
    fam = family(config.model)
    if config.preset not in PRESETS:
        raise TrainError(f"--preset {config.preset!r}: choose {', '.join(PRESETS)}")
    preset = PRESETS[config.preset]
    epochs = config.epochs if config.epochs is not None else default_epochs(preset, config.val_filter is not None)
    if epochs < 1:
        raise TrainError(f"--epochs must be >= 1, got {epochs}")
    device = resolve_device(config.device)
    if rank.distributed:
        device = device_of(device, rank)
        init_process_group(rank, device, init_file)
        if rank.is_main:
            log(f"data-parallel: {rank.world_size} processes ({device.type}, "
                f"{'nccl' if device.type == 'cuda' else 'gloo'})")
    if config.threads:
        torch.set_num_threads(config.threads)
    out = Path(config.out)
    seed_everything(config.seed)

    sf = read_scene_filter(config.scene_filter) if config.scene_filter else None
    loader = SceneLoader(config.data_root, config.split, sf)
    tokens = loader.tokens()
    targets = vocab = targets_avg = None
    if fam.targets == "required":
        from navsafe.vocab import load_vocabulary

        if config.targets is None:
            raise TrainError(f"--model {config.model} needs --targets (run `navsafe centaur targets` first)")
        vocab = load_vocabulary(config.vocab)
        targets = _open_targets(config.targets, config.vocab, vocab, tokens, "tokens",
                                "; compute them with the same --split / --filter")
    elif fam.targets == "average" and config.targets is not None:
        # not trained on: only each vocabulary trajectory's average target is copied, for the
        # candidates of TransFuser-SE and the fallback layer at inference
        from centaur.targets import Targets
        from navsafe.vocab import load_vocabulary

        targets_avg = Targets(config.targets)
        vocab = load_vocabulary(config.vocab)
        if targets_avg.vocab_sha256 != vocab.sha256:
            raise TrainError(f"{config.targets}: targets of another vocabulary than {config.vocab}")
    if preset.max_tokens is not None:
        tokens = tokens[: preset.max_tokens]
    if not tokens:
        raise TrainError(f"split '{config.split}' selects 0 tokens: nothing to train on")
    feat_cfg = FeatureConfig()
    feat_root = Path(config.features) if config.features else DataRoot(config.data_root).feature_cache_dir
    t0 = time.perf_counter()
    if rank.is_main:  # one writer; the other ranks read what it built
        build_feature_cache(config.data_root, config.split, tokens, feat_root, config.scene_filter, feat_cfg,
                            workers=config.workers, progress=progress)
    barrier(rank)
    features = FeatureCache(feat_root, feat_cfg)
    feature_s = time.perf_counter() - t0

    # ----- model, optimizer, resume
    ctx = TrainContext(config=config, preset=preset, feat_cfg=feat_cfg, device=device, vocab=vocab,
                       features=features, tokens=tokens)
    model, model_json = fam.build(ctx)
    model.to(device)
    net: nn.Module = model  # what the training steps call: the model itself, or its DDP wrapper
    if rank.distributed:
        from torch.nn.parallel import DistributedDataParallel

        global_batchnorm(model)
        net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None)
    opt = torch.optim.AdamW(model.parameters(), lr=preset.lr, weight_decay=0.0)
    identity = {"model": config.model, "model_config": model_json, "features": asdict(feat_cfg), "seed": config.seed,
                "preset": asdict(preset), "epochs": epochs, "split": config.split,
                "scene_filter": config.scene_filter, "data_root": str(Path(config.data_root).resolve()),
                "vocab": config.vocab if vocab is not None else None,
                "vocab_sha256": vocab.sha256 if vocab is not None else None,
                "targets": str(Path(config.targets).resolve()) if config.targets else None,
                "n_tokens": len(tokens), "navsafe_version": __version__,
                "val_filter": config.val_filter, "val_targets": str(Path(config.val_targets).resolve())
                if config.val_targets else None, "patience": config.patience}
    if rank.is_main:
        out.mkdir(parents=True, exist_ok=True)
    barrier(rank)
    history: list[dict[str, float]] = []
    start_epoch = 0
    cfg_path = out / "config.json"
    if (out / "last.pt").is_file() and cfg_path.is_file():
        old = json.loads(cfg_path.read_text())
        same = {k: v for k, v in old.items() if k not in ("epochs", "finished", "timing_s", "devices", "selected")}
        now = json.loads(json.dumps({k: v for k, v in identity.items() if k != "epochs"}))
        if same != now:
            raise TrainError(f"{out}: holds a run with other settings; use a new --out")
        state = load_state_dict(out / "last.pt")
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        start_epoch = int(state["epoch"])
        history = json.loads((out / "losses.json").read_text()) if (out / "losses.json").is_file() else []
        torch.set_rng_state(state["torch_rng"])
        log(f"resuming {out} after epoch {start_epoch}")
    barrier(rank)  # every rank has read the old config before rank 0 rewrites it
    if rank.is_main:
        cfg_path.write_text(json.dumps({**identity, "finished": False}, indent=2))
        for t in (targets, targets_avg):  # the candidates and fallbacks need it at inference
            if t is not None:
                np.save(out / VOCAB_AVERAGE, t.average(), allow_pickle=False)

    ds = PlannerDataset(features, tokens, targets, keys=fam.keys)  # the Ego Status MLP: ego status and future only
    val = _validation_set(config, features, feat_root, feat_cfg, vocab, rank, progress)
    if fam.prepare is not None:
        fam.prepare(ctx, ds)
    selected = {"epoch": 0, "score": None, "by": None, "since": 0}
    if start_epoch and (out / "last.pt").is_file():
        selected = state.get("best", selected)
    t_train = time.perf_counter()
    for epoch in range(start_epoch, epochs):
        if config.patience is not None and val is not None and selected["since"] >= config.patience:
            log(f"early stop: no better validation {selected['by']} for {selected['since']} epochs "
                f"(best epoch {selected['epoch']})")
            break
        # the order and the query draws of an epoch depend on (seed, epoch) only: a resumed run is the same
        rng = np.random.default_rng([config.seed, epoch])
        order = rng.permutation(len(ds))
        model.train()
        sums: dict[str, float] = {}
        steps = 0
        t_epoch = time.perf_counter()
        for start in range(0, len(order), preset.batch_size):
            items = order[start : start + preset.batch_size]
            mine = shard(items, rank)
            # a rank without items this batch still runs the (empty) forward: batch norm's global
            # statistics and DDP's gradient average need every rank
            batch = _collate([ds[int(i)] for i in (mine if len(mine) else items[:1])])
            batch = {k: (v if len(mine) else v[:0]).to(device) for k, v in batch.items()}
            logits, loss, parts = fam.step(net, model, batch, ctx, items, rng, bool(len(mine)))
            if not len(mine):
                loss, parts = logits.sum() * 0.0, dict.fromkeys(fam.loss_parts(), 0.0)
            if rank.distributed:
                loss = loss * loss_scale(len(mine), len(items), rank)
                parts = all_reduce_mean(parts, float(len(mine)), rank)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            steps += 1
            for k, v in parts.items():
                sums[k] = sums.get(k, 0.0) + v
            if progress is not None:
                progress(min(start + preset.batch_size, len(order)), len(order),
                         f"epoch {epoch + 1}/{epochs} loss {parts['total']:.4f}")
        record = {"epoch": epoch + 1, **{k: v / steps for k, v in sums.items()},
                  "seconds": time.perf_counter() - t_epoch, "steps": steps}
        improved = True
        if val is not None:
            record.update(_validate(model, val, config, preset, vocab, device, ctx))
            by, score = ("val_pdms", record["val_pdms"]) if "val_pdms" in record else ("val_total", -record["val_total"])
            improved = selected["score"] is None or score > selected["score"]
            selected = ({"epoch": epoch + 1, "score": score, "by": by, "since": 0} if improved
                        else {**selected, "since": selected["since"] + 1})
        history.append(record)
        if rank.is_main:
            _atomic_save({"model": model.state_dict(), "optimizer": opt.state_dict(), "epoch": epoch + 1,
                          "torch_rng": torch.get_rng_state(), "best": selected}, out / "last.pt")
            if improved:  # model.pt: the best epoch by validation (without validation: the last)
                _atomic_save(model.state_dict(), out / "model.pt")
            (out / "losses.json").write_text(json.dumps(history, indent=1))
        barrier(rank)
        log(f"epoch {epoch + 1}/{epochs}: " + ", ".join(f"{k} {v:.4f}" for k, v in record.items()
                                                        if k not in ("epoch", "steps")))
    if rank.is_main:
        _plot_losses(history, out / "loss_curve.png")
        cfg_path.write_text(json.dumps({**identity, "finished": True,
                                        "timing_s": {"features": feature_s, "training": time.perf_counter() - t_train,
                                                     "epochs": [h["seconds"] for h in history]},
                                        "devices": rank.world_size,
                                        "selected": ({"epoch": selected["epoch"], "by": selected["by"]} if val is not None
                                                     else {"epoch": len(history) and history[-1]["epoch"],
                                                           "by": "last epoch"})}, indent=2))
    if rank.distributed:
        import torch.distributed as dist

        barrier(rank)
        dist.destroy_process_group()
    return out


def _open_targets(path: str, vocab_name: str, vocab, tokens: list[str], what: str, hint: str = ""):
    """The targets folder ``path``, checked: computed for ``vocab`` and holding every token."""
    from centaur.targets import Targets

    targets = Targets(path)
    if targets.vocab_sha256 != vocab.sha256:
        raise TrainError(f"{path}: targets of another vocabulary than {vocab_name}")
    missing = [t for t in tokens if t not in targets]
    if missing:
        raise TrainError(f"{len(missing)} of {len(tokens)} {what} have no targets in {path} (first {missing[0]}){hint}")
    return targets


@dataclass
class _Validation:
    dataset: PlannerDataset
    tokens: list[str]
    has_targets: bool


def _validation_set(config: TrainConfig, features, feat_root: Path, feat_cfg, vocab, rank: Rank,
                    progress) -> _Validation | None:
    """The validation tokens' dataset (features built when missing), or None without ``val_filter``."""
    if config.val_filter is None:
        if config.val_targets is not None or config.patience is not None:
            raise TrainError("--val-targets and --patience need --val-filter (the validation tokens)")
        return None
    from centaur.distributed import barrier
    from centaur.features import FeatureCache, build_feature_cache
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter

    tokens = SceneLoader(config.data_root, config.split, read_scene_filter(config.val_filter)).tokens()
    if not tokens:
        raise TrainError(f"--val-filter {config.val_filter}: selects no token of split '{config.split}'")
    if rank.is_main:
        build_feature_cache(config.data_root, config.split, tokens, feat_root, config.val_filter, feat_cfg,
                            workers=config.workers, progress=progress)
    barrier(rank)
    features = FeatureCache(feat_root, feat_cfg)
    targets = None
    fam = family(config.model)
    if fam.targets == "required":
        if config.val_targets is None:
            raise TrainError(f"--model {config.model} with --val-filter needs --val-targets (run `navsafe centaur "
                             "targets` on the validation tokens): its loss and PDMS read them")
        targets = _open_targets(config.val_targets, config.vocab, vocab, tokens, "validation tokens")
    return _Validation(PlannerDataset(features, tokens, targets, keys=fam.keys), tokens, targets is not None)


@torch.no_grad()
def _validate(model: nn.Module, val: _Validation, config: TrainConfig, preset, vocab, device,
              ctx: TrainContext | None = None) -> dict[str, float]:
    """``val_<part>`` losses (the training loss on the validation tokens; hydra's queries one fixed
    draw) and, for a scoring planner, ``val_pdms``: the mean true PDMS (from the targets) of the
    vocabulary trajectory the planner picks on each token."""
    fam = family(config.model)
    if ctx is None:
        from centaur.features import FeatureConfig

        ctx = TrainContext(config=config, preset=preset, feat_cfg=FeatureConfig(), device=device, vocab=vocab)
    was_training = model.training
    model.eval()
    sums: dict[str, float] = {}
    pdms: list[float] = []
    n = 0
    rng = np.random.default_rng([config.seed, 987_654])
    for start in range(0, len(val.dataset), preset.batch_size):
        items = list(range(start, min(start + preset.batch_size, len(val.dataset))))
        batch = {k: v.to(device) for k, v in _collate([val.dataset[i] for i in items]).items()}
        parts, picked = fam.validate(model, batch, ctx, rng)
        pdms += picked
        for k, v in parts.items():
            sums[k] = sums.get(k, 0.0) + v * len(items)
        n += len(items)
    model.train(was_training)
    out = {f"val_{k}": v / n for k, v in sums.items()}
    if pdms:
        out["val_pdms"] = float(np.mean(pdms))
    return out


def _loss_parts(model: str) -> tuple[str, ...]:
    """The names of the loss parts a model's training step reports (every rank reduces the same)."""
    return family(model).loss_parts()


def _required_queries(ds: PlannerDataset, vocab_xy: torch.Tensor, device: torch.device,
                      chunk: int) -> tuple[np.ndarray, np.ndarray]:
    """Per item of ``ds``, the vocabulary indices every training step on it must query, ``(N, 9)``
    each: the nearest to the logged future (summed L2 over NAVSIM's 8 poses, ``vocab_xy``
    ``(K, 8, 2)``) and the best by target PDMS. Fixed per token, so computed once, not per step."""
    nearest, best = [], []
    with torch.no_grad():
        for start in range(0, len(ds), chunk):
            batch = _collate([ds[i] for i in range(start, min(start + chunk, len(ds)))])
            human_xy = batch["human"][..., :2].to(device)
            dist = torch.linalg.vector_norm(vocab_xy[None] - human_xy[:, None], dim=-1).sum(-1)  # (B, K)
            nearest.append(torch.topk(-dist, NEAREST_HUMAN // 2 + 1, dim=1).indices.cpu().numpy())
            best.append(torch.topk(batch["targets"][..., 6].to(device), BEST_BY_TARGET // 2 + 1, dim=1).indices.cpu().numpy())
    return np.concatenate(nearest), np.concatenate(best)


def _future_statistics(features, tokens: list[str]) -> tuple[np.ndarray, np.ndarray]:
    """Per-scalar mean and std ``(8, 3)`` of the logged futures of the training tokens (float32)."""
    futures = np.stack([features.load(t, ("human",))["human"] for t in tokens]).astype(np.float64)
    std = futures.std(axis=0) if len(futures) > 1 else np.ones(futures.shape[1:])
    return futures.mean(axis=0).astype(np.float32), np.maximum(std, 1e-3).astype(np.float32)


def _atomic_save(obj: Any, path: Path) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    torch.save(obj, tmp)
    tmp.replace(path)
