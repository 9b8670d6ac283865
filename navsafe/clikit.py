"""Shared pieces of navsafe's typer sub-apps: data-root options, one-line errors, progress."""

from __future__ import annotations

import contextlib
import functools
import importlib
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.text import Text

from navsafe.errors import BUG_EXIT_CODE, NavsafeError

# Markup is off: nothing printed (paths, tokens, error text) is ever read as rich markup; styled
# parts are rich ``Text``. In a log (not a terminal) lines are not wrapped at 80 columns.
console = Console(markup=False, highlight=False, width=None if sys.stdout.isatty() else 250)
err_console = Console(stderr=True, markup=False, highlight=False, width=None if sys.stderr.isatty() else 250)


def styled(*parts: str | tuple[str, str]) -> Text:
    """Plain text with styled parts: ``styled(("SYNTHETIC DATA", "bold yellow"), " world ...")``."""
    return Text.assemble(*parts)

F = TypeVar("F", bound=Callable[..., Any])

DataRootOption = typer.Option(None, "--data-root", is_eager=True, help="OpenScene root (navsim_logs/, sensor_blobs/); default $OPENSCENE_DATA_ROOT.")
MapsRootOption = typer.Option(None, "--maps-root", help="nuPlan maps root; default $NUPLAN_MAPS_ROOT, else DATA_ROOT/maps.")
SplitOption = typer.Option("test", "--split", help="Log folder under navsim_logs/ (test = navtest, trainval = navtrain).")
#: the scene filters a data root holds by name (``DATA_ROOT/scene_filters/<name>.yaml``; the
#: embedded world writes them), as NAVSIM users name splits
DATA_ROOT_FILTERS: tuple[str, ...] = ("navtest", "navtrain", "navsafe", "navval")
#: where a NAVSIM checkout ($NAVSIM_DEVKIT_ROOT) keeps its scene filters
NAVSIM_FILTER_DIR = "navsim/planning/script/config/common/train_test_split/scene_filter"


def _filter_path(ctx: typer.Context, value: Path | None) -> Path | None:
    """``--filter``: a YAML path, a split name the data root holds (navtest, navtrain, navsafe,
    navval, and their ``_all`` versions; else that name in ``$NAVSIM_DEVKIT_ROOT``'s scene
    filters), or the name of a shipped filter (``navsafe_two_stage``, ...)."""
    if value is None or value.is_file() or value.suffix:
        return value
    from navsafe.splits import builtin_filter_names, builtin_filter_path

    name = str(value)
    if name in builtin_filter_names():
        return builtin_filter_path(name)
    base = name[: -len("_all")] if name.endswith("_all") else name
    root = (ctx.params.get("data_root") if ctx is not None else None) or os.environ.get("OPENSCENE_DATA_ROOT")
    if base in DATA_ROOT_FILTERS:
        if root is None:
            raise typer.BadParameter(f"{name}: a split of the data root, but no --data-root (or $OPENSCENE_DATA_ROOT) "
                                     "is given")
        from navsafe.data.root import DataRoot

        path = DataRoot(root).filter_path(name)
        if path.is_file():
            return path
        devkit = os.environ.get("NAVSIM_DEVKIT_ROOT")
        theirs = Path(devkit) / NAVSIM_FILTER_DIR / f"{name}.yaml" if devkit else None
        if theirs is not None and theirs.is_file():  # a NAVSIM checkout's filter of that name
            return theirs
        raise typer.BadParameter(f"{name}: {path} does not exist" + (f", nor {theirs}" if theirs else
                                 " and $NAVSIM_DEVKIT_ROOT is not set") + " (the embedded world writes navtest, "
                                 "navtrain, navsafe and navval; real data: give the YAML's path)")
    raise typer.BadParameter(f"{value}: no such file, nor a split of the data root ({', '.join(DATA_ROOT_FILTERS)}), "
                             f"nor a shipped filter ({', '.join(builtin_filter_names())})")


FilterOption = typer.Option(None, "--filter", callback=_filter_path,
                            help="NAVSIM scene-filter YAML; or a split of the data root by name (navtest, navtrain, "
                                 "navsafe, navval: DATA_ROOT/scene_filters/<name>.yaml); or a shipped one "
                                 "(navsafe_two_stage, warmup_navsafe_two_stage_extended); default: 4 history + 10 "
                                 "future frames, interval 1.")


def _cli_exceptions() -> tuple[type[BaseException], ...]:
    """The exceptions click and typer use to end a command (usage errors, Exit, Abort): they pass
    through. typer >= 0.2x carries its own copy of click (``typer._click``) besides click."""
    found: set[type[BaseException]] = {typer.Exit, typer.Abort}
    for name in ("click.exceptions", "typer._click.exceptions"):
        try:
            module = importlib.import_module(name)
        except ImportError:
            continue
        found |= {getattr(module, n) for n in ("ClickException", "Exit", "Abort") if hasattr(module, n)}
    return tuple(found)


