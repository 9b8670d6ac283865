import numpy as np
import pytest

from navsafe.agents import AgentError, load_agent
from navsafe.data.scene import AgentInput, Cameras, EgoStatus, Lidar, Trajectory


def _input(vx=4.0, vy=3.0):
    st = EgoStatus(np.zeros(3), np.array([vx, vy]), np.zeros(2), np.array([0, 1, 0, 0]))
    return AgentInput((st,), (Cameras(),), (Lidar(),))


def test_constant_velocity_poses():
    traj = load_agent("constant_velocity").compute_trajectory(_input())
    assert isinstance(traj, Trajectory)
    assert np.allclose(traj.poses[:, 0], 5.0 * 0.5 * np.arange(1, 9))
    assert np.allclose(traj.poses[:, 1:], 0.0)


def test_unknown_agent_suggests():
    with pytest.raises(AgentError, match="did you mean constant_velocity"):
        load_agent("constant_velocty")


def test_module_class_target_and_errors():
    agent = load_agent("navsafe.agents.baselines:ConstantVelocityAgent")
    assert agent.name() == "constant_velocity" and agent.requires_scene is False
    with pytest.raises(AgentError, match="cannot import module"):
        load_agent("no_such_module_xyz:Agent")
    with pytest.raises(AgentError, match="has no attribute"):
        load_agent("navsafe.agents.baselines:Nope")
    with pytest.raises(AgentError, match="lacks"):
        load_agent("builtins:dict")


def test_human_needs_scene():
    agent = load_agent("human")
    assert agent.requires_scene
    with pytest.raises(ValueError, match="needs the scene"):
        agent.compute_trajectory(_input())
