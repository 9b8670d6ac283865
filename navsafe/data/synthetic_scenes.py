"""NAVSIM v2's synthetic scenes (the second stage of real data, rendered by NAVSIM with Gaussian splatting),
read and turned into OpenScene-style logs of the ``synthetic`` split, which every navsafe command reads.

NAVSIM v2 writes one pickle per scene (``Scene.save_to_disk`` in ``navsim/common/dataclasses.py``,
``<synthetic_scenes_path>/<scene_token>.pkl``)::

    {"scene_metadata": {log_name, scene_token, map_name, initial_token, num_history_frames,
                        num_future_frames, corresponding_original_scene, corresponding_original_initial_token},
     "frames": [{token, timestamp, roadblock_ids, traffic_lights,
                 annotations: {boxes (n, 7) ego frame, names, velocity_3d (n, 3) ego frame, instance_tokens, track_tokens},
                 ego_status: {ego_pose (3,) global, ego_velocity (2,), ego_acceleration (2,), driving_command (4,),
                              in_global_frame},
                 lidar_path, camera_dict: {camera: {data_path, sensor2lidar_rotation, sensor2lidar_translation,
                                                    cam_intrinsic, distortion}}}],
     "extended_traffic_light_data": ..., "extended_detections_tracks": ...}

:func:`import_synthetic_scenes` reads such pickles with the restricted unpickler (numpy arrays only; any other
global is refused), checks them, and writes ``navsim_logs/synthetic/<scene_token>.pkl`` (one log per scene:
the scene's own frames, sensor paths unchanged: point ``sensor_blobs/synthetic`` at NAVSIM's synthetic
sensor folder). Refused whole, nothing written, when any scene is wrong.
"""

from __future__ import annotations

import io
import pickle
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from navsafe.data.logs import LogFormatError, RestrictedUnpickler, write_log
from navsafe.data.two_stage import SYNTHETIC_SPLIT
from navsafe.geometry import wrap_angle

#: the largest scene pickle read (a real one is tens of kB)
MAX_SCENE_BYTES = 64 * 1024 * 1024
_META_KEYS = ("log_name", "scene_token", "map_name", "initial_token", "num_history_frames", "num_future_frames")
_FRAME_KEYS = ("token", "timestamp", "roadblock_ids", "traffic_lights", "annotations", "ego_status", "lidar_path",
               "camera_dict")
_ANN_KEYS = ("boxes", "names", "velocity_3d", "instance_tokens", "track_tokens")
_EGO_KEYS = ("ego_pose", "ego_velocity", "ego_acceleration", "driving_command")
_SAFE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9_.-]{0,199}")


def read_synthetic_scene(path: str | Path) -> dict[str, Any]:
    """One NAVSIM v2 synthetic-scene pickle, checked (:class:`LogFormatError` names the file, frame and field)."""
    path = Path(path)
    try:
        size = path.stat().st_size
        if size > MAX_SCENE_BYTES:
            raise LogFormatError(f"{path}: {size} bytes, more than a scene may have ({MAX_SCENE_BYTES})")
        doc = RestrictedUnpickler(io.BytesIO(path.read_bytes())).load()
    except OSError as exc:
        raise LogFormatError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except pickle.UnpicklingError as exc:
        raise LogFormatError(f"{path}: not a NAVSIM scene pickle ({exc})") from None
    except (EOFError, ValueError, TypeError, AttributeError, IndexError, KeyError, ImportError, MemoryError) as exc:
        raise LogFormatError(f"{path}: truncated or corrupt scene pickle ({type(exc).__name__}: {exc})") from None
    if not isinstance(doc, Mapping) or not isinstance(doc.get("scene_metadata"), Mapping) or not isinstance(
            doc.get("frames"), list):
        raise LogFormatError(f"{path}: expected a dict with scene_metadata and frames (NAVSIM's Scene.save_to_disk)")
    meta = doc["scene_metadata"]
    missing = [k for k in _META_KEYS if k not in meta]
    if missing:
        raise LogFormatError(f"{path}: scene_metadata lacks {', '.join(missing)}")
    h, f = int(meta["num_history_frames"]), int(meta["num_future_frames"])
    if h < 1 or f < 0 or len(doc["frames"]) != h + f:
        raise LogFormatError(f"{path}: {len(doc['frames'])} frames, scene_metadata says {h} history + {f} future")
    for i, frame in enumerate(doc["frames"]):
        where = f"{path}: frame {i} (token {frame.get('token', '?') if isinstance(frame, Mapping) else '?'})"
        if not isinstance(frame, Mapping):
            raise LogFormatError(f"{where}: not a dict")
        for key in _FRAME_KEYS:
            if key not in frame:
                raise LogFormatError(f"{where}: lacks {key}")
        anns, ego = frame["annotations"], frame["ego_status"]
        if not isinstance(anns, Mapping) or any(k not in anns for k in _ANN_KEYS):
            raise LogFormatError(f"{where}: annotations lacks one of {', '.join(_ANN_KEYS)}")
        if not isinstance(ego, Mapping) or any(k not in ego for k in _EGO_KEYS):
            raise LogFormatError(f"{where}: ego_status lacks one of {', '.join(_EGO_KEYS)}")
        boxes = np.asarray(anns["boxes"], dtype=np.float64).reshape(-1, 7) if np.size(anns["boxes"]) else np.zeros((0, 7))
        n = len(boxes)
        if any(len(anns[k]) != n for k in ("names", "instance_tokens", "track_tokens")) or \
                np.size(anns["velocity_3d"]) != 3 * n:
            raise LogFormatError(f"{where}: annotations have {n} boxes but other lengths for names, tokens or velocities")
        for key, arr, size in (("annotations.boxes", boxes, None), ("ego_status.ego_pose", ego["ego_pose"], 3),
                               ("ego_status.ego_velocity", ego["ego_velocity"], 2),
                               ("ego_status.ego_acceleration", ego["ego_acceleration"], 2),
                               ("ego_status.driving_command", ego["driving_command"], 4)):
            a = np.asarray(arr, dtype=np.float64)
            if (size is not None and a.size != size) or not np.isfinite(a).all():
                raise LogFormatError(f"{where}: field {key} must be {size or 'n x 7'} finite values")
        if ego.get("in_global_frame", True) is False:
            raise LogFormatError(f"{where}: ego_status is not in the global frame")
    return doc


