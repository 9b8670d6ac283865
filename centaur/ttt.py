"""Test-time training of the score decoder (seed paper Sec. 3.2, supp. Table 7).

For one token, with the F frames of its agent input (NAVSIM gives 4: three history frames and the
current one, last), each frame's features in its own ego frame:

1. the uncertainty ``H_f`` of every frame (a measure of :mod:`centaur.uncertainty` on the M
   candidates' scores), with the perception frozen (its output does not depend on the step);
2. the gradient of ``H_f`` with respect to the score decoder's parameters only, averaged over the
   frames (or combined by SVD, ``svd``);
3. one step ``theta_i = theta - eta * grad`` (eta = 1e-4, the paper's; ``step="adam"``: Adam's first
   step, ``eta * grad / (|grad| + eps)``), then the current frame is
   planned with ``theta_i`` over the whole vocabulary;
4. ``theta`` is restored, so no token's result depends on the tokens before it.

Options: ``frames`` (F, the last F frames of the input); ``strict`` (gradients only from frames
before the current one: at most 3 of NAVSIM's 4, as the deployment paragraph describes, the
current frame's sensors are only used to plan); ``selective_threshold`` (TTT only when the current
frame's uncertainty under ``theta`` exceeds it, supp. Table 7's last row); ``svd`` (TTT*: the
history gradients combined by their first singular direction instead of their mean);
``asynchronous`` (with ``strict``: the history gradients are computed in a background thread while
the perception of the current frame runs); ``temperature`` (the candidates' probabilities are
``softmax(aggregate / temperature)``, 1 as before).
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch

from navsafe.errors import NavsafeError

MEASURES = ("cluster", "semantic", "full", "kl")
#: the update of one TTT step: ``sgd`` the paper's ``theta - eta g``; ``adam`` the first step of
#: Adam from zero moments (bias-corrected), ``theta - eta g / (|g| + eps)``: every parameter moves
#: by about eta whatever its gradient's scale
STEPS = ("sgd", "adam")
ADAM_EPS = 1e-8


@dataclass(frozen=True)
class TTTConfig:
    """Options of one TTT planner (see the module)."""

    measure: str = "cluster"
    frames: int = 4
    lr: float = 1e-4
    strict: bool = False
    selective_threshold: float | None = None
    svd: bool = False
    asynchronous: bool = False
    tau: float = 0.06
    #: how candidates are clustered (``centaur.uncertainty.CLUSTERINGS``: directional, literal)
    clusters: str = "directional"
    #: also plan under theta, to record whether the step changed the choice (``base_choice``,
    #: ``ttt_changed_choice``): one more forward pass over the whole vocabulary per token, after
    #: the plan and outside its latency. A caller with the base planner's run at hand (e.g.
    #: ``reproduce``) compares the chosen indices instead and turns it off.
    record_base: bool = True
    #: the score temperature: candidate probabilities are ``softmax(aggregate / temperature)``
    temperature: float = 1.0
    #: the update rule (:data:`STEPS`)
    step: str = "sgd"

    def __post_init__(self) -> None:
        if not self.temperature > 0 or not np.isfinite(self.temperature):
            raise NavsafeError(f"temperature: must be a positive number, got {self.temperature}")
        if self.step not in STEPS:
            raise NavsafeError(f"step={self.step!r}: expected one of {', '.join(STEPS)}")
        if self.measure not in MEASURES:
            raise NavsafeError(f"uncertainty measure {self.measure!r}: expected one of {', '.join(MEASURES)}")
        if not 1 <= self.frames <= 4:
            raise NavsafeError(f"frames: expected 1..4 (NAVSIM gives 4 frames), got {self.frames}")
        if self.lr < 0:
            raise NavsafeError(f"lr: must be >= 0, got {self.lr}")
        from centaur.uncertainty import CLUSTERINGS

        if self.clusters not in CLUSTERINGS:
            raise NavsafeError(f"clusters={self.clusters!r}: expected one of {', '.join(CLUSTERINGS)}")
        if self.asynchronous and not self.strict:
            raise NavsafeError("asynchronous TTT needs strict=True (the current frame cannot feed its own step)")


@dataclass
class TTTResult:
    """One token's plan: the chosen vocabulary index and what TTT did."""

    choice: int
    base_choice: int | None  # the choice under theta; None when not recorded (``record_base=False``)
    uncertainty: float  # the current frame's, under theta (before the step)
    uncertainty_after: float  # the current frame's, under theta_i (nan when no step was taken)
    stepped: bool
    extras: dict[str, float] = field(default_factory=dict)


