"""``navsafe pdms``: PDM Score tools (parity against NAVSIM's own scores, the constants in use)."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Annotated

import typer
from rich.table import Table

from navsafe.clikit import (
    DataRootOption,
    FilterOption,
    MapsRootOption,
    SplitOption,
    console,
    domain_errors,
    print_error,
    progress_bar,
    styled,
)
from navsafe.errors import NavsafeError

app = typer.Typer(help="PDM Score tools: parity against NAVSIM's own scores.", no_args_is_help=True,
                  add_completion=False)

_ROWS = ("NC", "DAC", "DDC", "EP", "TTC", "C", "PDMS", "progress_raw_m")


def _case_table(result) -> Table:
    from navsafe.pdms.parity import EXACT_KEYS, Tolerances

    tol = Tolerances()
    table = Table(title=styled(f"{result.case_id}  ", ("PASS", "green") if result.passed else ("FAIL", "red")),
                  title_justify="left")
    for col in ("metric", "ours", "NAVSIM", "|diff|", "tolerance"):
        table.add_column(col, justify="left" if col == "metric" else "right")
    for key in _ROWS:
        if key not in result.navsim:
            continue
        ours, theirs = result.ours[key], result.navsim[key]
        limit = "exact" if key in EXACT_KEYS else {"EP": f"{tol.ep:g}", "PDMS": f"{tol.pdms:g}"}.get(key, "info")
        table.add_row(key, f"{ours:.6g}", f"{theirs:.6g}", f"{abs(ours - theirs):.2e}", limit)
    limits = {"interpolated_max": tol.interpolated, "position_m": tol.position_m, "heading_rad": tol.heading_rad,
              "velocity_mps": tol.velocity_mps}
    for key, value in result.state_diffs.items():
        limit = next((f"{v:g}" for suffix, v in limits.items() if key.endswith(suffix)), "info")
        table.add_row(key, "", "", f"{value:.2e}", limit)
    for failure in result.failures:
        table.add_row(styled((failure, "red")), "", "", "", "")
    return table


@app.command()
@domain_errors
def parity(
    directory: Annotated[Path, typer.Argument(help="Folder of parity case JSON files (or one file).")],
    json_output: Annotated[bool, typer.Option("--json", help="Print machine-readable JSON instead of tables.")] = False,
) -> None:
    """Score every parity case and compare with NAVSIM's expected values (exit 1 if any is off)."""
    from navsafe.pdms.parity import ParityFileError, run_parity

    if directory.is_file():
        paths = [directory]
    elif directory.is_dir():
        paths = sorted(directory.glob("*.json"))
        if not paths:
            raise NavsafeError(f"{directory}: no *.json parity cases found")
    else:
        raise NavsafeError(f"{directory}: no such file or directory")
    with progress_bar("parity") as progress:
        results = run_parity(paths, progress=progress)
    ok = [r for r in results if not isinstance(r, ParityFileError)]
    errors = [r for r in results if isinstance(r, ParityFileError)]
    n_pass = sum(r.passed for r in ok)
    summary = {
        "cases": len(results),
        "passed": n_pass,
        "file_errors": len(errors),
        "worst_abs_diff": {
            key: max((abs(r.ours[key] - r.navsim[key]) for r in ok if key in r.navsim), default=0.0)
            for key in _ROWS
        },
    }
    if json_output:
        payload = {"summary": summary, "results": [r.to_dict() for r in ok],
                   "errors": [str(e) for e in errors]}
        typer.echo(json.dumps(payload, indent=2))
    else:
        for r in ok:
            console.print(_case_table(r))
        worst = ", ".join(f"{k} {v:.1e}" for k, v in summary["worst_abs_diff"].items())
        console.print(styled((f"{n_pass}/{len(results)} cases within tolerance", "bold"), f"; worst |diff|: {worst}"))
    for e in errors:
        print_error(e)
    if errors or n_pass != len(ok):
        raise typer.Exit(1)


@app.command()
def config(json_output: Annotated[bool, typer.Option("--json", help="Print JSON.")] = False) -> None:
    """Show the PDMS constants in use and their hash."""
    from navsafe.pdms.config import DEFAULT_CONFIG

    values = asdict(DEFAULT_CONFIG)
    if json_output:
        typer.echo(json.dumps({"config_hash": DEFAULT_CONFIG.config_hash(), "config": values}, indent=2,
                              default=repr))
        return
    table = Table(title=f"PDMSConfig  hash {DEFAULT_CONFIG.config_hash()}", title_justify="left")
    table.add_column("constant")
    table.add_column("value", justify="right")
    for key, value in values.items():
        table.add_row(key, repr(value))
    console.print(table)


@app.command("cache")
@domain_errors
def cache_command(
    data_root: Path = DataRootOption,
    split: str = SplitOption,
    scene_filter: Path = FilterOption,
    maps_root: Path = MapsRootOption,
    cache: Path = typer.Option(..., "--cache", help="Metric-cache folder (what `navsafe eval --cache` reads)."),
    workers: int = typer.Option(1, "--workers", min=1, help="Worker processes (or Ray tasks in flight)."),
    backend: str = typer.Option("process", "--backend", help="sequential | process | ray (RAY_ADDRESS: a cluster)."),
) -> None:
    """Build the metric caches of a split ahead of any evaluation (resumable; finished ones are kept)."""
    import time

    from navsafe.data.loader import DataRootError, SceneLoader, resolve_data_root
    from navsafe.data.scene_filter import read_scene_filter
    from navsafe.pdms.cache_store import MetricCacheStore

    root = resolve_data_root(data_root)
    loader = SceneLoader(root, split, read_scene_filter(scene_filter) if scene_filter else None,
                         maps_root=str(maps_root) if maps_root else None)
    if loader.maps_root is None:
        raise DataRootError("metric caches need the nuPlan maps: pass --maps-root or set NUPLAN_MAPS_ROOT "
                            "(or put them in DATA_ROOT/maps)")
    tokens = loader.tokens()
    if not tokens:
        raise NavsafeError(f"split '{split}' of {root} selects 0 tokens: nothing to cache")
    store = MetricCacheStore(cache)
    missing = [t for t in tokens if not store.has(t, store.inputs_of(loader, t))]
    t0 = time.perf_counter()
    with progress_bar("metric caches") as progress:
        report = store.build(loader, missing, workers=workers, backend=backend, progress=progress, force=True)
    console.print(f"{cache}: {len(report.built)} built, {len(tokens) - len(missing)} already there, "
                  f"{report.n_failed} failed, of {len(tokens)} tokens ({time.perf_counter() - t0:.1f} s, {backend})")
    if report.failed:
        token, reason = next(iter(report.failed.items()))
        raise NavsafeError(f"{report.n_failed} metric caches could not be built (first: token {token}: {reason}); "
                         "fix the cause and run again (the built ones are kept)")
