"""A small pinhole renderer for synthetic camera images (painter's algorithm with PIL).

Frames: scene geometry is given in the **ego frame** of the frame being rendered (x forward,
y left, z up, m); the camera calibration is NAVSIM's (``sensor2lidar_rotation`` columns are the
camera axes x right, y down, z forward expressed in the lidar frame, which is the ego frame in
our logs; ``cam_intrinsic`` in pixels). Polygons are clipped against the near plane.
"""

from __future__ import annotations

import functools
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


@dataclass(frozen=True)
class GroundBatch:
    """Ground polygons (z = 0) in one array, drawn in order: ``xy`` ``(N, 2)`` ego-frame vertices
    (m), polygon ``i`` is ``xy[starts[i]:starts[i + 1]]``, ``starts`` ``(P + 1,)``, ``rgb`` ``P``
    colours."""

    xy: np.ndarray
    starts: np.ndarray
    rgb: Sequence[tuple[int, int, int]]

    @staticmethod
    def of(polygons: Sequence[GroundPolygon]) -> GroundBatch:
        sizes = [len(p.xy) for p in polygons]
        xy = np.concatenate([np.asarray(p.xy, dtype=np.float64).reshape(-1, 2) for p in polygons]) if polygons \
            else np.zeros((0, 2))
        return GroundBatch(xy, np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64), [p.rgb for p in polygons])


#: corner indices of a box's 6 faces (corners 0-3 the bottom, 4-7 the top, in box_faces' order)
_FACE_CORNERS = np.array([[4, 5, 6, 7], [3, 2, 1, 0], [0, 1, 5, 4], [1, 2, 6, 5], [2, 3, 7, 6], [3, 0, 4, 7]])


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


def _project(poly_cam: np.ndarray, intrinsics: np.ndarray) -> list[float]:
    """Pixel coordinates of camera-frame vertices as PIL takes them, flat: ``[u0, v0, u1, v1, ...]``
    (the same points as a list of pairs, without a tuple per vertex: a clipped ground polygon can
    have thousands)."""
    uvw = poly_cam @ intrinsics.T
    uv = uvw[:, :2] / uvw[:, 2:3]
    return np.clip(uv, -1e5, 1e5).ravel().tolist()


def box_faces(box: Box3D) -> list[np.ndarray]:
    """The 6 faces of a box as ``(4, 3)`` ego-frame polygons: top, bottom, then the sides."""
    corners = _box_corners(box)
    return [corners[idx] for idx in _FACE_CORNERS]