class UncertaintyModel:
    """A Hydra model, its vocabulary and candidates: the uncertainty of a batch of frames."""

    def __init__(self, model: Any, vocab: torch.Tensor, candidates_idx: np.ndarray, weights: dict,
                 measure: str = "cluster", tau: float = 0.06, clusters: str = "directional",
                 temperature: float = 1.0) -> None:
        from centaur.uncertainty import nearest_anchor, select_anchors

        self.model = model
        self.vocab = vocab
        self.cand_idx = torch.as_tensor(np.asarray(candidates_idx), dtype=torch.long)
        self.candidates = vocab[self.cand_idx].to(torch.float64)
        self.clusters = clusters
        self.anchors = select_anchors(self.candidates, clusters)
        self.cand_clusters = nearest_anchor(self.candidates, self.anchors, clusters)
        self._vocab_clusters: torch.Tensor | None = None
        self.temperature = float(temperature)
        self.weights = weights
        self.measure = measure
        self.tau = tau

    def scene(self, batch: dict[str, torch.Tensor]) -> torch.Tensor:
        with torch.no_grad():
            return self.model.perception(batch["image"], batch["bev"], batch["ego"])

    def of_logits(self, cand_logits: torch.Tensor, full_logits: torch.Tensor | None = None,
                  measure: str | None = None) -> torch.Tensor:
        """``(B,)`` the measure (default this model's) from the candidates' logits ``(B, M, 6)``
        (KL needs all K: ``full_logits``)."""
        from centaur.hydra import aggregate
        from centaur.uncertainty import cluster_entropy, full_entropy, kl_divergence, semantic_entropy

        measure = measure or self.measure
        if measure == "kl":
            return kl_divergence(torch.sigmoid((full_logits if full_logits is not None else cand_logits)[..., 1:]))
        scores = self.candidate_probabilities(aggregate(cand_logits, self.weights))
        if measure == "cluster":
            return cluster_entropy(scores, self.candidates, self.anchors, self.clusters)
        if measure == "full":
            return full_entropy(scores)
        return semantic_entropy(scores, torch.sigmoid(cand_logits[..., 1:]).to(torch.float64), self.candidates,
                                self.anchors, tau=self.tau, clusters=self.clusters)

    def candidate_probabilities(self, cand_aggregate: torch.Tensor) -> torch.Tensor:
        """``(B, M)`` float64: ``softmax(aggregate / temperature)`` over the candidates."""
        return torch.softmax(cand_aggregate.to(torch.float64) / self.temperature, dim=1)

    def vocab_clusters(self) -> torch.Tensor:
        """``(K,)`` the cluster of every vocabulary trajectory (against the candidates' anchors)."""
        if self._vocab_clusters is None:
            from centaur.uncertainty import nearest_anchor

            vocab = self.vocab.detach().to(torch.float64).cpu()
            cand = self.candidates.cpu()
            # the anchors as rows of a vocabulary-sized array: nearest_anchor indexes its first argument
            both = torch.cat([vocab, cand[self.anchors]])
            anchors = torch.arange(len(vocab), len(both))
            self._vocab_clusters = nearest_anchor(both, anchors, self.clusters)[:len(vocab)]
        return self._vocab_clusters

    def cluster_vote(self, full_logits: torch.Tensor) -> torch.Tensor:
        """``(B,)`` the best vocabulary trajectory in the cluster with most candidate mass
        (:func:`centaur.uncertainty.cluster_vote`), from logits over the vocabulary ``(B, K, 6)``."""
        from centaur.hydra import aggregate
        from centaur.uncertainty import cluster_vote

        agg = aggregate(full_logits, self.weights)
        probs = self.candidate_probabilities(agg[:, self.cand_idx])
        return cluster_vote(agg, self.vocab_clusters(), probs, self.cand_clusters)

    def of_vocabulary(self, full_logits: torch.Tensor, measure: str | None = None) -> torch.Tensor:
        """``(B,)`` the measure from logits over the whole vocabulary ``(B, K, 6)`` (the candidates'
        rows of such a pass equal a candidates-only pass: a query does not see the others)."""
        return self.of_logits(full_logits[:, self.cand_idx], full_logits, measure)

    def __call__(self, scene: torch.Tensor, ego: torch.Tensor) -> torch.Tensor:
        """``(B,)`` uncertainty of frames with scene tokens ``(B, S, d)`` and ego status ``(B, 8)``;
        differentiable in the decoder's parameters."""
        if self.measure == "kl":
            full = self.model.decoder(scene, self.vocab, ego)
            return self.of_vocabulary(full)
        return self.of_logits(self.model.decoder(scene, self.vocab[self.cand_idx], ego))


