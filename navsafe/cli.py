"""The one ``navsafe`` command line.

The root knows its sub-apps by name and ``"module:attr"`` target only; a sub-app's module is
imported when that sub-app is invoked (or when ``--help`` lists it), never at import time of
``navsafe``. Packages that build on navsafe (``centaur``, ``curation``, ``leaderboard``, or a
user's own) contribute sub-apps through the ``navsafe.cli`` entry-point group, so ``navsafe``
imports none of them.

Every target is a ``typer.Typer``: one with several commands becomes a group
(``navsafe scenes ls``), one with a single command becomes that command (``navsafe eval``).
"""

from __future__ import annotations

import importlib
from importlib import metadata

import click
import typer

from navsafe import __version__

#: Built-in sub-apps of the navsafe package: name -> ("module:attr", one-line help).
BUILTIN_SUBAPPS: dict[str, tuple[str, str]] = {
    "scenes": ("navsafe.data.cli:app", "List NAVSIM-format scenes and render them."),
    "pdms": ("navsafe.pdms.cli:app", "PDM Score tools: parity against NAVSIM's own scores."),
    "eval": ("navsafe.evaluate.cli:app", "Evaluate an agent: metric caches, PDMS per token."),
    "world": ("navsafe.world.cli:app", "Generate the embedded synthetic world."),
}

ENTRY_POINT_GROUP = "navsafe.cli"


def _plugin_subapps() -> dict[str, tuple[str, str]]:
    found: dict[str, tuple[str, str]] = {}
    for ep in metadata.entry_points(group=ENTRY_POINT_GROUP):
        found[ep.name] = (ep.value, f"({ep.value.split(':')[0].split('.')[0]}) sub-app")
    return found


def _load_target(target: str) -> click.Command:
    module_name, _, attr = target.partition(":")
    module = importlib.import_module(module_name)
    obj = getattr(module, attr)
    if isinstance(obj, typer.Typer):
        return typer.main.get_command(obj)
    if isinstance(obj, click.Command):
        return obj
    raise TypeError(f"CLI target {target!r} is neither a typer.Typer nor a click.Command")


class LazyGroup(click.Group):
    """A click group whose sub-commands are imported on first use."""

    def __init__(self, *args, subapps: dict[str, tuple[str, str]], **kwargs):
        super().__init__(*args, **kwargs)
        self._subapps = subapps
        self._loaded: dict[str, click.Command] = {}

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(set(self._subapps) | set(super().list_commands(ctx)))

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        if cmd_name in self._loaded:
            return self._loaded[cmd_name]
        if cmd_name not in self._subapps:
            return super().get_command(ctx, cmd_name)
        target, help_text = self._subapps[cmd_name]
        try:
            cmd = _load_target(target)
        except ModuleNotFoundError as exc:  # a sub-app whose module is not built (yet) or a broken plugin
            cmd = click.Command(
                cmd_name,
                help=f"{help_text} [unavailable: {exc}]",
                callback=lambda: _fail(f"sub-app '{cmd_name}' is unavailable: {exc}"),
            )
        if not cmd.help and help_text:
            cmd.help = help_text
        cmd.name = cmd_name
        self._loaded[cmd_name] = cmd
        return cmd

    def format_commands(self, ctx: click.Context, formatter: click.HelpFormatter) -> None:
        # List from the registry's help text so `navsafe --help` imports nothing heavy.
        rows = [(name, self._subapps[name][1]) for name in sorted(self._subapps)]
        if rows:
            with formatter.section("Commands"):
                formatter.write_dl(rows)


def _fail(message: str) -> None:
    raise click.ClickException(message)


def _version_callback(ctx: click.Context, _param: click.Parameter, value: bool) -> None:
    if value and not ctx.resilient_parsing:
        click.echo(f"navsafe {__version__}")
        ctx.exit()


def build_cli() -> click.Group:
    """The root click group: built-in sub-apps plus those of installed plugins."""
    subapps = {**BUILTIN_SUBAPPS, **_plugin_subapps()}
    return LazyGroup(
        name="navsafe",
        help=(
            "navsafe: safety-critical evaluation of end-to-end driving planners "
            "(NAVSIM-faithful PDMS, navsafe categories, Centaur)."
        ),
        subapps=subapps,
        params=[
            click.Option(
                ["--version"],
                is_flag=True,
                expose_value=False,
                is_eager=True,
                callback=_version_callback,
                help="Print the navsafe version and exit.",
            )
        ],
        context_settings={"help_option_names": ["-h", "--help"]},
    )


cli = build_cli()


def main() -> None:  # console-script entry point
    cli(prog_name="navsafe")
