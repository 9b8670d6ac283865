"""Reading files a user hands navsafe (a label CSV, a category map, a settings JSON, a run's
Parquet): bounded by :mod:`navsafe.limits`, and every failure one :class:`NavsafeError` line that
names the file and what was expected, never a parser's bare message."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

from navsafe import limits
from navsafe.errors import NavsafeError


def _text(path: Path, what: str) -> str:
    if not path.is_file():
        raise NavsafeError(f"{path}: no such {what}" if not path.exists() else f"{path}: not a file ({what} expected)")
    data = limits.read_bytes(path, what)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise NavsafeError(f"{path}: not UTF-8 text (byte {exc.start}: {data[exc.start:exc.start + 1]!r}); "
                           f"a {what} must be UTF-8") from None


def read_json(path: str | Path, what: str = "JSON file", expect: type | tuple[type, ...] = dict) -> Any:
    """A JSON document of type ``expect`` (an object by default), bounded in size, depth and
    values."""
    path = Path(path)
    text = _text(path, what)
    try:
        doc = json.loads(text)
    except RecursionError:
        raise limits.over("depth", f"{path}: JSON nested deeper than Python reads", 1000) from None
    except json.JSONDecodeError as exc:
        raise NavsafeError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno} column {exc.colno})") from None
    except ValueError as exc:  # an integer of more than 4300 digits
        raise NavsafeError(f"{path}: not readable JSON ({str(exc).splitlines()[0][:200]})") from None
    if not isinstance(doc, expect):
        names = " or ".join(t.__name__ for t in (expect if isinstance(expect, tuple) else (expect,)))
        kind = {"dict": "an object", "list": "a list"}
        raise NavsafeError(f"{path}: the JSON is {kind.get(type(doc).__name__, type(doc).__name__)}, expected "
                           f"{' or '.join(kind.get(n, n) for n in names.split(' or '))}")
    limits.check_value(doc, str(path))
    return doc


def read_csv(path: str | Path, what: str = "CSV file", columns: tuple[str, ...] = ()) -> Any:
    """A CSV as a pandas DataFrame of strings, bounded in size and rows; ``columns`` must all be
    present (the message lists what was found)."""
    import pandas as pd

    path = Path(path)
    text = _text(path, what)
    try:
        frame = pd.read_csv(io.StringIO(text), dtype=str, keep_default_na=False)
    except pd.errors.EmptyDataError:
        raise NavsafeError(f"{path}: empty {what} (expected a header line: {', '.join(columns) or 'columns'})") from None
    except (pd.errors.ParserError, ValueError) as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise NavsafeError(f"{path}: not a readable CSV ({first[:200]})") from None
    limits.check("rows", str(path), len(frame))
    missing = [c for c in columns if c not in frame.columns]
    if missing:
        found = ", ".join(map(str, frame.columns[:8])) or "none"
        raise NavsafeError(f"{path}: missing column(s) {', '.join(missing)} (found {found}); expected "
                           f"{', '.join(columns)}")
    for col in frame.columns:
        longest = int(frame[col].str.len().max()) if len(frame) else 0
        if longest > limits.limits().string_chars:
            raise limits.over("string_chars", f"{path}: column {str(col)[:40]}: a value", longest)
    return frame


def parquet_rows(path: str | Path, what: str = "Parquet file") -> int:
    """Rows of a Parquet file from its footer (no row is decoded), checked against ``rows``;
    a file that is not Parquet is one line naming it."""
    import pyarrow.parquet as pq

    path = Path(path)
    if not path.is_file():
        raise NavsafeError(f"{path}: no such {what}")
    limits.check("file_bytes", f"{path}: {what}", path.stat().st_size)
    try:
        rows = pq.ParquetFile(path).metadata.num_rows
    except Exception as exc:  # noqa: BLE001 - arrow raises several types for bad files
        raise NavsafeError(f"{path}: not a readable Parquet file ({str(exc).splitlines()[0][:200]})") from None
    limits.check("rows", str(path), rows)
    return rows


def read_parquet(path: str | Path, what: str = "Parquet file") -> Any:
    """A Parquet file as a pandas DataFrame, after :func:`parquet_rows`."""
    import pandas as pd

    parquet_rows(path, what)
    try:
        return pd.read_parquet(path)
    except Exception as exc:  # noqa: BLE001
        raise NavsafeError(f"{path}: not a readable Parquet file ({str(exc).splitlines()[0][:200]})") from None


def dataclass_from_json(cls: type, data: Any, where: str, defaults: dict[str, Any] | None = None) -> Any:
    """``cls(**data)`` for a dataclass, after checking ``data`` against its field types (``int``,
    ``float``, ``bool``, ``str``, ``tuple[...]``, ``X | None``): one line naming ``where``, the
    field and what was expected, instead of whatever the wrong type breaks later (a string for a
    number reaches ``%`` as string formatting). ``defaults`` fill fields an older file lacks."""
    import dataclasses
    import typing

    if not isinstance(data, dict):
        raise NavsafeError(f"{where}: is {type(data).__name__}, expected an object of {cls.__name__} fields")
    hints = typing.get_type_hints(cls)
    names = [f.name for f in dataclasses.fields(cls) if f.init]
    unknown = sorted(set(data) - set(names))
    if unknown:
        raise NavsafeError(f"{where}: unknown field(s) {', '.join(map(str, unknown[:5]))} (a {cls.__name__} has "
                           f"{', '.join(names)})")
    out = {**(defaults or {}), **data}
    for name in names:
        if name in out:
            out[name] = _typed(out[name], hints[name], f"{where}: field {name}")
    try:
        return cls(**out)
    except TypeError as exc:  # a required field missing
        raise NavsafeError(f"{where}: {exc}") from None


def _typed(value: Any, hint: Any, where: str) -> Any:
    import types
    import typing

    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return _typed(value, inner[0], where) if len(inner) == 1 else value
    if hint is bool:
        if isinstance(value, bool):
            return value
        raise NavsafeError(f"{where}: {value!r} is {type(value).__name__}, expected true or false")
    if hint is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise NavsafeError(f"{where}: {value!r} is {type(value).__name__}, expected an integer")
    if hint is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        raise NavsafeError(f"{where}: {value!r} is {type(value).__name__}, expected a number")
    if hint is str:
        if isinstance(value, str):
            return value
        raise NavsafeError(f"{where}: {value!r} is {type(value).__name__}, expected a string")
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise NavsafeError(f"{where}: {value!r} is {type(value).__name__}, expected a list")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_typed(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise NavsafeError(f"{where}: {len(value)} values, expected {len(args)}")
        return tuple(_typed(v, a, f"{where}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    return value
