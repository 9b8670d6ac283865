"""Statistics over evaluated tokens: the invalid-score rule, intervals that resample whole logs,
paired differences, and failure identification (ROC, AUROC, precision-recall from scikit-learn).

Tokens of one log are not independent (a clip's frames are 0.5 s apart and share the scene), so
an interval that resamples tokens is too narrow; these resample *logs* (clusters) with their
tokens, optionally within strata (categories). All intervals are percentile bootstraps with a
fixed seed.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

#: failure definitions: name -> (label, PDMS threshold: a token fails below it; 0 means PDMS = 0)
FAILURE_DEFINITIONS: dict[str, tuple[str, float]] = {
    "pdms0": ("PDMS = 0", 0.0),
    "below50": ("PDMS < 0.5", 0.5),
    "below80": ("PDMS < 0.8", 0.8),
}


def invalid_as_zero(values: np.ndarray, valid: np.ndarray | None) -> np.ndarray:
    """navsafe's rule: a token whose agent output was invalid (or that could not be scored) scores 0."""
    v = np.asarray(values, dtype=np.float64).copy()
    if valid is not None:
        v[~np.asarray(valid, dtype=bool)] = 0.0
    return np.nan_to_num(v, nan=0.0)


def failures(pdms: np.ndarray, definition: str = "pdms0") -> np.ndarray:
    """``(N,)`` bool: the tokens that fail under ``definition`` (:data:`FAILURE_DEFINITIONS`)."""
    if definition not in FAILURE_DEFINITIONS:
        raise ValueError(f"failure definition {definition!r}: expected one of {', '.join(FAILURE_DEFINITIONS)}")
    threshold = FAILURE_DEFINITIONS[definition][1]
    p = np.asarray(pdms, dtype=np.float64)
    return p == 0.0 if threshold == 0.0 else p < threshold


def auroc(score: np.ndarray, positive: np.ndarray) -> float:
    """Area under the ROC curve of ``score`` for ``positive`` (scikit-learn; ties count half); nan
    without both classes."""
    from sklearn.metrics import roc_auc_score

    positive = np.asarray(positive, dtype=bool)
    if positive.all() or not positive.any():
        return float("nan")
    return float(roc_auc_score(positive, np.asarray(score, dtype=np.float64)))


def roc(score: np.ndarray, positive: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(fpr, tpr, thresholds)`` from (0, 0) to (1, 1), flagging ``score >= threshold`` (scikit-learn;
    without positives the tpr is nan, without negatives the fpr)."""
    import warnings

    from sklearn.exceptions import UndefinedMetricWarning
    from sklearn.metrics import roc_curve

    with warnings.catch_warnings():  # one class only: the rate of the missing one is nan, said here
        warnings.simplefilter("ignore", UndefinedMetricWarning)
        fpr, tpr, thresholds = roc_curve(np.asarray(positive, dtype=bool), np.asarray(score, dtype=np.float64),
                                         drop_intermediate=False)
    return fpr, tpr, thresholds


def precision_recall(score: np.ndarray, positive: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """``(precision, recall, average precision)`` (scikit-learn); nan AP without positives."""
    from sklearn.metrics import average_precision_score, precision_recall_curve

    positive = np.asarray(positive, dtype=bool)
    score = np.asarray(score, dtype=np.float64)
    if not positive.any():
        return np.array([1.0]), np.array([0.0]), float("nan")
    precision, recall, _ = precision_recall_curve(positive, score)
    return precision, recall, float(average_precision_score(positive, score))


@dataclass(frozen=True)
class Interval:
    """A mean and its percentile interval, with how many tokens and clusters it rests on."""

    mean: float
    low: float
    high: float
    n_tokens: int
    n_clusters: int


def cluster_bootstrap(values: np.ndarray, clusters: Sequence, resamples: int = 2000, level: float = 0.95,
                      seed: int = 0, strata: Sequence | None = None) -> Interval:
    """The mean of ``values`` ``(N,)`` and its percentile interval when whole clusters (logs) are
    resampled with replacement, within each stratum if ``strata`` (per token; a cluster lies in
    one stratum per token, so a log with frames of two categories counts in both). The resampled
    mean is token-weighted, as the point estimate."""
    v = np.asarray(values, dtype=np.float64)
    if v.ndim != 1 or len(v) != len(clusters) or (strata is not None and len(strata) != len(v)):
        raise ValueError(f"cluster_bootstrap: values, clusters and strata must be (N,), got {v.shape}, "
                         f"{len(clusters)}, {None if strata is None else len(strata)}")
    if len(v) == 0:
        return Interval(float("nan"), float("nan"), float("nan"), 0, 0)
    rng = np.random.default_rng(seed)
    keys = list(zip(strata, clusters)) if strata is not None else [(0, c) for c in clusters]
    groups: dict = {}
    for i, k in enumerate(keys):
        groups.setdefault(k, []).append(i)
    by_stratum: dict = {}
    for (s, _), idx in groups.items():
        by_stratum.setdefault(s, []).append((v[idx].sum(), len(idx)))
    sums = np.zeros(resamples)
    counts = np.zeros(resamples)
    for parts in by_stratum.values():
        s = np.array([p[0] for p in parts])
        n = np.array([p[1] for p in parts], dtype=np.float64)
        pick = rng.integers(0, len(parts), size=(resamples, len(parts)))
        sums += s[pick].sum(axis=1)
        counts += n[pick].sum(axis=1)
    means = sums / counts
    alpha = (1.0 - level) / 2.0
    return Interval(float(v.mean()), float(np.quantile(means, alpha)), float(np.quantile(means, 1.0 - alpha)),
                    len(v), len(set(clusters)))


def paired_difference(a: np.ndarray, b: np.ndarray, clusters: Sequence, resamples: int = 2000,
                      level: float = 0.95, seed: int = 0, strata: Sequence | None = None) -> Interval:
    """``a - b`` on the same tokens (a and b ``(N,)``, or ``(S, N)`` for S seeds paired by token and
    seed: the difference is first averaged over the seeds per token), by-log interval as
    :func:`cluster_bootstrap`."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"paired_difference: a {a.shape} and b {b.shape} differ")
    d = (a - b).mean(axis=0) if a.ndim == 2 else a - b
    return cluster_bootstrap(d, clusters, resamples, level, seed, strata)
