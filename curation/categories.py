"""The scenario categories a curator can choose from, and the NHTSA pre-crash typology.

The ten navsafe categories ship as data (``curation/resources/categories.yaml``, versioned), each
with its code, full name, a one-line definition and the NHTSA pre-crash scenarios it maps to.
``none`` (not safety-critical) is always offered. A queue may add its own categories, e.g. one taken
from the NHTSA typology (:func:`category_from_nhtsa`); those live in the queue database.

:func:`search_nhtsa` ranks the 37 scenarios of the typology (``resources/nhtsa``, see its
SOURCE.md) by TF-IDF cosine similarity to a free-text description.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources

import yaml

#: The code of "not safety-critical".
NONE_CODE = "none"

_CODE_RE = re.compile(r"^[A-Z][A-Z0-9]{1,7}$")


@dataclass(frozen=True)
class Category:
    """One category: ``code`` (2-8 capitals/digits, e.g. ``RDBT``), ``name`` (as in the tables:
    ``Roundabout``), a one-line ``definition``, the NHTSA scenario numbers it maps to, and where it
    comes from (``builtin``, ``nhtsa`` or ``user``)."""

    code: str
    name: str
    definition: str
    nhtsa: tuple[int, ...] = ()
    source: str = "builtin"


NONE_CATEGORY = Category(NONE_CODE, "none", "Not safety-critical: an ordinary frame.", (), "builtin")


def validate_code(code: str) -> str:
    """``code`` if it is a valid new category code, else ValueError (one line)."""
    if code == NONE_CODE or not _CODE_RE.match(code):
        raise ValueError(f"category code {code!r}: use 2-8 capital letters or digits, starting with a letter "
                         "(e.g. LTAP), not 'none'")
    return code


@lru_cache(maxsize=1)
def builtin_catalogue() -> tuple[int, tuple[Category, ...]]:
    """``(version, categories)`` of the shipped categories file."""
    text = resources.files("curation").joinpath("resources/categories.yaml").read_text()
    data = yaml.safe_load(text)
    cats = tuple(Category(str(c["code"]), str(c["name"]), str(c["definition"]), tuple(int(n) for n in c["nhtsa"]))
                 for c in data["categories"])
    return int(data["version"]), cats


def builtin_categories() -> tuple[Category, ...]:
    """The ten navsafe categories, in the paper's order."""
    return builtin_catalogue()[1]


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
        raise ValueError("nhtsa search: give a description, e.g. \"left turn across oncoming traffic\"")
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
        raise ValueError(f"--from-nhtsa {number}: the typology numbers its scenarios 1-{int(table['number'].max())}")
    scen = str(row["name"].iloc[0])
    return Category(validate_code(code), name or scen,
                    f"NHTSA pre-crash scenario {number}: {scen} ({row['group'].iloc[0]}).", (int(number),), "nhtsa")
