"""Scene loading over a NAVSIM data root: the one path that real navtest and the embedded world share.

Layout (see ``docs/data.md``)::

    $OPENSCENE_DATA_ROOT/navsim_logs/<split>/<log_name>.pkl
    $OPENSCENE_DATA_ROOT/sensor_blobs/<split>/<log_name>/CAM_F0/<token>.jpg
    $OPENSCENE_DATA_ROOT/sensor_blobs/<split>/<log_name>/MergedPointCloud/<token>.pcd
    $NUPLAN_MAPS_ROOT/nuplan-maps-v1.0.json, <location>/<version>/map.gpkg

Paths come from arguments, else from the variables NAVSIM users already set
(``OPENSCENE_DATA_ROOT``, ``NUPLAN_MAPS_ROOT``), else ``<data_root>/maps``.

Every log pickle is read once, when the loader is built (as NAVSIM's ``SceneLoader`` does); maps
are opened once per location and shared; sensors are read only when an agent's
:class:`~navsafe.data.scene.SensorConfig` asks for them.
"""

from __future__ import annotations

import functools
import hashlib
import os
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navsafe.data.logs import LogFormatError, read_log
from navsafe.data.root import DataRoot, DataRootError
from navsafe.data.scene import (
    CAMERA_NAMES,
    NAVSIM_INTERVAL_S,
    AgentInput,
    Annotations,
    Camera,
    Cameras,
    EgoStatus,
    Frame,
    Lidar,
    Scene,
    SceneMetadata,
    SensorConfig,
    Trajectory,
    TrajectorySampling,
)
from navsafe.data.scene_filter import SceneFilter, SceneWindow, extract_windows
from navsafe.data.sensors import read_image, read_pcd
from navsafe.errors import NavsafeError
from navsafe.geometry import global_to_ego, quaternion_to_yaw

MAP_LOCATIONS: tuple[str, ...] = ("sg-one-north", "us-ma-boston", "us-nv-las-vegas-strip", "us-pa-pittsburgh-hazelwood")
_MAP_ALIASES = {"las_vegas": "us-nv-las-vegas-strip"}  # as NavSimScenario maps it

ProgressCallback = Callable[[int, int, str], None]
"""``progress(done, total, what)``: library functions report progress through this and never print."""


def resolve_data_root(data_root: str | Path | None) -> Path:
    """``data_root``, else ``$OPENSCENE_DATA_ROOT`` (:meth:`DataRoot.resolve`)."""
    return DataRoot.resolve(data_root).path


def resolve_maps_root(maps_root: str | Path | None, data_root: Path | None) -> Path | None:
    if maps_root is not None:
        return Path(maps_root)
    if os.environ.get("NUPLAN_MAPS_ROOT"):
        return Path(os.environ["NUPLAN_MAPS_ROOT"])
    if data_root is not None and DataRoot(data_root).maps_dir.is_dir():
        return DataRoot(data_root).maps_dir
    return None


def normalize_map_name(name: str) -> str:
    return _MAP_ALIASES.get(name, name)


def ego_status_from_frame(frame: Mapping[str, Any]) -> EgoStatus:
    """Global-frame ego status of a log frame: translation x, y and the quaternion's yaw."""
    t = np.asarray(frame["ego2global_translation"], dtype=np.float64)
    yaw = float(quaternion_to_yaw(np.asarray(frame["ego2global_rotation"], dtype=np.float64)))
    dyn = np.asarray(frame["ego_dynamic_state"], dtype=np.float64)
    return EgoStatus(np.array([t[0], t[1], yaw]), dyn[:2], dyn[2:4], np.asarray(frame["driving_command"]),
                     in_global_frame=True)


def annotations_from_frame(frame: Mapping[str, Any]) -> Annotations | None:
    anns = frame.get("anns")
    if anns is None:
        return None
    return Annotations(
        boxes=np.asarray(anns["gt_boxes"], dtype=np.float64),
        names=tuple(str(n) for n in anns["gt_names"]),
        velocity_3d=np.asarray(anns["gt_velocity_3d"], dtype=np.float64),
        instance_tokens=tuple(anns["instance_tokens"]),
        track_tokens=tuple(anns["track_tokens"]),
    )


@dataclass(frozen=True)
class LogInfo:
    name: str
    split: str
    path: Path
    num_frames: int
    map_location: str
    num_tokens: int


