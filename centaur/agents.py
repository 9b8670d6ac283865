"""Agents of the trained planners, for ``navsafe eval --agent hydra --agent-arg checkpoint=DIR``.

Registered with navsafe through the ``navsafe.agents`` entry point (navsafe never imports centaur).
A checkpoint folder is what ``navsafe centaur train`` writes: ``config.json`` + ``model.pt``.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import torch

from navsafe.agents.base import AgentError
from navsafe.data.scene import AgentInput, SensorConfig, Trajectory, TrajectorySampling
from navsafe.user_files import dataclass_from_json, read_json


def _checkpoint(checkpoint: str | None, agent: str, model: str) -> tuple[Path, dict]:
    if not checkpoint:
        raise AgentError(f"agent {agent} needs a checkpoint: --agent-arg checkpoint=DIR (a folder written by "
                         f"`navsafe centaur train --model {model}`)")
    folder = Path(checkpoint)
    cfg_path = folder / "config.json"
    if not cfg_path.is_file() or not (folder / "model.pt").is_file():
        raise AgentError(f"agent {agent}: {folder} holds no config.json and model.pt (train one with "
                         f"`navsafe centaur train --model {model} --out {folder}`)")
    cfg = read_json(cfg_path, "checkpoint config.json")
    need = ("model", "model_config") + (("vocab", "vocab_sha256", "features") if model != "ego_status_mlp" else ())
    lacking = [k for k in need if k not in cfg]
    if lacking:
        raise AgentError(f"agent {agent}: {cfg_path}: no {', '.join(lacking)} (not a config.json that "
                         f"`navsafe centaur train --model {model}` wrote)")
    if cfg.get("model") != model:
        raise AgentError(f"agent {agent}: {folder} is a {cfg.get('model')!r} checkpoint, not {model!r}")
    return folder, cfg


def _int(value: str | int, name: str, agent: str) -> int:
    try:
        return int(value)
    except (TypeError, ValueError):
        raise AgentError(f"agent {agent}: {name}={value!r} is not an integer") from None


def _float(value: str | float | None, name: str, agent: str) -> float | None:
    if value is None or value == "":
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        raise AgentError(f"agent {agent}: {name}={value!r} is not a number") from None


def _bool(value: str | bool, name: str, agent: str) -> bool:
    if isinstance(value, bool):
        return value
    v = str(value).strip().lower()
    if v in ("1", "true", "yes", "on"):
        return True
    if v in ("0", "false", "no", "off"):
        return False
    raise AgentError(f"agent {agent}: {name}={value!r}: expected true or false")


def _vocab_average(folder: Path, targets: str | None, k: int, agent: str) -> np.ndarray | None:
    """``(K, 7)`` each trajectory's mean train target: the checkpoint's copy, else ``targets=DIR``'s."""
    from centaur.train import VOCAB_AVERAGE

    path = folder / VOCAB_AVERAGE
    if targets:
        path = Path(targets) / "vocab_average.npy"
        if not path.is_file():
            raise AgentError(f"agent {agent}: targets={targets} holds no vocab_average.npy (a `navsafe centaur "
                             "targets` folder)")
    if not path.is_file():
        return None
    avg = np.load(path, allow_pickle=False)
    if avg.shape != (k, 7):
        raise AgentError(f"agent {agent}: {path} has shape {avg.shape}, expected ({k}, 7) for the checkpoint's vocabulary")
    return avg


#: how the Hydra agent picks: ``top1`` the best-scored trajectory (the planner); ``cluster_vote``
#: the best-scored one within the cluster of most candidate mass (a diagnostic: what TTT could reach)
PICKS = ("top1", "cluster_vote")


