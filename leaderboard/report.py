"""Per-category leaderboard reports: the paper's Table 4 layout in Markdown, CSV, LaTeX and HTML.

:func:`build_report` computes the statistics of a :class:`~leaderboard.board.Board`
(:mod:`leaderboard.stats`); :func:`write_report` writes ``report.md``, ``report.csv``,
``report.tex`` and ``report.html`` (one self-contained file: plots and gallery embedded), the plots
under ``plots/`` and the failure gallery under ``gallery/``. :func:`compare_report` writes the
paired comparison of two entries.

Layout (as the paper's Table 4): categories as columns (codes RDBT ... YLD for the ten navsafe
names, other categories by name), a **Num. Scenarios** row, one row per entry sorted by navsafe
micro PDMS (best first), the ``human`` entry last as the upper bound (not ranked), and three
overall columns: ``Overall (micro)`` (the paper's overall: all category tokens), ``Overall
(macro)`` (mean of the category means) and ``All tokens`` (micro over every token, ordinary ones
included). Cells: mean x100 with one decimal, ``± std`` over seeds with two seeds or more; the
95 % bootstrap intervals come in a second table (in HTML, under each number and as its tooltip).
Stale entries are listed apart with their reason and never ranked.
"""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from leaderboard.board import Board, EntryRun
from leaderboard.gallery import Gallery, failure_gallery
from leaderboard.stats import (
    ALL_TOKENS,
    MACRO,
    MICRO,
    NAVSAFE_CODES,
    OVERALL_ROWS,
    StatsConfig,
    board_categories,
    category_code,
    in_category,
    paired_compare,
    score_cube,
    summarise,
)
from navsafe.errors import NavsafeError, NotFoundError
from navsafe.safe_text import md_cell

__all__ = ["Report", "Table", "build_report", "write_report", "compare_report", "failure_gallery",
           "read_report_csv"]

FORMATS = ("md", "csv", "tex", "html")
OVERALL_LABELS = {MICRO: "Overall (micro)", MACRO: "Overall (macro)", ALL_TOKENS: "All tokens"}
OVERALL_TITLES = {
    MICRO: "navsafe micro: mean over the tokens of all categories (the paper's Overall); ordinary tokens excluded",
    MACRO: "macro: mean over categories of the category means",
    ALL_TOKENS: "all tokens micro: mean over every token of the split, ordinary tokens included",
}
SUBSCORE_TABLES: tuple[str, ...] = ("NC", "DAC", "DDC", "EP", "TTC", "C")  # navsafe's display order
OVERALL_METRICS: tuple[str, ...] = ("NC", "DAC", "DDC", "EP", "TTC", "C", "PDMS")
HUMAN_NAMES = ("human", "human_trajectory", "human trajectory")
STALE_NOTE = "stale: scored on another split or scorer version; not ranked"


@dataclass(frozen=True)
class StaleEntry:
    name: str
    seeds: tuple[int, ...]
    reason: str


@dataclass(frozen=True)
class Cell:
    """One table cell: its text, the number it sorts by, and (for scores) the interval as text."""

    text: str
    value: float | None = None
    ci: str | None = None
    best: bool = False


@dataclass(frozen=True)
class Table:
    """A format-neutral table: ``columns`` labels (with ``titles`` for tooltips / legends), fixed
    ``head`` rows (Num. Scenarios), ranked ``body`` rows and ``foot`` rows (the human bound)."""

    key: str
    title: str
    columns: list[str]
    titles: list[str]
    head: list[list[Cell]]
    body: list[list[Cell]]
    foot: list[list[Cell]]
    note: str = ""


