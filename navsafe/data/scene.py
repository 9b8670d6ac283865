"""The scene model: frozen dataclasses over numpy arrays, mirroring NAVSIM v1.1.

Mirrors ``navsim/common/dataclasses.py`` (spec §1.3). Frames and units:

* *global* = the map frame (UTM metres for nuPlan maps); *ego* = the rear-axle frame of the
  current frame (x forward, y left, heading counter-clockwise, rad).
* Time steps of logs are the 2 Hz key frames (0.5 s); a trajectory pose at index ``k`` is at
  ``(k + 1) * interval_s`` after the current frame.

Every dataclass validates in ``__post_init__`` and raises ``ValueError`` naming the field and the
expected shape.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from navsafe.errors import NavsafeError
from navsafe.geometry import global_to_ego

CAMERA_NAMES: tuple[str, ...] = ("CAM_F0", "CAM_L0", "CAM_L1", "CAM_L2", "CAM_R0", "CAM_R1", "CAM_R2", "CAM_B0")
"""The 8 NAVSIM / OpenScene cameras, in NAVSIM's order."""

LIDAR_NAME = "MergedPointCloud"
NAVSIM_INTERVAL_S = 0.5
"""Key-frame interval of OpenScene logs (2 Hz)."""

DRIVING_COMMANDS: tuple[str, ...] = ("left", "straight", "right", "unknown")

BOX_CLASSES: tuple[str, ...] = (
    "vehicle", "pedestrian", "bicycle", "traffic_cone", "barrier", "czone_sign", "generic_object",
)
"""The ``gt_names`` values of OpenScene annotations."""


def _as_array(value: Any, name: str, shape: tuple[int | None, ...], dtype: Any = np.float64) -> np.ndarray:
    """Convert ``value`` to an array of ``shape`` (None = any size) or raise naming ``name``."""
    try:
        arr = np.asarray(value, dtype=dtype)
    except (TypeError, ValueError) as exc:
        raise NavsafeError(f"{name}: expected a numeric array of shape {_fmt(shape)}, got {type(value).__name__}") from exc
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape)):
        raise NavsafeError(f"{name}: expected shape {_fmt(shape)}, got {arr.shape}")
    return arr


def _fmt(shape: tuple[int | None, ...]) -> str:
    return "(" + ", ".join("n" if s is None else str(s) for s in shape) + ("," if len(shape) == 1 else "") + ")"


def _freeze(obj: Any, name: str, value: np.ndarray) -> None:
    value.setflags(write=False)
    object.__setattr__(obj, name, value)


@dataclass(frozen=True)
class TrajectorySampling:
    """Temporal sampling of a trajectory; give any two of the three, the third is derived.

    As nuplan's ``TrajectorySampling``: ``num_poses = int(time_horizon_s / interval_s)``.
    """

    num_poses: int | None = None
    time_horizon_s: float | None = None
    interval_s: float | None = None

    def __post_init__(self) -> None:
        n, h, i = self.num_poses, self.time_horizon_s, self.interval_s
        given = sum(v is not None for v in (n, h, i))
        if given < 2:
            raise NavsafeError("TrajectorySampling: give at least two of num_poses, time_horizon_s, interval_s")
        if n is None:
            n = int(h / i)  # type: ignore[operator]
        elif h is None:
            h = n * i  # type: ignore[operator]
        elif i is None:
            i = h / n
        if n <= 0 or i <= 0:
            raise NavsafeError(f"TrajectorySampling: num_poses and interval_s must be positive, got {n}, {i}")
        if not math.isclose(n * i, h, rel_tol=1e-6, abs_tol=1e-9):  # type: ignore[operator]
            raise NavsafeError(f"TrajectorySampling: num_poses * interval_s = {n * i} != time_horizon_s = {h}")
        object.__setattr__(self, "num_poses", int(n))
        object.__setattr__(self, "time_horizon_s", float(h))  # type: ignore[arg-type]
        object.__setattr__(self, "interval_s", float(i))

    @property
    def times_s(self) -> np.ndarray:
        """``(num_poses,)`` times of the poses after the current frame: interval, 2 interval, ..."""
        return (np.arange(self.num_poses) + 1) * self.interval_s

    @property
    def time_horizon(self) -> float:
        """nuplan's name of :attr:`time_horizon_s`."""
        return self.time_horizon_s

    @property
    def interval_length(self) -> float:
        """nuplan's name of :attr:`interval_s`."""
        return self.interval_s

    @property
    def step_time(self) -> float:
        """nuplan's other name of :attr:`interval_s`."""
        return self.interval_s