def scene_to_log_frames(doc: Mapping[str, Any]) -> list[dict[str, Any]]:
    """OpenScene-style frame dicts of one checked scene (boxes and velocities stay in the ego frame, as there)."""
    from navsafe.geometry import yaw_to_quaternion

    meta = doc["scene_metadata"]
    token_log = str(meta["scene_token"])
    frames = []
    for i, f in enumerate(doc["frames"]):
        ego, anns = f["ego_status"], f["annotations"]
        pose = np.asarray(ego["ego_pose"], dtype=np.float64)
        vel, acc = np.asarray(ego["ego_velocity"], dtype=np.float64), np.asarray(ego["ego_acceleration"], dtype=np.float64)
        quat = yaw_to_quaternion(float(wrap_angle(pose[2])))
        boxes = np.asarray(anns["boxes"], dtype=np.float64).reshape(-1, 7) if np.size(anns["boxes"]) else np.zeros((0, 7))
        cams = {}
        for name, info in (f["camera_dict"] or {}).items():
            cams[str(name)] = {"data_path": info.get("data_path"), "sensor2lidar_rotation": info.get("sensor2lidar_rotation"),
                               "sensor2lidar_translation": info.get("sensor2lidar_translation"),
                               "cam_intrinsic": info.get("cam_intrinsic"), "distortion": info.get("distortion")}
        frames.append({
            "token": str(f["token"]), "frame_idx": i, "timestamp": int(f["timestamp"]), "log_name": token_log,
            "log_token": token_log, "scene_name": token_log, "scene_token": token_log,
            "map_location": str(meta["map_name"]), "vehicle_name": "navsim-synthetic",
            "roadblock_ids": [str(r) for r in f["roadblock_ids"]],
            "traffic_lights": [(int(c), bool(r)) for c, r in f["traffic_lights"]],
            "driving_command": np.asarray(ego["driving_command"], dtype=np.int64),
            "ego2global_translation": np.array([pose[0], pose[1], 0.0]), "ego2global_rotation": quat,
            "ego_dynamic_state": [float(vel[0]), float(vel[1]), float(acc[0]), float(acc[1])],
            "lidar_path": f["lidar_path"], "lidar2ego_translation": np.zeros(3),
            "lidar2ego_rotation": np.array([1.0, 0.0, 0.0, 0.0]), "cams": cams,
            "sample_prev": str(doc["frames"][i - 1]["token"]) if i else None,
            "sample_next": str(doc["frames"][i + 1]["token"]) if i + 1 < len(doc["frames"]) else None,
            "anns": {"gt_boxes": boxes, "gt_names": np.array([str(n) for n in anns["names"]], dtype="<U32"),
                     "gt_velocity_3d": np.asarray(anns["velocity_3d"], dtype=np.float64).reshape(-1, 3),
                     "instance_tokens": [str(t) for t in anns["instance_tokens"]],
                     "track_tokens": [str(t) for t in anns["track_tokens"]]},
        })
    return frames


def import_synthetic_scenes(scenes_dir: str | Path, data_root: str | Path) -> list[str]:
    """Every ``*.pkl`` scene of ``scenes_dir`` as a log of ``DATA_ROOT/navsim_logs/synthetic``; returns the scene
    (initial-frame) tokens. All scenes are read and checked before anything is written."""
    scenes_dir, out = Path(scenes_dir), Path(data_root) / "navsim_logs" / SYNTHETIC_SPLIT
    paths = sorted(scenes_dir.glob("*.pkl"))
    if not paths:
        raise LogFormatError(f"{scenes_dir}: no *.pkl scenes (NAVSIM v2's synthetic_scenes folder?)")
    logs = []
    for p in paths:
        doc = read_synthetic_scene(p)
        logs.append((str(doc["scene_metadata"]["scene_token"]), str(doc["scene_metadata"]["initial_token"]),
                     scene_to_log_frames(doc)))
    names = [n for n, _, _ in logs]
    if len(set(names)) != len(names):
        raise LogFormatError(f"{scenes_dir}: two scenes share a scene_token")
    for name, _, _ in logs:
        if not _SAFE_NAME.fullmatch(name):
            raise LogFormatError(f"{scenes_dir}: scene_token {name!r} is not a plain file name ([A-Za-z0-9_.-], 1-200)")
    for name, _, frames in logs:
        write_log(out / f"{name}.pkl", frames)
    return [tok for _, tok, _ in logs]
