"""NAVSIM v2's synthetic-scene pickles (Scene.save_to_disk) read into the synthetic split: a scene NAVSIM itself
wrote (tests/fixtures/navsim_synthetic_scene, SOURCE in its maker) comes back as NAVSIM holds it."""

from __future__ import annotations

import io
import json
import pickle
import shutil
from pathlib import Path

import numpy as np
import pytest

from navsafe.data.loader import SceneLoader
from navsafe.data.logs import LogFormatError, RestrictedUnpickler
from navsafe.data.scene_filter import SceneFilter
from navsafe.data.synthetic_scenes import import_synthetic_scenes, read_synthetic_scene

FIXTURE = Path(__file__).parent / "fixtures" / "navsim_synthetic_scene"


def test_a_scene_navsim_wrote_reads_back_as_navsim_holds_it(tmp_path):
    expected = json.loads((FIXTURE / "expected.json").read_text())
    tokens = import_synthetic_scenes(FIXTURE, tmp_path)
    assert tokens == [expected["initial_token"]]
    loader = SceneLoader(tmp_path, "synthetic", SceneFilter(frame_interval=1), maps_root=tmp_path)
    assert loader.tokens() == tokens
    scene = loader.load(tokens[0], with_map=False)
    assert scene.metadata.log_name == expected["scene_token"] and scene.metadata.map_name == expected["map_name"]
    assert len(scene.frames) == len(expected["frames"]) == 14
    for frame, want in zip(scene.frames, expected["frames"], strict=True):
        assert frame.token == want["token"] and frame.timestamp_us == want["timestamp"]
        np.testing.assert_allclose(frame.ego_status.ego_pose, want["ego_pose"], atol=1e-9)
        np.testing.assert_allclose(frame.annotations.boxes.reshape(-1, 7), np.asarray(want["boxes"]).reshape(-1, 7))
        assert list(frame.annotations.track_tokens) == want["track_tokens"]
        assert [list(t) for t in frame.traffic_lights] == want["traffic_lights"]


def test_a_bad_scene_is_refused_whole(tmp_path):
    src = tmp_path / "scenes"
    src.mkdir()
    good = next(FIXTURE.glob("*.pkl"))
    shutil.copy(good, src / good.name)
    doc = RestrictedUnpickler(io.BytesIO(good.read_bytes())).load()
    doc["frames"][2]["ego_status"]["ego_pose"] = np.array([np.nan, 0.0, 0.0])
    with open(src / "broken.pkl", "wb") as fh:
        pickle.dump(doc, fh)
    with pytest.raises(LogFormatError, match=r"broken\.pkl: frame 2 .*ego_pose"):
        import_synthetic_scenes(src, tmp_path / "root")
    assert not (tmp_path / "root").exists()  # nothing written
    (src / "broken.pkl").write_bytes(b"cos\nsystem\n(S'echo hi'\ntR.")
    with pytest.raises(LogFormatError, match="refusing to load global"):
        read_synthetic_scene(src / "broken.pkl")


def test_a_scene_token_that_is_not_a_plain_file_name_is_refused(tmp_path):
    src = tmp_path / "scenes"
    src.mkdir()
    good = next(FIXTURE.glob("*.pkl"))
    doc = RestrictedUnpickler(io.BytesIO(good.read_bytes())).load()
    for name in ("../escape", "<b>x</b>", ".hidden"):
        doc["scene_metadata"]["scene_token"] = name
        with open(src / "s.pkl", "wb") as fh:
            pickle.dump(doc, fh)
        with pytest.raises(LogFormatError, match="not a plain file name"):
            import_synthetic_scenes(src, tmp_path / "root")
        assert not (tmp_path / "root").exists()
