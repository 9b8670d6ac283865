"""Generating the embedded world: maps, logs (2 Hz key frames of a 10 Hz simulation), sensors,
scene filters and the sidecar scenario manifest, all in NAVSIM's layout.

Output (``--out DIR``)::

    DIR/maps/...                                    nuPlan maps (all four locations)
    DIR/navsim_logs/{trainval,test}/<log>.pkl       OpenScene logs
    DIR/sensor_blobs/{trainval,test}/<log>/CAM_F0/<token>.jpg, MergedPointCloud/<token>.pcd
    DIR/scene_filters/{navtrain,navtest}.yaml       NAVSIM scene filters: the tokens that pass NAVSIM's filtering
    DIR/scene_filters/{navtrain,navval,navtest}_all.yaml   every token (unfiltered); navsafe.yaml the categories
    DIR/metric_cache/                               the metric caches the filtering built (reused by eval)
    DIR/navsafe_world/split_filter.csv              per token: human and constant-velocity PDMS, kept, why not
    DIR/navsafe_world/filter_runs/<split>.jsonl     the filtering's journal (resumable)
    DIR/navsafe_world/filter_scores.parquet         every subscore of human and constant velocity per token
    DIR/navsafe_world/scenarios.json                category and event window of every log / token
    DIR/navsafe_world/token_categories.csv          token -> category (for per-category tables)
    DIR/SYNTHETIC.json                              the marker every command reports

Determinism: every log draws from its own ``numpy.random.Generator`` seeded by
``(seed, split, index)``, tokens are hashes of the same, and the GPKG writer gets a fixed date,
so the same seed gives byte-identical files whatever the number of workers.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import weakref
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from navsafe import __version__
from navsafe.categories import ORDINARY
from navsafe.data.frame_builder import build_frame
from navsafe.data.logs import write_log
from navsafe.data.root import DataRoot, write_marker
from navsafe.data.scene_filter import SceneFilter, write_scene_filter
from navsafe.data.sensors import write_image, write_pcd
from navsafe.errors import NavsafeError
from navsafe.world.network import RoadNetwork
from navsafe.world.traffic import DT_S, REAR_AXLE_TO_CENTER_M, TrafficSim

GENERATOR = f"navsafe-world/{__version__}"
KEYFRAME_EVERY = 5  # 10 Hz simulation, 2 Hz key frames
ANNOTATION_RADIUS_M = 70.0
FIXED_GPKG_DATE = "2021-01-01T00:00:00.000Z"


@dataclass(frozen=True)
class Preset:
    """Sizes of a world: logs per split and per category, clip lengths, sensor resolution."""

    name: str
    test_logs_per_category: float
    test_ordinary_logs: int
    train_logs_per_category: float
    train_ordinary_logs: int
    camera_px: tuple[int, int] = (384, 216)
    max_clip_s: float = 24.0
    ordinary_mix: tuple[str, ...] = ("ordinary_junction", "ordinary_curves", "ordinary_cruise")
    max_log_weight: float | None = None  # caps each category's log_weight (the quick world: fewer logs)
    #: the fewest kept (filtered) tokens of each category in navtrain, once navval is held out: train
    #: clips of a category are added (:func:`top_up_train_categories`) until its kept tokens reach it
    train_category_tokens: int = 0
    #: the fewest kept (filtered) tokens of each category in navtest: test clips of a category are
    #: added (:func:`top_up_test_categories`) until its kept tokens reach it
    test_category_tokens: int = 0


#: ordinary driving as navtest has it: mostly junctions (turns, queues) and curves, some cruising
ORDINARY_MIX = ("ordinary_junction", "ordinary_curves", "ordinary_junction", "ordinary_curves",
                "ordinary_cruise", "ordinary_curves")

PRESETS: dict[str, Preset] = {
    "tiny": Preset("tiny", 0, 4, 0, 2, camera_px=(256, 144), max_clip_s=16.0),
    # `navsafe demo --quick`: every category in test (at most 2 logs each), a few ordinary logs (under a minute)
    "quick": Preset("quick", 1, 3, 0, 6, camera_px=(256, 144), max_clip_s=16.0, ordinary_mix=ORDINARY_MIX,
                    max_log_weight=2.0),
    # logs per category are scaled by each category's log_weight (few kept tokens, more clips)
    # train: the long tail (every category, but few logs of each: a few % of the tokens), 10 % of
    # the train logs held out as navval; test: enriched in categories (>= 20 tokens each, mini)
    # train: 0.3 clips per category x weight, then topped up to 6 kept tokens of each category in navtrain
    # (0.14 % of about 4,400); test: 2 clips per category x weight, topped up to 20 kept tokens each
    "mini": Preset("mini", 2, 12, 0.3, 320, max_clip_s=30.0, ordinary_mix=ORDINARY_MIX, train_category_tokens=6,
                   test_category_tokens=20),
    "navtest": Preset("navtest", 1, 850, 0, 0, max_clip_s=40.0, ordinary_mix=ORDINARY_MIX),
    # topped up to 30 kept tokens of each category in navtrain (0.11 % of about 26,000)
    "navtrain": Preset("navtrain", 0, 0, 1.5, 2000, max_clip_s=30.0, ordinary_mix=ORDINARY_MIX,
                       train_category_tokens=30),
}

#: Map locations of the world and their road parameters (lane widths, speeds, signal timing).
LOCATIONS: dict[str, dict[str, Any]] = {
    "us-pa-pittsburgh-hazelwood": {"origin": (589000.0, 4473000.0), "lane_width_m": 3.5, "speed_mps": 11.2,
                                   "signal": {"green_s": 12.0, "yellow_s": 3.5, "all_red_s": 1.0}},
    "us-nv-las-vegas-strip": {"origin": (664000.0, 3997000.0), "lane_width_m": 3.7, "speed_mps": 13.4,
                              "signal": {"green_s": 15.0, "yellow_s": 4.0, "all_red_s": 1.0}},
    "us-ma-boston": {"origin": (330000.0, 4690000.0), "lane_width_m": 3.2, "speed_mps": 10.0,
                     "signal": {"green_s": 10.0, "yellow_s": 3.0, "all_red_s": 1.5}},
    "sg-one-north": {"origin": (365000.0, 143000.0), "lane_width_m": 3.4, "speed_mps": 12.0,
                     "signal": {"green_s": 14.0, "yellow_s": 3.0, "all_red_s": 1.0}},
}


def token_hex(*parts: Any) -> str:
    return hashlib.sha1("/".join(map(str, parts)).encode()).hexdigest()[:16]


@dataclass
class World:
    """The road networks of all locations (built deterministically from the seed)."""

    seed: int
    networks: dict[str, RoadNetwork] = field(default_factory=dict)


def build_world(seed: int) -> World:
    """Every location's network with its sites. The layout depends only on ``seed``."""
    from navsafe.world.sites import add_sites

    world = World(seed)
    for i, (location, params) in enumerate(LOCATIONS.items()):
        net = RoadNetwork(location, params["origin"], params)
        add_sites(net, np.random.default_rng([seed, 7919, i]))
        world.networks[location] = net
    return world


