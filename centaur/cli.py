"""``navsafe centaur``: the centaur sub-app, contributed through the ``navsafe.cli`` entry point."""

from __future__ import annotations

from pathlib import Path

import typer

import centaur
from navsafe.clikit import (
    DataRootOption,
    FilterOption,
    MapsRootOption,
    console,
    domain_errors,
    print_warning,
    progress_bars,
    styled,
)
from navsafe.errors import NavsafeError

app = typer.Typer(help=(centaur.__doc__ or "").split("\n")[0], no_args_is_help=True)
vocab_app = typer.Typer(help="Planning vocabularies: show one, build one by k-means.", no_args_is_help=True)
app.add_typer(vocab_app, name="vocab")

TrainSplitOption = typer.Option("trainval", "--split", help="Log folder under navsim_logs/ (trainval = navtrain).")


@app.command("about")
def about() -> None:
    """Say what this package holds and what is still to come."""
    typer.echo((centaur.__doc__ or "").strip())


# ------------------------------------------------------------------------------- vocab
@vocab_app.command("show")
@domain_errors
def vocab_show(
    vocab: str = typer.Argument(..., help="A shipped vocabulary (hydra_mdp_8192) or a .npy file."),
    out: Path = typer.Option(None, "--out", help="Write a picture of the trajectories (PNG) here."),
) -> None:
    """Print a vocabulary's size and extent; with --out draw its trajectories in the ego frame."""
    from navsafe.vocab import load_vocabulary

    v = load_vocabulary(vocab)
    end = v.end_points()
    console.print(styled((v.name, "bold"), f": {v.size} trajectories x {v.num_poses} poses at {v.interval_s:g} s "
                         f"({v.horizon_s:g} s), from {v.source}"))
    console.print(f"end point x {end[:, 0].min():.2f} .. {end[:, 0].max():.2f} m, y {end[:, 1].min():.2f} .. "
                  f"{end[:, 1].max():.2f} m (ego frame: x forward, y left); sha256 {v.sha256[:16]}")
    if out is not None:
        from centaur.plots import draw_vocabulary

        draw_vocabulary(v, out)
        console.print(f"picture: {out}")


@vocab_app.command("build")
@domain_errors
def vocab_build(
    data_root: Path = DataRootOption,
    split: str = TrainSplitOption,
    scene_filter: Path = FilterOption,
    k: int = typer.Option(1024, "--k", min=1, help="Number of trajectories."),
    out: Path = typer.Option(..., "--out", help="The vocabulary file to write (.npy, float32 (K, 40, 3))."),
    seed: int = typer.Option(0, "--seed", min=0, help="k-means seed."),
) -> None:
    """Build a vocabulary by k-means over the human futures (4 s, resampled to 10 Hz) of a split."""
    import numpy as np

    from navsafe.clikit import make_loader
    from navsafe.vocab import build_vocabulary, resample_future, save_vocabulary

    loader = make_loader(data_root, split, scene_filter, None)
    tokens = loader.tokens()
    if not tokens:
        raise NavsafeError(f"split '{split}' selects 0 tokens: nothing to cluster")
    with progress_bars("human futures") as (progress,):
        futures = []
        for i, token in enumerate(tokens):
            futures.append(loader.human_trajectory(token).poses)
            progress(i + 1, len(tokens), token)
    poses = build_vocabulary(resample_future(np.stack(futures)), k, seed)
    save_vocabulary(poses, out)
    console.print(f"{out}: {len(poses)} trajectories from the human futures of {len(tokens)} tokens "
                  f"(split {split}, k-means seed {seed})")


# ------------------------------------------------------------------------------- targets
@app.command("targets")
@domain_errors
def targets_command(
    data_root: Path = DataRootOption,
    split: str = TrainSplitOption,
    scene_filter: Path = FilterOption,
    maps_root: Path = MapsRootOption,
    vocab: str = typer.Option("hydra_mdp_8192", "--vocab", help="A shipped vocabulary or a .npy file."),
    out: Path = typer.Option(..., "--out", help="Targets folder (parts/, journal, manifest.json)."),
    cache: Path = typer.Option(None, "--cache", help="Metric-cache folder; default as navsafe eval's."),
    workers: int = typer.Option(1, "--workers", min=1, help="Worker processes."),
    backend: str = typer.Option("process", "--backend", help="sequential | process | ray."),
    overwrite: bool = typer.Option(False, "--overwrite", metavar="", help="Discard existing targets in OUT."),
) -> None:
    """PDMS distillation targets: NC, DAC, DDC, TTC, EP, C and PDMS of every vocabulary trajectory on
    every token of the split (NAVSIM v1.1, as navsafe eval scores them); resumable after a kill."""
    from centaur.targets import compute_targets, config_from_options

    config = config_from_options(data_root, split, vocab, out, scene_filter, maps_root, cache)
    with progress_bars("metric caches", "targets") as (cache_progress, progress):
        report = compute_targets(config, workers=workers, backend=backend, overwrite=overwrite, progress=progress,
                                 cache_progress=cache_progress, warn=print_warning)
    per = "" if report.seconds_per_token is None else f", {report.seconds_per_token:.2f} s per token per worker"
    console.print(f"{out}: targets of {report.n_tokens} tokens ({report.n_resumed} resumed) in "
                  f"{report.seconds:.0f} s{per}")