class HydraAgent:
    """The Hydra-style scoring planner: scores the whole vocabulary, drives the best trajectory.

    Agent options: ``checkpoint``; ``measure``, ``candidates``, ``candidate_seed``, ``tau``,
    ``clusters``, ``temperature`` (the recorded uncertainties); ``targets``; ``pick`` (:data:`PICKS`).
    """

    requires_scene = False

    agent_name = "hydra"

    def __init__(self, checkpoint: str | None = None, device: str = "cpu", threads: str | int | None = None,
                 measure: str = "cluster", candidates: str | int = 100, candidate_seed: str | int = 0,
                 targets: str | None = None, tau: str | float = 0.06, clusters: str = "directional",
                 temperature: str | float = 1.0, pick: str = "top1") -> None:
        from centaur.uncertainty import CLUSTERINGS

        self.checkpoint = checkpoint
        self.device_name = device
        self.threads = int(threads) if threads else None
        self.measure = measure
        self.n_candidates = _int(candidates, "candidates", self.agent_name)
        self.candidate_seed = _int(candidate_seed, "candidate_seed", self.agent_name)
        self.targets = targets
        self.tau = _float(tau, "tau", self.agent_name)
        if clusters not in CLUSTERINGS:
            raise AgentError(f"agent {self.agent_name}: clusters={clusters!r}: expected one of {', '.join(CLUSTERINGS)}")
        self.clusters = clusters
        self.temperature = _float(temperature, "temperature", self.agent_name)
        if self.temperature is None or not self.temperature > 0 or not np.isfinite(self.temperature):
            raise AgentError(f"agent {self.agent_name}: temperature={temperature!r}: expected a positive number")
        if pick not in PICKS:
            raise AgentError(f"agent {self.agent_name}: pick={pick!r}: expected one of {', '.join(PICKS)}")
        self.pick = pick
        self.model = None
        self.unc = None
        self.last_extras: dict[str, float] = {}

    def name(self) -> str:
        return self.agent_name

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
        self.features_cfg = dataclass_from_json(FeatureConfig, cfg["features"], f"{folder / 'config.json'}: features")
        self.model_cfg = HydraConfig.from_json(cfg["model_config"], f"{folder / 'config.json'}: model_config")
        model = HydraModel(self.model_cfg)
        model.load_state_dict(load_state_dict(folder / "model.pt"))
        self.model = model.to(self.device).eval()
        self._vocab_t = torch.from_numpy(np.array(self.vocab.poses)).to(self.device)
        self._navsim = self.vocab.navsim_poses()
        self.vocab_average = _vocab_average(folder, self.targets, self.vocab.size, self.agent_name)
        if self.vocab_average is not None:
            from centaur.ttt import MEASURES, UncertaintyModel
            from centaur.uncertainty import sample_candidates

            if self.measure not in MEASURES:
                raise AgentError(f"agent {self.agent_name}: measure={self.measure!r}: expected one of {', '.join(MEASURES)}")
            # M candidates (at most the trajectories with a positive average PDMS, for small vocabularies)
            m = min(self.n_candidates, int((self.vocab_average[:, -1] > 0).sum()))
            self.candidates_idx = sample_candidates(self.vocab_average[:, -1], m, self.candidate_seed)
            self.unc = UncertaintyModel(self.model, self._vocab_t, self.candidates_idx, self.model_cfg.weights,
                                        self.measure, self.tau, self.clusters, self.temperature)
        if self.pick == "cluster_vote" and self.unc is None:
            raise AgentError(f"agent {self.agent_name}: pick=cluster_vote needs the candidates: {folder} holds no "
                             "vocab_average.npy; pass --agent-arg targets=DIR")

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
        from centaur.hydra import aggregate

        t0 = time.perf_counter()
        f = self.features(agent_input)
        logits = self.predict_logits({k: v[None] for k, v in f.items()})
        top1 = int(aggregate(logits, self.model_cfg.weights).argmax(dim=-1)[0])
        best = int(self.unc.cluster_vote(logits)[0]) if self.pick == "cluster_vote" else top1
        latency_ms = 1000.0 * (time.perf_counter() - t0)  # features + forward + choice
        self.last_extras = {**self.uncertainties(logits), "choice": float(best), "latency_ms": latency_ms}
        if self.pick == "cluster_vote":
            self.last_extras["top1_choice"] = float(top1)
        return self.trajectory(best)

    @torch.no_grad()
    def uncertainties(self, logits: torch.Tensor) -> dict[str, float]:
        """The base planner's uncertainty for failure identification, from one token's logits
        ``(1, K, 6)``: ``uncertainty`` (the agent's ``measure``) and ``uncertainty_<m>`` for every
        measure (all four come from the same forward pass, so one run serves every row of the
        paper's Table 3). Empty without the vocabulary average (no candidates)."""
        if self.unc is None:
            return {}
        from centaur.ttt import MEASURES

        out = {f"uncertainty_{m}": float(self.unc.of_vocabulary(logits, m)[0]) for m in MEASURES}
        out["uncertainty"] = out[f"uncertainty_{self.unc.measure}"]
        return out

    def trajectory(self, index: int) -> Trajectory:
        """Vocabulary trajectory ``index`` as NAVSIM's 8 poses at 0.5 s."""
        return Trajectory(self._navsim[index].astype(np.float32), TrajectorySampling(num_poses=8, interval_s=0.5))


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
        model_cfg = cfg["model_config"]
        hidden = model_cfg.get("hidden", 512) if isinstance(model_cfg, dict) else None
        if not isinstance(hidden, int) or isinstance(hidden, bool) or set(model_cfg) - {"hidden"}:
            raise AgentError(f"agent ego_status_mlp: {folder / 'config.json'}: model_config {str(model_cfg)[:80]}: "
                             "expected {\"hidden\": an integer}")
        model = EgoStatusMLP(hidden=hidden)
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


