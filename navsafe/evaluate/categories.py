"""Per-category tables (the paper's Table 4): mean PDMS and each subscore per category.

A token -> category mapping comes from a CSV/Parquet/JSON file with columns ``token, category``,
or from the embedded world's ``navsafe_world/token_categories.csv``
(:meth:`navsafe.data.root.DataRoot.token_categories`). Tokens without a category count as
``ordinary`` (:data:`navsafe.categories.ORDINARY`; files that spell it ``(uncategorised)`` or
``none`` read the same); the overall row covers all tokens.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from navsafe.categories import ORDINARY, normalise
from navsafe.errors import NavsafeError
from navsafe.evaluate.results import DISPLAY_ORDER, SHORT_NAMES

OVERALL = "overall"
#: the row of tokens in no category (was "(uncategorised)" before navsafe.categories)
UNCATEGORISED = ORDINARY
#: every NAVSIM v1.1 subscore (DDC too: computed and reported by NAVSIM, weight 0 in the PDMS)
TABLE_COLUMNS: tuple[str, ...] = (*DISPLAY_ORDER, "pdms")
#: NAVSIM v2's columns of an ``--score epdms`` run (multipliers, weighted subscores, the score)
EPDMS_TABLE_COLUMNS: tuple[str, ...] = tuple(
    f"epdms_{name}" for name in ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                                 "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound",
                                 "lane_keeping", "history_comfort", "two_frame_extended_comfort")) + ("epdms",)
EPDMS_SHORT_NAMES: dict[str, str] = dict(zip(EPDMS_TABLE_COLUMNS, ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC",
                                                                   "EC", "EPDMS"), strict=True))


def read_category_map(path: str | Path) -> dict[str, str]:
    """``token -> category`` from a CSV / Parquet (columns token, category) or a JSON object; every
    spelling of "in no category" (missing, ``(uncategorised)``, ``none``) as ``ordinary``."""
    from navsafe import limits, user_files

    path = Path(path)
    if not path.exists():
        raise NavsafeError(f"{path}: no such category file")
    if path.suffix == ".json":
        data = user_files.read_json(path, "category file")
        if "tokens" in data:
            data = data["tokens"]
            if not isinstance(data, dict):
                raise NavsafeError(f"{path}: 'tokens' is {type(data).__name__}, expected an object token -> category")
            data = {t: v.get("category") if isinstance(v, dict) else v for t, v in data.items()}
        limits.check("rows", f"{path}: tokens", len(data))
        bad = next((t for t, v in data.items() if not (v is None or isinstance(v, str))), None)
        if bad is not None:
            raise NavsafeError(f"{path}: token {bad}: category {data[bad]!r} is not a string")
        return {str(k): normalise(v) for k, v in data.items()}
    if path.suffix == ".parquet":
        frame = user_files.read_parquet(path, "category file")
        missing = {"token", "category"} - set(frame.columns)
        if missing:
            raise NavsafeError(f"{path}: missing column(s) {', '.join(sorted(missing))}; expected token, category")
    else:
        frame = user_files.read_csv(path, "category file", ("token", "category"))
    return {str(t): normalise(c) for t, c in zip(frame["token"], frame["category"])}


def category_table(results: pd.DataFrame, categories: dict[str, str] | None = None,
                   invalid_as_zero: bool = True, columns: tuple[str, ...] = TABLE_COLUMNS) -> pd.DataFrame:
    """Mean of each subscore and PDMS per category (the navsafe ten in the paper's order, then
    any others), ``ordinary``, and the overall rows with counts: ``overall (navsafe micro)`` (the
    category tokens, the paper's "Overall"), ``overall (macro)`` (the mean of the category means),
    both when a category has tokens, and ``overall`` (every token). Computed by
    :func:`navsafe.evaluate.stats.category_means`.

    Invalid tokens (``valid == False``) score 0 on every column when ``invalid_as_zero`` (our
    default), or are left out of the means as NAVSIM does otherwise; ``n_invalid`` shows how many
    there were.
    """
    from navsafe.evaluate import stats

    df = results.copy()
    cats = {str(t): c for t, c in (categories or {}).items()}
    df["category"] = df["token"].astype(str).map(cats).astype(object).map(normalise)
    valid = df["valid"].astype(bool).to_numpy()
    values = df[list(columns)].to_numpy(np.float64, copy=True)
    if invalid_as_zero:
        values = np.stack([stats.invalid_as_zero(values[:, j], valid) for j in range(values.shape[1])], axis=1)
    else:
        values[~valid] = np.nan
    token_cats = dict(zip(df["token"].astype(str), df["category"]))
    order = stats.ordered_categories(token_cats)
    codes = stats.category_codes(df["token"].astype(str).tolist(), token_cats, order)
    values = np.concatenate([values, (~valid).astype(np.float64)[:, None]], axis=1)  # the last: invalid share
    rows = {}
    for label, n, mean in stats.category_means(values, codes, order, ordinary=UNCATEGORISED):
        label = OVERALL if label == stats.ALL_TOKENS else label
        out = {c: float(mean[j]) for j, c in enumerate(columns)}
        out["n_tokens"] = n
        if label == stats.MACRO:  # the mean of the categories' invalid shares is no count: the categories' sum
            out["n_invalid"] = int(round(sum(r["n_invalid"] for k, r in rows.items() if k in order)))
        else:
            out["n_invalid"] = int(round(mean[-1] * n))
        rows[label] = out
    table = pd.DataFrame.from_dict(rows, orient="index")
    table.index.name = "category"
    return table


def to_markdown(table: pd.DataFrame, title: str | None = None, note: str | None = None) -> str:
    """A Markdown table: scores in percent with one decimal (as the paper), counts as integers."""
    names = {**SHORT_NAMES, **EPDMS_SHORT_NAMES}
    cols = [c for c in (*TABLE_COLUMNS, *EPDMS_TABLE_COLUMNS) if c in table.columns]
    header = ["category", *[names[c] for c in cols], "tokens", "invalid"]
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
    names = SHORT_NAMES if "pdms" in table.columns else EPDMS_SHORT_NAMES
    table.rename(columns=names).to_csv(path, float_format="%.6f")
    return path
