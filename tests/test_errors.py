"""One base error class: what the CLI turns into one line (NavsafeError, OSError), and everything
else shown as the bug it is."""

from __future__ import annotations

import importlib
import inspect
import pkgutil
import re
from pathlib import Path

import pytest
import typer
from typer.testing import CliRunner

from navsafe.clikit import domain_errors
from navsafe.errors import BUG_EXIT_CODE, NavsafeError, NotFoundError

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("navsafe", "centaur", "curation", "leaderboard")
#: error classes that are not about the input: a failed demo step, the machine running out of
#: memory or disk, a worker killed (OSErrors)
NOT_INPUT = {"DemoError", "EvalInfrastructureError", "WorkerCrash"}


def _app() -> typer.Typer:
    app = typer.Typer()

    @app.command("bad-input")
    @domain_errors
    def bad_input() -> None:
        raise NavsafeError("labels.csv line 3: token abc: unknown category 'XX'\n(known: RB, YL)")

    @app.command("unknown")
    @domain_errors
    def unknown() -> None:
        raise NotFoundError("unknown category 'XX'")

    @app.command("missing-file")
    @domain_errors
    def missing_file() -> None:
        Path("/nonexistent/navsafe/file").read_text()

    @app.command("bug")
    @domain_errors
    def bug() -> None:
        {}["key"]  # noqa: B018 - a bug in our code

    @app.command("value-bug")
    @domain_errors
    def value_bug() -> None:
        int("not a number")

    @app.command("usage")
    @domain_errors
    def usage() -> None:
        raise typer.BadParameter("--k must be positive")

    return app


@pytest.mark.parametrize("command, code, expected", [
    ("bad-input", 1, "error: labels.csv line 3: token abc: unknown category 'XX'; (known: RB, YL)"),
    ("unknown", 1, "error: unknown category 'XX'"),
    ("missing-file", 1, "error: [Errno 2] No such file or directory: '/nonexistent/navsafe/file'"),
])
def test_input_errors_are_one_line_and_exit_1(command, code, expected):
    res = CliRunner().invoke(_app(), [command])
    assert res.exit_code == code
    assert res.output.strip() == expected
    assert "Traceback" not in res.output


@pytest.mark.parametrize("command, what", [("bug", "KeyError: 'key'"), ("value-bug", "ValueError: invalid literal")])
def test_anything_else_is_shown_as_a_bug(command, what):
    res = CliRunner().invoke(_app(), [command])
    assert res.exit_code == BUG_EXIT_CODE
    assert "Traceback (most recent call last)" in res.output
    assert f"navsafe bug: {what}" in res.output
    assert "not in your input" in res.output


def test_usage_errors_stay_click_s():
    res = CliRunner().invoke(_app(), ["usage"])
    assert res.exit_code == 2 and "--k must be positive" in res.output


def _modules():
    for package in PACKAGES:
        pkg = importlib.import_module(package)
        yield pkg
        for info in pkgutil.walk_packages(pkg.__path__, package + "."):
            if info.name.endswith("__main__"):
                continue
            yield importlib.import_module(info.name)


def test_every_error_class_of_ours_is_a_navsafe_error():
    found = {}
    for module in _modules():
        for name, obj in vars(module).items():
            if inspect.isclass(obj) and issubclass(obj, Exception) and obj.__module__ == module.__name__:
                found[f"{module.__name__}.{name}"] = obj
    assert len(found) >= 20
    wrong = [name for name, cls in found.items()
             if not issubclass(cls, NavsafeError) and name.rsplit(".", 1)[1] not in NOT_INPUT]
    assert wrong == []


def test_no_bare_value_or_key_errors_are_raised_by_our_code():
    """A plain ValueError or KeyError would read as a bug at the CLI: input errors raise
    NavsafeError (or a subclass)."""
    pattern = re.compile(r"raise (ValueError|KeyError)\(")
    hits = [f"{p.relative_to(ROOT)}:{i}" for package in PACKAGES for p in sorted((ROOT / package).rglob("*.py"))
            for i, line in enumerate(p.read_text().splitlines(), start=1) if pattern.search(line)]
    assert hits == []
