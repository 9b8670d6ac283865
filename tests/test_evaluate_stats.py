"""navsafe.evaluate.stats: by-log intervals, paired differences, failure definitions, sklearn ROC."""

from __future__ import annotations

import numpy as np
import pytest

from navsafe.evaluate.stats import (
    FAILURE_DEFINITIONS,
    auroc,
    cluster_bootstrap,
    failures,
    invalid_as_zero,
    paired_difference,
    precision_recall,
)


def _clustered(n_logs: int = 12, per_log: int = 25, seed: int = 0) -> tuple[np.ndarray, list[str]]:
    """Tokens whose value is mostly their log's (frames of one clip are alike)."""
    rng = np.random.default_rng(seed)
    effect = rng.normal(0.0, 1.0, n_logs)
    values = np.repeat(effect, per_log) + rng.normal(0.0, 0.05, n_logs * per_log)
    return values, [f"log{i:02d}" for i in range(n_logs) for _ in range(per_log)]


def test_resampling_logs_gives_wider_intervals_than_resampling_tokens_when_a_log_s_tokens_are_alike():
    values, logs = _clustered()
    by_log = cluster_bootstrap(values, logs, resamples=4000)
    by_token = cluster_bootstrap(values, [str(i) for i in range(len(values))], resamples=4000)
    assert by_log.mean == by_token.mean == pytest.approx(values.mean())
    assert by_log.n_clusters == 12 and by_token.n_clusters == len(values) and by_log.n_tokens == len(values)
    # about sqrt(25) = 5 times wider: the effective sample is the 12 logs, not the 300 tokens
    assert (by_log.high - by_log.low) > 3.0 * (by_token.high - by_token.low)
    assert by_log.low < values.mean() < by_log.high
    # its width is that of the log means' standard error (within bootstrap noise)
    se = np.std(values.reshape(12, 25).mean(axis=1), ddof=1) / np.sqrt(12)
    assert (by_log.high - by_log.low) == pytest.approx(2 * 1.96 * se, rel=0.3)


def test_strata_resample_within_themselves_and_the_seed_fixes_the_interval():
    values, logs = _clustered()
    strata = ["A" if int(log[3:]) < 6 else "B" for log in logs]
    a = cluster_bootstrap(values, logs, strata=strata, resamples=1000, seed=3)
    b = cluster_bootstrap(values, logs, strata=strata, resamples=1000, seed=3)
    assert a == b
    # constant within strata: every resample keeps each stratum's share, so the interval collapses
    const = np.where(np.array(strata) == "A", 1.0, 3.0)
    c = cluster_bootstrap(const, logs, strata=strata, resamples=500)
    assert c.low == pytest.approx(c.mean) and c.high == pytest.approx(c.mean)
    with pytest.raises(ValueError, match=r"\(N,\)"):
        cluster_bootstrap(values, logs[:-1])


def test_paired_difference_averages_seeds_per_token_first():
    values, logs = _clustered(seed=1)
    a = np.stack([values + 0.5, values + 0.7])  # (S = 2, N)
    b = np.stack([values, values])
    d = paired_difference(a, b, logs, resamples=500)
    assert d.mean == pytest.approx(0.6) and d.low == pytest.approx(0.6) and d.high == pytest.approx(0.6)
    with pytest.raises(ValueError, match="differ"):
        paired_difference(a, b[:1], logs)


def test_failure_definitions_invalid_rule_and_sklearn_scores():
    pdms = np.array([0.0, 0.3, 0.6, 0.79, 0.8, 1.0])
    assert failures(pdms, "pdms0").tolist() == [True, False, False, False, False, False]
    assert failures(pdms, "below50").tolist() == [True, True, False, False, False, False]
    assert failures(pdms, "below80").tolist() == [True, True, True, True, False, False]
    assert set(FAILURE_DEFINITIONS) == {"pdms0", "below50", "below80"}
    with pytest.raises(ValueError, match="failure definition"):
        failures(pdms, "bad")
    assert invalid_as_zero(np.array([0.5, np.nan, 0.9]), np.array([True, True, False])).tolist() == [0.5, 0.0, 0.0]
    # AUROC: Mann-Whitney by hand (2 positives, 3 negatives: 5 of 6 pairs ordered)
    score, pos = np.array([0.9, 0.4, 0.5, 0.2, 0.1]), np.array([True, True, False, False, False])
    assert auroc(score, pos) == pytest.approx(5 / 6)
    assert np.isnan(auroc(score, np.zeros(5, dtype=bool)))
    _, _, ap = precision_recall(score, pos)
    assert ap == pytest.approx(0.5 * 1.0 + 0.5 * 2 / 3)  # hits at ranks 1 and 3
