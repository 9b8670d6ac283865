"""Failure identification from a planner's uncertainty (seed paper Table 3, supp. Table 8).

A *failure* is a token where the base planner scores PDMS 0. An uncertainty above a threshold
flags a token as a possible failure; per measure: the true-positive rate (flagged failures /
failures) and the accuracy (right flags and right non-flags / tokens) at the paper's threshold
(0.5 ln 5 for the 5-way entropies; the full 100-way entropy is reported at 0.8 too, as the paper
does), with the "Select All" and "Select None" rows, and beyond the paper the ROC curve and the
AUROC of each measure (threshold-free). KL has no threshold that transfers between models and
datasets (the paper's 1500 is for its model): it is reported at the threshold that flags as many
tokens as Cluster Entropy does at 0.5 ln 5 (no failure label is used to pick it), and by AUROC.

Input: a ``navsafe eval`` run of the base planner (``hydra``) whose results hold
``agent_uncertainty_<measure>`` columns (the agent records all four when its checkpoint has the
vocabulary average).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from navsafe.errors import NavsafeError
from navsafe.evaluate.stats import FAILURE_DEFINITIONS, auroc, failures, precision_recall, roc

MEASURE_NAMES = {"evidential": "Evidential", "kl": "KL Divergence", "full": "Full Entropy", "semantic": "Semantic Entropy",
                 "cluster": "Cluster Entropy"}
#: evidential (regression planners): the middle of supp. Table 8's sweep, where epistemic = aleatoric variance
PAPER_THRESHOLDS = {"full": 0.8, "semantic": 0.8, "cluster": 0.8, "evidential": 0.5}


class FailureError(NavsafeError):
    """A run that cannot be analysed (no uncertainty columns, no tokens); the message says which."""


def failure_table(results: pd.DataFrame, definition: str = "pdms0") -> pd.DataFrame:
    """The Table 3 rows for a run: ``method, threshold, TPR, accuracy, flagged, AUROC, AP`` (percent;
    AP the average precision), failures by ``definition`` (``navsafe.evaluate.stats.
    FAILURE_DEFINITIONS``: PDMS = 0, the paper's, or below 0.5 or 0.8)."""
    cols = {m: f"agent_uncertainty_{m}" for m in MEASURE_NAMES if f"agent_uncertainty_{m}" in results}
    if not cols:
        raise FailureError("the run's results hold no agent_uncertainty_<measure> columns: evaluate the base "
                           "planner with a checkpoint that has vocab_average.npy (or --agent-arg targets=DIR)")
    df = results[results["valid"]].copy() if "valid" in results else results.copy()
    if df.empty:
        raise FailureError("the run holds no valid tokens")
    failure = failures(df["pdms"].to_numpy(), definition)
    n = len(df)
    rows = [
        {"method": "Select None", "threshold": np.nan, "TPR": 0.0, "accuracy": 100.0 * (~failure).mean(),
         "flagged": 0.0, "AUROC": np.nan, "AP": np.nan},
        {"method": "Select All", "threshold": np.nan, "TPR": 100.0 if failure.any() else np.nan,
         "accuracy": 100.0 * failure.mean(), "flagged": 100.0, "AUROC": np.nan,
         "AP": 100.0 * failure.mean() if failure.any() else np.nan},
    ]
    cluster_rate = None
    if "cluster" in cols:
        cluster_rate = float((df[cols["cluster"]].to_numpy() > PAPER_THRESHOLDS["cluster"]).mean())
    for m in ("evidential", "kl", "full", "semantic", "cluster"):
        if m not in cols:
            continue
        u = df[cols[m]].to_numpy(dtype=np.float64)
        if m == "kl":
            if cluster_rate is None:
                t = float(np.quantile(u, 0.5))
            else:
                t = float(np.quantile(u, 1.0 - cluster_rate)) if cluster_rate > 0 else float(u.max())
        else:
            t = PAPER_THRESHOLDS[m]
        flag = u > t
        rows.append({"method": MEASURE_NAMES[m], "threshold": t,
                     "TPR": 100.0 * (flag & failure).sum() / failure.sum() if failure.any() else np.nan,
                     "accuracy": 100.0 * ((flag == failure).sum() / n), "flagged": 100.0 * flag.mean(),
                     "AUROC": 100.0 * auroc(u, failure), "AP": 100.0 * precision_recall(u, failure)[2]})
    table = pd.DataFrame(rows)
    table.attrs.update(n_tokens=n, n_failures=int(failure.sum()), definition=definition)
    return table


def to_markdown(table: pd.DataFrame, label: str | None = None) -> str:
    lines = []
    if label:
        lines.append(f"_{label}_\n")
    what = FAILURE_DEFINITIONS[table.attrs.get("definition", "pdms0")][0]
    lines.append(f"Failures ({what}) among {table.attrs.get('n_tokens')} tokens: {table.attrs.get('n_failures')}. "
                 "TPR, accuracy, share flagged, AUROC and average precision (AP) in percent; KL's threshold "
                 "flags as many tokens as Cluster Entropy at 0.5 ln 5.\n")
    lines.append("| method | threshold | TPR | accuracy | flagged | AUROC | AP |")
    lines.append("|---|---|---|---|---|---|---|")
    for _, r in table.iterrows():
        def f(v, d=1):
            return "-" if pd.isna(v) else f"{v:.{d}f}"
        lines.append(f"| {r['method']} | {f(r['threshold'], 3)} | {f(r['TPR'])} | {f(r['accuracy'])} | "
                     f"{f(r['flagged'])} | {f(r['AUROC'])} | {f(r.get('AP', np.nan))} |")
    return "\n".join(lines) + "\n"


def draw_failures(results: pd.DataFrame, out_dir: str | Path, label: str | None = None,
                  definition: str = "pdms0") -> list[Path]:
    """``roc.png`` (ROC per measure) and ``uncertainty_hist.png`` (failures vs successes per measure)."""
    from centaur.plots import _figure, save_figure

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    df = results[results["valid"]] if "valid" in results else results
    failure = failures(df["pdms"].to_numpy(), definition)
    measures = [m for m in ("cluster", "semantic", "full", "kl", "evidential") if f"agent_uncertainty_{m}" in df]
    plt, fig = _figure(5.5, 5.0)
    ax = fig.add_subplot(1, 1, 1)
    for m in measures:
        u = df[f"agent_uncertainty_{m}"].to_numpy(dtype=np.float64)
        fpr, tpr, _ = roc(u, failure)
        ax.plot(fpr, tpr, label=f"{MEASURE_NAMES[m]} (AUROC {100 * auroc(u, failure):.1f})")
    ax.plot([0, 1], [0, 1], color="grey", linestyle=":", linewidth=0.8)
    ax.set_xlabel("false-positive rate")
    ax.set_ylabel("true-positive rate (failures flagged)")
    ax.set_title((label + "\n" if label else "") + f"failure identification ({FAILURE_DEFINITIONS[definition][0]}): "
                 f"{failure.sum()} failures / {len(df)}", fontsize=8)
    ax.legend(fontsize=7, loc="lower right")
    roc_path = save_figure(plt, fig, out_dir / "roc.png")
    plt, fig = _figure(4.0 * max(1, len(measures)), 3.6)
    for i, m in enumerate(measures):
        ax = fig.add_subplot(1, len(measures), i + 1)
        u = df[f"agent_uncertainty_{m}"].to_numpy(dtype=np.float64)
        bins = np.linspace(u.min(), u.max() + 1e-9, 30)
        if (~failure).any():
            ax.hist(u[~failure], bins=bins, alpha=0.6, density=True, label=f"successes ({(~failure).sum()})")
        if failure.any():
            ax.hist(u[failure], bins=bins, alpha=0.6, density=True, label=f"failures ({failure.sum()})")
        if m in PAPER_THRESHOLDS:
            ax.axvline(PAPER_THRESHOLDS[m], color="black", linestyle="--", linewidth=0.8, label="0.8 = 0.5 ln 5")
        ax.set_xlabel(MEASURE_NAMES[m])
        ax.legend(fontsize=6)
    hist = save_figure(plt, fig, out_dir / "uncertainty_hist.png")
    return [roc_path, hist]


def analyse_run(run_dir: str | Path, out_dir: str | Path,
                definitions: tuple[str, ...] = tuple(FAILURE_DEFINITIONS)) -> tuple[pd.DataFrame, list[Path]]:
    """Table 3 for the run in ``run_dir``, once per failure definition (the first, by default the
    paper's PDMS = 0, is returned and drawn): writes ``failures.md`` (a table per definition),
    ``failures.csv`` (every row, with its ``definition``) and the pictures."""

    from navsafe.evaluate.results import MANIFEST, read_results
    from navsafe.user_files import read_json

    results = read_results(run_dir)
    manifest = Path(run_dir) / MANIFEST
    label = read_json(manifest, "run manifest").get("data_label") if manifest.is_file() else None
    tables = [failure_table(results, d) for d in definitions]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "failures.md").write_text("\n".join(to_markdown(t, label if i == 0 else None)
                                                   for i, t in enumerate(tables)))
    pd.concat([t.assign(definition=d) for t, d in zip(tables, definitions)]).to_csv(out_dir / "failures.csv",
                                                                                    index=False)
    return tables[0], [out_dir / "failures.md", out_dir / "failures.csv",
                       *draw_failures(results, out_dir, label, definitions[0])]


