"""What NAVSIM v2's metric cache holds beyond v1.1's, for the Extended PDM Score (:mod:`navsafe.pdms.epdms`).

NAVSIM v2 (autonomousvision/navsim main, 0a380a9) ``MetricCacheProcessor.compute_metric_cache``
(``navsim/planning/metric_caching/metric_cache_processor.py``) adds to v1.1's cache:

* the scoring observation over the proposal horizon only: boxes of iterations 0..8 (4 s) interpolated
  to 41 steps (``_interpolate_gt_observation`` with ``time_horizon = proposal_sampling.time_horizon``;
  v1.1: 0..10, 51 steps), so a track seen once in 0..4 s is put unchanged into all 41 steps;
* red traffic lights per step (``_interpolate_traffic_light_status``: iteration ``s // 5`` at 10 Hz
  step ``s``), each the polygon of a lane connector of the *logged* route's roadblocks
  (``_load_route_dicts`` of the raw route ids, ``PDMObservation._get_traffic_light_geometries``);
* ``past_human_trajectory``: the ego states of iterations -3 .. 0 (1.5, 1.0, 0.5 s before and now:
  ``sample_past_indices`` of ``NavSimScenario.get_ego_past_trajectory(0, 1.5)`` includes iteration 0);
* ``human_trajectory``: the logged future, 8 rear-axle poses relative to the current frame
  (``_extract_ego_future_trajectory``).

Frames: global, rear axle, as in :class:`~navsafe.pdms.metric_cache.MetricCache`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from navsafe.errors import NavsafeError
from navsafe.pdms.states import State

#: NAVSIM v2's observation: the proposal horizon, 4 s at 0.1 s
V2_OBSERVATION_HORIZON_S = 4.0
V2_OBSERVATION_STEPS = 41
#: key frames in ``past_human_trajectory`` (1.5 s at 2 Hz and the current frame)
V2_PAST_FRAMES = 4
#: logged future poses of ``human_trajectory`` (4 s at 2 Hz)
V2_HUMAN_POSES = 8
#: 10 Hz steps per 2 Hz key frame (traffic-light status is held for these)
STEPS_PER_KEY_FRAME = 5

#: the arrays this part adds to a cache file, each stored as ``epdms_<name>``
ARRAY_NAMES = (
    "track_present", "track_centers_xy", "track_headings_rad", "track_velocities_mps",
    "track_lengths_m", "track_widths_m", "track_heights_m",
    "red_light_steps", "past_states", "past_times_us", "human_poses", "reference_poses",
)


@dataclass(frozen=True, eq=False)
class EPDMSInputs:
    """NAVSIM v2's additions to one token's metric cache.

    Attributes:
        track_ids, track_types: ``(M,)`` the 41-step observation's tracks (v2 interpolation).
        track_present ``(41, M) bool``, track_centers_xy ``(41, M, 2)``, track_headings_rad ``(41, M)``,
            track_velocities_mps ``(41, M, 2)`` (global), track_lengths_m / widths_m / heights_m ``(M,)``.
        red_light_ids: ``(R,)`` lane-connector ids of the logged route that are red at some step.
        red_light_polygons: ``(R,)`` object array of their shapely polygons.
        red_light_steps: ``(41, R) bool``, connector ``r`` red at step ``s``.
        past_states: ``(4, len(State))`` the logged ego at 1.5, 1.0, 0.5 s before now and now (pose, body
            velocity and acceleration; zeros elsewhere), at ``past_times_us (4,)``.
        human_poses: ``(8, 3)`` the logged future rear-axle poses in the current ego frame, 0.5 s apart.
        reference_poses: ``(51, 3)`` v2's PDM-Closed plan (global, at the cache's ``trajectory_times_us``):
            v2's PDM-Closed chooses its proposal with v2's scorer, so it can differ from v1.1's.
    """

    track_ids: tuple[str, ...]
    track_types: tuple[str, ...]
    track_present: np.ndarray
    track_centers_xy: np.ndarray
    track_headings_rad: np.ndarray
    track_velocities_mps: np.ndarray
    track_lengths_m: np.ndarray
    track_widths_m: np.ndarray
    track_heights_m: np.ndarray
    red_light_ids: tuple[str, ...]
    red_light_polygons: np.ndarray
    red_light_steps: np.ndarray
    past_states: np.ndarray
    past_times_us: np.ndarray
    human_poses: np.ndarray
    reference_poses: np.ndarray
    #: the human's v2 subscores in the penalty filter (``epdms.SUBSCORES`` order), and the hash of the
    #: ``EPDMSConfig`` they were computed with; ``None`` when not stored (computed at score time then)
    human_subscores: np.ndarray | None = None
    human_config_hash: str | None = None

    def __post_init__(self) -> None:
        m, r, s = len(self.track_ids), len(self.red_light_ids), V2_OBSERVATION_STEPS
        checks = {
            "track_present": (np.bool_, (s, m)),
            "track_centers_xy": (np.float64, (s, m, 2)),
            "track_headings_rad": (np.float64, (s, m)),
            "track_velocities_mps": (np.float64, (s, m, 2)),
            "track_lengths_m": (np.float64, (m,)),
            "track_widths_m": (np.float64, (m,)),
            "track_heights_m": (np.float64, (m,)),
            "red_light_steps": (np.bool_, (s, r)),
            "past_states": (np.float64, (V2_PAST_FRAMES, len(State))),
            "past_times_us": (np.int64, (V2_PAST_FRAMES,)),
            "human_poses": (np.float64, (V2_HUMAN_POSES, 3)),
            "reference_poses": (np.float64, (np.shape(self.reference_poses)[0], 3)),
        }
        for name, (dtype, shape) in checks.items():
            arr = np.asarray(getattr(self, name), dtype=dtype)
            if arr.size != int(np.prod(shape)) or (arr.size and arr.shape != shape):
                raise NavsafeError(f"EPDMSInputs.{name}: expected shape {shape}, got {arr.shape}")
            arr = arr.reshape(shape).copy()  # an empty one may come flat
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        for name in ("track_ids", "track_types", "red_light_ids"):
            object.__setattr__(self, name, tuple(str(v) for v in getattr(self, name)))
        if len(self.track_types) != m:
            raise NavsafeError(f"EPDMSInputs.track_types: expected {m} entries")
        polys = np.empty(len(self.red_light_polygons), dtype=object)
        polys[:] = list(self.red_light_polygons)
        if len(polys) != r:
            raise NavsafeError(f"EPDMSInputs.red_light_polygons: expected {r}, got {len(polys)}")
        object.__setattr__(self, "red_light_polygons", polys)
        if self.human_subscores is not None:
            hs = np.asarray(self.human_subscores, dtype=np.float64).reshape(-1).copy()
            if hs.shape != (8,) or not np.isfinite(hs).all():
                raise NavsafeError("EPDMSInputs.human_subscores: expected 8 finite values")
            hs.setflags(write=False)
            object.__setattr__(self, "human_subscores", hs)
        if not np.isfinite(self.past_states).all() or not np.isfinite(self.human_poses).all():
            raise NavsafeError("EPDMSInputs: past_states and human_poses must be finite")

    # ------------------------------------------------------------------ storage
    def metadata(self) -> dict:
        return {"track_ids": list(self.track_ids), "track_types": list(self.track_types),
                "red_light_ids": list(self.red_light_ids), "human_config_hash": self.human_config_hash}

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays, names prefixed ``epdms_``, red-light polygons as WKB bytes with offsets."""
        wkb = [bytes(b) for b in shapely.to_wkb(self.red_light_polygons)] if len(self.red_light_polygons) else []
        out = {f"epdms_{name}": getattr(self, name) for name in ARRAY_NAMES}
        out["epdms_red_light_wkb"] = np.frombuffer(b"".join(wkb), dtype=np.uint8)
        out["epdms_red_light_offsets"] = np.cumsum([0] + [len(b) for b in wkb]).astype(np.int64)
        if self.human_subscores is not None:
            out["epdms_human_subscores"] = self.human_subscores
        return out

    @classmethod
    def from_arrays(cls, meta: dict, arrays: dict[str, np.ndarray]) -> EPDMSInputs:
        """Inverse of :meth:`metadata` / :meth:`to_arrays`; pops the ``epdms_`` arrays from ``arrays``."""
        blob = arrays.pop("epdms_red_light_wkb").tobytes()
        offsets = arrays.pop("epdms_red_light_offsets")
        polys = ([shapely.from_wkb(blob[a:b]) for a, b in zip(offsets[:-1], offsets[1:], strict=True)]
                 if len(offsets) > 1 else [])
        values = {name: arrays.pop(f"epdms_{name}") for name in ARRAY_NAMES}
        return cls(track_ids=tuple(meta["track_ids"]), track_types=tuple(meta["track_types"]),
                   red_light_ids=tuple(meta["red_light_ids"]), red_light_polygons=polys,
                   human_subscores=arrays.pop("epdms_human_subscores", None),
                   human_config_hash=meta.get("human_config_hash"), **values)


