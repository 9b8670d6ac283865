"""``navsafe world``: generate the embedded synthetic world and summarise it."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import typer
from rich.table import Table

from navsafe.clikit import console, domain_errors, progress_bar, styled
from navsafe.errors import NavsafeError

app = typer.Typer(help="Generate the embedded synthetic world (NAVSIM formats, labelled synthetic).",
                  no_args_is_help=True)


@app.command("generate")
@domain_errors
def generate_command(
    out: Path = typer.Option(..., "--out", help="Folder to write (the NAVSIM data root of the world)."),
    preset: str = typer.Option("mini", "--preset", help="tiny | quick | mini | navtest | navtrain."),
    seed: int = typer.Option(0, "--seed", min=0, help="Same seed, byte-identical files."),
    workers: int = typer.Option(1, "--workers", min=1, help="Processes generating logs in parallel."),
    overwrite: bool = typer.Option(False, "--overwrite", metavar="", help="Clear OUT first if it is not empty (else refused)."),
) -> None:
    """Write maps, logs, sensors, scene filters and the scenario manifest of a synthetic world."""
    import time

    from navsafe.world.generate import PRESETS, generate_world

    if preset not in PRESETS:
        raise NavsafeError(f"unknown preset {preset!r}; choose one of {', '.join(PRESETS)}")
    t0 = time.perf_counter()
    with progress_bar(f"generating '{preset}' world") as progress:
        manifest = generate_world(out, preset, seed=seed, workers=workers, progress=progress, overwrite=overwrite)
    n_tokens = sum(len(r["tokens"]) for r in manifest["logs"])
    console.print(styled(("SYNTHETIC DATA", "bold yellow"), f" world '{preset}' (seed {seed}) written to {out}: "
                         f"{len(manifest['logs'])} logs, {n_tokens} key frames in {time.perf_counter() - t0:.1f} s"))


@app.command("second-stage")
@domain_errors
def second_stage_command(
    world: Path = typer.Option(..., "--world", help="A folder written by 'navsafe world generate'."),
    scene_filter: Path = typer.Option(None, "--filter",
                                      help="First-stage tokens: a scene filter of the world's test split "
                                           "(default: WORLD/scene_filters/navsafe.yaml, the category tokens)."),
    name: str = typer.Option(None, "--name", help="Mapping name (default: the filter's): scene_filters/NAME_two_stage.yaml."),
    offsets: str = typer.Option(None, "--offsets", metavar="LON:LAT,...",
                                help="Candidate second-stage start offsets in metres, longitudinal:lateral in the "
                                     "human's frame (default 0:0,-3:0,3:0,0:-1,0:1)."),
) -> None:
    """Render NAVSIM v2's second-stage scenes on the world: for every first-stage token, synthetic logs 4 s later
    with the ego at each offset from the logged human (traffic replayed, camera and lidar rendered there), and
    the two-stage mapping `navsafe eval --two-stage` reads."""
    import time

    from navsafe.world.second_stage import DEFAULT_OFFSETS_M, write_second_stage

    parsed = DEFAULT_OFFSETS_M
    if offsets:
        try:
            parsed = tuple((float(a), float(b)) for a, b in (item.split(":") for item in offsets.split(",")))
        except ValueError:
            raise NavsafeError(f"--offsets {offsets!r}: expected LON:LAT pairs in metres, comma-separated") from None
        if not 1 <= len(parsed) <= 32 or any(abs(a) > 20 or abs(b) > 10 for a, b in parsed):
            raise NavsafeError("--offsets: 1 to 32 pairs, |lon| <= 20 m and |lat| <= 10 m")
    t0 = time.perf_counter()
    sf = scene_filter or world / "scene_filters" / "navsafe.yaml"
    with progress_bar("rendering second-stage scenes") as progress:
        two = write_second_stage(world, sf, name=name, offsets_m=parsed, progress=progress)
    console.print(styled(("SYNTHETIC DATA", "bold yellow"), f" second stage of {len(two.mapping)} first-stage frames: "
                         f"{len(two.second_stage_tokens)} synthetic scenes in {time.perf_counter() - t0:.1f} s; "
                         f"mapping {two.path}"))


@app.command("stats")
@domain_errors
def stats_command(root: Path = typer.Argument(..., help="A folder written by 'navsafe world generate'.")) -> None:
    """Tokens per split and category, clip lengths and weather of a generated world."""
    from navsafe.categories import ORDINARY
    from navsafe.data.loader import SceneLoader
    from navsafe.data.root import SPLIT_LOGS, DataRoot
    from navsafe.data.scene_filter import read_scene_filter

    world = DataRoot(root)
    manifest = world.scenarios()
    console.print(styled(("SYNTHETIC DATA", "bold yellow"), f" ({manifest['generator']}, seed {manifest['seed']}, "
                         f"preset {manifest['preset']['name']})"))
    rows = []
    # the labels the world wrote (category tokens: event frames before the human's reaction)
    token_cat = world.token_categories() or {}
    for filt in ("navtest", "navtrain", "navval"):
        split = SPLIT_LOGS[filt]
        # worlds written before navval existed have no scene_split: their split is the log folder's
        logs = [r for r in manifest["logs"]
                if r.get("scene_split", "navtest" if r["split"] == "test" else "navtrain") == filt]
        if not logs or not world.filter_path(filt).exists():
            continue
        loader = SceneLoader(root, split, read_scene_filter(world.filter_path(filt)))
        all_yaml = world.all_filter_path(filt)
        every = SceneLoader(root, split, read_scene_filter(all_yaml)) if all_yaml.exists() else loader
        counts = Counter(token_cat.get(t, ORDINARY) for t in loader.tokens())
        candidates = Counter(token_cat.get(t, ORDINARY) for t in every.tokens())
        log_counts = Counter(r["category"] for r in logs)
        for cat in sorted(set(counts) | set(log_counts)):
            rows.append((filt, cat, str(log_counts.get(cat, 0)), str(candidates.get(cat, 0)), str(counts.get(cat, 0))))
        lengths = [len(r["tokens"]) * 0.5 for r in logs]
        rows.append((filt, styled(("all", "bold")), str(len(logs)), str(len(every)), styled((str(len(loader)), "bold"))))
        console.print(f"{filt}: clip length {min(lengths):.1f}-{max(lengths):.1f} s (mean {sum(lengths) / len(lengths):.1f} s); "
                      "weather " + ", ".join(f"{k}: {v}" for k, v in Counter(_weather(r) for r in logs).items()))
    table = Table(title="scene tokens (4 history + 10 future frames, interval 1) per split and category: "
                        "candidates (NAME_all.yaml) and kept by NAVSIM's filtering (NAME.yaml)")
    for col in ("split", "category", "logs", "candidates", "kept"):  # a category's logs: its clips (labelled or not)
        table.add_column(col)
    for row in rows:
        table.add_row(*row)
    console.print(table)
    top_up = manifest.get("train_top_up")
    if top_up:
        added = sum(sum(r["clips_added"].values()) for r in top_up["rounds"])
        short = ", ".join(top_up["short"]) or "none"
        console.print(f"train categories topped up to {top_up['target_tokens']} kept tokens each "
                      f"({top_up['navtrain_tokens']} in navtrain once navval is held out): {added} clips added in "
                      f"{len(top_up['rounds'])} rounds; still short: {short}")
    test_top_up = manifest.get("test_top_up")
    if test_top_up:
        added = sum(sum(r["clips_added"].values()) for r in test_top_up["rounds"])
        short = ", ".join(test_top_up["short"]) or "none"
        console.print(f"test categories topped up to {test_top_up['target_tokens']} kept navtest tokens each: "
                      f"{added} clips added in {len(test_top_up['rounds'])} rounds; still short: {short}")


def _weather(rec: dict) -> str:
    w = rec.get("weather") or {}
    active = [k for k, v in sorted(w.items()) if v]
    return "+".join(active) if active else "clear"
