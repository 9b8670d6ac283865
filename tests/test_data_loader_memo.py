"""The loader parses each log frame once: scenes and agent inputs equal those of a fresh loader."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from navsafe.data.loader import _MEMO_LOGS, SceneLoader
from navsafe.data.logs import write_log
from navsafe.data.scene import SensorConfig
from tests.conftest import straight_log_frames


def _root(tmp_path: Path, logs: int = 3) -> Path:
    for k in range(logs):
        name = f"log-{k}"
        write_log(tmp_path / "navsim_logs" / "test" / f"{name}.pkl",
                  straight_log_frames(log_name=name, n=18, speed_mps=4.0 + k, heading_rad=0.2 * k))
    (tmp_path / "sensor_blobs" / "test").mkdir(parents=True)
    return tmp_path


def _same_scene(a, b) -> None:
    assert a.metadata == b.metadata
    assert len(a.frames) == len(b.frames)
    for fa, fb in zip(a.frames, b.frames):
        assert fa.token == fb.token and fa.timestamp_us == fb.timestamp_us
        np.testing.assert_array_equal(fa.ego_status.ego_pose, fb.ego_status.ego_pose)
        np.testing.assert_array_equal(fa.annotations.boxes, fb.annotations.boxes)
        assert fa.annotations.track_tokens == fb.annotations.track_tokens


def test_scenes_and_inputs_equal_a_fresh_loaders_in_any_order(tmp_path):
    root = _root(tmp_path)
    warm = SceneLoader(root, "test", maps_root=tmp_path / "no-maps")
    tokens = warm.tokens()
    assert len(tokens) > 6
    order = tokens[::2] + tokens[1::2][::-1]  # out of log order, and back across logs
    for token in order:
        fresh = SceneLoader(root, "test", maps_root=tmp_path / "no-maps")
        _same_scene(warm.load(token, with_map=False), fresh.load(token, with_map=False))
        a, b = warm.agent_input(token), fresh.agent_input(token)
        for sa, sb in zip(a.ego_statuses, b.ego_statuses):
            np.testing.assert_array_equal(sa.ego_pose, sb.ego_pose)
            np.testing.assert_array_equal(sa.ego_velocity_mps, sb.ego_velocity_mps)
    assert len(warm._memo) <= _MEMO_LOGS  # bounded: the last logs used only


def test_neighbouring_tokens_share_parsed_frames(tmp_path):
    loader = SceneLoader(_root(tmp_path, logs=1), "test", maps_root=tmp_path / "no-maps")
    t0, t1 = loader.tokens()[:2]
    a, b = loader.load(t0, with_map=False), loader.load(t1, with_map=False)
    assert a.frames[1] is b.frames[0]  # parsed once


def test_sensor_frames_are_not_shared(tmp_path):
    loader = SceneLoader(_root(tmp_path, logs=1), "test", maps_root=tmp_path / "no-maps")
    t0, t1 = loader.tokens()[:2]
    wanting = SensorConfig(lidar_pc=[0])  # sensors depend on the frame's place in the window
    assert not loader._memo or all(not m[0] for m in loader._memo.values())
    try:
        loader.load(t0, sensor_config=wanting, with_map=False)
    except Exception:  # noqa: BLE001 - these hand-built logs have no sensor files; only the memo matters
        pass
    assert all(not frames for frames, _ in loader._memo.values())
    a, b = loader.load(t0, with_map=False), loader.load(t1, with_map=False)
    assert a.frames[1] is b.frames[0]
