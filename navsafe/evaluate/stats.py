"""navsafe's one statistics core over evaluated tokens, used by eval, the leaderboard, reproduce,
curation and the regression report:

* the invalid-score rule (:func:`invalid_as_zero`, :func:`scores_by_token`: an invalid token scores
  0 on every column);
* per-category means with counts and the three overall rows (:func:`category_means`:
  navsafe micro = the category tokens, macro = the mean of the category means, all tokens);
* bootstraps: by token within strata (:func:`stratified_bootstrap`, the board's) and by *log*
  (:func:`cluster_bootstrap`, optionally stratified) with paired differences
  (:func:`paired_difference`, seeds paired by token), percentile intervals
  (:func:`percentile_interval`), the paired sign-flip test (:func:`sign_flip_p`);
* failure definitions (PDMS = 0, < 0.5, < 0.8) and ROC, AUROC, precision-recall from scikit-learn.

Tokens of one log are not independent (a clip's frames are 0.5 s apart and share the scene), so
an interval that resamples tokens is too narrow for claims about planners; the log bootstrap
resamples whole logs with their tokens. All resampling is seeded.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from navsafe.categories import is_ordinary, navsafe_categories
from navsafe.errors import NavsafeError
from navsafe.evaluate.results import SUBSCORES

#: every score column of a result row: the NAVSIM subscores and PDMS
SCORE_COLUMNS: tuple[str, ...] = (*SUBSCORES, "pdms")
#: the overall rows of a per-category table
MICRO = "overall (navsafe micro)"
MACRO = "overall (macro)"
ALL_TOKENS = "all tokens (micro)"
OVERALL_ROWS: tuple[str, ...] = (MICRO, MACRO, ALL_TOKENS)
#: bound on the elements of one resampling block (memory stays ~32 MB whatever the split size)
_BLOCK_ELEMENTS = 4_000_000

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


def scores_by_token(results: pd.DataFrame, columns: Sequence[str] = SCORE_COLUMNS) -> pd.DataFrame:
    """A run's results indexed by token (sorted; the first of duplicate tokens), the score
    ``columns`` under the invalid rule (an invalid token 0 on each); other columns kept."""
    missing = [c for c in ("token", "valid", *columns) if c not in results.columns]
    if missing:
        raise NavsafeError(f"results lack column(s) {', '.join(missing)}")
    df = results.drop_duplicates("token", keep="first").set_index("token").sort_index()
    valid = df["valid"].astype(bool).to_numpy()
    for c in columns:
        df[c] = invalid_as_zero(df[c].to_numpy(), valid)
    return df


def category_codes(tokens: Sequence[str], categories: Mapping[str, str], order: Sequence[str]) -> np.ndarray:
    """``(N,)`` per token the index of its category in ``order``; ``len(order)`` for ordinary
    tokens (and categories not in ``order``)."""
    index = {name: i for i, name in enumerate(order)}
    other = len(order)
    return np.fromiter((index.get(str(categories.get(t)), other) if not is_ordinary(categories.get(t)) else other
                        for t in tokens), dtype=np.int64, count=len(tokens))


def ordered_categories(categories: Mapping[str, str]) -> list[str]:
    """The categories of a token -> category map, the navsafe ten in the paper's order first."""
    return navsafe_categories().sort(c for c in set(categories.values()) if not is_ordinary(c))


def overall_weights(counts: np.ndarray, strata: Sequence[int], macro: bool) -> np.ndarray:
    """``(len(strata),)`` weights that combine per-stratum means into an overall one: token-weighted
    (micro) or equal (macro)."""
    w = np.ones(len(strata)) if macro else np.asarray(counts, dtype=np.float64)[list(strata)]
    return w / w.sum()


def overall_strata(counts: np.ndarray, n_categories: int) -> list[tuple[str, list[int], bool]]:
    """The overall rows present for per-stratum ``counts`` (the last stratum: ordinary tokens):
    ``(label, strata, macro)`` for navsafe micro and macro (when a category has tokens) and all
    tokens."""
    cats = [k for k in range(n_categories) if counts[k] > 0]
    rows = [(MICRO, cats, False), (MACRO, cats, True)] if cats else []
    everything = [k for k in range(len(counts)) if counts[k] > 0]
    return rows + ([(ALL_TOKENS, everything, False)] if everything else [])


