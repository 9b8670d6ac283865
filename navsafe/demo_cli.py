"""``navsafe demo``: the whole loop on the embedded world (see :mod:`navsafe.demo`)."""

from __future__ import annotations

from pathlib import Path

import typer

from navsafe.clikit import console, domain_errors, err_console


@domain_errors
def demo_command(
    out: Path = typer.Option(Path("demo"), "--out", help="Folder for everything (world, runs, models, curation, "
                                                          "board, report, index.html)."),
    workers: int = typer.Option(2, "--workers", min=1, help="Worker processes for every step."),
    quick: bool = typer.Option(False, "--quick", help="The 'quick' world and the 'tiny' training preset: a few minutes."),
    train_tokens: int = typer.Option(1000, "--train-tokens", min=16,
                                     help="Filtered navtrain tokens sampled for targets and training."),
    top: int = typer.Option(150, "--top", min=1, help="Weakest frames queued for the simulated curators."),
    seed: int = typer.Option(0, "--seed", min=0, help="World, sampling and training seed."),
) -> None:
    """Run everything on the embedded world, resumable (run it again to go on): world -> baselines ->
    targets -> hydra and Ego Status MLP -> Centaur, Hydra-SE, fallback -> rank -> queue ->
    simulated curators -> CLIP clusters -> split -> leaderboard -> OUT/index.html."""
    import time

    from navsafe.demo import DemoConfig, DemoError, run_demo

    cfg = DemoConfig(out=str(out), workers=workers, quick=quick, seed=seed, train_tokens=train_tokens, top=top)
    t0 = time.perf_counter()
    try:
        index = run_demo(cfg, echo=lambda line: console.print(line, markup=False, highlight=False, soft_wrap=True))
    except DemoError as exc:
        err_console.print(f"error: {exc}", markup=False, highlight=False, soft_wrap=True)
        raise typer.Exit(1) from None
    console.print(f"SYNTHETIC DATA: demo finished in {(time.perf_counter() - t0) / 60:.1f} min; open {index}",
                  markup=False, highlight=False)
