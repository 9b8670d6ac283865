"""Public builders of the reproduce report's tables: each takes the runs' scores
``results[row name][seed] -> DataFrame`` (indexed by token, invalid tokens 0: :func:`scores`) and
returns Markdown lines, beside the paper's numbers (:mod:`centaur.paper`). Statistics come from
:mod:`navsafe.evaluate.stats` (by-log intervals, per-category means)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from centaur.paper import (
    CATEGORY_CODES,
    COLS,
    LTF,
    MEASURE_ROWS,
    PAPER_T1,
    PAPER_T2,
    PAPER_T2_REGRESSION,
    PAPER_T3,
    PAPER_T4,
    PAPER_T4_COUNTS,
    PAPER_T4_REGRESSION,
    PAPER_T5,
    PAPER_T6,
    PAPER_T6_REGRESSION,
    PAPER_T6_VARIANTS,
    PAPER_T8_REGRESSION,
    RESULT_COL,
    TF,
    TF_SE,
)
from navsafe.categories import ORDINARY


def scores(df: pd.DataFrame) -> pd.DataFrame:
    """Invalid tokens score 0 on every column (``navsafe.evaluate.stats.scores_by_token``)."""
    from navsafe.evaluate.stats import scores_by_token

    return scores_by_token(df)


def mean_row(per_seed: dict[int | None, pd.DataFrame]) -> tuple[np.ndarray, np.ndarray]:
    vals = np.array([[df[RESULT_COL[c]].mean() * 100 for c in COLS] for df in per_seed.values()])
    return vals.mean(axis=0), vals.std(axis=0, ddof=1) if len(vals) > 1 else np.full(len(COLS), np.nan)


def table1(results, cfg) -> list[str]:
    base = results["Hydra (base)"]
    lines = ["\n## Table 1: deployment strategies and uncertainty measures (filtered navtest)\n",
             "| row | " + " | ".join(COLS) + " | PDMS - base [95 % CI] | paper PDMS | paper EP |",
             "|---" * (len(COLS) + 4) + "|"]
    order = ["Hydra (base)"] + [f"Fallback, {n}" for _, n, _ in MEASURE_ROWS] + \
            ["TTT, KL Divergence", "TTT, Full Entropy", "Hydra-SE (TTT, Semantic Entropy)",
             "Centaur (TTT, Cluster Entropy)", "Human"]
    for name in order:
        if name not in results:
            continue
        mean, _ = mean_row(results[name])
        if name in ("Hydra (base)", "Human"):
            ci = "-"
        else:
            d, lo, hi, k = pooled_diff(results[name], base, cfg.bootstrap)
            ci = f"{100 * d:+.1f} [{100 * lo:+.1f}, {100 * hi:+.1f}] ({k} seed{'s' if k > 1 else ''})"
        paper = PAPER_T1.get(name)
        lines.append(f"| {name} | " + " | ".join(f"{v:.1f}" for v in mean) + f" | {ci} | "
                     f"{'-' if paper is None else paper[5]} | {'-' if paper is None else paper[2]} |")
    return lines


def table2(results, cfg) -> list[str]:
    lines = [f"\n## Table 2: mean +- std over seeds ({len(cfg.seeds)})\n",
             "| row | " + " | ".join(COLS) + " | paper PDMS |", "|---" * (len(COLS) + 2) + "|"]
    paper = {**PAPER_T2, **PAPER_T2_REGRESSION}
    for name in ("Centaur (TTT, Cluster Entropy)", "Hydra-SE (TTT, Semantic Entropy)", "Hydra (base)", TF_SE, TF, LTF,
                 "Ego Status MLP"):
        if name not in results:
            continue
        mean, std = mean_row(results[name])
        cells = [f"{m:.2f}" + ("" if np.isnan(s) else f" +- {s:.2f}") for m, s in zip(mean, std)]
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {paper.get(name, '-')} |")
    if len(cfg.seeds) < 2:
        lines.append("\nOne seed: no std (run with `--seeds 3`).")
    return lines


def table3(results, cfg, kl_t, out: Path) -> list[str]:
    from centaur.failures import draw_failures, failure_table, threshold_sweep

    base = results["Hydra (base)"][cfg.seeds[0]].reset_index()
    table = failure_table(base)
    # KL at the train-derived threshold instead of failure_table's matched rate on this split
    kl = base["agent_uncertainty_kl"].to_numpy()
    fail = base["pdms"].to_numpy() == 0.0
    flag = kl > kl_t
    i = table.index[table["method"] == "KL Divergence"]
    if len(i):
        table.loc[i, ["threshold", "TPR", "accuracy", "flagged"]] = [
            kl_t, 100.0 * (flag & fail).sum() / max(1, fail.sum()), 100.0 * (flag == fail).mean(), 100.0 * flag.mean()]
    draw_failures(base, out, None)
    lines = [f"\n## Table 3: failure identification (base planner, seed {cfg.seeds[0]}; failures = PDMS 0: "
             f"{int(fail.sum())} of {len(base)})\n",
             "| uncertainty | threshold | TPR | accuracy | flagged | AUROC | paper threshold | paper TPR | paper acc. |",
             "|---|---|---|---|---|---|---|---|---|"]
    for _, r in table.iterrows():
        p = PAPER_T3.get(r["method"], (None, None, None))

        def f(v, d=1):
            return "-" if v is None or pd.isna(v) else f"{v:.{d}f}"
        lines.append(f"| {r['method']} | {f(r['threshold'], 3)} | {f(r['TPR'])} | {f(r['accuracy'])} | "
                     f"{f(r['flagged'])} | {f(r['AUROC'])} | {f(p[0], 1)} | {f(p[1])} | {f(p[2])} |")
    paper8 = {("Semantic Entropy", 0.2): (75.2, 61.9), ("Semantic Entropy", 0.5): (73.3, 62.4),
              ("Semantic Entropy", 0.8): (62.5, 72.2), ("Semantic Entropy", 1.1): (41.7, 73.2),
              ("Semantic Entropy", 1.4): (10.9, 82.5)}
    lines += ["\n### Supp. Table 8: thresholds\n", "| uncertainty | threshold | TPR | accuracy | flagged | paper TPR | "
              "paper acc. |", "|---|---|---|---|---|---|---|"]
    for _, r in threshold_sweep(base).iterrows():
        p = paper8.get((r["method"], r["threshold"]), ("-", "-"))
        lines.append(f"| {r['method']} | {r['threshold']:.1f} | {r['TPR']:.1f} | {r['accuracy']:.1f} | "
                     f"{r['flagged']:.1f} | {p[0]} | {p[1]} |")
    lines.append("\n![ROC](roc.png) ![uncertainty histograms](uncertainty_hist.png)")
    return lines


def category_pdms(df: pd.DataFrame, categories: dict[str, str], cats: list[str]) -> list[float]:
    """Percent PDMS of one run per category of ``cats`` (NaN where it has no token), then the
    category tokens (navsafe micro), then the ordinary ones (``navsafe.evaluate.stats``)."""
    from navsafe.evaluate import stats

    codes = stats.category_codes([str(t) for t in df.index], categories, cats)
    got = {label: 100 * float(mean[0]) for label, _, mean in
           stats.category_means(df[["pdms"]].to_numpy(), codes, cats, ordinary=ORDINARY)}
    return [got.get(k, np.nan) for k in (*cats, stats.MICRO, ORDINARY)]


def table4(results, cfg, categories) -> list[str]:
    cats = list(CATEGORY_CODES)
    cat_of = pd.Series(categories or {})
    lines = ["\n## Table 4: navsafe categories (PDMS; Overall = the category tokens)\n",
             "| row | " + " | ".join(CATEGORY_CODES[c] for c in cats) + " | Overall | ordinary |",
             "|---" * (len(cats) + 3) + "|"]
    any_df = next(iter(results["Human"].values()))
    cat = cat_of.reindex(any_df.index).fillna(ORDINARY)
    lines.append("| Num. scenarios (ours) | " + " | ".join(str(int((cat == c).sum())) for c in cats)
                 + f" | {int(cat.isin(cats).sum())} | {int((cat == ORDINARY).sum())} |")
    lines.append("| Num. scenarios (paper) | " + " | ".join(map(str, PAPER_T4_COUNTS)) + " | - |")
    paper4 = {**PAPER_T4, **PAPER_T4_REGRESSION}
    for name in ("Constant velocity", "Ego Status MLP", LTF, TF, TF_SE, "Hydra (base)", "Hydra-SE (TTT, Semantic Entropy)",
                 "Centaur (TTT, Cluster Entropy)", "PDM-Closed (privileged)", "Human"):
        if name not in results:
            continue
        v = np.array([category_pdms(df, categories or {}, cats) for df in results[name].values()])
        m = v.mean(axis=0)
        cells = ["-" if np.isnan(x) else f"{x:.1f}" for x in m]
        if len(v) > 1:
            s = v.std(axis=0, ddof=1)
            cells = ["-" if np.isnan(x) else f"{x:.1f} +- {y:.1f}" for x, y in zip(m, s)]
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
        if name in paper4:
            lines.append(f"| _{name}, paper_ | " + " | ".join(f"_{x}_" for x in paper4[name]) + " | - |")
    return lines


def supp_table7(results, cfg) -> list[str]:
    s = cfg.seeds[0]
    lines = ["\n## Supp. Table 7: Ablations on navtest (frames, SVD, selective, asynchronous; latency on this CPU, "
             "1 torch thread)\n",
             "| row | " + " | ".join(COLS) + " | latency ms (median) | x base | amortised ms (strict) | x base | "
             "TTT steps % | paper PDMS | paper latency ms (amortised) |",
             "|---" * (len(COLS) + 8) + "|"]
    def median_latency(name: str) -> float | None:
        df = results.get(name, {}).get(s)
        return None if df is None or "agent_latency_ms" not in df else float(df["agent_latency_ms"].median())

    # each row against its own family's base planner: the TransFuser block against TransFuser
    bases = {"hydra": median_latency("Hydra (base)"), "regression": median_latency(TF)}
    for name, per_seed in results.items():
        if s not in per_seed or name in ("Human", "Constant velocity", "PDM-Closed (privileged)", "Ego Status MLP", LTF):
            continue
        df = per_seed[s]
        mean = [df[RESULT_COL[c]].mean() * 100 for c in COLS]
        lat = float(df["agent_latency_ms"].median()) if "agent_latency_ms" in df else float("nan")  # replayed: none
        base_lat = bases["regression" if name.startswith("TransFuser") else "hydra"]
        steps = 100.0 * df["agent_ttt_step"].mean() if "agent_ttt_step" in df else float("nan")
        p = {**PAPER_T6, **PAPER_T6_REGRESSION}.get(name, (PAPER_T6_VARIANTS.get(name), None))
        ratio = lat / base_lat if base_lat else float("nan")
        amort = "-"
        amort_ratio = "-"
        if "strict" in name and "agent_ttt_wait_ms" in df and df["agent_ttt_wait_ms"].notna().any():
            a = float((df["agent_latency_ms"] - df["agent_ttt_wait_ms"].fillna(0.0)).median())
            amort, amort_ratio = f"{a:.1f}", f"{a / base_lat:.2f}" if base_lat else "-"
        lat_s, ratio_s = ("-", "-") if np.isnan(lat) else (f"{lat:.1f}", f"{ratio:.2f}")
        lines.append(f"| {name} | " + " | ".join(f"{v:.1f}" for v in mean) + f" | {lat_s} | {ratio_s} | "
                     f"{amort} | {amort_ratio} | "
                     f"{'-' if np.isnan(steps) else f'{steps:.0f}'} | {p[0] if p[0] is not None else '-'} | "
                     f"{p[1] if p[1] is not None else '-'} |")
    lines.append("\nLatency: the agent's own time per token (features of the current frame, forward, uncertainty, "
                 "TTT step), without decoding the history frames' sensors, which a deployed planner did at their own "
                 "time steps (recorded apart as agent_history_features_ms), nor the record-only work after the plan "
                 "(agent_ttt_diagnostic_ms). Amortised (strict rows only, as the paper's): minus the time the current "
                 "frame waited for the history frames' gradients (agent_ttt_wait_ms), which need only past frames and "
                 "so are computed between frames when deployed. Fallback rows without a latency replay the base run's "
                 "choices and uncertainties (the same trajectories as running them; Cluster Entropy's fallback is run "
                 "and timed)." + (
                     " The Centaur rows (F, selective, SVD, strict, asynchronous) vary Centaur (Cluster Entropy) where "
                     "the paper varies Hydra-SE; its Hydra-SE^F numbers are quoted beside them." if "Hydra (base)" in
                     results else ""))
    if TF in results:
        lines.append("\nThe TransFuser block is timed against TransFuser (features + forward); its TTT rows plan with "
                     "all four frames' perception and one gradient step (no asynchronous variant), its fallback rows "
                     "add the deciding uncertainty (16 draws from the NIG for Semantic Entropy).")
    return lines


def pooled_diff(a: dict[int | None, pd.DataFrame], b: dict[int | None, pd.DataFrame], n: int,
                 col: str = "pdms") -> tuple[float, float, float, int]:
    """Paired difference ``a - b`` of ``col`` over the seeds both have (paired by token and seed:
    per token the mean over seeds), its mean and by-log percentile-bootstrap 95 % interval
    (``navsafe.evaluate.stats.paired_difference``: whole logs resampled, since a clip's frames
    are not independent); and the number of seeds."""
    from navsafe.evaluate.stats import paired_difference

    seeds = [s for s in a if s in b]
    ref = a[seeds[0]]
    d_a = np.stack([a[s][col].reindex(ref.index).to_numpy() for s in seeds])
    d_b = np.stack([b[s][col].reindex(ref.index).to_numpy() for s in seeds])
    logs = ref["log_name"].astype(str).tolist() if "log_name" in ref else [str(t) for t in ref.index]
    iv = paired_difference(d_a, d_b, logs, resamples=n)
    return iv.mean, iv.low, iv.high, len(seeds)


def supp_table6(results, cfg) -> list[str]:
    """Supp. Table 6's regression rows, and the paired differences the report asks for."""
    lines = [f"\n## Supp. Table 6: NAVSIM v1.0 comparison to state-of-the-art (here TransFuser and TransFuser-SE, "
             f"mean over {len(cfg.seeds)} seed(s))\n",
             "| row | " + " | ".join(COLS) + " | paper (NAVSIM v1.0, one seed) |", "|---" * (len(COLS) + 2) + "|"]
    for name in (TF, LTF, TF_SE):
        if name in results:
            mean, _ = mean_row(results[name])
            paper = PAPER_T5.get(name)
            lines.append(f"| {name} | " + " | ".join(f"{v:.1f}" for v in mean) + " | "
                         + ("-" if paper is None else ", ".join(f"{c} {v}" for c, v in zip(COLS, paper))) + " |")
    lines += ["\nPaired PDMS differences over the same test tokens (per token the mean over the seeds both rows "
              "have; percentile bootstrap over logs, 95 %):\n", "| difference | PDMS points [95 % CI] | seeds | paper |",
              "|---|---|---|---|"]
    pairs = ((TF_SE, TF, "+2.3 (supp. Table 6)"), (TF, LTF, "+0.36 (Table 2)"), ("Hydra (base)", TF, "+6.9 (supp. Table 7)"),
             ("TransFuser, TTT, Evidential", TF, "+0.8 (supp. Table 7)"))
    for a, b, paper in pairs:
        if a in results and b in results:
            m, lo, hi, k = pooled_diff(results[a], results[b], cfg.bootstrap)
            lines.append(f"| {a} - {b} | {100 * m:+.2f} [{100 * lo:+.2f}, {100 * hi:+.2f}] | {k} | {paper} |")
    return lines