@dataclass
class LogRecord:
    log_name: str
    split: str
    location: str
    category: str
    site: str
    event_window_s: tuple[float, float]
    weather: dict
    tokens: list[str]
    token_times_s: list[float]
    notes: dict = field(default_factory=dict)
    #: when the human's reaction to the cause first shows in the ego status (s; inf: never)
    reaction_s: float = float("inf")
    #: the first moment a token may carry the category (s): the window's start, or for a cause
    #: that arises (``Setup.cause_arises``) one reaction time of the driver before the reaction
    cause_s: float = float("-inf")


@dataclass
class SimRun:
    """One log's simulation before anything is written: the set-up, the 2 Hz snapshots and the 10 Hz
    ego dynamics (what :func:`_simulate_and_write` writes, and what the second stage re-renders)."""

    spec: Any
    setup: Any
    net: RoadNetwork
    location: str
    log_name: str
    log_token: str
    scene_token: str
    samples: list
    track10: list
    ego_track: np.ndarray
    accel10: np.ndarray
    yaw_rate10: np.ndarray


def simulate_log(world: World, split: str, index: int, scenario: str, preset: Preset, seed: int) -> SimRun:
    """Simulate log ``index`` of ``split`` (deterministic in ``(seed, split, index)``), writing nothing."""
    from navsafe.world.scenarios import SCENARIOS, apply_right_of_way

    rng = np.random.default_rng([seed, 1 if split == "test" else 2, index])
    spec = SCENARIOS[scenario]
    location = spec.pick_location(rng)
    net = world.networks[location]
    setup = spec.setup(net, rng)
    sim: TrafficSim = setup.sim

    apply_right_of_way(sim, net)
    ego = setup.ego
    log_name = f"2026.01.{1 + index % 28:02d}.{10 + index % 12:02d}.00.00_navsafe-{split}_{index:05d}"
    log_token = token_hex(seed, split, index, "log")
    scene_token = token_hex(seed, split, index, "scene")
    n_steps = int(min(preset.max_clip_s, setup.max_duration_s) / DT_S)
    # record the 10 Hz ego track to get accelerations and yaw rates, key frames every 0.5 s
    samples = []
    track10 = []  # (speed, heading) of the ego at every 10 Hz step
    for step in range(n_steps + 1):
        track10.append((ego.speed_mps, float(ego.pose()[2]), getattr(ego, "road_accel_mps2", 0.0)))
        if step % KEYFRAME_EVERY == 0:
            samples.append(_snapshot(sim))
        if not ego.active or ego.s_m >= ego.path.length_m - 1.0:
            break
        sim.step()
    ego_track = np.array([s["ego"] for s in samples])  # (K, 4): x, y, heading (centre), speed
    accel10, yaw_rate10 = instantaneous_dynamics(np.array(track10)[:, :2])
    return SimRun(spec, setup, net, location, log_name, log_token, scene_token, samples, track10, ego_track,
                  accel10, yaw_rate10)


