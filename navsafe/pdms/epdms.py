"""NAVSIM v2's Extended PDM Score (EPDMS), first stage, with log-replay background traffic.

Reproduces autonomousvision/navsim main (0a380a9): ``PDMScorer.score_proposals``
(``navsim/planning/simulation/planner/pdm_planner/scoring/pdm_scorer.py``), ``pdm_score`` with its
human-penalty filter (``navsim/evaluate/pdm_score.py``), ``LogReplayTrafficAgents``, the two-frame
extended comfort of ``SceneAggregator`` and ``compute_final_scores`` of
``navsim/planning/script/run_pdm_score_one_stage.py`` (``traffic_agents: non_reactive``, the default of
``default_common.yaml``). The rules, with their source lines, are in docs/metrics.md ("NAVSIM v2: EPDMS")::

    EPDMS = NC * DAC * DDC * TLC * (5 EP + 5 TTC + 2 LK + 2 HC + 2 EC) / 16

(``/ 14`` without EC where a token has no frame 0.5 s before it among the scored ones).

What is shared with v1.1 (:mod:`navsafe.pdms.scorer`): the interpolation and the LQR tracker, the ego
areas, NC, DAC and the raw progress. What v2 changes: the observation (41 steps, tracks overlapping the
ego at t = 0 removed), EP's normalisation (the raw progress is divided, not the masked one), DDC (steps
in an intersection do not count; a multiplier now), TTC (only steps 0..31), comfort (history comfort:
the accelerations at the box centre, short filter windows, padded with the logged past), and the new
TLC, LK and EC. Arrays are ``(N proposals, T steps)``; states are global-frame, rear-axle.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd
import shapely

from navsafe.errors import NavsafeError
from navsafe.geometry import planar_norm, wrap_angle
from navsafe.pdms.api import _blas_limit, validated_trajectories, with_reference
from navsafe.pdms.areas import ego_areas
from navsafe.pdms.box_hits import ego_frame, rectangle_table
from navsafe.pdms.collisions import no_at_fault_collisions
from navsafe.pdms.comfort import _phase_unwrap, derivative_step_s, savgol_matrix
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.dac import drivable_area_compliance
from navsafe.pdms.ddc import _window_sums
from navsafe.pdms.epdms_inputs import V2_OBSERVATION_STEPS, EPDMSInputs
from navsafe.pdms.footprint import ego_footprint
from navsafe.pdms.interpolation import _interp1d_linear, interpolate_poses
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.observation import Observation
from navsafe.pdms.progress import raw_progress
from navsafe.pdms.scorer import MetricArrays
from navsafe.pdms.simulation import simulate_with_trig
from navsafe.pdms.states import BoxPoint, EgoArea, MapLayer, State
from navsafe.pdms.ttc import time_to_collision


@dataclass(frozen=True)
class EPDMSConfig:
    """NAVSIM v2's constants (``PDMScorerConfig`` and ``scorer/pdm_scorer.yaml``; comfort thresholds from
    ``pdm_comfort_metrics.py``; the adjacency gap from ``infer_start_adjacent_mapping``)."""

    progress_weight: float = 5.0
    ttc_weight: float = 5.0
    lane_keeping_weight: float = 2.0
    history_comfort_weight: float = 2.0
    two_frame_extended_comfort_weight: float = 2.0
    driving_direction_horizon_s: float = 1.0
    driving_direction_compliance_threshold_m: float = 2.0
    driving_direction_violation_threshold_m: float = 6.0
    progress_distance_threshold_m: float = 5.0
    lane_keeping_deviation_limit_m: float = 0.5
    lane_keeping_horizon_s: float = 2.0
    #: ``future_collision_horizon_window``: TTC looks 0, 3, 6, 9 steps ahead and scores steps 0 .. 40 - 9
    ttc_last_step: int = 31
    #: ``human_penalty_filter: True`` in scorer/pdm_scorer.yaml
    human_penalty_filter: bool = True
    #: NAVSIM main (after the fix of issue #151, 359c7f7, 2025-09-29) recomputes the multiplier and the
    #: weighted metrics from the exempted subscores, so the exemption reaches the score. Before it (v2.0 ..
    #: v2.2) only the subscore columns were set to 1 and the score stayed the unfiltered one: ``False``
    #: reproduces numbers computed then
    human_filter_reaches_score: bool = True
    #: comfort (``_extract_ego_acceleration`` window 8, ``_extract_ego_jerk`` window 15,
    #: ``_approximate_derivatives`` default 5 for the yaw, which ``_extract_ego_yaw_rate`` does not pass on)
    accel_window: int = 8
    jerk_window: int = 15
    yaw_window: int = 5
    #: two-frame extended comfort: RMS of the differences, at most these
    ec_acceleration_mps2: float = 0.7
    ec_jerk_mps3: float = 0.5
    ec_yaw_rate_radps: float = 0.1
    ec_yaw_accel_radps2: float = 0.1
    #: ``infer_start_adjacent_mapping(time_gap_threshold=0.55)``
    adjacent_max_gap_s: float = 0.55

    @property
    def weights(self) -> np.ndarray:
        """``(5,)`` EP, TTC, LK, HC, EC (``WeightedMetricIndex`` order)."""
        return np.array([self.progress_weight, self.ttc_weight, self.lane_keeping_weight,
                         self.history_comfort_weight, self.two_frame_extended_comfort_weight])

    def config_hash(self) -> str:
        return hashlib.sha256(json.dumps(asdict(self), sort_keys=True).encode()).hexdigest()[:16]

    def human_metrics_hash(self) -> str:
        """Hash of the constants the human's filter subscores depend on (what a cache stores them under):
        not the weights, the filter switches, EC's thresholds or the adjacency gap."""
        skip = {"progress_weight", "ttc_weight", "lane_keeping_weight", "history_comfort_weight",
                "two_frame_extended_comfort_weight", "human_penalty_filter", "human_filter_reaches_score",
                "ec_acceleration_mps2", "ec_jerk_mps3", "ec_yaw_rate_radps", "ec_yaw_accel_radps2", "adjacent_max_gap_s"}
        kept = {k: v for k, v in asdict(self).items() if k not in skip}
        return hashlib.sha256(json.dumps(kept, sort_keys=True).encode()).hexdigest()[:16]