def category_means(values: np.ndarray, codes: np.ndarray, order: Sequence[str],
                   ordinary: str | None = None) -> list[tuple[str, int, np.ndarray]]:
    """``(label, n_tokens, mean (M,))`` per non-empty category of ``order``, then the ordinary
    tokens (labelled ``ordinary``, when given and present), then :func:`overall_strata`'s rows
    (micro: the mean over their tokens; macro: the mean of the category means). ``values``
    ``(N, M)`` scores (invalid already 0, or NaN to leave a token out of a column's mean, as NAVSIM
    does), ``codes`` from :func:`category_codes`."""
    values = np.asarray(values, dtype=np.float64)
    n_strata = len(order) + 1
    counts = np.bincount(codes, minlength=n_strata)

    def mean_of(mask: np.ndarray) -> np.ndarray:
        v = values[mask]
        with np.errstate(invalid="ignore"):
            return np.array([np.nan if np.isnan(col).all() else float(np.nanmean(col)) for col in v.T]) \
                if len(v) else np.full(values.shape[1], np.nan)

    means = {k: mean_of(codes == k) for k in range(n_strata) if counts[k] > 0}
    rows = [(order[k], int(counts[k]), means[k]) for k in range(len(order)) if counts[k] > 0]
    if ordinary is not None and counts[-1] > 0:
        rows.append((ordinary, int(counts[-1]), means[n_strata - 1]))
    for label, strata, macro in overall_strata(counts, len(order)):
        mean = np.nanmean(np.stack([means[k] for k in strata]), axis=0) if macro else mean_of(np.isin(codes, strata))
        rows.append((label, int(counts[strata].sum()), mean))
    return rows


def stratified_bootstrap(values: np.ndarray, codes: np.ndarray, n_strata: int, resamples: int,
                         seed: int) -> np.ndarray:
    """Bootstrap means per stratum by *token*: ``(resamples, n_strata, n_metrics)``; tokens are
    drawn with replacement within each stratum. ``values: (n_tokens, n_metrics)``; NaN for an
    empty stratum."""
    values = np.asarray(values, dtype=np.float64)
    out = np.full((resamples, n_strata, values.shape[1]), np.nan)
    rng = np.random.default_rng(seed)
    for k in range(n_strata):
        v = values[codes == k]
        n_k = len(v)
        if n_k == 0:
            continue
        block = max(1, _BLOCK_ELEMENTS // (n_k * values.shape[1]))
        for start in range(0, resamples, block):
            b = min(block, resamples - start)
            out[start:start + b, k] = v[rng.integers(0, n_k, size=(b, n_k))].mean(axis=1)
    return out


def percentile_interval(samples: np.ndarray, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """The central ``level`` percentile interval of bootstrap ``samples`` over axis 0."""
    tail = 100 * (1 - level) / 2
    lo, hi = np.percentile(samples, [tail, 100 - tail], axis=0)
    return lo, hi


def sign_flip_p(x: np.ndarray, weights: np.ndarray, permutations: int, seed: int) -> float:
    """Two-sided paired sign-flip permutation p-value of ``T = sum(weights * x)``: the share of sign
    patterns ``s`` with ``|sum(weights * s * x)| >= |T|``. Exact (every pattern) when ``2**n <=
    permutations``, else ``(1 + hits) / (1 + permutations)`` over random patterns."""
    wx = np.asarray(weights, dtype=np.float64) * np.asarray(x, dtype=np.float64)
    n = len(wx)
    if n == 0:
        return float("nan")
    observed = abs(wx.sum())
    tol = 1e-12 * max(1.0, float(np.abs(wx).sum()))
    if n < 63 and 2 ** n <= permutations:
        patterns = np.arange(2 ** n, dtype=np.int64)[:, None] >> np.arange(n, dtype=np.int64)
        signs = 1.0 - 2.0 * (patterns & 1)
        return float(np.mean(np.abs(signs @ wx) >= observed - tol))
    rng = np.random.default_rng(seed)
    hits = 0
    block = max(1, _BLOCK_ELEMENTS // n)
    for start in range(0, permutations, block):
        b = min(block, permutations - start)
        signs = rng.integers(0, 2, size=(b, n), dtype=np.int8).astype(np.float64) * 2.0 - 1.0
        hits += int(np.count_nonzero(np.abs(signs @ wx) >= observed - tol))
    return (1 + hits) / (1 + permutations)


def failures(pdms: np.ndarray, definition: str = "pdms0") -> np.ndarray:
    """``(N,)`` bool: the tokens that fail under ``definition`` (:data:`FAILURE_DEFINITIONS`)."""
    if definition not in FAILURE_DEFINITIONS:
        raise NavsafeError(f"failure definition {definition!r}: expected one of {', '.join(FAILURE_DEFINITIONS)}")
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
        raise NavsafeError(f"cluster_bootstrap: values, clusters and strata must be (N,), got {v.shape}, "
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
        raise NavsafeError(f"paired_difference: a {a.shape} and b {b.shape} differ")
    d = (a - b).mean(axis=0) if a.ndim == 2 else a - b
    return cluster_bootstrap(d, clusters, resamples, level, seed, strata)