_CLI_EXCEPTIONS = _cli_exceptions()


def domain_errors(func: F) -> F:
    """Run a command: a :class:`~navsafe.errors.NavsafeError` (bad input, said in one line) or an
    ``OSError`` (a file, the disk, a permission) becomes ``error: MESSAGE`` and exit code 1; any
    other exception is a bug in navsafe and is shown as one (its traceback, exit code 70)."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except (NavsafeError, OSError) as exc:
            print_error(exc)
            raise typer.Exit(1) from None
        except _CLI_EXCEPTIONS:
            raise
        except Exception as exc:  # noqa: BLE001 - everything else is ours to fix
            print_bug(exc)
            raise typer.Exit(BUG_EXIT_CODE) from None

    return wrapper  # type: ignore[return-value]


def print_bug(exc: BaseException) -> None:
    """A bug in navsafe, said as one: the traceback, then one line saying it is not the input."""
    err_console.print("".join(traceback.format_exception(exc)).rstrip(), highlight=False, soft_wrap=True)
    err_console.print(Text.assemble(("navsafe bug: ", "bold red"),
                                    one_line(f"{type(exc).__name__}: {exc}"),
                                    " (this is a fault in navsafe, not in your input; please report it with the "
                                    "traceback above)"), highlight=False, soft_wrap=True)


def one_line(message: object) -> str:
    """A message as one line of plain text (line breaks become '; ')."""
    return "; ".join(part.strip() for part in str(message).splitlines() if part.strip())


def print_error(message: object) -> None:
    """``error: MESSAGE`` on stderr, one line, plain text: nothing in it is read as rich markup."""
    err_console.print(Text.assemble(("error: ", "bold red"), one_line(message)), highlight=False, soft_wrap=True)


def print_warning(message: object) -> None:
    """``warning: MESSAGE`` on stderr, one line, plain text."""
    err_console.print(Text.assemble(("warning: ", "bold yellow"), one_line(message)), highlight=False, soft_wrap=True)


@contextlib.contextmanager
def progress_bars(*descriptions: str) -> Iterator[list[Callable[[int, int, str], None]]]:
    """Progress as ``progress(done, total, what)`` callbacks: rich bars (one live display) on a
    terminal; elsewhere (CI logs, ``| tee``) a plain line per task every 10 s or 10 %, with counts,
    rate and ETA."""
    if not err_console.is_terminal:
        yield [_LineProgress(d) for d in descriptions]
        return
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                  TextColumn("{task.fields[what]}"), TimeElapsedColumn(), console=err_console,
                  transient=True) as bar:
        callbacks = []
        for description in descriptions:
            task = bar.add_task(description, total=None, what="")

            def update(done: int, total: int, what: str, _task=task) -> None:
                bar.update(_task, completed=done, total=total, what=what)

            callbacks.append(update)
        yield callbacks


class _LineProgress:
    """``progress(done, total, what)`` printing a plain line now and then (for logs)."""

    def __init__(self, description: str, every_s: float = 10.0) -> None:
        self.description = description
        self.every_s = every_s
        self.t0 = time.monotonic()
        self.last_t = -1e9
        self.last_frac = -1.0
        self.total = None
        self.done = 0

    def __call__(self, done: int, total: int, what: str) -> None:
        now = time.monotonic()
        if total != self.total or done < self.done:  # a new stage: start its clock and its steps
            self.total, self.t0, self.last_t, self.last_frac = total, now, -1e9, -1.0
        self.done = done
        frac = done / total if total else 1.0
        if done < total and now - self.last_t < self.every_s and frac - self.last_frac < 0.1:
            return
        self.last_t, self.last_frac = now, frac
        elapsed = now - self.t0
        rate = done / elapsed if elapsed > 0 else 0.0
        eta = (total - done) / rate if rate > 0 and done < total else 0.0
        err_console.print(f"{self.description}: {done}/{total} ({100 * frac:.0f} %), {rate:.1f}/s, "
                          f"elapsed {_clock(elapsed)}, ETA {_clock(eta)}  {what}", soft_wrap=True)


def _clock(seconds: float) -> str:
    m, s = divmod(int(round(seconds)), 60)
    return f"{m // 60}:{m % 60:02d}:{s:02d}" if m >= 60 else f"{m}:{s:02d}"


@contextlib.contextmanager
def progress_bar(description: str) -> Iterator[Callable[[int, int, str], None]]:
    """A single rich progress bar as a ``progress(done, total, what)`` callback."""
    with progress_bars(description) as (update,):
        yield update


def make_loader(data_root: Path | None, split: str, scene_filter: Path | None, maps_root: Path | None,
                **kwargs: Any):
    """A :class:`~navsafe.data.loader.SceneLoader` from CLI options, with a progress bar."""
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter

    sf = read_scene_filter(scene_filter) if scene_filter is not None else None
    with progress_bar("indexing logs") as progress:
        return SceneLoader(data_root, split=split, scene_filter=sf, maps_root=maps_root, progress=progress, **kwargs)
