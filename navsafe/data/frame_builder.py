"""Build OpenScene frame dicts (spec §1.1) from ego poses and boxes, for writers of logs.

The embedded world and every fixture write their logs through :func:`build_frame`, so the dicts
carry every key the real OpenScene writer emits (the ones NAVSIM reads and the ones it ignores)
in the same types: numpy arrays for vectors, lists for ``roadblock_ids`` / ``traffic_lights`` /
tokens, all 8 camera entries even when only some images exist.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from navsafe.data.scene import CAMERA_NAMES, LIDAR_NAME
from navsafe.errors import NavsafeError
from navsafe.geometry import global_to_ego, wrap_angle, yaw_to_quaternion

#: Default calibration of the 8 cameras (sensor -> lidar; lidar = ego here): forward-looking
#: CAM_F0 2 m ahead of the rear axle, 1.55 m up; others rotated about z by their yaw.
CAMERA_YAWS_RAD: dict[str, float] = {
    "CAM_F0": 0.0, "CAM_L0": np.pi / 3, "CAM_L1": 2 * np.pi / 3, "CAM_L2": np.pi / 2,
    "CAM_R0": -np.pi / 3, "CAM_R1": -2 * np.pi / 3, "CAM_R2": -np.pi / 2, "CAM_B0": np.pi,
}


def camera_calibration(name: str, width_px: int = 1920, height_px: int = 1080,
                       focal_px: float | None = None) -> dict[str, np.ndarray]:
    """Pinhole calibration dict of one camera (x right, y down, z forward in the camera frame)."""
    yaw = CAMERA_YAWS_RAD[name]
    c, s = np.cos(yaw), np.sin(yaw)
    # camera axes in the lidar frame: z_cam = forward(yaw), x_cam = right, y_cam = down
    forward, right, down = np.array([c, s, 0.0]), np.array([s, -c, 0.0]), np.array([0.0, 0.0, -1.0])
    rotation = np.stack([right, down, forward], axis=1)
    f = focal_px if focal_px is not None else 0.8 * width_px
    return {
        "sensor2lidar_rotation": rotation,
        "sensor2lidar_translation": np.array([2.0 * c, 2.0 * s, 1.55]) if name == "CAM_F0" else np.array([c, s, 1.55]),
        "cam_intrinsic": np.array([[f, 0.0, width_px / 2], [0.0, f, height_px / 2], [0.0, 0.0, 1.0]]),
        "distortion": np.zeros(5),
    }


def build_frame(
    *,
    token: str,
    timestamp_us: int,
    log_name: str,
    log_token: str,
    scene_token: str,
    scene_name: str,
    map_location: str,
    frame_idx: int,
    ego_pose_global: np.ndarray,
    ego_velocity_mps: Sequence[float],
    ego_acceleration_mps2: Sequence[float],
    driving_command: int,
    roadblock_ids: Sequence[str],
    traffic_lights: Sequence[tuple[int, bool]],
    boxes_global: np.ndarray | None = None,
    box_names: Sequence[str] = (),
    box_velocities_global: np.ndarray | None = None,
    track_tokens: Sequence[str] = (),
    instance_tokens: Sequence[str] | None = None,
    sample_prev: str | None = None,
    sample_next: str | None = None,
    camera_sizes: Mapping[str, tuple[int, int]] | None = None,
    with_annotations: bool = True,
    vehicle_name: str = "navsafe",
) -> dict[str, Any]:
    """One OpenScene frame dict.

    Args:
        ego_pose_global: ``(3,)`` rear-axle x, y, heading, global frame (z = 0, no pitch/roll).
        ego_velocity_mps, ego_acceleration_mps2: body-frame (vx, vy), (ax, ay).
        driving_command: index into (left, straight, right, unknown).
        boxes_global: ``(n, 7)`` x, y, z, length, width, height, yaw in the global frame; stored
            in the ego frame as OpenScene does (position and yaw relative to the ego).
        box_velocities_global: ``(n, 2)`` or ``(n, 3)`` global velocities; stored rotated into
            the ego frame (NAVSIM rotates them back by the ego heading).
        camera_sizes: ``{camera: (width_px, height_px)}`` of the images written for this log.
    """
    pose = np.asarray(ego_pose_global, dtype=np.float64)
    quat = yaw_to_quaternion(pose[2])
    rot = np.array([[np.cos(pose[2]), -np.sin(pose[2]), 0.0], [np.sin(pose[2]), np.cos(pose[2]), 0.0], [0, 0, 1.0]])
    ego2global = np.eye(4)
    ego2global[:3, :3] = rot
    ego2global[:3, 3] = [pose[0], pose[1], 0.0]
    command = np.zeros(4, dtype=np.int64)
    command[int(driving_command)] = 1
    vel = np.asarray(ego_velocity_mps, dtype=np.float64)
    acc = np.asarray(ego_acceleration_mps2, dtype=np.float64)
    cams: dict[str, Any] = {}
    sizes = dict(camera_sizes or {})
    for name in CAMERA_NAMES:
        w, h = sizes.get(name, (1920, 1080))
        cams[name] = {"data_path": f"{log_name}/{name}/{token}.jpg", **camera_calibration(name, w, h)}
    frame: dict[str, Any] = {
        "token": token,
        "frame_idx": int(frame_idx),
        "timestamp": int(timestamp_us),
        "log_name": log_name,
        "log_token": log_token,
        "scene_name": scene_name,
        "scene_token": scene_token,
        "map_location": map_location,
        "vehicle_name": vehicle_name,
        "roadblock_ids": [str(r) for r in roadblock_ids],
        "traffic_lights": [(int(c), bool(r)) for c, r in traffic_lights],
        "driving_command": command,
        "ego2global_translation": np.array([pose[0], pose[1], 0.0]),
        "ego2global_rotation": quat,
        "ego_dynamic_state": [float(vel[0]), float(vel[1]), float(acc[0]), float(acc[1])],
        "can_bus": np.concatenate([[pose[0], pose[1], 0.0], quat, [acc[0], acc[1], 9.81, 0, 0, 0, vel[0], vel[1], 0, 0, 0, 0]]),
        "lidar_path": f"{log_name}/{LIDAR_NAME}/{token}.pcd",
        "lidar2ego_translation": np.zeros(3),
        "lidar2ego_rotation": np.array([1.0, 0.0, 0.0, 0.0]),
        "ego2global": ego2global,
        "lidar2ego": np.eye(4),
        "lidar2global": ego2global.copy(),
        "sample_prev": sample_prev,
        "sample_next": sample_next,
        "cams": cams,
    }
    if with_annotations:
        boxes = np.zeros((0, 7)) if boxes_global is None else np.asarray(boxes_global, dtype=np.float64).reshape(-1, 7)
        n = boxes.shape[0]
        local = boxes.copy()
        if n:
            local[:, [0, 1, 6]] = global_to_ego(boxes[:, [0, 1, 6]], pose)
            local[:, 6] = wrap_angle(local[:, 6])
        vel3 = np.zeros((n, 3))
        if box_velocities_global is not None and n:
            v = np.asarray(box_velocities_global, dtype=np.float64).reshape(n, -1)
            c, s = np.cos(-pose[2]), np.sin(-pose[2])
            vel3[:, 0] = c * v[:, 0] - s * v[:, 1]
            vel3[:, 1] = s * v[:, 0] + c * v[:, 1]
        tracks = [str(t) for t in track_tokens]
        if len(tracks) != n or len(box_names) != n:
            raise NavsafeError(f"build_frame(token {token}): {n} boxes but {len(box_names)} names, {len(tracks)} track tokens")
        frame["anns"] = {
            "gt_boxes": local,
            "gt_names": np.array([str(b) for b in box_names], dtype="<U16") if n else np.zeros(0, dtype="<U16"),
            "gt_velocity_3d": vel3,
            "instance_tokens": [str(t) for t in (instance_tokens if instance_tokens is not None else tracks)],
            "track_tokens": tracks,
        }
    return frame
