"""Synthetic sensors for the embedded world: CAM_F0 images (pinhole renderer) and merged lidar.

Everything is rendered from the ego frame of the key frame; deterministic for a seed.
"""

from __future__ import annotations

import math

import numpy as np
import shapely
import shapely.ops

from navsafe.data.frame_builder import camera_calibration
from navsafe.geometry import global_to_ego
from navsafe.world.camera import Box3D, GroundBatch, render_camera
from navsafe.world.network import RoadNetwork

CLASS_RGB = {
    "vehicle": (40, 70, 160), "pedestrian": (200, 40, 40), "bicycle": (120, 60, 170),
    "traffic_cone": (255, 120, 0), "barrier": (230, 200, 40), "czone_sign": (255, 140, 0),
    "generic_object": (120, 120, 120), "ego": (255, 180, 0),
}
#: the distance from the lidar (rear axle) to an object's centre beyond the gap from the ego's
#: front bumper to the object's rear (m): the ego's front overhang and half a car
SIGHT_SLACK_M = 6.0
LIGHT_RGB = {"green": (40, 220, 60), "yellow": (250, 200, 20), "red": (230, 30, 30)}


class GroundScene:
    """Ground polygons of a network (global frame), precomputed once per map."""

    def __init__(self, net: RoadNetwork) -> None:
        polys: list[tuple[np.ndarray, tuple[int, int, int], int]] = []  # (xy, rgb, layer order)
        for e in net.edges.values():
            line = shapely.LineString(e.xy)
            width = net.params["lane_width_m"]
            road = line.buffer(width / 2 + 0.05, cap_style="flat")
            for g in getattr(road, "geoms", [road]):
                polys.append((np.asarray(g.exterior.coords)[:, :2], (70, 70, 75), 0))
            if e.kind == "lane" and e.left_id is not None and e.length_m > 6:
                # dashed divider on the left edge of the lane
                left = shapely.LineString(e.xy).offset_curve(width / 2)
                for start in np.arange(0.0, left.length - 3.0, 9.0):
                    seg = shapely.ops.substring(left, start, start + 3.0)
                    strip = seg.buffer(0.08, cap_style="flat")
                    if not strip.is_empty and strip.geom_type == "Polygon":
                        polys.append((np.asarray(strip.exterior.coords)[:, :2], (235, 235, 235), 2))
        for cw in net.crosswalks:
            poly = shapely.Polygon(cw)
            polys.append((np.asarray(poly.exterior.coords)[:, :2], (200, 200, 200), 1))
        for path in net.walk_paths:
            strip = shapely.LineString(path).buffer(1.4, cap_style="flat")
            polys.append((np.asarray(strip.exterior.coords)[:, :2], (150, 150, 140), 0))
        polys.sort(key=lambda p: p[2])
        self.polys = polys
        # every vertex in one array, for one transform per frame (see ``near``)
        sizes = np.array([len(p[0]) for p in polys], dtype=np.int64)
        self._xy = np.concatenate([p[0] for p in polys]) if polys else np.zeros((0, 2))
        self._poly_of_vertex = np.repeat(np.arange(len(polys)), sizes)
        self._sizes = sizes
        self._rgb = [p[1] for p in polys]
        self.centers = np.array([p[0].mean(axis=0) for p in polys]) if polys else np.zeros((0, 2))
        self.radii = np.array([np.max(np.hypot(*(p[0] - p[0].mean(axis=0)).T)) for p in polys]) if polys else np.zeros(0)


    def near(self, pose_global: np.ndarray, radius_m: float) -> GroundBatch:
        """The polygons reaching within ``radius_m`` of ``pose_global`` (x, y, heading), in that
        pose's frame, in drawing order."""
        keep = np.hypot(*(self.centers - pose_global[:2]).T) - self.radii < radius_m
        xy = self._xy[keep[self._poly_of_vertex]] - pose_global[:2]
        c, s = math.cos(pose_global[2]), math.sin(pose_global[2])
        local = np.column_stack([c * xy[:, 0] + s * xy[:, 1], -s * xy[:, 0] + c * xy[:, 1]])
        starts = np.concatenate([[0], np.cumsum(self._sizes[keep])]).astype(np.int64)
        return GroundBatch(local, starts, [rgb for rgb, k in zip(self._rgb, keep) if k])


