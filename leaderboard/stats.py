"""Per-category statistics of leaderboard entries: seed means and stds, bootstrap intervals, paired tests.

Scores follow :func:`navsafe.evaluate.categories.category_table`: an invalid token (``valid ==
False``) scores 0 on every column, and so does a token a seed's results lack (the board scores
missing tokens 0). Everything is vectorised numpy over a ``(tokens, seeds, metrics)`` cube and
seeded, so a report is the same on every machine.

Per (entry, category, metric):

* **mean**: the mean over seeds of each seed's category mean (= the mean over tokens of the
  per-token seed means, as every seed covers the same tokens);
* **std**: the sample std (``ddof=1``) of the seed means; NaN (shown ``-``) with one seed;
* **95 % interval**: a percentile bootstrap over *tokens*: tokens are resampled with replacement
  within each category (stratified: the tokens per category are fixed by the benchmark's design)
  and, with several seeds, the per-token mean over seeds is what is resampled. ``resamples``
  (default 2000) and ``seed`` (default 0) are stated in every report. The interval says how much
  the number would move with another draw of scenes of the same kinds, not with another seed.

Overall, three numbers (:data:`OVERALL_ROWS`):

* **navsafe micro** (``overall (navsafe micro)``): the mean over the tokens of all categories, as
  the paper's "Overall" column; ordinary tokens (:func:`navsafe.categories.is_ordinary`) are *not* included;
* **macro** (``overall (macro)``): the mean over categories of the category means (each category
  weighs the same, whatever its size);
* **all tokens** (``all tokens (micro)``): the mean over every token of the split, ordinary ones
  included (navtest's PDMS when the board is navtest).

Their intervals come from the same stratified resamples (micro: the token-weighted mean of the
resampled category means; macro: their plain mean).

:func:`paired_compare` compares two entries on the same tokens: per category the mean difference
``a - b`` of the per-token seed means, a paired bootstrap interval of it, and a two-sided paired
sign-flip permutation p-value (exact over all ``2**n`` sign patterns when that is no more than
``permutations``, else ``permutations`` random patterns, seed ``seed``, ``p = (1 + hits) /
(1 + permutations)``). A row is **unresolved** when its interval contains 0 or it has fewer than
``min_tokens`` (default 30) tokens: too few scenes to rank the two entries there.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import pandas as pd

from leaderboard.board import EntryRun
from navsafe.categories import is_ordinary, navsafe_categories
from navsafe.errors import NavsafeError
from navsafe.evaluate.results import DISPLAY_ORDER, SHORT_NAMES
from navsafe.evaluate.stats import (  # noqa: F401 - the shared core (navsafe.evaluate.stats), re-exported
    ALL_TOKENS,
    MACRO,
    MICRO,
    OVERALL_ROWS,
    category_codes,
    ordered_categories,
    overall_strata,
    overall_weights,
    percentile_interval,
    scores_by_token,
    sign_flip_p,
    stratified_bootstrap,
)

#: PDMS first, then the subscores in navsafe's one display order (NC, DAC, DDC, EP, TTC, C).
METRICS: tuple[str, ...] = ("pdms", *DISPLAY_ORDER)
#: NAVSIM v2's score, summarised for the entries whose every run has it (submitted with ``--score epdms``)
EPDMS_METRIC = "epdms"
SHORT: dict[str, str] = {**{m: SHORT_NAMES[m] for m in METRICS}, EPDMS_METRIC: "EPDMS"}
#: The ten navsafe categories (names as the world and the paper's Table 4 give them) -> codes, in
#: the paper's column order (navsafe.categories).
NAVSAFE_CODES: dict[str, str] = {c.name: c.code for c in navsafe_categories()}
SUMMARY_COLUMNS: tuple[str, ...] = ("entry", "seeds", "category", "metric", "mean", "std", "ci_low", "ci_high",
                                    "n_tokens")
COMPARE_COLUMNS: tuple[str, ...] = ("category", "n_tokens", "mean_a", "mean_b", "diff", "ci_low", "ci_high",
                                    "p_value", "unresolved", "reason")
#: Differences this small are rounding, not a difference (the unresolved rule's "contains 0").
_ZERO_TOL = 1e-12


@dataclass(frozen=True)
class StatsConfig:
    """How intervals and tests are drawn; stated in every report."""

    resamples: int = 2000  # bootstrap resamples
    permutations: int = 10000  # sign-flip permutations (exact enumeration below 2**n <= this)
    seed: int = 0
    level: float = 0.95  # interval coverage
    min_tokens: int = 30  # fewer tokens than this: a paired row is unresolved

    def __post_init__(self) -> None:
        if self.resamples < 1:
            raise NavsafeError(f"StatsConfig.resamples: must be >= 1, got {self.resamples}")
        if self.permutations < 1:
            raise NavsafeError(f"StatsConfig.permutations: must be >= 1, got {self.permutations}")
        if not 0.0 < self.level < 1.0:
            raise NavsafeError(f"StatsConfig.level: must be in (0, 1), got {self.level}")
        if self.min_tokens < 0:
            raise NavsafeError(f"StatsConfig.min_tokens: must be >= 0, got {self.min_tokens}")

    def describe(self) -> str:
        return (f"{100 * self.level:g} % percentile bootstrap over tokens (stratified by category), "
                f"{self.resamples} resamples, seed {self.seed}")


def in_category(category: str | None) -> bool:
    """Whether a category value names a navsafe category (not ordinary, an older spelling of it, or missing)."""
    return not is_ordinary(category)


def category_order(names: Iterable[str]) -> list[str]:
    """The navsafe categories in the paper's order, then any others by name."""
    return navsafe_categories().sort(names)