# ------------------------------------------------------------------------------- explain
@app.command("explain")
@domain_errors
def explain_command(
    token: str = typer.Argument(..., help="The token to explain."),
    agent: str = typer.Option("hydra", "--agent", help="A scoring agent (hydra) or module:Class."),
    agent_args: list[str] = typer.Option([], "--agent-arg", metavar="KEY=VALUE",
                                         help="An option for the agent (repeatable), e.g. checkpoint=models/hydra-s0."),
    data_root: Path = DataRootOption,
    split: str = typer.Option("test", "--split", help="Log folder under navsim_logs/ (test = navtest)."),
    scene_filter: Path = FilterOption,
    maps_root: Path = MapsRootOption,
    cache: Path = typer.Option(None, "--cache", help="Metric-cache folder; default DATA_ROOT/metric_cache."),
    out: Path = typer.Option(..., "--out", help="The picture to write (PNG)."),
) -> None:
    """Draw the vocabulary's predicted scores beside its true PDMS for one token (the paper's Fig. 4
    style: score against the lateral end point), with the chosen, best and human trajectories."""
    from centaur.explain import draw_explanation, explain_token
    from navsafe.agents import load_agent
    from navsafe.data.loader import resolve_data_root, resolve_maps_root
    from navsafe.evaluate.cli import parse_agent_args

    root = resolve_data_root(data_root)
    kwargs = parse_agent_args(agent_args)
    instance = load_agent(agent, **kwargs)
    try:
        instance.initialize()
    except ValueError:  # AgentError and the like: already one line naming the agent
        raise
    except Exception as exc:  # noqa: BLE001 - whatever an agent raises, the user gets one line
        raise NavsafeError(f"agent {agent}: initialize() raised {type(exc).__name__}: {exc}") from None
    e = explain_token(instance, root, token, split=split, cache_dir=cache, maps_root=resolve_maps_root(maps_root, root),
                      scene_filter=scene_filter)
    draw_explanation(e, out)
    s = e.summary()
    if e.synthetic_label:
        console.print(styled((e.synthetic_label, "bold yellow")))
    console.print(f"{token} ({s['category']}): chosen #{s['chosen_index']} true PDMS {s['chosen_pdms']:.3f} "
                  f"(predicted {s['chosen_predicted_pdms']:.3f}); oracle #{s['oracle_index']} {s['oracle_pdms']:.3f}; "
                  f"human {s['human_pdms']:.3f}; {100 * s['share_of_vocab_pdms_ge_0.8']:.1f} % of the vocabulary "
                  f"scores >= 0.8")
    console.print(f"picture: {out}")


