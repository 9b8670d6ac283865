"""Uncertainty measures (issue 10, part 1): hand values, invariances, anchors, gradients."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from centaur.uncertainty import (
    HALF_LN5,
    candidate_scores,
    cluster_entropy,
    full_entropy,
    kl_divergence,
    nearest_anchor,
    sample_candidates,
    select_anchors,
    semantic_entropy,
)


def fan(lateral_end_m: list[float], t: int = 8, length_m: float = 20.0) -> torch.Tensor:
    """Straight-ish trajectories from the origin to (length, y_end), ``(M, T, 3)``."""
    s = torch.linspace(1.0 / t, 1.0, t, dtype=torch.float64)
    out = []
    for y in lateral_end_m:
        xy = torch.stack([length_m * s, y * s**2], dim=-1)
        heading = torch.atan2(torch.gradient(xy[:, 1])[0], torch.gradient(xy[:, 0])[0])
        out.append(torch.cat([xy, heading[:, None]], dim=-1))
    return torch.stack(out)


# offsets:            0     1     2    3     4     5     6      7     8
FAN = fan([0.3, 12.0, 5.8, 3.0, -0.2, -4.0, -9.0, -2.1, 6.5])


def test_anchors_are_picked_by_the_drivelm_rule():
    a = select_anchors(FAN).tolist()
    # sharp left 12.0 (#1); slight left closest to 6.0 -> 5.8 (#2); forward |y| smallest -> -0.2 (#4);
    # slight right closest to -4.5 -> -4.0 (#5); sharp right -9.0 (#6)
    assert a == [1, 2, 4, 5, 6]
    perm = torch.tensor([3, 0, 8, 6, 1, 7, 4, 2, 5])
    assert FAN[perm][select_anchors(FAN[perm])].equal(FAN[torch.tensor(a)])  # the same trajectories


def test_uniform_cluster_shares_give_ln5_and_one_cluster_gives_zero():
    anchors = select_anchors(FAN)
    clusters = nearest_anchor(FAN, anchors)
    assert clusters[anchors].tolist() == [0, 1, 2, 3, 4]  # each anchor is in its own cluster
    # one unit of score per cluster, spread over its members
    counts = torch.bincount(clusters, minlength=5).to(torch.float64)
    uniform = (1.0 / counts[clusters])[None]
    assert torch.allclose(cluster_entropy(uniform, FAN, anchors), torch.tensor([math.log(5)], dtype=torch.float64))
    onehot = torch.zeros(1, len(FAN), dtype=torch.float64)
    onehot[0, 3] = 1.0
    assert cluster_entropy(onehot, FAN, anchors).item() == pytest.approx(0.0, abs=1e-9)
    assert full_entropy(onehot).item() == pytest.approx(0.0, abs=1e-9)
    assert full_entropy(torch.ones(2, 100)).tolist() == pytest.approx([math.log(100)] * 2)
    assert HALF_LN5 == pytest.approx(0.8047, abs=1e-4)


def test_entropies_do_not_depend_on_the_order_of_the_candidates():
    rng = torch.Generator().manual_seed(0)
    scores = torch.rand(3, len(FAN), generator=rng, dtype=torch.float64)
    perm = torch.randperm(len(FAN), generator=rng)
    anchors = select_anchors(FAN)
    h = cluster_entropy(scores, FAN, anchors)
    h_perm = cluster_entropy(scores[:, perm], FAN[perm], select_anchors(FAN[perm]))
    assert torch.allclose(h, h_perm)
    assert torch.allclose(full_entropy(scores), full_entropy(scores[:, perm]))
    feats = torch.rand(3, len(FAN), 5, generator=rng, dtype=torch.float64)
    assert torch.allclose(semantic_entropy(scores, feats, FAN, anchors),
                          semantic_entropy(scores[:, perm], feats[:, perm], FAN[perm], select_anchors(FAN[perm])))
    sub = torch.rand(2, 50, 5, generator=rng, dtype=torch.float64)
    assert torch.allclose(kl_divergence(sub), kl_divergence(sub[:, torch.randperm(50, generator=rng)]))


def test_semantic_entropy_clusters_in_score_space_with_a_trajectory_default():
    anchors = select_anchors(FAN)
    scores = torch.ones(1, len(FAN), dtype=torch.float64)
    # every candidate's score features equal those of the forward anchor -> one cluster -> 0
    feats = torch.full((1, len(FAN), 5), 0.5, dtype=torch.float64)
    assert semantic_entropy(scores, feats, FAN, anchors).item() == pytest.approx(0.0, abs=1e-9)
    # features far from every anchor's (beyond tau): the default clusters, as cluster entropy
    far = torch.rand(1, len(FAN), 5, generator=torch.Generator().manual_seed(1), dtype=torch.float64) * 10
    assert semantic_entropy(scores, far, FAN, anchors, tau=1e-9).item() == pytest.approx(
        cluster_entropy(scores, FAN, anchors).item())


def test_kl_divergence_is_zero_for_agreeing_subscores_and_positive_otherwise():
    base = torch.rand(1, 30, 1, generator=torch.Generator().manual_seed(2), dtype=torch.float64) + 0.1
    same = base.expand(1, 30, 5) * torch.tensor([1.0, 2.0, 0.5, 3.0, 1.0], dtype=torch.float64)  # scale only
    assert kl_divergence(same).item() == pytest.approx(0.0, abs=1e-9)
    differ = same.clone()
    differ[0, :5, 2] = 1e-3
    assert kl_divergence(differ).item() > 0.1


def test_gradients_are_finite_and_non_zero():
    anchors = select_anchors(FAN)
    logits = torch.randn(2, len(FAN), 6, dtype=torch.float64, requires_grad=True)
    scores = candidate_scores(logits, torch.arange(len(FAN)))
    assert scores.shape == (2, len(FAN)) and torch.allclose(scores.sum(1), torch.ones(2, dtype=torch.float64))
    for h in (cluster_entropy(scores, FAN, anchors), full_entropy(scores),
              semantic_entropy(scores, torch.sigmoid(logits[..., 1:]), FAN, anchors),
              kl_divergence(torch.sigmoid(logits[..., 1:]))):
        (g,) = torch.autograd.grad(h.sum(), logits, retain_graph=True)
        assert torch.isfinite(g).all() and g.abs().sum() > 0
    onehot = torch.zeros(1, len(FAN), dtype=torch.float64)
    onehot[0, 0] = 1.0
    onehot.requires_grad_(True)
    (g,) = torch.autograd.grad(cluster_entropy(onehot, FAN, anchors).sum(), onehot)
    assert torch.isfinite(g).all()


def test_scores_must_be_non_negative_and_shaped():
    anchors = select_anchors(FAN)
    with pytest.raises(ValueError, match="non-negative"):
        cluster_entropy(-torch.ones(1, len(FAN)), FAN, anchors)
    with pytest.raises(ValueError, match=r"expected \(B, M=9\)"):
        cluster_entropy(torch.ones(len(FAN)), FAN, anchors)


def test_candidates_are_weighted_by_average_pdms_and_seeded():
    w = np.zeros(1000)
    w[:200] = 1.0
    w[200:220] = 50.0
    idx = sample_candidates(w, m=100, seed=0)
    assert len(set(idx.tolist())) == 100 and idx.max() < 220  # zero-weight trajectories never drawn
    assert (idx >= 200).sum() >= 15  # the heavy ones nearly all drawn
    assert np.array_equal(idx, sample_candidates(w, m=100, seed=0))
    assert not np.array_equal(idx, sample_candidates(w, m=100, seed=1))
    with pytest.raises(ValueError, match="positive average PDMS"):
        sample_candidates(w[:250] * (np.arange(250) < 50), m=100)


def test_failure_table_counts_tpr_accuracy_and_auroc_by_hand(tmp_path):
    import pandas as pd

    from centaur.failures import draw_failures, failure_table
    from navsafe.evaluate.stats import auroc, roc

    # 6 tokens, 2 failures (PDMS 0); cluster entropy flags tokens 0, 1, 2 (> 0.8): both failures + 1 success
    df = pd.DataFrame({"token": list("abcdef"), "valid": True, "pdms": [0.0, 0.0, 0.9, 0.8, 1.0, 0.7],
                       "agent_uncertainty_cluster": [1.2, 0.9, 1.0, 0.1, 0.2, 0.3],
                       "agent_uncertainty_kl": [5.0, 1.0, 4.0, 3.0, 2.0, 0.5]})
    t = failure_table(df).set_index("method")
    assert t.loc["Select None", "accuracy"] == pytest.approx(100 * 4 / 6)
    assert t.loc["Select All", "accuracy"] == pytest.approx(100 * 2 / 6)
    c = t.loc["Cluster Entropy"]
    assert c["TPR"] == 100.0 and c["accuracy"] == pytest.approx(100 * 5 / 6) and c["flagged"] == 50.0
    # AUROC: failure scores 1.2, 0.9 vs successes 1.0, 0.1, 0.2, 0.3 -> 7 of 8 pairs ordered
    assert c["AUROC"] == pytest.approx(100 * 7 / 8)
    k = t.loc["KL Divergence"]
    assert k["flagged"] == pytest.approx(50.0)  # matched to cluster entropy's flag rate
    assert auroc(np.array([1.0, 1.0]), np.array([True, False])) == 0.5  # a tie counts half
    fpr, tpr, _ = roc(np.array([3.0, 2.0, 1.0]), np.array([True, False, True]))
    assert fpr.tolist() == [0.0, 0.0, 1.0, 1.0] and tpr.tolist() == [0.0, 0.5, 0.5, 1.0]
    # the other failure definitions: PDMS < 0.8 adds token f (0.7) to the failures
    t80 = failure_table(df, "below80").set_index("method")
    assert t80.attrs["n_failures"] == 3 and t80.loc["Cluster Entropy", "TPR"] == pytest.approx(100 * 2 / 3)
    # AP: flags ranked 1.2 (fail), 1.0 (ok), 0.9 (fail): precision 1 at recall 1/2, 2/3 at recall 1
    assert c["AP"] == pytest.approx(100 * (0.5 * 1.0 + 0.5 * 2 / 3))
    paths = draw_failures(df, tmp_path)
    assert all(p.stat().st_size > 5000 for p in paths)


def test_threshold_sweep_counts_flags_at_each_threshold():
    import pandas as pd

    from centaur.failures import threshold_sweep

    df = pd.DataFrame({"token": list("abcd"), "valid": True, "pdms": [0.0, 0.5, 0.0, 1.0],
                       "agent_uncertainty_cluster": [1.3, 0.6, 0.3, 0.1]})
    t = threshold_sweep(df, (0.2, 0.5, 1.2)).set_index("threshold")
    assert t.loc[0.2, "flagged"] == 75.0 and t.loc[0.2, "TPR"] == 100.0 and t.loc[0.2, "accuracy"] == 75.0
    assert t.loc[0.5, "TPR"] == 50.0 and t.loc[0.5, "accuracy"] == 50.0
    assert t.loc[1.2, "flagged"] == 25.0 and t.loc[1.2, "accuracy"] == 75.0


def _with_standstills(moving: torch.Tensor, n_still: int) -> torch.Tensor:
    """``moving`` plus ``n_still`` trajectories that stay within centimetres of the origin."""
    still = torch.zeros(n_still, moving.shape[1], 3, dtype=moving.dtype)
    still[:, :, 0] = torch.linspace(0.0, 0.03, moving.shape[1], dtype=moving.dtype)
    still[:, -1, 1] = torch.linspace(-0.01, 0.01, n_still, dtype=moving.dtype)
    return torch.cat([still, moving])


def test_directional_anchors_are_among_moving_candidates_and_literal_ones_are_not():
    cand = _with_standstills(FAN, 4)
    literal = select_anchors(cand, "literal").tolist()
    directional = select_anchors(cand, "directional").tolist()
    assert literal[2] < 4  # "forward" is a standstill: it ends nearest y = 0
    assert directional == [4 + i for i in [1, 2, 4, 5, 6]]  # the fan's own anchors
    with pytest.raises(ValueError, match="clusters"):
        select_anchors(cand, "speed")


def test_directional_clusters_do_not_depend_on_how_far_a_candidate_goes():
    anchors = select_anchors(FAN)
    ends = [6.0, -3.5, 0.5, 11.0, -8.0]
    reference = nearest_anchor(torch.cat([FAN, fan(ends)]), anchors, "directional")[len(FAN):]
    assert len(set(reference.tolist())) >= 4  # the directions span the clusters
    for length in (5.0, 60.0):  # the same directions, a quarter and three times as far
        scaled = fan([y * length / 20.0 for y in ends], length_m=length)
        assert nearest_anchor(torch.cat([FAN, scaled]), anchors, "directional")[len(FAN):].equal(reference)
    # literal clusters follow the distance: the short ones all go to the anchor nearest the origin
    short = fan([y * 5.0 / 20.0 for y in ends], length_m=5.0)
    assert not nearest_anchor(torch.cat([FAN, short]), anchors, "literal")[len(FAN):].equal(reference)
    # standstills have no direction: forward
    still = _with_standstills(FAN, 3)
    assert nearest_anchor(still, select_anchors(still), "directional")[:3].tolist() == [2, 2, 2]


def test_directional_clusters_on_the_shipped_vocabulary_are_directions_not_speed_classes():
    from centaur.uncertainty import cluster_purity, progress_m
    from tests.conftest import SHARED

    path = SHARED / "vocab" / "hydra_mdp_8192.npy"
    if not path.exists():
        pytest.skip(f"{path} absent")
    vocab = torch.from_numpy(np.load(path)).to(torch.float64)
    purity = {"literal": [], "directional": []}
    for seed in range(10):
        cand = vocab[sample_candidates(np.ones(len(vocab)), 100, seed)]
        for clusters in purity:
            anchors = select_anchors(cand, clusters)
            purity[clusters].append(cluster_purity(cand, anchors, clusters))
            if clusters == "directional":
                assert float(progress_m(cand)[anchors[2]]) > 1.0  # forward moves
    assert np.mean(purity["directional"]) > 0.8 > np.mean(purity["literal"]) + 0.1


def test_cluster_vote_by_hand():
    from centaur.uncertainty import cluster_vote

    # 6 vocabulary trajectories in clusters 0 0 1 1 2 2; 3 candidates (clusters 0, 1, 1)
    vocab_scores = torch.tensor([[9.0, 1.0, 2.0, 5.0, 0.0, 8.0]])
    vocab_clusters = torch.tensor([0, 0, 1, 1, 2, 2])
    scores = torch.tensor([[0.5, 0.3, 0.3]])  # cluster 1 holds 0.6 of the mass
    assert cluster_vote(vocab_scores, vocab_clusters, scores, torch.tensor([0, 1, 1])).tolist() == [3]
    # mass in cluster 0: its best (index 0), the top-1
    assert cluster_vote(vocab_scores, vocab_clusters, torch.tensor([[0.9, 0.05, 0.05]]),
                        torch.tensor([0, 1, 1])).tolist() == [0]
    # a top cluster with no vocabulary member keeps the top-1
    assert cluster_vote(vocab_scores, vocab_clusters, torch.tensor([[1.0]]), torch.tensor([4])).tolist() == [0]
    with pytest.raises(ValueError):
        cluster_vote(vocab_scores[:, :5], vocab_clusters, scores, torch.tensor([0, 1, 1]))


def test_a_validation_stage_keeps_the_current_setting_unless_an_interval_lies_above_zero():
    from centaur.validation import pick_stage

    cur = {"lr": 1e-4}
    # higher mean but an interval reaching 0: noise, not chosen
    assert pick_stage(cur, [(cur, 70.0, 0.0), ({"lr": 1e-3}, 75.0, -0.5)]) == cur
    # above 0: chosen; of two such, the higher mean
    assert pick_stage(cur, [({"lr": 1e-3}, 72.0, 0.2), ({"lr": 1e-2}, 74.0, 0.1), ({"lr": 1e-5}, 80.0, -1.0)]) == {"lr": 1e-2}
    # the current setting itself never "wins" against itself
    assert pick_stage(cur, [(cur, 99.0, 5.0)]) == cur
