"""The one ``navsafe`` command line.

The root names its sub-apps by ``"module:attr"`` target and imports them only when the CLI is
built (:func:`build_app`, called by :func:`main`), never when ``navsafe`` is imported. Packages
that build on navsafe (``centaur``, ``curation``, ``leaderboard``, or a user's own) contribute
sub-apps through the ``navsafe.cli`` entry-point group, so ``navsafe`` imports none of them.
A target is a ``typer.Typer`` (a sub-app: ``navsafe scenes ls``) or a plain function (one
command: ``navsafe eval``). Sub-app modules import their heavy dependencies inside commands.
"""

from __future__ import annotations

import importlib
import sys
from collections.abc import Callable
from importlib import metadata
from typing import Any

import typer

from navsafe import __version__

#: Built-in sub-apps and commands of the navsafe package: name -> "module:attr".
BUILTIN_COMMANDS: dict[str, str] = {
    "scenes": "navsafe.scenes_cli:app",
    "pdms": "navsafe.pdms.cli:app",
    "eval": "navsafe.evaluate.cli:eval_command",
    "world": "navsafe.world.cli:app",
    "demo": "navsafe.demo_cli:demo_command",
}

ENTRY_POINT_GROUP = "navsafe.cli"


def plugin_commands() -> dict[str, str]:
    """Sub-apps contributed by installed packages through the ``navsafe.cli`` entry points."""
    return {ep.name: ep.value for ep in metadata.entry_points(group=ENTRY_POINT_GROUP)}


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"navsafe {__version__}")
        raise typer.Exit()


def _root_callback(
    version: bool = typer.Option(False, "--version", callback=_version_callback, is_eager=True,
                                 help="Print the navsafe version and exit."),
) -> None:
    """navsafe: safety-critical evaluation of end-to-end driving planners (NAVSIM-faithful PDMS,
    navsafe categories, Centaur)."""


def _resolve(target: str) -> Any:
    module_name, _, attr = target.partition(":")
    return getattr(importlib.import_module(module_name), attr)


def _plain_usage_names() -> None:
    """typer (>= 0.2x) writes a required argument as ``{token}`` in usage lines; write ``TOKEN``
    as click and the docs do. (A no-op on a typer without that hook.)"""
    from typer import core

    if not hasattr(core.TyperArgument, "_usage_display_name") or getattr(core.TyperArgument, "_navsafe", False):
        return

    def usage_name(self) -> str:
        name = self.display_name_raw.upper()
        name = name if self.required else f"[{name}]"
        return name + ("..." if self.nargs != 1 else "")

    core.TyperArgument._usage_display_name = usage_name
    core.TyperArgument._navsafe = True
    _no_bool_metavar()


def _no_bool_metavar() -> None:
    """typer (>= 0.2x) shows ``<bool>`` beside every flag (``--help``, ``--version``); a flag takes
    no value, so show none. (A no-op on a typer without that method.)"""
    from typer import core

    option = getattr(core, "TyperOption", None)
    if option is None or not hasattr(option, "display_type_rich") or getattr(option, "_navsafe_flags", False):
        return
    original = option.display_type_rich

    def display_type_rich(self, ctx):
        if getattr(self, "is_flag", False) and self.metavar is None:
            return None
        return original(self, ctx)

    option.display_type_rich = display_type_rich
    option._navsafe_flags = True
    _fold_long_words()


def _fold_long_words() -> None:
    """typer's option help cuts a word longer than its column with an ellipsis (a path such as
    ``DATA_ROOT/scene_filters/NAME.yaml`` at 80 columns); fold it onto the next line instead, so
    no help page loses text. (A no-op on a typer without that helper.)"""
    from typer import rich_utils

    helper = getattr(rich_utils, "_get_parameter_help", None)
    if helper is None or getattr(helper, "_navsafe", False):
        return

    def folded(*args, **kwargs):
        columns = helper(*args, **kwargs)
        for item in getattr(columns, "renderables", ()):
            if hasattr(item, "overflow"):
                item.overflow = "fold"
        return columns

    folded._navsafe = True
    rich_utils._get_parameter_help = folded

    class FoldingTable(rich_utils.Table):  # the option-name column folds too (--no-supplementary)
        def add_row(self, *renderables, **kwargs):
            super().add_row(*renderables, **kwargs)
            for column in self.columns:
                column.overflow = "fold"

    rich_utils.Table = FoldingTable


def build_app(extra: dict[str, str] | None = None, strict: bool = False) -> typer.Typer:
    """The root typer app with every built-in and plugin sub-app attached.

    A plugin (or a not yet built module) that fails to import is skipped with one line on stderr,
    so one broken package cannot take the whole CLI down; ``strict=True`` raises instead.
    """
    _plain_usage_names()
    app = typer.Typer(name="navsafe", no_args_is_help=True, add_completion=True,
                      context_settings={"help_option_names": ["-h", "--help"]})
    app.callback()(_root_callback)
    targets = {**BUILTIN_COMMANDS, **plugin_commands(), **(extra or {})}
    for name, target in targets.items():
        try:
            obj = _resolve(target)
        except (ImportError, AttributeError) as exc:
            if strict:
                raise
            print(f"navsafe: sub-app '{name}' ({target}) unavailable: {exc}", file=sys.stderr)
            continue
        if isinstance(obj, typer.Typer):
            app.add_typer(obj, name=name)
        elif isinstance(obj, Callable):  # type: ignore[arg-type]
            app.command(name)(obj)
        else:
            raise TypeError(f"CLI target {target!r} is neither a typer.Typer nor a function")
    return app


def main() -> None:  # console-script entry point
    build_app()(prog_name="navsafe")


if __name__ == "__main__":
    main()
