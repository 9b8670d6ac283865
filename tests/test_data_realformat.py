"""The shared real-format sample, read through our loader, must give what NAVSIM's readers gave."""

import json

import numpy as np
import pytest

from navsafe.data.loader import SceneLoader
from navsafe.data.scene import SensorConfig
from navsafe.data.scene_filter import SceneFilter, read_scene_filter
from tests.conftest import REALFORMAT

EXPECTED = json.loads((REALFORMAT / "expected" / "real_reader_outputs.json").read_text()) if REALFORMAT.is_dir() else {}
SENSORS = SensorConfig(cam_f0=True, lidar_pc=True)


@pytest.fixture(scope="module")
def loader():
    if not EXPECTED:
        pytest.skip("shared realformat-sample missing")
    return SceneLoader(REALFORMAT, "test", read_scene_filter(REALFORMAT / "scene_filter" / "realformat_sample.yaml"))


def test_selected_tokens(loader):
    f = EXPECTED["filter"]
    assert loader.tokens() == f["selected_tokens"]
    frames = loader._log_frames[loader.log_of(loader.tokens()[0])]
    assert [next(i for i, fr in enumerate(frames) if fr["token"] == t) for t in loader.tokens()] == f["selected_frame_idx"]
    assert len(read_scene_filter(REALFORMAT / "scene_filter" / "realformat_sample.yaml").tokens) == f["yaml_tokens"]


@pytest.mark.parametrize(
    ("key", "scene_filter"),
    [
        ("navtest_like_without_token_list", SceneFilter(frame_interval=1)),
        ("default_filter_4+10_interval_14", SceneFilter()),
        ("has_route_false_interval_1", SceneFilter(frame_interval=1, has_route=False)),
    ],
)
def test_filter_variants(key, scene_filter):
    if not REALFORMAT.exists():
        pytest.skip("shared realformat-sample missing")
    assert len(SceneLoader(REALFORMAT, "test", scene_filter)) == EXPECTED["filter"][key]


def test_scenes_match_navsim(loader):
    for token in loader.tokens():
        exp = EXPECTED["scenes"][token]
        scene = loader.load(token, sensor_config=SENSORS, with_map=False)
        md = scene.metadata
        assert {k: getattr(md, k) for k in exp["metadata"]} == exp["metadata"]
        assert len(scene.frames) == exp["num_frames"]
        fut = scene.get_future_trajectory(8)
        assert (fut.sampling.num_poses, fut.sampling.interval_s) == tuple(exp["future_sampling"])
        assert np.allclose(fut.poses, exp["future_trajectory_8x0.5s"], atol=2e-6)
        assert np.allclose(scene.get_history_trajectory().poses, exp["history_trajectory"], atol=2e-6)
        assert np.allclose(scene.current_frame.ego_status.ego_pose[:2], exp["current_global_ego_pose"][:2], atol=1e-4)
        assert abs(scene.current_frame.ego_status.ego_pose[2] - exp["current_global_ego_pose"][2]) < 1e-4
        assert scene.current_frame.timestamp_us == exp["current_timestamp"]
        assert list(scene.current_frame.roadblock_ids) == exp["route_roadblock_ids"]
        anns = scene.current_frame.annotations
        assert len(anns) == exp["num_annotations_current"] and list(anns.names) == exp["annotation_names_current"]

        agent_input = loader.agent_input(token, SENSORS)
        for got, want in zip(agent_input.ego_statuses, exp["agent_input_ego_statuses"]):
            assert np.allclose(got.ego_pose, want["ego_pose"], atol=2e-6)
            assert np.allclose(got.ego_velocity_mps, want["ego_velocity"], atol=2e-6)
            assert np.allclose(got.ego_acceleration_mps2, want["ego_acceleration"], atol=2e-6)
            assert list(got.driving_command) == want["driving_command"]
        assert [list(c["CAM_F0"].image.shape) for c in agent_input.cameras] == exp["cam_f0_image_shape"]
        assert (agent_input.cameras[-1]["CAM_L0"].image is None) == exp["cam_l0_image_is_none"]
        assert [list(lidar.points.shape) for lidar in agent_input.lidars] == exp["lidar_shape"]
        assert np.allclose(agent_input.lidars[-1].points[:, 0], exp["lidar_first_point_current"], atol=1e-4)


def test_human_trajectory_equals_scene_future(loader):
    token = loader.tokens()[0]
    assert np.array_equal(loader.human_trajectory(token).poses, loader.load(token, with_map=False).get_future_trajectory(8).poses)


def test_no_sensors_loaded_unless_asked(loader):
    ai = loader.agent_input(loader.tokens()[0])
    assert all(c["CAM_F0"].image is None for c in ai.cameras) and all(lidar.points is None for lidar in ai.lidars)