def _simulate_and_write(world: World, out: Path, split: str, index: int, scenario: str, preset: Preset,
                        seed: int) -> LogRecord:
    run = simulate_log(world, split, index, scenario, preset, seed)
    spec, setup, net, location = run.spec, run.setup, run.net, run.location
    log_name, log_token, scene_token = run.log_name, run.log_token, run.scene_token
    samples, track10, ego_track, accel10, yaw_rate10 = run.samples, run.track10, run.ego_track, run.accel10, run.yaw_rate10
    ego = setup.ego
    frames = []
    tokens = [token_hex(seed, split, index, k) for k in range(len(samples))]
    weather = setup.weather
    from navsafe.world.sensors_render import render_front_camera, render_lidar

    ground = _ground_cache(net)
    route_roadblocks = setup.route_roadblock_ids
    headings = np.unwrap(ego_track[:, 2])
    for k, snap in enumerate(samples):
        cx, cy, _, v = ego_track[k]
        h = headings[k]
        rear = np.array([cx - REAR_AXLE_TO_CENTER_M * math.cos(h), cy - REAR_AXLE_TO_CENTER_M * math.sin(h), h])
        # what the ego's IMU says at the frame (no look into the future)
        accel, yaw_rate = accel10[k * KEYFRAME_EVERY], yaw_rate10[k * KEYFRAME_EVERY]
        boxes, names, vels, tracks = annotated_actors(snap, cx, cy)
        cmd = spec.driving_command(ego.path, snap["ego_s"], rear)
        frame = build_frame(
            token=tokens[k], timestamp_us=1_767_225_600_000_000 + index * 10_000_000_000 + k * 500_000,
            log_name=log_name, log_token=log_token, scene_token=scene_token, scene_name=f"navsafe-{index:05d}",
            map_location=location, frame_idx=k, ego_pose_global=_to_global(net, rear),
            ego_velocity_mps=(v, 0.0), ego_acceleration_mps2=(accel, v * yaw_rate), driving_command=cmd,
            roadblock_ids=route_roadblocks, traffic_lights=snap["lights"],
            boxes_global=_boxes_to_global(net, np.array(boxes).reshape(-1, 7)), box_names=names,
            box_velocities_global=np.array(vels).reshape(-1, 2), track_tokens=tracks,
            sample_prev=tokens[k - 1] if k > 0 else None, sample_next=tokens[k + 1] if k + 1 < len(samples) else None,
            camera_sizes={"CAM_F0": preset.camera_px},
        )
        frames.append(frame)
        blob = out / "sensor_blobs" / split
        ego_local = np.array([cx, cy, h])
        boxes_cls = [(n, b) for n, b in zip(names, boxes)]
        img = render_front_camera(ground, ego_local, boxes_cls, snap["light_heads"], preset.camera_px, weather)
        write_image(blob / frame["cams"]["CAM_F0"]["data_path"], img)
        lidar_rng = np.random.default_rng([seed, index, k, 99])
        write_pcd(blob / frame["lidar_path"], render_lidar(rear, boxes_cls, lidar_rng, weather))
    write_log(out / "navsim_logs" / split / f"{log_name}.pkl", frames)
    t0, t1 = setup.event_window_s
    if setup.event_path_s_m is not None:
        t0, t1 = _window_by_place([s["ego_s"] for s in samples], setup.event_path_s_m,
                                  [s["ego"][3] for s in samples] if setup.event_ends_at_standstill else None)
    if setup.event_visible is not None:
        t0, t1 = _window_by_sight(samples, *setup.event_visible, ego_length_m=ego.size_m[0])
    road10 = np.array(track10)[:, 2]  # what the road alone asked of the ego at each step
    t_react = reaction_onset_s(accel10, t0, setup.reacts, road10)
    if setup.reaction_path_s_m is not None:  # a reaction by steering: from where the manoeuvre begins
        passed = [0.5 * k for k, snap in enumerate(samples) if snap["ego_s"] >= setup.reaction_path_s_m]
        if passed:
            t_react = min(t_react, passed[0])
    t_cause = t0
    if setup.cause_arises and math.isfinite(t_react):
        t_cause = max(t0, t_react - ego.params.reaction_time_s)
    if setup.cause_tracks:
        t_cause = max(t_cause, cause_in_horizon_s(samples, setup.cause_tracks, t0, ego.size_m[0]))
    return LogRecord(log_name, split, location, spec.category, setup.site, (t0, t1), weather, tokens,
                     [0.5 * k for k in range(len(tokens))], setup.notes, reaction_s=t_react, cause_s=t_cause)


#: the ego's braking that counts as its reaction to the category's cause (m/s^2): gentler speed
#: control (closing a gap, easing off) stays below it
REACTION_BRAKE_MPS2 = 0.5