# ------------------------------------------------------------------------------- train
@app.command("train")
@domain_errors
def train_command(
    model: str = typer.Option(..., "--model", help="hydra | ego_status_mlp | transfuser | ltf."),
    data_root: Path = DataRootOption,
    split: str = TrainSplitOption,
    scene_filter: Path = FilterOption,
    targets: Path = typer.Option(None, "--targets", help="Targets folder of `navsafe centaur targets` (hydra: trained on; transfuser / ltf: only its vocab_average is kept, for TransFuser-SE's candidates)."),
    vocab: str = typer.Option("hydra_mdp_8192", "--vocab", help="The vocabulary the targets were computed for."),
    out: Path = typer.Option(..., "--out", help="Checkpoint folder (config.json, model.pt, last.pt, losses)."),
    seed: int = typer.Option(0, "--seed", min=0, help="Seed (same seed, same weights on CPU)."),
    epochs: int = typer.Option(None, "--epochs", min=1, help="Epochs; default: the preset's (mini: 12; with "
                               "--val-filter at most 30, stopping early)."),
    device: str = typer.Option("cpu", "--device", help="cpu | cuda | auto."),
    preset: str = typer.Option("mini", "--preset", help="tiny (tests, seconds) | mini (the mini world, <= 20 min)."),
    features: Path = typer.Option(None, "--features", help="Feature-cache folder; default DATA_ROOT/feature_cache."),
    workers: int = typer.Option(1, "--workers", min=1, help="Worker processes for building the feature cache."),
    threads: int = typer.Option(None, "--threads", min=1, help="torch threads for training (default: torch's)."),
    devices: int = typer.Option(1, "--devices", min=1, help="Data-parallel processes (DDP: gloo on CPU, NCCL on CUDA); spawned here, or one per torchrun process."),
    val_filter: Path = typer.Option(None, "--val-filter", help="Validation tokens (e.g. DATA_ROOT/scene_filters/navval.yaml): their loss every epoch; model.pt is the best epoch's."),
    val_targets: Path = typer.Option(None, "--val-targets", help="hydra: targets of the validation tokens (`navsafe centaur targets` on them): the epoch with the best validation PDMS is kept."),
    patience: int = typer.Option(None, "--patience", min=1, help="Stop after this many epochs without a better validation score."),
) -> None:
    """Train a planner; resumable from its last finished epoch (run the same command again)."""
    from centaur.train import TrainConfig, train
    from navsafe.data.loader import resolve_data_root

    root = resolve_data_root(data_root)
    config = TrainConfig(model=model, data_root=str(root), out=str(out), seed=seed, preset=preset, epochs=epochs,
                         device=device, split=split, scene_filter=str(scene_filter) if scene_filter else None,
                         targets=str(targets) if targets else None, vocab=vocab,
                         features=str(features) if features else None, workers=workers, threads=threads,
                         devices=devices, val_filter=str(val_filter) if val_filter else None,
                         val_targets=str(val_targets) if val_targets else None, patience=patience)
    with progress_bars("features + training") as (progress,):
        folder = train(config, progress=progress, log=lambda m: console.print(m))
    console.print(f"checkpoint: {folder} (model.pt, config.json, loss_curve.png)")


@app.command("pretrained")
@domain_errors
def pretrained_command(
    name: str = typer.Argument(None, help="A shipped checkpoint (hydra-mini, ego-mini); none: list them."),
    out: Path = typer.Option(None, "--out", help="Copy it to this folder (for --agent-arg checkpoint=OUT)."),
) -> None:
    """The small checkpoints shipped with navsafe (trained on the mini world; navsafe demo --quick
    plans with them): list them, or copy one to a folder."""
    from centaur.pretrained import copy_pretrained, shipped

    known = shipped()
    if name is None:
        for ck in known.values():
            console.print(f"{ck.name}: {ck.model}, trained on {ck.trained_on}")
            console.print(f"  made by: {ck.command}")
        if not known:
            console.print("no checkpoints are shipped with this installation")
        return
    if out is None:
        raise NavsafeError(f"{name}: give --out FOLDER to copy it to")
    folder = copy_pretrained(name, out)
    console.print(f"{name}: {folder} (use --agent-arg checkpoint={folder})")


# ------------------------------------------------------------------------------- failures
@app.command("failures")
@domain_errors
def failures_command(
    run: Path = typer.Option(..., "--run", help="A `navsafe eval` run of the base planner (hydra) with uncertainty columns."),
    out: Path = typer.Option(..., "--out", help="Folder for failures.md, failures.csv, roc.png, uncertainty_hist.png."),
) -> None:
    """Failure identification (the paper's Table 3): TPR and accuracy of each uncertainty measure
    at the paper's thresholds, Select All / None, ROC curves and AUROC."""
    from centaur.failures import analyse_run, to_markdown

    table, paths = analyse_run(run, out)
    console.print(to_markdown(table))
    console.print("wrote: " + ", ".join(str(p) for p in paths))


