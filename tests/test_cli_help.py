"""Every help page is whole at 80 columns: no text cut with an ellipsis, no ``<bool>`` beside a
flag; ``--version`` prints one clean line; shell completion is offered."""

from __future__ import annotations

import typer
from typer.testing import CliRunner

from navsafe import __version__
from navsafe.cli import build_app

runner = CliRunner()


def _paths(command, path=()):
    yield list(path)
    for name, sub in getattr(command, "commands", {}).items():
        yield from _paths(sub, (*path, name))


def test_every_help_page_is_whole_at_80_columns():
    app = build_app()
    pages = list(_paths(typer.main.get_command(app)))
    assert len(pages) > 30
    cut = []
    for path in pages:
        out = runner.invoke(app, [*path, "--help"], env={"COLUMNS": "80", "TERM": "dumb"}).output
        assert "Usage:" in out, path
        if "…" in out or "<bool>" in out or any(len(line) > 80 for line in out.splitlines()):
            cut.append(" ".join(path) or "(root)")
    assert not cut, f"help pages cut or too wide at 80 columns: {cut}"


def test_version_and_completion():
    app = build_app()
    r = runner.invoke(app, ["--version"])
    assert r.exit_code == 0 and r.output == f"navsafe {__version__}\n"
    out = runner.invoke(app, ["--help"], env={"COLUMNS": "80"}).output
    assert "--install-completion" in out and "--show-completion" in out


def test_small_messages_say_what_is_wrong(tmp_path):
    """issue 28 item 14 (part): an empty --format is refused; --out naming a file says so."""
    app = build_app()
    r = runner.invoke(app, ["leaderboard", "report", "--board", str(tmp_path / "b"), "--out", str(tmp_path / "r"),
                            "--format", ""])
    assert r.exit_code == 1 and "names no format" in r.output
    f = tmp_path / "file.txt"
    f.write_text("x")
    r = runner.invoke(app, ["world", "generate", "--out", str(f), "--preset", "tiny"])
    assert r.exit_code == 1 and "is a file, not a folder" in r.output, r.output
