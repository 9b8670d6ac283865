"""Features, the Hydra-style planner, its training and agents (issue 9, parts 3-5)."""

from __future__ import annotations

import json
import os
import pickle
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from centaur.agents import EgoStatusMLPAgent, HydraAgent
from centaur.features import FeatureConfig, build_features, lidar_bev, sensor_config
from centaur.hydra import HEADS, HydraConfig, aggregate, hydra_loss
from centaur.targets import TargetsConfig, compute_targets
from centaur.train import TrainConfig, TrainError, load_state_dict, select_queries, train
from navsafe.agents.base import AgentError
from navsafe.cli import build_app
from navsafe.data.loader import SceneLoader
from navsafe.vocab import load_vocabulary, save_vocabulary
from navsafe.world.generate import Preset, generate_world

runner = CliRunner()
WORLD = Preset("hydra", test_logs_per_category=0, test_ordinary_logs=1, train_logs_per_category=0,
               train_ordinary_logs=2, camera_px=(128, 72), max_clip_s=9.0)


def test_lidar_bev_counts_points_in_the_documented_cells():
    cfg = FeatureConfig()  # 64 x 64 pixels of 1 m, x forward = row 0 at the front, y left = column 0
    pts = np.zeros((6, 7), dtype=np.float32)
    pts[:3] = np.array([[10.2, 0.0, 0.1],  # 10 m ahead on the ground: row 21, column 32, low channel
                        [10.7, -0.3, 0.15],  # same cell (column 32 holds -1 < y <= 0)
                        [10.5, -0.5, 1.0],  # same cell, above the 0.2 m split
                        [-31.5, 31.5, 0.0],  # rear-left corner: row 63, column 0
                        [40.0, 0.0, 0.0],  # out of range ahead
                        [0.0, -40.0, 0.0],  # out of range right
                        [5.0, 5.0, 9.0]]).T  # above the 4 m ceiling
    bev = lidar_bev(pts, cfg)
    assert bev.shape == (2, 64, 64) and bev.dtype == np.uint8
    assert bev[0, 21, 32] == 2 and bev[1, 21, 32] == 1
    assert bev[0, 63, 0] == 1
    assert bev.sum() == 4
    many = np.zeros((6, 20), dtype=np.float32)  # 20 points in one cell: clipped at 5
    assert lidar_bev(many, cfg)[0, 32, 32] == 5


def test_aggregate_follows_the_hydra_mdp_formula():
    logits = torch.randn(2, 7, 6)
    w = HydraConfig().weights
    s = torch.sigmoid(logits)
    want = (0.05 * torch.log_softmax(logits[..., 0], -1) + 0.5 * torch.log(s[..., 1]) + 0.5 * torch.log(s[..., 2])
            + 8.0 * torch.log(5 * s[..., 4] + 2 * s[..., 5] + 5 * s[..., 3]))
    assert torch.allclose(aggregate(logits, w), want, atol=1e-5)
    # a trajectory predicted to collide loses against an otherwise equal one
    logits = torch.zeros(1, 2, 6)
    logits[0, 0, 1] = -6.0
    assert int(aggregate(logits).argmax()) == 1


def test_hydra_loss_imitation_prefers_the_query_nearest_the_human():
    k = 5
    vocab_xy = torch.zeros(k, 8, 2)
    vocab_xy[:, :, 0] = torch.arange(k, dtype=torch.float32)[:, None] * 2.0  # offsets 0, 2, 4, ... m
    human = torch.zeros(1, 8, 2)  # equals query 0
    targets = torch.ones(1, k, 7)
    good = torch.zeros(1, k, 6)
    good[0, 0, 0] = 8.0
    bad = torch.zeros(1, k, 6)
    bad[0, 4, 0] = 8.0
    assert hydra_loss(good, vocab_xy, human, targets)[1]["imitation"] < hydra_loss(bad, vocab_xy, human, targets)[1]["imitation"]


def test_select_queries_keeps_the_required_ones_and_is_seeded():
    rng = np.random.default_rng(0)
    idx = select_queries(rng, 1000, 50, np.array([3, 7, 7]), np.array([999]))
    assert len(idx) == 50 and len(set(idx)) == 50 and {3, 7, 999} <= set(idx.tolist())
    assert np.array_equal(idx, select_queries(np.random.default_rng(0), 1000, 50, np.array([3, 7, 7]), np.array([999])))


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    """A tiny world, a 96-trajectory vocabulary, its targets, one trained hydra (tiny preset)."""
    base = tmp_path_factory.mktemp("hydra")
    root = base / "world"
    generate_world(root, WORLD, seed=6, workers=1, split_filter=False)
    v = load_vocabulary("hydra_mdp_8192").poses
    idx = np.sort(np.random.default_rng(1).choice(len(v), 96, replace=False))
    vocab = save_vocabulary(v[idx], base / "v96.npy")
    compute_targets(TargetsConfig(str(root), "trainval", str(vocab), str(base / "targets"), str(base / "cache")))
    ckpt = train(TrainConfig(model="hydra", data_root=str(root), out=str(base / "hydra"), seed=0, preset="tiny",
                             targets=str(base / "targets"), vocab=str(vocab), features=str(base / "features")),
                 log=lambda m: None)
    return {"root": root, "vocab": vocab, "targets": base / "targets", "ckpt": ckpt, "base": base}