# ------------------------------------------------------------------------------- validate
@app.command("validate")
@domain_errors
def validate_command(
    data_root: Path = DataRootOption,
    checkpoint: Path = typer.Option(..., "--checkpoint", help="A hydra checkpoint folder (`navsafe centaur train --model hydra`)."),
    val_filter: Path = typer.Option(None, "--val-filter", help="Validation tokens; default DATA_ROOT/scene_filters/navval.yaml."),
    out: Path = typer.Option(..., "--out", help="Folder for validation.md, validation.csv, choices.json, runs/."),
    split: str = TrainSplitOption,
    workers: int = typer.Option(1, "--workers", min=1, help="Worker processes for the evaluations."),
    max_tokens: int = typer.Option(None, "--max-tokens", min=1, help="Only the first N validation tokens (a quick look)."),
) -> None:
    """Centaur's choices on the validation split, never on test: the cluster-vote check per
    category, tau by supp. C's rule, then clusters, temperature, step, eta and buffer one at a
    time (a variant wins only when its by-log 95 % interval over the current one lies above 0)."""
    from centaur.validation import ValidationConfig, choose_on_validation
    from navsafe.data.loader import resolve_data_root
    from navsafe.data.root import DataRoot

    root = resolve_data_root(data_root)
    flt = val_filter or DataRoot(root).filter_path("navval")
    if not Path(flt).is_file():
        raise NavsafeError(f"no validation filter: {flt} does not exist (pass --val-filter)")
    cfg = ValidationConfig(data_root=str(root), out=str(out), checkpoint=str(checkpoint), val_filter=str(flt),
                           split=split, workers=workers, max_tokens=max_tokens)
    with progress_bars("validation") as (progress,):
        choose_on_validation(cfg, log=lambda m: console.print(m), progress=progress)
    console.print((out / "validation.md").read_text())
    console.print(f"choices: {out / 'choices.json'}")


# ------------------------------------------------------------------------------- reproduce
@app.command("reproduce")
@domain_errors
def reproduce_command(
    data_root: Path = DataRootOption,
    out: Path = typer.Option(..., "--out", help="Report folder (tables.md, runs/, models/, targets/)."),
    seeds: int = typer.Option(1, "--seeds", min=1, max=3, help="Training seeds: 1 or 3 (0, 1, 2)."),
    workers: int = typer.Option(1, "--workers", min=1, help="Worker processes (targets, features, evaluation)."),
    targets: Path = typer.Option(None, "--targets", help="An existing targets folder of the train split."),
    models: Path = typer.Option(None, "--models", help="A folder holding hydra-s<seed>/ and ego-s<seed>/ to reuse."),
    preset: str = typer.Option("mini", "--preset", help="Training preset: tiny (tests) | mini."),
    supplementary: bool = typer.Option(True, "--supplementary/--no-supplementary",
                                       help="Also supp. Table 7 (frames, SVD, selective, asynchronous)."),
    regression: bool = typer.Option(True, "--regression/--no-regression",
                                    help="Also the regression planners: TransFuser, LTF, TransFuser-SE (Tables 2, 4; "
                                         "supp. 5, 6, 8)."),
    validation: bool = typer.Option(True, "--validation/--no-validation",
                                    help="Where the world has scene_filters/navval.yaml: hydra trained with early "
                                         "stopping on it, and Centaur's settings chosen on it (`centaur validate`)."),
    epochs: int = typer.Option(None, "--epochs", min=1, help="Hydra's epochs (with validation: at most); default the "
                               "preset's (mini: 12; with validation at most 30, stopping early)."),
    patience: int = typer.Option(4, "--patience", min=1, help="With validation: stop after this many epochs without a better validation PDMS."),
    val_targets: Path = typer.Option(None, "--val-targets", help="An existing targets folder of the validation tokens."),
    extra_seed_rows: str = typer.Option("all", "--extra-seed-rows", help="Rows of the seeds after the first: all, or table2 (Hydra, Ego Status MLP, Hydra-SE, Centaur; the other rows then rest on the first seed, as Table 1 says)."),
) -> None:
    """Reproduce the paper's scoring-planner tables (1-4, supp. 6) on a world: trains what is
    missing, evaluates every row (resumable), writes Markdown beside the paper's numbers."""
    from centaur.reproduce import ReproduceConfig, reproduce
    from navsafe.data.loader import resolve_data_root

    cfg = ReproduceConfig(data_root=str(resolve_data_root(data_root)), out=str(out), seeds=tuple(range(seeds)),
                          workers=workers, targets=str(targets) if targets else None,
                          models=str(models) if models else None, preset=preset, supplementary=supplementary,
                          regression=regression, validation=validation, epochs=epochs, patience=patience,
                          val_targets=str(val_targets) if val_targets else None, extra_seed_rows=extra_seed_rows)
    with progress_bars("reproduce") as (progress,):
        path = reproduce(cfg, log=lambda m: console.print(m), progress=progress)
    console.print(path.read_text())
    console.print(f"report: {path}")