def instantaneous_dynamics(track10: np.ndarray, dt_s: float = DT_S) -> tuple[np.ndarray, np.ndarray]:
    """Per 10 Hz step the ego's longitudinal acceleration and yaw rate as an IMU reads them then:
    backward differences over the last step (the first step takes the forward one).

    Args:
        track10: ``(N, 2)`` speed (m/s) and heading (rad) at 0.1 s steps.
    Returns:
        ``accel_mps2 (N,)``, ``yaw_rate_radps (N,)``.
    """
    v = track10[:, 0]
    h = np.unwrap(track10[:, 1])
    if len(v) < 2:
        return np.zeros(len(v)), np.zeros(len(v))
    dv, dh = np.diff(v) / dt_s, np.diff(h) / dt_s
    return np.concatenate([dv[:1], dv]), np.concatenate([dh[:1], dh])


def reaction_onset_s(accel10: np.ndarray, window_start_s: float, reacts: bool = True,
                     road_accel10: np.ndarray | None = None, dt_s: float = DT_S) -> float:
    """When the logged human's reaction to the category's cause first shows in its ego status: the
    first 10 Hz time at or after ``window_start_s`` (the cause visible) with braking beyond
    :data:`REACTION_BRAKE_MPS2`, or at once if it is braking then already; ``inf`` when it never
    brakes, or when the category has no reaction to wait for (``reacts`` False: bad weather).

    With ``road_accel10`` (per step what the road alone asked for: desired speed, curves), braking
    counts only where it is also that much harder than the road asks: slowing for the turn that the
    route takes (and the driving command announces) is not a reaction to oncoming traffic, nor is
    slowing for a ramp's or a roundabout's curve (the road is in the map and the camera; its demand
    decides nothing). The world always passes it; without it all braking counts."""
    if not reacts or window_start_s < 0:
        return float("inf")
    first = max(0, int(round(window_start_s / dt_s)))
    brake = accel10[first:] < -REACTION_BRAKE_MPS2
    if road_accel10 is not None:
        brake &= accel10[first:] < road_accel10[first:len(accel10)] - REACTION_BRAKE_MPS2
    braking = np.flatnonzero(brake)
    return float((first + braking[0]) * dt_s) if braking.size else float("inf")


#: below this speed the ego has (all but) stopped: the decision a category tests has been made,
#: and what follows (creeping, starting again) is extrapolated well enough to say nothing of it
NEAR_STANDSTILL_MPS = 1.5


def _window_by_place(ego_s_m: list[float], span_m: tuple[float, float],
                     speeds_mps: list[float] | None = None) -> tuple[float, float]:
    """Key-frame times (s) from the first with the ego at or past ``span_m[0]`` to the last one
    still before ``span_m[1]`` ((-1, -1), an empty window, if it never gets there); with
    ``speeds_mps``, ending at the first key frame in that span where the ego (nearly) stands still
    (below :data:`NEAR_STANDSTILL_MPS`)."""
    s = np.asarray(ego_s_m)
    inside = np.flatnonzero((s >= span_m[0]) & (s <= span_m[1]))
    if inside.size == 0:
        return -1.0, -1.0
    first, last = int(inside[0]), int(inside[-1])
    if speeds_mps is not None:
        still = np.flatnonzero(np.asarray(speeds_mps)[first:last + 1] < NEAR_STANDSTILL_MPS)
        if still.size:
            last = first + int(still[0])
    return 0.5 * first, 0.5 * last


def _front_gap_m(box: np.ndarray, ego: np.ndarray, ego_length_m: float) -> float:
    """Gap (m) from the ego's front to an actor: centre distance less both half lengths (``box``:
    x, y, z, length, ...; ``ego``: x, y, heading, speed)."""
    return float(np.hypot(box[0] - ego[0], box[1] - ego[1])) - 0.5 * (ego_length_m + box[3])


def _window_by_sight(samples: list[dict], track: str, gap_m: float, ego_length_m: float) -> tuple[float, float]:
    """Key-frame times (s) from the first at which actor ``track`` is within ``gap_m`` of the ego's
    front (centre distance less both half lengths) to the first standstill after it (below
    :data:`NEAR_STANDSTILL_MPS`) or the clip's last frame; (-1, -1) when it never comes that close."""
    first = None
    for k, snap in enumerate(samples):
        box = next((a["box"] for a in snap["actors"] if a["track"] == track), None)
        if box is None:
            continue
        if _front_gap_m(box, snap["ego"], ego_length_m) <= gap_m:
            first = k
            break
    if first is None:
        return -1.0, -1.0
    last = len(samples) - 1
    still = [k for k in range(first, len(samples)) if samples[k]["ego"][3] < NEAR_STANDSTILL_MPS]
    if still:
        last = still[0]
    return 0.5 * first, 0.5 * last


#: NAVSIM's scoring horizon (s): a cause further ahead than the ego closes in this time does not
#: touch the score of a plan that ignores it
CAUSE_HORIZON_S = 4.0