def test_features_have_the_documented_shapes_and_frames(setup):
    loader = SceneLoader(setup["root"], "test", sensor_config=sensor_config())
    token = loader.tokens()[0]
    ai = loader.agent_input(token)
    f = build_features(ai)
    assert f["image"].shape == (3, 64, 128) and f["image"].dtype == np.uint8
    assert f["bev"].shape == (2, 64, 64) and f["bev"].dtype == np.uint8 and f["bev"].sum() > 0
    assert f["ego"].shape == (8,) and f["ego"][4:].sum() == 1.0  # one-hot driving command
    assert np.isclose(f["ego"][0], ai.current.ego_velocity_mps[0])


def test_training_writes_a_checkpoint_that_round_trips(setup):
    ckpt = Path(setup["ckpt"])
    cfg = json.loads((ckpt / "config.json").read_text())
    assert cfg["finished"] and cfg["model"] == "hydra" and (ckpt / "loss_curve.png").stat().st_size > 5000
    agent = HydraAgent(checkpoint=str(ckpt))
    agent.initialize()
    again = HydraAgent(checkpoint=str(ckpt))
    again.initialize()
    loader = SceneLoader(setup["root"], "test", sensor_config=sensor_config())
    ai = loader.agent_input(loader.tokens()[0])
    f = {k: v[None] for k, v in agent.features(ai).items()}
    a, b = agent.predict_scores(f), again.predict_scores(f)
    assert a.shape == (1, 96, len(HEADS)) and np.array_equal(a, b)
    assert np.isclose(a[0, :, 0].sum(), 1.0, atol=1e-5) and (a[..., 1:] > 0).all() and (a[..., 1:] < 1).all()
    traj = agent.compute_trajectory(ai)
    assert traj.poses.shape == (8, 3) and traj.sampling.interval_s == 0.5 and np.isfinite(traj.poses).all()
    best = int(agent.choose(f)[0])
    assert np.allclose(traj.poses, load_vocabulary(setup["vocab"]).navsim_poses()[best])


def test_the_dataset_in_memory_serves_the_items_it_reads_per_item(setup):
    """Training reads small sets into memory once (features, compact targets): the items, and so the
    weights, are those of per-item reads; an item holds the keys asked for only."""
    from centaur.features import FeatureCache
    from centaur.targets import Targets
    from centaur.train import PlannerDataset

    features, targets = FeatureCache(setup["base"] / "features"), Targets(setup["targets"])
    tokens = [t for t in targets.tokens if features._index.get(t)][:6]
    assert len(tokens) == 6
    per_item = PlannerDataset(features, tokens, targets, in_memory=False)
    memory = PlannerDataset(features, tokens, targets)  # auto: a few tokens fit
    assert memory._memory is not None and per_item._memory is None
    for i in range(len(tokens)):
        a, b = per_item[i], memory[i]
        assert set(a) == set(b) == {"image", "bev", "ego", "human", "targets"}
        for k in a:
            assert torch.equal(a[k], b[k]), k
    ego_only = PlannerDataset(features, tokens, keys=("ego", "human"))
    assert set(ego_only[0]) == {"ego", "human"} and torch.equal(ego_only[0]["ego"], per_item[0]["ego"])


def test_same_seed_same_weights_and_resume_equals_one_run(setup, tmp_path: Path):
    common = dict(model="hydra", data_root=str(setup["root"]), seed=3, preset="tiny", targets=str(setup["targets"]),
                  vocab=str(setup["vocab"]), features=str(setup["base"] / "features"))
    one = train(TrainConfig(out=str(tmp_path / "one"), **common), log=lambda m: None)
    two = train(TrainConfig(out=str(tmp_path / "two"), **common), log=lambda m: None)
    w1, w2 = load_state_dict(one / "model.pt"), load_state_dict(two / "model.pt")
    assert all(torch.equal(w1[k], w2[k]) for k in w1)
    # stopped after epoch 1, then resumed: the same weights as the run that went through
    train(TrainConfig(out=str(tmp_path / "part"), epochs=1, **common), log=lambda m: None)
    cfg = json.loads((tmp_path / "part" / "config.json").read_text())
    cfg["epochs"] = 3
    (tmp_path / "part" / "config.json").write_text(json.dumps(cfg))
    train(TrainConfig(out=str(tmp_path / "part"), epochs=3, **common), log=lambda m: None)
    w3 = load_state_dict(tmp_path / "part" / "model.pt")
    assert all(torch.equal(w1[k], w3[k]) for k in w1)
    other = train(TrainConfig(out=str(tmp_path / "other"), **{**common, "seed": 4}), log=lambda m: None)
    w4 = load_state_dict(other / "model.pt")
    assert not all(torch.equal(w1[k], w4[k]) for k in w1)