@dataclass
class Report:
    board: Board
    config: StatsConfig
    summary: pd.DataFrame  # long: SUMMARY_COLUMNS, scores in [0, 1]
    categories: list[str]  # navsafe categories of the board, in table order
    n_scenarios: dict[str, int]  # category (and overall row) -> tokens
    ranked: list[str]  # entries, best navsafe micro PDMS first (human and privileged ones excluded)
    human: str | None
    seeds: dict[str, list[int]]
    stale: list[StaleEntry] = field(default_factory=list)
    gallery: Gallery | None = None
    #: entries of privileged agents (they read the scene: PDM-Closed, log replay), shown apart, not ranked
    privileged: list[str] = field(default_factory=list)

    @property
    def synthetic_label(self) -> str | None:
        return self.board.synthetic_label

    @property
    def title(self) -> str:
        name = self.board.info.get("name") or self.board.path.name
        return f"navsafe leaderboard: {name} (split {self.board.info.get('split', '?')})"

    @property
    def columns(self) -> list[str]:
        """The table's score columns: the categories, then the overall rows present."""
        present = set(self.summary["category"]) if len(self.summary) else set()
        return [c for c in self.categories if c in present] + [r for r in OVERALL_ROWS if r in present]

    def value(self, entry: str, category: str, metric: str = "PDMS") -> pd.Series:
        """The summary row of (entry, category, metric)."""
        s = self.summary
        hit = s[(s["entry"] == entry) & (s["category"] == category) & (s["metric"] == metric)]
        if hit.empty:
            raise NotFoundError(f"no summary row for entry {entry!r}, category {category!r}, metric {metric!r}")
        return hit.iloc[0]

    def tables(self) -> list[Table]:
        """PDMS (means), PDMS (intervals), overall subscores, one table per subscore."""
        out = [_category_table(self, "PDMS", "mean"), _category_table(self, "PDMS", "ci"),
               _overall_subscores(self)]
        out += [_category_table(self, m, "mean") for m in SUBSCORE_TABLES]
        if len(self.summary) and (self.summary["metric"] == "EPDMS").any():  # entries submitted with --score epdms
            out.append(_category_table(self, "EPDMS", "mean"))
        return out


#: agents that read the privileged scene (the map, the boxes, the logged future): never ranked
PRIVILEGED_AGENTS = ("pdm_closed", "human")


def _agent_of(runs: Sequence[EntryRun]) -> str:
    entry = runs[0].entry if runs else {}
    return str(entry.get("agent") if entry.get("kind") == "eval_run" else entry.get("source", "")
               if entry.get("kind") == "agent" else "")


def _is_privileged(name: str, runs: Sequence[EntryRun]) -> bool:
    """An entry whose agent reads the privileged scene (:data:`PRIVILEGED_AGENTS`)."""
    return _agent_of(runs) in PRIVILEGED_AGENTS


def _is_human(name: str, runs: Sequence[EntryRun]) -> bool:
    """The upper bound: an entry named exactly ``human`` (or NAVSIM's ``human_trajectory``), or one
    whose agent is the log replay. ``HUMAN`` or ``Human`` is an entry like any other."""
    if name in HUMAN_NAMES:
        return True
    entry = runs[0].entry if runs else {}
    return entry.get("kind") == "agent" and str(entry.get("source", "")) == "human"


def build_report(board: Board, config: StatsConfig = StatsConfig()) -> Report:
    """The statistics of every (non-stale) entry of ``board``, ranked; stale entries listed apart."""
    summary = summarise(board.entries, board.categories, config)
    cats = board_categories(board.categories)
    n_scen = {c: 0 for c in cats}
    for cat in board.categories.values():
        if in_category(cat):
            n_scen[str(cat)] += 1
    all_tokens: set[str] = set()
    for runs in board.entries.values():
        all_tokens |= set(score_cube(runs, metrics=("pdms",))[0])
    n_scen[MICRO] = n_scen[MACRO] = sum(n_scen[c] for c in cats)
    n_scen[ALL_TOKENS] = len(all_tokens | {t for t, c in board.categories.items() if in_category(c)})
    human = next((name for name, runs in board.entries.items() if _is_human(name, runs)), None)
    key_row = MICRO if cats else ALL_TOKENS
    pdms = summary[(summary["metric"] == "PDMS") & (summary["category"] == key_row)].set_index("entry")["mean"]
    privileged = sorted(n for n, runs in board.entries.items() if n != human and _is_privileged(n, runs))
    ranked = sorted((n for n in board.entries if n != human and n not in privileged),
                    key=lambda n: (-float(pdms.get(n, -math.inf)), n))
    stale = []
    for name, runs in sorted(board.stale.items()):
        reasons = sorted({str(r.entry.get("stale_reason") or "no reason recorded") for r in runs})
        stale.append(StaleEntry(name, tuple(r.seed for r in runs), "; ".join(reasons)))
    return Report(board, config, summary, cats, n_scen, ranked, human,
                  {n: [r.seed for r in runs] for n, runs in board.entries.items()}, stale, privileged=privileged)


# ------------------------------------------------------------------------------------- tables
def _num(x: float) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{100 * x:.1f}"