DEFAULT_SAMPLING = TrajectorySampling(time_horizon_s=4.0, interval_s=0.5)
"""NAVSIM's default agent output: 8 poses at 0.5 s."""


@dataclass(frozen=True)
class Trajectory:
    """A planned trajectory: ``poses`` ``(num_poses, 3)`` float32 (x, y, heading), rear axle,
    current ego frame, starting one interval after now (t = 0 is not included)."""

    poses: np.ndarray
    sampling: TrajectorySampling = DEFAULT_SAMPLING

    def __post_init__(self) -> None:
        poses = _as_array(self.poses, "Trajectory.poses", (self.sampling.num_poses, 3), np.float32)
        _freeze(self, "poses", poses)

    @property
    def trajectory_sampling(self) -> TrajectorySampling:
        """NAVSIM's name of :attr:`sampling`."""
        return self.sampling


@dataclass(frozen=True)
class EgoStatus:
    """Ego state at one key frame.

    ``ego_pose`` ``(3,)`` x, y, heading of the rear axle (global frame when ``in_global_frame``,
    else relative to the current frame); ``ego_velocity_mps`` ``(2,)`` and
    ``ego_acceleration_mps2`` ``(2,)`` are body-frame (vx, vy) / (ax, ay) as logged;
    ``driving_command`` ``(4,)`` one-hot (left, straight, right, unknown).
    """

    ego_pose: np.ndarray
    ego_velocity_mps: np.ndarray
    ego_acceleration_mps2: np.ndarray
    driving_command: np.ndarray
    in_global_frame: bool = False

    def __post_init__(self) -> None:
        dtype = np.float64 if self.in_global_frame else np.float32
        _freeze(self, "ego_pose", _as_array(self.ego_pose, "EgoStatus.ego_pose", (3,), dtype))
        # float32 as NAVSIM stores them (the metric cache's initial state inherits this rounding)
        _freeze(self, "ego_velocity_mps",
                _as_array(self.ego_velocity_mps, "EgoStatus.ego_velocity_mps", (2,), np.float32))
        _freeze(
            self, "ego_acceleration_mps2",
            _as_array(self.ego_acceleration_mps2, "EgoStatus.ego_acceleration_mps2", (2,), np.float32),
        )
        _freeze(self, "driving_command", _as_array(self.driving_command, "EgoStatus.driving_command", (4,), np.int64))

    @property
    def speed_mps(self) -> float:
        return float(np.hypot(*self.ego_velocity_mps))

    @property
    def ego_velocity(self) -> np.ndarray:
        """NAVSIM's name of :attr:`ego_velocity_mps`."""
        return self.ego_velocity_mps

    @property
    def ego_acceleration(self) -> np.ndarray:
        """NAVSIM's name of :attr:`ego_acceleration_mps2`."""
        return self.ego_acceleration_mps2


