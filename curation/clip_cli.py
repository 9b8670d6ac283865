"""``navsafe curate embed`` and ``navsafe curate cluster``: typer command functions (the curation
app registers them; this module builds no app). Heavy imports happen inside the commands."""

from __future__ import annotations

from pathlib import Path

import typer

from navsafe.clikit import (
    DataRootOption,
    FilterOption,
    SplitOption,
    console,
    domain_errors,
    print_warning,
    progress_bars,
    styled,
)
from navsafe.errors import NavsafeError


@domain_errors
def embed_command(
    data_root: Path = DataRootOption,
    split: str = SplitOption,
    scene_filter: Path = FilterOption,
    model: str = typer.Option("ViT-B-32", "--model", help="open_clip model name; navsafe-tiny-test = a tiny "
                              "random-weights ViT for tests and demos."),
    pretrained: str = typer.Option(None, "--pretrained", help="open_clip pretrained tag (default for ViT-B-32: "
                                   "laion2b_s34b_b79k, read from the Hugging Face cache), or 'random' for "
                                   "untrained weights (every output then says so)."),
    checkpoint: Path = typer.Option(None, "--checkpoint", help="A local open_clip state dict (.pt/.bin/"
                                    ".safetensors) instead of a tag; its sha256 goes into the manifest."),
    out: Path = typer.Option(Path("cur/embeddings"), "--out", help="Folder for embeddings.parquet and manifest.json."),
    cache: Path = typer.Option(None, "--cache", help="Embedding cache (one .npy per image content hash and model); "
                               "default: clip_cache/ beside OUT (OUT/../clip_cache)."),
    batch_size: int = typer.Option(32, "--batch-size", min=1, help="Images per forward pass."),
    device: str = typer.Option("cpu", "--device", help="torch device: cpu, cuda, cuda:0, ..."),
    backend: str = typer.Option("local", "--backend", help="local (this process) | process | ray (RAY_ADDRESS: a "
                                "cluster): batches encoded by --workers processes or Ray tasks."),
    workers: int = typer.Option(1, "--workers", min=1, help="Processes (or Ray tasks in flight) for process / ray."),
    random_if_missing: bool = typer.Option(False, "--random-if-missing", help="When the named weights are neither "
                                           "cached nor downloadable, embed with navsafe-tiny-test's random weights "
                                           "instead of stopping (said in every output; navsafe demo uses it)."),
) -> None:
    """Embed the CAM_F0 image of every token's current frame with CLIP (open_clip), L2-normalised,
    cached by image content: a rerun computes nothing."""
    from curation.clip_embed import RANDOM, TINY_TEST_MODEL, MissingWeights, embed_to_folder, resolve_clip
    from navsafe.clikit import make_loader

    if backend not in ("local", "process", "ray"):
        raise NavsafeError(f"--backend {backend!r}: choose local, process or ray")
    try:
        spec = resolve_clip(model, pretrained, checkpoint)
    except MissingWeights as exc:
        if not random_if_missing:
            raise
        print_warning(f"{exc}; --random-if-missing: embedding with {TINY_TEST_MODEL}, random weights instead")
        spec = resolve_clip(TINY_TEST_MODEL, RANDOM)
    loader = make_loader(data_root, split, scene_filter, None)
    for line in loader.filter_warnings():
        print_warning(line)
    cache_dir = cache if cache is not None else out.parent / "clip_cache"
    with progress_bars("CLIP embeddings") as (progress,):
        report = embed_to_folder(loader, spec, out, cache_dir, batch_size=batch_size, device=device,
                                 scene_filter=scene_filter, progress=progress, backend=backend, workers=workers)
    m = report.manifest
    if m["synthetic"]:
        console.print(styled((m["synthetic"], "bold yellow")))
    if spec.random_weights:
        console.print(styled((m["note"], "bold yellow")))
    origin = ("all from the cache, model not loaded" if not report.model_loaded else
              f"{report.n_computed} images embedded, {report.n_cached} from the cache")
    console.print(f"{report.parquet}: {report.n_tokens} embeddings ({m['embedding_dim']}-d, {spec.describe()}) of "
                  f"split {split}; {origin}; cache {m['cache_dir']}; {report.seconds:.1f} s")
    console.print(f"{report.out / 'manifest.json'}: manifest")


@domain_errors
def cluster_command(
    embeddings: Path = typer.Option(Path("cur/embeddings"), "--embeddings", help="The embed OUT folder or its "
                                    "embeddings.parquet."),
    categories: Path = typer.Option(None, "--categories", help="CSV (or Parquet/JSON) token,category; 'none', "
                                    "'ordinary' or missing = not navsafe. Default: the embedded world's ground "
                                    "truth (navsafe_world/token_categories.csv) when the embeddings came from one."),
    k: int = typer.Option(20, "--k", min=1, help="Number of k-means clusters."),
    seed: int = typer.Option(0, "--seed", min=0, help="k-means and t-SNE seed."),
    out: Path = typer.Option(Path("cur/clusters"), "--out", help="Folder for clusters.parquet, periphery.md, "
                             "fig3.png, manifest.json."),
) -> None:
    """Cluster CLIP embeddings (k-means), map them in 2-D (PCA, t-SNE), test whether navsafe frames
    lie in the periphery of the clusters, and draw the paper's Fig. 3."""
    from curation.clip_cluster import cluster_to_folder

    with progress_bars("clustering") as (progress,):
        report = cluster_to_folder(embeddings, out, categories=categories, k=k, seed=seed, progress=progress)
    for line in report.warnings:
        print_warning(line)
    m = report.manifest
    if m["synthetic"]:
        console.print(styled((m["synthetic"], "bold yellow")))
    if m["note"]:
        console.print(styled((m["note"], "bold yellow")))
    if report.stats is not None:
        console.print(report.stats.interpretation())
    for name, path in report.files.items():
        console.print(f"{path}: {name}")