class SceneLoader:
    """Scenes of one split of a NAVSIM data root, selected by a :class:`SceneFilter`.

    Args:
        data_root: the OpenScene root (holds ``navsim_logs/`` and ``sensor_blobs/``);
            default ``$OPENSCENE_DATA_ROOT``.
        split: the log folder, e.g. ``test`` for navtest, ``trainval`` for navtrain.
        scene_filter: NAVSIM scene filter; default: 4 history + 10 future frames, interval 1.
        maps_root: nuPlan maps root; default ``$NUPLAN_MAPS_ROOT``, else ``<data_root>/maps``.
        sensor_config: which sensors :meth:`agent_input` and :meth:`load` read.
        progress: optional ``progress(done, total, log_name)`` while logs are indexed.
    """

    def __init__(
        self,
        data_root: str | Path | None = None,
        split: str = "test",
        scene_filter: SceneFilter | None = None,
        maps_root: str | Path | None = None,
        sensor_config: SensorConfig | None = None,
        progress: ProgressCallback | None = None,
    ) -> None:
        self.data_root = resolve_data_root(data_root)
        self.split = split
        self.scene_filter = scene_filter or SceneFilter(frame_interval=1)
        self.maps_root = resolve_maps_root(maps_root, self.data_root)
        self.sensor_config = sensor_config or SensorConfig.none()
        root = DataRoot(self.data_root)
        self.logs_dir = root.logs_dir(split)
        self.sensor_blobs_dir = root.sensor_blobs_dir(split)
        if not self.logs_dir.is_dir():
            available = root.available_splits()
            raise DataRootError(
                f"{self.logs_dir}: no such log folder (splits under {root.logs_root}: "
                f"{', '.join(available) or 'none'})"
            )
        self._log_frames: dict[str, list[dict[str, Any]]] = {}
        self._windows: dict[str, SceneWindow] = {}
        self._logs: dict[str, LogInfo] = {}
        #: per log (the last :data:`_MEMO_LOGS` used): frame index -> parsed sensorless Frame, and
        #: frame index -> global EgoStatus. Consecutive tokens share 13 of their 14 frames, so each
        #: frame is parsed once, not once per token (eval and cache builds go in log order).
        self._memo: dict[str, tuple[dict[int, Frame], dict[int, EgoStatus]]] = {}
        self._index(progress)

    # ----------------------------------------------------------------------------------- index
    def _index(self, progress: ProgressCallback | None) -> None:
        sf = self.scene_filter
        paths = sorted(self.logs_dir.glob("*.pkl"))
        if sf.log_names is not None:
            wanted = set(sf.log_names)
            paths = [p for p in paths if p.stem in wanted]
        for i, path in enumerate(paths):
            if sf.max_scenes is not None and len(self._windows) >= sf.max_scenes:
                break
            frames = read_log(path)
            log_name = path.stem
            n_before = len(self._windows)
            for window in extract_windows(log_name, frames, sf):
                self._windows[window.token] = window
                if sf.max_scenes is not None and len(self._windows) >= sf.max_scenes:
                    break
            self._log_frames[log_name] = frames
            location = normalize_map_name(str(frames[0]["map_location"])) if frames else ""
            self._logs[log_name] = LogInfo(log_name, self.split, path, len(frames), location,
                                           len(self._windows) - n_before)
            if progress is not None:
                progress(i + 1, len(paths), log_name)
        self.unmatched = {
            "log_names": sorted(set(sf.log_names or ()) - {p.stem for p in self.logs_dir.glob("*.pkl")}),
            "tokens": sorted(set(sf.tokens or ()) - set(self._windows)) if sf.max_scenes is None else [],
        }

    def filter_warnings(self) -> list[str]:
        """One line per kind of name the scene filter lists but this split does not have (a
        filter of another split or dataset selects nothing, and should say so)."""
        out = []
        for what, missing in self.unmatched.items():
            listed = len(getattr(self.scene_filter, what) or ())
            if missing:
                example = ", ".join(missing[:3]) + (", ..." if len(missing) > 3 else "")
                out.append(f"{len(missing)} of the {listed} {what.replace('_', ' ')} the scene filter lists are not in "
                           f"{self.logs_dir} ({'as scenes' if what == 'tokens' else 'as log files'}): {example}")
        return out

    # --------------------------------------------------------------------------------- queries
    def tokens(self) -> list[str]:
        """Selected scene tokens (current-frame tokens), in log then time order."""
        return list(self._windows)

    def __len__(self) -> int:
        return len(self._windows)

    def __contains__(self, token: object) -> bool:
        return token in self._windows

    def logs(self) -> list[LogInfo]:
        return list(self._logs.values())

    def log_of(self, token: str) -> str:
        return self._window(token).log_name

    def tokens_per_log(self) -> dict[str, list[str]]:
        out: dict[str, list[str]] = {}
        for token, w in self._windows.items():
            out.setdefault(w.log_name, []).append(token)
        return out

    def _log_memo(self, log_name: str) -> tuple[dict[int, Frame], dict[int, EgoStatus]]:
        memo = self._memo.pop(log_name, None)
        if memo is None:
            memo = ({}, {})
            while len(self._memo) >= _MEMO_LOGS:
                self._memo.pop(next(iter(self._memo)))
        self._memo[log_name] = memo  # most recently used last
        return memo

    def _global_status(self, log_name: str, index: int, frame: Mapping[str, Any]) -> EgoStatus:
        statuses = self._log_memo(log_name)[1]
        status = statuses.get(index)
        if status is None:
            status = statuses[index] = ego_status_from_frame(frame)
        return status

    def frame_dicts(self, token: str) -> list[dict[str, Any]]:
        """The raw log frame dicts of a scene's window (history + future)."""
        w = self._window(token)
        return self._log_frames[w.log_name][w.start : w.start + w.num_frames]

    def _window(self, token: str) -> SceneWindow:
        try:
            return self._windows[token]
        except KeyError:
            raise DataRootError(
                f"token {token!r} is not among the {len(self._windows)} selected scenes of split "
                f"'{self.split}' under {self.logs_dir}"
            ) from None

    # ----------------------------------------------------------------------------------- loads
    def load(self, token: str, sensor_config: SensorConfig | None = None, with_map: bool = True) -> Scene:
        """The full (privileged) scene of ``token``: all window frames, annotations, map."""
        frames = self.frame_dicts(token)
        h = self.scene_filter.num_history_frames
        sensors = sensor_config or self.sensor_config
        log_name = self.log_of(token)
        current = frames[h - 1]
        metadata = SceneMetadata(
            log_name=str(current["log_name"]), scene_token=str(current["scene_token"]),
            map_name=normalize_map_name(str(current["map_location"])), initial_token=str(current["token"]),
            num_history_frames=h, num_future_frames=self.scene_filter.num_future_frames,
        )
        w = self._window(token)
        parsed = self._log_memo(log_name)[0] if _reads_no_sensors(sensors) else None
        built = []
        for i, f in enumerate(frames):
            if parsed is not None and (w.start + i) in parsed:
                built.append(parsed[w.start + i])
                continue
            try:
                frame = Frame(
                    token=str(f["token"]), timestamp_us=int(f["timestamp"]),
                    roadblock_ids=tuple(f["roadblock_ids"]), traffic_lights=tuple(f["traffic_lights"]),
                    annotations=annotations_from_frame(f),
                    ego_status=self._global_status(log_name, w.start + i, f),
                    lidar=self._lidar(f, sensors, i), cameras=self._cameras(f, sensors, i),
                )
            except ValueError as exc:
                raise LogFormatError(f"{self._logs[log_name].path}: frame token {f.get('token')}: {exc}") from None
            if parsed is not None:
                parsed[w.start + i] = frame
            built.append(frame)
        map_api = self.map_api(metadata.map_name) if with_map else None
        return Scene(metadata=metadata, frames=tuple(built), map_api=map_api)

    def agent_input(self, token: str, sensor_config: SensorConfig | None = None) -> AgentInput:
        """What an agent may see for ``token``: history ego statuses (current frame relative) and
        the sensors its config asks for; no map, boxes or route."""
        frames = self.frame_dicts(token)
        h = self.scene_filter.num_history_frames
        sensors = sensor_config or self.sensor_config
        w = self._window(token)
        statuses_global = [self._global_status(w.log_name, w.start + i, f) for i, f in enumerate(frames[:h])]
        origin = statuses_global[-1].ego_pose
        statuses = tuple(
            EgoStatus(global_to_ego(s.ego_pose, origin), s.ego_velocity_mps, s.ego_acceleration_mps2,
                      s.driving_command, in_global_frame=False)
            for s in statuses_global
        )
        return AgentInput(
            statuses,
            tuple(self._cameras(f, sensors, i) for i, f in enumerate(frames[:h])),
            tuple(self._lidar(f, sensors, i) for i, f in enumerate(frames[:h])),
        )

    def human_trajectory(self, token: str, num_poses: int = 8) -> Trajectory:
        """The logged future (human) trajectory of ``token``, 0.5 s poses, current ego frame: what
        ``load(token).get_future_trajectory(num_poses)`` gives, from the ego poses alone (no boxes,
        sensors or map are parsed)."""
        frames = self.frame_dicts(token)
        h = self.scene_filter.num_history_frames
        if num_poses < 1 or h + num_poses > len(frames):
            raise NavsafeError(f"human_trajectory (token {token}): {num_poses} poses requested, "
                             f"{len(frames) - h} future frames available")
        try:
            poses = np.stack([ego_status_from_frame(f).ego_pose for f in frames[h - 1 : h + num_poses]]).astype(np.float64)
        except ValueError as exc:
            raise LogFormatError(f"{self._logs[self.log_of(token)].path}: token {token}: {exc}") from None
        return Trajectory(global_to_ego(poses[1:], poses[0]),
                          TrajectorySampling(num_poses=num_poses, interval_s=NAVSIM_INTERVAL_S))

    def map_api(self, location: str) -> Any:
        """The (cached) nuPlan map of ``location``; raises when no maps root is known."""
        if self.maps_root is None:
            raise DataRootError("no maps root: pass --maps-root or set NUPLAN_MAPS_ROOT")
        from navsafe.data.map_api import load_map

        return load_map(self.maps_root, normalize_map_name(location))

    # --------------------------------------------------------------------------------- sensors
    def _cameras(self, frame: Mapping[str, Any], sensors: SensorConfig, history_index: int) -> Cameras:
        cams: dict[str, Camera] = {}
        for name in CAMERA_NAMES:
            if not sensors.wants(name, history_index):
                continue
            info = frame["cams"].get(name) if isinstance(frame.get("cams"), Mapping) else None
            if info is None:
                raise LogFormatError(f"frame token {frame['token']}: field cams lacks {name}")
            cams[name] = Camera(
                image=read_image(self.sensor_blobs_dir / info["data_path"]),
                sensor2lidar_rotation=info.get("sensor2lidar_rotation"),
                sensor2lidar_translation=info.get("sensor2lidar_translation"),
                intrinsics=info.get("cam_intrinsic"),
                distortion=info.get("distortion"),
            )
        return Cameras(cams)

    def _lidar(self, frame: Mapping[str, Any], sensors: SensorConfig, history_index: int) -> Lidar:
        if not sensors.wants("lidar_pc", history_index):
            return Lidar()
        return Lidar(read_pcd(self.sensor_blobs_dir / frame["lidar_path"]))

    def input_digest(self, token: str) -> str:
        """Content hash of what a metric cache of ``token`` is built from: its log file and its map
        location's files (the maps root's version json and the location's ``map.gpkg``). A cache
        whose recorded digest differs was built from other data and must be rebuilt."""
        log = self._logs[self.log_of(token)]
        parts = [file_digest(log.path)]
        if self.maps_root is not None:
            from navsafe.data import map_gpkg as gp

            versions = gp.map_versions_path(self.maps_root)
            parts.append(file_digest(versions) if versions.is_file() else "no-map-versions")
            try:
                from navsafe.data.map_api import map_gpkg_file

                parts.append(file_digest(map_gpkg_file(self.maps_root, normalize_map_name(log.map_location))))
            except (ValueError, OSError) as exc:
                parts.append(f"no-map: {exc}")
        else:
            parts.append("no-maps-root")
        return hashlib.sha256("|".join(parts).encode()).hexdigest()[:24]

    def split_counts(self) -> dict[str, int]:
        """Number of log files and selected tokens of this split."""
        return {"logs": len(self._logs), "tokens": len(self._windows),
                "frames": sum(info.num_frames for info in self._logs.values())}


#: how many logs' parsed frames a loader keeps (:meth:`SceneLoader.load`)
_MEMO_LOGS = 2


_SENSOR_FIELDS = (*(name.lower() for name in CAMERA_NAMES), "lidar_pc")


def _reads_no_sensors(sensors: SensorConfig) -> bool:
    """Whether ``sensors`` asks for no camera and no lidar at any history index."""
    return not any(getattr(sensors, name, True) for name in _SENSOR_FIELDS)


@functools.lru_cache(maxsize=4096)
def _file_digest_cached(path: str, device: int, inode: int, size: int, mtime_ns: int) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def file_digest(path: str | Path) -> str:
    """SHA-256 of a file's content (re-read only when its size or modification time changes)."""
    st = os.stat(path)
    # keyed by the file's identity (device, inode) and state, not its resolved path: resolving
    # costs a system call per path component, and this runs three times a scene
    return _file_digest_cached(os.fspath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def available_splits(data_root: str | Path) -> list[str]:
    return DataRoot(data_root).available_splits()