@dataclass(frozen=True)
class Camera:
    """One camera image with its calibration. ``image`` ``(H, W, 3)`` uint8 or None when not
    loaded; ``sensor2lidar_rotation`` ``(3, 3)``, ``sensor2lidar_translation`` ``(3,)`` m,
    ``intrinsics`` ``(3, 3)`` pixels, ``distortion`` ``(5,)``."""

    image: np.ndarray | None = None
    sensor2lidar_rotation: np.ndarray | None = None
    sensor2lidar_translation: np.ndarray | None = None
    intrinsics: np.ndarray | None = None
    distortion: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.image is not None:
            img = np.asarray(self.image)
            if img.ndim != 3 or img.shape[2] != 3:
                raise NavsafeError(f"Camera.image: expected shape (H, W, 3), got {img.shape}")
            _freeze(self, "image", img)
        for name, shape in (
            ("sensor2lidar_rotation", (3, 3)), ("sensor2lidar_translation", (3,)),
            ("intrinsics", (3, 3)), ("distortion", (None,)),
        ):
            value = getattr(self, name)
            if value is not None:
                _freeze(self, name, _as_array(value, f"Camera.{name}", shape))


#: the camera of a frame that read none (frozen and empty: one object shared by every frame)
_NO_IMAGE = Camera()


@dataclass(frozen=True)
class Cameras:
    """The 8 cameras of a frame, by name (``CAMERA_NAMES``); absent ones are empty ``Camera()``."""

    cameras: dict[str, Camera] = field(default_factory=dict)

    def __post_init__(self) -> None:
        unknown = set(self.cameras) - set(CAMERA_NAMES)
        if unknown:
            raise NavsafeError(f"Cameras.cameras: unknown camera names {sorted(unknown)}; expected {CAMERA_NAMES}")
        object.__setattr__(self, "cameras", {n: self.cameras.get(n, _NO_IMAGE) for n in CAMERA_NAMES})

    def __getitem__(self, name: str) -> Camera:
        return self.cameras[name]

    # NAVSIM's Cameras has one attribute per camera
    cam_f0 = property(lambda self: self.cameras["CAM_F0"])
    cam_l0 = property(lambda self: self.cameras["CAM_L0"])
    cam_l1 = property(lambda self: self.cameras["CAM_L1"])
    cam_l2 = property(lambda self: self.cameras["CAM_L2"])
    cam_r0 = property(lambda self: self.cameras["CAM_R0"])
    cam_r1 = property(lambda self: self.cameras["CAM_R1"])
    cam_r2 = property(lambda self: self.cameras["CAM_R2"])
    cam_b0 = property(lambda self: self.cameras["CAM_B0"])


@dataclass(frozen=True)
class Lidar:
    """The merged point cloud: ``points`` ``(6, n)`` float32 rows x, y, z (lidar frame, m),
    intensity, ring, lidar_id; None when not loaded."""

    points: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.points is not None:
            _freeze(self, "points", _as_array(self.points, "Lidar.points", (6, None), np.float32))

    @property
    def lidar_pc(self) -> np.ndarray | None:
        """NAVSIM's name of :attr:`points`."""
        return self.points


@dataclass(frozen=True)
class SensorConfig:
    """Which sensors an agent needs, as NAVSIM's ``SensorConfig``: per sensor ``True`` (all
    history frames), ``False`` (none) or a list of history indices (0 = oldest)."""

    cam_f0: bool | tuple[int, ...] = False
    cam_l0: bool | tuple[int, ...] = False
    cam_l1: bool | tuple[int, ...] = False
    cam_l2: bool | tuple[int, ...] = False
    cam_r0: bool | tuple[int, ...] = False
    cam_r1: bool | tuple[int, ...] = False
    cam_r2: bool | tuple[int, ...] = False
    cam_b0: bool | tuple[int, ...] = False
    lidar_pc: bool | tuple[int, ...] = False

    @classmethod
    def none(cls) -> SensorConfig:
        return cls()

    @classmethod
    def all(cls) -> SensorConfig:
        return cls(*([True] * 9))

    @classmethod
    def build_all_sensors(cls, include: bool | list[int] | tuple[int, ...] = True) -> SensorConfig:
        """NAVSIM's constructor: every sensor at ``include`` (True, or the history indices)."""
        value = include if isinstance(include, bool) else tuple(include)
        return cls(*([value] * 9))

    @classmethod
    def build_no_sensors(cls) -> SensorConfig:
        """NAVSIM's constructor: no sensor."""
        return cls()

    def wants(self, sensor: str, history_index: int) -> bool:
        """Whether ``sensor`` (``"CAM_F0"``... or ``"lidar_pc"``) is needed at that history index."""
        value = getattr(self, sensor.lower())
        if isinstance(value, bool):
            return value
        return history_index in tuple(value)


