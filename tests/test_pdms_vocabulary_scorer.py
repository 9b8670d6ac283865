"""VocabularyScorer: one fixed set of trajectories scored scene after scene, its fixed work done once at the
origin, against ``score_trajectories`` (the path ``navsafe eval`` takes) on the same scenes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from navsafe.pdms import score_trajectories
from navsafe.pdms.api import with_reference
from navsafe.pdms.config import PDMSConfig
from navsafe.pdms.interpolation import interpolate_poses
from navsafe.pdms.simulation import simulate_with_trig
from navsafe.pdms.states import RESULT_COLUMNS, State
from navsafe.pdms.vocabulary_scorer import VocabularyScorer
from navsafe.vocab import load_vocabulary
from tests.pdms_scenes import random_scene

DISCRETE = ("no_at_fault_collisions", "drivable_area_compliance", "time_to_collision_within_bound", "comfort",
            "driving_direction_compliance")


@pytest.fixture(scope="module")
def vocab64() -> np.ndarray:
    """64 trajectories of the real vocabulary (40 poses at 0.1 s), spread over it."""
    poses = load_vocabulary("hydra_mdp_8192").poses
    return np.asarray(poses[np.linspace(0, len(poses) - 1, 64).astype(int)], dtype=np.float64)


def _far_scene(seed: int, timestamp_us: int = 0):
    """A random scene moved to coordinates like the nuPlan maps' (~3.7e5 m), at ``timestamp_us``."""
    rng = np.random.default_rng(1000 + seed)
    ctx, _ = random_scene(seed, shift_xy=rng.uniform(3.0e5, 4.5e5, size=2))
    return dataclasses.replace(ctx, timestamp_us=timestamp_us)


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4, 5])
def test_scores_equal_score_trajectories_to_rounding(seed: int, vocab64: np.ndarray):
    ctx = _far_scene(seed, timestamp_us=1_600_000_000_123_457 + 500_000 * seed)
    got = VocabularyScorer(vocab64, interval_s=0.1).score(ctx)
    want = score_trajectories(vocab64, ctx, interval_s=0.1)
    assert list(got.columns) == list(RESULT_COLUMNS) and len(got) == len(vocab64)
    for col in DISCRETE:
        np.testing.assert_array_equal(got[col], want[col], err_msg=col)
    np.testing.assert_allclose(got["ego_progress"], want["ego_progress"], atol=1e-4)
    np.testing.assert_allclose(got["score"], want["score"], atol=1e-4)
    np.testing.assert_allclose(got["progress_raw_m"], want["progress_raw_m"], atol=1e-2)


