"""``navsafe scenes``: list the scenes of a NAVSIM data root and render them.

A top-level module, not ``navsafe.data.cli``: ``scenes show`` draws with :mod:`navsafe.render`,
which sits above :mod:`navsafe.data` (``docs/architecture.md``)."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from navsafe.clikit import (
    DataRootOption,
    FilterOption,
    MapsRootOption,
    SplitOption,
    console,
    domain_errors,
    make_loader,
    styled,
)

app = typer.Typer(help="List NAVSIM-format scenes and render them.", no_args_is_help=True)


@app.command("ls")
@domain_errors
def ls_command(
    data_root: Path = DataRootOption,
    split: str = SplitOption,
    scene_filter: Path = FilterOption,
    maps_root: Path = MapsRootOption,
    tokens: bool = typer.Option(False, "--tokens", metavar="", help="Also list every selected token."),
) -> None:
    """Logs, per-split counts and (with --tokens) the selected tokens."""
    from navsafe.data.root import DataRoot

    root = DataRoot.resolve(data_root)
    label = root.synthetic_label()
    if label:
        console.print(styled((label, "bold yellow")))
    counts = ", ".join(f"{name}: {len(list(root.logs_dir(name).glob('*.pkl')))} logs"
                       for name in root.available_splits())
    console.print(f"splits under {root.logs_root}: {counts or 'none'}")
    loader = make_loader(root.path, split, scene_filter, maps_root)
    table = Table(title=f"split '{split}': {len(loader)} selected scenes")
    for col in ("log", "map", "frames", "selected tokens"):
        table.add_column(col, overflow="fold")
    for info in loader.logs():
        table.add_row(info.name, info.map_location, str(info.num_frames), str(info.num_tokens))
    console.print(table)
    if tokens:
        for log, toks in loader.tokens_per_log().items():
            console.print(styled((log, "bold"), ": " + " ".join(toks)))


@app.command("show")
@domain_errors
def show_command(
    token: str = typer.Argument(..., metavar="TOKEN", help="Scene token (the current frame's token)."),
    out: Path = typer.Option(..., "--out", help="PNG file to write."),
    data_root: Path = DataRootOption,
    split: str = SplitOption,
    scene_filter: Path = FilterOption,
    maps_root: Path = MapsRootOption,
    radius_m: float = typer.Option(45.0, "--radius-m", help="Half-size of the BEV window around the ego."),
) -> None:
    """Render a bird's-eye view of TOKEN (map, boxes, lights, ego history, human future, route)
    with the front camera beside it when present."""
    from navsafe.data.root import DataRoot
    from navsafe.data.scene import SensorConfig
    from navsafe.render.bev import render_scene

    loader = make_loader(data_root, split, scene_filter, maps_root)
    scene = loader.load(token, sensor_config=SensorConfig(cam_f0=True), with_map=loader.maps_root is not None)
    path = render_scene(scene, out, radius_m=radius_m, synthetic_note=DataRoot(loader.data_root).synthetic_label())
    console.print(f"wrote {path}")


@app.command("import-synthetic")
@domain_errors
def import_synthetic_command(
    scenes: Path = typer.Option(..., "--scenes", help="NAVSIM v2's synthetic_scenes folder (one <scene_token>.pkl per "
                                                      "scene, as Scene.save_to_disk writes them)."),
    data_root: Path = DataRootOption,
) -> None:
    """Turn NAVSIM v2's synthetic (second-stage) scenes into logs of DATA_ROOT's `synthetic` split, which
    `navsafe eval --two-stage` scores. Sensor paths are kept: point DATA_ROOT/sensor_blobs/synthetic at NAVSIM's
    synthetic sensor folder. All scenes are checked before anything is written."""
    from navsafe.data.root import DataRoot
    from navsafe.data.synthetic_scenes import import_synthetic_scenes

    root = DataRoot.resolve(data_root)
    tokens = import_synthetic_scenes(scenes, root.path)
    console.print(f"{len(tokens)} synthetic scenes written to {root.logs_dir('synthetic')}")
