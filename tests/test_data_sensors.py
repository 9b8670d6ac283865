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


def test_fog_hides_objects_beyond_the_visibility_from_camera_and_lidar():
    """With ``visibility_m`` in the weather a car's camera contrast falls with distance (5 % at the
    visibility) and the lidar returns no point of it beyond; without, both see it at 50 m."""
    import numpy as np

    from navsafe.world.generate import build_world
    from navsafe.world.sensors_render import GroundScene, render_front_camera, render_lidar

    net = build_world(0).networks["us-ma-boston"]
    ground = GroundScene(net)
    ego = np.array([0.0, 0.0, 0.0])
    car = ("vehicle", np.array([50.0, 0.0, 0.8, 4.6, 1.9, 1.6, 0.0]))
    fog = {"fog": 0.8, "visibility_m": 30.0}
    clear_pts = render_lidar(ego, [car], np.random.default_rng(0), {})
    fog_pts = render_lidar(ego, [car], np.random.default_rng(0), fog)
    assert (np.abs(clear_pts[0] - 50.0) < 3).sum() > 3 and (np.abs(fog_pts[0] - 50.0) < 3).sum() == 0
    near_pts = render_lidar(ego, [("vehicle", np.array([25.0, 0.0, 0.8, 4.6, 1.9, 1.6, 0.0]))],
                            np.random.default_rng(0), fog)
    assert (np.abs(near_pts[0] - 25.0) < 3).sum() > 3

    def car_contrast(x: float, weather: dict) -> float:
        box = ("vehicle", np.array([x, 0.0, 0.8, 4.6, 1.9, 1.6, 0.0]))
        with_car = render_front_camera(ground, ego, [box], [], (256, 144), weather).astype(float)
        without = render_front_camera(ground, ego, [], [], (256, 144), weather).astype(float)
        return float(np.abs(with_car - without).max())

    assert car_contrast(20.0, fog) > 3 * car_contrast(40.0, fog)
    assert car_contrast(40.0, {"fog": 0.8}) > 3 * car_contrast(40.0, fog)