class CentaurAgent(HydraAgent):
    """Centaur: the Hydra-style planner with one test-time-training step per token on its score
    decoder, minimising Cluster Entropy over the agent input's frames (:mod:`centaur.ttt`).

    Agent options (``--agent-arg``): ``checkpoint``; ``measure`` (cluster | semantic | full | kl);
    ``frames`` (F, 1-4); ``lr`` (eta, 1e-4); ``strict``; ``selective`` (an uncertainty threshold:
    TTT only above it); ``svd``; ``asynchronous``; ``candidates`` (M, 100) and ``candidate_seed``;
    ``targets`` (a targets folder, if the checkpoint holds no ``vocab_average.npy``);
    ``record_base`` (true: also plan under theta to record ``ttt_changed_choice``, one more forward
    pass per token outside the latency; false when the base run's ``agent_choice`` is at hand);
    ``temperature`` (of the candidates' probabilities); ``step`` (sgd, the paper's | adam).
    Records the chosen vocabulary index as ``choice``.
    """

    agent_name = "centaur"
    default_measure = "cluster"

    def __init__(self, checkpoint: str | None = None, device: str = "cpu", threads: str | int | None = None,
                 measure: str | None = None, frames: str | int = 4, lr: str | float = 1e-4,
                 strict: str | bool = False, selective: str | float | None = None, svd: str | bool = False,
                 asynchronous: str | bool = False, candidates: str | int = 100, candidate_seed: str | int = 0,
                 targets: str | None = None, tau: str | float = 0.06, record_base: str | bool = True,
                 clusters: str = "directional", temperature: str | float = 1.0, step: str = "sgd") -> None:
        super().__init__(checkpoint, device, threads, measure or self.default_measure, candidates, candidate_seed,
                         targets, tau, clusters, temperature)
        from centaur.ttt import TTTConfig

        try:
            self.ttt_config = TTTConfig(
                measure=self.measure, frames=_int(frames, "frames", self.agent_name),
                lr=_float(lr, "lr", self.agent_name), strict=_bool(strict, "strict", self.agent_name),
                selective_threshold=_float(selective, "selective", self.agent_name),
                svd=_bool(svd, "svd", self.agent_name), asynchronous=_bool(asynchronous, "asynchronous", self.agent_name),
                tau=self.tau, clusters=self.clusters, record_base=_bool(record_base, "record_base", self.agent_name),
                temperature=self.temperature, step=step)
        except ValueError as exc:
            raise AgentError(f"agent {self.agent_name}: {exc}") from None
        self.planner = None

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig(cam_f0=True, lidar_pc=True)  # every history frame: TTT learns from them

    def initialize(self) -> None:
        super().initialize()
        from centaur.ttt import TTTPlanner

        if self.unc is None:
            raise AgentError(f"agent {self.agent_name}: needs each vocabulary trajectory's average train PDMS: "
                             f"{self.checkpoint} holds no vocab_average.npy; pass --agent-arg targets=DIR (the "
                             "`navsafe centaur targets` folder it was trained on)")
        self.planner = TTTPlanner(self.model, self._vocab_t, self.candidates_idx, self.model_cfg.weights,
                                  self.ttt_config)

    def frames(self, agent_input: AgentInput) -> dict[str, torch.Tensor]:
        """Features of every frame of the input, oldest first, as ``(F0, ...)`` tensors. Sets
        ``history_features_ms``: the time spent on the frames before the current one (a deployed
        planner computed those at their own time steps, so its latency is without it)."""
        from centaur.features import frame_features

        n = len(agent_input.ego_statuses)
        t0 = time.perf_counter()
        per = [frame_features(agent_input, i, self.features_cfg) for i in range(n - 1)]
        self.history_features_ms = 1000.0 * (time.perf_counter() - t0)
        per.append(frame_features(agent_input, n - 1, self.features_cfg))
        return {k: torch.as_tensor(np.stack([f[k] for f in per])).to(self.device) for k in ("image", "bev", "ego")}

    def compute_trajectory(self, agent_input: AgentInput, scene=None) -> Trajectory:
        if self.planner is None:
            raise AgentError(f"agent {self.agent_name}: initialize() was not called")
        t0 = time.perf_counter()
        result = self.planner.plan(self.frames(agent_input))
        total_ms = 1000.0 * (time.perf_counter() - t0)
        # latency: the current frame's features, TTT and the plan; not the history frames' sensor
        # decoding (done at their own time steps when deployed) nor the record-only diagnostics
        self.last_extras = {**result.extras, "choice": float(result.choice),
                            "history_features_ms": self.history_features_ms,
                            "latency_ms": total_ms - self.history_features_ms
                            - result.extras.get("ttt_diagnostic_ms", 0.0)}
        return self.trajectory(result.choice)


