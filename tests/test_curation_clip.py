"""CLIP embedding (tiny random-weights open_clip model), its content-hash cache, clustering, the
periphery statistic, the repopulate proposals and the two CLI commands (issue 11, part 5)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import typer
from typer.testing import CliRunner

from curation.clip_cli import cluster_command, embed_command
from curation.clip_cluster import cluster, distance_percentile, periphery, propose_similar
from curation.clip_embed import (
    TINY_TEST_MODEL,
    embed_split,
    embedding_matrix,
    file_sha256,
    load_clip,
    resolve_clip,
)
from navsafe.data.loader import SceneLoader

runner = CliRunner()


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    """A tiny embedded world (test split: 4 ordinary logs, 256 x 144 px cameras), unfiltered."""
    from navsafe.world.generate import generate_world

    root = tmp_path_factory.mktemp("clipworld") / "w"
    generate_world(root, "tiny", seed=3, split_filter=False)
    return root


@pytest.fixture(scope="module")
def tiny():
    return load_clip(TINY_TEST_MODEL)


class CountingModel:
    """Wraps an open_clip model; counts images through ``encode_image``."""

    def __init__(self, model) -> None:
        self.model = model
        self.n_images = 0

    def parameters(self):
        return self.model.parameters()

    def encode_image(self, batch):
        self.n_images += len(batch)
        return self.model.encode_image(batch)


def _app() -> typer.Typer:
    app = typer.Typer()
    app.command("embed")(embed_command)
    app.command("cluster")(cluster_command)
    return app


def test_tiny_model_embeds_every_test_frame_unit_norm_and_deterministic(world: Path, tiny, tmp_path: Path):
    loader = SceneLoader(world, "test")
    model, preprocess, key = tiny
    a = embed_split(loader, model, preprocess, key, tmp_path / "c1", batch_size=16)
    again = load_clip(TINY_TEST_MODEL)  # a fresh random init: seeded, so the same weights
    b = embed_split(loader, again[0], again[1], again[2], tmp_path / "c2", batch_size=7)
    xa, xb = embedding_matrix(a), embedding_matrix(b)
    assert a["token"].tolist() == loader.tokens() and len(a) > 10
    assert xa.dtype == np.float32 and xa.shape == (len(a), 32)
    np.testing.assert_allclose(np.linalg.norm(xa, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(xa, xb, atol=1e-5)  # batch size and re-initialisation change nothing
    assert len(np.unique(xa.round(6), axis=0)) > len(a) // 2  # different images, different embeddings
    # image_sha256 is the CAM_F0 file of the current (last history) frame
    h = loader.scene_filter.num_history_frames
    t = loader.tokens()[3]
    rel = loader.frame_dicts(t)[h - 1]["cams"]["CAM_F0"]["data_path"]
    assert a.loc[3, "image_sha256"] == file_sha256(loader.sensor_blobs_dir / rel)


def test_second_run_is_served_by_the_cache_without_a_forward_pass(world: Path, tiny, tmp_path: Path):
    loader = SceneLoader(world, "test")
    model, preprocess, key = tiny
    counting = CountingModel(model)
    first = embed_split(loader, counting, preprocess, key, tmp_path / "cache")
    assert counting.n_images == first.attrs["n_unique_images"] > 0 and first.attrs["n_cached"] == 0
    counting.n_images = 0
    second = embed_split(loader, counting, preprocess, key, tmp_path / "cache")
    assert counting.n_images == 0 and second.attrs["n_computed"] == 0
    assert np.array_equal(embedding_matrix(first), embedding_matrix(second))
    # with every image cached no model is needed at all
    third = embed_split(loader, None, None, key, tmp_path / "cache")
    assert np.array_equal(embedding_matrix(first), embedding_matrix(third))
    # another model key does not see this cache
    with pytest.raises(ValueError, match="not in the cache"):
        embed_split(loader, None, None, "other-model", tmp_path / "cache")


def test_changing_one_image_changes_only_its_embedding(world: Path, tiny, tmp_path: Path):
    from navsafe.data.sensors import read_image, write_image

    root = tmp_path / "w"
    shutil.copytree(world, root)
    model, preprocess, key = tiny
    before = embed_split(SceneLoader(root, "test"), model, preprocess, key, tmp_path / "cache")
    loader = SceneLoader(root, "test")
    token = loader.tokens()[5]
    rel = loader.frame_dicts(token)[loader.scene_filter.num_history_frames - 1]["cams"]["CAM_F0"]["data_path"]
    path = loader.sensor_blobs_dir / rel
    write_image(path, 255 - read_image(path))  # new content, same file
    counting = CountingModel(model)
    after = embed_split(loader, counting, preprocess, key, tmp_path / "cache")
    assert counting.n_images == 1 and after.attrs["n_computed"] == 1
    changed = ~np.all(embedding_matrix(before) == embedding_matrix(after), axis=1)
    assert after["token"][changed].tolist() == [token]
    assert (before["image_sha256"] != after["image_sha256"]).sum() == 1


def test_a_token_without_its_camera_image_is_a_one_line_error(world: Path, tiny, tmp_path: Path):
    root = tmp_path / "w"
    shutil.copytree(world, root)
    loader = SceneLoader(root, "test")
    token = loader.tokens()[2]
    rel = loader.frame_dicts(token)[loader.scene_filter.num_history_frames - 1]["cams"]["CAM_F0"]["data_path"]
    (loader.sensor_blobs_dir / rel).unlink()
    with pytest.raises(ValueError) as info:
        embed_split(loader, *tiny, tmp_path / "cache")
    message = str(info.value)
    assert token in message and str(rel) in message and "\n" not in message


def test_missing_pretrained_weights_say_what_to_do_without_the_network(monkeypatch, tmp_path: Path):
    import curation.clip_embed as ce

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "empty-hub"))

    def no_network(*args, **kwargs):
        raise AssertionError("the network was probed")

    monkeypatch.setattr(ce, "_hub_reachable", no_network)
    with pytest.raises(ValueError) as info:
        resolve_clip("ViT-B-32")
    message = str(info.value)
    assert "ViT-B-32/laion2b_s34b_b79k" in message and "--checkpoint FILE" in message and "internet" in message
    assert "\n" not in message
    result = runner.invoke(_app(), ["embed", "--data-root", str(tmp_path), "--out", str(tmp_path / "o")])
    assert result.exit_code == 1 and "--checkpoint FILE" in result.output and "Traceback" not in result.output
    with pytest.raises(ValueError, match="random and --checkpoint"):
        resolve_clip("ViT-B-32", "random", tmp_path / "x.pt")


def test_random_if_missing_falls_back_to_random_weights_and_says_so(world: Path, monkeypatch, tmp_path: Path):
    """``--random-if-missing`` (navsafe demo's embed step): missing weights -> navsafe-tiny-test with
    random weights, a warning naming the missing weights and a manifest that says random; a model
    name that does not exist still stops (only missing weights fall back)."""
    import curation.clip_embed as ce

    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path / "empty-hub"))
    monkeypatch.setattr(ce, "_hub_reachable", lambda *a, **k: False)
    out = tmp_path / "o"
    result = runner.invoke(_app(), ["embed", "--data-root", str(world), "--split", "test", "--model", "ViT-B-32",
                                    "--random-if-missing", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "ViT-B-32/laion2b_s34b_b79k" in result.output and "random weights instead" in result.output
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["random_weights"] is True and manifest["model"] == TINY_TEST_MODEL
    typo = runner.invoke(_app(), ["embed", "--data-root", str(world), "--split", "test", "--model", "ViT-B-99",
                                  "--random-if-missing", "--out", str(tmp_path / "t")])
    assert typo.exit_code == 1 and "not an open_clip model" in typo.output


def test_a_local_checkpoint_gives_the_same_embeddings_and_its_hash(world: Path, tiny, tmp_path: Path):
    from safetensors.torch import save_file

    model, preprocess, key = tiny
    ckpt = tmp_path / "tiny.safetensors"
    save_file({k: v.contiguous() for k, v in model.state_dict().items()}, str(ckpt))
    spec = resolve_clip(TINY_TEST_MODEL, checkpoint=ckpt)
    assert not spec.random_weights and spec.checkpoint_sha256 == file_sha256(ckpt) and spec.key != key
    loaded, pre, key2 = load_clip(TINY_TEST_MODEL, checkpoint=ckpt)
    loader = SceneLoader(world, "test", scene_filter=None)
    a = embed_split(loader, model, preprocess, key, tmp_path / "c")
    b = embed_split(loader, loaded, pre, key2, tmp_path / "c")
    np.testing.assert_allclose(embedding_matrix(a), embedding_matrix(b), atol=1e-5)
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a checkpoint")
    with pytest.raises(ValueError, match="bad.safetensors"):
        load_clip(TINY_TEST_MODEL, checkpoint=bad)


def _blobs(rng: np.random.Generator, n: int, d: int = 8, k: int = 3, spread: float = 1.0):
    centres = rng.normal(0.0, 10.0, size=(k, d))
    which = rng.integers(0, k, size=n)
    return centres[which] + spread * rng.normal(size=(n, d)), centres, which


def test_cluster_is_seeded_and_distances_are_to_the_own_centre():
    x, _, _ = _blobs(np.random.default_rng(1), 120)
    labels, centres, dist = cluster(x, 3, seed=0)
    labels2, _, dist2 = cluster(x, 3, seed=0)
    assert np.array_equal(labels, labels2) and np.allclose(dist, dist2)
    assert labels.shape == (120,) and set(labels) == {0, 1, 2} and centres.shape == (3, 8)
    np.testing.assert_allclose(dist, [np.linalg.norm(x[i] - centres[labels[i]]) for i in range(len(x))])
    pct = distance_percentile(dist)
    assert pct.min() == 0.0 and pct.max() == 100.0
    assert np.all(np.diff(pct[np.argsort(dist)]) >= 0)
    with pytest.raises(ValueError, match="--k 500"):
        cluster(x, 500, seed=0)


def test_periphery_finds_points_placed_far_from_the_centres_and_not_random_ones():
    rng = np.random.default_rng(7)
    x, centres, which = _blobs(rng, 400)
    far = rng.choice(len(x), 40, replace=False)
    x[far] = centres[which[far]] + 3.0 * (x[far] - centres[which[far]])  # pushed out of their blob
    labels, _, dist = cluster(x, 3, seed=0)
    cats = np.array([None] * len(x), dtype=object)
    cats[far] = np.where(np.arange(40) % 2 == 0, "Yielding", "Roundabout")
    stats = periphery(dist, cats)
    assert stats.n_navsafe == 40 and stats.n_other == 360
    assert stats.p_value < 1e-6 and stats.mean_percentile_navsafe > 75 and stats.median_percentile_navsafe > 50
    assert stats.share_navsafe_above_p75 > 0.6 and {c.category for c in stats.per_category} == {"Yielding", "Roundabout"}
    assert "periphery" in stats.interpretation()

    y, _, _ = _blobs(np.random.default_rng(8), 400)  # "navsafe" points from the same distribution
    _, _, dist_y = cluster(y, 3, seed=0)
    cats_y = np.array([None] * len(y), dtype=object)
    cats_y[np.random.default_rng(9).choice(len(y), 40, replace=False)] = "Yielding"
    null = periphery(dist_y, cats_y)
    assert null.p_value > 0.05 and abs(null.mean_percentile_navsafe - 50) < 15
    assert "no evidence" in null.interpretation()
    with pytest.raises(ValueError, match="both groups"):
        periphery(dist_y, np.array([None] * len(y), dtype=object))


def test_propose_similar_is_nearest_first_and_never_returns_labelled_or_excluded():
    rng = np.random.default_rng(3)
    x = rng.normal(size=(60, 16)).astype(np.float32)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    emb = pd.DataFrame({"token": [f"t{i:02d}" for i in range(60)]})
    emb["embedding"] = list(x)
    labelled = {"t00": "Yielding", "t01": "Yielding", "t02": "Roundabout", "t03": "none"}
    exclude = {"t10", "t11"}
    got = propose_similar(emb, labelled, "Yielding", 8, exclude)
    assert len(got) == 8
    assert not {t for t, _ in got} & (set(labelled) | exclude)
    assert [d for _, d in got] == sorted(d for _, d in got)
    # against a slow loop: 1 - cos to the nearest labelled Yielding token, over the candidates
    slow = sorted(((f"t{i:02d}", min(1 - float(x[i] @ x[j]) for j in (0, 1))) for i in range(60)
                   if f"t{i:02d}" not in labelled and f"t{i:02d}" not in exclude), key=lambda r: r[1])[:8]
    assert [t for t, _ in got] == [t for t, _ in slow]
    np.testing.assert_allclose([d for _, d in got], [d for _, d in slow], atol=1e-6)
    with pytest.raises(ValueError) as info:
        propose_similar(emb, labelled, "Enter ramp", 5, exclude)
    assert "Enter ramp" in str(info.value) and "\n" not in str(info.value)


def test_cli_embeds_clusters_and_draws_the_picture(world: Path, tmp_path: Path):
    from navsafe.world.labels import synthetic_label

    label = synthetic_label(world)
    emb_dir = tmp_path / "cur" / "embeddings"
    args = ["embed", "--data-root", str(world), "--split", "test", "--model", TINY_TEST_MODEL,
            "--out", str(emb_dir), "--batch-size", "16"]
    first = runner.invoke(_app(), args)
    assert first.exit_code == 0, first.output
    assert (emb_dir / "embeddings.parquet").is_file() and (tmp_path / "cur" / "clip_cache").is_dir()
    manifest = json.loads((emb_dir / "manifest.json").read_text())
    n = len(SceneLoader(world, "test"))
    assert manifest["n_tokens"] == n and manifest["synthetic"] == label and manifest["random_weights"] is True
    assert manifest["n_computed"] == n and manifest["navsafe_version"] and "RANDOM WEIGHTS" in first.output
    second = runner.invoke(_app(), args)
    assert second.exit_code == 0 and "all from the cache" in second.output
    assert json.loads((emb_dir / "manifest.json").read_text())["n_computed"] == 0

    tokens = pd.read_parquet(emb_dir / "embeddings.parquet")["token"].tolist()
    cats = tmp_path / "cats.csv"
    pd.DataFrame({"token": tokens[:30], "category": ["Yielding"] * 10 + ["Roundabout"] * 10 + ["none"] * 10}
                 ).to_csv(cats, index=False)
    out = tmp_path / "cur" / "clusters"
    result = runner.invoke(_app(), ["cluster", "--embeddings", str(emb_dir), "--categories", str(cats), "--k", "4",
                                    "--out", str(out)])
    assert result.exit_code == 0, result.output
    clusters = pd.read_parquet(out / "clusters.parquet")
    assert list(clusters.columns) == ["token", "cluster", "distance", "percentile", "pca_x", "pca_y", "tsne_x",
                                      "tsne_y", "category"]
    assert len(clusters) == n and clusters["category"].notna().sum() == 20 and clusters["cluster"].nunique() == 4
    md = (out / "periphery.md").read_text()
    assert label in md and "| navsafe | 20 |" in md and "Mann-Whitney" in md and "RANDOM WEIGHTS" in md
    png = (out / "fig3.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    m = json.loads((out / "manifest.json").read_text())
    assert m["synthetic"] == label and m["periphery"]["n_navsafe"] == 20 and m["k"] == 4

    # no --categories: the world's own ground truth (all ordinary in the tiny test split), marked synthetic
    default = runner.invoke(_app(), ["cluster", "--embeddings", str(emb_dir / "embeddings.parquet"), "--k", "3",
                                     "--out", str(tmp_path / "c2")])
    assert default.exit_code == 0, default.output
    m2 = json.loads((tmp_path / "c2" / "manifest.json").read_text())
    assert m2["categories_synthetic_ground_truth"] is True and m2["categories"].endswith("token_categories.csv")
    assert m2["periphery"] is None and "both groups" in (tmp_path / "c2" / "periphery.md").read_text()
