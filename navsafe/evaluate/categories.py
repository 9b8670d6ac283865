"""Per-category tables (the paper's Table 4): mean PDMS and each subscore per category.

A token -> category mapping comes from a CSV/Parquet/JSON file with columns ``token, category``,
or from the embedded world's ``navsafe_world/token_categories.csv``
(:meth:`navsafe.data.root.DataRoot.token_categories`). Tokens without a category count as
``ordinary`` (:data:`navsafe.categories.ORDINARY`; files that spell it ``(uncategorised)`` or
``none`` read the same); the overall row covers all tokens.
"""

from __future__ import annotations

import json
from pathlib import Path

import pandas as pd

from navsafe.categories import ORDINARY, normalise
from navsafe.evaluate.results import SHORT_NAMES, SUBSCORES

OVERALL = "overall"
#: the row of tokens in no category (was "(uncategorised)" before navsafe.categories)
UNCATEGORISED = ORDINARY
#: every NAVSIM v1.1 subscore (DDC too: computed and reported by NAVSIM, weight 0 in the PDMS)
TABLE_COLUMNS: tuple[str, ...] = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                                  "ego_progress", "time_to_collision_within_bound", "comfort", "pdms")


def read_category_map(path: str | Path) -> dict[str, str]:
    """``token -> category`` from a CSV / Parquet (columns token, category) or a JSON object; every
    spelling of "in no category" (missing, ``(uncategorised)``, ``none``) as ``ordinary``."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such category file")
    if path.suffix == ".json":
        data = json.loads(path.read_text())
        if isinstance(data, dict) and "tokens" in data:
            data = {t: v["category"] if isinstance(v, dict) else v for t, v in data["tokens"].items()}
        return {str(k): normalise(v) for k, v in data.items()}
    frame = pd.read_parquet(path) if path.suffix == ".parquet" else pd.read_csv(path, dtype=str)
    missing = {"token", "category"} - set(frame.columns)
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(sorted(missing))}; expected token, category")
    return {str(t): normalise(c) for t, c in zip(frame["token"], frame["category"])}


def category_table(results: pd.DataFrame, categories: dict[str, str] | None = None,
                   invalid_as_zero: bool = True) -> pd.DataFrame:
    """Mean of each subscore and PDMS per category, plus ``overall``, with counts.

    Invalid tokens (``valid == False``) score 0 on every column when ``invalid_as_zero`` (our
    default), or are dropped as NAVSIM does otherwise; ``n_invalid`` shows how many there were.
    """
    df = results.copy()
    df["category"] = df["token"].map(categories or {}).astype(object).map(normalise)
    if invalid_as_zero:
        df.loc[~df["valid"], list(SUBSCORES) + ["pdms"]] = 0.0
    else:
        df = df.assign(**{c: df[c].where(df["valid"]) for c in list(SUBSCORES) + ["pdms"]})

    def summarise(group: pd.DataFrame) -> dict[str, float]:
        out = {c: float(group[c].mean()) if group[c].notna().any() else float("nan") for c in TABLE_COLUMNS}
        out["n_tokens"] = len(group)
        out["n_invalid"] = int((~group["valid"]).sum())
        return out

    rows = {name: summarise(g) for name, g in sorted(df.groupby("category"), key=lambda kv: str(kv[0]))}
    rows[OVERALL] = summarise(df)
    table = pd.DataFrame.from_dict(rows, orient="index")
    table.index.name = "category"
    return table


def to_markdown(table: pd.DataFrame, title: str | None = None, note: str | None = None) -> str:
    """A Markdown table: scores in percent with one decimal (as the paper), counts as integers."""
    cols = [c for c in TABLE_COLUMNS if c in table.columns]
    header = ["category", *[SHORT_NAMES[c] for c in cols], "tokens", "invalid"]
    lines = []
    if title:
        lines += [f"### {title}", ""]
    if note:
        lines += [f"_{note}_", ""]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, row in table.iterrows():
        vals = ["-" if pd.isna(row[c]) else f"{100 * row[c]:.1f}" for c in cols]
        lines.append(f"| {name} | " + " | ".join(vals) + f" | {int(row['n_tokens'])} | {int(row['n_invalid'])} |")
    return "\n".join(lines) + "\n"


def to_csv(table: pd.DataFrame, path: str | Path) -> Path:
    path = Path(path)
    table.rename(columns=SHORT_NAMES).to_csv(path, float_format="%.6f")
    return path