def _decoder_params(model: Any) -> list[torch.nn.Parameter]:
    return [p for p in model.decoder.parameters() if p.requires_grad]


def _frame_gradients(unc: UncertaintyModel, scene: torch.Tensor, ego: torch.Tensor, per_frame: bool) -> list[list[torch.Tensor]]:
    """Gradients of the frames' uncertainty w.r.t. the decoder: one list (the mean over the frames),
    or one list per frame (``per_frame``, for SVD)."""
    params = _decoder_params(unc.model)
    h = unc(scene, ego)
    if not per_frame:
        return [list(torch.autograd.grad(h.mean(), params, allow_unused=True))]
    return [list(torch.autograd.grad(h[f], params, retain_graph=f < len(h) - 1, allow_unused=True))
            for f in range(len(h))]


def combine_svd(grads: list[list[torch.Tensor]]) -> list[torch.Tensor]:
    """TTT*: the F flattened gradients' first right-singular direction ``v``, oriented along their
    mean ``g`` and scaled to the mean's projection on it: ``(g . v) v``."""
    flat = torch.stack([torch.cat([(x if x is not None else torch.zeros(0)).reshape(-1) for x in g]) for g in grads])
    mean = flat.mean(dim=0)
    if len(flat) == 1:
        combined = mean
    else:
        _, _, vh = torch.linalg.svd(flat.to(torch.float64), full_matrices=False)
        v = vh[0].to(flat.dtype)
        combined = (mean @ v) * v
    out, start = [], 0
    for x in grads[0]:
        n = 0 if x is None else x.numel()
        out.append(None if x is None else combined[start:start + n].reshape(x.shape))
        start += n
    return out