def test_rollouts_are_the_global_rollouts(vocab64: np.ndarray):
    """Every simulated row against simulating the interpolated poses in the global frame, as
    ``score_trajectories`` does: the trajectories braking to a standstill (rolled out in the global
    frame) bit for bit, the others (rolled out from the origin and moved) to 1e-7 m, headings and the
    other channels to 1e-9."""
    ctx = _far_scene(7, timestamp_us=1_700_000_000_000_001)
    cfg, init = ctx.config, ctx.initial_state
    refs = interpolate_poses(vocab64, init, 0.1, ctx.timestamp_us, cfg)
    want, want_cos, want_sin = simulate_with_trig(with_reference(refs, ctx), init, cfg)
    scorer = VocabularyScorer(vocab64, interval_s=0.1, batch_size=40)
    got = np.full_like(want, np.nan)
    cos, sin = np.full_like(want_cos, np.nan), np.full_like(want_sin, np.nan)
    alone = simulate_with_trig(ctx.reference_states[None, :, :3], init, cfg)[0][0]  # as eval simulates it
    for rows, states, c, s in scorer.rollouts(ctx):
        assert states.shape == (len(rows) + 1, cfg.num_poses + 1, len(State))
        np.testing.assert_array_equal(states[0], alone)
        np.testing.assert_allclose(states[0], want[0], rtol=0, atol=1e-9)
        got[rows + 1], cos[rows + 1], sin[rows + 1] = states[1:], c[1:], s[1:]
    got[0], cos[0], sin[0] = want[0], want_cos[0], want_sin[0]
    exact = scorer._plan(ctx.timestamp_us).exact_rows + 1
    assert 1 <= len(exact) < len(vocab64) - 10  # both kinds occur in this vocabulary
    np.testing.assert_array_equal(got[exact], want[exact])
    np.testing.assert_array_equal(cos[exact], want_cos[exact])
    moved = np.setdiff1d(np.arange(1, len(vocab64) + 1), exact)
    position_error_m = np.hypot(*(got[moved, :, :2] - want[moved, :, :2]).transpose(2, 0, 1))
    assert position_error_m.max() < 1e-7, position_error_m.max()
    d_heading = np.angle(np.exp(1j * (got[moved][..., State.HEADING] - want[moved][..., State.HEADING])))
    assert np.abs(d_heading).max() < 1e-9
    np.testing.assert_allclose(got[moved][..., 3:], want[moved][..., 3:], rtol=0, atol=1e-9)
    np.testing.assert_allclose(cos, want_cos, rtol=0, atol=1e-9)
    np.testing.assert_allclose(sin, want_sin, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(got[:, 0], np.broadcast_to(init, got[:, 0].shape))  # t = 0 is the logged state


def test_only_trajectories_braking_to_a_standstill_are_kept_in_the_global_frame(vocab64: np.ndarray):
    from navsafe.pdms.tracker import fit_profiles
    from navsafe.pdms.vocabulary_scorer import EXACT_BELOW_MPS

    scorer = VocabularyScorer(vocab64, interval_s=0.1, batch_size=25)
    plan = scorer._plan(0)
    refs = interpolate_poses(vocab64, np.zeros(len(State)), 0.1, 0, scorer.config)
    v_min = fit_profiles(refs)[0].min(axis=1)
    np.testing.assert_array_equal(plan.exact_rows, np.flatnonzero(v_min < EXACT_BELOW_MPS))
    origin_rows = np.concatenate(plan.origin_rows)
    assert all(len(r) <= 25 for r in plan.origin_rows)
    np.testing.assert_array_equal(np.sort(np.concatenate([origin_rows, plan.exact_rows])), np.arange(len(vocab64)))


def test_the_fixed_work_is_kept_per_truncation_pattern(vocab64: np.ndarray):
    scorer = VocabularyScorer(vocab64, interval_s=0.1, max_plans=2)
    base = 1_600_000_000_000_000
    # timestamps whose fraction of a microsecond truncates the knot times differently
    keys: dict[bytes, int] = {}
    for ts in range(base, base + 40):
        keys.setdefault(scorer.pattern_key(ts), ts)
    assert len(keys) >= 3, "expected several truncation patterns among 40 consecutive timestamps"
    first, second, third = list(keys.values())[:3]
    ctx = _far_scene(1)
    a = scorer.score(dataclasses.replace(ctx, timestamp_us=first))
    scorer.score(dataclasses.replace(_far_scene(2), timestamp_us=first))  # another scene, same pattern
    assert scorer.plans_built == 1
    scorer.score(dataclasses.replace(ctx, timestamp_us=second))
    scorer.score(dataclasses.replace(ctx, timestamp_us=third))
    assert scorer.plans_built == 3 and len(scorer._plans) == 2  # least recently used dropped
    again = scorer.score(dataclasses.replace(ctx, timestamp_us=first))
    assert scorer.plans_built == 4
    np.testing.assert_array_equal(again.to_numpy(), a.to_numpy())  # rebuilt, the same numbers


def test_results_do_not_depend_on_the_batch_size(vocab64: np.ndarray):
    ctx = _far_scene(3, timestamp_us=1_650_000_000_000_000)
    whole = VocabularyScorer(vocab64, interval_s=0.1).score(ctx).to_numpy()
    ctx = _far_scene(3, timestamp_us=1_650_000_000_000_000)  # a fresh map context (no grid from the run above)
    pieces = VocabularyScorer(vocab64, interval_s=0.1, batch_size=9).score(ctx).to_numpy()
    np.testing.assert_array_equal(pieces, whole)


def test_bad_input_is_refused_with_the_field_named(vocab64: np.ndarray):
    with pytest.raises(ValueError, match="interval_s=0.1"):
        VocabularyScorer(vocab64, interval_s=0.5)  # 40 poses at 0.5 s would span 20 s
    bad = vocab64.copy()
    bad[3, 5, 0] = np.nan
    with pytest.raises(ValueError, match="trajectories: contain non-finite"):
        VocabularyScorer(bad, interval_s=0.1)
    with pytest.raises(ValueError, match="batch_size"):
        VocabularyScorer(vocab64, interval_s=0.1, batch_size=0)
    with pytest.raises(ValueError, match="max_plans"):
        VocabularyScorer(vocab64, interval_s=0.1, max_plans=0)
    other = PDMSConfig(progress_weight=4.0)
    with pytest.raises(ValueError, match="PDMSConfig differs"):
        VocabularyScorer(vocab64, interval_s=0.1, config=other).score(_far_scene(0))


def test_no_trajectories_give_an_empty_table():
    table = VocabularyScorer(np.zeros((0, 8, 3)), interval_s=0.5).score(_far_scene(0))
    assert table.shape == (0, len(RESULT_COLUMNS)) and list(table.columns) == list(RESULT_COLUMNS)
