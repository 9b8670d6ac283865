"""Bounds on what a user or a submitter may hand navsafe: file size, rows, seeds, nesting depth,
string length. Over a bound, one line names the bound and how to raise it.

Each bound has a default sized well above what the benchmark needs (navtest has about 12,000
scenes; NAVSIM's own submission.pkl of one seed is a few MB) and can be raised or lowered with an
environment variable ``NAVSAFE_LIMIT_<NAME>`` (e.g. ``NAVSAFE_LIMIT_FILE_BYTES=1000000000``).
docs/security.md lists them.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

from navsafe.errors import LimitError, NavsafeError

ENV_PREFIX = "NAVSAFE_LIMIT_"


@dataclass(frozen=True)
class Limits:
    """The bounds (defaults; :func:`limits` reads the environment's overrides)."""

    #: bytes of one input file (a submission, a CSV of labels, a JSON of settings)
    file_bytes: int = 128 * 2**20
    #: rows of one table, trajectories of one seed, labels of one import
    rows: int = 200_000
    #: seeds (NAVSIM ``predictions``) in one submission file
    seeds: int = 16
    #: nesting depth of a metadata or settings value (a dict in a list in a dict: 3)
    depth: int = 16
    #: characters of one string (a metadata value, a token, a name in a file)
    string_chars: int = 10_000
    #: values (dict entries, list items, scalars) in one metadata or settings value, counted as
    #: read (a list repeated by reference counts once per reference)
    values: int = 100_000

    @staticmethod
    def env_name(name: str) -> str:
        return ENV_PREFIX + name.upper()


#: what each bound counts
UNITS = {"file_bytes": "bytes", "rows": "rows", "seeds": "seeds", "depth": "levels of nesting",
         "string_chars": "characters", "values": "values"}


def limits() -> Limits:
    """The bounds in force: defaults, overridden by ``NAVSAFE_LIMIT_<NAME>`` variables."""
    given: dict[str, int] = {}
    for f in fields(Limits):
        var = Limits.env_name(f.name)
        raw = os.environ.get(var)
        if raw is None or not raw.strip():
            continue
        try:
            value = int(raw.strip().replace("_", ""))
        except ValueError:
            raise NavsafeError(f"${var}={raw[:40]!r}: expected a whole number") from None
        if value < 1:
            raise NavsafeError(f"${var}={value}: expected a number >= 1")
        given[f.name] = value
    return Limits(**given)


def over(name: str, what: str, value: int) -> LimitError:
    """The error for ``what`` having ``value`` where the bound ``name`` allows less."""
    bound = getattr(limits(), name)
    return LimitError(f"{what}: {value:,} {UNITS[name]}, over the limit of {bound:,} "
                      f"(raise it with ${Limits.env_name(name)})")


def check(name: str, what: str, value: int) -> None:
    """Raise :class:`LimitError` when ``value`` exceeds the bound ``name``."""
    if value > getattr(limits(), name):
        raise over(name, what, value)


def read_bytes(path: str | Path, what: str = "file") -> bytes:
    """A file's bytes, refused (before reading) when over ``file_bytes``. Reads at most one byte
    more than the bound, so a file that grows while read is refused too."""
    path = Path(path)
    bound = limits().file_bytes
    size = path.stat().st_size
    if size > bound:
        raise over("file_bytes", f"{path}: {what}", size)
    with path.open("rb") as fh:
        data = fh.read(bound + 1)
    if len(data) > bound:
        raise over("file_bytes", f"{path}: {what}", len(data))
    return data


def check_value(value: Any, what: str) -> None:
    """Walk a JSON-like value (dicts, lists, tuples, scalars) without recursion: refuse it when it
    is nested deeper than ``depth``, holds more than ``values`` values, a string longer than
    ``string_chars``, or contains itself (a pickle can build a list that holds itself)."""
    bound = limits()
    count = 0
    for depth, item, path_ids in _walk(value):
        count += 1
        if count > bound.values:
            raise over("values", what, count)
        if depth > bound.depth:
            raise over("depth", what, depth)
        if isinstance(item, (str, bytes)) and len(item) > bound.string_chars:
            raise over("string_chars", f"{what}: a string", len(item))
        if isinstance(item, (dict, list, tuple)) and id(item) in path_ids:
            raise LimitError(f"{what}: holds itself (a circular reference)")


def _walk(value: Any) -> Iterator[tuple[int, Any, frozenset[int]]]:
    """(depth, item, ids of the containers above it) for every item, depth first."""
    stack: list[tuple[int, Any, frozenset[int]]] = [(0, value, frozenset())]
    while stack:
        depth, item, above = stack.pop()
        yield depth, item, above
        if isinstance(item, (dict, list, tuple)) and id(item) not in above:
            inner = above | {id(item)}
            children = list(item.keys()) + list(item.values()) if isinstance(item, dict) else list(item)
            stack.extend((depth + 1, child, inner) for child in children)