@dataclass(frozen=True)
class Annotations:
    """Annotated boxes of one frame, ego frame of that frame.

    ``boxes`` ``(n, 7)`` x, y, z, length, width, height, yaw (yaw relative to the ego heading);
    ``names`` ``(n,)`` classes from ``BOX_CLASSES``; ``velocity_3d`` ``(n, 3)`` m/s as logged;
    ``instance_tokens`` and ``track_tokens`` ``(n,)`` str (track tokens are stable over a log).
    """

    boxes: np.ndarray
    names: tuple[str, ...]
    velocity_3d: np.ndarray
    instance_tokens: tuple[str, ...]
    track_tokens: tuple[str, ...]

    def __post_init__(self) -> None:
        boxes = _as_array(np.reshape(self.boxes, (-1, 7)) if np.size(self.boxes) == 0 else self.boxes,
                          "Annotations.boxes", (None, 7))
        n = boxes.shape[0]
        _freeze(self, "boxes", boxes)
        vel = np.reshape(self.velocity_3d, (-1, 3)) if np.size(self.velocity_3d) == 0 else self.velocity_3d
        _freeze(self, "velocity_3d", _as_array(vel, "Annotations.velocity_3d", (n, 3)))
        for name in ("names", "instance_tokens", "track_tokens"):
            values = tuple(str(v) for v in getattr(self, name))
            if len(values) != n:
                raise NavsafeError(f"Annotations.{name}: expected {n} entries (one per box), got {len(values)}")
            object.__setattr__(self, name, values)

    def __len__(self) -> int:
        return self.boxes.shape[0]


@dataclass(frozen=True)
class Frame:
    """One 2 Hz key frame of a scene. ``ego_status`` is in the global frame; ``timestamp_us``
    is the log timestamp; ``traffic_lights`` are ``(lane_connector_id, is_red)`` pairs;
    ``annotations`` is None on test splits written without them."""

    token: str
    timestamp_us: int
    roadblock_ids: tuple[str, ...]
    traffic_lights: tuple[tuple[int, bool], ...]
    annotations: Annotations | None
    ego_status: EgoStatus
    lidar: Lidar = field(default_factory=Lidar)
    cameras: Cameras = field(default_factory=Cameras)

    def __post_init__(self) -> None:
        if not isinstance(self.token, str) or not self.token:
            raise NavsafeError(f"Frame.token: expected a non-empty str, got {self.token!r}")
        if not self.ego_status.in_global_frame:
            raise NavsafeError(f"Frame.ego_status (token {self.token}): expected a global-frame EgoStatus")
        object.__setattr__(self, "roadblock_ids", tuple(str(r) for r in self.roadblock_ids))
        object.__setattr__(self, "traffic_lights", tuple((int(c), bool(r)) for c, r in self.traffic_lights))


@dataclass(frozen=True)
class SceneMetadata:
    log_name: str
    scene_token: str
    map_name: str
    initial_token: str
    num_history_frames: int
    num_future_frames: int

    def __post_init__(self) -> None:
        if self.num_history_frames < 1:
            raise NavsafeError(f"SceneMetadata.num_history_frames: expected >= 1, got {self.num_history_frames}")
        if self.num_future_frames < 0:
            raise NavsafeError(f"SceneMetadata.num_future_frames: expected >= 0, got {self.num_future_frames}")