def _score_cell(row: pd.Series | None, kind: str) -> Cell:
    if row is None:
        return Cell("-")
    ci = f"[{_num(row['ci_low'])}, {_num(row['ci_high'])}]"
    if kind == "ci":
        return Cell(ci, float(row["ci_low"]), ci)
    text = _num(row["mean"])
    if int(row["seeds"]) >= 2 and np.isfinite(row["std"]):
        text += f" ± {_num(row['std'])}"
    return Cell(text, float(row["mean"]), ci)


def _column_heads(report: Report) -> tuple[list[str], list[str]]:
    cols = report.columns
    labels = [category_code(c) if c in report.categories else OVERALL_LABELS[c] for c in cols]
    titles = [c if c in report.categories else OVERALL_TITLES[c] for c in cols]
    return ["Entry", "Seeds", *labels], ["entry name", "number of seeds", *titles]


def _entry_label(report: Report, name: str) -> str:
    if name == report.human:
        return f"{name} (upper bound)"
    return f"{name} (privileged)" if name in report.privileged else name


def _foot_names(report: Report) -> list[str]:
    """The rows below the ranking: privileged entries, then the human upper bound."""
    return list(report.privileged) + ([report.human] if report.human else [])


def _mark_best(rows: list[list[Cell]], first: int) -> list[list[Cell]]:
    """Bold (``best``) the highest mean per score column among the ranked rows."""
    if len(rows) < 2:
        return rows
    out = [list(r) for r in rows]
    for j in range(first, len(rows[0])):
        vals = [r[j].value for r in rows if r[j].value is not None and np.isfinite(r[j].value)]
        if not vals:
            continue
        top = max(vals)
        if min(vals) == top:  # a tie of every row marks nothing
            continue
        for r in out:
            if r[j].value is not None and np.isfinite(r[j].value) and abs(r[j].value - top) < 1e-12:
                r[j] = Cell(r[j].text, r[j].value, r[j].ci, True)
    return out


def _category_table(report: Report, metric: str, kind: str) -> Table:
    columns, titles = _column_heads(report)
    index = report.summary[report.summary["metric"] == metric].set_index(["entry", "category"])

    def row_of(name: str) -> list[Cell]:
        cells = [Cell(_entry_label(report, name)), Cell(str(len(report.seeds[name])), len(report.seeds[name]))]
        for c in report.columns:
            cells.append(_score_cell(index.loc[(name, c)] if (name, c) in index.index else None, kind))
        return cells

    head = [[Cell("Num. Scenarios"), Cell("")] + [Cell(str(report.n_scenarios.get(c, 0)), report.n_scenarios.get(c, 0))
                                                  for c in report.columns]]
    body = [row_of(n) for n in report.ranked]
    if kind == "mean":
        body = _mark_best(body, 2)
    foot = [row_of(n) for n in _foot_names(report)]
    what = {"PDMS": "PDMS", "EPDMS": "EPDMS (NAVSIM v2, one stage, log replay; entries submitted with --score epdms)"}.get(
        metric, f"{metric} subscore")
    if kind == "ci":
        title = f"{what}: {100 * report.config.level:g} % bootstrap intervals (x100)"
        note = report.config.describe() + "."
        key = "pdms_ci"
    else:
        title = f"{what} per category (x100, mean ± std over seeds)"
        note = "Cells: mean over seeds x100; ± sample std over seeds (ddof 1) where an entry has 2 or more seeds."
        key = f"{metric.lower()}_mean"
    return Table(key, title, columns, titles, head, body, foot, note)


def _overall_subscores(report: Report) -> Table:
    """Entries x (NC DAC DDC EP TTC C PDMS) on the navsafe micro row (as the paper's Table 2)."""
    row_name = MICRO if MICRO in report.columns else ALL_TOKENS
    index = report.summary[report.summary["category"] == row_name].set_index(["entry", "metric"])

    def row_of(name: str) -> list[Cell]:
        cells = [Cell(_entry_label(report, name)), Cell(str(len(report.seeds[name])), len(report.seeds[name]))]
        for m in OVERALL_METRICS:
            cells.append(_score_cell(index.loc[(name, m)] if (name, m) in index.index else None, "mean"))
        return cells

    body = _mark_best([row_of(n) for n in report.ranked], 2)
    foot = [row_of(n) for n in _foot_names(report)]
    label = OVERALL_LABELS[row_name]
    return Table("overall_subscores", f"Subscores, {label} (x100, mean ± std over seeds)", ["Entry", "Seeds",
                 *OVERALL_METRICS], ["entry name", "number of seeds", *OVERALL_METRICS], [], body, foot,
                 OVERALL_TITLES[row_name] + ".")