class TTTPlanner:
    """Plans a token with one TTT step on the score decoder (see the module)."""

    def __init__(self, model: Any, vocab: torch.Tensor, candidates_idx: np.ndarray, weights: dict,
                 config: TTTConfig = TTTConfig()) -> None:
        self.model = model
        self.config = config
        self.vocab = vocab
        self.weights = weights
        self.unc = UncertaintyModel(model, vocab, candidates_idx, weights, config.measure, config.tau, config.clusters,
                                    config.temperature)
        for p in model.perception.parameters():
            p.requires_grad_(False)

    def _argmax(self, logits: torch.Tensor) -> int:
        """The best-aggregated vocabulary index of one frame's logits ``(1, K, 6)``."""
        from centaur.hydra import aggregate

        return int(aggregate(logits, self.weights).argmax(dim=-1)[0])

    def _choose(self, scene: torch.Tensor, ego: torch.Tensor) -> int:
        with torch.no_grad():
            return self._argmax(self.model.decoder(scene, self.vocab, ego))

    def plan(self, frames: dict[str, torch.Tensor], keep_step: bool = False) -> TTTResult:
        """``frames``: features of the agent input's frames, oldest first, current last
        (``image`` ``(F0, 3, H, W)``, ``bev``, ``ego`` ``(F0, 8)``). ``keep_step`` leaves
        ``theta_i`` in the model instead of restoring ``theta`` (for inspection and tests)."""
        cfg = self.config
        n = frames["ego"].shape[0]
        cur = {k: v[n - 1:n] for k, v in frames.items()}
        if cfg.strict:
            hist = slice(max(0, n - 1 - cfg.frames), n - 1)
        else:
            hist = slice(max(0, n - cfg.frames), n)
        hist_batch = {k: v[hist] for k, v in frames.items()}
        grads: list[list[torch.Tensor]] | None = None
        error: list[BaseException] = []
        timing = {"history_ms": 0.0, "wait_ms": 0.0}

        def history_gradients() -> None:
            nonlocal grads
            t0 = time.perf_counter()
            try:
                if hist_batch["ego"].shape[0]:
                    scene_h = self.unc.scene(hist_batch)
                    grads = _frame_gradients(self.unc, scene_h, hist_batch["ego"], per_frame=cfg.svd)
            except BaseException as exc:  # noqa: BLE001 - re-raised in the caller's thread
                error.append(exc)
            timing["history_ms"] = 1000.0 * (time.perf_counter() - t0)

        def wait_for_history() -> None:
            t0 = time.perf_counter()
            if worker is None:
                history_gradients()
            else:
                worker.join()
            timing["wait_ms"] = 1000.0 * (time.perf_counter() - t0)

        worker = None
        if cfg.asynchronous:
            worker = threading.Thread(target=history_gradients, daemon=True)
            worker.start()
        scene_c = self.unc.scene(cur)
        base: int | None = None
        with torch.no_grad():
            if cfg.measure == "kl":  # KL needs the whole vocabulary: that forward gives the base choice too
                full = self.model.decoder(scene_c, self.vocab, cur["ego"])
                h_before = float(self.unc.of_vocabulary(full)[0])
                base = self._argmax(full)
            else:  # the recorded uncertainty (and selective's test): the candidates only
                h_before = float(self.unc(scene_c, cur["ego"])[0])
        if cfg.selective_threshold is not None and h_before <= cfg.selective_threshold:
            if worker is not None:
                worker.join()
            base = self._choose(scene_c, cur["ego"]) if base is None else base
            return TTTResult(base, base, h_before, float("nan"), False,
                             self._extras(h_before, float("nan"), False, timing=timing))
        wait_for_history()
        if error:
            raise error[0]
        if grads is None or cfg.lr == 0.0:
            base = self._choose(scene_c, cur["ego"]) if base is None else base
            return TTTResult(base, base, h_before, float("nan"), False,
                             self._extras(h_before, float("nan"), False, timing=timing))
        step = combine_svd(grads) if cfg.svd else grads[0]
        if cfg.step == "adam":  # Adam's first step: m = g, v = g^2 (bias-corrected), update g / (sqrt(v) + eps)
            step = [None if g is None else g / (g.abs() + ADAM_EPS) for g in step]
        # with keep_step theta is not restored, so the choice under theta is taken first
        if keep_step and base is None and cfg.record_base:
            base = self._choose(scene_c, cur["ego"])
        params = _decoder_params(self.model)
        saved = [p.detach().clone() for p in params]
        try:
            with torch.no_grad():
                for p, g in zip(params, step):
                    if g is not None:
                        p.sub_(cfg.lr * g)
                full = self.model.decoder(scene_c, self.vocab, cur["ego"])
                choice = self._argmax(full)  # the plan: complete here
                t_diag = time.perf_counter()
                # the uncertainty under theta_i from the same forward: a query's logits do not depend
                # on the other queries (cross-attention only), so the candidates' rows are those of a
                # candidates-only pass (on CPU bit for bit: checked on the mini world's model)
                h_after = float(self.unc.of_vocabulary(full)[0])
        finally:
            if not keep_step:
                with torch.no_grad():
                    for p, s in zip(params, saved):
                        p.copy_(s)
        if base is None and cfg.record_base:
            base = self._choose(scene_c, cur["ego"])  # recorded only: did TTT change the choice?
        timing["diagnostic_ms"] = 1000.0 * (time.perf_counter() - t_diag)
        changed = float("nan") if base is None else float(base != choice)
        return TTTResult(choice, base, h_before, h_after, True, self._extras(h_before, h_after, True, changed, timing))

    @staticmethod
    def _extras(h: float, h_after: float, stepped: bool, changed: float = 0.0,
                timing: dict[str, float] | None = None) -> dict[str, float]:
        """Per-token record. ``ttt_history_ms``: computing the history frames' gradients (in the
        background thread when asynchronous); ``ttt_wait_ms``: how long planning the current frame
        waited for them (synchronous: all of it). With ``strict`` those gradients need only past
        frames, so a deployed planner computes them between frames: its latency is the token's
        minus ``ttt_wait_ms`` (the amortised latency). ``ttt_diagnostic_ms``: the work done only for
        the record after the plan was made (the choice under theta, the uncertainty under theta_i)."""
        timing = timing or {}
        return {"uncertainty": h, "uncertainty_after_ttt": h_after, "ttt_step": float(stepped),
                "ttt_changed_choice": changed, "ttt_history_ms": timing.get("history_ms", 0.0),
                "ttt_wait_ms": timing.get("wait_ms", 0.0), "ttt_diagnostic_ms": timing.get("diagnostic_ms", 0.0)}