DEFAULT_EPDMS = EPDMSConfig()

#: first-stage subscores, NAVSIM v2's ``PDMResults`` names and order
SUBSCORES = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
             "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping",
             "history_comfort")
MULTIPLIERS = SUBSCORES[:4]
WEIGHTED = ("ego_progress", "time_to_collision_within_bound", "lane_keeping", "history_comfort",
            "two_frame_extended_comfort")


@dataclass(frozen=True, eq=False)
class V2Base:
    """What v2's scoring reads of a token besides :class:`EPDMSInputs`: the initial ego state ``(len(State),)``,
    v2's PDM-Closed reference ``(41, len(State))``, the drivable map, the timestamp and the constants."""

    initial_state: np.ndarray
    reference_states: np.ndarray
    map_context: MapContext
    timestamp_us: int
    config: PDMSConfig = DEFAULT_CONFIG


@dataclass(frozen=True, eq=False)
class EPDMSContext:
    """One token's NAVSIM v2 metric cache as the scorer needs it.

    Attributes:
        base: initial state, v2's PDM-Closed plan as the reference, drivable map, timestamp
            (:class:`V2Base`).
        observation: the 41-step observation after log replay (tracks overlapping the ego box at t = 0
            removed from every step, ``LogReplayTrafficAgents.simulate_environment``).
        inputs: the rest of v2's cache (red lights, the logged past, the human trajectory).
        synthetic: a second-stage scene (NAVSIM: a 17-character token): no human-penalty filter
            (``pdm_score`` applies it to ``SceneFrameType.ORIGINAL`` only).
    """

    base: V2Base
    observation: Observation
    inputs: EPDMSInputs
    synthetic: bool = False

    @classmethod
    def from_cache(cls, cache, config: PDMSConfig = DEFAULT_CONFIG, map_context: MapContext | None = None) -> EPDMSContext:
        """From a :class:`~navsafe.pdms.metric_cache.MetricCache` that carries :class:`EPDMSInputs`;
        ``map_context``: the cache's, already built (a PDMS context of the same cache has one: its lazily
        built membership grids are then shared)."""
        if cache.epdms is None:
            raise NavsafeError(f"token {cache.token}: its metric cache has no NAVSIM v2 inputs (made by hand?); "
                               "build it with `navsafe pdms cache` (or let `navsafe eval` build it)")
        from navsafe.pdms.gt_tracks import sample_pose_trajectory

        e = cache.epdms
        reference = sample_pose_trajectory(e.reference_poses, cache.trajectory_times_us, cache.timestamp_us, config)
        base = V2Base(np.asarray(cache.initial_state, dtype=np.float64), reference, map_context or cache.map_context(),
                      int(cache.timestamp_us), config)
        from navsafe.data.two_stage import is_synthetic_token

        return cls(base, log_replay_observation(e, cache.initial_state, config), e, is_synthetic_token(cache.token))


