"""PDM-Closed's longitudinal policies: batch IDM along fixed paths with a leading-agent search.

Reimplements NAVSIM v1.1 ``proposal/batch_idm_policy.py`` and ``proposal/pdm_generator.py`` (spec §3.1
step 6). Every proposal is a (path, target speed) pair; its IDM state is ``(progress_m, speed_mps)``
along the path and its pose is ``path.interpolate(progress)``.

Leading agent (``_update_leading_agents``), recomputed at every 2nd step and held in between; at
step 1 it is the zero-initialised row (progress 0, speed 0, rear length 0), NAVSIM's quirk, which
makes the first IDM step brake with the full ``decel_max``:

* the corridor of a path is its "fast" substring from the initial progress to
  ``initial + max_target_speed * 50 * 0.1 s``, buffered by half the ego width with square caps
  (cached per path, as NAVSIM does);
* objects of the forecast occupancy map at the step that intersect the corridor, minus collided
  tokens, are projected (polygon centroid) onto the path; those beyond the proposal's current
  progress are candidates;
* the leader is the candidate nearest (polygon distance) to the ego footprint at the previous step,
  at progress ``ego_progress + distance``; its speed is ``|v| cos(heading_track - heading_ego)`` of the
  t = 0 object for agents, 0 for static objects, and a red light writes no speed; its rear length
  is 0 (both as written: see the stale fields below);
* with no candidate, the "leader" is the path end (progress = path length) with rear length half the
  ego length;
* the fields a proposal does not write keep what the previous proposal of the same path wrote at
  that step (NAVSIM fills one array in its loop over the proposals, see :func:`leading_rows`): a
  leaderless proposal after a led one drives towards the path end at its leader's speed, not 0.
  ``PDMSConfig.fresh_leading_agent_row_per_proposal`` turns this off.

IDM: ``s* = s0 + v T + v (v - v_lead) / (2 sqrt(a b))``, ``s = max(x_lead - x - l_rear, s0)``,
``dv = a (1 - (v / v0)^10 - (s* / s)^2)`` clipped to ``[-b, a]``, explicit Euler with dt = 0.1 s.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
import shapely

from navsafe.errors import NavsafeError
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.footprint import box_corners
from navsafe.pdms.route import PDMPath

RED_LIGHT_TOKEN = "red_light"


@dataclass(frozen=True)
class IDMConfig:
    """PDM-Closed's IDM policies as ``MetricCacheProcessor`` configures them (NAVSIM v1.1)."""

    speed_limit_fractions: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)
    fallback_target_speed_mps: float = 15.0
    min_gap_m: float = 1.0
    headway_s: float = 1.5
    accel_max_mps2: float = 1.5
    decel_max_mps2: float = 3.0
    # batch_idm_policy.propagate: acceleration_exponent = 10 (hard-coded, "TODO: add as parameter")
    acceleration_exponent: float = 10.0
    # PDMGenerator(leading_agent_update_rate=2)
    leading_agent_update_rate: int = 2

    def __post_init__(self) -> None:
        if not self.speed_limit_fractions:
            raise NavsafeError("IDMConfig.speed_limit_fractions: at least one fraction needed")
        if self.leading_agent_update_rate < 1:
            raise NavsafeError("IDMConfig.leading_agent_update_rate: must be >= 1")

    def target_speeds_mps(self, speed_limit_mps: float | None) -> np.ndarray:
        """``BatchIDMPolicy.update``: fractions x speed limit (fallback 15 m/s when the lane has none)."""
        base = self.fallback_target_speed_mps if speed_limit_mps is None else float(speed_limit_mps)
        return np.asarray(self.speed_limit_fractions, dtype=np.float64) * base


DEFAULT_IDM = IDMConfig()


def idm_step(
    progress_m: np.ndarray,
    speed_mps: np.ndarray,
    lead_progress_m: np.ndarray,
    lead_speed_mps: np.ndarray,
    lead_rear_m: np.ndarray,
    target_speed_mps: np.ndarray,
    dt_s: float,
    idm: IDMConfig = DEFAULT_IDM,
) -> tuple[np.ndarray, np.ndarray]:
    """One explicit-Euler IDM step for a batch (``BatchIDMPolicy.propagate``); all arrays ``(P,)``."""
    a, b = idm.accel_max_mps2, idm.decel_max_mps2
    s_star = (
        idm.min_gap_m
        + speed_mps * idm.headway_s
        + (speed_mps * (speed_mps - lead_speed_mps)) / (2 * np.sqrt(a * b))
    )
    s_alpha = np.maximum(lead_progress_m - progress_m - lead_rear_m, idm.min_gap_m)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        accel = a * (
            1 - (speed_mps / target_speed_mps) ** idm.acceleration_exponent - (s_star / s_alpha) ** 2
        )
    accel = np.minimum(np.maximum(accel, -b), a)  # np.clip, without its dispatch overhead
    return progress_m + dt_s * speed_mps, speed_mps + dt_s * accel