def _legend(report: Report) -> list[str]:
    return [f"{NAVSAFE_CODES[c]}: {c}" for c in report.categories if c in NAVSAFE_CODES]


def _intro(report: Report) -> list[str]:
    return [
        f"Entries: {len(report.ranked)} ranked by {OVERALL_LABELS[MICRO if report.categories else ALL_TOKENS]} PDMS"
        + (f"; privileged (they read the scene; not ranked): {', '.join(report.privileged)}" if report.privileged else "")
        + (f", plus {report.human} shown last as the upper bound (not ranked)" if report.human else "")
        + (f"; {len(report.stale)} stale entr{'y' if len(report.stale) == 1 else 'ies'} listed apart"
           if report.stale else "") + ".",
        f"Overall columns: {OVERALL_TITLES[MICRO]}; {OVERALL_TITLES[MACRO]}; {OVERALL_TITLES[ALL_TOKENS]}.",
        f"Intervals: {report.config.describe()}. Invalid or missing tokens score 0.",
        f"Scorer: pdms_config {report.board.info.get('pdms_config', '?')}, navsafe "
        f"{report.board.info.get('navsafe_version', '?')}; split hash {report.board.info.get('split_hash', '?')}.",
    ]


# ----------------------------------------------------------------------------------- markdown
def table_markdown(table: Table) -> str:
    def fmt(c: Cell) -> str:
        t = md_cell(c.text)
        return f"**{t}**" if c.best else t

    lines = [f"### {table.title}", "", "| " + " | ".join(md_cell(c) for c in table.columns) + " |",
             "|" + "|".join(["---"] + ["---:"] * (len(table.columns) - 1)) + "|"]
    for row in table.head + table.body:
        lines.append("| " + " | ".join(fmt(c) for c in row) + " |")
    for row in table.foot:
        lines.append("| " + " | ".join(f"*{fmt(c)}*" if c.text else "" for c in row) + " |")
    if table.note:
        lines += ["", f"_{table.note}_"]
    return "\n".join(lines) + "\n"


def _stale_lines(report: Report) -> list[str]:
    if not report.stale:
        return []
    lines = ["## Stale entries", "", f"_{STALE_NOTE}._", ""]
    for s in report.stale:
        lines.append(f"- {md_cell(s.name)} (seeds {', '.join(map(str, s.seeds))}): {md_cell(s.reason)}")
    return lines + [""]


def report_markdown(report: Report, plots: dict[str, Path] | None = None, out: Path | None = None) -> str:
    lines = []
    if report.synthetic_label:
        lines += [f"> **{report.synthetic_label}**", ""]
    lines += [f"# {md_cell(report.title)}", ""] + [f"- {md_cell(x)}" for x in _intro(report)] + [""]
    legend = _legend(report)
    if legend:
        lines += ["Codes: " + "; ".join(legend) + ".", ""]
    for t in report.tables():
        lines += [table_markdown(t)]
    lines += _stale_lines(report)
    if plots:
        lines += ["## Plots", ""]
        for name, path in plots.items():
            rel = path.relative_to(out) if out is not None and path.is_relative_to(out) else path
            lines.append(f"![{name}]({rel.as_posix()})")
        lines.append("")
    if report.gallery is not None:
        lines += ["## Failure gallery", "",
                  f"Per category, the {report.gallery.k} lowest-PDMS tokens (below 1) of each entry's first seed: BEV "
                  "(the entry's trajectory red, the human's green) beside CAM_F0, and the subscores that failed.", ""]
        if report.gallery.note:
            lines += [f"_{report.gallery.note}_", ""]
        for category, per_entry in report.gallery.by_category().items():
            lines += [f"### {category_code(category)}: {category}", ""]
            for entry, items in per_entry.items():
                for it in items:
                    what = f"`{entry}` seed {it.seed}, token `{it.token}`: PDMS {100 * it.pdms:.1f}; {it.failed}"
                    if it.image is not None:
                        rel = it.image.relative_to(out) if out is not None and it.image.is_relative_to(out) else it.image
                        lines.append(f"- {what}<br>![{it.token}]({rel.as_posix()})")
                    else:
                        lines.append(f"- {what} ({it.note})")
            lines.append("")
    return "\n".join(lines).rstrip() + "\n"


