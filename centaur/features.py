"""Planner inputs as NAVSIM agents get them, and a feature cache on disk.

Features of one token (:func:`build_features`), all of the current frame (the last history frame):

- ``image``: ``(3, H, W)`` uint8, CAM_F0 resized to ``FeatureConfig.image_hw`` (bilinear), RGB.
- ``bev``: ``(2, B, B)`` uint8, the merged lidar splatted to a bird's-eye-view histogram in the
  TransFuser layout: ego (lidar) frame, x forward, y left; the grid spans
  ``[-bev_range_m, bev_range_m)`` in x and y with ``bev_px_m`` metres per pixel (default 64 x 64
  pixels of 1 m: TransFuser's 64 m x 64 m at a quarter of its resolution, so CPU training fits);
  row 0 is the front (x = +range), column 0 the left (y = +range); channel 0 counts points at or
  below ``split_height_m`` above the ground (z <= split + ``ground_z_m``), channel 1
  those above it up to ``max_height_m``; counts are clipped at ``max_points_per_px`` and stored as
  is (the model divides by that maximum).
- ``ego``: ``(8,)`` float32: body-frame velocity (vx, vy) [m/s], acceleration (ax, ay) [m/s^2],
  the driving command one-hot (left, straight, right, unknown).
- ``human``: ``(8, 3)`` float32, the logged future (NAVSIM's 8 poses at 0.5 s, ego frame), the
  imitation target; training only (what an agent is never given).

The cache (:class:`FeatureCache`) stores one ``.npz`` per token, keyed by the content digest of the
token's log (and maps) and the feature config, so a changed log or config is rebuilt, never reused.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from navsafe.data.scene import AgentInput, SensorConfig
from navsafe.errors import NavsafeError, NotFoundError

#: z of the ground in the lidar frame. As TransFuser's feature builder, points are split on their raw
#: z (``lidar_split_height`` 0.2 m): the merged cloud's frame has its origin on the ground (the
#: embedded world's ground points have z = 0)
GROUND_Z_M = 0.0


@dataclass(frozen=True)
class FeatureConfig:
    """Sizes of the features (see the module docstring)."""

    image_hw: tuple[int, int] = (64, 128)
    bev_range_m: float = 32.0
    bev_px_m: float = 1.0
    split_height_m: float = 0.2
    max_height_m: float = 4.0
    max_points_per_px: int = 5
    ground_z_m: float = GROUND_Z_M

    @property
    def bev_px(self) -> int:
        return int(round(2 * self.bev_range_m / self.bev_px_m))

    def digest(self) -> str:
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:16]


def sensor_config() -> SensorConfig:
    """The sensors the planners read: CAM_F0 and the lidar of the current frame (index 3 of 4)."""
    return SensorConfig(cam_f0=(3,), lidar_pc=(3,))


def resize_image(image: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """``(H0, W0, 3)`` uint8 -> ``(3, H, W)`` uint8, bilinear (Pillow)."""
    from PIL import Image

    h, w = hw
    img = Image.fromarray(np.asarray(image, dtype=np.uint8)).resize((w, h), Image.BILINEAR)
    return np.ascontiguousarray(np.asarray(img, dtype=np.uint8).transpose(2, 0, 1))


def lidar_bev(points: np.ndarray | None, config: FeatureConfig = FeatureConfig()) -> np.ndarray:
    """Splat a ``(6, n)`` lidar point cloud (rows x, y, z, ...; lidar frame, m) into the
    ``(2, B, B)`` uint8 histogram described in the module docstring."""
    b = config.bev_px
    out = np.zeros((2, b, b), dtype=np.int64)
    if points is not None and np.size(points):
        x, y, z = (np.asarray(points[i], dtype=np.float64) for i in range(3))
        height = z - config.ground_z_m
        row = np.floor((config.bev_range_m - x) / config.bev_px_m).astype(np.int64)
        col = np.floor((config.bev_range_m - y) / config.bev_px_m).astype(np.int64)
        keep = (row >= 0) & (row < b) & (col >= 0) & (col < b) & (height <= config.max_height_m)
        above = (height > config.split_height_m).astype(np.int64)
        np.add.at(out, (above[keep], row[keep], col[keep]), 1)
    return np.minimum(out, config.max_points_per_px).astype(np.uint8)


def ego_features(agent_input: AgentInput, frame: int = -1) -> np.ndarray:
    """``(8,)`` float32: vx, vy [m/s], ax, ay [m/s^2] (body frame), driving command one-hot, of the
    history frame ``frame`` (default the current one, the last)."""
    cur = agent_input.ego_statuses[frame]
    return np.concatenate([cur.ego_velocity_mps, cur.ego_acceleration_mps2, cur.driving_command]).astype(np.float32)


def frame_features(agent_input: AgentInput, frame: int, config: FeatureConfig = FeatureConfig()) -> dict[str, np.ndarray]:
    """The features of one history frame (index into the agent input's 4 frames, 0 = oldest,
    -1 = current), each in that frame's own ego frame: what the planner would have seen then."""
    cam = agent_input.cameras[frame]["CAM_F0"]
    if cam.image is None:
        raise NavsafeError(f"features: CAM_F0 of history frame {frame} was not loaded (sensor config?)")
    return {"image": resize_image(cam.image, config.image_hw),
            "bev": lidar_bev(agent_input.lidars[frame].points, config),
            "ego": ego_features(agent_input, frame)}