def table8_regression(results, cfg, out: Path) -> list[str]:
    """Supp. Table 8's TransFuser rows: evidential uncertainty at 0.1-0.9, Semantic Entropy at 0.8."""
    from centaur.failures import EVIDENTIAL_SWEEP, threshold_sweep

    s0 = cfg.seeds[0]
    base = results[TF][s0].reset_index()
    fail = base["pdms"].to_numpy() == 0.0
    sweep = pd.concat([threshold_sweep(base, EVIDENTIAL_SWEEP, ("evidential",)),
                       threshold_sweep(base, (0.8,), ("semantic",))], ignore_index=True)
    lines = [f"\n## Supp. Table 8: Failure identification for TransFuser (seed {s0}; failures = PDMS 0: "
             f"{int(fail.sum())} of {len(base)})\n",
             "| uncertainty | threshold | TPR | accuracy | flagged | paper TPR | paper acc. |", "|---|---|---|---|---|---|---|"]
    for _, r in sweep.iterrows():
        p = PAPER_T8_REGRESSION.get((r["method"], round(float(r["threshold"]), 1)), ("-", "-"))
        lines.append(f"| {r['method']} | {r['threshold']:.1f} | {r['TPR']:.1f} | {r['accuracy']:.1f} | "
                     f"{r['flagged']:.1f} | {p[0]} | {p[1]} |")
    for name, flag in (("Select All", np.ones_like(fail)), ("Select None", np.zeros_like(fail))):
        p = PAPER_T8_REGRESSION[(name, None)]
        tpr = 100.0 * (flag & fail).sum() / max(1, fail.sum())
        lines.append(f"| {name} | - | {tpr:.1f} | {100.0 * (flag == fail).mean():.1f} | {100.0 * flag.mean():.1f} | "
                     f"{p[0]} | {p[1]} |")
    lines.append("\nEvidential uncertainty: the mean over the 24 regressed scalars of 1 / (1 + upsilon), the epistemic "
                 "share of the predictive variance (docs/centaur.md); the thresholds are the paper's, not tuned here.")
    return lines


