"""``navsafe eval``: evaluate an agent on a split and print the PDMS summary."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from navsafe.agents.registry import parse_agent_args
from navsafe.clikit import (
    DataRootOption,
    FilterOption,
    MapsRootOption,
    SplitOption,
    console,
    domain_errors,
    print_error,
    print_warning,
    progress_bars,
    styled,
)

#: ``navsafe eval --max-invalid``'s default: a run with more invalid tokens than this share fails
MAX_INVALID = 0.05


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
                                        help="An option for the agent (repeatable), e.g. checkpoint=models/hydra-s0; "
                                             "converted to the type the agent's constructor annotates."),
    max_invalid: float = typer.Option(MAX_INVALID, "--max-invalid", min=0.0, max=1.0, metavar="FRACTION",
                                      help=f"Exit 3 when more than this share of the tokens is invalid (default "
                                           f"{MAX_INVALID:g}); a run with every token invalid always exits 3. The "
                                           "results are written either way."),
    score: str = typer.Option("pdms", "--score", metavar="pdms|epdms",
                              help="pdms: NAVSIM v1.1's PDM Score (the default; the paper's and navtest's). epdms: "
                                   "NAVSIM v2's Extended PDM Score (one stage, log replay) as well, in every row "
                                   "and report (categories_epdms.md)."),
    two_stage: Path = typer.Option(None, "--two-stage", metavar="MAPPING",
                                   help="NAVSIM v2's two-stage pseudo-simulation: a mapping written by `navsafe world "
                                        "second-stage` (scene_filters/NAME_two_stage.yaml); scores its first stage "
                                        "and its synthetic second stage with EPDMS and aggregates them as NAVSIM v2 "
                                        "(implies --score epdms; --filter is the mapping's)."),
    as_json: bool = typer.Option(False, "--json", metavar="",
                                 help="Print one JSON object (the means, per category, invalid reasons, paths) "
                                      "instead of the tables; no progress bars."),
) -> None:
    """Evaluate an agent with NAVSIM v1.1's PDM Score (and NAVSIM v2's EPDMS with --score epdms): builds missing
    metric caches, runs the agent, scores every token, writes per-token Parquet + manifest (resumable) and prints
    the summary."""
    from navsafe.data.loader import resolve_data_root
    from navsafe.evaluate.categories import read_category_map, to_markdown
    from navsafe.evaluate.results import DISPLAY_ORDER, SHORT_NAMES, SUBSCORES
    from navsafe.evaluate.run import EvalConfig, evaluate, world_categories

    root = resolve_data_root(data_root)
    cats = read_category_map(categories) if categories else world_categories(root)
    if cats is None:  # real data without labels: the table still comes, every token ordinary
        cats = {}
    agent_kwargs = parse_agent_args(agent_arg or [])
    config = EvalConfig(agent=agent, data_root=str(root), split=split,
                        scene_filter=str(scene_filter) if scene_filter else None,
                        maps_root=str(maps_root) if maps_root else None, cache_dir=str(cache) if cache else None,
                        agent_kwargs=agent_kwargs, score=score)
    # the agent is built and initialised once here, by evaluate(), before any work (a bad name fails
    # there with "did you mean"); a worker in this process reuses it
    if two_stage is not None:
        _two_stage(config, two_stage, out, workers, backend, cats, overwrite, as_json, agent)
        return
    if as_json:
        result = evaluate(config, out, workers=workers, backend=backend, categories=cats, overwrite=overwrite,
                          warn=print_warning)
    else:
        with progress_bars("metric caches", f"evaluating {agent}") as (cache_progress, progress):
            result = evaluate(config, out, workers=workers, backend=backend, categories=cats, overwrite=overwrite,
                              progress=progress, cache_progress=cache_progress, warn=print_warning)
    m = result.manifest
    df = result.results
    n, n_bad = len(df), int((~df["valid"].astype(bool)).sum()) if len(df) else 0
    reasons = _invalid_reasons(df)
    failed = n > 0 and (n_bad == n or n_bad / n > max_invalid)
    if as_json:
        import json

        vals = df.fillna({c: 0.0 for c in (*SUBSCORES, "pdms")})
        summary = {"agent": agent, "split": split, "data_label": m["data_label"], "synthetic": bool(m["synthetic"]),
                   "n_tokens": n, "n_invalid": n_bad, "max_invalid": max_invalid, "failed": failed,
                   "means": {SHORT_NAMES[c]: float(vals[c].mean()) if n else None for c in (*DISPLAY_ORDER, "pdms")},
                   "invalid_reasons": [{"reason": r, "count": k, "example_token": t} for r, k, t in reasons],
                   "results": str(out / "results.parquet"), "manifest": str(out / "manifest.json")}
        if score == "epdms":
            summary["epdms_mean"] = float(df["epdms"].fillna(0.0).mean()) if n else None
        if result.category_table is not None:
            summary["per_category"] = {str(name): {**{SHORT_NAMES.get(c, c): (None if v != v else float(v))
                                                      for c, v in row.items() if c not in ("n_tokens", "n_invalid")},
                                                   "n_tokens": int(row["n_tokens"]), "n_invalid": int(row["n_invalid"])}
                                       for name, row in result.category_table.iterrows()}
        typer.echo(json.dumps(summary, indent=1))
        if failed:
            raise typer.Exit(3)
        return
    if m["synthetic"]:
        console.print(styled((m["data_label"], "bold yellow")))
    invalid = f", {m['n_failed']} of them invalid (counted as 0 below)" if m["n_failed"] else ""
    table = Table(title=f"{agent} on {split}: mean over {m['n_scenes']} tokens{invalid}")
    for col in (*DISPLAY_ORDER, "pdms"):
        table.add_column(SHORT_NAMES[col], justify="right")
    vals = df.fillna({c: 0.0 for c in (*SUBSCORES, "pdms")})
    table.add_row(*[f"{100 * vals[c].mean():.1f}" for c in (*DISPLAY_ORDER, "pdms")])
    console.print(table)
    if m["pdms_mean_navsim"] is not None and m["n_failed"]:
        console.print(f"NAVSIM-style mean over valid tokens only: {100 * m['pdms_mean_navsim']:.1f}")
    if score == "epdms":
        from navsafe.evaluate.categories import EPDMS_SHORT_NAMES, EPDMS_TABLE_COLUMNS

        v2 = Table(title=f"{agent} on {split}: NAVSIM v2 EPDMS (one stage, log replay)")
        for col in EPDMS_TABLE_COLUMNS:
            v2.add_column(EPDMS_SHORT_NAMES[col], justify="right")
        v2.add_row(*[f"{100 * df[c].fillna(0.0).mean():.1f}" if c != "epdms_two_frame_extended_comfort"
                     else f"{100 * df[c].mean():.1f}" for c in EPDMS_TABLE_COLUMNS])
        console.print(v2)
    if result.category_table is not None:
        console.print(to_markdown(result.category_table, title="per category"))
    for reason, k, token in reasons:
        console.print(styled((f"{k} invalid", "red"), f": {reason} (e.g. token {token})"))
    console.print(f"results: {out / 'results.parquet'}  manifest: {out / 'manifest.json'}")
    if failed:
        what = "every token" if n_bad == n else f"{n_bad} of {n} tokens ({n_bad / n:.1%} > --max-invalid {max_invalid:g})"
        print_error(f"{what} invalid: the agent's output could not be scored (reasons above)")
        raise typer.Exit(3)


def _two_stage(config, mapping: Path, out: Path, workers: int, backend: str, cats, overwrite: bool, as_json: bool,
               agent: str) -> None:
    import json

    from navsafe.evaluate.two_stage import SCORE_COLUMNS, evaluate_two_stage

    if as_json:
        result = evaluate_two_stage(config, mapping, out, workers=workers, backend=backend, categories=cats,
                                    overwrite=overwrite, warn=print_warning)
        typer.echo(json.dumps(result.summary, indent=1))
        return
    with progress_bars("metric caches", f"evaluating {agent}, both stages") as (cache_progress, progress):
        result = evaluate_two_stage(config, mapping, out, workers=workers, backend=backend, categories=cats,
                                    overwrite=overwrite, progress=progress, cache_progress=cache_progress,
                                    warn=print_warning)
    s = result.summary
    if s["synthetic"]:
        console.print(styled((s["data_label"], "bold yellow")))
    short = ("NC", "DAC", "DDC", "TLC", "EP", "TTC", "LK", "HC", "EC", "EPDMS")
    table = Table(title=f"{agent}: NAVSIM v2 two-stage EPDMS, {s['n_mappings']} first-stage frames, "
                        f"{s['n_second_stage_scenes']} second-stage scenes")
    table.add_column("")
    for col in short:
        table.add_column(col, justify="right")
    for label, key in (("stage one", "stage_one"), ("stage two", "stage_two"), ("combined", "combined")):
        table.add_row(label, *[f"{100 * s[key][c]:.1f}" for c in SCORE_COLUMNS])
    console.print(table)
    if result.category_table is not None:
        lines = ["| category | two-stage EPDMS | first-stage frames |", "|---|---|---|"]
        lines += [f"| {k} | {100 * v['epdms_two_stage']:.1f} | {int(v['n_mappings'])} |"
                  for k, v in result.category_table.iterrows()]
        console.print("\n".join(lines))
    console.print(f"summary: {out / 'two_stage_summary.json'}  stages: {out / 'stage_one'}, {out / 'stage_two'}")


def _invalid_reasons(df, top: int = 3) -> list[tuple[str, int, str]]:
    """The ``top`` most frequent invalid reasons: (reason, count, one token with it)."""
    if not len(df) or "error" not in df:
        return []
    bad = df[~df["valid"].astype(bool)]
    out = []
    for reason, k in bad["error"].fillna("(no reason recorded)").value_counts().head(top).items():
        token = bad.loc[bad["error"].fillna("(no reason recorded)") == reason, "token"].iloc[0]
        out.append((str(reason), int(k), str(token)))
    return out