def test_a_tiny_model_overfits_eight_tokens(setup, tmp_path: Path):
    ckpt = train(TrainConfig(model="hydra", data_root=str(setup["root"]), out=str(tmp_path / "fit"), seed=0,
                             preset="tiny", epochs=40, targets=str(setup["targets"]), vocab=str(setup["vocab"]),
                             features=str(setup["base"] / "features")), log=lambda m: None)
    losses = json.loads((ckpt / "losses.json").read_text())
    # the tiny preset trains on 16 tokens (the world has fewer: all of them); the loss must fall 3x
    assert losses[-1]["total"] < losses[0]["total"] / 3, (losses[0]["total"], losses[-1]["total"])


def test_a_checkpoint_holding_a_pickled_object_is_refused(setup, tmp_path: Path):
    evil = tmp_path / "evil"
    evil.mkdir()
    (evil / "config.json").write_text((Path(setup["ckpt"]) / "config.json").read_text())

    class Boom:
        def __reduce__(self):
            return (os.system, ("echo pwned > " + str(tmp_path / "pwned"),))

    with (evil / "model.pt").open("wb") as fh:
        pickle.dump({"w": Boom()}, fh)
    with pytest.raises((AgentError, TrainError, ValueError), match="not a plain weights file"):
        HydraAgent(checkpoint=str(evil)).initialize()
    assert not (tmp_path / "pwned").exists()


def test_agents_without_a_checkpoint_say_so_in_one_line():
    with pytest.raises(AgentError, match="needs a checkpoint: --agent-arg checkpoint=DIR"):
        HydraAgent().initialize()
    with pytest.raises(AgentError, match="needs a checkpoint"):
        EgoStatusMLPAgent().initialize()


def test_eval_with_agent_arg_and_ego_status_mlp_through_the_cli(setup, tmp_path: Path):
    app = build_app()
    r = runner.invoke(app, ["centaur", "train", "--model", "ego_status_mlp", "--data-root", str(setup["root"]),
                            "--out", str(tmp_path / "mlp"), "--preset", "tiny",
                            "--features", str(setup["base"] / "features")])
    assert r.exit_code == 0, r.output
    for agent, ckpt in (("hydra", setup["ckpt"]), ("ego_status_mlp", tmp_path / "mlp")):
        r = runner.invoke(app, ["eval", "--agent", agent, "--agent-arg", f"checkpoint={ckpt}", "--data-root",
                                str(setup["root"]), "--out", str(tmp_path / f"run-{agent}"),
                                "--cache", str(setup["base"] / "cache")])
        assert r.exit_code == 0, r.output
        man = json.loads((tmp_path / f"run-{agent}" / "manifest.json").read_text())
        assert man["n_failed"] == 0 and man["config"]["agent_kwargs"] == {"checkpoint": str(ckpt)}
    r = runner.invoke(app, ["eval", "--agent", "hydra", "--data-root", str(setup["root"]), "--out", str(tmp_path / "x")])
    assert r.exit_code == 1 and "needs a checkpoint" in r.output and "Traceback" not in r.output
    r = runner.invoke(app, ["eval", "--agent", "constant_velocity", "--agent-arg", "checkpoint", "--data-root",
                            str(setup["root"]), "--out", str(tmp_path / "y")])
    assert r.exit_code == 1 and "KEY=VALUE" in r.output


def test_explain_scores_the_vocabulary_as_the_targets_do_and_draws_it(setup, tmp_path: Path):
    from centaur.explain import explain_token
    from navsafe.pdms.api import score_trajectories
    from navsafe.pdms.cache_store import MetricCacheStore

    agent = HydraAgent(checkpoint=str(setup["ckpt"]))
    agent.initialize()
    loader = SceneLoader(setup["root"], "test", sensor_config=sensor_config())
    token = loader.tokens()[0]
    cache = tmp_path / "cache"  # empty: explain builds the token's metric cache
    e = explain_token(agent, setup["root"], token, split="test", cache_dir=cache)
    assert e.truth.shape == (96, 7) and e.predicted.shape == (96, 6) and e.aggregate.shape == (96,)
    store = MetricCacheStore(cache)
    ctx = store.load(token, store.inputs_of(loader, token)).scoring_context()
    one = score_trajectories(np.asarray(agent.vocab.poses[5:6], dtype=np.float64), ctx, interval_s=0.1).iloc[0]
    assert np.isclose(e.truth[5, 6], one["score"]) and np.isclose(e.truth[5, 4], one["ego_progress"])
    f = {k: v[None] for k, v in agent.features(loader.agent_input(token)).items()}
    assert e.chosen == int(agent.choose(f)[0]) and e.truth[e.oracle, 6] == e.truth[:, 6].max()
    assert e.synthetic_label and e.synthetic_label.startswith("SYNTHETIC DATA")
    r = runner.invoke(build_app(), ["centaur", "explain", token, "--agent-arg", f"checkpoint={setup['ckpt']}",
                                    "--data-root", str(setup["root"]), "--cache", str(cache),
                                    "--out", str(tmp_path / "x.png")])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "x.png").stat().st_size > 20000 and "oracle" in r.output
    r = runner.invoke(build_app(), ["centaur", "explain", "nosuchtoken", "--agent-arg", f"checkpoint={setup['ckpt']}",
                                    "--data-root", str(setup["root"]), "--out", str(tmp_path / "y.png")])
    assert r.exit_code == 1 and "token nosuchtoken is not in split 'test'" in r.output
    r = runner.invoke(build_app(), ["centaur", "explain", token, "--agent", "constant_velocity",
                                    "--data-root", str(setup["root"]), "--out", str(tmp_path / "z.png")])
    assert r.exit_code == 1 and "scores no vocabulary" in r.output