def cause_in_horizon_s(samples: list[dict], tracks: tuple[str, ...], from_s: float, ego_length_m: float,
                       horizon_s: float = CAUSE_HORIZON_S) -> float:
    """The first key-frame time (s) at or after ``from_s`` at which one of the actors ``tracks`` is
    within the ego's reach in ``horizon_s``: its gap (centre distance less both half lengths, m) at
    most the closing speed (the ego's speed less the actor's velocity along the ego's heading, m/s,
    never below 0) times ``horizon_s``; ``inf`` when none ever is."""
    wanted = set(tracks)
    for k, snap in enumerate(samples):
        if 0.5 * k < from_s - 1e-9:
            continue
        h, v = snap["ego"][2], snap["ego"][3]
        fwd = np.array([math.cos(h), math.sin(h)])
        for a in snap["actors"]:
            if a["track"] not in wanted:
                continue
            gap = _front_gap_m(a["box"], snap["ego"], ego_length_m)
            closing = max(0.0, float(v) - float(np.dot(a["vel"], fwd)))
            if gap <= closing * horizon_s:
                return 0.5 * k
    return float("inf")


#: a network's ground scene, built once per network object and gone with it (keyed by the object,
#: not by ``id(net)``: a freed network's id is reused by the next, which then drew the old map's
#: ground in a process that made a second world; the sequential generation is such a process)
_GROUND: weakref.WeakKeyDictionary[RoadNetwork, Any] = weakref.WeakKeyDictionary()


def _ground_cache(net: RoadNetwork):
    from navsafe.world.sensors_render import GroundScene

    scene = _GROUND.get(net)
    if scene is None:
        scene = _GROUND[net] = GroundScene(net)
    return scene


def _to_global(net: RoadNetwork, pose: np.ndarray) -> np.ndarray:
    ox, oy = net.builder.origin_xy_m
    return np.array([pose[0] + ox, pose[1] + oy, (pose[2] + math.pi) % (2 * math.pi) - math.pi])


def _boxes_to_global(net: RoadNetwork, boxes: np.ndarray) -> np.ndarray:
    out = boxes.copy()
    if len(out):
        out[:, 0] += net.builder.origin_xy_m[0]
        out[:, 1] += net.builder.origin_xy_m[1]
    return out


def annotated_actors(snap: dict, cx: float, cy: float) -> tuple[list, list, list, list]:
    """Boxes, kinds, velocities and track tokens of a snapshot's actors within the annotation radius of the
    ego centre ``(cx, cy)`` (local frame), in the snapshot's order."""
    boxes, names, vels, tracks = [], [], [], []
    for a in snap["actors"]:
        if np.hypot(a["box"][0] - cx, a["box"][1] - cy) > ANNOTATION_RADIUS_M:
            continue
        boxes.append(a["box"])
        names.append(a["kind"])
        vels.append(a["vel"])
        tracks.append(a["track"])
    return boxes, names, vels, tracks


def _snapshot(sim: TrafficSim) -> dict:
    ego = next(a for a in sim.actors if a.is_ego)
    ep = ego.pose()
    actors = []
    for a in sim.actors:
        if a.is_ego or not a.active:
            continue
        p = a.pose()
        length, width, height = a.size_m
        actors.append({"box": np.array([p[0], p[1], height / 2, length, width, height, p[2]]),
                       "kind": a.kind, "vel": a.velocity_xy() if a.fixed_pose is None else np.zeros(2),
                       "track": a.track_token})
    lights = sim.signals.traffic_lights(sim.t_s)
    heads = []
    for group, conns in sim.net.light_groups.items():
        state = sim.signals.state(group, sim.t_s)
        for c in conns:
            e = sim.net.edges[c]
            if e.turn == "straight":
                right = np.array([math.sin(e.heading[0]), -math.cos(e.heading[0])])
                heads.append((e.xy[0] + right * 0.5 * sim.net.params["lane_width_m"], state))
    return {"ego": np.array([ep[0], ep[1], ep[2], ego.speed_mps]), "ego_s": ego.s_m, "actors": actors,
            "lights": lights, "light_heads": heads, "t_s": sim.t_s}


# ----------------------------------------------------------------------------------- driver
_WORKER_WORLD: dict[str, Any] = {}


def _init_worker(seed: int, out: str) -> None:
    _configure_gdal()
    _WORKER_WORLD["world"] = build_world(seed)
    _WORKER_WORLD["out"] = Path(out)


def _run_job(job: tuple[str, int, str, Preset, int]) -> dict:
    split, index, scenario, preset, seed = job
    rec = _simulate_and_write(_WORKER_WORLD["world"], _WORKER_WORLD["out"], split, index, scenario, preset, seed)
    return asdict(rec)


def _configure_gdal() -> None:
    import pyogrio

    pyogrio.set_gdal_config_options({"OGR_CURRENT_DATE": FIXED_GPKG_DATE})


def plan_jobs(preset: Preset, seed: int) -> list[tuple[str, int, str, Preset, int]]:
    from navsafe.world.scenarios import CATEGORY_SCENARIOS, SCENARIOS

    cap = preset.max_log_weight if preset.max_log_weight is not None else float("inf")
    weight = {c: min(SCENARIOS[c].log_weight, cap) for c in CATEGORY_SCENARIOS}
    jobs = []
    for split, per_cat, ordinary in (("test", preset.test_logs_per_category, preset.test_ordinary_logs),
                                     ("trainval", preset.train_logs_per_category, preset.train_ordinary_logs)):
        # every category at least once where the split has categories at all (the long tail of
        # navtrain: few logs of each, but none missing)
        names = [c for c in CATEGORY_SCENARIOS
                 for _ in range(max(1, round(per_cat * weight[c])) if per_cat > 0 else 0)]
        names += [preset.ordinary_mix[i % len(preset.ordinary_mix)] for i in range(ordinary)]
        jobs += [(split, i, name, preset, seed) for i, name in enumerate(names)]
    return jobs


