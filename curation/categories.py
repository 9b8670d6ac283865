"""The scenario categories a curator can choose from, and the NHTSA pre-crash typology.

The ten navsafe categories are navsafe's own table (:mod:`navsafe.categories`,
``navsafe/resources/categories.yaml``, versioned): each with its code, full name, a one-line
definition and the NHTSA pre-crash scenarios it maps to. ``none`` (not safety-critical: the
queue's answer for an ``ordinary`` frame, :data:`navsafe.categories.ORDINARY`) is always offered. A
queue may add its own categories, e.g. one taken from the NHTSA typology
(:func:`category_from_nhtsa`); they extend the same table
(:meth:`navsafe.categories.CategoryTable.extend`) and live in the queue database.

:func:`search_nhtsa` ranks the 37 scenarios of the typology (``resources/nhtsa``, see its
SOURCE.md) by TF-IDF cosine similarity to a free-text description.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

from navsafe.categories import Category, CategoryTable, navsafe_categories, validate_code
from navsafe.errors import NavsafeError

#: The code a curator answers for "not safety-critical" (an ordinary frame). Stored as such in queue
#: databases; everything outside a queue reads it as ``ordinary`` (navsafe.categories.is_ordinary).
NONE_CODE = "none"

NONE_CATEGORY = Category(NONE_CODE, "none", "Not safety-critical: an ordinary frame.", (), "builtin")

__all__ = ["NONE_CATEGORY", "NONE_CODE", "Category", "CategoryTable", "NhtsaMatch", "builtin_catalogue",
           "builtin_categories", "category_from_nhtsa", "nhtsa_table", "search_nhtsa", "validate_code"]


def builtin_catalogue() -> tuple[int, tuple[Category, ...]]:
    """``(version, categories)`` of navsafe's category table."""
    table = navsafe_categories()
    return table.version, table.categories


def builtin_categories() -> tuple[Category, ...]:
    """The ten navsafe categories, in the paper's order."""
    return navsafe_categories().categories


@lru_cache(maxsize=1)
def nhtsa_table():
    """The 37 pre-crash scenarios (a pandas DataFrame): ``number, name, group,
    annual_crashes_2004_ges, share_percent_2004_ges``."""
    import pandas as pd

    with resources.files("curation").joinpath("resources/nhtsa/precrash_typology.csv").open() as f:
        table = pd.read_csv(f)
    table["number"] = table["number"].astype(int)
    return table


@dataclass(frozen=True)
class NhtsaMatch:
    number: int
    name: str
    group: str
    share_percent: float
    annual_crashes: int
    similarity: float


_SUFFIXES = ("ing", "ed", "es", "s", "e")


def _stem(word: str) -> str:
    """A crude suffix stripper, so that "lane change" meets "Changing Lanes"."""
    for suffix in _SUFFIXES:
        if word.endswith(suffix) and len(word) - len(suffix) >= 3:
            word = word[: -len(suffix)]
            break
    return word[:-1] if word.endswith("e") and len(word) > 3 else word


def _tokens(text: str) -> list[str]:
    from sklearn.feature_extraction.text import ENGLISH_STOP_WORDS

    return [_stem(w) for w in re.findall(r"[a-z]+", text.lower()) if w not in ENGLISH_STOP_WORDS]


def search_nhtsa(query: str, top: int = 5) -> list[NhtsaMatch]:
    """The ``top`` pre-crash scenarios most similar to ``query`` (TF-IDF over name + group: word
    uni- and bigrams of stemmed words without English stop words; cosine similarity), most similar
    first; ties by frequency."""
    from sklearn.feature_extraction.text import TfidfVectorizer

    if not query.strip():
        raise NavsafeError("nhtsa search: give a description, e.g. \"left turn across oncoming traffic\"")
    table = nhtsa_table()
    docs = (table["name"] + " " + table["group"]).str.replace("(s)", "", regex=False)
    vec = TfidfVectorizer(ngram_range=(1, 2), tokenizer=_tokens, lowercase=False, token_pattern=None,
                          sublinear_tf=True)
    matrix = vec.fit_transform(docs.tolist())
    sims = (matrix @ vec.transform([query]).T).toarray().ravel()
    order = sorted(range(len(table)), key=lambda i: (-sims[i], -table["share_percent_2004_ges"].iloc[i]))
    return [NhtsaMatch(int(table["number"].iloc[i]), str(table["name"].iloc[i]), str(table["group"].iloc[i]),
                       float(table["share_percent_2004_ges"].iloc[i]), int(table["annual_crashes_2004_ges"].iloc[i]),
                       float(sims[i])) for i in order[:top]]


def category_from_nhtsa(number: int, code: str, name: str | None = None) -> Category:
    """A new category for NHTSA scenario ``number`` (1-37), with code ``code``."""
    table = nhtsa_table()
    row = table[table["number"] == number]
    if row.empty:
        raise NavsafeError(f"--from-nhtsa {number}: the typology numbers its scenarios 1-{int(table['number'].max())}")
    scen = str(row["name"].iloc[0])
    return Category(validate_code(code), name or scen,
                    f"NHTSA pre-crash scenario {number}: {scen} ({row['group'].iloc[0]}).", (int(number),), "nhtsa")