def log_replay_observation(inputs: EPDMSInputs, initial_state: np.ndarray,
                           config: PDMSConfig = DEFAULT_CONFIG) -> Observation:
    """The 41-step observation without the tracks whose box at step 0 intersects the ego's (a shapely
    ``intersects``, touching included), as ``LogReplayTrafficAgents`` drops them."""
    keep = np.ones(len(inputs.track_ids), dtype=bool)
    if len(keep):
        ego = ego_footprint(np.asarray(initial_state, dtype=np.float64)[None, None], config).coords[0, 0]
        ego_box = shapely.Polygon(ego[: BoxPoint.CENTER])
        full = Observation.from_boxes(inputs.track_ids, inputs.track_types, inputs.track_centers_xy,
                                      inputs.track_headings_rad, inputs.track_lengths_m, inputs.track_widths_m,
                                      inputs.track_velocities_mps, inputs.track_present, config)
        at0 = np.flatnonzero(inputs.track_present[0])
        if len(at0):
            boxes = shapely.polygons(full.corners[0, at0])
            keep[at0[shapely.intersects(boxes, ego_box)]] = False
    cols = np.flatnonzero(keep)
    return Observation.from_boxes([inputs.track_ids[i] for i in cols], [inputs.track_types[i] for i in cols],
                                  inputs.track_centers_xy[:, cols], inputs.track_headings_rad[:, cols],
                                  inputs.track_lengths_m[cols], inputs.track_widths_m[cols],
                                  inputs.track_velocities_mps[:, cols], inputs.track_present[:, cols], config)


# ----------------------------------------------------------------------------------- the metrics
def _savgol(signal: np.ndarray, window: int, poly: int, deriv: int = 0, delta: float = 1.0) -> np.ndarray:
    n_time = signal.shape[-1]
    return signal @ savgol_matrix(n_time, min(window, n_time), poly, deriv, delta).T


def comfort_checks_v2(states: np.ndarray, config: PDMSConfig = DEFAULT_CONFIG,
                      epdms: EPDMSConfig = DEFAULT_EPDMS) -> np.ndarray:
    """``(N, 6) bool`` v2's ``ego_is_comfortable`` on ``(N, T, len(State))`` states 0.1 s apart: lon accel,
    lat accel, jerk magnitude, lon jerk, yaw accel, yaw rate within NAVSIM's bounds at every step.

    v2 moves the x/y accelerations to the box centre (``state_array_to_center_state_array``:
    ``ax + d w^2 + d dw/dt``, ``ay`` unchanged, d = 1.461 m) and filters with window min(8, T) (jerk's
    derivative min(15, T), the yaw 5); the magnitude uses the rear-axle values."""
    n_time = states.shape[1]
    dec, poly = config.comfort_decimals, config.comfort_poly_order
    dx = derivative_step_s(n_time, config)
    d = config.rear_axle_to_center_m
    w, dw = states[..., State.ANGULAR_VELOCITY], states[..., State.ANGULAR_ACCELERATION]
    ax, ay = states[..., State.ACCELERATION_X], states[..., State.ACCELERATION_Y]
    ax_center = ax + d * w**2 + d * dw

    def accel(signal):
        return np.round(_savgol(signal, epdms.accel_window, poly), dec)

    def jerk(smoothed):
        return np.round(_savgol(smoothed, epdms.jerk_window, poly, 1, dx), dec)

    lon = accel(ax_center)
    lat = accel(ay)
    heading = _phase_unwrap(states[..., State.HEADING])
    yaw_accel = np.round(_savgol(heading, epdms.yaw_window, config.comfort_yaw_accel_poly_order, 2, dx), dec)
    yaw_rate = np.round(_savgol(heading, epdms.yaw_window, poly, 1, dx), dec)

    def within(values, low, high):
        return np.all((values > low) & (values < high), axis=-1)

    return np.stack([
        within(lon, config.min_lon_accel_mps2, config.max_lon_accel_mps2),
        within(lat, -config.max_abs_lat_accel_mps2, config.max_abs_lat_accel_mps2),
        within(jerk(accel(planar_norm(ax, ay))), -config.max_abs_mag_jerk_mps3, config.max_abs_mag_jerk_mps3),
        within(jerk(lon), -config.max_abs_lon_jerk_mps3, config.max_abs_lon_jerk_mps3),
        within(yaw_accel, -config.max_abs_yaw_accel_radps2, config.max_abs_yaw_accel_radps2),
        within(yaw_rate, -config.max_abs_yaw_rate_radps, config.max_abs_yaw_rate_radps),
    ], axis=-1)