def test_the_fallback_layer_picks_the_nearest_of_the_best_twenty(setup):
    from centaur.agents import HydraFallbackAgent

    agent = HydraFallbackAgent(checkpoint=str(setup["ckpt"]), candidates=40, threshold=-1.0)  # always falls back
    agent.initialize()
    avg = np.load(Path(setup["ckpt"]) / "vocab_average.npy")
    assert set(agent.fallback_idx.tolist()) == set(np.argsort(-avg[:, -1])[:20].tolist())
    poses = np.asarray(agent.vocab.poses, dtype=np.float64)[..., :2]
    for i in (0, 17, 95):
        d = [np.linalg.norm(poses[j] - poses[i]) for j in agent.fallback_idx]
        assert agent.nearest_fallback(i) == agent.fallback_idx[int(np.argmin(d))]
    loader = SceneLoader(setup["root"], "test", sensor_config=sensor_config())
    ai = loader.agent_input(loader.tokens()[0])
    traj = agent.compute_trajectory(ai)
    assert agent.last_extras["fallback"] == 1.0
    fallback_poses = load_vocabulary(setup["vocab"]).navsim_poses()[agent.fallback_idx]
    assert any(np.allclose(traj.poses, p) for p in fallback_poses)
    with pytest.raises(AgentError, match="measure=kl needs --agent-arg threshold"):
        HydraFallbackAgent(checkpoint=str(setup["ckpt"]), measure="kl")


def test_the_fallback_replayed_from_a_hydra_run_equals_running_it(setup, tmp_path: Path):
    """``replay=RUN`` (what reproduce uses for its fallback rows) gives the trajectories and scores
    of running the fallback agent, token by token; a run of other candidates is refused."""
    import pandas as pd

    from navsafe.evaluate.run import EvalConfig, evaluate

    ck = {"checkpoint": str(setup["ckpt"]), "candidates": "40"}

    def run(name: str, agent: str, **kw) -> pd.DataFrame:
        return evaluate(EvalConfig(agent, str(setup["root"]), "test", cache_dir=str(setup["base"] / "cache"),
                                   agent_kwargs={**ck, **kw}), tmp_path / name).results.set_index("token")

    base = run("base", "hydra")
    threshold = f"{float(base['agent_uncertainty_semantic'].median()):.6g}"  # about half the tokens fall back
    direct = run("direct", "hydra_fallback", measure="semantic", threshold=threshold)
    replayed = run("replayed", "hydra_fallback", measure="semantic", threshold=threshold, replay=str(tmp_path / "base"))
    assert 0 < direct["agent_fallback"].sum() < len(direct)  # both branches are exercised
    from navsafe.evaluate.results import SUBSCORES

    for col in ("pdms", *SUBSCORES, "agent_fallback", "agent_choice", "agent_uncertainty"):
        assert np.array_equal(direct[col].to_numpy(), replayed.loc[direct.index, col].to_numpy()), col
    assert (direct["agent_choice"] != base.loc[direct.index, "agent_choice"]).sum() > 0  # a fallback changed one
    assert "agent_latency_ms" not in replayed
    with pytest.raises(Exception, match="candidates is 40, this agent's 30"):
        run("bad", "hydra_fallback", measure="semantic", threshold=threshold, replay=str(tmp_path / "base"),
            candidates="30")


def test_centaur_and_the_ttt_agents_run_in_eval_and_record_their_uncertainty(setup, tmp_path: Path):
    import pandas as pd

    app = build_app()
    runs = {}
    for agent, extra in (("hydra", []), ("centaur", []), ("hydra_se", []), ("hydra_fallback", []),
                         ("centaur", ["lr=0"])):
        out = tmp_path / f"run-{agent}-{len(extra)}"
        args = ["eval", "--agent", agent, "--agent-arg", f"checkpoint={setup['ckpt']}", "--agent-arg", "candidates=40",
                "--data-root", str(setup["root"]), "--out", str(out), "--cache", str(setup["base"] / "cache")]
        for e in extra:
            args += ["--agent-arg", e]
        r = runner.invoke(app, args)
        assert r.exit_code == 0, r.output
        runs[(agent, len(extra))] = pd.read_parquet(out / "results.parquet")
    for key, df in runs.items():
        assert df["agent_uncertainty"].between(0, np.log(5) + 1e-9).all(), key
    assert runs[("centaur", 0)]["agent_ttt_step"].eq(1.0).all()
    # eta = 0: exactly the base planner's scores, token by token
    base, zero = runs[("hydra", 0)].set_index("token"), runs[("centaur", 1)].set_index("token")
    assert np.allclose(base["pdms"], zero.loc[base.index, "pdms"])
    assert np.allclose(base["agent_uncertainty"], zero.loc[base.index, "agent_uncertainty"], atol=1e-6)
    r = runner.invoke(app, ["eval", "--agent", "centaur", "--agent-arg", f"checkpoint={setup['ckpt']}",
                            "--agent-arg", "strict=maybe", "--data-root", str(setup["root"]), "--out", str(tmp_path / "z")])
    assert r.exit_code == 1 and "strict='maybe': expected true or false" in r.output