class HydraSEAgent(CentaurAgent):
    """Hydra-SE: TTT with Semantic Entropy (the paper's strongest baseline)."""

    agent_name = "hydra_se"
    default_measure = "semantic"


class HydraTTTKLAgent(CentaurAgent):
    """TTT with the summed pairwise KL divergence of the subscores."""

    agent_name = "hydra_ttt_kl"
    default_measure = "kl"


class HydraTTTFullAgent(CentaurAgent):
    """TTT with the full 100-way candidate entropy."""

    agent_name = "hydra_ttt_full"
    default_measure = "full"


class HydraFallbackAgent(HydraAgent):
    """The fallback layer: when the base planner's uncertainty exceeds ``threshold``, its choice is
    replaced by the nearest (L2 over the poses) of the ``fallbacks`` (20) vocabulary trajectories
    with the highest average train PDMS. ``threshold`` defaults to 0.5 ln 5 for the entropies; KL
    has no meaningful default and needs one.

    ``replay=RUN``: a finished ``hydra`` run (``navsafe eval`` folder) of the same checkpoint and
    candidates; each token's choice and uncertainty are read from its results (``agent_choice``,
    ``agent_uncertainty_<measure>``) instead of running the model again. The trajectories are
    those of running it (the forward pass is deterministic and the run recorded what this agent
    computes), the cost is the scoring's; no latency is recorded (the replay measures none)."""

    agent_name = "hydra_fallback"

    def __init__(self, checkpoint: str | None = None, device: str = "cpu", threads: str | int | None = None,
                 measure: str = "cluster", threshold: str | float | None = None, fallbacks: str | int = 20,
                 candidates: str | int = 100, candidate_seed: str | int = 0, targets: str | None = None,
                 tau: str | float = 0.06, replay: str | None = None, clusters: str = "directional",
                 temperature: str | float = 1.0) -> None:
        super().__init__(checkpoint, device, threads, measure, candidates, candidate_seed, targets, tau, clusters,
                         temperature)
        self.replay = replay or None
        self._replayed: dict[str, tuple[int, float]] | None = None
        if self.replay:
            self.requires_scene = True  # for its token only
        from centaur.uncertainty import HALF_LN5

        self.threshold = _float(threshold, "threshold", self.agent_name)
        if self.threshold is None:
            if measure == "kl":
                raise AgentError(f"agent {self.agent_name}: measure=kl needs --agent-arg threshold=T (its scale "
                                 "is not that of an entropy)")
            self.threshold = HALF_LN5
        self.n_fallbacks = _int(fallbacks, "fallbacks", self.agent_name)

    def get_sensor_config(self) -> SensorConfig:
        return SensorConfig.none() if self.replay else super().get_sensor_config()

    def initialize(self) -> None:
        super().initialize()
        if self.unc is None:
            raise AgentError(f"agent {self.agent_name}: needs each vocabulary trajectory's average train PDMS: "
                             f"{self.checkpoint} holds no vocab_average.npy; pass --agent-arg targets=DIR")
        self.fallback_idx = np.argsort(-self.vocab_average[:, -1], kind="stable")[: self.n_fallbacks]
        if self.replay:
            self._replayed = self._read_replay(Path(self.replay))

    def _read_replay(self, run: Path) -> dict[str, tuple[int, float]]:
        """token -> (the base choice, this agent's measure) from a finished ``hydra`` run."""
        import pandas as pd

        where = f"agent {self.agent_name}: replay={run}"
        try:
            manifest = read_json(run / "manifest.json", "run manifest")
            results = pd.read_parquet(run / "results.parquet")
        except (OSError, ValueError) as exc:
            raise AgentError(f"{where}: not a finished eval run ({exc})") from None
        config = manifest.get("config")
        kw = config.get("agent_kwargs", {}) if isinstance(config, dict) else {}
        if not isinstance(kw, dict):
            raise AgentError(f"{where}: its manifest.json's config.agent_kwargs is {type(kw).__name__}, not an object")
        if manifest.get("agent") != "hydra":
            raise AgentError(f"{where}: a run of agent {manifest.get('agent')!r}, not of 'hydra'")
        theirs = (str(Path(kw.get("checkpoint", "")).resolve()), _int(kw.get("candidates", 100), "candidates", "hydra"),
                  _int(kw.get("candidate_seed", 0), "candidate_seed", "hydra"), _float(kw.get("tau", 0.06), "tau", "hydra"),
                  kw.get("targets"), kw.get("clusters", "directional"),
                  _float(kw.get("temperature", 1.0), "temperature", "hydra"), kw.get("pick", "top1"))
        ours = (str(Path(self.checkpoint).resolve()), self.n_candidates, self.candidate_seed, self.tau, self.targets,
                self.clusters, self.temperature, "top1")
        for name, a, b in zip(("checkpoint", "candidates", "candidate_seed", "tau", "targets", "clusters",
                               "temperature", "pick"), theirs, ours):
            if a != b:
                raise AgentError(f"{where}: that run's {name} is {a!r}, this agent's {b!r}")
        col = f"agent_uncertainty_{self.measure}"
        for c in ("agent_choice", col):
            if c not in results:
                raise AgentError(f"{where}: its results have no column {c} (a run of an older navsafe: run it again)")
        ok = results[results["valid"] & results["agent_choice"].notna()]
        return {t: (int(c), float(h)) for t, c, h in zip(ok["token"], ok["agent_choice"], ok[col])}

    def nearest_fallback(self, index: int) -> int:
        """The fallback trajectory nearest (L2 over all poses' x, y) to vocabulary trajectory ``index``."""
        poses = np.asarray(self.vocab.poses, dtype=np.float64)[..., :2]
        d = np.linalg.norm((poses[self.fallback_idx] - poses[index]).reshape(len(self.fallback_idx), -1), axis=1)
        return int(self.fallback_idx[int(np.argmin(d))])

    def compute_trajectory(self, agent_input: AgentInput, scene=None) -> Trajectory:
        from centaur.hydra import aggregate

        if self.model is None:
            raise AgentError(f"agent {self.agent_name}: initialize() was not called")
        if self._replayed is not None:
            if scene is None:
                raise AgentError(f"agent {self.agent_name}: replay needs the scene (for its token)")
            if scene.token not in self._replayed:
                raise AgentError(f"agent {self.agent_name}: token {scene.token} has no valid row in replay={self.replay}")
            best, h = self._replayed[scene.token]
            fell_back = h > self.threshold
            choice = self.nearest_fallback(best) if fell_back else best
            self.last_extras = {"uncertainty": h, "fallback": float(fell_back), "base_choice": float(best),
                                "choice": float(choice)}
            return self.trajectory(choice)
        t0 = time.perf_counter()
        f = self.features(agent_input)
        logits = self.predict_logits({k: v[None] for k, v in f.items()})
        best = int(aggregate(logits, self.model_cfg.weights).argmax(dim=-1)[0])
        with torch.no_grad():
            h = float(self.unc.of_vocabulary(logits)[0])
        fell_back = h > self.threshold
        choice = self.nearest_fallback(best) if fell_back else best
        self.last_extras = {"uncertainty": h, "fallback": float(fell_back), "base_choice": float(best),
                            "choice": float(choice), "latency_ms": 1000.0 * (time.perf_counter() - t0)}
        return self.trajectory(choice)
