"""Why a scoring planner chose what it chose, for one token: ``navsafe centaur explain``.

The paper's Fig. 4 style: every vocabulary trajectory placed by its lateral end point (ego frame,
metres, left positive) against its score, once as the planner predicts it and once as the PDM
Score gives it (the ground-truth target, computed here on the token's metric cache exactly as
``navsafe centaur targets`` computes it), with the chosen, the best (oracle) and the logged human
trajectory marked; beside it the vocabulary drawn in the ego frame, coloured by predicted score.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navsafe.errors import NavsafeError


class ExplainError(NavsafeError):
    """A token, agent or data root that cannot be explained; the message names which."""


@dataclass(frozen=True)
class Explanation:
    """One token's predicted and true vocabulary scores.

    Attributes:
        token: the token.
        log_name: its log.
        category: its navsafe category (``ordinary`` if none, ``None`` if the data has no labels).
        vocab_poses: ``(K, P, 3)`` the vocabulary, ego frame (x forward, y left, heading), metres / rad.
        predicted: ``(K, 6)`` the planner's imitation softmax and predicted NC, DAC, EP, TTC, C.
        aggregate: ``(K,)`` the aggregated score the planner maximises (larger is better).
        truth: ``(K, 7)`` NC, DAC, DDC, TTC, EP, C, PDMS from the PDM Score (the targets).
        human_poses: ``(8, 3)`` the logged future, ego frame, 0.5 s.
        human_pdms: the human trajectory's PDMS.
        synthetic_label: the data's synthetic label, or ``None`` for real data.
    """

    token: str
    log_name: str
    category: str | None
    vocab_poses: np.ndarray
    predicted: np.ndarray
    aggregate: np.ndarray
    truth: np.ndarray
    human_poses: np.ndarray
    human_pdms: float
    synthetic_label: str | None

    @property
    def chosen(self) -> int:
        return int(np.argmax(self.aggregate))

    @property
    def oracle(self) -> int:
        return int(np.argmax(self.truth[:, 6]))

    @property
    def predicted_pdms(self) -> np.ndarray:
        """``(K,)`` the PDMS the heads imply: NC x DAC x (5 TTC + 2 C + 5 EP) / 12 (no DDC head)."""
        p = self.predicted
        return p[:, 1] * p[:, 2] * (5 * p[:, 4] + 2 * p[:, 5] + 5 * p[:, 3]) / 12.0

    def summary(self) -> dict[str, Any]:
        c, o = self.chosen, self.oracle
        return {"token": self.token, "log_name": self.log_name, "category": self.category,
                "chosen_index": c, "chosen_pdms": float(self.truth[c, 6]),
                "chosen_predicted_pdms": float(self.predicted_pdms[c]),
                "oracle_index": o, "oracle_pdms": float(self.truth[o, 6]), "human_pdms": self.human_pdms,
                "share_of_vocab_pdms_ge_0.8": float((self.truth[:, 6] >= 0.8).mean())}


def explain_token(agent: Any, data_root: str | Path, token: str, split: str = "test", cache_dir: str | Path | None = None,
                  maps_root: str | Path | None = None, scene_filter: str | Path | None = None) -> Explanation:
    """Predicted and true scores of every vocabulary trajectory for ``token``.

    ``agent`` is an initialised scoring agent (``features``, ``predict_scores``, ``predict_logits``
    and ``vocab``, as :class:`centaur.agents.HydraAgent`). A missing metric cache is built.

    Raises:
        ExplainError: the agent scores no vocabulary, the token is not in the split, or the metric
            cache cannot be built.
    """
    import torch

    from centaur.hydra import aggregate
    from centaur.targets import SCORE_COLUMNS
    from navsafe.categories import ORDINARY
    from navsafe.data.loader import SceneLoader
    from navsafe.data.root import DataRoot
    from navsafe.data.scene_filter import read_scene_filter
    from navsafe.pdms.api import score_trajectories
    from navsafe.pdms.cache_store import MetricCacheStore

    for attr in ("features", "predict_scores", "predict_logits", "vocab"):
        if not hasattr(agent, attr):
            raise ExplainError(f"agent {agent.name()} scores no vocabulary (it has no {attr}); explain needs a "
                               "scoring planner such as hydra")
    sf = read_scene_filter(scene_filter) if scene_filter else None
    loader = SceneLoader(data_root, split, sf, maps_root=maps_root, sensor_config=agent.get_sensor_config())
    if token not in set(loader.tokens()):
        raise ExplainError(f"token {token} is not in split '{split}' of {data_root}"
                           + (f" (filter {scene_filter})" if scene_filter else ""))
    root = DataRoot(data_root)
    store = MetricCacheStore(cache_dir or root.metric_cache_dir)
    inputs = store.inputs_of(loader, token)
    if not store.has(token, inputs):
        if loader.maps_root is None:
            raise ExplainError(f"token {token} has no metric cache and no maps root to build one: pass --maps-root")
        report = store.build(loader, [token], workers=1, backend="sequential", force=True)
        if report.failed:
            raise ExplainError(f"token {token}: the metric cache could not be built: {report.failed[token]}")
    ctx = store.load(token, inputs).scoring_context()
    vocab = agent.vocab
    poses = np.asarray(vocab.poses, dtype=np.float64)
    table = score_trajectories(poses, ctx, interval_s=vocab.interval_s)
    truth = table[list(SCORE_COLUMNS)].to_numpy(dtype=np.float64)
    human = loader.human_trajectory(token)
    human_pdms = float(score_trajectories(np.asarray(human.poses, dtype=np.float64)[None], ctx,
                                          interval_s=human.sampling.interval_s).iloc[0]["score"])
    feats = agent.features(loader.agent_input(token))
    batch = {k: v[None] for k, v in feats.items()}
    logits = agent.predict_logits(batch)
    agg = aggregate(logits, getattr(agent, "model_cfg", None) and agent.model_cfg.weights)[0]
    categories = root.token_categories()
    return Explanation(
        token=token, log_name=loader.log_of(token),
        category=None if categories is None else categories.get(token, ORDINARY),
        vocab_poses=poses, predicted=agent.predict_scores(batch)[0],
        aggregate=agg.detach().cpu().numpy().astype(np.float64) if isinstance(agg, torch.Tensor) else np.asarray(agg),
        truth=truth, human_poses=np.asarray(human.poses, dtype=np.float64), human_pdms=human_pdms,
        synthetic_label=root.synthetic_label())


def draw_explanation(e: Explanation, out: str | Path) -> Path:
    """Three panels: predicted PDMS and true PDMS against the lateral end point, and the vocabulary
    in the ego frame coloured by predicted PDMS, with chosen / oracle / human marked."""
    from matplotlib.collections import LineCollection

    from centaur.plots import _figure, save_figure

    lateral = e.vocab_poses[:, -1, 1]
    pred, true = e.predicted_pdms, e.truth[:, 6]
    c, o = e.chosen, e.oracle
    plt, fig = _figure(15.0, 5.2)
    marks = [(c, "chosen", "red", "*"), (o, "oracle (best PDMS)", "gold", "D")]
    human_lat = e.human_poses[-1, 1]
    for i, (values, name) in enumerate(((pred, "predicted PDMS (heads)"), (true, "true PDMS (target)"))):
        ax = fig.add_subplot(1, 3, i + 1)
        ax.scatter(lateral, values, s=3 if len(values) > 1000 else 12, c=e.vocab_poses[:, -1, 0], cmap="viridis", alpha=0.5, linewidths=0)
        for idx, label, colour, marker in marks:
            ax.scatter([lateral[idx]], [values[idx]], s=140, c=colour, marker=marker, edgecolors="black",
                       linewidths=0.8, zorder=5, label=f"{label}: {values[idx]:.2f}")
        ax.axvline(human_lat, color="black", linestyle="--", linewidth=0.8,
                   label=f"human end point (PDMS {e.human_pdms:.2f})")
        ax.set_xlabel("lateral end point y [m] (left +)")
        ax.set_ylabel(name)
        ax.set_ylim(-0.03, 1.03)
        ax.invert_xaxis()  # left of the ego on the left, as in the third panel
        ax.legend(loc="lower left", fontsize=7)
        ax.set_title(f"{name} of {len(values)} trajectories (colour: forward end point)", fontsize=9)
    ax = fig.add_subplot(1, 3, 3)
    xy = np.concatenate([np.zeros((len(lateral), 1, 2)), e.vocab_poses[:, :, :2]], axis=1)
    order = np.argsort(pred)  # best drawn last, on top
    lc = LineCollection(np.stack([-xy[order, :, 1], xy[order, :, 0]], axis=-1), linewidths=0.4, alpha=0.4,
                        cmap="viridis")
    lc.set_array(pred[order])
    lc.set_clim(0.0, 1.0)
    ax.add_collection(lc)
    for idx, label, colour, _ in marks:
        ax.plot(-xy[idx, :, 1], xy[idx, :, 0], color=colour, linewidth=2.5, label=label)
    hxy = np.concatenate([np.zeros((1, 2)), e.human_poses[:, :2]])
    ax.plot(-hxy[:, 1], hxy[:, 0], color="black", linestyle="--", linewidth=1.5, label="human")
    ax.autoscale()
    ax.set_aspect("equal")
    ax.plot([0], [0], marker="^", color="black", markersize=8)
    ax.set_xlabel("lateral [m] (left <- -> right)")
    ax.set_ylabel("forward x [m]")
    ax.legend(loc="upper left", fontsize=7)
    fig.colorbar(lc, ax=ax, shrink=0.8, label="predicted PDMS")
    head = f"token {e.token} ({e.category or 'no category labels'}), {e.log_name}"
    if e.synthetic_label:
        head = f"{e.synthetic_label} | " + head
    fig.suptitle(f"{head}\nchosen: true PDMS {true[c]:.3f} (predicted {pred[c]:.3f}); oracle {true[o]:.3f}; "
                 f"human {e.human_pdms:.3f}", fontsize=10)
    return save_figure(plt, fig, out)


# ----------------------------------------------------------------------------- TTT's effect (Fig. 4)
@dataclass(frozen=True)
class TTTEffect:
    """One token's candidate scores before and after Centaur's TTT step.

    Attributes:
        token: the token.
        candidates: ``(M, P, 3)`` the candidate trajectories (ego frame).
        clusters: ``(M,)`` each candidate's anchor cluster (0 sharp left .. 4 sharp right).
        before, after: ``(M,)`` predicted PDMS of the candidates (heads) under theta and theta_i.
        chosen_before, chosen_after: ``(P, 3)`` the planner's choice over the whole vocabulary.
        score_chosen_before, score_chosen_after: their predicted PDMS.
        uncertainty_before, uncertainty_after: the current frame's Cluster Entropy.
    """

    token: str
    candidates: np.ndarray
    clusters: np.ndarray
    before: np.ndarray
    after: np.ndarray
    chosen_before: np.ndarray
    chosen_after: np.ndarray
    score_chosen_before: float
    score_chosen_after: float
    uncertainty_before: float
    uncertainty_after: float


def ttt_effect(agent: Any, agent_input: Any, token: str) -> TTTEffect:
    """Run ``agent`` (an initialised :class:`centaur.agents.CentaurAgent`) on one token, keeping
    theta_i to read the scores after the step, then restore theta."""
    import torch

    from centaur.hydra import aggregate
    from centaur.uncertainty import nearest_anchor

    planner = agent.planner
    frames = agent.frames(agent_input)
    n = frames["ego"].shape[0]
    cur = {k: v[n - 1:n] for k, v in frames.items()}
    params = [p for p in agent.model.decoder.parameters()]
    saved = [p.detach().clone() for p in params]

    def read() -> tuple[np.ndarray, np.ndarray, int, float]:
        with torch.no_grad():
            scene = agent.model.perception(cur["image"], cur["bev"], cur["ego"])
            logits = agent.model.decoder(scene, agent._vocab_t, cur["ego"])
            p = torch.sigmoid(logits[0, :, 1:]).double()
            pdms = (p[:, 0] * p[:, 1] * (5 * p[:, 3] + 2 * p[:, 4] + 5 * p[:, 2]) / 12.0).cpu().numpy()
            best = int(aggregate(logits, agent.model_cfg.weights).argmax(dim=-1)[0])
            h = float(planner.unc(scene, cur["ego"])[0])
        return pdms, logits, best, h

    try:
        pd_before, _, best_before, h_before = read()
        planner.plan(frames, keep_step=True)
        pd_after, _, best_after, h_after = read()
    finally:
        with torch.no_grad():
            for p, s in zip(params, saved):
                p.copy_(s)
    idx = planner.unc.cand_idx.numpy()
    poses = np.asarray(agent.vocab.poses, dtype=np.float64)
    clusters = nearest_anchor(planner.unc.candidates, planner.unc.anchors, planner.unc.clusters).numpy()
    return TTTEffect(token, poses[idx], clusters, pd_before[idx], pd_after[idx], poses[best_before], poses[best_after],
                     float(pd_before[best_before]), float(pd_after[best_after]), h_before, h_after)


def draw_ttt_effect(e: TTTEffect, out: str | Path, note: str = "") -> Path:
    """The paper's Fig. 4: candidate scores against lateral end point, before and after TTT,
    coloured by cluster, the chosen trajectory starred."""
    from centaur.plots import _figure, save_figure
    from centaur.uncertainty import ANCHORS

    colours = ["#d62728", "#ff7f0e", "#2ca02c", "#1f77b4", "#9467bd"]
    lateral = e.candidates[:, -1, 1]
    plt, fig = _figure(10.0, 4.2)
    panels = ((e.before, e.chosen_before, e.score_chosen_before, e.uncertainty_before, "before TTT (Hydra)"),
              (e.after, e.chosen_after, e.score_chosen_after, e.uncertainty_after, "after TTT (Centaur)"))
    for i, (score, chosen, s_chosen, h, title) in enumerate(panels):
        ax = fig.add_subplot(1, 2, i + 1)
        for c in range(5):
            m = e.clusters == c
            ax.scatter(lateral[m], score[m], s=18, color=colours[c], label=ANCHORS[c], alpha=0.8)
        ax.scatter([chosen[-1, 1]], [s_chosen], marker="*", s=260, color="gold", edgecolors="black", zorder=5,
                   label="chosen")
        ax.invert_xaxis()
        ax.set_ylim(-0.03, 1.03)
        ax.set_xlabel("lateral end point y [m] (left +)")
        ax.set_ylabel("predicted PDMS")
        ax.set_title(f"{title}: cluster entropy {h:.3f}", fontsize=9)
        if i == 0:
            ax.legend(fontsize=7, loc="lower left")
    fig.suptitle(f"token {e.token}" + (f" | {note}" if note else ""), fontsize=9)
    return save_figure(plt, fig, out)
