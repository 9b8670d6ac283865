"""``navsafe curation``: the curation sub-app, contributed through the ``navsafe.cli`` entry point."""

from __future__ import annotations

import typer

import curation

app = typer.Typer(help=(curation.__doc__ or "").split("\n")[0], no_args_is_help=True)


@app.callback()
def _group() -> None:
    """Keep this a command group even while it has one command."""


@app.command("about")
def about() -> None:
    """Say what this package holds and what is still to come."""
    typer.echo((curation.__doc__ or "").strip())