def generate_world(out: str | Path, preset: str | Preset = "mini", seed: int = 0, workers: int = 1,
                   progress: Callable[[int, int, str], None] | None = None, split_filter: bool = True,
                   overwrite: bool = False) -> dict:
    """Write a whole synthetic world to ``out``; returns the scenario manifest.

    With ``split_filter`` (the default), NAVSIM's split filtering follows
    (:func:`navsafe.world.filtering.filter_world`): ``navtest.yaml`` / ``navtrain.yaml`` list only the
    tokens that pass, ``*_all.yaml`` every token, and the metric caches stay in ``out/metric_cache``.
    ``progress(done, total, what)`` reports the logs, then each filtering stage. A folder that is
    not empty is refused (``FileExistsError``: two worlds must never mix) unless ``overwrite``,
    which clears it first."""
    from navsafe.parallel import map_tokens

    preset = PRESETS[preset] if isinstance(preset, str) else preset
    if seed < 0:
        raise NavsafeError(f"--seed must be >= 0, got {seed}")
    if workers < 1:
        raise NavsafeError(f"--workers must be >= 1, got {workers}")
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"--out {out}: is a file, not a folder; give a folder for the world")
    if out.exists() and any(out.iterdir()):
        if not overwrite:
            what = "a world" if (out / "SYNTHETIC.json").exists() else "other files"
            raise FileExistsError(f"{out}: not empty (holds {what}); pass --overwrite to clear it first, or "
                                  "choose another --out")
        import shutil

        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    _configure_gdal()
    world = build_world(seed)
    for net in world.networks.values():
        net.write(out / "maps")
    jobs = plan_jobs(preset, seed)
    records = []
    backend = "sequential" if workers <= 1 else "process"
    for i, rec in enumerate(map_tokens(_run_job, jobs, backend=backend, workers=workers,
                                       initializer=_init_worker, initargs=(seed, str(out)))):
        records.append(rec)
        if progress is not None:
            progress(i + 1, len(jobs), f"logs {rec['log_name']}")
    kept_by_log, top_up, test_top_up = None, None, None
    scores: dict[str, dict] = {}  # the top-up rounds' scores, which the filtering below reuses
    if split_filter and preset.train_category_tokens > 0:
        extra, kept_by_log, top_up = top_up_train_categories(out, records, jobs, preset, seed, workers, progress,
                                                             scores)
        records += extra
    if split_filter and preset.test_category_tokens > 0:
        extra, _, test_top_up = top_up_test_categories(out, records, jobs, preset, seed, workers, progress, scores)
        records += extra
    records.sort(key=lambda r: (r["split"], r["log_name"]))
    manifest, categories = _write_sidecars(out, records, preset, seed, kept_by_log, top_up, test_top_up)
    from navsafe.world.filtering import SPLITS, all_filter_path, filter_world

    if split_filter:
        filter_world(out, workers=workers, categories=categories, progress=progress, known=scores)
    else:  # unfiltered splits: NAME.yaml is NAME_all.yaml
        for name in SPLITS:
            if all_filter_path(out, name).exists():
                (out / "scene_filters" / f"{name}.yaml").write_bytes(all_filter_path(out, name).read_bytes())
    return manifest


def token_labels(rec: dict) -> list[tuple[str, str, bool]]:
    """``(token, category, in_event_window)`` for every token of a log record: a token carries its
    log's category when it lies in the event window and before the human's reaction shows (the cause
    is there, the answer not yet), else :data:`ORDINARY`."""
    t0, t1 = rec["event_window_s"]
    t_react = rec.get("reaction_s", float("inf"))
    t_cause = max(t0, rec.get("cause_s", float("-inf")))
    out = []
    for tok, t in zip(rec["tokens"], rec["token_times_s"]):
        in_event = rec["category"] != ORDINARY and t0 <= t <= t1
        out.append((tok, rec["category"] if in_event and t_cause <= t < t_react else ORDINARY, in_event))
    return out


#: top-up rounds at most, and clips of one category at most per round
TOP_UP_ROUNDS = 5
TOP_UP_MAX_CLIPS = 4


