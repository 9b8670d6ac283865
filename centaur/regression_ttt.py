"""Uncertainty and test-time training of a trajectory-regression planner (seed paper supp. B.3,
Tables 5, 6): TransFuser-SE.

Semantic Entropy for regression. The planner outputs a NIG per scalar of its 8 poses
(``centaur.transfuser``). For M candidate trajectories (drawn from the vocabulary weighted by their
average train PDMS, as for the scoring planner, at NAVSIM's 8 poses) and the 5 DriveLM anchors
among them:

1. draw N ``(sigma^2, mu)`` from the NIG (``centaur.evidential.sample_nig``, a fixed seed per call,
   so a token's value does not depend on what ran before);
2. per candidate two score features: ``L_gamma``, the L2 distance (over the 8 poses' x, y, metres)
   to the planned trajectory ``gamma``, and ``L_mu``, the L2 distance to the closest of the N
   sampled mean trajectories ``mu``; each feature divided by its largest value over the M
   candidates of the token, so both lie in [0, 1] and the threshold ``tau`` (the paper's 0.02)
   does not depend on the scene's scale (the paper does not say how its features are scaled; this
   is our choice);
3. clusters as for the scoring planner (``centaur.uncertainty.semantic_entropy``): a candidate
   joins the anchor whose features are nearest if closer than ``tau``, else its nearest anchor in
   trajectory space;
4. the candidates' weights are the planner's own belief in them: ``softmax_M`` of each candidate's
   Student-t log-likelihood under the NIG (mean over its 24 scalars, in normalised units). The
   entropy of the 5 cluster shares is ``H``; it is differentiable in the decoder's parameters
   through the weights (the cluster assignment is discrete).

``measure="evidential"``: ``H`` is the evidential uncertainty instead (the mean ``1 / (1 + upsilon)``,
``centaur.evidential.evidential_uncertainty``), the paper's "TTT, Evidential" row.

TTT (:class:`RegressionTTTPlanner`) is Centaur's step on the trajectory decoder: the gradient of the
history frames' mean ``H`` (or TTT*: their SVD direction), one step of ``eta`` (1e-4), the current
frame planned with the stepped weights, the weights restored.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from centaur.ttt import combine_svd
from navsafe.errors import NavsafeError

REGRESSION_MEASURES = ("semantic", "evidential")
#: the paper's Semantic-Entropy threshold for TransFuser-SE (supp. C)
TAU_REGRESSION = 0.02


class RegressionUncertainty:
    """A TransFuser model and its candidates ``(M, 8, 3)`` (ego frame, m / rad): ``H`` of frames."""

    def __init__(self, model: Any, candidates: torch.Tensor, measure: str = "semantic", tau: float = TAU_REGRESSION,
                 samples: int = 16, seed: int = 0, clusters: str = "directional") -> None:
        from centaur.uncertainty import select_anchors

        if measure not in REGRESSION_MEASURES:
            raise NavsafeError(f"uncertainty measure {measure!r}: expected one of {', '.join(REGRESSION_MEASURES)}")
        if samples < 1:
            raise NavsafeError(f"samples: must be >= 1, got {samples}")
        self.model = model
        self.candidates = torch.as_tensor(candidates, dtype=torch.float32)
        if self.candidates.dim() != 3 or self.candidates.shape[1:] != (8, 3):
            raise NavsafeError(f"candidates: expected (M, 8, 3), got {tuple(self.candidates.shape)}")
        self.clusters = clusters
        self.anchors = select_anchors(self.candidates, clusters)
        self.measure = measure
        self.tau = tau
        self.samples = samples
        self.seed = seed

    def scene(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        with torch.no_grad():
            return self.model.perception(batch["image"], batch["bev"], batch["ego"])

    def features(self, raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(B, M)`` candidate weights and ``(B, M, 2)`` score features (L_gamma, L_mu), see the module."""
        from centaur.evidential import sample_nig, student_t_log_likelihood

        gamma, upsilon, alpha, beta = self.model.nig(raw)  # (B, 8, 3) normalised
        cand = self.candidates.to(raw.device)
        cand_n = self.model.normalise(cand)[None]  # (1, M, 8, 3)
        ll = student_t_log_likelihood(cand_n, gamma[:, None], upsilon[:, None], alpha[:, None], beta[:, None])
        weights = torch.softmax(ll.mean(dim=(2, 3)).to(torch.float64), dim=1)
        gen = torch.Generator(device="cpu").manual_seed(self.seed)
        _, mu = sample_nig(gamma.cpu(), upsilon.cpu(), alpha.cpu(), beta.cpu(), self.samples, gen)  # (N, B, 8, 3)
        with torch.no_grad():
            plan_xy = self.model.denormalise(gamma.detach())[..., :2]  # (B, 8, 2)
            mu_xy = self.model.denormalise(mu.to(raw.device))[..., :2]  # (N, B, 8, 2)
            cxy = cand[..., :2]
            l_gamma = torch.linalg.vector_norm(cxy[None] - plan_xy[:, None], dim=(-2, -1))  # (B, M)
            l_mu = torch.linalg.vector_norm(cxy[None, None] - mu_xy[:, :, None], dim=(-2, -1)).min(dim=0).values
            feats = torch.stack([l_gamma / l_gamma.max(dim=1, keepdim=True).values.clamp_min(1e-9),
                                 l_mu / l_mu.max(dim=1, keepdim=True).values.clamp_min(1e-9)], dim=-1)
        return weights, feats.to(torch.float64)

    def of_raw(self, raw: torch.Tensor, measure: str | None = None) -> torch.Tensor:
        """``(B,)`` the measure (default this one's) from raw decoder outputs ``(B, 8, 3, 4)``."""
        from centaur.evidential import evidential_uncertainty
        from centaur.uncertainty import semantic_entropy

        measure = measure or self.measure
        if measure == "evidential":
            return evidential_uncertainty(self.model.nig(raw)[1].flatten(1))
        weights, feats = self.features(raw)
        return semantic_entropy(weights, feats, self.candidates.to(torch.float64), self.anchors, tau=self.tau,
                                clusters=self.clusters)

    def __call__(self, scene: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
        """``(B,)`` for scene tokens ``(B, S, d)``; differentiable in the decoder's parameters."""
        return self.of_raw(self.model.decoder(scene, ego))


@dataclass(frozen=True)
class RegressionTTTConfig:
    measure: str = "semantic"
    frames: int = 4
    lr: float = 1e-4
    strict: bool = False
    selective_threshold: float | None = None
    svd: bool = False

    def __post_init__(self) -> None:
        if self.measure not in REGRESSION_MEASURES:
            raise NavsafeError(f"uncertainty measure {self.measure!r}: expected one of {', '.join(REGRESSION_MEASURES)}")
        if not 1 <= self.frames <= 4:
            raise NavsafeError(f"frames: expected 1..4 (NAVSIM gives 4 frames), got {self.frames}")
        if self.lr < 0:
            raise NavsafeError(f"lr: must be >= 0, got {self.lr}")


@dataclass
class RegressionTTTResult:
    """One token's plan ``poses`` ``(8, 3)`` and the base planner's, with what TTT did."""

    poses: np.ndarray
    base_poses: np.ndarray
    uncertainty: float
    uncertainty_after: float
    stepped: bool
    extras: dict[str, float] = field(default_factory=dict)


class RegressionTTTPlanner:
    """Plans a token with one TTT step on the trajectory decoder (see the module)."""

    def __init__(self, model: Any, unc: RegressionUncertainty, config: RegressionTTTConfig = RegressionTTTConfig()) -> None:
        self.model = model
        self.unc = unc
        self.config = config
        for p in model.perception.parameters():
            p.requires_grad_(False)

    def _params(self) -> list[torch.nn.Parameter]:
        return [p for p in self.model.decoder.parameters() if p.requires_grad]

    def _plan(self, scene: torch.Tensor, ego: torch.Tensor) -> np.ndarray:
        with torch.no_grad():
            return self.model.plan(self.model.decoder(scene, ego))[0].cpu().numpy().astype(np.float32)

    def plan(self, frames: dict[str, torch.Tensor]) -> RegressionTTTResult:
        """``frames``: features of the input's frames, oldest first, current last (``(F0, ...)``)."""
        cfg = self.config
        t0 = time.perf_counter()
        n = frames["ego"].shape[0]
        cur = {k: v[n - 1:n] for k, v in frames.items()}
        hist = slice(max(0, n - 1 - cfg.frames), n - 1) if cfg.strict else slice(max(0, n - cfg.frames), n)
        hist_batch = {k: v[hist] for k, v in frames.items()}
        scene_c = self.unc.scene(cur)
        with torch.no_grad():
            h_before = float(self.unc(scene_c, cur["ego"])[0])
        base = self._plan(scene_c, cur["ego"])
        skip = (cfg.lr == 0.0 or hist_batch["ego"].shape[0] == 0
                or (cfg.selective_threshold is not None and h_before <= cfg.selective_threshold))
        if skip:
            return RegressionTTTResult(base, base, h_before, float("nan"), False,
                                       self._extras(h_before, float("nan"), False, 0.0, t0))
        params = self._params()
        scene_h = self.unc.scene(hist_batch)
        h = self.unc(scene_h, hist_batch["ego"])
        if cfg.svd:
            grads = [list(torch.autograd.grad(h[f], params, retain_graph=f < len(h) - 1, allow_unused=True))
                     for f in range(len(h))]
            step = combine_svd(grads)
        else:
            step = list(torch.autograd.grad(h.mean(), params, allow_unused=True))
        saved = [p.detach().clone() for p in params]
        try:
            with torch.no_grad():
                for p, g in zip(params, step):
                    if g is not None:
                        p.sub_(cfg.lr * g)
            poses = self._plan(scene_c, cur["ego"])
            t_diag = time.perf_counter()
            with torch.no_grad():
                h_after = float(self.unc(scene_c, cur["ego"])[0])
            diag_ms = 1000.0 * (time.perf_counter() - t_diag)
        finally:
            with torch.no_grad():
                for p, s in zip(params, saved):
                    p.copy_(s)
        shift = float(np.linalg.norm(poses[:, :2] - base[:, :2], axis=-1).max())
        return RegressionTTTResult(poses, base, h_before, h_after, True,
                                   {**self._extras(h_before, h_after, True, diag_ms, t0), "ttt_shift_m": shift})

    @staticmethod
    def _extras(h: float, h_after: float, stepped: bool, diag_ms: float, t0: float) -> dict[str, float]:
        """Per-token record; ``ttt_diagnostic_ms``: the uncertainty under the stepped weights, computed
        after the plan for the record only."""
        return {"uncertainty": h, "uncertainty_after_ttt": h_after, "ttt_step": float(stepped),
                "ttt_diagnostic_ms": diag_ms, "ttt_total_ms": 1000.0 * (time.perf_counter() - t0)}
