"""Sensor blobs: JPEG and PCD writer -> reader round trips and error messages."""

from pathlib import Path

import numpy as np
import pytest

from navsafe.data.sensors import SensorFormatError, read_image, read_pcd, write_image, write_pcd
from tests.conftest import REALFORMAT


def test_pcd_round_trip_is_exact(tmp_path: Path):
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(6, 500)).astype(np.float32)
    back = read_pcd(write_pcd(tmp_path / "a.pcd", pts))
    assert back.dtype == np.float32 and back.shape == (6, 500)
    assert np.array_equal(back, pts)
    header = (tmp_path / "a.pcd").read_bytes().split(b"DATA binary\n")[0].decode()
    keys = [ln.split()[0] for ln in header.splitlines() if ln and not ln.startswith("#")]
    assert keys == ["VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT", "POINTS"]
    assert "FIELDS x y z intensity ring lidar_info" in header


def test_pcd_of_the_real_format_sample():
    path = next((REALFORMAT / "sensor_blobs" / "test").glob("*/MergedPointCloud/151f80e488140255.pcd"))
    pts = read_pcd(path)
    assert pts.shape == (6, 112)
    assert np.allclose(pts[:, 0], [2.1099, 7.7664, -0.0, 26.7771, 31.0, 4.0], atol=1e-4)


def test_ascii_pcd(tmp_path: Path):
    p = tmp_path / "ascii.pcd"
    p.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\nHEIGHT 1\n"
                 "VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 6\n")
    assert np.array_equal(read_pcd(p), np.array([[1, 4], [2, 5], [3, 6]], dtype=np.float32))


def test_truncated_pcd_names_the_file(tmp_path: Path):
    good = write_pcd(tmp_path / "g.pcd", np.zeros((6, 10), dtype=np.float32))
    bad = tmp_path / "bad.pcd"
    bad.write_bytes(good.read_bytes()[:-7])
    with pytest.raises(SensorFormatError, match="bad.pcd.*truncated"):
        read_pcd(bad)


def test_jpeg_round_trip(tmp_path: Path):
    img = np.zeros((72, 128, 3), dtype=np.uint8)
    img[:, :64] = (200, 30, 30)
    back = read_image(write_image(tmp_path / "cam.jpg", img))
    assert back.shape == img.shape and back.dtype == np.uint8
    assert np.abs(back.astype(int) - img.astype(int)).mean() < 3  # lossy, but close


def test_bad_image_inputs(tmp_path: Path):
    with pytest.raises(ValueError, match="uint8"):
        write_image(tmp_path / "x.jpg", np.zeros((4, 4, 3), dtype=np.float32))
    (tmp_path / "broken.jpg").write_bytes(b"not a jpeg")
    with pytest.raises(SensorFormatError, match="broken.jpg"):
        read_image(tmp_path / "broken.jpg")