def render_front_camera(ground: GroundScene, ego_pose_global: np.ndarray, boxes: list[tuple[str, np.ndarray]],
                        lights: list[tuple[np.ndarray, str]], size_px: tuple[int, int], weather: dict) -> np.ndarray:
    """``(H, W, 3)`` uint8 CAM_F0 image.

    Args:
        boxes: ``(class, (7,) x, y, z, l, w, h, yaw global)``.
        lights: ``(xy global, state)`` traffic-light heads to draw on poles.
        weather: ``{"fog": 0..1, "rain": 0..1, "night": 0..1}`` degradations, and optionally
            ``visibility_m``: haze by distance (see :func:`render_camera`), nothing drawn beyond.
    """
    w, h = size_px
    cal = camera_calibration("CAM_F0", w, h)
    gpolys = ground.near(ego_pose_global, 90.0)
    boxes3d = []
    visibility = float(weather.get("visibility_m", math.inf))
    night = float(weather.get("night", 0.0))
    # fog and rain: the haze takes the colour of the sky's light (dark at night); contrast falls
    # to 5 % at the visibility (the old whole-image veil only where no visibility is given)
    haze = ((200.0 * (1.0 - 0.85 * night),) * 3, visibility) if math.isfinite(visibility) else None
    for cls, b in boxes:
        local = global_to_ego(b[[0, 1, 6]], ego_pose_global)
        dist = float(np.hypot(local[0], local[1]))
        if local[0] < -5 or dist > 90 or dist > visibility + SIGHT_SLACK_M + 10.0:
            continue
        boxes3d.append(Box3D((local[0], local[1], b[5] / 2), (b[3], b[4], b[5]), local[2], CLASS_RGB.get(cls, (128, 128, 128))))
    for xy, state in lights:
        local = global_to_ego(np.array([xy[0], xy[1], 0.0]), ego_pose_global)
        if local[0] < 2 or local[0] > 80:
            continue
        boxes3d.append(Box3D((local[0], local[1], 2.5), (0.15, 0.15, 5.0), 0.0, (60, 60, 60)))
        boxes3d.append(Box3D((local[0], local[1], 5.3), (0.4, 0.4, 0.9), 0.0, LIGHT_RGB[state]))
    sky = tuple(int(c * (1 - 0.85 * night)) for c in (150, 185, 225))
    img = render_camera(w, h, cal["cam_intrinsic"], cal["sensor2lidar_rotation"], cal["sensor2lidar_translation"],
                        gpolys, boxes3d, sky_rgb=sky, ground_rgb=(95, 110, 85), haze=haze)
    if not (night > 0 or float(weather.get("fog", 0.0)) > 0 or float(weather.get("rain", 0.0)) > 0):
        return img  # clear weather: nothing to degrade
    img = img.astype(np.float32)
    img *= 1.0 - 0.7 * night
    fog = float(weather.get("fog", 0.0))
    if fog > 0 and haze is None:
        rows = np.linspace(1.0, 0.0, h)[:, None, None]
        alpha = np.clip(fog * (1.0 - 0.6 * rows), 0, 1)
        img = img * (1 - alpha) + 200.0 * alpha
    rain = float(weather.get("rain", 0.0))
    if rain > 0:
        rng = np.random.default_rng(int(abs(ego_pose_global[0] * 1000 + ego_pose_global[1])) % (2**32))
        n = int(rain * w * h / 150)
        xs, ys = rng.integers(0, w, n), rng.integers(0, h - 6, n)
        for dy in range(6):
            img[ys + dy, np.clip(xs + dy // 3, 0, w - 1)] = 0.6 * img[ys + dy, np.clip(xs + dy // 3, 0, w - 1)] + 0.4 * 220
    return np.clip(img, 0, 255).astype(np.uint8)


def render_lidar(ego_pose_global: np.ndarray, boxes: list[tuple[str, np.ndarray]], rng: np.random.Generator,
                 weather: dict, n_ground: int = 600) -> np.ndarray:
    """``(6, n)`` float32 merged point cloud (x, y, z, intensity, ring, lidar_info), ego frame."""
    pts = []
    # ground rings
    r = rng.uniform(3.0, 40.0, n_ground)
    a = rng.uniform(-np.pi, np.pi, n_ground)
    pts.append(np.column_stack([r * np.cos(a), r * np.sin(a), np.zeros(n_ground), rng.uniform(5, 20, n_ground)]))
    visibility = float(weather.get("visibility_m", math.inf))
    for _, b in boxes:
        local = global_to_ego(b[[0, 1, 6]], ego_pose_global)
        dist = float(np.hypot(local[0], local[1]))
        if dist > 60 or dist > visibility + SIGHT_SLACK_M:  # fog and heavy rain scatter the beam
            continue
        n = int(np.clip(400 / max(dist, 4.0) ** 1.2 * b[3] * b[5], 4, 200))
        u = rng.uniform(-0.5, 0.5, (n, 3)) * np.array([b[3], b[4], b[5]])
        side = rng.integers(0, 2, n)  # project onto the x or y faces
        u[side == 0, 0] = np.sign(u[side == 0, 0]) * b[3] / 2
        u[side == 1, 1] = np.sign(u[side == 1, 1]) * b[4] / 2
        c, s = np.cos(local[2]), np.sin(local[2])
        x = local[0] + c * u[:, 0] - s * u[:, 1]
        y = local[1] + s * u[:, 0] + c * u[:, 1]
        pts.append(np.column_stack([x, y, u[:, 2] + b[5] / 2, rng.uniform(20, 80, n)]))
    cloud = np.vstack(pts)
    drop = float(weather.get("rain", 0.0)) * 0.4 + float(weather.get("fog", 0.0)) * 0.3
    if drop > 0:
        cloud = cloud[rng.uniform(size=len(cloud)) > drop]
        noise = rng.normal(0, 0.05 + 0.2 * drop, cloud[:, :3].shape)
        cloud[:, :3] += noise
    ring = np.clip((np.degrees(np.arctan2(cloud[:, 2] - 1.8, np.hypot(cloud[:, 0], cloud[:, 1]))) + 25) / 0.4, 0, 63)
    lidar_id = np.full(len(cloud), 0.0)
    return np.vstack([cloud[:, 0], cloud[:, 1], cloud[:, 2], cloud[:, 3], np.round(ring), lidar_id]).astype(np.float32)