#: supp. Table 8's thresholds for the 5-way entropies
SWEEP = (0.2, 0.5, 0.8, 1.1, 1.4)


#: supp. Table 8's thresholds for TransFuser's evidential uncertainty (centaur.evidential, in (0, 1))
EVIDENTIAL_SWEEP = (0.1, 0.3, 0.5, 0.7, 0.9)


def threshold_sweep(results: pd.DataFrame, thresholds: tuple[float, ...] = SWEEP,
                    measures: tuple[str, ...] = ("semantic", "cluster"), definition: str = "pdms0") -> pd.DataFrame:
    """Supp. Table 8: TPR, accuracy and share flagged of each measure (default the 5-way
    entropies) at several thresholds."""
    df = results[results["valid"]] if "valid" in results else results
    failure = failures(df["pdms"].to_numpy(), definition)
    rows = []
    for m in measures:
        col = f"agent_uncertainty_{m}"
        if col not in df:
            continue
        u = df[col].to_numpy(dtype=np.float64)
        for t in thresholds:
            flag = u > t
            rows.append({"method": MEASURE_NAMES[m], "threshold": t,
                         "TPR": 100.0 * (flag & failure).sum() / failure.sum() if failure.any() else np.nan,
                         "accuracy": 100.0 * (flag == failure).mean(), "flagged": 100.0 * flag.mean()})
    return pd.DataFrame(rows)
