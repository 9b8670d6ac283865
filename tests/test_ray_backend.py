"""--backend ray gives what --backend process gives: metric caches, targets, eval runs (a local Ray)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

ray = pytest.importorskip("ray", reason="Ray is not installed (pip install 'navsafe[ray]')")


@pytest.fixture(scope="module", autouse=True)
def local_ray():
    """One local Ray instance for the module (map_tokens uses it and leaves it running)."""
    saved = os.environ.pop("RAY_ADDRESS", None)
    ray.init(address="local", num_cpus=2, include_dashboard=False, log_to_driver=False)
    yield
    ray.shutdown()
    if saved is not None:
        os.environ["RAY_ADDRESS"] = saved


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    from navsafe.world.generate import Preset, generate_world

    root = tmp_path_factory.mktemp("raybk") / "world"
    generate_world(root, Preset("raybk", 0, 1, 0, 1, camera_px=(128, 72), max_clip_s=9.0), seed=2, workers=1,
                   split_filter=False)
    return root


def test_metric_caches_and_eval_runs_match_the_process_backend(world: Path, tmp_path: Path):
    from navsafe.data.loader import SceneLoader
    from navsafe.evaluate.run import EvalConfig, evaluate
    from navsafe.pdms.cache_store import MetricCacheStore

    loader = SceneLoader(world, "test")
    tokens = loader.tokens()[:6]
    built = {}
    for backend in ("process", "ray"):
        store = MetricCacheStore(tmp_path / f"cache_{backend}")
        report = store.build(loader, tokens, workers=2, backend=backend)
        assert sorted(report.built) == sorted(tokens) and not report.failed
        built[backend] = {p.relative_to(store.cache_dir): p.read_bytes() for p in store.cache_dir.rglob("*.nsmc")}
    assert built["ray"] == built["process"]  # byte for byte
    runs = {}
    for backend in ("process", "ray"):
        res = evaluate(EvalConfig("constant_velocity", str(world), "test", None, cache_dir=str(tmp_path / "cache_process")),
                       tmp_path / f"run_{backend}", workers=2, backend=backend).results
        runs[backend] = res.drop(columns=[c for c in res.columns if c.startswith("agent_")]).sort_values("token")
    pd.testing.assert_frame_equal(runs["ray"].reset_index(drop=True), runs["process"].reset_index(drop=True))


def test_targets_match_the_process_backend(world: Path, tmp_path: Path):
    from centaur.targets import Targets, TargetsConfig, compute_targets
    from navsafe.vocab import load_vocabulary, save_vocabulary

    v = load_vocabulary("hydra_mdp_8192").poses
    vocab = save_vocabulary(v[np.sort(np.random.default_rng(0).choice(len(v), 32, replace=False))], tmp_path / "v.npy")
    out = {}
    for backend in ("process", "ray"):
        compute_targets(TargetsConfig(str(world), "trainval", str(vocab), str(tmp_path / f"t_{backend}"),
                                      str(tmp_path / "cache")), workers=2, backend=backend)
        t = Targets(tmp_path / f"t_{backend}")
        out[backend] = {tok: t.load(tok) for tok in t.tokens}
    assert out["ray"].keys() == out["process"].keys() and out["ray"]
    assert all(np.array_equal(out["ray"][k], out["process"][k]) for k in out["ray"])
