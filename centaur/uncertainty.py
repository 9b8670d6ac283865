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

import numpy as np
import torch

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
        raise ValueError(f"sample_candidates: need 1 <= m <= K for weights of shape (K,), got m={m}, {w.shape}")
    if (w > 0).sum() < m:
        raise ValueError(f"sample_candidates: only {(w > 0).sum()} trajectories have a positive average PDMS, {m} asked")
    idx = np.random.default_rng(seed).choice(len(w), size=m, replace=False, p=w / w.sum())
    return np.sort(idx)


def select_anchors(candidates: torch.Tensor) -> torch.Tensor:
    """``(5,)`` indices into ``candidates`` ``(M, T, 3)``: sharp left, slight left, forward, slight
    right, sharp right (DriveLM's rule, paper Sec. 3.1).

    The lateral offset of a candidate is the y of its last pose (left positive). Sharp left / right:
    the largest offset to each side (the largest and the smallest y); slight left / right: the
    candidate whose offset is closest to half of that side's sharp offset; forward: the smallest
    ``|offset|``. Ties go to the lower index.
    """
    y = torch.as_tensor(candidates)[:, -1, 1].detach().to(torch.float64)
    sharp_left, sharp_right = int(torch.argmax(y)), int(torch.argmin(y))
    slight_left = int(torch.argmin((y - 0.5 * y[sharp_left]).abs()))
    slight_right = int(torch.argmin((y - 0.5 * y[sharp_right]).abs()))
    forward = int(torch.argmin(y.abs()))
    return torch.tensor([sharp_left, slight_left, forward, slight_right, sharp_right], dtype=torch.long)


def nearest_anchor(candidates: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """``(M,)`` the cluster (0..4) of each candidate: its nearest anchor by L2 distance over the
    trajectory's (x, y) poses (Frobenius norm of the ``(T, 2)`` difference)."""
    xy = torch.as_tensor(candidates)[..., :2].detach().to(torch.float64)
    d = torch.cdist(xy.reshape(len(xy), -1), xy[anchors].reshape(len(anchors), -1))
    return torch.argmin(d, dim=1)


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
        raise ValueError(f"scores: expected (B, M{'' if m is None else f'={m}'}), got {tuple(scores.shape)}")
    if bool((scores.detach() < 0).any()):
        raise ValueError("scores: must be non-negative (pass softmax of the aggregate, see candidate_scores)")


def cluster_entropy(scores: torch.Tensor, candidates: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """``(B,)`` Cluster Entropy (the paper's H): every candidate goes to its nearest anchor (L2 over
    the trajectory), the scores of a cluster are summed, normalised over the 5 clusters, and the
    Shannon entropy taken (natural log; uniform -> ln 5, one cluster -> 0).

    Args:
        scores: ``(B, M)`` non-negative candidate scores (see the module).
        candidates: ``(M, T, 3)`` the candidate trajectories, ego frame.
        anchors: ``(5,)`` indices into the candidates (:func:`select_anchors`).
    """
    _check_scores(scores, len(candidates))
    return _cluster_entropy_from(scores, nearest_anchor(candidates, anchors), len(anchors))


def full_entropy(scores: torch.Tensor) -> torch.Tensor:
    """``(B,)`` entropy of the M-way distribution of the normalised candidate scores ``(B, M)``."""
    _check_scores(scores)
    return _entropy(scores / scores.sum(dim=1, keepdim=True).clamp_min(_EPS))


def semantic_entropy(scores: torch.Tensor, features: torch.Tensor, candidates: torch.Tensor, anchors: torch.Tensor,
                     tau: float = 0.06) -> torch.Tensor:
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
    """
    _check_scores(scores, len(candidates))
    f = features.detach()
    d = torch.cdist(f, f[:, anchors])  # (B, M, 5)
    near, which = d.min(dim=2)
    default = nearest_anchor(candidates, anchors).to(which.device).expand_as(which)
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
        raise ValueError(f"subscores: expected (B, K, S), got {tuple(subscores.shape)}")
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