def history_states(inputs: EPDMSInputs, timestamp_us: int) -> np.ndarray:
    """``(14, len(State))`` the logged ego at t - 1.5 .. t - 0.2 s every 0.1 s, as ``_calculate_history_comfort``
    samples its ``InterpolatedTrajectory`` of the 4 logged states t - 1.5 .. t (``arange(start, end, 0.1 s)[:-1]``:
    t - 0.1 s is dropped, so the padded series steps from t - 0.2 s to the rollout's t as if 0.1 s apart)."""
    knots_us = inputs.past_times_us.astype(np.int64)
    query = np.arange(knots_us[0], knots_us[-1], 100_000, dtype=np.int64)
    query = np.clip(query, knots_us[0], knots_us[-1])[:-1]
    x = knots_us.astype(np.float64)
    linear = [State.X, State.Y, State.VELOCITY_X, State.VELOCITY_Y, State.ACCELERATION_X, State.ACCELERATION_Y,
              State.STEERING_ANGLE]
    out = np.zeros((len(query), len(State)), dtype=np.float64)
    out[:, linear] = _interp1d_linear(x, inputs.past_states[None][:, :, linear], query.astype(np.float64))[0]
    heading = np.unwrap(inputs.past_states[:, State.HEADING])[None, :, None]
    out[:, State.HEADING] = wrap_angle(_interp1d_linear(x, heading, query.astype(np.float64))[0, :, 0])
    return out


@dataclass(frozen=True, eq=False)
class FirstStage:
    """Per-rollout v2 metrics before EP's normalisation, each ``(N,)``."""

    no_at_fault_collisions: np.ndarray
    drivable_area_compliance: np.ndarray
    driving_direction_compliance: np.ndarray
    traffic_light_compliance: np.ndarray
    time_to_collision_within_bound: np.ndarray
    lane_keeping: np.ndarray
    history_comfort: np.ndarray
    progress_raw_m: np.ndarray

    @property
    def multiplier(self) -> np.ndarray:
        return (self.no_at_fault_collisions * self.drivable_area_compliance * self.driving_direction_compliance
                * self.traffic_light_compliance)


def first_stage_metrics(states: np.ndarray, ctx: EPDMSContext, heading_trig=None, with_history: bool = True,
                        epdms: EPDMSConfig = DEFAULT_EPDMS) -> FirstStage:
    """v2's metrics of ``(N, 41, len(State))`` simulated rollouts in ``ctx`` (``with_history=False``: HC = 1,
    as for the human in the penalty filter, which is scored without ``human_past_trajectory``)."""
    reds = [(poly, ctx.inputs.red_light_steps[:, r]) for r, poly in enumerate(ctx.inputs.red_light_polygons)]
    history = history_states(ctx.inputs, ctx.base.timestamp_us) if with_history else None
    return v2_metrics(states, ctx.observation, ctx.base.map_context, reds, history, ctx.base.config, heading_trig,
                      epdms)


