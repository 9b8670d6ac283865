"""Names given by users are data, never markup: one check of a name, and the escaping each output
format needs (spreadsheets). Used by the board (entry names) and curation (curator and category
names in exports)."""

from __future__ import annotations

#: a spreadsheet reads a cell starting with one of these as a formula (CSV injection)
FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def csv_cell(text: object) -> str:
    """A value as a spreadsheet shows it and never runs it: a leading formula character gets a
    ``'`` before it (OWASP's advice); line breaks become spaces."""
    text = str(text)
    if "\n" in text or "\r" in text:
        text = " ".join(text.split())
    return "'" + text if text.startswith(FORMULA_START) else text


def check_name(name: str, what: str = "name", max_len: int = 80) -> str:
    """``name`` if it is printable (no line break, tab or terminal escape) and at most ``max_len``
    characters; ValueError naming ``what`` otherwise."""
    if not isinstance(name, str) or not name.strip():
        raise ValueError(f"{what} {name!r}: give a non-empty name")
    if len(name) > max_len:
        raise ValueError(f"{what}: {len(name)} characters, at most {max_len}")
    if any(not ch.isprintable() for ch in name):
        raise ValueError(f"{what} {name!r}: holds a control character (a line break, a tab, a terminal escape)")
    return name