def render_camera(
    width_px: int,
    height_px: int,
    intrinsics: np.ndarray,
    sensor2lidar_rotation: np.ndarray,
    sensor2lidar_translation: np.ndarray,
    ground: Sequence[GroundPolygon] | GroundBatch = (),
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
    _fill(draw, plane, rot, trans, K, ground_rgb)
    batch = ground if isinstance(ground, GroundBatch) else GroundBatch.of(list(ground))
    _fill_ground(draw, batch, rot, trans, K, width_px, height_px)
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
    if boxes:
        faces = np.concatenate([_box_corners(b)[_FACE_CORNERS] for b in boxes])  # (6 B, 4, 3) ego frame
        cams = _to_camera(faces.reshape(-1, 3), rot, trans).reshape(-1, 4, 3)
        depth = cams[:, :, 2].mean(axis=1)
        normal = np.cross(faces[:, 1] - faces[:, 0], faces[:, 2] - faces[:, 0])
        n = np.linalg.norm(normal, axis=1)
        light = np.array([0.3, 0.5, 0.8])
        light /= np.linalg.norm(light)
        with np.errstate(divide="ignore", invalid="ignore"):
            shade = np.where(n > 0, 0.55 + 0.45 * np.abs(normal @ light) / n, 1.0)
        rgb = np.minimum(255.0, np.repeat(np.array([b.rgb for b in boxes], dtype=np.float64), 6, axis=0) * shade[:, None])
        if keep_of is not None:
            k = keep_of(np.maximum(depth, 0.0))[:, None]
            rgb = rgb * k + haze_rgb * (1.0 - k)
        colours = [tuple(c) for c in rgb.astype(np.int64).tolist()]
        in_front = cams[:, :, 2].min(axis=1) >= NEAR_M
        with np.errstate(divide="ignore", invalid="ignore"):
            uvw = cams @ K.T
            flat = np.clip(uvw[:, :, :2] / uvw[:, :, 2:3], -1e5, 1e5).reshape(len(cams), 8).tolist()
        for i in np.argsort(-depth, kind="stable").tolist():
            if in_front[i]:
                draw.polygon(flat[i], fill=colours[i])
                continue
            cam = _clip_near(cams[i])
            if len(cam) >= 3:
                draw.polygon(_project(cam, K), fill=colours[i])
    return np.asarray(img)


def _box_corners(box: Box3D) -> np.ndarray:
    """``(8, 3)`` ego-frame corners: the bottom's 4 (front left, front right, rear right, rear
    left), then the top's in the same order (the vertices of :func:`box_faces`)."""
    (cx, cy, cz), (length, width, height) = box.center, box.size
    c, s = np.cos(box.yaw_rad), np.sin(box.yaw_rad)
    dx = np.array([length / 2, length / 2, -length / 2, -length / 2])
    dy = np.array([width / 2, -width / 2, -width / 2, width / 2])
    x = cx + c * dx - s * dy
    y = cy + s * dx + c * dy
    return np.concatenate([np.stack([x, y, np.full(4, cz - height / 2)], 1),
                           np.stack([x, y, np.full(4, cz + height / 2)], 1)])


def _fill_ground(draw, batch: GroundBatch, rot, trans, K, width_px: int, height_px: int) -> None:
    """Draw ``batch``'s polygons in order: one transform and projection for every vertex, the near
    clip only for polygons that cross the near plane, none drawn that lies wholly behind the camera
    or wholly outside the image (PIL would draw nothing of those)."""
    if len(batch.starts) < 2:
        return
    cam = _to_camera(np.column_stack([batch.xy, np.zeros(len(batch.xy))]), rot, trans)
    heads = batch.starts[:-1]
    z = cam[:, 2]
    zmin, zmax = np.minimum.reduceat(z, heads), np.maximum.reduceat(z, heads)
    with np.errstate(divide="ignore", invalid="ignore"):
        uvw = cam @ K.T
        uv = np.clip(uvw[:, :2] / uvw[:, 2:3], -1e5, 1e5)
    umin, umax = np.minimum.reduceat(uv[:, 0], heads), np.maximum.reduceat(uv[:, 0], heads)
    vmin, vmax = np.minimum.reduceat(uv[:, 1], heads), np.maximum.reduceat(uv[:, 1], heads)
    in_front = zmin >= NEAR_M
    outside = in_front & ((umax < 0) | (umin > width_px) | (vmax < 0) | (vmin > height_px))
    flat = uv.ravel().tolist()
    for i in np.flatnonzero((zmax >= NEAR_M) & ~outside):
        a, b = int(batch.starts[i]), int(batch.starts[i + 1])
        rgb = tuple(int(c) for c in batch.rgb[i])
        if in_front[i]:
            if b - a >= 3:
                draw.polygon(flat[2 * a:2 * b], fill=rgb)
        else:
            clipped = _clip_near(cam[a:b])
            if len(clipped) >= 3:
                draw.polygon(_project(clipped, K), fill=rgb)


def _ground_distance_m(width_px: int, height_px: int, K: np.ndarray, rot: np.ndarray, trans: np.ndarray) -> np.ndarray:
    """``(H, W)`` distance (m) from the camera to where each pixel's ray meets the ground plane
    (z = 0 of the ego frame); ``inf`` at and above the horizon. Read-only: a camera's calibration is
    the same in every frame, so the last few are remembered."""
    return _ground_distance_of(width_px, height_px, *(np.ascontiguousarray(a, dtype=np.float64).tobytes()
                                                      for a in (K, rot, trans)))


@functools.lru_cache(maxsize=8)
def _ground_distance_of(width_px: int, height_px: int, k_bytes: bytes, rot_bytes: bytes, trans_bytes: bytes) -> np.ndarray:
    K, rot = np.frombuffer(k_bytes).reshape(3, 3), np.frombuffer(rot_bytes).reshape(3, 3)
    trans = np.frombuffer(trans_bytes)
    out = _ground_distance_computed(width_px, height_px, K, rot, trans)
    out.flags.writeable = False
    return out


def _ground_distance_computed(width_px: int, height_px: int, K: np.ndarray, rot: np.ndarray,
                              trans: np.ndarray) -> np.ndarray:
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
