"""Vocabularies and PDMS distillation targets (issue 9, parts 1-2)."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from centaur.targets import (
    COLUMNS,
    Targets,
    TargetsConfig,
    TargetsError,
    compute_targets,
    decode,
    encode,
)
from navsafe.cli import build_app
from navsafe.data.loader import SceneLoader
from navsafe.pdms.api import score_trajectories
from navsafe.pdms.cache_store import MetricCacheStore
from navsafe.vocab import (
    VocabularyError,
    build_vocabulary,
    load_vocabulary,
    resample_future,
    save_vocabulary,
)
from navsafe.world.generate import Preset, generate_world

runner = CliRunner()
SHARED_VOCAB = Path(__file__).resolve().parents[2] / "shared" / "vocab" / "hydra_mdp_8192.npy"
WORLD = Preset("targets", test_logs_per_category=0, test_ordinary_logs=0, train_logs_per_category=0,
               train_ordinary_logs=2, camera_px=(64, 36), max_clip_s=9.0)


# ------------------------------------------------------------------------------ vocabulary
def test_shipped_vocabulary_is_the_shared_file_byte_for_byte():
    v = load_vocabulary("hydra_mdp_8192")
    assert v.poses.shape == (8192, 40, 3) and v.poses.dtype == np.float32
    if SHARED_VOCAB.exists():
        assert np.array_equal(v.poses, np.load(SHARED_VOCAB))
    assert v.horizon_s == pytest.approx(4.0)
    assert not v.poses.flags.writeable
    # NAVSIM's 8 poses are the 5th, 10th, ... 40th
    assert np.array_equal(v.navsim_poses(), v.poses[:, [4, 9, 14, 19, 24, 29, 34, 39]])
    assert v.sha256 == load_vocabulary("hydra_mdp_8192").sha256


def test_bad_vocabularies_are_one_line_errors_naming_the_file(tmp_path: Path):
    with pytest.raises(VocabularyError, match="unknown|no such"):
        load_vocabulary("hydra_mdp_9999")
    evil = tmp_path / "evil.npy"
    np.save(evil, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(VocabularyError, match="evil.npy"):
        load_vocabulary(evil)
    flat = tmp_path / "flat.npy"
    np.save(flat, np.zeros((5, 40)))
    with pytest.raises(VocabularyError, match=r"flat.npy.*\(K, T, 3\)"):
        load_vocabulary(flat)
    nan = np.zeros((4, 40, 3))
    nan[2, 7, 1] = np.nan
    np.save(tmp_path / "nan.npy", nan)
    with pytest.raises(VocabularyError, match="trajectory 2, pose 7: y is not finite"):
        load_vocabulary(tmp_path / "nan.npy")
    far = np.zeros((4, 40, 3))
    far[1, 3, 0] = 5000.0
    np.save(tmp_path / "far.npy", far)
    with pytest.raises(VocabularyError, match="trajectory 1, pose 3"):
        load_vocabulary(tmp_path / "far.npy")
    text = tmp_path / "text.npy"
    text.write_text("not an array")
    with pytest.raises(VocabularyError, match="text.npy"):
        load_vocabulary(text)


def test_resample_future_is_linear_in_time_and_keeps_the_given_poses():
    t = np.arange(1, 9) * 0.5
    poses = np.stack([3.0 * t, 0.2 * t**2, 0.1 * t], axis=1)[None]  # (1, 8, 3)
    out = resample_future(poses)
    assert out.shape == (1, 40, 3)
    assert np.allclose(out[0, 4::5], poses[0])  # 0.5 s, 1.0 s, ... unchanged
    assert np.allclose(out[0, 0], poses[0, 0] * 0.2)  # 0.1 s: a fifth of the way from the origin
    assert np.allclose(out[0, :, 0], 3.0 * np.arange(1, 41) * 0.1)  # x linear in t exactly


def test_build_vocabulary_clusters_and_is_deterministic(tmp_path: Path):
    rng = np.random.default_rng(0)
    t = np.arange(1, 41) * 0.1
    # three families of futures: straight, left and right arcs, with noise
    fams = []
    for curv in (-0.05, 0.0, 0.05):
        v = rng.uniform(8, 10, size=(30, 1))
        s = v * t
        heading = curv * s
        fams.append(np.stack([s, 0.5 * curv * s**2, heading], axis=2) + rng.normal(0, 0.05, (30, 40, 3)))
    futures = np.concatenate(fams)
    a = build_vocabulary(futures, 3, seed=1)
    b = build_vocabulary(futures, 3, seed=1)
    assert a.shape == (3, 40, 3) and np.array_equal(a, b)
    # sorted right to left by the lateral end point; one centre per family
    assert a[0, -1, 1] < -1.0 < a[1, -1, 1] < 1.0 < a[2, -1, 1]
    path = save_vocabulary(a, tmp_path / "v3.npy")
    assert np.array_equal(load_vocabulary(path).poses, a)
    with pytest.raises(VocabularyError, match="k = 200"):
        build_vocabulary(futures, 200)


def test_vocab_show_draws_a_picture(tmp_path: Path):
    result = runner.invoke(build_app(), ["centaur", "vocab", "show", "hydra_mdp_8192", "--out", str(tmp_path / "v.png")])
    assert result.exit_code == 0, result.output
    assert "8192 trajectories x 40 poses" in result.output
    assert (tmp_path / "v.png").stat().st_size > 10_000


# ------------------------------------------------------------------------------ targets
def test_encode_decode_round_trip_is_exact_for_discrete_and_tight_for_continuous():
    rng = np.random.default_rng(0)
    s = np.zeros((500, 7))
    s[:, [0, 1, 2, 3, 5]] = rng.choice([0.0, 0.5, 1.0], size=(500, 5))
    s[:, [4, 6]] = rng.uniform(0, 1, size=(500, 2))
    back = decode(**encode(s))
    assert np.array_equal(back[:, [0, 1, 2, 3, 5]], s[:, [0, 1, 2, 3, 5]])
    assert np.abs(back[:, [4, 6]] - s[:, [4, 6]]).max() <= 0.5 / 65535 + 1e-7
    bad = s.copy()
    bad[3, 0] = 0.3
    with pytest.raises(TargetsError, match="discrete"):
        encode(bad)


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("targets") / "world"
    generate_world(root, WORLD, seed=5, workers=1, split_filter=False)
    return root


@pytest.fixture(scope="module")
def small_vocab(tmp_path_factory) -> Path:
    v = load_vocabulary("hydra_mdp_8192").poses
    idx = np.random.default_rng(0).choice(len(v), 96, replace=False)
    return save_vocabulary(v[np.sort(idx)], tmp_path_factory.mktemp("vocab") / "v96.npy")


def _config(world: Path, vocab: Path, out: Path, cache: Path) -> TargetsConfig:
    return TargetsConfig(str(world), "trainval", str(vocab), str(out), str(cache))


def test_targets_equal_scoring_each_trajectory_alone_through_the_public_api(world: Path, small_vocab: Path,
                                                                             tmp_path: Path):
    report = compute_targets(_config(world, small_vocab, tmp_path / "t", tmp_path / "cache"))
    targets = Targets(tmp_path / "t")
    assert report.n_tokens == len(targets.tokens) >= 4
    loader = SceneLoader(world, "trainval")
    store = MetricCacheStore(tmp_path / "cache")
    vocab = load_vocabulary(small_vocab)
    for token in targets.tokens[:3]:
        got = targets.load(token)
        assert got.shape == (96, 7) and got.dtype == np.float32
        ctx = store.load(token, store.inputs_of(loader, token)).scoring_context()
        for k in (0, 17, 95):
            alone = score_trajectories(vocab.poses[k].astype(np.float64), ctx, interval_s=0.1).iloc[0]
            want = [alone[c] for c in ("no_at_fault_collisions", "drivable_area_compliance",
                                       "driving_direction_compliance", "time_to_collision_within_bound",
                                       "ego_progress", "comfort", "score")]
            assert np.allclose(got[k], want, atol=1e-5), (token, k, got[k], want)
    # summaries: the average over tokens and the oracle
    all_t = np.stack([targets.load(t) for t in targets.tokens])
    assert np.allclose(targets.average(), all_t.mean(axis=0), atol=1e-6)
    assert np.allclose(targets.oracle.set_index("token").loc[targets.tokens, "best_pdms"],
                       all_t[:, :, COLUMNS.index("PDMS")].max(axis=1), atol=1e-5)
    man = targets.manifest
    assert man["vocab_sha256"] == vocab.sha256 and man["synthetic"] is True and man["vocab_size"] == 96


def test_targets_resume_after_a_kill_equals_one_run(world: Path, small_vocab: Path, tmp_path: Path):
    cache = tmp_path / "cache"
    compute_targets(_config(world, small_vocab, tmp_path / "one", cache))
    one = Targets(tmp_path / "one")

    class Kill(BaseException):
        pass

    def kill_after_two(done: int, total: int, token: str) -> None:
        if done == 2:
            raise Kill

    with pytest.raises(Kill):
        compute_targets(_config(world, small_vocab, tmp_path / "two", cache), progress=kill_after_two)
    assert not (tmp_path / "two" / "manifest.json").exists()
    report = compute_targets(_config(world, small_vocab, tmp_path / "two", cache))
    assert report.n_resumed == 2
    two = Targets(tmp_path / "two")
    assert two.tokens == one.tokens
    for token in one.tokens:
        assert np.array_equal(one.load(token), two.load(token))
    # a part lost after the run is scored again on the next run
    lost = next((tmp_path / "two" / "parts").glob("*/*.npz"))
    lost.unlink()
    report = compute_targets(_config(world, small_vocab, tmp_path / "two", cache))
    assert report.n_resumed == len(one.tokens) - 1
    assert np.array_equal(Targets(tmp_path / "two").load(lost.stem), one.load(lost.stem))


def test_targets_of_another_vocabulary_in_the_same_folder_are_refused(world: Path, small_vocab: Path,
                                                                      tmp_path: Path):
    cache = tmp_path / "cache"
    compute_targets(_config(world, small_vocab, tmp_path / "t", cache))
    other = save_vocabulary(load_vocabulary(small_vocab).poses[:10], tmp_path / "v10.npy")
    with pytest.raises(ValueError, match="another configuration"):
        compute_targets(_config(world, other, tmp_path / "t", cache))
    compute_targets(_config(world, other, tmp_path / "t", cache), overwrite=True)
    assert Targets(tmp_path / "t").manifest["vocab_size"] == 10


def test_targets_cli_runs_and_reports(world: Path, small_vocab: Path, tmp_path: Path):
    result = runner.invoke(build_app(), ["centaur", "targets", "--data-root", str(world), "--vocab", str(small_vocab),
                                         "--out", str(tmp_path / "t"), "--cache", str(tmp_path / "cache")])
    assert result.exit_code == 0, result.output
    assert "targets of" in result.output and "tokens" in result.output
    result = runner.invoke(build_app(), ["centaur", "targets", "--data-root", str(world), "--vocab", "nope_vocab",
                                         "--out", str(tmp_path / "t2")])
    assert result.exit_code == 1 and "not a shipped name" in result.output


def test_a_targets_part_that_holds_a_pickle_is_refused(world: Path, small_vocab: Path, tmp_path: Path):
    compute_targets(_config(world, small_vocab, tmp_path / "t", tmp_path / "cache"))
    targets = Targets(tmp_path / "t")
    token = targets.tokens[0]
    part = next((tmp_path / "t" / "parts").glob(f"*/{token}.npz"))
    with part.open("wb") as fh:
        np.savez(fh, discrete=np.array([pickle.dumps(object)], dtype=object), continuous=np.zeros((2, 2)))
    with pytest.raises(TargetsError, match=token):
        targets.load(token)