def category_code(name: str) -> str:
    """``RDBT`` ... for the ten navsafe names; any other category keeps its name."""
    return navsafe_categories().code_of(name)


def board_categories(categories: Mapping[str, str]) -> list[str]:
    """The ordered navsafe categories of a token -> category map."""
    return ordered_categories(categories)


def score_cube(runs: Sequence[EntryRun], tokens: Sequence[str] | None = None,
               metrics: Sequence[str] = METRICS) -> tuple[list[str], np.ndarray]:
    """``(tokens, cube)``: ``cube (n_tokens, n_seeds, n_metrics) float64`` of the runs' scores,
    invalid or missing tokens 0. ``tokens``: default the sorted union of the runs' tokens."""
    if not runs:
        raise NavsafeError("score_cube: no runs")
    frames = []
    for run in runs:
        try:
            scores = scores_by_token(run.results.assign(token=run.results["token"].astype(str))
                                     if "token" in run.results else run.results, metrics)
        except ValueError as exc:
            raise NavsafeError(f"{run.folder}: {exc}") from None
        frames.append(scores[list(metrics)])
    if tokens is None:
        tokens = sorted(set().union(*(f.index for f in frames)))
    tokens = list(tokens)
    cube = np.stack([f.reindex(tokens).to_numpy(np.float64) for f in frames], axis=1)
    return tokens, np.nan_to_num(cube, nan=0.0)


def strata_codes(tokens: Sequence[str], categories: Mapping[str, str], order: Sequence[str]) -> np.ndarray:
    """Per token the index of its category in ``order``; ``len(order)`` for ordinary tokens."""
    return category_codes(tokens, categories, order)


