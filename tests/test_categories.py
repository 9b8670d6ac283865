"""navsafe.categories: the one category table, and the one word for tokens in none."""

from __future__ import annotations

import csv
import math

import pytest

from navsafe.categories import (
    NHTSA_SCENARIOS,
    ORDINARY,
    Category,
    CategoryTable,
    is_ordinary,
    navsafe_categories,
    normalise,
    validate_code,
)
from tests.conftest import SHARED

SHARED_TYPOLOGY = SHARED / "nhtsa" / "precrash_typology.csv"

TEN = [("RDBT", "Roundabout"), ("YLLT", "Yellow light"), ("EXR", "Exit ramp"), ("UNPL", "Unprotected left"),
       ("ENR", "Enter ramp"), ("UNTS", "Uncommon traffic sign"), ("OTLC", "Overtaking with lane change"),
       ("NLA", "No lane area"), ("BWTH", "Bad weather"), ("YLD", "Yielding")]


def _typology_numbers() -> set[int]:
    if not SHARED_TYPOLOGY.is_file():
        pytest.skip(f"{SHARED_TYPOLOGY} not present")
    with SHARED_TYPOLOGY.open() as fh:
        return {int(row["number"]) for row in csv.DictReader(fh)}


def test_ten_codes_and_names_in_the_papers_order():
    table = navsafe_categories()
    assert len(table) == 10 and table.version >= 1
    assert [(c.code, c.name) for c in table] == TEN
    assert table.codes == tuple(code for code, _ in TEN) and table.names == tuple(name for _, name in TEN)
    assert [table.order(code) for code, _ in TEN] == list(range(10))
    assert all(c.source == "builtin" and c.definition for c in table)


def test_nhtsa_references_are_scenarios_of_the_typology():
    numbers = _typology_numbers()
    assert numbers == set(range(1, NHTSA_SCENARIOS + 1))  # 37 scenarios, numbered 1-37
    for cat in navsafe_categories():
        assert cat.nhtsa, f"{cat.code} maps to no NHTSA scenario"
        assert set(cat.nhtsa) <= numbers, f"{cat.code}: {cat.nhtsa}"
        assert len(set(cat.nhtsa)) == len(cat.nhtsa)
    assert navsafe_categories().get("UNPL").nhtsa[0] == 29  # left turn across path, opposite direction


def test_lookups_by_code_and_name():
    table = navsafe_categories()
    assert table.code_of("Roundabout") == "RDBT" and table.code_of("RDBT") == "RDBT"
    assert table.name_of("YLD") == "Yielding" and table.code_of("bad weather") == "BWTH"
    assert table.code_of("LTAP") == "LTAP" and table.name_of("Something else") == "Something else"
    assert "Exit ramp" in table and "EXR" in table and ORDINARY not in table
    assert table.sort(["Yielding", "zzz", "Roundabout", "LTAP", "EXR"]) == ["Roundabout", "EXR", "Yielding", "LTAP", "zzz"]
    with pytest.raises(KeyError, match="unknown category 'XX'.*RDBT"):
        table.get("XX")


def test_the_one_word_for_tokens_in_none():
    assert ORDINARY == "ordinary"
    for value in (None, float("nan"), "", "ordinary", "(uncategorised)", "none", "None", " ordinary "):
        assert is_ordinary(value) and normalise(value) == ORDINARY
    for value in ("Roundabout", "RDBT", "LTAP"):
        assert not is_ordinary(value) and normalise(value) == value
    assert not math.isnan(0.0) and not is_ordinary("0")


def test_extend_is_how_new_categories_join_the_table():
    table = navsafe_categories()
    ltap = Category("LTAP", "Left turn across path", "NHTSA pre-crash scenario 29: ...", (29,), "nhtsa")
    bigger = table.extend(ltap)
    assert bigger.codes == (*table.codes, "LTAP") and bigger.order("LTAP") == 10 and len(table) == 10
    for bad, match in [(Category("RDBT", "Another", "x", (), "user"), "already in the table"),
                       (Category("ROUND", "roundabout", "x", (), "user"), "already in the table"),
                       (Category("none", "Nothing", "x", (), "user"), "not 'none'"),
                       (Category("ordinary", "Ordinary", "x", (), "user"), "not 'none'"),
                       (Category("x1", "Lower", "x", (), "user"), "2-8 capital")]:
        with pytest.raises(ValueError, match=match):
            table.extend(bad)


def test_a_category_checks_its_fields():
    with pytest.raises(ValueError, match="outside the typology's 1-37"):
        Category("LTAP", "Left", "x", (38,), "nhtsa")
    with pytest.raises(ValueError, match="source"):
        Category("LTAP", "Left", "x", (29,), "somewhere")
    with pytest.raises(ValueError, match="non-empty"):
        Category("", "Left", "x")
    with pytest.raises(ValueError, match="already in the table"):
        CategoryTable(1, (Category("AB", "A", "x"), Category("AB", "B", "y")))
    assert validate_code("LTAP") == "LTAP"


def test_every_reader_uses_the_same_table():
    """The world's registry, the leaderboard, centaur's reproduction and curation read this table."""
    from centaur.reproduce import CATEGORY_CODES as centaur_codes
    from curation.categories import builtin_categories
    from leaderboard.stats import NAVSAFE_CODES, category_code, category_order
    from navsafe.world.scenarios import CATEGORY_CODES, CATEGORY_SCENARIOS

    names_to_codes = {name: code for code, name in TEN}
    assert CATEGORY_CODES == names_to_codes and CATEGORY_SCENARIOS == [code for code, _ in TEN]
    assert NAVSAFE_CODES == names_to_codes and list(NAVSAFE_CODES) == [name for _, name in TEN]
    assert centaur_codes == names_to_codes
    assert builtin_categories() == navsafe_categories().categories
    assert category_code("Yielding") == "YLD" and category_order(["Yielding", "Roundabout"]) == ["Roundabout", "Yielding"]
