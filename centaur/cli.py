"""``navsafe centaur``: the centaur sub-app, contributed through the ``navsafe.cli`` entry point."""

from __future__ import annotations

import typer

import centaur

app = typer.Typer(help=(centaur.__doc__ or "").split("\n")[0], no_args_is_help=True)


@app.callback()
def _group() -> None:
    """Keep this a command group even while it has one command."""


@app.command("about")
def about() -> None:
    """Say what this package holds and what is still to come."""
    typer.echo((centaur.__doc__ or "").strip())