def _rows_for(seed_means: np.ndarray, boot: np.ndarray, counts: np.ndarray, order: Sequence[str],
              level: float) -> list[tuple[str, int, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
    """``(category, n, mean, std, lo, hi)`` per non-empty category and the three overall rows;
    ``seed_means (n_strata, n_seeds, M)``, ``boot (B, n_strata, M)``, ``counts (n_strata,)``."""
    n_seeds = seed_means.shape[1]

    def row(label: str, per_seed: np.ndarray, samples: np.ndarray, n: int):
        mean = per_seed.mean(axis=0)
        std = per_seed.std(axis=0, ddof=1) if n_seeds >= 2 else np.full_like(mean, np.nan)
        lo, hi = percentile_interval(samples, level)
        return label, int(n), mean, std, lo, hi

    rows = []
    for k in range(len(order)):
        if counts[k] > 0:
            rows.append(row(order[k], seed_means[k], boot[:, k], counts[k]))
    for label, strata, macro in overall_strata(counts, len(order)):
        w = overall_weights(counts, strata, macro)
        per_seed = np.tensordot(w, seed_means[strata], axes=(0, 0))  # (S, M)
        samples = np.tensordot(boot[:, strata], w, axes=(1, 0))  # (B, M)
        rows.append(row(label, per_seed, samples, int(counts[strata].sum())))
    return rows


def entry_summary(name: str, runs: Sequence[EntryRun], categories: Mapping[str, str],
                  order: Sequence[str] | None = None, config: StatsConfig = StatsConfig()) -> pd.DataFrame:
    """The long table of one entry (columns :data:`SUMMARY_COLUMNS`): one row per (category or
    overall row, metric), scores in [0, 1]. ``order``: the categories (default: those of the map)."""
    order = list(board_categories(categories) if order is None else order)
    metrics = METRICS + ((EPDMS_METRIC,) if all(EPDMS_METRIC in r.results.columns for r in runs) else ())
    tokens, cube = score_cube(runs, metrics=metrics)
    codes = strata_codes(tokens, categories, order)
    n_strata = len(order) + 1
    counts = np.bincount(codes, minlength=n_strata)
    sums = np.zeros((n_strata, cube.shape[1], cube.shape[2]))
    np.add.at(sums, codes, cube)
    with np.errstate(invalid="ignore", divide="ignore"):
        seed_means = sums / counts[:, None, None]
    boot = stratified_bootstrap(cube.mean(axis=1), codes, n_strata, config.resamples, config.seed)
    records = []
    for label, n, mean, std, lo, hi in _rows_for(seed_means, boot, counts, order, config.level):
        for j, metric in enumerate(metrics):
            records.append((name, len(runs), label, SHORT[metric], mean[j], std[j], lo[j], hi[j], n))
    return pd.DataFrame.from_records(records, columns=list(SUMMARY_COLUMNS))


def summarise(entries: Mapping[str, Sequence[EntryRun]], categories: Mapping[str, str],
              config: StatsConfig = StatsConfig()) -> pd.DataFrame:
    """:func:`entry_summary` of every entry, concatenated (same category order for all)."""
    order = board_categories(categories)
    frames = [entry_summary(name, runs, categories, order, config) for name, runs in entries.items() if runs]
    if not frames:
        return pd.DataFrame(columns=list(SUMMARY_COLUMNS))
    return pd.concat(frames, ignore_index=True)


def paired_compare(a_runs: Sequence[EntryRun], b_runs: Sequence[EntryRun], categories: Mapping[str, str],
                   metric: str = "pdms", config: StatsConfig = StatsConfig()) -> pd.DataFrame:
    """``a - b`` on the tokens both entries have (per-token seed means), per category and for the
    three overall rows (columns :data:`COMPARE_COLUMNS`, scores in [0, 1]): the mean difference, a
    paired bootstrap interval (tokens resampled within categories), a sign-flip p-value and the
    ``unresolved`` flag (interval contains 0, or fewer than ``config.min_tokens`` tokens)."""
    if metric not in METRICS:
        raise NavsafeError(f"paired_compare: unknown metric {metric!r}; one of {', '.join(METRICS)}")
    a_tokens, _ = score_cube(a_runs, metrics=(metric,))
    b_tokens, _ = score_cube(b_runs, metrics=(metric,))
    tokens = sorted(set(a_tokens) & set(b_tokens))
    if not tokens:
        raise NavsafeError("paired_compare: the two entries share no token")
    _, a = score_cube(a_runs, tokens, metrics=(metric,))
    _, b = score_cube(b_runs, tokens, metrics=(metric,))
    a, b = a.mean(axis=1)[:, 0], b.mean(axis=1)[:, 0]
    x = a - b
    order = board_categories(categories)
    codes = strata_codes(tokens, categories, order)
    n_strata = len(order) + 1
    counts = np.bincount(codes, minlength=n_strata)
    boot = stratified_bootstrap(np.stack([x, a, b], axis=1), codes, n_strata, config.resamples, config.seed)
    cats = [k for k in range(len(order)) if counts[k] > 0]
    everything = [k for k in range(n_strata) if counts[k] > 0]
    records = []

    def add(label: str, strata: list[int], macro: bool) -> None:
        mask = np.isin(codes, strata)
        n = int(mask.sum())
        if macro:
            w_strata = np.full(len(strata), 1.0 / len(strata))
            w_tok = 1.0 / (len(strata) * counts[codes[mask]])
        else:
            w_strata = counts[strata] / n
            w_tok = np.full(n, 1.0 / n)
        samples = np.tensordot(boot[:, strata, 0], w_strata, axes=(1, 0))
        lo, hi = percentile_interval(samples, config.level)
        diff = float(w_tok @ x[mask])
        p = sign_flip_p(x[mask], w_tok, config.permutations, config.seed)
        reasons = []
        if n < config.min_tokens:
            reasons.append(f"{n} < {config.min_tokens} tokens")
        if lo <= _ZERO_TOL and hi >= -_ZERO_TOL:  # tolerance: seed means summed in another order differ by ~1e-17
            reasons.append("interval contains 0")
        records.append((label, n, float(w_tok @ a[mask]), float(w_tok @ b[mask]), diff, float(lo), float(hi), p,
                        bool(reasons), "; ".join(reasons)))

    for k in cats:
        add(order[k], [k], macro=False)
    if cats:
        add(MICRO, cats, macro=False)
        add(MACRO, cats, macro=True)
    add(ALL_TOKENS, everything, macro=False)
    return pd.DataFrame.from_records(records, columns=list(COMPARE_COLUMNS))