def leading_rows(
    progress_m: np.ndarray,
    speed_mps: np.ndarray,
    writes_speed: np.ndarray,
    led: np.ndarray,
    rear_length_m: float,
    fresh: bool = False,
) -> np.ndarray:
    """The ``(P, 3)`` leading-agent rows (progress, speed, rear length) of one path's proposals at one
    update step, in NAVSIM's proposal order (ascending proposal index).

    NAVSIM v1.1 ``PDMGenerator._update_leading_agents`` (``proposal/pdm_generator.py`` L256-312) makes
    ONE ``leading_agent_array`` of zeros before its loop over the proposals of a path and writes only
    some fields per proposal: a proposal with a leader writes progress, and speed unless the leader is a
    red light (L296-303); a proposal without one writes progress = path length and rear length = half
    the ego length (L306-310). Fields it does not write keep what an earlier proposal of the same loop
    left there. So a leaderless proposal carries the speed of the last earlier proposal that wrote one
    (an oncoming leader's -8 m/s, say), a red-light leader does too, and a led proposal after a
    leaderless one carries rear length ``rear_length_m``. ``fresh=True`` (``PDMSConfig.
    fresh_leading_agent_row_per_proposal``) gives every proposal a zero row of its own instead.

    Args:
        progress_m: ``(P,)`` the progress every proposal writes (leader distance or path length).
        speed_mps: ``(P,)`` the speed of proposals with ``writes_speed``; ignored elsewhere.
        writes_speed: ``(P,)`` bool, a leader that is not a red light.
        led: ``(P,)`` bool, a leader (object, agent or red light) ahead.
        rear_length_m: what a leaderless proposal writes as rear length.
    """
    n = len(progress_m)
    rows = np.zeros((n, 3), dtype=np.float64)
    rows[:, 0] = progress_m
    if fresh:
        rows[writes_speed, 1] = speed_mps[writes_speed]
        rows[~led, 2] = rear_length_m
        return rows
    pos = np.arange(n)
    last_speed_writer = np.maximum.accumulate(np.where(writes_speed, pos, -1)) if n else pos
    has_speed = last_speed_writer >= 0
    rows[has_speed, 1] = speed_mps[last_speed_writer[has_speed]]
    rear_written = np.logical_or.accumulate(~led) if n else led
    rows[rear_written, 2] = rear_length_m
    return rows


