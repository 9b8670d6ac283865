"""A small pinhole renderer for synthetic camera images (painter's algorithm with PIL).

Frames: scene geometry is given in the **ego frame** of the frame being rendered (x forward,
y left, z up, m); the camera calibration is NAVSIM's (``sensor2lidar_rotation`` columns are the
camera axes x right, y down, z forward expressed in the lidar frame, which is the ego frame in
our logs; ``cam_intrinsic`` in pixels). Polygons are clipped against the near plane.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

NEAR_M = 0.5


@dataclass(frozen=True)
class GroundPolygon:
    """A polygon on the ground (z = 0), ego frame: ``xy`` ``(k, 2)`` m, ``rgb`` colour."""

    xy: np.ndarray
    rgb: tuple[int, int, int]


@dataclass(frozen=True)
class Box3D:
    """An upright box, ego frame: center x, y, z (m), length, width, height (m), yaw (rad)."""

    center: tuple[float, float, float]
    size: tuple[float, float, float]
    yaw_rad: float
    rgb: tuple[int, int, int]


def _to_camera(points_ego: np.ndarray, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """``(n, 3)`` ego points -> camera frame (x right, y down, z forward)."""
    return (points_ego - translation) @ rotation


def _clip_near(poly_cam: np.ndarray) -> np.ndarray:
    """Sutherland-Hodgman clip of a camera-frame polygon ``(k, 3)`` to z >= NEAR_M.

    Vectorised over the edges (a ground polygon behind the camera can have hundreds of
    vertices): edge i from vertex a = p[i] to b = p[i + 1] emits a if it is in front, then the
    crossing ``a + t (b - a)`` if the edge crosses the plane, in that order, as the loop does."""
    z = poly_cam[:, 2]
    front = z >= NEAR_M
    if front.all():  # the usual cases, without any of it (same result)
        return poly_cam
    if not front.any():
        return np.zeros((0, 3))
    nxt = np.roll(poly_cam, -1, axis=0)
    crosses = front != np.roll(front, -1)
    with np.errstate(divide="ignore", invalid="ignore"):  # rows of edges that do not cross are dropped
        t = (NEAR_M - z) / (nxt[:, 2] - z)
        crossing = poly_cam + t[:, None] * (nxt - poly_cam)
    emitted = np.stack([front, crosses], axis=1).ravel()
    return np.stack([poly_cam, crossing], axis=1).reshape(-1, 3)[emitted]


def _project(poly_cam: np.ndarray, intrinsics: np.ndarray) -> list[tuple[float, float]]:
    uvw = poly_cam @ intrinsics.T
    uv = uvw[:, :2] / uvw[:, 2:3]
    return [tuple(p) for p in np.clip(uv, -1e5, 1e5).tolist()]


def box_faces(box: Box3D) -> list[np.ndarray]:
    """The 6 faces of a box as ``(4, 3)`` ego-frame polygons."""
    (cx, cy, cz), (length, width, height) = box.center, box.size
    c, s = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
    dx = np.array([length / 2, length / 2, -length / 2, -length / 2])
    dy = np.array([width / 2, -width / 2, -width / 2, width / 2])
    x = cx + c * dx - s * dy
    y = cy + s * dx + c * dy
    z0, z1 = cz - height / 2, cz + height / 2
    bottom = np.stack([x, y, np.full(4, z0)], 1)
    top = np.stack([x, y, np.full(4, z1)], 1)
    faces = [top, bottom[::-1]]
    for i in range(4):
        j = (i + 1) % 4
        faces.append(np.array([bottom[i], bottom[j], top[j], top[i]]))
    return faces


def render_camera(
    width_px: int,
    height_px: int,
    intrinsics: np.ndarray,
    sensor2lidar_rotation: np.ndarray,
    sensor2lidar_translation: np.ndarray,
    ground: Sequence[GroundPolygon] = (),
    boxes: Sequence[Box3D] = (),
    sky_rgb: tuple[int, int, int] = (150, 185, 225),
    ground_rgb: tuple[int, int, int] = (95, 110, 85),
    haze: tuple[tuple[float, float, float], float] | None = None,
) -> np.ndarray:
    """Render ``(height_px, width_px, 3)`` uint8: sky, ground plane, ground polygons in the given
    order (later on top), then box faces far to near with simple shading.

    ``haze`` = ``(rgb, visibility_m)``: fog or rain between the camera and what it sees, by
    Koschmieder's law: a surface at distance ``d`` keeps ``exp(-3 d / visibility)`` of its colour
    (5 % at the visibility) and takes the rest from ``rgb``; the sky is all haze. The ground's
    distance is per pixel (the ray's meeting with the ground plane), a box face's its mean depth."""
    from PIL import Image, ImageDraw

    rot = np.asarray(sensor2lidar_rotation, dtype=np.float64)
    trans = np.asarray(sensor2lidar_translation, dtype=np.float64)
    K = np.asarray(intrinsics, dtype=np.float64)
    img = Image.new("RGB", (width_px, height_px), sky_rgb)
    draw = ImageDraw.Draw(img)
    # ground plane: a big square around the camera
    plane = np.array([[0.6, -400, 0], [400, -400, 0], [400, 400, 0], [0.6, 400, 0]], dtype=np.float64)
    plane[:, :2] += 0.0
    _fill(draw, plane, rot, trans, K, ground_rgb)
    for poly in ground:
        pts = np.column_stack([poly.xy, np.zeros(len(poly.xy))])
        _fill(draw, pts, rot, trans, K, poly.rgb)
    haze_rgb, keep_of = None, None
    if haze is not None:
        haze_rgb = np.asarray(haze[0], dtype=np.float64)
        visibility = float(haze[1])

        def keep_of(dist):
            return np.exp(-3.0 * np.asarray(dist) / visibility)

        ground_dist = _ground_distance_m(width_px, height_px, K, rot, trans)
        keep = keep_of(ground_dist)[..., None]
        hazed = np.asarray(img, dtype=np.float64) * keep + haze_rgb * (1.0 - keep)
        img = Image.fromarray(np.clip(hazed, 0, 255).astype(np.uint8))
        draw = ImageDraw.Draw(img)
    faces = []
    light = np.array([0.3, 0.5, 0.8])
    light /= np.linalg.norm(light)
    for box in boxes:
        for face in box_faces(box):
            cam = _to_camera(face, rot, trans)
            depth = float(np.mean(cam[:, 2]))
            normal = np.cross(face[1] - face[0], face[2] - face[0])
            n = np.linalg.norm(normal)
            shade = 0.55 + 0.45 * abs(float(normal @ light)) / n if n > 0 else 1.0
            rgb = np.minimum(255.0, np.asarray(box.rgb, dtype=np.float64) * shade)
            if keep_of is not None:
                k = float(keep_of(max(depth, 0.0)))
                rgb = rgb * k + haze_rgb * (1.0 - k)
            faces.append((depth, face, tuple(int(ch) for ch in rgb)))
    for _, face, rgb in sorted(faces, key=lambda f: -f[0]):
        _fill(draw, face, rot, trans, K, rgb)
    return np.asarray(img)


def _ground_distance_m(width_px: int, height_px: int, K: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """``(H, W)`` distance (m) from the camera to where each pixel's ray meets the ground plane
    (z = 0 of the ego frame); ``inf`` at and above the horizon."""
    u, v = np.meshgrid(np.arange(width_px) + 0.5, np.arange(height_px) + 0.5)
    rays_cam = np.linalg.solve(K, np.stack([u.ravel(), v.ravel(), np.ones(u.size)]))
    rays = rot @ rays_cam  # ego frame
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(rays[2] < -1e-9, -trans[2] / rays[2], np.inf)
    return (t * np.linalg.norm(rays, axis=0)).reshape(height_px, width_px)


def _fill(draw, poly_ego: np.ndarray, rot, trans, K, rgb) -> None:
    cam = _clip_near(_to_camera(poly_ego, rot, trans))
    if len(cam) >= 3:
        draw.polygon(_project(cam, K), fill=tuple(int(c) for c in rgb))
