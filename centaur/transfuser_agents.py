"""Agents of the regression planners: ``transfuser``, ``ltf``, ``transfuser_se``, ``transfuser_fallback``.

``navsafe eval --agent transfuser --agent-arg checkpoint=DIR`` (a folder of
``navsafe centaur train --model transfuser``). Options (``--agent-arg``) shared by all:
``device``, ``threads``; for the uncertainty: ``candidates`` (M, 100), ``candidate_seed``,
``targets`` (a targets folder, where the checkpoint holds no ``vocab_average.npy``), ``tau``
(0.02), ``samples`` (N draws from the NIG, 16), ``vocab`` (hydra_mdp_8192). Every agent records
``uncertainty_evidential`` and, with candidates, ``uncertainty_semantic`` per token.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from centaur.agents import _bool, _checkpoint, _float, _int, _vocab_average
from navsafe.agents.base import AgentError
from navsafe.data.scene import AgentInput, SensorConfig, Trajectory, TrajectorySampling


class TransFuserAgent:
    """TransFuser (camera + lidar): regresses NAVSIM's 8 poses, drives ``gamma``."""

    requires_scene = False
    agent_name = "transfuser"
    model_name = "transfuser"
    default_measure = "semantic"

    def __init__(self, checkpoint: str | None = None, device: str = "cpu", threads: str | int | None = None,
                 measure: str | None = None, candidates: str | int = 100, candidate_seed: str | int = 0,
                 targets: str | None = None, tau: str | float = 0.02, samples: str | int = 16,
                 vocab: str | None = None, clusters: str = "directional") -> None:
        from centaur.regression_ttt import REGRESSION_MEASURES
        from centaur.uncertainty import CLUSTERINGS

        self.checkpoint = checkpoint
        self.device_name = device
        self.threads = _int(threads, "threads", self.agent_name) if threads else None
        self.measure = measure or self.default_measure
        if self.measure not in REGRESSION_MEASURES:
            raise AgentError(f"agent {self.agent_name}: measure={self.measure!r}: expected one of "
                             f"{', '.join(REGRESSION_MEASURES)}")
        self.n_candidates = _int(candidates, "candidates", self.agent_name)
        self.candidate_seed = _int(candidate_seed, "candidate_seed", self.agent_name)
        self.targets = targets
        self.tau = _float(tau, "tau", self.agent_name)
        self.samples = _int(samples, "samples", self.agent_name)
        if clusters not in CLUSTERINGS:
            raise AgentError(f"agent {self.agent_name}: clusters={clusters!r}: expected one of {', '.join(CLUSTERINGS)}")
        self.clusters = clusters
        self.vocab_name = vocab
        self.model = None
        self.unc = None
        self.last_extras: dict[str, float] = {}

    def name(self) -> str:
        return self.agent_name

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig(cam_f0=(3,), lidar_pc=(3,))

    def initialize(self) -> None:
        from centaur.features import FeatureConfig
        from centaur.regression_ttt import RegressionUncertainty
        from centaur.train import load_state_dict, resolve_device
        from centaur.transfuser import TransFuserConfig, TransFuserModel
        from centaur.uncertainty import sample_candidates
        from navsafe.vocab import load_vocabulary

        folder, cfg = _checkpoint(self.checkpoint, self.agent_name, self.model_name)
        if self.threads:
            torch.set_num_threads(self.threads)
        self.device = resolve_device(self.device_name)
        self.features_cfg = FeatureConfig(**{**cfg["features"], "image_hw": tuple(cfg["features"]["image_hw"])})
        self.model_cfg = TransFuserConfig.from_json(cfg["model_config"])
        model = TransFuserModel(self.model_cfg)
        model.load_state_dict(load_state_dict(Path(folder) / "model.pt"))
        self.model = model.to(self.device).eval()
        self.vocab = load_vocabulary(self.vocab_name or cfg.get("vocab") or "hydra_mdp_8192")
        if cfg.get("vocab_sha256") and self.vocab.sha256 != cfg["vocab_sha256"] and self.vocab_name is None:
            raise AgentError(f"agent {self.agent_name}: vocabulary {cfg.get('vocab')} differs from the one {folder} "
                             "was trained with")
        self.vocab_average = _vocab_average(Path(folder), self.targets, self.vocab.size, self.agent_name)
        self._navsim = np.asarray(self.vocab.navsim_poses(), dtype=np.float32)  # (K, 8, 3)
        if self.vocab_average is not None:
            m = min(self.n_candidates, int((self.vocab_average[:, -1] > 0).sum()))
            self.candidates_idx = sample_candidates(self.vocab_average[:, -1], m, self.candidate_seed)
            try:
                self.unc = RegressionUncertainty(self.model, torch.from_numpy(self._navsim[self.candidates_idx]),
                                                 self.measure, self.tau, self.samples, self.candidate_seed,
                                                 clusters=self.clusters)
            except ValueError as exc:
                raise AgentError(f"agent {self.agent_name}: {exc}") from None

    def features(self, agent_input: AgentInput) -> dict[str, np.ndarray]:
        from centaur.features import build_features

        return build_features(agent_input, self.features_cfg)

    @torch.no_grad()
    def predict_raw(self, batch: dict[str, np.ndarray]) -> torch.Tensor:
        """``(B, 8, 3, 4)`` raw evidential outputs for a batch of features."""
        t = {k: torch.as_tensor(batch[k]).to(self.device) for k in ("image", "bev", "ego")}
        return self.model(t["image"], t["bev"], t["ego"])

    def predict_nig(self, batch: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The NIG of every scalar, ``(B, 8, 3)`` each: ``gamma`` in metres / radians, ``upsilon``,
        ``alpha``, ``beta`` (beta in normalised units, as the model learns it)."""
        raw = self.predict_raw(batch)
        gamma, upsilon, alpha, beta = self.model.nig(raw)
        return {"gamma": self.model.plan(raw).cpu().numpy(), "upsilon": upsilon.cpu().numpy(),
                "alpha": alpha.cpu().numpy(), "beta": beta.cpu().numpy()}

    @torch.no_grad()
    def uncertainties(self, raw: torch.Tensor) -> dict[str, float]:
        from centaur.evidential import evidential_uncertainty, moments

        gamma, upsilon, alpha, beta = self.model.nig(raw)
        out = {"uncertainty_evidential": float(evidential_uncertainty(upsilon.flatten(1))[0]),
               "evidential_epistemic_var": float(moments(gamma, upsilon, alpha, beta)["epistemic"].mean())}
        if self.unc is not None:
            out["uncertainty_semantic"] = float(self.unc.of_raw(raw, "semantic")[0])
        out["uncertainty"] = out.get(f"uncertainty_{self.measure}", float("nan"))
        return out

    def compute_trajectory(self, agent_input: AgentInput, scene=None) -> Trajectory:
        if self.model is None:
            raise AgentError(f"agent {self.agent_name}: initialize() was not called")
        t0 = time.perf_counter()
        raw = self.predict_raw({k: v[None] for k, v in self.features(agent_input).items()})
        poses = self.model.plan(raw)[0].cpu().numpy().astype(np.float32)
        latency_ms = 1000.0 * (time.perf_counter() - t0)
        self.last_extras = {**self.uncertainties(raw), "latency_ms": latency_ms}
        return _trajectory(poses)


def _trajectory(poses: np.ndarray) -> Trajectory:
    return Trajectory(np.asarray(poses, dtype=np.float32), TrajectorySampling(num_poses=8, interval_s=0.5))


class LTFAgent(TransFuserAgent):
    """Latent TransFuser: camera only (the lidar branch is a learned latent; no lidar is read)."""

    agent_name = "ltf"
    model_name = "ltf"

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig(cam_f0=(3,), lidar_pc=False)


class TransFuserSEAgent(TransFuserAgent):
    """TransFuser-SE: a TransFuser checkpoint with one TTT step per token minimising Semantic Entropy
    (or ``measure=evidential``: the evidential uncertainty) over the input's frames
    (:mod:`centaur.regression_ttt`). Options: ``frames`` (1-4), ``lr`` (1e-4), ``strict``,
    ``selective`` (TTT only above this uncertainty), ``svd`` (TTT*)."""

    agent_name = "transfuser_se"
    model_name = "transfuser"

    def __init__(self, checkpoint: str | None = None, device: str = "cpu", threads: str | int | None = None,
                 measure: str | None = None, frames: str | int = 4, lr: str | float = 1e-4,
                 strict: str | bool = False, selective: str | float | None = None, svd: str | bool = False,
                 candidates: str | int = 100, candidate_seed: str | int = 0, targets: str | None = None,
                 tau: str | float = 0.02, samples: str | int = 16, vocab: str | None = None,
                 clusters: str = "directional") -> None:
        super().__init__(checkpoint, device, threads, measure, candidates, candidate_seed, targets, tau, samples, vocab,
                         clusters)
        from centaur.regression_ttt import RegressionTTTConfig

        try:
            self.ttt_config = RegressionTTTConfig(
                measure=self.measure, frames=_int(frames, "frames", self.agent_name),
                lr=_float(lr, "lr", self.agent_name), strict=_bool(strict, "strict", self.agent_name),
                selective_threshold=_float(selective, "selective", self.agent_name),
                svd=_bool(svd, "svd", self.agent_name))
        except ValueError as exc:
            raise AgentError(f"agent {self.agent_name}: {exc}") from None
        self.planner = None

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig(cam_f0=True, lidar_pc=True)  # every history frame: TTT learns from them

    def initialize(self) -> None:
        super().initialize()
        from centaur.regression_ttt import RegressionTTTPlanner, RegressionUncertainty

        if self.vocab_average is None:
            raise AgentError(f"agent {self.agent_name}: needs each vocabulary trajectory's average train PDMS for its "
                             f"candidates: {self.checkpoint} holds no vocab_average.npy; pass --agent-arg targets=DIR "
                             "(a `navsafe centaur targets` folder) or train with --targets")
        unc = RegressionUncertainty(self.model, self.unc.candidates, self.measure, self.tau, self.samples,
                                    self.candidate_seed, clusters=self.clusters)
        self.planner = RegressionTTTPlanner(self.model, unc, self.ttt_config)

    def compute_trajectory(self, agent_input: AgentInput, scene=None) -> Trajectory:
        from centaur.features import frame_features

        if self.planner is None:
            raise AgentError(f"agent {self.agent_name}: initialize() was not called")
        t0 = time.perf_counter()
        n = len(agent_input.ego_statuses)
        per = [frame_features(agent_input, i, self.features_cfg) for i in range(n - 1)]
        history_ms = 1000.0 * (time.perf_counter() - t0)
        per.append(frame_features(agent_input, n - 1, self.features_cfg))
        frames = {k: torch.as_tensor(np.stack([f[k] for f in per])).to(self.device) for k in ("image", "bev", "ego")}
        result = self.planner.plan(frames)
        total_ms = 1000.0 * (time.perf_counter() - t0)
        self.last_extras = {**result.extras, "history_features_ms": history_ms,
                            "ttt_changed_plan": float(not np.array_equal(result.poses, result.base_poses)),
                            "latency_ms": total_ms - history_ms - result.extras.get("ttt_diagnostic_ms", 0.0)}
        return _trajectory(result.poses)


class TransFuserFallbackAgent(TransFuserAgent):
    """The fallback layer on TransFuser: when the uncertainty (``measure``: evidential, default
    threshold 0.5, the point where epistemic and aleatoric variance are equal; semantic, 0.5 ln 5)
    exceeds ``threshold``, the plan is replaced by the nearest (L2 over the 8 poses' x, y) of the
    ``fallbacks`` (20) vocabulary trajectories with the highest average train PDMS."""

    agent_name = "transfuser_fallback"
    model_name = "transfuser"
    default_measure = "evidential"

    def __init__(self, checkpoint: str | None = None, device: str = "cpu", threads: str | int | None = None,
                 measure: str | None = None, threshold: str | float | None = None, fallbacks: str | int = 20,
                 candidates: str | int = 100, candidate_seed: str | int = 0, targets: str | None = None,
                 tau: str | float = 0.02, samples: str | int = 16, vocab: str | None = None,
                 clusters: str = "directional") -> None:
        super().__init__(checkpoint, device, threads, measure, candidates, candidate_seed, targets, tau, samples, vocab,
                         clusters)
        from centaur.uncertainty import HALF_LN5

        self.threshold = _float(threshold, "threshold", self.agent_name)
        if self.threshold is None:
            self.threshold = 0.5 if self.measure == "evidential" else HALF_LN5
        self.n_fallbacks = _int(fallbacks, "fallbacks", self.agent_name)

    def initialize(self) -> None:
        super().initialize()
        if self.vocab_average is None:
            raise AgentError(f"agent {self.agent_name}: needs each vocabulary trajectory's average train PDMS: "
                             f"{self.checkpoint} holds no vocab_average.npy; pass --agent-arg targets=DIR")
        self.fallback_idx = np.argsort(-self.vocab_average[:, -1], kind="stable")[: self.n_fallbacks]

    def nearest_fallback(self, poses: np.ndarray) -> int:
        """The fallback trajectory nearest (L2 over the 8 poses' x, y) to ``poses`` ``(8, 3)``."""
        cand = self._navsim[self.fallback_idx][..., :2]
        d = np.linalg.norm((cand - poses[None, :, :2]).reshape(len(cand), -1), axis=1)
        return int(self.fallback_idx[int(np.argmin(d))])

    def compute_trajectory(self, agent_input: AgentInput, scene=None) -> Trajectory:
        if self.model is None:
            raise AgentError(f"agent {self.agent_name}: initialize() was not called")
        t0 = time.perf_counter()
        raw = self.predict_raw({k: v[None] for k, v in self.features(agent_input).items()})
        poses = self.model.plan(raw)[0].cpu().numpy().astype(np.float32)
        with torch.no_grad():  # only the deciding measure counts in the latency
            h = float(self.unc.of_raw(raw, self.measure)[0])
        fell_back = h > self.threshold
        if fell_back:
            poses = self._navsim[self.nearest_fallback(poses)]
        latency_ms = 1000.0 * (time.perf_counter() - t0)
        self.last_extras = {**self.uncertainties(raw), "fallback": float(fell_back), "latency_ms": latency_ms}
        return _trajectory(poses)
