"""Regression planners (issue 13): evidential heads, TransFuser / LTF, TransFuser-SE's TTT."""

from __future__ import annotations

import copy
import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from centaur.evidential import (
    evidential_loss,
    evidential_uncertainty,
    moments,
    nig_from_raw,
    nig_nll,
    nig_regulariser,
    sample_nig,
)
from centaur.regression_ttt import RegressionTTTConfig, RegressionTTTPlanner, RegressionUncertainty
from centaur.transfuser import TransFuserConfig, TransFuserModel
from navsafe.agents.base import AgentError
from navsafe.vocab import load_vocabulary, save_vocabulary

CFG = TransFuserConfig(d_model=32, num_layers=1, num_heads=2)


# ------------------------------------------------------------------------------ the NIG
def _hand_nll(y, g, v, a, b):
    """Amini et al. Eq. 8 written out with math only."""
    om = 2 * b * (1 + v)
    return (0.5 * math.log(math.pi / v) - a * math.log(om) + (a + 0.5) * math.log(v * (y - g) ** 2 + om)
            + math.lgamma(a) - math.lgamma(a + 0.5))


@pytest.mark.parametrize("y,g,v,a,b", [(0.3, 0.1, 2.0, 3.0, 0.5), (-1.7, 0.4, 0.05, 1.2, 2.0), (5.0, 5.0, 10.0, 8.0, 0.01)])
def test_nig_nll_matches_a_hand_computation(y, g, v, a, b):
    t = lambda x: torch.tensor([x], dtype=torch.float64)  # noqa: E731
    got = float(nig_nll(t(y), t(g), t(v), t(a), t(b))[0])
    assert got == pytest.approx(_hand_nll(y, g, v, a, b), rel=1e-12)
    # and it is the negative log density of the Student-t it is (scipy's, independent of us)
    from scipy import stats

    scale = math.sqrt(b * (1 + v) / (v * a))
    assert got == pytest.approx(-stats.t.logpdf(y, df=2 * a, loc=g, scale=scale), rel=1e-10)
    assert float(nig_regulariser(t(y), t(g), t(v), t(a))[0]) == pytest.approx(abs(y - g) * (2 * v + a))


def test_evidential_loss_is_nll_plus_weighted_regulariser_and_its_parametrisation_is_constrained():
    raw = torch.randn(5, 8, 3, 4, dtype=torch.float64) * 3
    y = torch.randn(5, 8, 3, dtype=torch.float64)
    g, v, a, b = nig_from_raw(raw)
    assert (v > 0).all() and (a > 1).all() and (b > 0).all() and torch.equal(g, raw[..., 0])
    total, parts = evidential_loss(y, raw, coeff=0.3)
    want = nig_nll(y, g, v, a, b).mean() + 0.3 * nig_regulariser(y, g, v, a).mean()
    assert float(total) == pytest.approx(float(want), rel=1e-12)
    assert parts["nll"] == pytest.approx(float(nig_nll(y, g, v, a, b).mean()))
    with pytest.raises(ValueError, match=r"\(\.\.\., 4\)"):
        nig_from_raw(torch.zeros(3, 5))