def build_features(agent_input: AgentInput, config: FeatureConfig = FeatureConfig()) -> dict[str, np.ndarray]:
    """The features of one token from what an agent is given (no ``human``): its current frame."""
    return frame_features(agent_input, -1, config)


# ------------------------------------------------------------------------------ the cache
#: The arrays of a cached feature file: CAM_F0 image, lidar BEV histogram, ego status, human future.
FEATURE_KEYS = ("image", "bev", "ego", "human")


class FeatureCache:
    """``<root>/<log>/<token>.npz`` features (with ``human``) + ``index.json`` (token -> key)."""

    def __init__(self, root: str | os.PathLike[str], config: FeatureConfig = FeatureConfig()) -> None:
        self.root = Path(root)
        self.config = config
        self._index: dict[str, dict[str, str]] = {}
        path = self.root / "index.json"
        if path.is_file():
            try:
                self._index = json.loads(path.read_text())
            except json.JSONDecodeError:
                self._index = {}  # a torn index: files on disk are re-checked below
        for f in self.root.glob("*/*.npz"):
            self._index.setdefault(f.stem, {"log": f.parent.name, "key": ""})

    def key(self, loader: Any, token: str) -> str:
        return f"{loader.input_digest(token)}-{self.config.digest()}"

    def path(self, log_name: str, token: str) -> Path:
        return self.root / log_name / f"{token}.npz"

    def has(self, token: str, key: str) -> bool:
        entry = self._index.get(token)
        return entry is not None and entry["key"] == key and self.path(entry["log"], token).is_file()

    def load(self, token: str, keys: tuple[str, ...] = FEATURE_KEYS) -> dict[str, np.ndarray]:
        """The token's arrays of ``keys`` (an ``.npz`` reads only the members asked for)."""
        entry = self._index.get(token)
        if entry is None:
            raise NotFoundError(f"token {token}: no cached features in {self.root}")
        path = self.path(entry["log"], token)
        try:
            with np.load(path, allow_pickle=False) as z:
                return {k: z[k] for k in keys}
        except (OSError, ValueError, KeyError, EOFError) as exc:
            raise NavsafeError(f"{path}: unreadable feature file ({type(exc).__name__}: {exc}); delete it to rebuild") from None

    def put(self, token: str, log_name: str, key: str, features: dict[str, np.ndarray]) -> None:
        path = self.path(log_name, token)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
        with tmp.open("wb") as fh:
            np.savez(fh, **features)
        tmp.replace(path)
        self._index[token] = {"log": log_name, "key": key}

    def write_index(self) -> None:
        self.root.mkdir(parents=True, exist_ok=True)
        tmp = self.root / ".index.json.tmp"
        tmp.write_text(json.dumps(self._index, sort_keys=True))
        tmp.replace(self.root / "index.json")


_WORKER: dict[str, Any] = {}


def _init_feature_worker(data_root: str, split: str, scene_filter: str | None, root: str, config: FeatureConfig) -> None:
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter

    sf = read_scene_filter(scene_filter) if scene_filter else None
    _WORKER.update(loader=SceneLoader(data_root, split, sf, sensor_config=sensor_config()),
                   cache=FeatureCache(root, config), config=config)


def _feature_token(token: str) -> tuple[str, str | None, str | None, str | None]:
    loader, cache = _WORKER["loader"], _WORKER["cache"]
    try:
        log_name = loader.log_of(token)
        key = cache.key(loader, token)
        feats = build_features(loader.agent_input(token), _WORKER["config"])
        feats["human"] = loader.human_trajectory(token).poses.astype(np.float32)
        cache.put(token, log_name, key, feats)
        return token, log_name, key, None
    except Exception as exc:  # noqa: BLE001 - reported with the token, the run stops
        return token, None, None, f"{type(exc).__name__}: {exc}"


def build_feature_cache(data_root: str, split: str, tokens: list[str], root: str | Path,
                        scene_filter: str | None = None, config: FeatureConfig = FeatureConfig(),
                        workers: int = 1, backend: str = "process", progress=None) -> FeatureCache:
    """Build the missing features of ``tokens`` (in parallel, resumable: finished files stay)."""
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene_filter import read_scene_filter
    from navsafe.parallel import map_tokens

    sf = read_scene_filter(scene_filter) if scene_filter else None
    loader = SceneLoader(data_root, split, sf)
    cache = FeatureCache(root, config)
    todo = [t for t in tokens if not cache.has(t, cache.key(loader, t))]
    failed = []
    for i, (token, log_name, key, error) in enumerate(map_tokens(
            _feature_token, todo, backend=backend, workers=workers, initializer=_init_feature_worker,
            initargs=(str(data_root), split, scene_filter, str(root), config))):
        if error is not None:
            failed.append((token, error))
        else:
            cache._index[token] = {"log": log_name, "key": key}
        if progress is not None:
            progress(i + 1, len(todo), token)
        if (i + 1) % 500 == 0:
            cache.write_index()
    cache.write_index()
    if failed:
        raise NavsafeError(f"features of {len(failed)} of {len(todo)} tokens could not be built (first: token "
                         f"{failed[0][0]}: {failed[0][1]})")
    return cache
