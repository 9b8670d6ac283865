"""Clustering CLIP embeddings: k-means, 2-D maps, the periphery statistic, the paper's Fig. 3 and
the "repopulate" proposal step.

The Centaur paper shows (Fig. 3, a t-SNE of CLIP features of navtest) that the navsafe frames lie
in the periphery of the data. Here that claim is a number: each frame's Euclidean distance to
its k-means centre, as a percentile among all frames (0 = closest, 100 = farthest), compared
between navsafe frames (those with a category) and the rest by a one-sided Mann-Whitney U test.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from navsafe.categories import LEGACY_ORDINARY, ORDINARY, is_ordinary
from navsafe.categories import navsafe_categories as category_table
from navsafe.errors import NavsafeError
from navsafe.render.figures import save_figure

ProgressCallback = Callable[[int, int, str], None]

NOT_NAVSAFE = frozenset({"", "nan", ORDINARY, *LEGACY_ORDINARY})
"""Category values that mean "not a navsafe frame" (compared lower-case): those of
:func:`navsafe.categories.is_ordinary`, kept for old imports."""
N_INIT = 10
CLUSTERS_FILE = "clusters.parquet"
PERIPHERY_FILE = "periphery.md"
FIGURE_FILE = "fig3.png"
MANIFEST_FILE = "manifest.json"


# --------------------------------------------------------------------------------- clustering
def cluster(embeddings: np.ndarray, k: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """k-means (scikit-learn, ``n_init`` :data:`N_INIT`, seeded) of ``embeddings`` ``(N, D)``.

    Returns ``labels`` ``(N,)`` int64 in ``0..k-1``, ``centres`` ``(k, D)`` float64 and
    ``distance_to_centre`` ``(N,)`` float64 (Euclidean, embedding units; for unit-norm
    embeddings ``d**2 / 2`` is about the cosine distance)."""
    from sklearn.cluster import KMeans

    x = np.asarray(embeddings, dtype=np.float64)
    if x.ndim != 2 or len(x) == 0:
        raise NavsafeError(f"embeddings: expected a non-empty (N, D) array, got shape {x.shape}")
    if not 1 <= k <= len(x):
        raise NavsafeError(f"--k {k}: must be between 1 and the number of frames ({len(x)})")
    km = KMeans(n_clusters=k, n_init=N_INIT, random_state=seed).fit(x)
    labels = km.labels_.astype(np.int64)
    centres = km.cluster_centers_.astype(np.float64)
    return labels, centres, np.linalg.norm(x - centres[labels], axis=1)


def pca_2d(embeddings: np.ndarray) -> np.ndarray:
    """``(N, 2)`` float64: the first two principal components (embedding units)."""
    from sklearn.decomposition import PCA

    x = np.asarray(embeddings, dtype=np.float64)
    n = min(2, *x.shape)
    out = np.zeros((len(x), 2))
    out[:, :n] = PCA(n_components=n).fit_transform(x)
    return out


def tsne_perplexity(n: int) -> float:
    """``min(30, (N - 1) / 3)``: scikit-learn needs perplexity < N."""
    return float(min(30.0, (n - 1) / 3.0))


def tsne_2d(embeddings: np.ndarray, seed: int) -> np.ndarray:
    """``(N, 2)`` float64 t-SNE map (scikit-learn, PCA init, seeded; perplexity :func:`tsne_perplexity`).

    OpenMP is held to half the cores: scikit-learn's Barnes-Hut gradient with every core's thread
    on a machine that is busy anyway ran 30x slower (17 s instead of 0.5 s for 73 points, 2 cores)."""
    import os

    from sklearn.manifold import TSNE
    from threadpoolctl import threadpool_limits

    x = np.asarray(embeddings, dtype=np.float64)
    if len(x) < 2:
        return np.zeros((len(x), 2))
    with threadpool_limits(limits=max(1, (os.cpu_count() or 2) // 2), user_api="openmp"):
        return TSNE(n_components=2, perplexity=max(tsne_perplexity(len(x)), 1e-3), init="pca",
                    learning_rate="auto", random_state=seed).fit_transform(x).astype(np.float64)


def distance_percentile(distance: np.ndarray) -> np.ndarray:
    """``(N,)`` float64 in 0..100: each distance's rank among all (ties averaged), 0 = the
    smallest, 100 = the largest; 50 for a single frame."""
    from scipy.stats import rankdata

    d = np.asarray(distance, dtype=np.float64)
    if len(d) < 2:
        return np.full(len(d), 50.0)
    return 100.0 * (rankdata(d, method="average") - 1.0) / (len(d) - 1.0)


# ---------------------------------------------------------------------------------- periphery
def navsafe_categories(tokens: list[str] | np.ndarray, categories: Mapping[str, str] | None) -> np.ndarray:
    """``(N,)`` object: each token's navsafe category, or None (missing, ``ordinary`` or an older
    spelling of it: :func:`navsafe.categories.is_ordinary`)."""
    cats = categories or {}
    out = np.empty(len(tokens), dtype=object)
    for i, t in enumerate(tokens):
        c = cats.get(str(t))
        out[i] = None if is_ordinary(c) else str(c)
    return out


@dataclass(frozen=True)
class CategoryPeriphery:
    category: str
    n: int
    median_percentile: float
    mean_percentile: float
    share_above_p75: float


@dataclass(frozen=True)
class PeripheryStats:
    """Distance-to-centre percentiles (0..100 among all frames) of navsafe vs other frames.

    ``p_value``: one-sided Mann-Whitney U (navsafe percentiles greater than the others');
    ``share_*_above_p75``: fraction of the group above the 75th percentile (0.25 expected when
    the groups do not differ)."""

    n_frames: int
    n_navsafe: int
    n_other: int
    median_percentile_navsafe: float
    median_percentile_other: float
    mean_percentile_navsafe: float
    mean_percentile_other: float
    median_distance_navsafe: float
    median_distance_other: float
    share_navsafe_above_p75: float
    share_other_above_p75: float
    mann_whitney_u: float
    p_value: float
    per_category: tuple[CategoryPeriphery, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def interpretation(self, alpha: float = 0.05) -> str:
        """One sentence stated from the numbers."""
        nums = (f"mean percentile {self.mean_percentile_navsafe:.1f} vs {self.mean_percentile_other:.1f}, median "
                f"{self.median_percentile_navsafe:.1f} vs {self.median_percentile_other:.1f}, "
                f"{100 * self.share_navsafe_above_p75:.0f} % of navsafe frames above the 75th percentile, one-sided "
                f"Mann-Whitney p = {self.p_value:.2g}")
        if self.p_value < alpha and self.mean_percentile_navsafe > self.mean_percentile_other:
            return (f"The {self.n_navsafe} navsafe frames lie farther from their cluster centres than the "
                    f"{self.n_other} other frames ({nums}): they sit in the periphery of the clusters.")
        return (f"At the {100 * alpha:g} % level there is no evidence that the {self.n_navsafe} navsafe frames lie "
                f"farther from their cluster centres than the {self.n_other} other frames ({nums}).")


def periphery(distance: np.ndarray, categories: np.ndarray) -> PeripheryStats:
    """The periphery statistic of ``distance`` ``(N,)`` (to each frame's cluster centre) for
    ``categories`` ``(N,)`` object (a category, or None for a frame that is not navsafe)."""
    from scipy.stats import mannwhitneyu

    d = np.asarray(distance, dtype=np.float64)
    cats = np.asarray(categories, dtype=object)
    if d.shape != cats.shape or d.ndim != 1:
        raise NavsafeError(f"periphery: distance {d.shape} and categories {cats.shape} must both be (N,)")
    is_navsafe = np.array([c is not None for c in cats], dtype=bool)
    n_nav, n_other = int(is_navsafe.sum()), int((~is_navsafe).sum())
    if n_nav == 0 or n_other == 0:
        raise NavsafeError(f"periphery statistic needs both groups: {n_nav} navsafe and {n_other} other frames "
                         f"(check --categories)")
    pct = distance_percentile(d)
    a, b = pct[is_navsafe], pct[~is_navsafe]
    test = mannwhitneyu(a, b, alternative="greater")
    per_cat = []
    for c in sorted({str(c) for c in cats[is_navsafe]}):
        p = pct[cats == c]
        per_cat.append(CategoryPeriphery(c, len(p), float(np.median(p)), float(p.mean()), float((p > 75).mean())))
    return PeripheryStats(
        n_frames=len(d), n_navsafe=n_nav, n_other=n_other,
        median_percentile_navsafe=float(np.median(a)), median_percentile_other=float(np.median(b)),
        mean_percentile_navsafe=float(a.mean()), mean_percentile_other=float(b.mean()),
        median_distance_navsafe=float(np.median(d[is_navsafe])), median_distance_other=float(np.median(d[~is_navsafe])),
        share_navsafe_above_p75=float((a > 75).mean()), share_other_above_p75=float((b > 75).mean()),
        mann_whitney_u=float(test.statistic), p_value=float(test.pvalue), per_category=tuple(per_cat),
    )


def periphery_markdown(stats: PeripheryStats | None, *, k: int, seed: int, header_lines: list[str],
                       no_stats_reason: str = "") -> str:
    """``periphery.md``: a header (labels, inputs), the statistic as a table, one sentence."""
    lines = ["# Periphery statistic: navsafe frames vs the rest", ""]
    lines += [f"- **{h}**" if h.startswith(("SYNTHETIC", "RANDOM")) else f"- {h}" for h in header_lines]
    lines += ["", f"Distance of each frame to its k-means centre (k = {k}, seed {seed}), as a percentile among all "
              "frames (0 = closest, 100 = farthest).", ""]
    if stats is None:
        lines += [f"Not computed: {no_stats_reason}", ""]
        return "\n".join(lines)
    lines += ["| group | frames | median percentile | mean percentile | share above p75 | median distance |",
              "|---|---:|---:|---:|---:|---:|",
              f"| navsafe | {stats.n_navsafe} | {stats.median_percentile_navsafe:.1f} | "
              f"{stats.mean_percentile_navsafe:.1f} | {stats.share_navsafe_above_p75:.3f} | "
              f"{stats.median_distance_navsafe:.4f} |",
              f"| other | {stats.n_other} | {stats.median_percentile_other:.1f} | {stats.mean_percentile_other:.1f} | "
              f"{stats.share_other_above_p75:.3f} | {stats.median_distance_other:.4f} |", "",
              f"One-sided Mann-Whitney U (navsafe greater): U = {stats.mann_whitney_u:.1f}, p = {stats.p_value:.3g}.",
              "", "| category | frames | median percentile | mean percentile | share above p75 |",
              "|---|---:|---:|---:|---:|"]
    lines += [f"| {c.category} | {c.n} | {c.median_percentile:.1f} | {c.mean_percentile:.1f} | "
              f"{c.share_above_p75:.3f} |" for c in stats.per_category]
    lines += ["", stats.interpretation(), ""]
    return "\n".join(lines)


# ------------------------------------------------------------------------------------ picture
def _category_code(name: str) -> str:
    return category_table().code_of(name)


def draw_fig3(pca_xy: np.ndarray, tsne_xy: np.ndarray, categories: np.ndarray, out: str | Path,
              title: str) -> Path:
    """The paper's Fig. 3: t-SNE (left) and PCA (right) of the embeddings, ``(N, 2)`` each; frames
    without a category in light grey, navsafe frames coloured by category, legend of codes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cats = np.asarray(categories, dtype=object)
    other = np.array([c is None for c in cats], dtype=bool)
    names = sorted({str(c) for c in cats[~other]})
    cmap = plt.get_cmap("tab10" if len(names) <= 10 else "tab20")
    fig, axes = plt.subplots(1, 2, figsize=(13.0, 6.4), dpi=120)
    for ax, xy, what in ((axes[0], tsne_xy, "t-SNE"), (axes[1], pca_xy, "PCA")):
        xy = np.asarray(xy, dtype=np.float64)
        ax.scatter(xy[other, 0], xy[other, 1], s=6, c="lightgrey", linewidths=0, label=f"other ({int(other.sum())})")
        for i, name in enumerate(names):
            m = cats == name
            ax.scatter(xy[m, 0], xy[m, 1], s=14, color=cmap(i % cmap.N), linewidths=0,
                       label=f"{_category_code(name)} ({int(m.sum())})")
        ax.set_title(what)
        ax.set_xticks([])
        ax.set_yticks([])
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="center right", fontsize=8, markerscale=1.5, frameon=False)
    fig.suptitle(title, fontsize=9)
    return save_figure(plt, fig, out, rect=(0.0, 0.0, 0.88, 0.93))


# ---------------------------------------------------------------------------------- repopulate
def propose_similar(emb: pd.DataFrame, labelled: Mapping[str, str], category: str, n: int,
                    exclude: set[str] | frozenset[str] = frozenset()) -> list[tuple[str, float]]:
    """The paper's "repopulate" step: up to ``n`` unlabelled tokens (not in ``labelled``, not in
    ``exclude``) nearest in cosine distance (``1 - cos``, 0..2) to the labelled tokens of
    ``category`` (distance to the nearest of them), nearest first, as ``(token, distance)``."""
    from curation.clip_embed import embedding_matrix

    if n < 0:
        raise NavsafeError(f"propose_similar: n must be >= 0, got {n}")
    tokens = emb["token"].astype(str).to_numpy()
    x = embedding_matrix(emb).astype(np.float64)
    norms = np.linalg.norm(x, axis=1, keepdims=True)
    x = x / np.where(norms > 0, norms, 1.0)
    seeds = np.array([labelled.get(t) == category for t in tokens], dtype=bool)
    if not seeds.any():
        known = sorted({str(v) for v in labelled.values()})
        raise NavsafeError(f"category {category!r} has no labelled token among the {len(tokens)} embedded frames "
                         f"(labelled categories: {', '.join(known) or 'none'})")
    cand = np.array([t not in labelled and t not in exclude for t in tokens], dtype=bool)
    if not cand.any() or n == 0:
        return []
    dist = 1.0 - (x[cand] @ x[seeds].T).max(axis=1)
    order = np.argsort(dist, kind="stable")[:n]
    return [(str(t), float(d)) for t, d in zip(tokens[cand][order], dist[order])]


# ----------------------------------------------------------------------------------------- run
@dataclass(frozen=True)
class ClusterReport:
    out: Path
    files: dict[str, Path]
    stats: PeripheryStats | None
    manifest: dict[str, Any]
    warnings: tuple[str, ...]


def _default_categories(manifest: dict[str, Any] | None) -> tuple[Path | None, bool]:
    """The ground-truth ``token_categories.csv`` of the embedded world the embeddings came from."""
    from navsafe.data.root import DataRoot

    root = (manifest or {}).get("data_root")
    if not root:
        return None, False
    world = DataRoot(root)
    path = world.token_categories_path
    return (path, True) if path.is_file() and world.is_synthetic else (None, False)


def cluster_to_folder(embeddings: Path, out: Path, categories: Path | None = None, k: int = 20, seed: int = 0,
                      progress: ProgressCallback | None = None) -> ClusterReport:
    """Cluster an embed folder (or its Parquet) and write ``clusters.parquet``, ``periphery.md``,
    ``fig3.png`` and ``manifest.json`` to ``out``.

    ``categories``: a CSV / Parquet / JSON token -> category (see
    :func:`navsafe.evaluate.categories.read_category_map`); default: the embedded world's
    ground truth when the embeddings came from one (marked synthetic)."""
    import io

    import pyarrow as pa
    import pyarrow.parquet as pq

    import navsafe
    from curation.clip_embed import _atomic_write_bytes, file_sha256, read_embeddings, write_json_atomic
    from navsafe.data.root import synthetic_label
    from navsafe.evaluate.categories import read_category_map

    t0 = time.monotonic()
    steps = 5
    emb, x, emb_manifest = read_embeddings(embeddings)
    emb_manifest = emb_manifest or {}
    warnings: list[str] = []
    cat_source, cat_synthetic = (Path(categories), False) if categories is not None else _default_categories(emb_manifest)
    cat_map = read_category_map(cat_source) if cat_source is not None else None
    if cat_source is None:
        warnings.append("no --categories and the embeddings do not come from an embedded world: every frame is "
                        "'other', the periphery statistic is not computed")
    tokens = emb["token"].astype(str).tolist()
    cats = navsafe_categories(tokens, cat_map)

    labels_syn = [emb_manifest.get("synthetic")]
    if cat_synthetic and emb_manifest.get("data_root"):
        labels_syn.append(synthetic_label(emb_manifest["data_root"]))
    synthetic = next((lab for lab in labels_syn if lab), None)
    random_note = emb_manifest.get("note") if emb_manifest.get("random_weights") else None

    if progress is not None:
        progress(1, steps, "k-means")
    labels, centres, distance = cluster(x, k, seed)
    pct = distance_percentile(distance)
    if progress is not None:
        progress(2, steps, "PCA")
    pca = pca_2d(x)
    if progress is not None:
        progress(3, steps, "t-SNE")
    tsne = tsne_2d(x, seed)
    if progress is not None:
        progress(4, steps, "periphery statistic, picture")
    stats, reason = None, ""
    try:
        stats = periphery(distance, cats) if cat_map is not None else None
        reason = "" if cat_map is not None else "no categories (pass --categories CSV with token,category)"
    except ValueError as exc:
        reason = str(exc)
        warnings.append(f"periphery statistic not computed: {exc}")

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = pa.table({
        "token": pa.array(tokens, pa.string()), "cluster": pa.array(labels.astype(np.int32), pa.int32()),
        "distance": pa.array(distance, pa.float64()), "percentile": pa.array(pct, pa.float64()),
        "pca_x": pa.array(pca[:, 0], pa.float64()), "pca_y": pa.array(pca[:, 1], pa.float64()),
        "tsne_x": pa.array(tsne[:, 0], pa.float64()), "tsne_y": pa.array(tsne[:, 1], pa.float64()),
        "category": pa.array(list(cats), pa.string()),
    })
    buf = io.BytesIO()
    pq.write_table(table, buf)
    files = {"clusters": _atomic_write_bytes(out / CLUSTERS_FILE, buf.getvalue())}

    source = emb_manifest.get("weights", "unknown model")
    header = [h for h in (synthetic, random_note) if h]
    cat_line = ("categories: none" if cat_source is None else
                f"categories: {cat_source}" + (" (ground truth of the synthetic embedded world)" if cat_synthetic else ""))
    header += [f"embeddings: {embeddings} ({len(tokens)} frames of split {emb_manifest.get('split', '?')}, {source})",
               cat_line]
    md = periphery_markdown(stats, k=k, seed=seed, header_lines=header, no_stats_reason=reason)
    files["periphery"] = _atomic_write_bytes(out / PERIPHERY_FILE, md.encode())

    title = (f"CLIP features ({source}) of split {emb_manifest.get('split', '?')}: {len(tokens)} frames, "
             f"navsafe frames coloured by category")
    title = "\n".join([h for h in (synthetic, random_note) if h] + [title])
    files["figure"] = draw_fig3(pca, tsne, cats, out / FIGURE_FILE, title)

    parquet = Path(embeddings) / "embeddings.parquet" if Path(embeddings).is_dir() else Path(embeddings)
    manifest = {
        "kind": "navsafe.curation.clusters", "navsafe_version": navsafe.__version__,
        "embeddings": str(parquet), "embeddings_sha256": file_sha256(parquet),
        "model_key": emb_manifest.get("model_key"), "weights": source,
        "random_weights": bool(emb_manifest.get("random_weights", False)), "note": random_note,
        "split": emb_manifest.get("split"), "categories": None if cat_source is None else str(cat_source),
        "categories_sha256": None if cat_source is None else file_sha256(cat_source),
        "categories_synthetic_ground_truth": cat_synthetic,
        "k": k, "seed": seed, "kmeans_n_init": N_INIT, "distance": "Euclidean to the k-means centre",
        "tsne_perplexity": tsne_perplexity(len(tokens)), "n_frames": len(tokens),
        "n_navsafe": int(sum(c is not None for c in cats)),
        "periphery": None if stats is None else stats.to_dict(), "periphery_not_computed": reason or None,
        "interpretation": None if stats is None else stats.interpretation(),
        "synthetic": synthetic, "warnings": warnings,
        "files": {name: p.name for name, p in files.items()},
        "seconds": round(time.monotonic() - t0, 3),
    }
    files["manifest"] = write_json_atomic(out / MANIFEST_FILE, manifest)
    if progress is not None:
        progress(steps, steps, "written")
    return ClusterReport(out, files, stats, manifest, tuple(warnings))