# ---------------------------------------------------------------------------------------- csv
def write_csv(report: Report, path: Path) -> Path:
    """The long table (:data:`~leaderboard.stats.SUMMARY_COLUMNS`, scores in [0, 1], then ``role``:
    ranked, privileged or upper bound); a synthetic board's label is the first line, as a ``#``
    comment (:func:`read_report_csv` skips it)."""
    role = {n: "ranked" for n in report.ranked} | {n: "privileged" for n in report.privileged}
    if report.human:
        role[report.human] = "upper bound"
    frame = report.summary.assign(role=report.summary["entry"].map(role).fillna("ranked"))
    frame["entry"] = frame["entry"].map(csv_safe)
    text = frame.to_csv(index=False, float_format="%.10g", lineterminator="\n")
    if report.synthetic_label:
        text = f"# {report.synthetic_label.replace(chr(10), ' ')}\n" + text
    path.write_text(text)
    return path


def csv_safe(text: str) -> str:
    """A name as a spreadsheet shows it and never runs it (:func:`navsafe.safe_text.csv_cell`)."""
    from navsafe.safe_text import csv_cell

    return csv_cell(text)


def read_report_csv(path: str | Path) -> pd.DataFrame:
    """``report.csv`` back as the summary frame (leading ``#`` lines skipped)."""
    lines = Path(path).read_text().splitlines()
    skip = next((i for i, line in enumerate(lines) if not line.startswith("#")), len(lines))
    return pd.read_csv(path, skiprows=skip, dtype={"entry": str, "category": str, "metric": str},
                       keep_default_na=False, na_values=[""])


# -------------------------------------------------------------------------------------- latex
_TEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#", "_": r"\_",
                "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\textasciicircum{}", "±": r"$\pm$"}
_TEX_RE = re.compile("|".join(re.escape(k) for k in _TEX_SPECIAL))


def tex_escape(text: str) -> str:
    """``text`` with LaTeX's special characters escaped (``&`` -> ``\\&``, ``%`` -> ``\\%``, ...)."""
    return _TEX_RE.sub(lambda m: _TEX_SPECIAL[m.group(0)], str(text))


def _tex_score(cell: Cell, italic: bool) -> str:
    if cell.value is None or cell.text in ("", "-"):
        return tex_escape(cell.text)
    body = cell.text.replace(" ± ", r"\pm").replace(", ", ",\\,")
    if italic:
        body = rf"\mathit{{{body}}}"
    if cell.best:
        body = rf"\mathbf{{{body}}}"
    return f"${body}$"


def table_latex(table: Table, caption: str, synthetic: str | None) -> str:
    n = len(table.columns)
    spec = "ll|" + "r" * (n - 2)
    cats_end = n
    for i, col in enumerate(table.columns):
        if col in OVERALL_LABELS.values():
            cats_end = i
            break
    if 2 < cats_end < n:
        spec = "ll|" + "r" * (cats_end - 2) + "|" + "r" * (n - cats_end)
    lines = [r"\begin{table*}[t]", r"  \centering"]
    cap = tex_escape(caption)
    if synthetic:
        cap = rf"\textbf{{{tex_escape(synthetic)}}} " + cap
    lines += [rf"  \caption{{{cap}}}", rf"  \label{{tab:leaderboard_{table.key}}}", r"  \small",
              rf"  \begin{{tabular}}{{{spec}}}", r"  \toprule"]
    lines.append("  " + " & ".join(rf"\textbf{{{tex_escape(c)}}}" if i else "" for i, c in enumerate(table.columns))
                 + r" \\")
    lines.append(r"  \midrule")

    def row(cells: list[Cell], italic: bool) -> str:
        first = tex_escape(cells[0].text)
        first = rf"\textit{{{first}}}" if italic else first
        rest = [tex_escape(cells[1].text)] + [_tex_score(c, italic) for c in cells[2:]]
        return "  " + " & ".join([first, *rest]) + r" \\"

    for r in table.head:
        lines.append("  " + " & ".join([tex_escape(r[0].text), tex_escape(r[1].text)]
                                       + [f"${c.text}$" if c.text else "" for c in r[2:]]) + r" \\")
    if table.head:
        lines.append(r"  \midrule")
    lines += [row(r, False) for r in table.body]
    if table.foot:
        lines.append(r"  \midrule")
        lines += [row(r, True) for r in table.foot]
    lines += [r"  \bottomrule", r"  \end{tabular}", r"\end{table*}"]
    return "\n".join(lines) + "\n"