def test_reproduce_writes_every_table_on_a_tiny_world(setup, tmp_path: Path):
    from centaur.reproduce import ReproduceConfig, reproduce

    models = tmp_path / "models"
    models.mkdir()
    import shutil

    shutil.copytree(setup["ckpt"], models / "hydra-s0")
    cfg = ReproduceConfig(data_root=str(setup["root"]), out=str(tmp_path / "rep"), seeds=(0,),
                          targets=str(setup["targets"]), models=str(models), preset="tiny", train_sample=4,
                          bootstrap=50)
    # the tiny vocabulary has 96 trajectories: candidates default to at most those with a positive average
    seen: list[tuple[int, int, str]] = []
    path = reproduce(cfg, log=lambda m: None, progress=lambda done, total, what: seen.append((done, total, what)))
    text = path.read_text()
    # progress names its stage: every evaluated row and the training it needed, up to its total
    stages = {what.split("  ")[0] for _, _, what in seen}
    assert {"Hydra (base)", "Centaur (TTT, Cluster Entropy)", "training ego_status_mlp seed 0"} <= stages, stages
    assert any(done == total and what.split("  ")[0] == "Hydra (base)" for done, total, what in seen)
    for part in ("## Table 1", "## Table 2", "## Table 3", "## Table 4", "## Supp. Table 7", "Centaur (TTT, Cluster",
                 "Num. scenarios (paper)", "SYNTHETIC DATA", "## Supp. Table 6", "## Supp. Table 8: Failure "
                 "identification for TransFuser", "| TransFuser-SE (TTT, Semantic Entropy) - TransFuser |",
                 "| LTF |", "_TransFuser, paper_", "TransFuser, Fallback, Evidential", "TransFuser-SE, TTT* (SVD)"):
        assert part in text, part
    assert (models / "transfuser-s0" / "vocab_average.npy").is_file() and (models / "ltf-s0" / "model.pt").is_file()
    # the TransFuser block of supp. Table 7 is timed against TransFuser, the hydra block against hydra
    t6 = text.split("## Supp. Table 7")[1].split("\n## ")[0]
    tf_row = next(line for line in t6.splitlines() if line.startswith("| TransFuser |"))
    assert tf_row.split(" | ")[8] == "1.00"
    assert (tmp_path / "rep" / "roc.png").is_file() and (models / "ego-s0" / "model.pt").is_file()
    assert json.loads((tmp_path / "rep" / "kl_threshold.json").read_text())["threshold"] >= 0
    # the gap table: train by a targets lookup of the pick, test from the base run
    gap = json.loads((tmp_path / "rep" / "gap.json").read_text())["0"]
    assert 0 <= gap["train"] <= 1 and gap["train_tokens"] > 0 and "### The base planner's train / validation" in text
    from centaur.gap import pick_pdms

    assert pick_pdms(models / "hydra-s0", setup["root"], "trainval", None, setup["targets"])[0] == pytest.approx(gap["train"])
    # the fallback rows replay the base run, but Cluster Entropy's (timed); TTT compares choices
    runs = tmp_path / "rep" / "runs"
    kwargs = {d.name: json.loads((d / "manifest.json").read_text()).get("config", {}).get("agent_kwargs")
              for d in runs.iterdir() if (d / "manifest.json").is_file()}
    assert kwargs["fallback_kl_divergence-s0"]["replay"] == str(runs / "hydra_base-s0")
    assert "replay" not in kwargs["fallback_cluster_entropy-s0"]
    assert kwargs["centaur_ttt_cluster_entropy-s0"]["record_base"] == "false"
    assert "| Fallback, KL Divergence |" in t6 and "| Fallback, Cluster Entropy |" in t6
    _recompute_tables_from_runs(text, runs, setup["root"])


def _table_rows(text: str, heading: str) -> dict[str, list[str]]:
    """``row name -> cells`` of the Markdown table under ``## heading``."""
    body = text.split(f"## {heading}")[1].split("\n## ")[0].split("\n### ")[0]
    rows = {}
    for line in body.splitlines():
        if line.startswith("| ") and not line.startswith("| row |") and not line.startswith("|---"):
            cells = [c.strip() for c in line.strip().strip("|").split("|")]
            rows[cells[0]] = cells[1:]
    return rows


