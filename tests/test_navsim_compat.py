"""NAVSIM agents run unchanged but for their import prefixes (navsafe.compat), and score as the
built-ins that do the same; agents load from files and modules; --agent-arg values take the types
of the constructor's annotations."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch
from typer.testing import CliRunner

from navsafe.agents.base import AgentError
from navsafe.agents.registry import convert_agent_args, load_agent, parse_agent_args
from navsafe.cli import build_app
from navsafe.data.scene import Cameras, EgoStatus, Lidar, SensorConfig, Trajectory
from navsafe.world.generate import generate_world

AGENTS = Path(__file__).parent / "navsim_agents"
runner = CliRunner()


@pytest.fixture(scope="module")
def world(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("compat") / "world"
    generate_world(root, "tiny", seed=3)
    return root


def _eval(world: Path, out: Path, agent: str, *args: str) -> pd.DataFrame:
    r = runner.invoke(build_app(), ["eval", "--agent", agent, "--data-root", str(world), "--out", str(out), *args])
    assert r.exit_code == 0, r.output
    return pd.read_parquet(out / "results.parquet").set_index("token").sort_index()


def test_navsim_names_on_navsafe_objects():
    ego = EgoStatus(np.zeros(3), np.array([3.0, 0.5]), np.array([0.1, 0.0]), np.array([0, 1, 0, 0]))
    assert np.array_equal(ego.ego_velocity, ego.ego_velocity_mps) and ego.ego_acceleration is ego.ego_acceleration_mps2
    assert Lidar(np.zeros((6, 4))).lidar_pc.shape == (6, 4)
    cams = Cameras()
    assert cams.cam_f0 is cams["CAM_F0"] and cams.cam_b0 is cams["CAM_B0"]
    assert SensorConfig.build_no_sensors() == SensorConfig.none()
    assert SensorConfig.build_all_sensors([3]).wants("CAM_F0", 3) and not SensorConfig.build_all_sensors([3]).wants("lidar_pc", 0)
    from navsafe.compat.navsim.common.dataclasses import Trajectory as NavsimTrajectory
    from navsafe.compat.nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

    s = TrajectorySampling(time_horizon=4, interval_length=0.5)
    t = NavsimTrajectory(np.zeros((8, 3)), trajectory_sampling=s)
    assert isinstance(t, Trajectory) and t.trajectory_sampling.num_poses == 8 and s.time_horizon == 4.0


def test_a_navsim_constant_velocity_agent_file_scores_as_the_builtin(world: Path, tmp_path: Path):
    ours = _eval(world, tmp_path / "ours", "constant_velocity")
    theirs = _eval(world, tmp_path / "theirs", f"{AGENTS / 'constant_velocity_agent.py'}:ConstantVelocityAgent")
    assert theirs["valid"].all() and len(theirs) == len(ours) > 5
    for col in ("pdms", "no_at_fault_collisions", "ego_progress", "time_to_collision_within_bound"):
        assert np.allclose(theirs[col], ours.loc[theirs.index, col], atol=1e-6), col


def test_a_navsim_learned_agent_drives_as_the_builtin_with_the_same_weights(world: Path, tmp_path: Path):
    from centaur.train import EgoStatusMLP

    torch.manual_seed(0)
    model = EgoStatusMLP()
    folder = tmp_path / "ego"
    folder.mkdir()
    torch.save(model.state_dict(), folder / "model.pt")
    (folder / "config.json").write_text(json.dumps({"model": "ego_status_mlp", "model_config": {"hidden": 512}}))
    ours = _eval(world, tmp_path / "ours", "ego_status_mlp", "--agent-arg", f"checkpoint={folder}")
    # the NAVSIM-shaped file, run as a module from its folder (no PYTHONPATH): its weights are the
    # built-in's with NAVSIM's key names
    torch.save({f"model.{k}": v for k, v in model.state_dict().items()}, tmp_path / "w.pt")
    cwd = os.getcwd()
    os.chdir(AGENTS)
    try:
        theirs = _eval(world, tmp_path / "theirs", "ego_status_mlp_agent:EgoStatusMLPAgent",
                       "--agent-arg", f"checkpoint_path={tmp_path / 'w.pt'}", "--agent-arg", "hidden_layer_dim=512")
    finally:
        os.chdir(cwd)
    assert theirs["valid"].all()
    assert np.allclose(theirs["pdms"], ours.loc[theirs.index, "pdms"], atol=1e-6)


def test_agent_args_take_the_constructors_types_and_one_parser_refuses_bad_pairs():
    class A:
        def __init__(self, decel: float = 1.0, n: int = 3, strict: bool = False, name: str = "x",
                     either: str | float = 0.5, maybe: int | None = None, untyped=2.5) -> None:
            self.kw = dict(decel=decel, n=n, strict=strict, name=name, either=either, maybe=maybe, untyped=untyped)

    got = convert_agent_args(A, {"decel": "2.0", "n": "4", "strict": "true", "name": "7", "either": "0.1",
                                 "maybe": "5", "untyped": "1.5"})
    assert got == {"decel": 2.0, "n": 4, "strict": True, "name": "7", "either": "0.1", "maybe": 5, "untyped": 1.5}
    with pytest.raises(AgentError, match="n='four': expected int"):
        convert_agent_args(A, {"n": "four"}, "a")
    with pytest.raises(AgentError, match="strict='sure': expected bool"):
        convert_agent_args(A, {"strict": "sure"}, "a")
    assert parse_agent_args(["a=1", "b=x=y"]) == {"a": "1", "b": "x=y"}
    for bad, msg in ((["a"], "expected KEY=VALUE"), (["=1"], "expected KEY=VALUE"), (["a=1", "a=2"], "given twice")):
        with pytest.raises(ValueError, match=msg):
            parse_agent_args(bad)


def test_agent_files_and_modules_that_cannot_load_say_why(tmp_path: Path):
    with pytest.raises(AgentError, match="no such file"):
        load_agent(f"{tmp_path / 'nope.py'}:X")
    (tmp_path / "broken.py").write_text("import not_a_module_anywhere\n")
    with pytest.raises(AgentError, match="cannot import not_a_module_anywhere"):
        load_agent(f"{tmp_path / 'broken.py'}:X")
    with pytest.raises(AgentError, match="looked in the current folder"):
        load_agent("no_such_module_here:X")
    agent = load_agent(f"{AGENTS / 'constant_velocity_agent.py'}:ConstantVelocityAgent")
    assert agent.name() == "ConstantVelocityAgent" and agent.requires_scene is False


BROKEN = '''
import numpy as np
from navsafe.compat.navsim.agents.abstract_agent import AbstractAgent
from navsafe.compat.navsim.common.dataclasses import SensorConfig, Trajectory


class Unchanged(AbstractAgent):
    """A NAVSIM agent reading a name that does not exist: every token raises."""
    def name(self): return "unchanged"
    def initialize(self): pass
    def get_sensor_config(self): return SensorConfig.build_no_sensors()
    def compute_trajectory(self, agent_input):
        return agent_input.ego_statuses[-1].no_such_field


class Sometimes(Unchanged):
    """Invalid on every third token."""
    calls = 0
    def compute_trajectory(self, agent_input):
        Sometimes.calls += 1
        if Sometimes.calls % 3 == 0:
            return None
        return Trajectory(np.zeros((8, 3), dtype=np.float32))
'''


def test_eval_fails_loudly_when_tokens_are_invalid_and_json_says_so(world: Path, tmp_path: Path):
    path = tmp_path / "broken_agents.py"
    path.write_text(BROKEN)
    app = build_app()
    base = ["eval", "--data-root", str(world), "--filter", "navtest"]
    r = runner.invoke(app, [*base, "--agent", f"{path}:Unchanged", "--out", str(tmp_path / "a")])
    assert r.exit_code == 3, r.output
    assert "every token invalid" in r.output and "no_such_field" in r.output and "(e.g. token " in r.output
    # some invalid: above the default share fails, a looser --max-invalid passes, the results are there
    r = runner.invoke(app, [*base, "--agent", f"{path}:Sometimes", "--out", str(tmp_path / "b")])
    assert r.exit_code == 3 and "> --max-invalid 0.05" in r.output, r.output
    r = runner.invoke(app, [*base, "--agent", f"{path}:Sometimes", "--out", str(tmp_path / "c"), "--max-invalid", "0.5",
                            "--json"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.output)
    df = pd.read_parquet(tmp_path / "c" / "results.parquet")
    assert summary["n_tokens"] == len(df) and summary["n_invalid"] == int((~df["valid"]).sum()) > 0
    assert summary["invalid_reasons"][0]["example_token"] in set(df["token"]) and not summary["failed"]
    assert summary["means"]["PDMS"] == pytest.approx(df["pdms"].fillna(0).mean())
    assert "overall (navsafe micro)" in summary["per_category"] or "ordinary" in summary["per_category"]


def test_filter_by_split_name_reads_the_data_root_then_the_navsim_checkout(world: Path, tmp_path: Path, monkeypatch):
    import typer

    from navsafe.clikit import NAVSIM_FILTER_DIR, _filter_path

    class Ctx:
        params: dict = {}

    ctx = Ctx()
    ctx.params["data_root"] = world
    assert _filter_path(ctx, Path("navtest")) == world / "scene_filters" / "navtest.yaml"
    assert _filter_path(ctx, Path("navtest_all")) == world / "scene_filters" / "navtest_all.yaml"
    empty = tmp_path / "root"
    empty.mkdir()
    ctx.params["data_root"] = empty
    monkeypatch.delenv("NAVSIM_DEVKIT_ROOT", raising=False)
    with pytest.raises(typer.BadParameter, match="NAVSIM_DEVKIT_ROOT is not set"):
        _filter_path(ctx, Path("navtrain"))
    devkit = tmp_path / "navsim"
    (devkit / NAVSIM_FILTER_DIR).mkdir(parents=True)
    (devkit / NAVSIM_FILTER_DIR / "navtrain.yaml").write_text("frame_interval: 1\n")
    monkeypatch.setenv("NAVSIM_DEVKIT_ROOT", str(devkit))
    assert _filter_path(ctx, Path("navtrain")) == devkit / NAVSIM_FILTER_DIR / "navtrain.yaml"
    with pytest.raises(typer.BadParameter, match="nor a split of the data root"):
        _filter_path(ctx, Path("navwhat"))


COUNTING = '''
import numpy as np
from navsafe.compat.navsim.agents.abstract_agent import AbstractAgent
from navsafe.compat.navsim.common.dataclasses import SensorConfig, Trajectory

COUNTS = {"built": 0, "initialised": 0}


class Counting(AbstractAgent):
    def __init__(self):
        super().__init__()
        COUNTS["built"] += 1
    def name(self): return "counting"
    def initialize(self): COUNTS["initialised"] += 1
    def get_sensor_config(self): return SensorConfig.build_no_sensors()
    def compute_trajectory(self, agent_input):
        return Trajectory(np.zeros((8, 3), dtype=np.float32))
'''


def test_eval_with_one_worker_builds_and_initialises_the_agent_once(world: Path, tmp_path: Path):
    import sys

    path = tmp_path / "counting_agent.py"
    path.write_text(COUNTING)
    r = runner.invoke(build_app(), ["eval", "--agent", f"{path}:Counting", "--data-root", str(world), "--filter",
                                    "navtest", "--out", str(tmp_path / "run"), "--workers", "1"])
    assert r.exit_code == 0, r.output
    module = next(m for name, m in sys.modules.items() if name.startswith("navsafe_agent_counting_agent_"))
    assert module.COUNTS == {"built": 1, "initialised": 1}
