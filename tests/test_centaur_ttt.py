"""Test-time training and the fallback layer (issue 10, part 2) on a small random model."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from centaur.hydra import HydraConfig, HydraModel, aggregate
from centaur.ttt import TTTConfig, TTTPlanner, combine_svd
from navsafe.vocab import load_vocabulary

CFG = HydraConfig(d_model=32, num_layers=1, num_heads=2)
K = 256


@pytest.fixture(scope="module")
def parts():
    torch.manual_seed(0)
    model = HydraModel(CFG).eval()
    v = load_vocabulary("hydra_mdp_8192").poses
    idx = np.sort(np.random.default_rng(0).choice(len(v), K, replace=False))
    vocab = torch.from_numpy(np.array(v[idx], dtype=np.float32))
    cand = np.sort(np.random.default_rng(1).choice(K, 40, replace=False))
    g = torch.Generator().manual_seed(3)

    def frames(seed: int) -> dict[str, torch.Tensor]:
        g.manual_seed(seed)
        return {"image": torch.randint(0, 255, (4, 3, 64, 128), generator=g, dtype=torch.uint8),
                "bev": torch.randint(0, 5, (4, 2, 64, 64), generator=g, dtype=torch.uint8),
                "ego": torch.randn(4, 8, generator=g)}

    return model, vocab, cand, frames


def planner(parts, **kw) -> TTTPlanner:
    model, vocab, cand, _ = parts
    return TTTPlanner(copy.deepcopy(model), vocab, cand, CFG.weights, TTTConfig(**kw))


def _state(module: torch.nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def test_the_step_moves_the_decoder_only(parts):
    p = planner(parts, lr=1e-2)
    perception, decoder = _state(p.model.perception), _state(p.model.decoder)
    result = p.plan(parts[3](0), keep_step=True)
    assert result.stepped
    assert all(torch.equal(perception[k], v) for k, v in p.model.perception.state_dict().items())
    assert any(not torch.equal(decoder[k], v) for k, v in p.model.decoder.state_dict().items())
    # and without keep_step theta is restored exactly
    p2 = planner(parts, lr=1e-2)
    before = _state(p2.model)
    p2.plan(parts[3](0))
    assert all(torch.equal(before[k], v) for k, v in p2.model.state_dict().items())


def test_eta_zero_is_exactly_the_base_planner(parts):
    model, vocab, _, frames = parts
    p = planner(parts, lr=0.0)
    for seed in range(4):
        f = frames(seed)
        with torch.no_grad():
            cur = {k: v[3:4] for k, v in f.items()}
            want = int(aggregate(model(cur["image"], cur["bev"], cur["ego"], vocab), CFG.weights).argmax())
        r = p.plan(f)
        assert r.choice == r.base_choice == want and not r.stepped


def test_results_do_not_depend_on_token_order(parts):
    tokens = [parts[3](s) for s in range(4)]
    a = planner(parts, lr=5e-2)
    forward = [a.plan(t) for t in tokens]
    b = planner(parts, lr=5e-2)
    backward = [b.plan(t) for t in reversed(tokens)][::-1]
    assert [r.choice for r in forward] == [r.choice for r in backward]
    assert [r.uncertainty_after for r in forward] == [r.uncertainty_after for r in backward]
    assert any(r.uncertainty_after != r.uncertainty for r in forward)  # the step did something


def test_strict_never_uses_the_current_frame_for_the_step(parts):
    f = parts[3](5)
    g = {k: v.clone() for k, v in f.items()}
    g["image"][3] = 255 - g["image"][3]
    g["bev"][3] = 0
    g["ego"][3] = -g["ego"][3]
    steps = []
    for frames in (f, g):
        p = planner(parts, lr=1e-2, strict=True)
        p.plan(frames, keep_step=True)
        steps.append(_state(p.model.decoder))
    assert all(torch.equal(steps[0][k], steps[1][k]) for k in steps[0])
    # without strict the current frame feeds the step
    loose = []
    for frames in (f, g):
        p = planner(parts, lr=1e-2)
        p.plan(frames, keep_step=True)
        loose.append(_state(p.model.decoder))
    assert any(not torch.equal(loose[0][k], loose[1][k]) for k in loose[0])


def test_asynchronous_gives_the_synchronous_result(parts):
    for seed in range(3):
        f = parts[3](seed)
        sync = planner(parts, lr=5e-2, strict=True).plan(f)
        asyn = planner(parts, lr=5e-2, strict=True, asynchronous=True).plan(f)
        assert (sync.choice, sync.uncertainty, sync.uncertainty_after) == (asyn.choice, asyn.uncertainty,
                                                                           asyn.uncertainty_after)
        # the timings add up: the synchronous plan waits for all of the history work, and the
        # record-only work (choice under theta, uncertainty under theta_i) is timed apart
        assert sync.extras["ttt_wait_ms"] >= sync.extras["ttt_history_ms"] > 0
        assert asyn.extras["ttt_history_ms"] > 0 and sync.extras["ttt_diagnostic_ms"] > 0
    with pytest.raises(ValueError, match="needs strict"):
        TTTConfig(asynchronous=True)


def test_keep_step_records_the_choice_under_theta(parts):
    """The base choice is taken under theta also when theta_i stays in the model."""
    f = parts[3](0)
    kept = planner(parts, lr=5e-1).plan(f, keep_step=True)
    restored = planner(parts, lr=5e-1).plan(f)
    assert kept.choice != kept.base_choice  # the step changes the choice here, so the check can fail
    assert (kept.choice, kept.base_choice) == (restored.choice, restored.base_choice)


def test_selective_skips_confident_frames(parts):
    f = parts[3](1)
    r = planner(parts, lr=1e-2, selective_threshold=10.0).plan(f)  # above any 5-way entropy
    assert not r.stepped and r.choice == r.base_choice
    r = planner(parts, lr=1e-2, selective_threshold=-1.0).plan(f)
    assert r.stepped


def test_svd_of_identical_gradients_is_their_mean():
    g = [torch.tensor([1.0, -2.0]), torch.tensor([[0.5]])]
    out = combine_svd([g, [x.clone() for x in g], [x.clone() for x in g]])
    assert torch.allclose(out[0], g[0], atol=1e-6) and torch.allclose(out[1], g[1], atol=1e-6)
    # opposite halves cancel in the mean and so in the SVD combination
    out = combine_svd([[torch.tensor([1.0, 0.0])], [torch.tensor([-1.0, 0.0])]])
    assert torch.allclose(out[0], torch.zeros(2), atol=1e-6)


@pytest.mark.parametrize("measure", ["semantic", "full", "kl"])
def test_every_measure_trains(parts, measure):
    r = planner(parts, lr=5e-2, measure=measure).plan(parts[3](2))
    assert r.stepped and np.isfinite(r.uncertainty) and np.isfinite(r.uncertainty_after)


@pytest.mark.parametrize("measure", ["cluster", "kl"])
def test_record_base_off_plans_the_same_and_the_shared_forward_gives_the_same_uncertainty(parts, measure):
    """Without the record of the choice under theta the plan is the same; the uncertainty under
    theta_i (taken from the plan's own forward pass) equals a separate candidates-only pass."""
    for seed in range(3):
        f = parts[3](seed)
        on = planner(parts, lr=5e-1, measure=measure).plan(f)
        p = planner(parts, lr=5e-1, measure=measure, record_base=False)
        off = p.plan(f, keep_step=True)
        assert (on.choice, on.uncertainty, on.uncertainty_after) == (off.choice, off.uncertainty, off.uncertainty_after)
        if measure == "kl":  # its uncertainty's forward covers the vocabulary: the base choice comes free
            assert off.base_choice == on.base_choice and off.extras["ttt_changed_choice"] == float(on.choice != on.base_choice)
        else:
            assert off.base_choice is None and np.isnan(off.extras["ttt_changed_choice"])
        with torch.no_grad():  # theta_i is kept in p's model: its uncertainty by a pass of its own
            scene = p.unc.scene({k: v[3:4] for k, v in f.items()})
            again = float(p.unc(scene, f["ego"][3:4])[0])
        assert again == pytest.approx(off.uncertainty_after, rel=1e-6, abs=1e-9)
    assert on.uncertainty_after != on.uncertainty  # the step did something, so the checks can fail


def test_clusters_reach_the_uncertainty_and_a_bad_name_is_refused(parts):
    directional = planner(parts)
    literal = planner(parts, clusters="literal")
    assert directional.unc.clusters == "directional" and literal.unc.clusters == "literal"
    from centaur.uncertainty import select_anchors

    assert directional.unc.anchors.equal(select_anchors(directional.unc.candidates, "directional"))
    assert literal.unc.anchors.equal(select_anchors(literal.unc.candidates, "literal"))
    with pytest.raises(ValueError, match="clusters"):
        TTTConfig(clusters="speed")


def _decoder_delta(p: TTTPlanner, frames) -> list[torch.Tensor]:
    before = _state(p.model.decoder)
    p.plan(frames, keep_step=True)
    return [p.model.decoder.state_dict()[k] - v for k, v in before.items() if v.is_floating_point()]


def test_adam_step_moves_every_parameter_with_a_gradient_by_eta(parts):
    eta = 1e-3
    sgd = [d for d in _decoder_delta(planner(parts, lr=eta), parts[3](0))]
    adam = [d for d in _decoder_delta(planner(parts, lr=eta, step="adam"), parts[3](0))]
    moved = torch.cat([d.reshape(-1) for d in adam])
    moved = moved[moved != 0]
    assert len(moved) > 100
    # Adam's first step: |delta| = eta g / (|g| + eps), i.e. eta where the gradient is not tiny
    assert torch.allclose(moved.abs().median(), torch.tensor(eta), rtol=1e-3)
    # and its sign is SGD's (both descend the same gradient)
    s, a = torch.cat([d.reshape(-1) for d in sgd]), torch.cat([d.reshape(-1) for d in adam])
    both = (s.abs() > 1e-12) & (a.abs() > 1e-6)
    assert both.sum() > 100 and bool((torch.sign(s[both]) == torch.sign(a[both])).all())
    with pytest.raises(ValueError, match="step"):
        TTTConfig(step="rmsprop")


def test_temperature_scales_the_candidate_probabilities(parts):
    from centaur.uncertainty import full_entropy

    p1, p4 = planner(parts), planner(parts, temperature=4.0)
    agg = torch.randn(3, 40, dtype=torch.float64) * 3
    assert torch.allclose(p4.unc.candidate_probabilities(agg), p1.unc.candidate_probabilities(agg / 4.0))
    # a hotter softmax is flatter: its full entropy is larger on every row
    assert bool((full_entropy(p4.unc.candidate_probabilities(agg)) > full_entropy(p1.unc.candidate_probabilities(agg))).all())
    for bad in (0.0, -1.0, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="temperature"):
            TTTConfig(temperature=bad)


def test_cluster_vote_lies_in_the_cluster_of_most_mass(parts):
    p = planner(parts)
    unc = p.unc
    _, vocab, _, frames = parts
    f = frames(1)
    with torch.no_grad():
        cur = {k: v[3:4] for k, v in f.items()}
        logits = p.model(cur["image"], cur["bev"], cur["ego"], vocab)
    vote = int(unc.cluster_vote(logits)[0])
    agg = aggregate(logits, CFG.weights)[0]
    probs = unc.candidate_probabilities(agg[unc.cand_idx][None])[0]
    mass = torch.zeros(5, dtype=torch.float64).scatter_add(0, unc.cand_clusters, probs)
    top = int(mass.argmax())
    members = torch.nonzero(unc.vocab_clusters() == top).reshape(-1)
    assert unc.vocab_clusters()[vote] == top
    assert vote == int(members[agg[members].argmax()])
    # the candidates' own clusters agree with the vocabulary's for the same trajectories
    assert torch.equal(unc.vocab_clusters()[unc.cand_idx], unc.cand_clusters)


def test_agent_options_of_the_validation_choices_are_checked_in_one_line():
    from centaur.agents import CentaurAgent, HydraAgent
    from navsafe.agents.base import AgentError

    for kw, msg in (({"pick": "best"}, "pick='best'"), ({"temperature": "0"}, "temperature='0'"),
                    ({"temperature": "hot"}, "temperature='hot' is not a number")):
        with pytest.raises(AgentError, match=msg):
            HydraAgent(checkpoint="x", **kw)
    with pytest.raises(AgentError, match="step"):
        CentaurAgent(checkpoint="x", step="rmsprop")