def _recompute_tables_from_runs(text: str, runs: Path, root: Path) -> None:
    """Every number cell of Tables 1, 2 and 4 recomputed from the run folders with plain pandas
    (invalid tokens 0), independently of the report's code, and compared as printed."""
    import pandas as pd

    from centaur.reproduce import COLS, RESULT_COL, Row
    from navsafe.categories import navsafe_categories
    from navsafe.data.root import DataRoot

    def scores(name: str, seed) -> pd.DataFrame:
        df = pd.read_parquet(runs / Row(name, "", {}, seed).folder / "results.parquet").set_index("token")
        cols = [RESULT_COL[c] for c in COLS]
        df.loc[~df["valid"].astype(bool), cols] = 0.0
        return df

    t1 = _table_rows(text, "Table 1")
    assert len(t1) >= 10
    base = scores("Hydra (base)", 0)
    for name, cells in t1.items():
        df = scores(name, None if name == "Human" else 0)
        assert cells[:6] == [f"{100 * df[RESULT_COL[c]].mean():.1f}" for c in COLS], name
        if name not in ("Hydra (base)", "Human"):  # the pooled difference to the base, first number
            d = 100 * (df["pdms"] - base["pdms"].reindex(df.index)).mean()
            assert cells[6].split(" [")[0] == f"{d:+.1f}", name
    for name, cells in _table_rows(text, "Table 2").items():
        df = scores(name, 0)
        assert cells[:6] == [f"{100 * df[RESULT_COL[c]].mean():.2f}" for c in COLS], name
    cats = DataRoot(root).token_categories()
    names = [c.name for c in navsafe_categories()]
    t4 = _table_rows(text, "Table 4")
    human = scores("Human", None)
    cat = pd.Series({t: cats.get(t, "ordinary") for t in human.index})
    assert t4["Num. scenarios (ours)"] == [str(int((cat == n).sum())) for n in names] + [
        str(int(cat.isin(names).sum())), str(int((~cat.isin(names)).sum()))]
    checked = 0
    for name, cells in t4.items():
        if name.startswith("Num.") or name.startswith("_"):
            continue
        df = scores(name, None if name in ("Human", "Constant velocity", "PDM-Closed (privileged)") else 0)
        c = cat.reindex(df.index)
        want = [df["pdms"][c == n].mean() for n in names] + [df["pdms"][c.isin(names)].mean(),
                                                             df["pdms"][~c.isin(names)].mean()]
        assert cells == ["-" if np.isnan(w) else f"{100 * w:.1f}" for w in want], name
        checked += 1
    assert checked >= 5


def test_ttt_effect_reads_scores_before_and_after_the_step_and_restores_theta(setup, tmp_path: Path):
    from centaur.agents import CentaurAgent
    from centaur.explain import draw_ttt_effect, ttt_effect

    agent = CentaurAgent(checkpoint=str(setup["ckpt"]), candidates=40, lr=1.0)
    agent.initialize()
    before = {k: v.clone() for k, v in agent.model.state_dict().items()}
    loader = SceneLoader(setup["root"], "test", sensor_config=agent.get_sensor_config())
    token = loader.tokens()[0]
    e = ttt_effect(agent, loader.agent_input(token), token)
    assert e.before.shape == e.after.shape == (40,) and not np.allclose(e.before, e.after)
    assert e.uncertainty_after < e.uncertainty_before  # a large step down the entropy's gradient
    assert all(torch.equal(before[k], v) for k, v in agent.model.state_dict().items())
    assert draw_ttt_effect(e, tmp_path / "f.png").stat().st_size > 20000


@pytest.mark.parametrize("devices", [2, 3])
def test_data_parallel_training_gives_the_weights_of_one_process(setup, tmp_path: Path, devices: int):
    """``--devices N`` (DDP on gloo, spawned here): the same weights as one process with the same
    global batch (4 tokens: 2 + 2, and 2 + 1 + 1 with 3 ranks, where the loss scaling matters),
    batch norm included, within float tolerance but for the elements whose gradient is rounding
    noise (see below); the same scores on test tokens, and the loss log agrees as well."""
    common = dict(model="hydra", data_root=str(setup["root"]), seed=5, preset="tiny", targets=str(setup["targets"]),
                  vocab=str(setup["vocab"]), features=str(setup["base"] / "features"), epochs=2)
    one = train(TrainConfig(out=str(tmp_path / "one"), **common), log=lambda m: None)
    many = train(TrainConfig(out=str(tmp_path / "many"), devices=devices, **common), log=lambda m: None)
    w1, wn = load_state_dict(one / "model.pt"), load_state_dict(many / "model.pt")
    assert set(w1) == set(wn)
    bad = {k: torch.nonzero(~torch.isclose(w1[k], wn[k], rtol=1e-4, atol=1e-5)).flatten().tolist()
           for k in w1 if w1[k].is_floating_point()}
    bad = {k: v for k, v in bad.items() if v}
    # the only ones allowed to differ get no gradient by construction, so Adam's step on them is
    # rounding noise: the key bias of attention (a shift of every key's logit for a query, which the
    # softmax removes) and the imitation head's bias (the same shift of every query's logit)
    d = json.loads((one / "config.json").read_text())["model_config"]["d_model"]
    redundant = {k: v for k, v in bad.items()
                 if (k.endswith("in_proj_bias") and all(d <= i < 2 * d for i in v))
                 or (k == "decoder.heads.bias" and v == [0])}
    others = {k: v for k, v in bad.items() if k not in redundant}
    n_params = sum(w1[k].numel() for k in w1 if w1[k].is_floating_point())
    # Adam divides by the root of the squared gradient: an element whose gradient is as small as
    # rounding (a few of the ~50,000) takes a full step of either sign; allow those, not more
    assert sum(len(v) for v in others.values()) <= 1e-3 * n_params, others
    # and so both models score alike
    loader = SceneLoader(setup["root"], "test", sensor_config=sensor_config())
    agents = []
    for folder in (one, many):
        agent = HydraAgent(checkpoint=str(folder))
        agent.initialize()
        agents.append(agent)
    for token in loader.tokens()[:4]:
        f = {k: v[None] for k, v in agents[0].features(loader.agent_input(token)).items()}
        assert np.allclose(agents[0].predict_scores(f), agents[1].predict_scores(f), rtol=1e-3, atol=1e-5)
    l1 = json.loads((one / "losses.json").read_text())
    ln = json.loads((many / "losses.json").read_text())
    assert [r["total"] for r in ln] == pytest.approx([r["total"] for r in l1], rel=1e-4)
    assert json.loads((many / "config.json").read_text())["devices"] == devices
    # a different seed differs by far more than the tolerance (the comparison can fail)
    other = load_state_dict(train(TrainConfig(out=str(tmp_path / "other"), **{**common, "seed": 6}),
                                  log=lambda m: None) / "model.pt")
    assert not all(torch.allclose(w1[k], other[k], rtol=1e-4, atol=1e-5) for k in w1 if w1[k].is_floating_point())