def report_latex(report: Report) -> str:
    legend = "; ".join(_legend(report))
    out = []
    if report.synthetic_label:
        out.append(f"% {report.synthetic_label.replace(chr(10), ' ')}")
    out += [f"% {report.title}; needs \\usepackage{{booktabs}}", ""]
    for t in report.tables():
        caption = f"{t.title}. {t.note}" + (f" Codes: {legend}." if legend and t.head else "")
        out.append(table_latex(t, caption, report.synthetic_label))
    if report.stale:
        out.append(f"% {STALE_NOTE}: " + "; ".join(f"{s.name} ({s.reason})" for s in report.stale).replace("\n", " "))
    return "\n".join(out)


# -------------------------------------------------------------------------------------- plots
def _pdms_frame(report: Report, metric: str = "PDMS") -> pd.DataFrame:
    s = report.summary[report.summary["metric"] == metric]
    return s.set_index(["entry", "category"])


def _entries_in_order(report: Report) -> list[str]:
    return report.ranked + _foot_names(report)


def write_plots(report: Report, out_dir: Path) -> dict[str, Path]:
    """Per-category bars with interval whiskers, a subscore heatmap, radars; returns name -> PNG.
    Entry names are drawn as text, never as mathtext (a ``$...$`` in a name is shown as typed)."""
    import matplotlib

    matplotlib.use("Agg")
    with matplotlib.rc_context({"text.parse_math": False, "text.usetex": False}):
        return _write_plots(report, out_dir)


