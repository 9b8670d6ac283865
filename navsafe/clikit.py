"""Shared pieces of navsafe's typer sub-apps: data-root options, one-line errors, progress."""

from __future__ import annotations

import contextlib
import functools
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TypeVar

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

console = Console()
err_console = Console(stderr=True)

F = TypeVar("F", bound=Callable[..., Any])

DataRootOption = typer.Option(None, "--data-root", help="OpenScene root (navsim_logs/, sensor_blobs/); default $OPENSCENE_DATA_ROOT.")
MapsRootOption = typer.Option(None, "--maps-root", help="nuPlan maps root; default $NUPLAN_MAPS_ROOT, else DATA_ROOT/maps.")
SplitOption = typer.Option("test", "--split", help="Log folder under navsim_logs/ (test = navtest, trainval = navtrain).")
FilterOption = typer.Option(None, "--filter", help="NAVSIM scene-filter YAML; default: 4 history + 10 future frames, interval 1.")


def domain_errors(func: F) -> F:
    """Turn navsafe's domain errors (ValueError, OSError, KeyError) into one line and exit code 1."""

    @functools.wraps(func)
    def wrapper(*args: Any, **kwargs: Any) -> Any:
        try:
            return func(*args, **kwargs)
        except (ValueError, OSError, KeyError) as exc:
            message = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            err_console.print(f"[bold red]error:[/] {message}", highlight=False, soft_wrap=True)
            raise typer.Exit(1) from None

    return wrapper  # type: ignore[return-value]


@contextlib.contextmanager
def progress_bars(*descriptions: str) -> Iterator[list[Callable[[int, int, str], None]]]:
    """Rich progress bars (one live display) exposed as ``progress(done, total, what)`` callbacks."""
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
