"""``navsafe leaderboard``: the leaderboard sub-app, contributed through the ``navsafe.cli`` entry point."""

from __future__ import annotations

from pathlib import Path

import typer

import leaderboard
from navsafe.clikit import DataRootOption, FilterOption, console, domain_errors, progress_bar, styled
from navsafe.errors import NavsafeError

app = typer.Typer(help=(leaderboard.__doc__ or "").split("\n")[0], no_args_is_help=True)

BoardOption = typer.Option(..., "--board", help="The board folder (made by the first submission).")


@app.command("about")
def about() -> None:
    """Say what this package holds."""
    typer.echo((leaderboard.__doc__ or "").strip())


def _agent_kwargs(pairs: list[str] | None) -> dict[str, str]:
    from navsafe.agents.registry import parse_agent_args

    return parse_agent_args(pairs)


@app.command("validate")
@domain_errors
def validate_command(
    file: Path = typer.Argument(..., help="A submission: trajectories .parquet / .json, or NAVSIM's submission.pkl."),
    data_root: Path = DataRootOption,
    scene_filter: Path = FilterOption,
    allow_partial: bool = typer.Option(False, "--allow-partial", help="Accept missing tokens (they score 0)."),
) -> None:
    """Check a submission against the board's split: exit 0 with a summary, or 1 with the reason."""
    from leaderboard.store import default_filter
    from leaderboard.submission import load_and_validate
    from navsafe.data.loader import resolve_data_root

    root = resolve_data_root(data_root)
    subs, report = load_and_validate(file, root, "test", scene_filter or default_filter(root), allow_partial)
    console.print(f"{file}: valid; {report.summary()}")


@app.command("submit")
@domain_errors
def submit_command(
    file: Path = typer.Argument(None, help="A submission file (or use --agent or --run)."),
    agent: str = typer.Option(None, "--agent", help="An agent (registered name or module:Class), run here."),
    agent_arg: list[str] = typer.Option(None, "--agent-arg", help="KEY=VALUE for the agent (repeat)."),
    run: Path = typer.Option(None, "--run", help="A finished `navsafe eval` run of exactly the board's split."),
    board: Path = BoardOption,
    name: str = typer.Option(..., "--name", help="The entry's name on the board (seeds of one planner share it)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Which seed of the planner this is."),
    data_root: Path = DataRootOption,
    scene_filter: Path = FilterOption,
    categories: Path = typer.Option(None, "--categories", help="token,category file (default: the world's)."),
    allow_partial: bool = typer.Option(False, "--allow-partial", help="Missing tokens score 0 (the report says so)."),
    workers: int = typer.Option(1, "--workers", min=1),
    score: str = typer.Option("pdms", "--score", metavar="pdms|epdms",
                              help="epdms: score NAVSIM v2's EPDMS as well (the report adds an EPDMS table); a --run "
                                   "brings it when it was scored with `navsafe eval --score epdms`."),
) -> None:
    """Score a submission on the board's split and add it (re-submitting the same file does nothing)."""
    from leaderboard.store import submit
    from navsafe.data.loader import resolve_data_root

    root = resolve_data_root(data_root)
    with progress_bar(f"scoring {name}") as bar:
        results = submit(board, name, seed, root, scene_filter, file, agent, _agent_kwargs(agent_arg), categories,
                         allow_partial, workers, progress=bar, run=run, score=score)
    _print_results(board, results, "submission")


def _print_results(board: Path, results, what_it_is: str) -> None:
    """One line per staged seed, after a line about entries the submission made stale."""
    for r in results:
        if r.marked_stale:
            console.print(styled(("stale: ", "bold yellow"), f"{r.marked_stale} earlier entries were scored on another "
                                 "split or scorer version; they stay on the board marked stale"))
            break
    for r in results:
        what = f"unchanged (the same {what_it_is} is on the board)" if r.skipped else f"PDMS {100 * r.pdms:.1f}"
        extra = f"; {r.missing_tokens} missing tokens scored 0" if r.missing_tokens else ""
        console.print(f"{board}: {r.name} seed {r.seed}: {what}{extra} -> {r.folder}")


