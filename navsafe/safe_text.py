"""Names given by users are data, never markup: one check of a name, and the escaping each output
format needs (spreadsheets). Used by the board (entry names) and curation (curator and category
names in exports)."""

from __future__ import annotations

from navsafe.errors import NavsafeError

#: a spreadsheet reads a cell starting with one of these as a formula (CSV injection)
FORMULA_START = ("=", "+", "-", "@", "\t", "\r")


def csv_cell(text: object) -> str:
    """A value as a spreadsheet shows it and never runs it: a leading formula character gets a
    ``'`` before it (OWASP's advice); line breaks become spaces."""
    text = str(text)
    if "\n" in text or "\r" in text:
        text = " ".join(text.split())
    return "'" + text if text.startswith(FORMULA_START) else text


def md_cell(text: object) -> str:
    """A table cell's text as Markdown shows it and never as markup: HTML's ``& < >`` as entities
    (viewers that allow HTML render none of it), Markdown's emphasis (``*``), code and link characters
    escaped, the cell separator escaped, and line breaks as spaces (a newline would split the row)."""
    text = " ".join(str(text).split())
    text = text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    for ch in ("\\", "`", "*", "[", "]", "|"):  # not "_": CommonMark never emphasises inside a word
        text = text.replace(ch, "\\" + ch)
    return text


def terminal(text: object) -> str:
    """``text`` as a terminal may print it: every non-printable character (an escape sequence's
    ESC, a line break, a tab) written as its escape (``\\x1b``), so a name cannot clear the screen
    of whoever runs ``curate status``."""
    text = str(text)
    if text.isprintable():
        return text
    return "".join(ch if ch.isprintable() else ascii(ch)[1:-1] for ch in text)


def check_text(text: str, what: str = "text", max_len: int = 1000) -> str:
    """A longer text (a category's definition): non-empty, at most ``max_len`` characters, no
    terminal escape or other control character but line breaks."""
    if not isinstance(text, str) or not text.strip():
        raise NavsafeError(f"{what}: give a non-empty text")
    if len(text) > max_len:
        raise NavsafeError(f"{what}: {len(text)} characters, at most {max_len}")
    if any(not ch.isprintable() and ch != "\n" for ch in text):
        raise NavsafeError(f"{what}: holds a control character (a tab, a terminal escape)")
    return text


def check_name(name: str, what: str = "name", max_len: int = 80) -> str:
    """``name`` if it is printable (no line break, tab or terminal escape) and at most ``max_len``
    characters; ValueError naming ``what`` otherwise."""
    if not isinstance(name, str) or not name.strip():
        raise NavsafeError(f"{what} {name!r}: give a non-empty name")
    if len(name) > max_len:
        raise NavsafeError(f"{what}: {len(name)} characters, at most {max_len}")
    if any(not ch.isprintable() for ch in name):
        raise NavsafeError(f"{what} {name!r}: holds a control character (a line break, a tab, a terminal escape)")
    return name
