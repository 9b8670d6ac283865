"""Uncertainty of a scoring planner (seed paper Sec. 3.1, supp. B.3): pure torch functions.

All trajectories are in the ego frame (x forward, y left, heading; metres, radians), shaped
``(M, T, 3)`` for M candidates of T poses. Scores are *non-negative* per-candidate weights
``(B, M)``: the planner's aggregated score as a distribution over the candidates,
``softmax_M(aggregate)`` for the Hydra-style planner (:func:`candidate_scores`). The aggregate is
Hydra-MDP's weighted *log* score, so its exponential is the multiplicative score itself
(``softmax^0.05 NC^0.5 DAC^0.5 (5 TTC + 2 C + 5 EP)^8``), non-negative, and normalising it over
the candidates changes no cluster share. Cluster assignments are discrete (no gradient flows
through them); the scores carry the gradient, so every measure is differentiable in them.
Entropies use the natural log: a uniform 5-way distribution has ``ln 5``.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from navsafe.errors import NavsafeError

#: the anchor names, in the order :func:`select_anchors` returns them
ANCHORS = ("sharp left", "slight left", "forward", "slight right", "sharp right")
#: the paper's failure threshold for the 5-way entropies: half of ln 5
HALF_LN5 = 0.5 * float(np.log(5.0))
_EPS = 1e-12


def sample_candidates(average_pdms: np.ndarray, m: int = 100, seed: int = 0) -> np.ndarray:
    """``(m,)`` sorted vocabulary indices drawn without replacement, weighted by each trajectory's
    average train PDMS ``(K,)`` (the targets' ``vocab_average``), with a fixed seed (supp. B.3)."""
    w = np.clip(np.asarray(average_pdms, dtype=np.float64), 0.0, None)
    if w.ndim != 1 or m < 1 or m > len(w):
        raise NavsafeError(f"sample_candidates: need 1 <= m <= K for weights of shape (K,), got m={m}, {w.shape}")
    if (w > 0).sum() < m:
        raise NavsafeError(f"sample_candidates: only {(w > 0).sum()} trajectories have a positive average PDMS, {m} asked")
    idx = np.random.default_rng(seed).choice(len(w), size=m, replace=False, p=w / w.sum())
    return np.sort(idx)


#: how candidates are clustered: ``directional`` (the default) by the direction they go, among
#: the candidates that move; ``literal`` the first rule (anchors among all, nearest by L2 over the
#: poses), which on a Hydra vocabulary makes speed classes (see :func:`select_anchors`)
CLUSTERINGS = ("directional", "literal")
#: a moving candidate makes at least this share of the median candidate's progress
MOVING_SHARE = 0.5
#: below this distance (m) from the start a candidate's end point has no direction: forward
NO_DIRECTION_M = 0.5


def _check_clusters(clusters: str) -> None:
    if clusters not in CLUSTERINGS:
        raise NavsafeError(f"clusters={clusters!r}: expected one of {', '.join(CLUSTERINGS)}")


def progress_m(candidates: torch.Tensor) -> torch.Tensor:
    """``(M,)`` arc length (m) of each candidate's ``(x, y)`` poses, from the origin (the ego)."""
    xy = torch.as_tensor(candidates)[..., :2].detach().to(torch.float64)
    xy = torch.cat([torch.zeros_like(xy[:, :1]), xy], dim=1)
    return (xy[:, 1:] - xy[:, :-1]).norm(dim=-1).sum(dim=1)


def select_anchors(candidates: torch.Tensor, clusters: str = "directional") -> torch.Tensor:
    """``(5,)`` indices into ``candidates`` ``(M, T, 3)``: sharp left, slight left, forward, slight
    right, sharp right (DriveLM's rule, paper Sec. 3.1).

    The lateral offset of a candidate is the y of its last pose (left positive). Sharp left / right:
    the largest offset to each side (the largest and the smallest y); slight left / right: the
    candidate whose offset is closest to half of that side's sharp offset; forward: the smallest
    ``|offset|``. Ties go to the lower index.

    ``directional``: all five among the *moving* candidates, those with at least
    :data:`MOVING_SHARE` of the median candidate's progress (:func:`progress_m`). ``literal``: among
    all, which on hydra_mdp_8192 makes "forward" a standstill (100 candidates drawn from it: 48-50
    of 50 draws), since a standstill ends nearest y = 0.
    """
    _check_clusters(clusters)
    y = torch.as_tensor(candidates)[:, -1, 1].detach().to(torch.float64)
    if clusters == "directional":
        prog = progress_m(candidates)
        moving = prog >= MOVING_SHARE * prog.median()
        y_left = torch.where(moving, y, torch.tensor(-math.inf, dtype=y.dtype))
        y_right = torch.where(moving, y, torch.tensor(math.inf, dtype=y.dtype))
        off = torch.where(moving, torch.zeros_like(y), torch.tensor(math.inf, dtype=y.dtype))
    else:
        y_left, y_right, off = y, y, torch.zeros_like(y)
    sharp_left, sharp_right = int(torch.argmax(y_left)), int(torch.argmin(y_right))
    slight_left = int(torch.argmin((y - 0.5 * y[sharp_left]).abs() + off))
    slight_right = int(torch.argmin((y - 0.5 * y[sharp_right]).abs() + off))
    forward = int(torch.argmin(y.abs() + off))
    return torch.tensor([sharp_left, slight_left, forward, slight_right, sharp_right], dtype=torch.long)


def bearing_rad(candidates: torch.Tensor) -> torch.Tensor:
    """``(M,)`` the direction of each candidate's end point seen from the ego (rad, left positive);
    0 (forward) for end points within :data:`NO_DIRECTION_M` of it (a standstill goes nowhere)."""
    end = torch.as_tensor(candidates)[:, -1, :2].detach().to(torch.float64)
    angle = torch.atan2(end[:, 1], end[:, 0])
    return torch.where(end.norm(dim=1) < NO_DIRECTION_M, torch.zeros_like(angle), angle)


def nearest_anchor(candidates: torch.Tensor, anchors: torch.Tensor, clusters: str = "directional") -> torch.Tensor:
    """``(M,)`` the cluster (0..4) of each candidate.

    ``directional``: the anchor whose direction (:func:`bearing_rad`) is nearest the candidate's, so
    that how far a trajectory goes does not decide where it belongs. ``literal``: its nearest anchor
    by L2 distance over the trajectory's (x, y) poses (Frobenius norm of the ``(T, 2)`` difference).
    Ties go to the lower cluster."""
    _check_clusters(clusters)
    if clusters == "directional":
        b = bearing_rad(candidates)
        return torch.argmin((b[:, None] - b[anchors][None, :]).abs(), dim=1)
    xy = torch.as_tensor(candidates)[..., :2].detach().to(torch.float64)
    d = torch.cdist(xy.reshape(len(xy), -1), xy[anchors].reshape(len(anchors), -1))
    return torch.argmin(d, dim=1)


def cluster_purity(candidates: torch.Tensor, anchors: torch.Tensor, clusters: str = "directional") -> float:
    """The share of candidates whose cluster is the one their lateral end point implies: the anchor
    whose lateral end offset (y of the last pose) is nearest theirs."""
    y = torch.as_tensor(candidates)[:, -1, 1].detach().to(torch.float64)
    implied = torch.argmin((y[:, None] - y[anchors][None, :]).abs(), dim=1)
    return float((nearest_anchor(candidates, anchors, clusters) == implied).to(torch.float64).mean())


def _entropy(p: torch.Tensor) -> torch.Tensor:
    return -(p * torch.log(p.clamp_min(_EPS))).sum(dim=-1)


def _cluster_entropy_from(scores: torch.Tensor, clusters: torch.Tensor, n_clusters: int = 5) -> torch.Tensor:
    """Entropy of the cluster shares of ``scores`` ``(B, M)`` under ``clusters`` ``(M,)`` or ``(B, M)``."""
    if clusters.dim() == 1:
        clusters = clusters.expand(scores.shape[0], -1)
    sums = torch.zeros(scores.shape[0], n_clusters, dtype=scores.dtype, device=scores.device)
    sums = sums.scatter_add(1, clusters.to(scores.device), scores)
    p = sums / sums.sum(dim=1, keepdim=True).clamp_min(_EPS)
    return _entropy(p)


def _check_scores(scores: torch.Tensor, m: int | None = None) -> None:
    if scores.dim() != 2 or (m is not None and scores.shape[1] != m):
        raise NavsafeError(f"scores: expected (B, M{'' if m is None else f'={m}'}), got {tuple(scores.shape)}")
    if bool((scores.detach() < 0).any()):
        raise NavsafeError("scores: must be non-negative (pass softmax of the aggregate, see candidate_scores)")


def cluster_entropy(scores: torch.Tensor, candidates: torch.Tensor, anchors: torch.Tensor,
                    clusters: str = "directional") -> torch.Tensor:
    """``(B,)`` Cluster Entropy (the paper's H): every candidate goes to its anchor's cluster
    (:func:`nearest_anchor`: by direction, or ``literal`` by L2 over the trajectory), the scores of
    a cluster are summed, normalised over the 5 clusters, and the Shannon entropy taken (natural
    log; uniform -> ln 5, one cluster -> 0).

    Args:
        scores: ``(B, M)`` non-negative candidate scores (see the module).
        candidates: ``(M, T, 3)`` the candidate trajectories, ego frame.
        anchors: ``(5,)`` indices into the candidates (:func:`select_anchors`, same ``clusters``).
        clusters: one of :data:`CLUSTERINGS`.
    """
    _check_scores(scores, len(candidates))
    return _cluster_entropy_from(scores, nearest_anchor(candidates, anchors, clusters), len(anchors))


def full_entropy(scores: torch.Tensor) -> torch.Tensor:
    """``(B,)`` entropy of the M-way distribution of the normalised candidate scores ``(B, M)``."""
    _check_scores(scores)
    return _entropy(scores / scores.sum(dim=1, keepdim=True).clamp_min(_EPS))


def semantic_entropy(scores: torch.Tensor, features: torch.Tensor, candidates: torch.Tensor, anchors: torch.Tensor,
                     tau: float = 0.06, clusters: str = "directional") -> torch.Tensor:
    """``(B,)`` Semantic Entropy (supp. B.3): clusters in the space of the predicted score features.

    A candidate goes to the anchor whose score features ``(S,)`` are nearest (L2), if that distance
    is below ``tau``; otherwise to its default cluster, the nearest anchor in trajectory space. Then
    as :func:`cluster_entropy`.

    Args:
        scores: ``(B, M)`` non-negative candidate scores.
        features: ``(B, M, S)`` the predicted score features (for the Hydra-style planner the five
            sigmoid subscores NC, DAC, EP, TTC, C).
        candidates, anchors: as :func:`cluster_entropy`.
        tau: the clustering threshold (the paper's 0.06).
        clusters: the default clusters' rule (:func:`nearest_anchor`).
    """
    _check_scores(scores, len(candidates))
    f = features.detach()
    d = torch.cdist(f, f[:, anchors])  # (B, M, 5)
    near, which = d.min(dim=2)
    default = nearest_anchor(candidates, anchors, clusters).to(which.device).expand_as(which)
    clusters = torch.where(near < tau, which, default)
    return _cluster_entropy_from(scores, clusters, len(anchors))


def kl_divergence(subscores: torch.Tensor) -> torch.Tensor:
    """``(B,)`` the summed KL divergence between the subscores' distributions (paper Sec. 4).

    For each subscore s of ``subscores`` ``(B, K, S)`` (non-negative, e.g. the sigmoid NC, DAC, EP,
    TTC, C of all K vocabulary trajectories) the categorical distribution over the K trajectories is
    ``p_s = s / sum_K s``; the result sums ``KL(p_i || p_j)`` over all ordered pairs ``i != j`` (each
    unordered pair's symmetric KL). 0 when all subscores agree up to scale.
    """
    if subscores.dim() != 3:
        raise NavsafeError(f"subscores: expected (B, K, S), got {tuple(subscores.shape)}")
    p = subscores / subscores.sum(dim=1, keepdim=True).clamp_min(_EPS)
    logp = torch.log(p.clamp_min(_EPS))  # (B, K, S)
    # KL(p_i || p_j) = sum_k p_i (log p_i - log p_j)
    cross = torch.einsum("bki,bkj->bij", p, logp)  # sum_k p_i log p_j
    self_term = torch.diagonal(cross, dim1=1, dim2=2)  # sum_k p_i log p_i
    kl = self_term[:, :, None] - cross
    return kl.sum(dim=(1, 2))


def candidate_scores(logits: torch.Tensor, candidates_idx: torch.Tensor, weights: dict | None = None) -> torch.Tensor:
    """``(B, M)`` the non-negative scores of the candidates from Hydra logits ``(B, K, 6)``:
    ``softmax_M`` of the Hydra-MDP aggregate over the candidate trajectories."""
    from centaur.hydra import aggregate

    agg = aggregate(logits[:, candidates_idx], weights)
    return torch.softmax(agg, dim=1)


def cluster_vote(vocab_scores: torch.Tensor, vocab_clusters: torch.Tensor, scores: torch.Tensor,
                 clusters: torch.Tensor, n_clusters: int = 5) -> torch.Tensor:
    """``(B,)`` the "cluster vote": the best-scored vocabulary trajectory within the cluster that
    holds most of the candidates' score mass (the cheap check of whether TTT can help: TTT
    lowers the entropy of the cluster shares, so at best it moves the choice into that cluster).

    Args:
        vocab_scores: ``(B, K)`` the planner's aggregated score of every vocabulary trajectory
            (any monotone scale: the aggregate itself).
        vocab_clusters: ``(K,)`` each vocabulary trajectory's cluster (:func:`nearest_anchor` of
            the vocabulary against the candidates' anchors).
        scores: ``(B, M)`` the candidates' non-negative scores, as for :func:`cluster_entropy`.
        clusters: ``(M,)`` the candidates' clusters.
    Returns the vocabulary index per row; a row whose top cluster holds no vocabulary trajectory
    (not possible when the anchors are candidates drawn from that vocabulary) keeps its top-1.
    """
    _check_scores(scores, len(clusters))
    if vocab_scores.dim() != 2 or vocab_scores.shape[1] != len(vocab_clusters):
        raise NavsafeError(f"vocab_scores: expected (B, K={len(vocab_clusters)}), got {tuple(vocab_scores.shape)}")
    sums = torch.zeros(scores.shape[0], n_clusters, dtype=scores.dtype, device=scores.device)
    sums = sums.scatter_add(1, clusters.to(scores.device).expand(scores.shape[0], -1), scores)
    top = sums.argmax(dim=1)  # (B,)
    inside = vocab_clusters.to(vocab_scores.device)[None, :] == top[:, None]  # (B, K)
    masked = torch.where(inside, vocab_scores, torch.full_like(vocab_scores, -math.inf))
    vote = masked.argmax(dim=1)
    return torch.where(inside.any(dim=1), vote, vocab_scores.argmax(dim=1))
