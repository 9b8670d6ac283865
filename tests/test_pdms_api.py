"""The public scoring function and the scene dataclasses."""

from __future__ import annotations

import numpy as np
import pytest

from navsafe.pdms import PDMSConfig, ScoringContext, config_hash, score_trajectories
from navsafe.pdms.config import DEFAULT_CONFIG
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.observation import Observation
from navsafe.pdms.states import RESULT_COLUMNS
from tests.pdms_scenes import random_scene


def test_columns_rows_and_single_trajectory():
    ctx, proposals = random_scene(1)
    df = score_trajectories(proposals, ctx)
    assert list(df.columns) == list(RESULT_COLUMNS)
    assert len(df) == len(proposals)
    single = score_trajectories(proposals[3], ctx)
    assert len(single) == 1
    assert single.iloc[0].to_dict() == pytest.approx(df.iloc[3].to_dict(), abs=1e-9)


def test_each_proposal_is_scored_as_its_own_pair_with_the_reference():
    ctx, proposals = random_scene(7, n_proposals=9)
    together = score_trajectories(proposals, ctx)
    alone = [score_trajectories(p, ctx).iloc[0] for p in proposals]
    for i, row in enumerate(alone):
        assert row.to_dict() == pytest.approx(together.iloc[i].to_dict(), abs=1e-9), i


def test_batch_size_does_not_change_results():
    ctx, proposals = random_scene(2, n_proposals=7)
    a = score_trajectories(proposals, ctx)
    b = score_trajectories(proposals, ctx, batch_size=3)
    np.testing.assert_allclose(a.to_numpy(), b.to_numpy(), atol=1e-9)


def test_input_validation_names_the_field():
    ctx, _ = random_scene(0)
    with pytest.raises(ValueError, match="trajectories"):
        score_trajectories(np.zeros((4, 8, 2)), ctx)
    with pytest.raises(ValueError, match="trajectories"):
        score_trajectories(np.full((1, 8, 3), np.nan), ctx)
    with pytest.raises(ValueError, match="initial_state"):
        ScoringContext(np.zeros(5), ctx.reference_states, ctx.observation, ctx.map_context)
    with pytest.raises(ValueError, match="reference_states"):
        ScoringContext(ctx.initial_state, ctx.reference_states[:10], ctx.observation, ctx.map_context)
    with pytest.raises(ValueError, match="track_types"):
        Observation(("a",), ("spaceship",), np.ones((51, 1), bool), np.zeros((51, 1, 4, 2)), [0.0], [[0.0, 0.0]])
    with pytest.raises(ValueError, match="centerline"):
        MapContext((), (), np.empty(0, dtype=object), frozenset(), np.zeros((1, 3)))


def test_config_hash_is_stable_and_sensitive():
    assert config_hash() == DEFAULT_CONFIG.config_hash() == PDMSConfig().config_hash()
    assert PDMSConfig(progress_distance_threshold_m=0.1).config_hash() != config_hash()
    with pytest.raises(ValueError, match="num_poses"):
        PDMSConfig(num_poses=1)


def test_large_batches_match_small_ones():
    # >= 64 proposals switch the curvature fit to the structured solver and point-in-polygon to grids
    ctx, proposals = random_scene(11, n_proposals=8)
    many = np.concatenate([proposals] * 40)  # 320 proposals
    big = score_trajectories(many, ctx)
    small = score_trajectories(proposals, ctx)
    np.testing.assert_allclose(big.to_numpy()[:8], small.to_numpy(), atol=1e-9)
    np.testing.assert_allclose(big.to_numpy()[-8:], small.to_numpy(), atol=1e-9)
