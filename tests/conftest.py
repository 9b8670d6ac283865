"""Shared test fixtures. Tests read ../shared/ (beside the repository) and never the network."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared"
REALFORMAT = SHARED / "realformat-sample"
NAVSAFE_SPLIT = SHARED / "navsafe-split"
PARITY_CASES = SHARED / "pdms-parity" / "cases"
REALFORMAT_EXPECTED: dict = (
    json.loads((REALFORMAT / "expected" / "real_reader_outputs.json").read_text()) if REALFORMAT.is_dir() else {}
)
"""What NAVSIM's and nuplan-devkit's readers returned on the real-format sample (empty if absent)."""
REALFORMAT_LOCAL_ORIGIN = np.array([589700.0, 4473400.0])  # README: local coordinates are metres from this UTM point


@pytest.fixture
def realformat_root(tmp_path: Path) -> Path:
    """A writable copy of the shared real-format sample (map readers may not write to shared/)."""
    import shutil

    if not REALFORMAT.is_dir():
        pytest.skip(f"{REALFORMAT} not present")
    dst = tmp_path / "realformat"
    shutil.copytree(REALFORMAT, dst)
    return dst


@pytest.fixture(scope="module")
def realformat_loader(tmp_path_factory):
    """A SceneLoader over a writable copy of the real-format sample, with its own scene filter."""
    import shutil

    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter

    if not REALFORMAT_EXPECTED:
        pytest.skip("shared realformat-sample missing")
    root = tmp_path_factory.mktemp("rf") / "realformat"
    shutil.copytree(REALFORMAT, root)
    return SceneLoader(root, "test", read_scene_filter(root / "scene_filter" / "realformat_sample.yaml"))


def straight_log_frames(log_name: str = "log-a", n: int = 20, speed_mps: float = 5.0, heading_rad: float = 0.3,
                        empty_route_at: tuple[int, ...] = (), origin=(100.0, 200.0)) -> list[dict]:
    """Hand-built frames: the ego drives straight at constant speed; one vehicle ahead."""
    from navsafe.data.frame_builder import build_frame

    frames = []
    c, s = np.cos(heading_rad), np.sin(heading_rad)
    for i in range(n):
        d = speed_mps * 0.5 * i
        pose = np.array([origin[0] + c * d, origin[1] + s * d, heading_rad])
        lead = np.array([[pose[0] + 15 * c, pose[1] + 15 * s, 0.8, 4.5, 1.9, 1.6, heading_rad]])
        frames.append(
            build_frame(
                token=f"{log_name}-{i:04d}".replace("-", "")[:16].ljust(16, "0"),
                timestamp_us=1_600_000_000_000_000 + 500_000 * i, log_name=log_name, log_token="lt",
                scene_token="st", scene_name="sn", map_location="us-nv-las-vegas-strip", frame_idx=i,
                ego_pose_global=pose, ego_velocity_mps=(speed_mps, 0.0), ego_acceleration_mps2=(0.0, 0.0),
                driving_command=1, roadblock_ids=[] if i in empty_route_at else ["1", "2"],
                traffic_lights=[(7, False)], boxes_global=lead, box_names=["vehicle"],
                box_velocities_global=np.array([[speed_mps * c, speed_mps * s]]), track_tokens=["trk0"],
            )
        )
    # unique tokens per frame
    for i, f in enumerate(frames):
        f["token"] = f"{abs(hash((log_name, i))) % 16**16:016x}"
    return frames