def _named_runs(pairs: list[str], seed: int) -> list[tuple[str, int, Path]]:
    runs = []
    for pair in pairs:
        name, sep, path = pair.partition("=")
        if not sep or not name or not path:
            raise NavsafeError(f"submit-runs: {pair!r} is not NAME=RUN_FOLDER")
        runs.append((name, seed, Path(path)))
    return runs


@app.command("submit-runs")
@domain_errors
def submit_runs_command(
    runs: list[str] = typer.Argument(..., metavar="NAME=RUN...", help="Entry name and a finished `navsafe eval` run "
                                     "of exactly the board's split, per run (a name cannot hold '=')."),
    board: Path = BoardOption,
    seed: int = typer.Option(0, "--seed", min=0, help="Which seed of each planner these runs are."),
    data_root: Path = DataRootOption,
    scene_filter: Path = FilterOption,
    categories: Path = typer.Option(None, "--categories", help="token,category file (default: the world's)."),
    workers: int = typer.Option(1, "--workers", min=1),
) -> None:
    """Put several eval runs on the board in one process, all or none (each checked and re-scored
    as `submit --run` does)."""
    from leaderboard.store import submit_runs
    from navsafe.data.loader import resolve_data_root

    root = resolve_data_root(data_root)
    with progress_bar("re-scoring runs") as bar:
        results = submit_runs(board, _named_runs(runs, seed), root, scene_filter, categories, workers, progress=bar)
    _print_results(board, results, "run")


@app.command("report")
@domain_errors
def report_command(
    board: Path = BoardOption,
    out: Path = typer.Option(..., "--out", help="Report folder."),
    formats: str = typer.Option("md,csv,tex,html", "--format", help="Comma-separated: md, csv, tex, html."),
    gallery: int = typer.Option(3, "--gallery", min=0, help="Worst tokens per category and entry in the gallery (0: none)."),
    workers: int = typer.Option(1, "--workers", min=1, help="Processes drawing the gallery's thumbnails."),
) -> None:
    """Per-category tables (the paper's Table 4 layout, mean +- std over seeds, bootstrap CIs), plots, gallery."""
    import time

    from leaderboard.board import load_board
    from leaderboard.report import build_report, write_report

    t0 = time.perf_counter()
    fmts = tuple(f.strip() for f in formats.split(",") if f.strip())
    unknown = sorted(set(fmts) - {"md", "csv", "tex", "html"})
    if unknown:
        raise NavsafeError(f"--format: unknown {', '.join(unknown)}; choose from md, csv, tex, html")
    if not fmts:
        raise NavsafeError(f"--format {formats!r}: names no format; choose from md, csv, tex, html (comma-separated)")
    b = load_board(board)
    if not b.entries:
        raise NavsafeError(f"{board}: no (non-stale) entry to report")
    report = build_report(b)
    with progress_bar("failure gallery") as bar:
        paths = write_report(report, out, fmts, gallery_k=gallery, progress=bar, workers=workers)
    if b.synthetic_label:
        console.print(styled((b.synthetic_label, "bold yellow")))
    for p in paths.values():
        console.print(f"wrote {p}")
    for name, runs in b.stale.items():
        console.print(f"stale (not ranked): {name}: {runs[0].entry.get('stale_reason')}")
    console.print(f"{len(b.entries)} entries in {time.perf_counter() - t0:.1f} s")


@app.command("compare")
@domain_errors
def compare_command(
    a: str = typer.Argument(..., help="Entry A."),
    b: str = typer.Argument(..., help="Entry B."),
    board: Path = BoardOption,
    out: Path = typer.Option(Path("reports/compare"), "--out"),
) -> None:
    """Per category: A - B with a paired bootstrap interval and a permutation p-value."""
    from leaderboard.board import load_board
    from leaderboard.report import compare_report

    result = compare_report(load_board(board), a, b, out)
    typer.echo(result.markdown)
    for p in (result.paths.values() if isinstance(result.paths, dict) else result.paths):
        console.print(f"wrote {p}")
