"""navsafe's one base error class: a problem with what the user gave, said in one line.

Every error that navsafe, centaur, curation and leaderboard raise about their input (a file, an
option, a token, a name, a limit) is a :class:`NavsafeError`. The CLI turns exactly these (and
``OSError``: a missing file, a full disk, a permission) into ``error: MESSAGE`` and exit code 1.
Anything else that escapes a command is a bug in navsafe: the CLI says so, prints the traceback
and exits with :data:`BUG_EXIT_CODE`.

``NavsafeError`` is a ``ValueError`` so that library callers who catch ``ValueError`` keep
working; :class:`NotFoundError` is also a ``KeyError`` (an unknown name or id).
"""

from __future__ import annotations

#: exit code of a command that stopped on a bug in navsafe (EX_SOFTWARE of sysexits.h)
BUG_EXIT_CODE = 70


class NavsafeError(ValueError):
    """A problem with the user's input or data; its message names the file, token or field and
    what was expected."""


class NotFoundError(NavsafeError, KeyError):
    """An unknown name, id or token (also a ``KeyError``); ``str()`` is the message, unquoted."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class LimitError(NavsafeError):
    """An input over one of navsafe's documented limits (:mod:`navsafe.limits`); the message names
    the limit and how to raise it."""