def test_sampling_has_the_nig_shapes_and_moments():
    g = torch.tensor([[0.5, -2.0, 3.0]], dtype=torch.float64)
    v = torch.tensor([[2.0, 0.5, 10.0]], dtype=torch.float64)
    a = torch.tensor([[4.0, 6.0, 3.0]], dtype=torch.float64)
    b = torch.tensor([[1.5, 0.2, 4.0]], dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    sigma2, mu = sample_nig(g, v, a, b, 200_000, gen)
    assert sigma2.shape == mu.shape == (200_000, 1, 3)
    m = moments(g, v, a, b)
    assert torch.allclose(sigma2.mean(0), m["aleatoric"], rtol=0.02)  # E[sigma^2] = beta / (alpha - 1)
    assert torch.allclose(mu.mean(0), g, atol=0.02)
    assert torch.allclose(mu.var(0), m["epistemic"], rtol=0.03)  # Var[mu] = beta / (upsilon (alpha - 1))
    # the same generator seed gives the same draws
    s2, mu2 = sample_nig(g, v, a, b, 10, torch.Generator().manual_seed(5))
    s3, mu3 = sample_nig(g, v, a, b, 10, torch.Generator().manual_seed(5))
    assert torch.equal(mu2, mu3) and torch.equal(s2, s3)


def test_evidential_uncertainty_falls_as_the_evidence_grows():
    ups = torch.tensor([[0.01], [0.1], [1.0], [3.0], [100.0]]).expand(5, 24)
    u = evidential_uncertainty(ups)
    assert (u[1:] < u[:-1]).all() and 0 < float(u.min()) and float(u.max()) < 1
    assert float(u[2]) == pytest.approx(0.5)  # epistemic = aleatoric at upsilon = 1
    # and through the model's heads: raising the raw evidence output lowers it
    raw = torch.zeros(1, 8, 3, 4)
    vals = []
    for r in (-3.0, 0.0, 3.0):
        raw[..., 1] = r
        vals.append(float(evidential_uncertainty(nig_from_raw(raw)[1].flatten(1))[0]))
    assert vals[0] > vals[1] > vals[2]


# ------------------------------------------------------------------------------ the model and its TTT
@pytest.fixture(scope="module")
def parts():
    torch.manual_seed(0)
    model = TransFuserModel(CFG).eval()
    model.set_normalisation(torch.tensor([[2.0 * (i + 1), 0.0, 0.0] for i in range(8)]),
                            torch.tensor([[1.0 + i, 0.5 + 0.2 * i, 0.05] for i in range(8)]))
    v = load_vocabulary("hydra_mdp_8192").navsim_poses()
    idx = np.sort(np.random.default_rng(1).choice(len(v), 60, replace=False))
    cand = torch.from_numpy(np.array(v[idx], dtype=np.float32))
    g = torch.Generator().manual_seed(3)

    def frames(seed: int) -> dict[str, torch.Tensor]:
        g.manual_seed(seed)
        return {"image": torch.randint(0, 255, (4, 3, 64, 128), generator=g, dtype=torch.uint8),
                "bev": torch.randint(0, 5, (4, 2, 64, 64), generator=g, dtype=torch.uint8),
                "ego": torch.randn(4, 8, generator=g)}

    return model, cand, frames


def _planner(parts, measure="semantic", **kw) -> RegressionTTTPlanner:
    model, cand, _ = parts
    m = copy.deepcopy(model)
    return RegressionTTTPlanner(m, RegressionUncertainty(m, cand, measure), RegressionTTTConfig(measure=measure, **kw))


def test_model_shapes_and_ltf_never_reads_the_lidar(parts):
    model, _, frames = parts
    f = frames(0)
    raw = model(f["image"], f["bev"], f["ego"])
    assert raw.shape == (4, 8, 3, 4)
    assert torch.allclose(model.plan(raw), model.denormalise(raw[..., 0]))
    zero_bev = torch.zeros_like(f["bev"])
    assert not torch.allclose(model(f["image"], zero_bev, f["ego"]), raw)  # TransFuser fuses the lidar
    torch.manual_seed(1)
    ltf = TransFuserModel(TransFuserConfig(d_model=32, num_layers=1, num_heads=2, latent=True)).eval()
    assert torch.equal(ltf(f["image"], f["bev"], f["ego"]), ltf(f["image"], zero_bev, f["ego"]))
    assert not torch.equal(ltf(f["image"], f["bev"], f["ego"]), ltf(255 - f["image"], f["bev"], f["ego"]))


def test_eta_zero_gives_the_base_planner(parts):
    model, _, frames = parts
    for measure in ("semantic", "evidential"):
        p = _planner(parts, measure, lr=0.0)
        for seed in range(3):
            f = frames(seed)
            with torch.no_grad():
                want = model.plan(model(f["image"][3:], f["bev"][3:], f["ego"][3:]))[0].numpy()
            r = p.plan(f)
            assert not r.stepped and np.array_equal(r.poses, r.base_poses)
            np.testing.assert_allclose(r.poses, want, rtol=0, atol=1e-6)


def test_a_small_step_lowers_the_uncertainty_of_the_frame_it_learns_from(parts):
    frames = parts[2]
    for measure in ("evidential", "semantic"):
        p = _planner(parts, measure, lr=1e-3, frames=1)  # frames=1: the step learns from the current frame alone
        lowered = 0
        for seed in range(4):
            r = p.plan(frames(seed))
            assert r.stepped and np.isfinite(r.uncertainty_after)
            lowered += r.uncertainty_after < r.uncertainty
        assert lowered >= 3, measure


def test_the_step_moves_the_plan_and_restores_the_weights(parts):
    p = _planner(parts, "semantic", lr=0.5)
    before = {k: v.detach().clone() for k, v in p.model.state_dict().items()}
    r = p.plan(parts[2](0))
    assert r.stepped and r.extras["ttt_shift_m"] > 0 and not np.array_equal(r.poses, r.base_poses)
    assert all(torch.equal(before[k], v) for k, v in p.model.state_dict().items())
    # the SVD variant (TTT*) steps too, and token order does not matter
    q = _planner(parts, "semantic", lr=0.5, svd=True)
    a = [q.plan(parts[2](s)).poses for s in (0, 1)]
    b = [q.plan(parts[2](s)).poses for s in (1, 0)][::-1]
    assert all(np.array_equal(x, y) for x, y in zip(a, b))


def test_semantic_entropy_is_low_when_the_planner_is_sure_and_bounded(parts):
    model, cand, _ = parts
    unc = RegressionUncertainty(model, cand, "semantic")
    sure = torch.zeros(1, 8, 3, 4)
    sure[..., 0] = model.normalise(cand[unc.anchors[2]])  # the plan is the forward anchor
    sure[..., 1:] = 8.0  # much evidence, small variance: the weights pile on the nearest candidates
    unsure = torch.zeros(1, 8, 3, 4)
    unsure[..., 0] = sure[..., 0]
    unsure[..., 1] = -8.0
    unsure[..., 3] = 8.0  # wide: every candidate about as likely
    h_sure, h_unsure = float(unc.of_raw(sure)[0]), float(unc.of_raw(unsure)[0])
    assert 0 <= h_sure < h_unsure <= math.log(5) + 1e-9
    with pytest.raises(ValueError, match="measure"):
        RegressionUncertainty(model, cand, "cluster")


# ------------------------------------------------------------------------------ training and agents
@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from centaur.train import TrainConfig, train
    from navsafe.world.generate import Preset, generate_world

    base = tmp_path_factory.mktemp("transfuser")
    root = base / "world"
    generate_world(root, Preset("tf", test_logs_per_category=0, test_ordinary_logs=1, train_logs_per_category=0,
                                train_ordinary_logs=2, camera_px=(128, 72), max_clip_s=9.0),
                   seed=4, workers=1, split_filter=False)
    out = {"root": root, "base": base}
    for model in ("transfuser", "ltf"):
        out[model] = train(TrainConfig(model=model, data_root=str(root), out=str(base / model), seed=0, preset="tiny",
                                       features=str(base / "features")), log=lambda m: None)
    # candidates need each vocabulary trajectory's average train PDMS: a hand-made one for 96 trajectories
    v = load_vocabulary("hydra_mdp_8192").poses
    idx = np.sort(np.random.default_rng(2).choice(len(v), 96, replace=False))
    out["vocab"] = save_vocabulary(v[idx], base / "v96.npy")
    (base / "targets").mkdir()
    avg = np.random.default_rng(0).uniform(0.05, 1.0, size=(96, 7)).astype(np.float32)
    np.save(base / "targets" / "vocab_average.npy", avg)
    out["targets"] = base / "targets"
    return out


def test_training_is_deterministic_and_keeps_the_normalisation(trained):
    from centaur.train import TrainConfig, load_state_dict, train

    ck = Path(trained["transfuser"])
    cfg = json.loads((ck / "config.json").read_text())
    assert cfg["finished"] and cfg["model"] == "transfuser" and not cfg["model_config"]["latent"]
    assert json.loads((Path(trained["ltf"]) / "config.json").read_text())["model_config"]["latent"]
    losses = json.loads((ck / "losses.json").read_text())
    assert all(np.isfinite(h["total"]) and "nll" in h and "regulariser" in h for h in losses)
    state = load_state_dict(ck / "model.pt")
    assert float(state["target_std"].min()) > 0 and float(state["target_mean"][-1, 0]) > 0  # forward progress
    again = train(TrainConfig(model="transfuser", data_root=str(trained["root"]), out=str(trained["base"] / "tf2"),
                              seed=0, preset="tiny", features=str(trained["base"] / "features")), log=lambda m: None)
    s2 = load_state_dict(Path(again) / "model.pt")
    assert all(torch.equal(state[k], s2[k]) for k in state)


def test_agents_run_in_navsafe_eval_and_record_their_uncertainty(trained):
    from navsafe.evaluate.run import EvalConfig, evaluate

    common = {"vocab": str(trained["vocab"]), "targets": str(trained["targets"]), "threads": "1"}
    runs = {}
    for agent, ck, extra in (("transfuser", "transfuser", {}), ("ltf", "ltf", {}),
                             ("transfuser_se", "transfuser", {"lr": "0"}), ("transfuser_se", "transfuser", {}),
                             ("transfuser_fallback", "transfuser", {"threshold": "0"})):
        name = f"{agent}-{len(runs)}"
        res = evaluate(EvalConfig(agent, str(trained["root"]), "test", None,
                                  agent_kwargs={"checkpoint": str(trained[ck]), **common, **extra}),
                       trained["base"] / "runs" / name, workers=1).results
        assert res["valid"].all() and len(res) > 0, name
        runs[name] = res.set_index("token").sort_index()
    base = runs["transfuser-0"]
    assert ((base["agent_uncertainty_evidential"] > 0) & (base["agent_uncertainty_evidential"] < 1)).all()
    assert ((base["agent_uncertainty_semantic"] >= 0) & (base["agent_uncertainty_semantic"] <= math.log(5) + 1e-9)).all()
    # eta = 0: the TTT agent drives exactly the base planner's trajectories
    np.testing.assert_allclose(runs["transfuser_se-2"]["pdms"], base["pdms"], atol=1e-12)
    assert (runs["transfuser_se-3"]["agent_ttt_step"] == 1.0).all()
    assert (runs["transfuser_fallback-4"]["agent_fallback"] == 1.0).all()  # threshold 0: every token falls back


def test_agents_say_what_is_missing(trained):
    from centaur.transfuser_agents import LTFAgent, TransFuserAgent, TransFuserSEAgent

    with pytest.raises(AgentError, match="needs a checkpoint"):
        TransFuserAgent().initialize()
    with pytest.raises(AgentError, match="'ltf' checkpoint, not 'transfuser'"):
        TransFuserAgent(checkpoint=str(trained["ltf"])).initialize()
    with pytest.raises(AgentError, match="vocab_average"):
        TransFuserSEAgent(checkpoint=str(trained["transfuser"])).initialize()
    with pytest.raises(AgentError, match="measure='kl'"):
        TransFuserAgent(measure="kl")
    assert not LTFAgent().get_sensor_config().lidar_pc