def test_validation_keeps_the_best_epoch_and_stops_early(setup, tmp_path: Path):
    """With validation tokens: losses and the validation PDMS of the pick per epoch in
    losses.json; model.pt is the best epoch's by that PDMS (not the last), and patience stops."""
    from navsafe.data.scene_filter import SceneFilter, write_scene_filter

    tokens = SceneLoader(setup["root"], "trainval").tokens()
    val = write_scene_filter(tmp_path / "val.yaml", SceneFilter(frame_interval=1, tokens=tuple(tokens[::3])))
    common = dict(model="hydra", data_root=str(setup["root"]), seed=0, preset="tiny", targets=str(setup["targets"]),
                  vocab=str(setup["vocab"]), features=str(setup["base"] / "features"), epochs=4,
                  val_filter=str(val), val_targets=str(setup["targets"]))
    ckpt = train(TrainConfig(out=str(tmp_path / "v"), **common), log=lambda m: None)
    history = json.loads((ckpt / "losses.json").read_text())
    assert len(history) == 4 and all({"val_total", "val_pdms", "total"} <= set(h) for h in history)
    cfg = json.loads((ckpt / "config.json").read_text())
    best = max(history, key=lambda h: h["val_pdms"])  # the first of the best (strictly better replaces)
    assert cfg["selected"] == {"epoch": best["epoch"], "by": "val_pdms"}
    # model.pt scores the validation tokens as the selected epoch did
    from centaur.distributed import SINGLE
    from centaur.hydra import HydraModel
    from centaur.train import PRESETS, _validate, _validation_set

    model = HydraModel(HydraConfig.from_json(cfg["model_config"]))
    model.load_state_dict(load_state_dict(ckpt / "model.pt"))
    config = TrainConfig(out=str(ckpt), **common)
    vset = _validation_set(config, None, Path(common["features"]), FeatureConfig(), load_vocabulary(setup["vocab"]),
                           SINGLE, None)
    again = _validate(model, vset, config, PRESETS["tiny"], load_vocabulary(setup["vocab"]), torch.device("cpu"))
    assert again["val_pdms"] == pytest.approx(best["val_pdms"], abs=1e-6)
    # patience 1: stops once an epoch brings no better validation PDMS
    short = train(TrainConfig(out=str(tmp_path / "p"), patience=1, **{**common, "epochs": 12}), log=lambda m: None)
    h = json.loads((short / "losses.json").read_text())
    scores = [r["val_pdms"] for r in h]
    stop = next((i for i in range(1, len(scores)) if scores[i] <= max(scores[:i])), None)
    assert len(h) == (12 if stop is None else stop + 1)
    with pytest.raises(TrainError, match="needs --val-targets"):
        train(TrainConfig(out=str(tmp_path / "x"), **{**common, "val_targets": None}), log=lambda m: None)


def test_without_epochs_early_stopping_gets_the_presets_max_epochs(setup, tmp_path: Path, monkeypatch):
    """No --epochs: a run that stops early on validation tokens may run ``max_epochs`` (mini: 30,
    the 12 of a fixed run under-trains), one without validation ``epochs``."""
    import dataclasses

    from centaur import train as train_module
    from navsafe.data.scene_filter import SceneFilter, write_scene_filter

    assert (train_module.PRESETS["mini"].epochs, train_module.PRESETS["mini"].max_epochs) == (12, 30)
    monkeypatch.setitem(train_module.PRESETS, "tiny", dataclasses.replace(train_module.PRESETS["tiny"], max_epochs=5))
    tokens = SceneLoader(setup["root"], "trainval").tokens()
    val = write_scene_filter(tmp_path / "val.yaml", SceneFilter(frame_interval=1, tokens=tuple(tokens[::3])))
    common = dict(model="hydra", data_root=str(setup["root"]), seed=0, preset="tiny", targets=str(setup["targets"]),
                  vocab=str(setup["vocab"]), features=str(setup["base"] / "features"))
    early = train(TrainConfig(out=str(tmp_path / "v"), val_filter=str(val), val_targets=str(setup["targets"]),
                              **common), log=lambda m: None)
    assert json.loads((early / "config.json").read_text())["epochs"] == 5
    assert len(json.loads((early / "losses.json").read_text())) == 5  # no patience: every epoch
    fixed = train(TrainConfig(out=str(tmp_path / "f"), **common), log=lambda m: None)
    assert json.loads((fixed / "config.json").read_text())["epochs"] == 3


