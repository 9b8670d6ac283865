"""Scenario generators of the embedded world: one module per category, plus ordinary driving.

A module defines ``SPECS``, a list of :class:`~navsafe.world.scenarios.common.ScenarioSpec`; the
registry below collects them from every module of this package, so adding a category is adding
a file. A generator places the ego (the privileged rule-based driver) and the traffic on a site
and returns a :class:`~navsafe.world.scenarios.common.Setup`. The category and the event window
go to the sidecar manifest, never into what agents see.

The categories themselves (codes, names, table order) are :func:`navsafe.categories.navsafe_categories`:
a generator named by a category code must produce that category's name, and the categories come
in the table's order (a generator for a category the table lacks sorts after, by ``rank``).
"""

from __future__ import annotations

import importlib
import pkgutil

from navsafe.categories import ORDINARY, navsafe_categories
from navsafe.errors import NavsafeError
from navsafe.world.scenarios.common import ScenarioSpec, Setup
from navsafe.world.scenarios.right_of_way import apply_right_of_way

_NOT_GENERATORS = {"common", "right_of_way"}


def _collect() -> dict[str, ScenarioSpec]:
    specs: dict[str, ScenarioSpec] = {}
    for info in sorted(pkgutil.iter_modules(__path__), key=lambda m: m.name):
        if info.name in _NOT_GENERATORS or info.name.startswith("_"):
            continue
        module = importlib.import_module(f"{__name__}.{info.name}")
        for spec in getattr(module, "SPECS", ()):
            if spec.name in specs:
                raise NavsafeError(f"scenario {spec.name!r} is defined twice ({info.name}.py)")
            _check_against_table(spec, info.name)
            specs[spec.name] = spec
    return specs


def _check_against_table(spec: ScenarioSpec, module: str) -> None:
    """A generator named by a code of navsafe's table makes that category, under its name."""
    table = navsafe_categories()
    cat = table.find(spec.name)
    if cat is not None and (cat.code != spec.name or cat.name != spec.category):
        raise NavsafeError(f"scenario {spec.name!r} ({module}.py) makes {spec.category!r}, but navsafe.categories "
                         f"names {cat.code} {cat.name!r}")
    if cat is None and spec.category != ORDINARY and spec.category in table:
        raise NavsafeError(f"scenario {spec.name!r} ({module}.py) makes {spec.category!r}: name it by that "
                         f"category's code, {table.code_of(spec.category)}")


def _table_order(spec: ScenarioSpec) -> tuple[int, int, str]:
    table = navsafe_categories()
    return (table.order(spec.name), 0, spec.name) if spec.name in table.codes else (len(table), spec.rank, spec.name)


#: every generator by name (category code or ordinary generator name)
SCENARIOS: dict[str, ScenarioSpec] = _collect()
#: category codes in table order (navsafe.categories, then any others by rank and code)
CATEGORY_SCENARIOS: list[str] = [s.name for s in sorted(SCENARIOS.values(), key=_table_order)
                                 if s.category != ORDINARY]
#: full category name -> code
CATEGORY_CODES: dict[str, str] = {SCENARIOS[c].category: c for c in CATEGORY_SCENARIOS}

__all__ = ["CATEGORY_CODES", "CATEGORY_SCENARIOS", "SCENARIOS", "ScenarioSpec", "Setup", "apply_right_of_way"]