def v2_metrics(states: np.ndarray, observation: Observation, mc: MapContext, red_lights, history: np.ndarray | None,
               config: PDMSConfig = DEFAULT_CONFIG, heading_trig=None, epdms: EPDMSConfig = DEFAULT_EPDMS,
               base: MetricArrays | None = None) -> FirstStage:
    """``PDMScorer.score_proposals``'s metrics (v2) of ``(N, T, len(State))`` rollouts.

    Args:
        observation: the tracks (at least T steps; TTC reads up to step 31 + 9).
        red_lights: ``[(polygon, red (T,) bool)]``, the red lane connectors and the steps they are red.
        history: ``(H, len(State))`` logged past states padded in front for HC, or ``None`` (HC = 1).
        base: v1.1's :class:`~navsafe.pdms.scorer.MetricArrays` of the same rollouts, observation and map
            (``score_states`` without ``heading_trig``; PDM-Closed scores its proposals both ways): its areas,
            NC, DAC and raw progress are the same functions of the same inputs, so they are taken, not
            computed again.
    """
    n, t_len = states.shape[:2]
    fp = ego_footprint(states, config, heading_trig)
    coords = fp.coords
    quads = coords[:, :, : BoxPoint.CENTER]
    if base is not None and heading_trig is None:
        areas, nc, dac = base.areas, base.no_at_fault_collisions, base.drivable_area_compliance
    else:
        base = None
        areas = ego_areas(coords, mc)
        table = rectangle_table(fp.boxes)
        envelopes = ego_frame(states).table_envelopes(table, quads)
        nc, _ = no_at_fault_collisions(states, coords, areas, observation, config, envelopes, table)
        dac = drivable_area_compliance(areas)
    center = coords[:, :, BoxPoint.CENTER]
    in_intersection = mc.in_layer(center[..., 0].reshape(-1), center[..., 1].reshape(-1),
                                  [MapLayer.INTERSECTION]).reshape(n, t_len)
    ddc = _ddc_v2(center, areas, in_intersection, epdms)
    last = epdms.ttc_last_step + 1
    ttc, _ = time_to_collision(states[:, :last], coords[:, :last], areas[:, :last], observation, mc, config,
                               None, None, (fp.cos[:, :last], fp.sin[:, :last]))
    tlc = _traffic_light_compliance(quads, red_lights)
    lk = _lane_keeping(center, in_intersection, mc, config, epdms)
    if history is not None:
        padded = np.concatenate([np.broadcast_to(history, (n,) + history.shape), states], axis=1)
        hc = comfort_checks_v2(padded, config, epdms).all(axis=-1).astype(np.float64)
    else:
        hc = np.ones(n)
    return FirstStage(nc, dac, ddc, tlc, ttc, lk, hc, raw_progress(coords, mc) if base is None else base.progress_raw_m)


def proposal_scores_v2(metrics: FirstStage, epdms: EPDMSConfig = DEFAULT_EPDMS) -> np.ndarray:
    """``PDMScorer._aggregate_pdm_scores`` over K proposals (PDM-Closed's choice in v2): EP normalised over
    all K, EC left out: ``NC DAC DDC TLC (5 EP + 5 TTC + 2 LK + 2 HC) / 14``."""
    mult = metrics.multiplier
    ep = normalised_progress(metrics.progress_raw_m, mult, epdms)
    w = epdms.weights[:4]
    weighted = np.stack([ep, metrics.time_to_collision_within_bound, metrics.lane_keeping, metrics.history_comfort])
    return mult * (weighted * w[:, None]).sum(axis=0) / w.sum()


def _ddc_v2(center: np.ndarray, areas: np.ndarray, in_intersection: np.ndarray, epdms: EPDMSConfig) -> np.ndarray:
    """v2's DDC: v1.1's, with steps whose box centre lies in an INTERSECTION polygon not counted."""
    n_prop, n_steps = center.shape[:2]
    progress = np.zeros((n_prop, n_steps), dtype=np.float64)
    progress[:, 1:] = np.linalg.norm(center[:, 1:] - center[:, :-1], axis=-1)
    progress[~areas[..., EgoArea.ONCOMING_TRAFFIC] | in_intersection] = 0.0
    horizon = int(epdms.driving_direction_horizon_s / 0.1)
    padded = np.concatenate([np.zeros((n_prop, horizon)), progress], axis=1)
    worst = _window_sums(padded, horizon + 1).max(axis=-1)
    return np.where(worst < epdms.driving_direction_compliance_threshold_m, 1.0,
                    np.where(worst < epdms.driving_direction_violation_threshold_m, 0.5, 0.0))


def _traffic_light_compliance(quads: np.ndarray, red_lights) -> np.ndarray:
    """TLC: 0 if the ego polygon intersects a red light's lane-connector polygon at a step where it is red."""
    n, t_len = quads.shape[:2]
    tlc = np.ones(n, dtype=np.float64)
    if not len(red_lights):
        return tlc
    polys = shapely.polygons(quads.reshape(n * t_len, 4, 2)).reshape(n, t_len)
    for poly, red in red_lights:
        steps = np.flatnonzero(np.asarray(red)[:t_len])
        if len(steps):
            hit = shapely.intersects(polys[:, steps], poly).any(axis=1)
            tlc[hit] = 0.0
    return tlc