class ForecastOccupancy(Protocol):
    """What the generator needs from PDM-Closed's observation (see ``pdm_closed.ForecastObservation``)."""

    collided_tokens: frozenset[str]

    def tokens_at(self, time_idx: int) -> Sequence[str]: ...

    def polygons_at(self, time_idx: int) -> np.ndarray: ...

    def centroids_at(self, time_idx: int) -> np.ndarray: ...

    def intersecting(self, time_idx: int, geometry: shapely.Geometry) -> np.ndarray: ...

    def intersecting_each(self, time_idx: int, geometries: np.ndarray) -> list[np.ndarray]: ...

    def lead_speed_mps(self, token: str, ego_heading_rad: float) -> float: ...

    def lead_speeds_mps(self, positions: np.ndarray, ego_headings_rad: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def ego_footprint(pose: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG) -> shapely.Polygon:
    """nuplan ``CarFootprint.build_from_rear_axle(pose).geometry`` for a ``(3,)`` rear-axle pose."""
    d = config.rear_axle_to_center_m
    center = np.array([pose[0] + d * np.cos(pose[2]), pose[1] + d * np.sin(pose[2])])
    corners = box_corners(
        center, np.asarray(pose[2]), np.asarray(config.vehicle_length_m), np.asarray(config.vehicle_width_m)
    )
    return shapely.Polygon(corners)


def ego_footprints(poses: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG) -> np.ndarray:
    """:func:`ego_footprint` of ``(P, 3)`` rear-axle poses at once: ``(P,)`` shapely polygons."""
    d = config.rear_axle_to_center_m
    centers = np.column_stack([poses[:, 0] + d * np.cos(poses[:, 2]), poses[:, 1] + d * np.sin(poses[:, 2])])
    n = len(poses)
    corners = box_corners(centers, poses[:, 2], np.full(n, config.vehicle_length_m), np.full(n, config.vehicle_width_m))
    return shapely.polygons(corners)


class ProposalGenerator:
    """NAVSIM's ``PDMGenerator``: unrolls ``len(paths) * len(target speeds)`` proposals.

    Proposal ``i`` follows path ``i // n_speeds`` with target speed ``i % n_speeds`` (lateral-major, as
    ``PDMProposalManager``). Arrays (``P`` proposals, ``num_poses + 1`` steps, global frame, rear axle):
    ``poses (P, T, 3)``, ``idm_states (P, T, 2)`` (progress, speed), ``leading (P, T, 3)`` (progress,
    speed, rear length).
    """

    def __init__(
        self,
        paths: Sequence[PDMPath],
        target_speeds_mps: np.ndarray,
        observation: ForecastOccupancy,
        idm: IDMConfig = DEFAULT_IDM,
        config: PDMSConfig = DEFAULT_CONFIG,
        trajectory_num_poses: int = 50,
        interval_s: float = 0.1,
    ) -> None:
        self.paths = list(paths)
        self.target_speeds_mps = np.asarray(target_speeds_mps, dtype=np.float64)
        self.n_speeds = len(self.target_speeds_mps)
        self.n_proposals = len(self.paths) * self.n_speeds
        self.observation = observation
        self.idm = idm
        self.config = config
        self.trajectory_num_poses = trajectory_num_poses
        self.interval_s = interval_s
        t = trajectory_num_poses + 1
        self.poses = np.zeros((self.n_proposals, t, 3), dtype=np.float64)
        self.idm_states = np.zeros((self.n_proposals, t, 2), dtype=np.float64)
        self.leading = np.zeros((self.n_proposals, t, 3), dtype=np.float64)
        self._corridors: dict[int, shapely.Geometry] = {}
        self._lengths: dict[int, float] = {}
        self._located: dict[int, dict[tuple[float, float], float]] = {}
        self._usable_of: tuple[Sequence[str], np.ndarray] | None = None  # (tokens, not collided)
        # proposal i's target speed (i % n_speeds), for every proposal at once
        self._targets = np.tile(self.target_speeds_mps, len(self.paths))
        self._corridor_arrays: dict[tuple[int, ...], np.ndarray] = {}
        self.num_generated = 0

    # ------------------------------------------------------------------ public
    def generate(self, rear_axle: np.ndarray, speed_mps: float, num_poses: int = 40) -> np.ndarray:
        """Unroll every proposal for ``num_poses`` steps from the ego state; returns ``poses``.

        NAVSIM unrolls one path's proposals after the other; each proposal depends only on its own
        state and the (fixed) forecast, so stepping all of them together gives the same numbers.

        Args:
            rear_axle: ``(3,)`` global rear-axle pose; ``speed_mps``: rear-axle vx.
        """
        point = shapely.Point(float(rear_axle[0]), float(rear_axle[1]))
        for lateral, path in enumerate(self.paths):
            idcs = self._batch(lateral)
            progress = float(shapely.line_locate_point(path.linestring, point))
            self.idm_states[idcs, 0, 0] = progress
            self.idm_states[idcs, 0, 1] = speed_mps
            self.poses[idcs, 0] = path.interpolate([progress])[0]
        every = np.arange(self.n_proposals)
        groups = self._groups(every)
        for time_idx in range(1, num_poses + 1):
            self._step(every, time_idx, groups, full=True)
        self._fill_poses(groups, 1, num_poses + 1)
        self.num_generated = num_poses
        return self.poses

    def extend(self, proposal_idx: int) -> np.ndarray:
        """``generate_trajectory``: continue proposal ``proposal_idx`` to ``trajectory_num_poses``;
        returns its ``(trajectory_num_poses + 1, 3)`` poses."""
        idcs = np.array([proposal_idx])
        for time_idx in range(self.num_generated + 1, self.trajectory_num_poses + 1):
            self._step(idcs, time_idx)
        self._fill_poses(self._groups(idcs), self.num_generated + 1, self.trajectory_num_poses + 1)
        return self.poses[proposal_idx].copy()

    def _fill_poses(self, groups: list[tuple[int, np.ndarray]], start: int, stop: int) -> None:
        """``poses[:, start:stop]`` of the groups' proposals from their IDM progress, one path
        interpolation per path for all steps. A pose is a function of its progress alone, so this
        equals interpolating step by step; the steps themselves need poses only where a leader is
        measured (:meth:`_update_leading` interpolates those)."""
        if stop <= start:
            return
        for lateral, sel in groups:
            progress = self.idm_states[sel, start:stop, 0]
            self.poses[sel, start:stop] = self.paths[lateral].interpolate(progress.reshape(-1)).reshape(
                len(sel), stop - start, 3)

    # ------------------------------------------------------------------ internals
    def _batch(self, lateral: int) -> np.ndarray:
        return np.arange(lateral * self.n_speeds, (lateral + 1) * self.n_speeds)

    def _groups(self, idcs: np.ndarray) -> list[tuple[int, np.ndarray]]:
        """``idcs`` split by path: ``[(lateral, proposal indices), ...]``."""
        laterals = idcs // self.n_speeds
        return [(int(lat), idcs[laterals == lat]) for lat in np.unique(laterals)]

    def _step(self, idcs: np.ndarray, time_idx: int, groups: list[tuple[int, np.ndarray]] | None = None,
              full: bool = False) -> None:
        """IDM step ``time_idx`` of proposals ``idcs``; ``full``: ``idcs`` is every proposal in order
        (then rows are read and written through slices, without fancy indexing)."""
        groups = self._groups(idcs) if groups is None else groups
        self._update_leading(groups, time_idx, full)
        rows = slice(None) if full else idcs
        prev = self.idm_states[rows, time_idx - 1]
        lead = self.leading[rows, time_idx]
        progress, speed = idm_step(
            prev[:, 0],
            prev[:, 1],
            lead[:, 0],
            lead[:, 1],
            lead[:, 2],
            self._targets[rows],
            self.interval_s,
            self.idm,
        )
        self.idm_states[rows, time_idx, 0] = progress
        self.idm_states[rows, time_idx, 1] = speed

    def corridor(self, lateral: int) -> shapely.Geometry:
        """``_get_driving_corridor`` of path ``lateral`` (needs its initial progress set)."""
        if lateral not in self._corridors:
            path = self.paths[lateral]
            start = self.idm_states[lateral * self.n_speeds, 0, 0]
            end = (
                start
                + abs(float(np.max(self.target_speeds_mps))) * self.trajectory_num_poses * self.interval_s
            )
            line = path.substring(start, end)
            self._corridors[lateral] = shapely.buffer(
                line, self.config.vehicle_width_m / 2, cap_style="square"
            )
        return self._corridors[lateral]

    def _path_length(self, lateral: int) -> float:
        """``path.length`` as NAVSIM reads it (the shapely LineString's), cached per path."""
        if lateral not in self._lengths:
            self._lengths[lateral] = float(shapely.length(self.paths[lateral].linestring))
        return self._lengths[lateral]

    def _locate(self, lateral: int, points: np.ndarray) -> np.ndarray:
        """``line_locate_point`` of ``(K,)`` shapely points on path ``lateral``, remembered per point
        coordinates: objects that stand still (parked cars, cones, red lights) are located once,
        not at every update step (a point's arc length depends on its coordinates alone)."""
        memo = self._located.setdefault(lateral, {})
        keys = [tuple(xy) for xy in shapely.get_coordinates(points).tolist()]
        missing = [i for i, key in enumerate(keys) if key not in memo]
        if missing:
            located = shapely.line_locate_point(self.paths[lateral].linestring, points[missing])
            for i, value in zip(missing, located.tolist()):
                memo[keys[i]] = value
        return np.array([memo[key] for key in keys], dtype=np.float64)

    def _usable(self, tokens: Sequence[str]) -> np.ndarray:
        """``(K,)`` bool: the objects of ``tokens`` that are not collided (kept while the tokens are)."""
        cached = self._usable_of
        if cached is None or cached[0] is not tokens:
            collided = self.observation.collided_tokens
            cached = (tokens, np.fromiter((t not in collided for t in tokens), dtype=bool, count=len(tokens)))
            self._usable_of = cached
        return cached[1]

    def _corridors_of(self, groups: list[tuple[int, np.ndarray]]) -> np.ndarray:
        """``(G,)`` object array of the groups' corridors (one array per set of paths, kept)."""
        key = tuple(lateral for lateral, _ in groups)
        if key not in self._corridor_arrays:
            corridors = np.empty(len(groups), dtype=object)
            corridors[:] = [self.corridor(lateral) for lateral in key]
            self._corridor_arrays[key] = corridors
        return self._corridor_arrays[key]

    def _update_leading(self, groups: list[tuple[int, np.ndarray]], time_idx: int, full: bool = False) -> None:
        """The leading-agent rows of ``groups``' proposals at ``time_idx`` (NAVSIM's per-path loop,
        with the STRtree query, the ego footprints and the distances of all paths in one call each).
        ``full``: the groups hold every proposal."""
        if time_idx % self.idm.leading_agent_update_rate != 0:
            if full:
                self.leading[:, time_idx] = self.leading[:, time_idx - 1]
                return
            for _, sel in groups:
                self.leading[sel, time_idx] = self.leading[sel, time_idx - 1]
            return
        obs = self.observation
        tokens = obs.tokens_at(time_idx)
        usable = self._usable(tokens)
        hits_of = obs.intersecting_each(time_idx, self._corridors_of(groups))
        half_length = self.config.vehicle_length_m / 2
        # per path: its candidates, which proposals they lead, and the led proposals' poses
        plan = []
        led_poses = []
        for g, (lateral, sel) in enumerate(groups):
            hits = hits_of[g]
            keep = hits[usable[hits]] if len(hits) else hits
            if not len(keep):
                # no candidate: every proposal writes the path end and half the ego length, and none
                # writes a speed (what leading_rows gives when no proposal is led, fresh or not)
                self.leading[sel, time_idx] = (self._path_length(lateral), 0.0, half_length)
                plan.append(None)
                continue
            ego_progress = self.idm_states[sel, time_idx - 1, 0]
            object_progress = self._locate(lateral, obs.centroids_at(time_idx)[keep])
            ahead = object_progress[None, :] > ego_progress[:, None]  # (proposals, candidates)
            led = ahead.any(axis=1)
            n_led = int(np.count_nonzero(led))
            if n_led:
                # = poses[.., time_idx - 1]
                led_poses.append(self.paths[lateral].interpolate(self.idm_states[sel[led], time_idx - 1, 0]))
            plan.append((keep, ahead, led, n_led, ego_progress))
        if led_poses:
            poses = np.concatenate(led_poses)
            footprints = ego_footprints(poses, self.config)
            polygons = obs.polygons_at(time_idx)
            rows, cols = [], []
            first = 0
            for keep, _, _, n_led, _ in (p for p in plan if p is not None):
                if n_led:
                    rows.append(np.repeat(np.arange(first, first + n_led), len(keep)))
                    cols.append(np.tile(keep, n_led))
                    first += n_led
            flat = shapely.distance(footprints[np.concatenate(rows)], polygons[np.concatenate(cols)])
        first = flat_at = 0
        for (lateral, sel), planned in zip(groups, plan):
            if planned is None:
                continue
            keep, ahead, led, n_led, ego_progress = planned
            progress = np.full(len(sel), self._path_length(lateral))
            # the speed a proposal writes: its leader's projected speed; red lights write none
            speed = np.zeros(len(sel), dtype=np.float64)
            writes_speed = np.zeros(len(sel), dtype=bool)
            if n_led:
                distances = flat[flat_at:flat_at + n_led * len(keep)].reshape(n_led, len(keep))
                flat_at += n_led * len(keep)
                distances = np.where(ahead[led], distances, np.inf)
                arg = np.argmin(distances, axis=1)  # the first nearest, in candidate order as NAVSIM
                progress[led] = ego_progress[led] + distances[np.arange(n_led), arg]
                nearest = keep[arg]  # (n_led,) positions in tokens
                led_rows = np.flatnonzero(led)
                speeds, writes = obs.lead_speeds_mps(nearest, poses[first:first + n_led, 2])
                speed[led_rows[writes]] = speeds[writes]
                writes_speed[led_rows] = writes
                first += n_led
            self.leading[sel, time_idx] = leading_rows(
                progress, speed, writes_speed, led, half_length,
                fresh=self.config.fresh_leading_agent_row_per_proposal,
            )