def build_epdms_inputs(scene, route_lane_polygons: dict[str, shapely.Geometry],
                       reference_poses: np.ndarray) -> EPDMSInputs:
    """NAVSIM v2's additions for ``scene``'s current frame.

    Args:
        scene: a :class:`~navsafe.data.scene.Scene` with at least 8 future frames and 3 history frames.
        route_lane_polygons: lane (connector) id -> polygon of the interior lanes of the *logged*
            route's roadblocks (``navsafe.pdms.route.load_route`` of the frame's ``roadblock_ids``).
        reference_poses: ``(51, 3)`` v2's PDM-Closed plan (``PDMClosedResult.v2_poses``).
    Raises:
        MetricCacheError: too few history or future frames.
    """
    from navsafe.pdms.gt_tracks import interpolate_gt_tracks
    from navsafe.pdms.metric_cache import MetricCacheError
    from navsafe.pdms.pdm_closed import initial_ego_state

    h = scene.metadata.num_history_frames
    if h < V2_PAST_FRAMES:
        raise MetricCacheError(f"scene {scene.token}: NAVSIM v2's history comfort needs {V2_PAST_FRAMES - 1} past "
                               f"frames, the scene has {h - 1}")
    tracks = interpolate_gt_tracks(scene, V2_OBSERVATION_HORIZON_S)
    n_key = V2_OBSERVATION_STEPS // STEPS_PER_KEY_FRAME + 1  # iterations 0..8
    red_ids: list[str] = []
    red_at: list[set[str]] = []
    for i in range(n_key):
        reds = {str(c) for c, is_red in scene.frames[h - 1 + i].traffic_lights if is_red and str(c) in route_lane_polygons}
        red_at.append(reds)
        red_ids += sorted(reds - set(red_ids))
    steps = np.zeros((V2_OBSERVATION_STEPS, len(red_ids)), dtype=bool)
    for s in range(V2_OBSERVATION_STEPS):
        reds = red_at[s // STEPS_PER_KEY_FRAME]
        steps[s] = [rid in reds for rid in red_ids]
    past = [scene.frames[h - V2_PAST_FRAMES + k] for k in range(V2_PAST_FRAMES)]
    return EPDMSInputs(
        track_ids=tracks.track_ids, track_types=tracks.track_types, track_present=tracks.present,
        track_centers_xy=tracks.centers_xy, track_headings_rad=tracks.headings_rad,
        track_velocities_mps=tracks.velocities_mps, track_lengths_m=tracks.lengths_m,
        track_widths_m=tracks.widths_m, track_heights_m=tracks.heights_m,
        red_light_ids=tuple(red_ids), red_light_polygons=[route_lane_polygons[r] for r in red_ids],
        red_light_steps=steps,
        past_states=np.stack([initial_ego_state(f) for f in past]),
        past_times_us=np.array([int(f.timestamp_us) for f in past], dtype=np.int64),
        human_poses=np.asarray(scene.get_future_trajectory(V2_HUMAN_POSES).poses, dtype=np.float64),
        reference_poses=reference_poses,
    )
