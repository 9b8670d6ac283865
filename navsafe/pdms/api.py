"""The one public scoring function: N agent trajectories against one scene's scoring context."""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pandas as pd

from navsafe.errors import NavsafeError
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.interpolation import interpolate_poses, interpolate_trajectories
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.observation import Observation
from navsafe.pdms.scorer import aggregate, score_states
from navsafe.pdms.simulation import simulate_with_trig
from navsafe.pdms.states import RESULT_COLUMNS, State

#: BLAS threads while scoring. The kernels are small matrix products (41 x 41 filters, 40 x 40 fits)
#: for which OpenBLAS threads only add contention (10-20x slower on a busy 2-core machine); scale out
#: over scenes with processes instead. ``None`` leaves the BLAS settings alone.
BLAS_THREADS: int | None = 1


@lru_cache(maxsize=1)
def _threadpool_controller():
    try:
        from threadpoolctl import ThreadpoolController
    except ImportError:  # optional: without it BLAS keeps its own thread count
        return None
    return ThreadpoolController()


#: set once :func:`limit_blas_for_process` has limited this process's BLAS for good
_PROCESS_LIMITED: list[int] = []


def limit_blas_for_process() -> None:
    """Limit BLAS to :data:`BLAS_THREADS` for the rest of this process (a scoring worker's), so
    that :func:`score_trajectories` need not set and restore the limit on every call (about 0.3 ms,
    a tenth of scoring one trajectory). Library callers who do not call it keep their own BLAS
    settings outside :func:`score_trajectories`."""
    controller = _threadpool_controller() if BLAS_THREADS is not None else None
    if controller is not None and os.getpid() not in _PROCESS_LIMITED:
        controller.limit(limits=BLAS_THREADS, user_api="blas")  # not restored: for the whole process
        _PROCESS_LIMITED.append(os.getpid())


def _blas_limit():
    controller = _threadpool_controller() if BLAS_THREADS is not None else None
    if controller is None or os.getpid() in _PROCESS_LIMITED:
        return contextlib.nullcontext()
    return controller.limit(limits=BLAS_THREADS, user_api="blas")


#: Column index of the result table (built once: inferring the column dtype each call costs ~25 us).
_RESULT_INDEX = pd.Index(list(RESULT_COLUMNS))