def top_up_train_categories(out: Path, records: list[dict], jobs: list, preset: Preset, seed: int, workers: int,
                            progress: Callable[[int, int, str], None] | None = None,
                            scores: dict[str, dict] | None = None) -> tuple[list[dict], dict[str, int], dict]:
    """Add train clips of every category short of kept tokens, until each has enough for
    ``preset.train_category_tokens`` in navtrain once navval is held out (navtrain's long tail:
    every category present, each rare): :func:`top_up_categories` of the ``trainval`` logs with the
    target ``ceil(train_category_tokens / 0.9)`` (room for navval)."""
    target = math.ceil(preset.train_category_tokens / (1.0 - VALIDATION_SHARE))
    new, kept_by_log, info = top_up_categories(out, records, jobs, preset, seed, workers, "trainval", target, progress,
                                               scores)
    return new, kept_by_log, {"target_tokens": target, "navtrain_tokens": preset.train_category_tokens, **info}


def top_up_test_categories(out: Path, records: list[dict], jobs: list, preset: Preset, seed: int, workers: int,
                           progress: Callable[[int, int, str], None] | None = None,
                           scores: dict[str, dict] | None = None) -> tuple[list[dict], dict[str, int], dict]:
    """Add test clips of every category short of ``preset.test_category_tokens`` kept navtest
    tokens (enough test tokens in every category, by construction rather than by luck):
    :func:`top_up_categories` of the ``test`` logs."""
    return top_up_categories(out, records, jobs, preset, seed, workers, "test", preset.test_category_tokens, progress,
                             scores)


def top_up_categories(out: Path, records: list[dict], jobs: list, preset: Preset, seed: int, workers: int,
                      split: str, target: int, progress: Callable[[int, int, str], None] | None = None,
                      scores: dict[str, dict] | None = None) -> tuple[list[dict], dict[str, int], dict]:
    """Add clips of ``split`` (``trainval`` or ``test``) to every category with fewer than ``target``
    kept (filtered) category tokens there.

    A category's clips keep few or many tokens through NAVSIM's filtering (0-21 per clip), so the
    count is set by the tokens kept, not by the clips: the split's category logs are scored as the
    filter scores them (:func:`navsafe.world.filtering.score_log_records`), and each category below
    ``target`` gets ``ceil(deficit / kept per clip)`` more clips, kept per clip taken as
    ``(kept + 1) / (clips + 1)`` (a round at most doubles a category's clips, or adds
    :data:`TOP_UP_MAX_CLIPS` to one with fewer; :data:`TOP_UP_ROUNDS` rounds), drawn as every log
    is, from ``(seed, split, index)`` with indices after the planned ones. Deterministic in the
    seed, whatever ``workers``. Returns the new records, the kept category tokens per category log
    of the split, and what was done (for the manifest); each scored token's record goes into
    ``scores`` (for :func:`navsafe.world.filtering.filter_world`'s ``known``)."""
    from navsafe.parallel import map_tokens
    from navsafe.world.filtering import score_log_records, verdicts
    from navsafe.world.scenarios import CATEGORY_CODES

    stage = "train" if split == "trainval" else split
    cat_records = [r for r in records if r["split"] == split and r["category"] != ORDINARY]
    next_index = 1 + max((i for s, i, *_ in jobs if s == split), default=-1)
    kept_by_log: dict[str, int] = {}
    new_records: list[dict] = []
    rounds: list[dict] = []
    backend = "sequential" if workers <= 1 else "process"
    batch = cat_records
    for round_no in range(TOP_UP_ROUNDS + 1):
        labels = {tok: cat for rec in batch for tok, cat, _ in token_labels(rec)}
        records_of = score_log_records(out, split, [r["log_name"] for r in batch], f"{stage}_categories_{round_no}",
                                       workers=workers, progress=progress) if batch else {}
        if scores is not None:
            scores.update(records_of)
        scored = verdicts(records_of)
        for rec in batch:
            kept_by_log.setdefault(rec["log_name"], 0)
        for token, (log_name, kept) in scored.items():
            if kept and labels.get(token, ORDINARY) != ORDINARY:
                kept_by_log[log_name] += 1
        kept = {c: 0 for c in CATEGORY_CODES}
        clips = {c: 0 for c in CATEGORY_CODES}
        for rec in cat_records + new_records:
            clips[rec["category"]] += 1
            kept[rec["category"]] += kept_by_log[rec["log_name"]]
        short = {c: target - n for c, n in kept.items() if n < target}
        if not short or round_no == TOP_UP_ROUNDS:
            break
        added = {}
        new_jobs = []
        for name, code in CATEGORY_CODES.items():  # table order
            if name not in short:
                continue
            per_clip = (kept[name] + 1) / (clips[name] + 1)  # kept per clip so far, drawn towards 1
            # at most doubling the category's clips a round (at least TOP_UP_MAX_CLIPS): the estimate is noisy
            n = min(max(TOP_UP_MAX_CLIPS, clips[name]), math.ceil(short[name] / per_clip))
            added[name] = n
            new_jobs += [(split, next_index + i, code, preset, seed) for i in range(n)]
            next_index += n
        rounds.append({"kept_before": dict(kept), "clips_added": added})
        batch = []
        for i, rec in enumerate(map_tokens(_run_job, new_jobs, backend=backend, workers=workers,
                                           initializer=_init_worker, initargs=(seed, str(out)))):
            batch.append(rec)
            if progress is not None:
                progress(i + 1, len(new_jobs), f"{stage} top-up {round_no + 1}: logs {rec['log_name']}")
        batch.sort(key=lambda r: r["log_name"])
        new_records += batch
    info = {"target_tokens": target, "rounds": rounds, "kept": kept, "clips": clips, "short": sorted(short)}
    return new_records, kept_by_log, info