def _write_plots(report: Report, out_dir: Path) -> dict[str, Path]:
    import matplotlib.pyplot as plt

    from navsafe.render.figures import save_figure

    out_dir.mkdir(parents=True, exist_ok=True)
    entries = _entries_in_order(report)
    if not entries or report.summary.empty:
        return {}
    banner = report.synthetic_label
    rect = (0, 0, 1, 0.93) if banner else None
    plots: dict[str, Path] = {}
    cols = report.columns
    labels = [category_code(c) if c in report.categories else OVERALL_LABELS[c].replace(" (", "\n(") for c in cols]
    frame = _pdms_frame(report)
    cmap = plt.get_cmap("tab10")

    # 1. small multiples: one panel per category / overall column, a bar per entry with its
    # interval (a page-width figure whatever the number of categories and entries)
    ncols = min(4, len(cols))
    nrows = math.ceil(len(cols) / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.3 * ncols, (0.26 * len(entries) + 1.0) * nrows + 0.4), dpi=100,
                             squeeze=False, sharex=True)
    y = np.arange(len(entries))[::-1]
    colors = [cmap(i % 10) for i in range(len(entries))]
    hatches = ["//" if n in _foot_names(report) else None for n in entries]
    for k, c in enumerate(cols):
        ax = axes[k // ncols, k % ncols]
        rows = [frame.loc[(n, c)] if (n, c) in frame.index else None for n in entries]
        mean = np.array([100 * r["mean"] if r is not None else np.nan for r in rows])
        lo = np.array([100 * r["ci_low"] if r is not None else np.nan for r in rows])
        hi = np.array([100 * r["ci_high"] if r is not None else np.nan for r in rows])
        err = np.vstack([np.clip(mean - lo, 0, None), np.clip(hi - mean, 0, None)])
        bars = ax.barh(y, mean, xerr=err, capsize=2, color=colors, edgecolor="white", height=0.75)
        for bar, hatch in zip(bars, hatches):
            bar.set_hatch(hatch)
        ax.set_title(labels[k].replace("\n", " "), fontsize=9)
        ax.set_xlim(0, 105)
        ax.grid(axis="x", alpha=0.3)
        ax.set_yticks(y, [_entry_label(report, n) for n in entries] if k % ncols == 0 else [""] * len(entries),
                      fontsize=7)
        ax.tick_params(axis="x", labelsize=7)
    for j in range(len(cols), nrows * ncols):
        axes[j // ncols, j % ncols].axis("off")
    fig.supxlabel(f"PDMS (x100), {100 * report.config.level:g} % bootstrap intervals", fontsize=9)
    if banner:
        fig.suptitle(banner, color="#b35900", fontsize=9, fontweight="bold")
    plots["pdms_by_category"] = save_figure(plt, fig, out_dir / "pdms_by_category.png", rect=rect)

    # 2. subscore heatmap (entries x subscores, navsafe micro)
    row_name = MICRO if MICRO in cols else ALL_TOKENS
    mat = np.array([[100 * float(report.value(n, row_name, m)["mean"]) for m in OVERALL_METRICS] for n in entries])
    fig, ax = plt.subplots(figsize=(1.0 * len(OVERALL_METRICS) + 3, 0.45 * len(entries) + 1.6), dpi=100)
    im = ax.imshow(mat, cmap="RdYlGn", vmin=0, vmax=100, aspect="auto")
    ax.set_xticks(range(len(OVERALL_METRICS)), OVERALL_METRICS, fontsize=8)
    ax.set_yticks(range(len(entries)), [_entry_label(report, n) for n in entries], fontsize=8)
    for i in range(mat.shape[0]):
        for j in range(mat.shape[1]):
            ax.text(j, i, f"{mat[i, j]:.1f}", ha="center", va="center", fontsize=7)
    ax.set_title(f"Subscores, {OVERALL_LABELS[row_name]} (x100)", fontsize=10)
    fig.colorbar(im, ax=ax, fraction=0.04)
    if banner:
        fig.suptitle(banner, color="#b35900", fontsize=8, fontweight="bold")
    plots["subscore_heatmap"] = save_figure(plt, fig, out_dir / "subscore_heatmap.png", rect=rect)

    # 3. radar per entry over the categories (the human bound dashed in each)
    cats = [c for c in report.categories if c in cols]
    if len(cats) >= 3:
        n = len(entries)
        ncols = min(4, n)
        nrows = math.ceil(n / ncols)
        fig, axes = plt.subplots(nrows, ncols, subplot_kw={"projection": "polar"}, figsize=(3.2 * ncols, 3.3 * nrows),
                                 dpi=100, squeeze=False)
        angles = np.linspace(0, 2 * np.pi, len(cats), endpoint=False)
        closed = np.append(angles, angles[0])

        def series(name: str) -> np.ndarray:
            v = np.array([100 * frame.loc[(name, c)]["mean"] if (name, c) in frame.index else 0.0 for c in cats])
            return np.append(v, v[0])

        for i, name in enumerate(entries):
            ax = axes[i // ncols, i % ncols]
            if report.human and name != report.human:
                ax.plot(closed, series(report.human), "--", color="#2e7d32", lw=1, label="human")
            ax.plot(closed, series(name), color=cmap(i % 10), lw=1.6)
            ax.fill(closed, series(name), color=cmap(i % 10), alpha=0.25)
            ax.set_xticks(angles, [category_code(c) for c in cats], fontsize=7)
            ax.set_ylim(0, 100)
            ax.set_yticks([25, 50, 75], ["", "", ""])
            ax.set_title(_entry_label(report, name), fontsize=9)
        for j in range(n, nrows * ncols):
            axes[j // ncols, j % ncols].axis("off")
        if banner:
            fig.suptitle(banner, color="#b35900", fontsize=8, fontweight="bold")
        plots["radar"] = save_figure(plt, fig, out_dir / "radar.png", rect=rect)
    return plots


# -------------------------------------------------------------------------------------- write
def write_report(report: Report, out: str | Path, formats: Sequence[str] = FORMATS, gallery_k: int = 3,
                 plots: bool = True, progress: Callable[[int, int, str], None] | None = None,
                 workers: int = 1) -> dict[str, Path]:
    """Write the report in ``formats`` (``md``, ``csv``, ``tex``, ``html``) under ``out``; with
    ``md`` or ``html``, also the plots (``out/plots/``) and the failure gallery (``out/gallery/``,
    ``gallery_k`` tokens per entry and category; 0 for none; ``progress`` after each thumbnail;
    ``workers`` processes draw the thumbnails).
    Returns ``{format: path}``."""
    from leaderboard.html import write_html

    unknown = sorted(set(formats) - set(FORMATS))
    if unknown:
        raise NavsafeError(f"write_report: unknown format(s) {', '.join(unknown)}; choose from {', '.join(FORMATS)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    visual = bool({"md", "html"} & set(formats))
    plot_paths = write_plots(report, out / "plots") if visual and plots else {}
    if visual and gallery_k > 0 and report.gallery is None:
        report.gallery = failure_gallery(report.board, out, k=gallery_k, progress=progress, workers=workers)
    written: dict[str, Path] = {}
    if "md" in formats:
        written["md"] = out / "report.md"
        written["md"].write_text(report_markdown(report, plot_paths, out))
    if "csv" in formats:
        written["csv"] = write_csv(report, out / "report.csv")
    if "tex" in formats:
        written["tex"] = out / "report.tex"
        written["tex"].write_text(report_latex(report))
    if "html" in formats:
        written["html"] = write_html(report, out / "report.html", plot_paths)
    return written


# ------------------------------------------------------------------------------------ compare
@dataclass
class Comparison:
    a: str
    b: str
    metric: str
    table: pd.DataFrame  # leaderboard.stats.COMPARE_COLUMNS, scores in [0, 1]
    markdown: str
    paths: dict[str, Path]


def _fmt_p(p: float) -> str:
    if not np.isfinite(p):
        return "-"
    return f"{p:.4f}" if p >= 1e-4 else f"{p:.1e}"


def comparison_markdown(board: Board, a: str, b: str, metric: str, table: pd.DataFrame, config: StatsConfig) -> str:
    lines = []
    if board.synthetic_label:
        lines += [f"> **{board.synthetic_label}**", ""]
    lines += [f"# Paired comparison: `{a}` - `{b}` ({metric.upper() if metric == 'pdms' else metric})", "",
              "- Per token, each entry's mean over its seeds; the difference a - b over the tokens both have.",
              f"- Interval: {config.describe()} (paired: the same tokens for both).",
              f"- p: two-sided paired sign-flip permutation test, {config.permutations} permutations "
              f"(exact when 2^n <= {config.permutations}), seed {config.seed}.",
              f"- unresolved: the interval contains 0, or fewer than {config.min_tokens} tokens.", "",
              "| Category | Tokens | a | b | a - b | 95 % interval | p | Unresolved |",
              "|---|---:|---:|---:|---:|---:|---:|---|"]
    for _, r in table.iterrows():
        label = category_code(r["category"]) if r["category"] not in OVERALL_LABELS else OVERALL_LABELS[r["category"]]
        lines.append(f"| {md_cell(label)} | {r['n_tokens']} | {100 * r['mean_a']:.1f} | {100 * r['mean_b']:.1f} | "
                     f"{100 * r['diff']:+.1f} | [{100 * r['ci_low']:+.1f}, {100 * r['ci_high']:+.1f}] | "
                     f"{_fmt_p(r['p_value'])} | {('yes (' + r['reason'] + ')') if r['unresolved'] else 'no'} |")
    return "\n".join(lines) + "\n"


def compare_report(board: Board, a: str, b: str, out: str | Path, metric: str = "pdms",
                   config: StatsConfig = StatsConfig()) -> Comparison:
    """Paired comparison of entries ``a`` and ``b`` (:func:`leaderboard.stats.paired_compare`),
    written as ``out/compare_<a>_vs_<b>.md`` and ``.csv``; returns the table and its Markdown (the
    CLI prints it; library functions never print)."""
    for name in (a, b):
        if name not in board.entries:
            hint = " (it is stale: scored on another split or scorer version)" if name in board.stale else ""
            raise NavsafeError(f"compare_report: no entry {name!r} on the board{hint}; entries: "
                             f"{', '.join(sorted(board.entries)) or 'none'}")
    table = paired_compare(board.entries[a], board.entries[b], board.categories, metric, config)
    md = comparison_markdown(board, a, b, metric, table, config)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    stem = "compare_" + re.sub(r"[^A-Za-z0-9_.-]", "_", a) + "_vs_" + re.sub(r"[^A-Za-z0-9_.-]", "_", b)
    paths = {"md": out / f"{stem}.md", "csv": out / f"{stem}.csv"}
    paths["md"].write_text(md)
    csv = table.to_csv(index=False, float_format="%.10g", lineterminator="\n")
    if board.synthetic_label:
        csv = f"# {board.synthetic_label.replace(chr(10), ' ')}\n" + csv
    paths["csv"].write_text(csv)
    return Comparison(a, b, metric, table, md, paths)