@dataclass(frozen=True)
class AgentInput:
    """What an agent sees: ``num_history_frames`` entries, oldest first, the last = now.

    Ego poses are relative to the current rear axle (the last is (0, 0, 0)); cameras and lidars
    hold only the sensors the agent's ``SensorConfig`` asked for.
    """

    ego_statuses: tuple[EgoStatus, ...]
    cameras: tuple[Cameras, ...]
    lidars: tuple[Lidar, ...]

    def __post_init__(self) -> None:
        n = len(self.ego_statuses)
        if n == 0:
            raise NavsafeError("AgentInput.ego_statuses: expected at least one entry")
        for name in ("cameras", "lidars"):
            if len(getattr(self, name)) != n:
                raise NavsafeError(f"AgentInput.{name}: expected {n} entries (one per ego status)")
        object.__setattr__(self, "ego_statuses", tuple(self.ego_statuses))
        object.__setattr__(self, "cameras", tuple(self.cameras))
        object.__setattr__(self, "lidars", tuple(self.lidars))

    @property
    def current(self) -> EgoStatus:
        return self.ego_statuses[-1]


@dataclass(frozen=True)
class Scene:
    """A scene: ``num_history_frames + num_future_frames`` consecutive frames of one log.

    ``map_api`` is the nuPlan map of ``metadata.map_name`` (a ``navsafe.data.map_api`` map) or
    None when no map root was given.
    """

    metadata: SceneMetadata
    frames: tuple[Frame, ...]
    map_api: Any = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "frames", tuple(self.frames))
        m = self.metadata
        if len(self.frames) < m.num_history_frames:
            raise NavsafeError(
                f"Scene.frames (token {m.initial_token}): expected at least {m.num_history_frames} frames, "
                f"got {len(self.frames)}"
            )
        if self.frames[m.num_history_frames - 1].token != m.initial_token:
            raise NavsafeError(
                f"Scene.frames: frame {m.num_history_frames - 1} has token "
                f"{self.frames[m.num_history_frames - 1].token}, expected initial_token {m.initial_token}"
            )

    @property
    def token(self) -> str:
        return self.metadata.initial_token

    @property
    def current_frame(self) -> Frame:
        return self.frames[self.metadata.num_history_frames - 1]

    def global_ego_poses(self) -> np.ndarray:
        """``(num_frames, 3)`` float64 global rear-axle poses of all frames."""
        return np.stack([f.ego_status.ego_pose for f in self.frames]).astype(np.float64)

    def get_future_trajectory(self, num_poses: int | None = None) -> Trajectory:
        """The logged (human) future: poses of frames ``h .. h+n-1`` relative to frame ``h-1``."""
        h = self.metadata.num_history_frames
        n = self.metadata.num_future_frames if num_poses is None else num_poses
        if n < 1 or h + n > len(self.frames):
            raise NavsafeError(
                f"Scene.get_future_trajectory (token {self.token}): {n} poses requested, "
                f"{len(self.frames) - h} future frames available"
            )
        poses = self.global_ego_poses()
        local = global_to_ego(poses[h : h + n], poses[h - 1])
        return Trajectory(local, TrajectorySampling(num_poses=n, interval_s=NAVSIM_INTERVAL_S))

    def get_history_trajectory(self) -> Trajectory:
        """The history poses (frames ``0 .. h-1``) relative to the current frame."""
        h = self.metadata.num_history_frames
        poses = self.global_ego_poses()
        local = global_to_ego(poses[:h], poses[h - 1])
        return Trajectory(local, TrajectorySampling(num_poses=h, interval_s=NAVSIM_INTERVAL_S))

    def get_agent_input(self) -> AgentInput:
        """The agent's view of this scene (sensors as loaded into the frames)."""
        h = self.metadata.num_history_frames
        origin = self.current_frame.ego_status.ego_pose
        statuses = []
        for f in self.frames[:h]:
            st = f.ego_status
            statuses.append(
                EgoStatus(
                    global_to_ego(st.ego_pose, origin), st.ego_velocity_mps, st.ego_acceleration_mps2,
                    st.driving_command, in_global_frame=False,
                )
            )
        return AgentInput(tuple(statuses), tuple(f.cameras for f in self.frames[:h]),
                          tuple(f.lidar for f in self.frames[:h]))