def centerline_distance_m(points_xy: np.ndarray, mc: MapContext, reach_m: float) -> np.ndarray:
    """``(K,)`` distances [m] of ``(K, 2)`` global points to PDM-Closed's centerline polyline
    (``shapely.distance`` to :attr:`MapContext.centerline_linestring`), exact for every point within
    ``reach_m`` of it; a point farther away gets some distance above ``reach_m``.

    Only the centerline's segments whose bounding boxes meet the points' box grown by ``reach_m`` go to
    GEOS (a centerline runs 100-1,100 m, the points of a rollout span a few tens): the segment nearest a
    point within reach is among them, and GEOS takes the same minimum over the same segments."""
    line = mc.centerline[:, :2]
    points = shapely.points(points_xy)
    if len(points_xy) == 0 or not np.isfinite(points_xy).all():
        return shapely.distance(points, mc.centerline_linestring)
    lo = points_xy.min(axis=0) - reach_m
    hi = points_xy.max(axis=0) + reach_m
    a, b = line[:-1], line[1:]
    near = ((np.maximum(a, b) >= lo) & (np.minimum(a, b) <= hi)).all(axis=1)
    if near.all():
        return shapely.distance(points, mc.centerline_linestring)
    if not near.any():
        return np.full(len(points_xy), np.inf)
    edges = np.diff(np.concatenate([[0], near.view(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)  # segments starts..stops-1
    parts = shapely.multilinestrings([shapely.linestrings(line[s:e + 1]) for s, e in zip(starts, stops, strict=True)])
    return shapely.distance(points, parts)


def _lane_keeping(center: np.ndarray, in_intersection: np.ndarray, mc: MapContext, config: PDMSConfig,
                  epdms: EPDMSConfig) -> np.ndarray:
    """LK: 0 once the box centre is more than 0.5 m from the centerline for 20 consecutive counted steps
    (``ceil(2.0 / 0.1)``); steps in an intersection neither count nor break the run."""
    n, t_len = center.shape[:2]
    limit = epdms.lane_keeping_deviation_limit_m
    dist = centerline_distance_m(center.reshape(-1, 2), mc, reach_m=limit + 1.0).reshape(n, t_len)
    exceed = dist > limit
    required = int(np.ceil(epdms.lane_keeping_horizon_s / config.interval_s))
    out = np.ones(n, dtype=np.float64)
    for i in range(n):  # the counted steps of each row in order; a run of `required` exceedances fails it
        e = exceed[i, ~in_intersection[i]].astype(np.int8)
        if len(e) >= required:
            edges = np.diff(np.concatenate([[0], e, [0]]))
            if (np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)).max(initial=0) >= required:
                out[i] = 0.0
    return out


def normalised_progress(raw_m: np.ndarray, multiplier: np.ndarray, epdms: EPDMSConfig = DEFAULT_EPDMS) -> np.ndarray:
    """v2's EP of the rows of one scoring call: ``clip(raw / max(raw * multiplier), 0, 1)`` when that
    maximum exceeds 5 m, else 1 for every row (v1.1 divided the masked progress and zeroed failed rows)."""
    norm = float(np.max(raw_m * multiplier))
    if norm > epdms.progress_distance_threshold_m:
        return np.clip(raw_m / norm, 0.0, 1.0)
    return np.ones(len(raw_m))


# ------------------------------------------------------------------------------------ the score
def simulate_v2(trajectories: np.ndarray, ctx: EPDMSContext, interval_s: float = 0.5):
    """``(N + 1, 41, len(State))`` rollouts: PDM-Closed's reference in row 0, then the trajectories,
    and the ``(cos, sin)`` of their headings (the same interpolation and tracker as v1.1)."""
    cfg = ctx.base.config
    traj = validated_trajectories(trajectories, interval_s, cfg)
    refs = interpolate_poses(traj, ctx.base.initial_state, interval_s, ctx.base.timestamp_us, cfg)
    states, cos, sin = simulate_with_trig(with_reference(refs, ctx.base), ctx.base.initial_state, cfg)
    return states, (cos, sin)


def human_metrics(ctx: EPDMSContext, epdms: EPDMSConfig = DEFAULT_EPDMS) -> dict[str, float]:
    """The logged human's subscores in the penalty filter: its trajectory scored alone (one proposal, so EP
    is normalised by itself), without the logged past (HC = 1). They depend on the token only: a cache stores
    them (:attr:`EPDMSInputs.human_subscores`, with the hash of the config they were computed with)."""
    stored = ctx.inputs.human_subscores
    if stored is not None and ctx.inputs.human_config_hash == epdms.human_metrics_hash():
        return dict(zip(SUBSCORES, (float(v) for v in stored), strict=True))
    return compute_human_metrics(ctx, epdms)


def compute_human_metrics(ctx: EPDMSContext, epdms: EPDMSConfig = DEFAULT_EPDMS) -> dict[str, float]:
    """:func:`human_metrics` computed (not read from the cache)."""
    cfg = ctx.base.config
    refs = interpolate_poses(ctx.inputs.human_poses[None], ctx.base.initial_state, 0.5, ctx.base.timestamp_us, cfg)
    states, cos, sin = simulate_with_trig(refs, ctx.base.initial_state, cfg)
    m = first_stage_metrics(states, ctx, (cos, sin), with_history=False, epdms=epdms)
    out = {name: float(getattr(m, name)[0]) for name in SUBSCORES if name != "ego_progress"}
    out["ego_progress"] = float(normalised_progress(m.progress_raw_m, m.multiplier, epdms)[0])
    return out


def score_epdms_first_stage(trajectories: np.ndarray, ctx: EPDMSContext, interval_s: float = 0.5,
                            epdms: EPDMSConfig = DEFAULT_EPDMS) -> tuple[pd.DataFrame, np.ndarray]:
    """NAVSIM v2's first-stage row of each of N trajectories in one scene (each paired with PDM-Closed as
    ``pdm_score_from_interpolated_trajectory`` pairs it), after the human-penalty filter.

    Returns:
        ``(table, states)``: the table has N rows, the :data:`SUBSCORES` columns,
        ``multiplicative_metrics_prod``, ``epdms_without_ec`` (the score with EC's weight left out) and
        ``progress_raw_m``; ``states`` ``(N, 41, len(State))`` are the simulated rollouts (EC compares
        them between adjacent frames, :func:`two_frame_extended_comfort`).
    """
    rows, states = first_stage_rows(trajectories, ctx, interval_s, epdms)
    return pd.DataFrame(rows, columns=ROW_COLUMNS), states


#: the columns of :func:`score_epdms_first_stage`
ROW_COLUMNS = (*SUBSCORES, "multiplicative_metrics_prod", "epdms_without_ec", "progress_raw_m")


def first_stage_rows(trajectories: np.ndarray, ctx: EPDMSContext, interval_s: float = 0.5,
                     epdms: EPDMSConfig = DEFAULT_EPDMS) -> tuple[list[dict[str, float]], np.ndarray]:
    """:func:`score_epdms_first_stage` as a list of row dicts (no DataFrame: what ``navsafe eval`` calls)."""
    with _blas_limit():
        states, trig = simulate_v2(trajectories, ctx, interval_s)
        m = first_stage_metrics(states, ctx, trig, epdms=epdms)
        human = human_metrics(ctx, epdms) if epdms.human_penalty_filter and not ctx.synthetic else None
    rows = []
    for i in range(1, len(states)):
        pair = slice(0, i + 1, i)  # rows 0 and i: NAVSIM scores (PDM-Closed, prediction) together
        row = {name: float(getattr(m, name)[i]) for name in SUBSCORES if name != "ego_progress"}
        row["ego_progress"] = float(normalised_progress(m.progress_raw_m[pair], m.multiplier[pair], epdms)[1])
        unfiltered = dict(row)
        if human is not None:
            for name in SUBSCORES:
                if human[name] == 0:
                    row[name] = 1.0
        scored = row if epdms.human_filter_reaches_score else unfiltered
        row["multiplicative_metrics_prod"] = float(np.prod([scored[k] for k in MULTIPLIERS]))
        if not epdms.human_filter_reaches_score:  # the score's weighted metrics stay the unfiltered ones too
            row["_weighted_unfiltered"] = {k: unfiltered[k] for k in WEIGHTED[:4]}
        row["epdms_without_ec"] = final_score(row, float("nan"), epdms)
        row["progress_raw_m"] = float(m.progress_raw_m[i])
        rows.append(row)  # with human_filter_reaches_score=False it keeps "_weighted_unfiltered" for final_score
    return rows, states[1:]


def final_score(row: dict, two_frame_extended_comfort: float, epdms: EPDMSConfig = DEFAULT_EPDMS) -> float:
    """``compute_final_scores`` (one-stage): the multiplier times the weighted mean of EP, TTC, LK, HC and
    EC, EC and its weight left out when it is NaN (no adjacent frame)."""
    src = row.get("_weighted_unfiltered") or row
    values = np.array([src["ego_progress"], src["time_to_collision_within_bound"], src["lane_keeping"],
                       src["history_comfort"], two_frame_extended_comfort], dtype=np.float64)
    weights = epdms.weights.copy()
    if np.isnan(values[-1]):
        values[-1], weights[-1] = 0.0, 0.0
    total = weights.sum()
    return float(row["multiplicative_metrics_prod"] * (values * weights).sum() / total) if total > 0 else float("nan")


def _ec_features(states: np.ndarray, time_s: np.ndarray, config: PDMSConfig, epdms: EPDMSConfig) -> dict:
    """``extract_features``: acceleration magnitude (rear axle, window 8), its jerk (window 15), yaw rate and
    yaw acceleration (window 5, poly 2), each rounded to 8 decimals; ``(N, T)`` each."""
    dec, poly = config.comfort_decimals, config.comfort_poly_order
    dx = float(np.diff(time_s).mean())
    acc = np.round(_savgol(planar_norm(states[..., State.ACCELERATION_X], states[..., State.ACCELERATION_Y]),
                           epdms.accel_window, poly), dec)
    heading = _phase_unwrap(states[..., State.HEADING])
    return {
        "acceleration": acc,
        "jerk": np.round(_savgol(acc, epdms.jerk_window, poly, 1, dx), dec),
        "yaw_rate": np.round(_savgol(heading, epdms.yaw_window, poly, 1, dx), dec),
        "yaw_accel": np.round(_savgol(heading, epdms.yaw_window, poly, 2, dx), dec),
    }


def two_frame_extended_comfort(states_now: np.ndarray, states_prev: np.ndarray, gap_s: float,
                               config: PDMSConfig = DEFAULT_CONFIG, epdms: EPDMSConfig = DEFAULT_EPDMS) -> float:
    """EC of one token's rollout ``states_now (41, len(State))`` against the rollout of the frame ``gap_s``
    before it (``SceneAggregator._compute_two_frame_comfort``): the overlapping 4 - gap seconds (now's first
    steps against prev's last ones), 1.0 when the RMS differences of acceleration, jerk, yaw rate and yaw
    acceleration are at most 0.7, 0.5, 0.1 and 0.1, else 0.0."""
    if not 0 < gap_s < epdms.adjacent_max_gap_s:
        raise NavsafeError(f"two_frame_extended_comfort: frames {gap_s} s apart (NAVSIM asserts 0 < gap < 0.55)")
    overlap = round(gap_s / config.interval_s)
    now, prev = np.asarray(states_now)[None, :-overlap], np.asarray(states_prev)[None, overlap:]
    time_s = np.arange(now.shape[1]) * config.interval_s
    f1, f2 = _ec_features(now, time_s, config, epdms), _ec_features(prev, time_s, config, epdms)
    limits = {"acceleration": epdms.ec_acceleration_mps2, "jerk": epdms.ec_jerk_mps3,
              "yaw_rate": epdms.ec_yaw_rate_radps, "yaw_accel": epdms.ec_yaw_accel_radps2}
    ok = all(float(np.sqrt(np.mean((f1[k] - f2[k]) ** 2, axis=1))[0]) <= lim for k, lim in limits.items())
    return 1.0 if ok else 0.0


def adjacent_previous(tokens: list[str], log_names: list[str], timestamps_us: list[int],
                      epdms: EPDMSConfig = DEFAULT_EPDMS) -> dict[str, tuple[str, float]]:
    """``infer_start_adjacent_mapping``: per log, tokens sorted by time, each mapped to the one before it
    when they are at most 0.55 s apart; ``{token: (previous token, gap_s)}``."""
    by_log: dict[str, list[tuple[int, str]]] = {}
    for tok, log, ts in zip(tokens, log_names, timestamps_us, strict=True):
        by_log.setdefault(log, []).append((int(ts), tok))
    out = {}
    for items in by_log.values():
        items.sort()
        for (t0, prev), (t1, tok) in zip(items, items[1:]):
            gap = (t1 - t0) * 1e-6
            if abs(gap) <= epdms.adjacent_max_gap_s:
                out[tok] = (prev, gap)
    return out


__all__ = ["DEFAULT_EPDMS", "EPDMSConfig", "EPDMSContext", "SUBSCORES", "V2_OBSERVATION_STEPS", "adjacent_previous",
           "final_score", "score_epdms_first_stage", "two_frame_extended_comfort"]
