"""``navsafe eval``: evaluate an agent on a split and print the PDMS summary."""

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
    print_warning,
    progress_bars,
    styled,
)


def parse_agent_args(pairs: list[str]) -> dict[str, str]:
    """``["checkpoint=DIR", "device=cpu"]`` -> ``{"checkpoint": "DIR", "device": "cpu"}`` (values
    stay strings; the agent converts them). A pair without ``=`` or a repeated key is an error."""
    out: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise ValueError(f"--agent-arg {pair!r}: expected KEY=VALUE")
        if key.strip() in out:
            raise ValueError(f"--agent-arg: {key.strip()!r} given twice")
        out[key.strip()] = value
    return out


@domain_errors
def eval_command(
    agent: str = typer.Option(..., "--agent", help="Agent name (constant_velocity, human, pdm_closed) or module:Class."),
    data_root: Path = DataRootOption,
    split: str = SplitOption,
    scene_filter: Path = FilterOption,
    maps_root: Path = MapsRootOption,
    out: Path = typer.Option(..., "--out", help="Run folder (journal, results.parquet, manifest.json)."),
    cache: Path = typer.Option(None, "--cache", help="Metric-cache folder; default DATA_ROOT/metric_cache if the data root has one (an embedded world does), else OUT/../metric_cache."),
    workers: int = typer.Option(1, "--workers", min=1, help="Worker processes."),
    backend: str = typer.Option("process", "--backend", help="sequential | process | ray."),
    categories: Path = typer.Option(None, "--categories", help="token,category CSV/Parquet/JSON; default: the world's own."),
    overwrite: bool = typer.Option(False, "--overwrite", metavar="", help="Discard an existing run in OUT instead of resuming."),
    agent_arg: list[str] = typer.Option(None, "--agent-arg", metavar="KEY=VALUE",
                                        help="An option for the agent (repeatable), e.g. checkpoint=models/hydra-s0."),
) -> None:
    """Evaluate an agent with NAVSIM v1.1's PDM Score: builds missing metric caches, runs the agent,
    scores every token, writes per-token Parquet + manifest (resumable) and prints the summary."""
    from navsafe.data.loader import resolve_data_root
    from navsafe.evaluate.categories import read_category_map, to_markdown
    from navsafe.evaluate.results import SHORT_NAMES, SUBSCORES
    from navsafe.evaluate.run import EvalConfig, evaluate, world_categories

    root = resolve_data_root(data_root)
    cats = read_category_map(categories) if categories else world_categories(root)
    if cats is None:  # real data without labels: the table still comes, every token ordinary
        cats = {}
    agent_kwargs = parse_agent_args(agent_arg or [])
    config = EvalConfig(agent=agent, data_root=str(root), split=split,
                        scene_filter=str(scene_filter) if scene_filter else None,
                        maps_root=str(maps_root) if maps_root else None, cache_dir=str(cache) if cache else None,
                        agent_kwargs=agent_kwargs)
    from navsafe.agents import load_agent

    load_agent(agent, **agent_kwargs)  # fail fast, with "did you mean", before any work
    with progress_bars("metric caches", f"evaluating {agent}") as (cache_progress, progress):
        result = evaluate(config, out, workers=workers, backend=backend, categories=cats, overwrite=overwrite,
                          progress=progress, cache_progress=cache_progress, warn=print_warning)
    m = result.manifest
    if m["synthetic"]:
        console.print(styled((m["data_label"], "bold yellow")))
    df = result.results
    invalid = f", {m['n_failed']} of them invalid (counted as 0 below)" if m["n_failed"] else ""
    table = Table(title=f"{agent} on {split}: mean over {m['n_scenes']} tokens{invalid}")
    for col in (*SUBSCORES, "pdms"):
        table.add_column(SHORT_NAMES[col], justify="right")
    vals = df.fillna({c: 0.0 for c in (*SUBSCORES, "pdms")})
    table.add_row(*[f"{100 * vals[c].mean():.1f}" for c in (*SUBSCORES, "pdms")])
    console.print(table)
    if m["pdms_mean_navsim"] is not None and m["n_failed"]:
        console.print(f"NAVSIM-style mean over valid tokens only: {100 * m['pdms_mean_navsim']:.1f}")
    if result.category_table is not None:
        console.print(to_markdown(result.category_table, title="per category"))
    if m["n_failed"]:
        reasons = df.loc[~df["valid"], "error"].value_counts().head(5)
        for reason, n in reasons.items():
            console.print(styled((f"{n} invalid", "red"), f": {reason}"))
    console.print(f"results: {out / 'results.parquet'}  manifest: {out / 'manifest.json'}")