def _write_sidecars(out: Path, records: list[dict], preset: Preset, seed: int,
                    kept_by_log: dict[str, int] | None = None, top_up: dict | None = None,
                    test_top_up: dict | None = None) -> tuple[dict, dict[str, str]]:
    root = DataRoot(out)
    side = root.world_dir
    side.mkdir(exist_ok=True)
    token_rows = []
    val_logs = validation_logs(records, kept_by_log, preset.train_category_tokens)
    for rec in records:
        rec["scene_split"] = ("navtest" if rec["split"] == "test"
                              else "navval" if rec["log_name"] in val_logs else "navtrain")
        t0 = max(rec["event_window_s"][0], rec.get("cause_s", float("-inf")))  # since the cause (arose)
        for (tok, category, in_event), t in zip(token_labels(rec), rec["token_times_s"]):
            labelled = category != ORDINARY
            token_rows.append((tok, rec["split"], rec["log_name"], category, rec["category"], in_event,
                               f"{t - t0:.1f}" if labelled else "", rec["scene_split"]))
    manifest = {"generator": GENERATOR, "seed": seed, "preset": asdict(preset), "logs": records}
    if top_up is not None:
        manifest["train_top_up"] = top_up
    if test_top_up is not None:
        manifest["test_top_up"] = test_top_up
    root.scenarios_path.write_text(json.dumps(manifest, indent=1, sort_keys=True, default=_json) + "\n")
    with root.token_categories_path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["token", "split", "log_name", "category", "log_category", "in_event_window",
                    "since_cause_s", "scene_split"])
        w.writerows(token_rows)
    from navsafe.world.filtering import SPLITS, all_filter_path

    for name in SPLITS:
        logs = sorted(r["log_name"] for r in records if r["scene_split"] == name)
        if not logs and name == "navval":
            continue  # no held-out logs: no navval filter (an empty log list would mean every log)
        sf = SceneFilter(frame_interval=1, log_names=tuple(logs) or None)
        write_scene_filter(all_filter_path(out, name), sf)  # every token; NAME.yaml comes after filtering
    write_marker(out, {"generator": GENERATOR, "seed": seed, "preset": preset.name})
    return manifest, {row[0]: row[3] for row in token_rows}


#: share of the train logs held out as the validation split (navval)
VALIDATION_SHARE = 0.1


def validation_logs(records: list[dict], kept_by_log: dict[str, int] | None = None,
                    navtrain_tokens: int = 0) -> set[str]:
    """The train logs held out as ``navval`` (about :data:`VALIDATION_SHARE` of them, with navtrain's
    category share).

    Ordinary logs: every 10th, in log order. Category logs, without ``kept_by_log``: every 10th,
    ordered by category then log name. With ``kept_by_log`` (a log's kept category tokens after the
    filtering; :func:`top_up_train_categories`): category logs are held out until navval holds a
    tenth of the train split's kept category tokens, each time the smallest log with kept tokens of
    the category that has the most left, never leaving a category below ``navtrain_tokens`` in
    navtrain; logs that kept none stay in navtrain."""
    train = sorted((r for r in records if r["split"] == "trainval"), key=lambda r: (r["category"], r["log_name"]))
    by_kind: dict[str, list[str]] = {}
    for r in train:
        by_kind.setdefault(ORDINARY if r["category"] == ORDINARY else "category", []).append(r["log_name"])
    out: set[str] = set()
    for kind, names in by_kind.items():
        if kind != ORDINARY and kept_by_log is not None:
            continue
        # the k-th held out where the running count of 10 % passes a whole number
        out.update(n for i, n in enumerate(names) if int((i + 1) * VALIDATION_SHARE) > int(i * VALIDATION_SHARE))
    if kept_by_log is None:
        return out
    logs: dict[str, list[tuple[int, str]]] = {}
    for r in train:
        if r["category"] != ORDINARY and kept_by_log.get(r["log_name"], 0) > 0:
            logs.setdefault(r["category"], []).append((kept_by_log[r["log_name"]], r["log_name"]))
    left = {c: sum(k for k, _ in v) for c, v in logs.items()}
    for v in logs.values():
        v.sort()
    target = VALIDATION_SHARE * sum(left.values())
    held = 0
    while held < target:
        options = [(c, v[0]) for c, v in logs.items() if v and left[c] - v[0][0] >= navtrain_tokens]
        if not options:
            break
        cat, (k, name) = min(options, key=lambda o: (-left[o[0]], o[0]))
        if held and held + k - target > target - held:
            break  # taking it would overshoot by more than stopping short
        out.add(name)
        held += k
        left[cat] -= k
        logs[cat].pop(0)
    return out


def _json(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (np.floating, np.integer)):
        return obj.item()
    raise TypeError(type(obj))