def test_choices_on_validation_follow_their_rule_and_reach_reproduce_rows(setup, tmp_path: Path):
    """``centaur validate``: the cluster-vote check, tau by supp. C's rule, one stage at a time; a
    setting other than the stage's current one is chosen only with a by-log interval above 0; and
    reproduce's rows carry the choices."""
    import pandas as pd

    from centaur.reproduce import ReproduceConfig, rows_for
    from centaur.validation import OUTSIDE_SHARE, ValidationConfig, choose_on_validation, read_choices
    from navsafe.data.scene_filter import SceneFilter, write_scene_filter

    tokens = SceneLoader(setup["root"], "trainval").tokens()
    assert len(tokens) > 6
    val = write_scene_filter(tmp_path / "val.yaml", SceneFilter(frame_interval=1, tokens=tuple(tokens)))
    cfg = ValidationConfig(data_root=str(setup["root"]), out=str(tmp_path / "v"), checkpoint=str(setup["ckpt"]),
                           val_filter=str(val), temperatures=(1.0, 3.0), lrs={"sgd": (1e-4, 1e-1), "adam": (1e-2,)},
                           bootstrap=200, max_tokens=6)
    choices = choose_on_validation(cfg, log=lambda m: None)
    assert read_choices(tmp_path / "v" / "choices.json") == json.loads(json.dumps(choices))
    assert choices["tokens"] == 6
    assert choices["tau_detail"]["outside_at_chosen"] <= OUTSIDE_SHARE + 1e-9
    text = (tmp_path / "v" / "validation.md").read_text()
    for part in ("## The cluster-vote check", "| cluster vote |", "| top-1 |", "tau = ", "| clusters | literal |",
                 "| temperature | T = 3 |", "| step | adam |", "| buffer | strict (history only) |", "chosen:",
                 "SYNTHETIC DATA"):
        assert part in text, part
    table = pd.read_csv(tmp_path / "v" / "validation.csv")
    assert set(table["stage"]) == {"clusters", "temperature", "step", "eta", "buffer"}
    # a variant's run folder holds the settings it names
    runs = tmp_path / "v" / "runs"
    vote = json.loads((runs / "hydra-cluster-vote" / "manifest.json").read_text())["config"]["agent_kwargs"]
    assert vote["pick"] == "cluster_vote"
    for settings in table["settings"].map(json.loads):
        from centaur.validation import Variant

        kw = json.loads((runs / Variant("", "", settings).folder / "manifest.json").read_text())["config"]["agent_kwargs"]
        assert (kw["clusters"], float(kw["temperature"]), kw["step"], float(kw["lr"]), kw["strict"]) == (
            settings["clusters"], settings["temperature"], settings["step"], settings["lr"], str(settings["strict"]).lower())
    # the rule: a chosen setting that is not the paper's had an interval above 0 in its stage
    for key, paper in (("clusters", "directional"), ("temperature", 1.0), ("step", "sgd"), ("strict", False)):
        if choices["settings"][key] != paper:
            rows = table[table["settings"].map(lambda s, k=key: json.loads(s)[k] == choices["settings"][key])]
            assert (rows["low"] > 0).any(), key
    # reproduce's rows carry them: clusters, temperature, tau everywhere; step, eta, buffer on TTT rows
    rcfg = ReproduceConfig(data_root=str(setup["root"]), out=str(tmp_path / "r"), supplementary=False)
    rows = rows_for(rcfg, {0: setup["ckpt"]}, {0: setup["ckpt"]}, 1.0, choices)
    centaur_row = next(r for r in rows if r.agent == "centaur")
    base_row = next(r for r in rows if r.agent == "hydra")
    assert centaur_row.kwargs["lr"] == f"{choices['settings']['lr']:g}" and centaur_row.kwargs["tau"] == f"{choices['tau']:g}"
    assert base_row.kwargs["clusters"] == choices["settings"]["clusters"] and "lr" not in base_row.kwargs
    assert all("lr" not in r.kwargs for r in rows_for(rcfg, {0: setup["ckpt"]}, {0: setup["ckpt"]}, 1.0))
    # the later seeds with extra_seed_rows=table2: Table 2's rows only
    import dataclasses

    two = dataclasses.replace(rcfg, seeds=(0, 1), extra_seed_rows="table2")
    later = [r.name for r in rows_for(two, {0: setup["ckpt"], 1: setup["ckpt"]}, {0: setup["ckpt"], 1: setup["ckpt"]},
                                      1.0) if r.seed == 1]
    assert later == ["Hydra (base)", "Ego Status MLP", "Hydra-SE (TTT, Semantic Entropy)", "Centaur (TTT, Cluster Entropy)"]