def figures(cfg, results, out: Path, checkpoint: Path, test_filter: str | None, n: int = 3) -> list[str]:
    """Fig. 4 for the tokens where TTT changed the choice and the PDMS most (seed 0)."""
    from centaur.agents import CentaurAgent
    from centaur.explain import draw_ttt_effect, ttt_effect
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter

    s0 = cfg.seeds[0]
    cen, base = results["Centaur (TTT, Cluster Entropy)"][s0], results["Hydra (base)"][s0]
    delta = (cen["pdms"] - base["pdms"].reindex(cen.index)).abs()
    if "agent_choice" in cen and "agent_choice" in base:  # the runs' own choices (TTT records no base choice)
        changed = cen["agent_choice"] != base["agent_choice"].reindex(cen.index)
    else:
        changed = cen.get("agent_ttt_changed_choice", pd.Series(0.0, index=cen.index)) == 1.0
    pick = delta[changed].sort_values(ascending=False).index[:n].tolist()
    lines = [f"\n## Fig. 4 style: where TTT changed the choice most (seed {s0})\n",
             f"TTT changed the chosen trajectory on {int(changed.sum())} of {len(cen)} tokens; PDMS went up on "
             f"{int(((cen['pdms'] - base['pdms'].reindex(cen.index)) > 0).sum())} and down on "
             f"{int(((cen['pdms'] - base['pdms'].reindex(cen.index)) < 0).sum())}.\n"]
    if not pick:
        return lines
    agent = CentaurAgent(checkpoint=str(checkpoint), threads="1")
    agent.initialize()
    loader = SceneLoader(cfg.data_root, "test", read_scene_filter(test_filter) if test_filter else None,
                         sensor_config=agent.get_sensor_config())
    for token in pick:
        e = ttt_effect(agent, loader.agent_input(token), token)
        name = f"fig4_{token}.png"
        draw_ttt_effect(e, out / name, note=f"PDMS {base.loc[token, 'pdms']:.2f} (Hydra) -> {cen.loc[token, 'pdms']:.2f} "
                                           "(Centaur)")
        lines.append(f"![{token}]({name})")
    return lines


def gap_table(gap: dict) -> list[str]:
    """The base planner's top-1 PDMS on train, validation and test per seed (:func:`centaur.gap.pick_pdms`)."""
    if not gap:
        return []
    lines = ["\n### The base planner's train / validation / test gap (top-1 PDMS)\n",
             "Train and validation: the true PDMS of the pick, looked up in the targets (validation: at the epoch "
             "early stopping kept); test: the Hydra (base) run.\n",
             "| seed | train | validation | test | train - test | kept epoch (of run) |", "|---|---|---|---|---|---|"]

    def f(v):
        return "-" if v is None else f"{100 * v:.1f}"

    for s, g in gap.items():
        diff = "-" if g.get("test") is None or g.get("train") is None else f"{100 * (g['train'] - g['test']):+.1f}"
        epoch = "-" if g.get("epoch") is None else f"{g['epoch']} ({g.get('epochs_run')})"
        lines.append(f"| {s} | {f(g.get('train'))} | {f(g.get('val'))} | {f(g.get('test'))} | {diff} | {epoch} |")
    return lines