@dataclass(frozen=True, eq=False)
class ScoringContext:
    """Everything NAVSIM's metric cache holds for one token.

    Attributes:
        initial_state: ``(len(State),)`` logged initial ego state, global frame, rear axle
            (x, y, heading, vx, vy, ax, ay, steering angle, steering rate, yaw rate, yaw accel).
        reference_states: ``(num_poses + 1, len(State))`` PDM-Closed reference, already interpolated
            to 10 Hz (NAVSIM's ``get_trajectory_as_array`` of the cached trajectory); only poses matter.
        observation: the tracks (51 steps).
        map_context: drivable-map polygons, route lane ids, centerline.
        timestamp_us: time of the initial state (enters NAVSIM's int-microsecond truncation).
        config: the PDMS constants.
    """

    initial_state: np.ndarray
    reference_states: np.ndarray
    observation: Observation
    map_context: MapContext
    timestamp_us: int = 0
    config: PDMSConfig = DEFAULT_CONFIG

    def __post_init__(self) -> None:
        init = np.asarray(self.initial_state, dtype=np.float64)
        if init.shape != (len(State),) or not np.isfinite(init).all():
            raise NavsafeError(f"initial_state: expected {len(State)} finite values, got shape {init.shape}")
        ref = np.asarray(self.reference_states, dtype=np.float64)
        expected = (self.config.num_poses + 1, len(State))
        if ref.shape != expected or not np.isfinite(ref[:, :3]).all():
            raise NavsafeError(f"reference_states: expected shape {expected} with finite poses, got {ref.shape}")
        if self.observation.num_steps < self.config.num_observation_steps:
            raise NavsafeError(
                f"observation: needs {self.config.num_observation_steps} steps, has {self.observation.num_steps}"
            )
        if int(self.timestamp_us) < 0:
            raise NavsafeError("timestamp_us: must be >= 0")
        for name, arr in (("initial_state", init), ("reference_states", ref)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @classmethod
    def from_reference_poses(cls, initial_state: np.ndarray, reference_poses: np.ndarray,
                             observation: Observation, map_context: MapContext, interval_s: float = 0.5,
                             timestamp_us: int = 0, config: PDMSConfig = DEFAULT_CONFIG) -> ScoringContext:
        """Build the reference states from ``(K, 3)`` ego-frame poses, interpolated as an agent's are."""
        ref = interpolate_trajectories(np.asarray(reference_poses)[None], initial_state, interval_s,
                                       timestamp_us, config)[0]
        return cls(np.asarray(initial_state, dtype=np.float64), ref, observation, map_context,
                   timestamp_us, config)


def score_trajectories(trajectories: np.ndarray, context: ScoringContext, interval_s: float = 0.5,
                       batch_size: int = 2048) -> pd.DataFrame:
    """NAVSIM v1.1 PDM Score of N agent trajectories in one scene.

    Each trajectory is interpolated, tracked by the LQR controller on the kinematic bicycle and scored
    exactly as NAVSIM scores the pair (PDM-Closed reference, that trajectory); the reference is
    simulated once per batch alongside the proposals.

    Args:
        trajectories: ``(N, K, 3)`` (or ``(K, 3)``) rear-axle poses (x, y, heading) in the ego frame at
            ``interval_s, 2 interval_s, ...`` (NAVSIM: K = 8, 0.5 s).
        context: the scene.
        interval_s: pose spacing of ``trajectories``; ``K * interval_s`` must be NAVSIM's horizon
            (4 s), else a ``ValueError`` says which interval fits (a 40-pose 10 Hz vocabulary scored
            with the default 0.5 s would otherwise be read as 20 s and scored silently wrong).
        batch_size: proposals per simulation/scoring batch (bounds memory; results do not depend on it).
    Returns:
        DataFrame with N rows and columns ``no_at_fault_collisions, drivable_area_compliance,
        ego_progress, time_to_collision_within_bound, comfort, driving_direction_compliance, score,
        progress_raw_m``.
    """
    traj = validated_trajectories(trajectories, interval_s, context.config)
    if batch_size < 1:
        raise NavsafeError("batch_size: must be >= 1")
    cfg = context.config
    parts: list[dict[str, np.ndarray]] = []
    if len(traj) > batch_size or len(traj) * traj.shape[1] >= 10_000:
        hint_query_region(traj, context)
    with _blas_limit():
        for start in range(0, len(traj), batch_size):
            chunk = traj[start : start + batch_size]
            refs = interpolate_poses(chunk, context.initial_state, interval_s, context.timestamp_us, cfg)
            poses = with_reference(refs, context)
            states, cos, sin = simulate_with_trig(poses, context.initial_state, cfg)  # the tracker follows the poses
            parts.append(aggregate(score_states(states, context.observation, context.map_context, cfg, (cos, sin)),
                                   cfg))
    table = np.column_stack([np.concatenate([p[c] for p in parts]) if parts else np.zeros(0)
                             for c in RESULT_COLUMNS])
    return pd.DataFrame(table, columns=_RESULT_INDEX)


def validated_trajectories(trajectories: np.ndarray, interval_s: float, config: PDMSConfig) -> np.ndarray:
    """``(N, K, 3)`` float64 trajectories (a ``(K, 3)`` one gets a batch axis), checked: finite, and
    ``K * interval_s`` equal to NAVSIM's horizon; a ``ValueError`` says what is wrong."""
    traj = np.asarray(trajectories, dtype=np.float64)
    if traj.ndim == 2:
        traj = traj[None]
    if traj.ndim != 3 or traj.shape[-1] != 3 or traj.shape[1] < 1:
        raise NavsafeError(f"trajectories: expected shape (N, K, 3), got {np.shape(trajectories)}")
    if not np.isfinite(traj).all():
        raise NavsafeError("trajectories: contain non-finite values")
    span_s = traj.shape[1] * interval_s
    if interval_s <= 0 or abs(span_s - config.horizon_s) > 1e-6:
        raise NavsafeError(
            f"trajectories: {traj.shape[1]} poses at interval_s={interval_s} span {span_s:g} s, but NAVSIM scores "
            f"{config.horizon_s:g} s (e.g. 8 poses at 0.5 s, or 40 at 0.1 s); for {traj.shape[1]} poses pass "
            f"interval_s={config.horizon_s / traj.shape[1]:g}")
    return traj


def with_reference(refs: np.ndarray, context: ScoringContext) -> np.ndarray:
    """``(N + 1, T, 3)`` poses: the reference in row 0, then the interpolated proposals ``refs``
    ``(N, T, 3)``, as a view of a channel-major array (as the interpolation returns them)."""
    block = np.empty((State.HEADING + 1, len(refs) + 1, refs.shape[1]), dtype=np.float64)
    block[:, 0] = context.reference_states[:, : State.HEADING + 1].T
    block[:, 1:] = refs.transpose(2, 0, 1)
    return block.transpose(1, 2, 0)


def hint_query_region(traj: np.ndarray, context: ScoringContext) -> None:
    """Tell the map where the footprints of all batches will lie: the bounding box of the agent poses
    and the reference in the global frame (interpolation stays inside it; tracking error and the
    footprint fit in the map's grid margin, and any point beyond is still answered exactly)."""
    x0, y0, h0 = context.initial_state[: State.HEADING + 1]
    c, s = np.cos(h0), np.sin(h0)
    px, py = traj[..., 0], traj[..., 1]
    gx = x0 + c * px - s * py
    gy = y0 + s * px + c * py
    ref = context.reference_states
    context.map_context.expect_membership_queries(
        min(gx.min(), ref[:, State.X].min(), x0), min(gy.min(), ref[:, State.Y].min(), y0),
        max(gx.max(), ref[:, State.X].max(), x0), max(gy.max(), ref[:, State.Y].max(), y0))
