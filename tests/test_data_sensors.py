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
    if not REALFORMAT.exists():
        pytest.skip("shared realformat-sample missing")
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


def _reference_camera(w, h, K, rot, trans, ground, boxes):
    """The renderer as first written: every ground polygon and box face transformed, clipped and
    drawn on its own (the batched renderer must give the same pixels)."""
    import numpy as np
    from PIL import Image, ImageDraw

    from navsafe.world.camera import _fill, box_faces

    img = Image.new("RGB", (w, h), (150, 185, 225))
    draw = ImageDraw.Draw(img)
    _fill(draw, np.array([[0.6, -400, 0], [400, -400, 0], [400, 400, 0], [0.6, 400, 0]], dtype=float),
          rot, trans, K, (95, 110, 85))
    for poly in ground:
        _fill(draw, np.column_stack([poly.xy, np.zeros(len(poly.xy))]), rot, trans, K, poly.rgb)
    light = np.array([0.3, 0.5, 0.8]) / np.linalg.norm([0.3, 0.5, 0.8])
    faces = []
    for box in boxes:
        for face in box_faces(box):
            depth = float(np.mean(((face - trans) @ rot)[:, 2]))
            normal = np.cross(face[1] - face[0], face[2] - face[0])
            shade = 0.55 + 0.45 * abs(float(normal @ light)) / np.linalg.norm(normal)
            faces.append((depth, face, tuple(int(min(255, ch * shade)) for ch in box.rgb)))
    for _, face, rgb in sorted(faces, key=lambda f: -f[0]):
        _fill(draw, face, rot, trans, K, rgb)
    return np.asarray(img)


def test_batched_camera_renders_the_same_pixels_as_polygon_by_polygon():
    import numpy as np

    from navsafe.data.frame_builder import camera_calibration
    from navsafe.world.camera import Box3D, GroundPolygon, render_camera
    from navsafe.world.generate import build_world
    from navsafe.world.sensors_render import GroundScene

    net = build_world(0).networks["sg-one-north"]
    scene = GroundScene(net)
    cal = camera_calibration("CAM_F0", 384, 216)
    K, rot, trans = cal["cam_intrinsic"], cal["sensor2lidar_rotation"], cal["sensor2lidar_translation"]
    rng = np.random.default_rng(4)
    for _ in range(4):  # poses on the lanes, so that polygons cross the near plane and the image edges
        e = list(net.edges.values())[int(rng.integers(len(net.edges)))]
        k = int(rng.integers(len(e.xy) - 1))
        heading = float(np.arctan2(*(e.xy[k + 1] - e.xy[k])[::-1]))
        pose = np.array([*e.xy[k], heading])
        batch = scene.near(pose, 90.0)
        polys = [GroundPolygon(batch.xy[a:b], batch.rgb[i])
                 for i, (a, b) in enumerate(zip(batch.starts[:-1], batch.starts[1:]))]
        boxes = [Box3D((float(rng.uniform(-3, 40)), float(rng.uniform(-8, 8)), 0.8), (4.5, 1.9, 1.6),
                       float(rng.uniform(-3, 3)), (40, 70, 160)) for _ in range(6)]
        ref = _reference_camera(384, 216, K, rot, trans, polys, boxes)
        assert np.array_equal(render_camera(384, 216, K, rot, trans, batch, boxes), ref)
        assert np.array_equal(render_camera(384, 216, K, rot, trans, polys, boxes), ref)
