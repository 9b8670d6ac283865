"""The navsafe scenario categories: the one table the whole project reads.

The ten categories of the seed paper (Centaur, ICCV 2025, Sec. 4 and Table 4) ship as versioned
data, ``navsafe/resources/categories.yaml``: per category its ``code`` (``RDBT``), its ``name`` as
tables and the embedded world write it (``Roundabout``), a one-line definition and the NHTSA
pre-crash scenarios (typology numbers 1-37) it most often leads into. Table order is the paper's
column order. The embedded world's scenario registry, evaluate's per-category tables, curation's
label queues, the leaderboard and centaur's reproduction all read it from here
(:func:`navsafe_categories`); a label queue extends it with its own categories
(:meth:`CategoryTable.extend`, ``navsafe curate category add``, e.g. one from the NHTSA typology).

A token in none of the categories is :data:`ORDINARY` (``ordinary``), the word the embedded world
writes in ``navsafe_world/token_categories.csv``. Files written before this table spelled it
``(uncategorised)`` (evaluate) or ``none`` (a curator's "not safety-critical"); they still read
as ordinary (:func:`is_ordinary`, :func:`normalise`).
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from functools import lru_cache

from navsafe.errors import NavsafeError, NotFoundError

#: The one word for a token in no category.
ORDINARY = "ordinary"
#: Older spellings of "in no category", still read as :data:`ORDINARY`.
LEGACY_ORDINARY: tuple[str, ...] = ("(uncategorised)", "none")
#: The NHTSA pre-crash typology numbers its scenarios 1 to this (Najm et al. 2007).
NHTSA_SCENARIOS = 37
#: Where a category comes from: shipped, built from an NHTSA scenario, or a curator's own.
SOURCES: tuple[str, ...] = ("builtin", "nhtsa", "user")

_CODE_RE = re.compile(r"^[A-Z][A-Z0-9]{1,7}$")
_NOT_A_CATEGORY = frozenset({"", "nan", "<na>", ORDINARY, *LEGACY_ORDINARY})  # "nan", "<na>": pandas' missing


def is_ordinary(value: object) -> bool:
    """Whether a category value means "in no category": missing (None, NaN, empty), ``ordinary``,
    or an older spelling of it (``(uncategorised)``, ``none``)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return True
    return str(value).strip().lower() in _NOT_A_CATEGORY


def normalise(value: object) -> str:
    """A category value as written from now on: :data:`ORDINARY` for every spelling of "in no
    category", else the value as a string."""
    return ORDINARY if is_ordinary(value) else str(value)


def validate_code(code: str) -> str:
    """``code`` if it can name a new category (2-8 capitals or digits, starting with a letter),
    else ValueError (one line)."""
    if is_ordinary(code) or not _CODE_RE.match(code):
        raise NavsafeError(f"category code {code!r}: use 2-8 capital letters or digits, starting with a letter "
                         "(e.g. LTAP), not 'none'")
    return code


@dataclass(frozen=True)
class Category:
    """One category: ``code`` (e.g. ``RDBT``), ``name`` (as in the tables: ``Roundabout``), a
    one-line ``definition``, the NHTSA scenario numbers it maps to (1-37), and where it comes from
    (``builtin``, ``nhtsa`` or ``user``)."""

    code: str
    name: str
    definition: str
    nhtsa: tuple[int, ...] = ()
    source: str = "builtin"

    def __post_init__(self) -> None:
        if not self.code or not self.name:
            raise NavsafeError(f"Category.code / name: both must be non-empty, got {self.code!r} / {self.name!r}")
        object.__setattr__(self, "nhtsa", tuple(int(n) for n in self.nhtsa))
        bad = [n for n in self.nhtsa if not 1 <= n <= NHTSA_SCENARIOS]
        if bad:
            raise NavsafeError(f"Category.nhtsa of {self.code}: {bad} outside the typology's 1-{NHTSA_SCENARIOS}")
        if self.source not in SOURCES:
            raise NavsafeError(f"Category.source of {self.code}: {self.source!r}, expected one of {', '.join(SOURCES)}")


@dataclass(frozen=True)
class CategoryTable:
    """Categories in table order (``order`` of a category = its position). Codes and names are
    unique (names case-insensitively)."""

    version: int
    categories: tuple[Category, ...]

    def __post_init__(self) -> None:
        seen_codes: set[str] = set()
        seen_names: set[str] = set()
        for cat in self.categories:
            if cat.code in seen_codes or cat.name.lower() in seen_names:
                raise NavsafeError(f"category {cat.code} ({cat.name}): code or name already in the table")
            seen_codes.add(cat.code)
            seen_names.add(cat.name.lower())

    def __iter__(self) -> Iterator[Category]:
        return iter(self.categories)

    def __len__(self) -> int:
        return len(self.categories)

    def __contains__(self, code_or_name: object) -> bool:
        return self.find(str(code_or_name)) is not None

    @property
    def codes(self) -> tuple[str, ...]:
        return tuple(c.code for c in self.categories)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(c.name for c in self.categories)

    def find(self, code_or_name: str) -> Category | None:
        """The category with this code, or this name (case-insensitive), or None."""
        key = str(code_or_name)
        for cat in self.categories:
            if cat.code == key or cat.name.lower() == key.lower():
                return cat
        return None

    def get(self, code_or_name: str) -> Category:
        """The category with this code or name; KeyError (naming the codes) otherwise."""
        cat = self.find(code_or_name)
        if cat is None:
            raise NotFoundError(f"unknown category {code_or_name!r}; known: {', '.join(self.codes)}")
        return cat

    def order(self, code_or_name: str) -> int:
        """The table position of a category (0 = first column)."""
        return self.categories.index(self.get(code_or_name))

    def code_of(self, name: str) -> str:
        """``RDBT`` for ``Roundabout`` (or ``RDBT``); a value the table lacks comes back unchanged."""
        cat = self.find(name)
        return cat.code if cat is not None else name

    def name_of(self, code: str) -> str:
        """``Roundabout`` for ``RDBT`` (or ``Roundabout``); a value the table lacks comes back unchanged."""
        cat = self.find(code)
        return cat.name if cat is not None else code

    def sort(self, values: Iterable[str]) -> list[str]:
        """Distinct values in table order (codes or names), then any the table lacks, by name."""
        values = set(values)
        known = sorted((v for v in values if self.find(v) is not None), key=lambda v: (self.order(v), v))
        return known + sorted(values - set(known))

    def extend(self, *categories: Category) -> CategoryTable:
        """This table with ``categories`` appended (a queue's own, e.g. from the NHTSA typology);
        ValueError when a code is not a valid new code or a code or name is taken."""
        for cat in categories:
            validate_code(cat.code)
        return CategoryTable(self.version, (*self.categories, *categories))


@lru_cache(maxsize=1)
def navsafe_categories() -> CategoryTable:
    """The ten navsafe categories, in the paper's order (``navsafe/resources/categories.yaml``)."""
    from importlib import resources

    import yaml

    data = yaml.safe_load(resources.files("navsafe").joinpath("resources/categories.yaml").read_text())
    cats = tuple(Category(str(c["code"]), str(c["name"]), str(c["definition"]), tuple(c["nhtsa"]))
                 for c in data["categories"])
    return CategoryTable(int(data["version"]), cats)
