"""Hand-built and seeded random PDMS scenes for the tests (no external data)."""

from __future__ import annotations

import itertools

import numpy as np

from navsafe.pdms.api import ScoringContext
from navsafe.pdms.config import DEFAULT_CONFIG as CFG
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.observation import Observation
from navsafe.pdms.states import make_state

STEPS = CFG.num_observation_steps  # 51
T = CFG.num_poses + 1  # 41


def rect(x0: float, x1: float, y0: float, y1: float) -> np.ndarray:
    """Axis-aligned rectangle ring, counter-clockwise."""
    return np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]], dtype=np.float64)


def transform_points(points: np.ndarray, rotation_rad: float, shift_xy) -> np.ndarray:
    c, s = np.cos(rotation_rad), np.sin(rotation_rad)
    p = np.asarray(points, dtype=np.float64)
    return np.stack([c * p[..., 0] - s * p[..., 1] + shift_xy[0], s * p[..., 0] + c * p[..., 1] + shift_xy[1]], -1)


def straight_road(length_m: float = 300.0, lane_width_m: float = 3.5, start_x_m: float = -50.0,
                  intersection: tuple[float, float] | None = None, split_every_m: float | None = None,
                  carpark: tuple[float, float, float, float] | None = None) -> dict:
    """A straight road along +x: forward roadblock ``F`` (lanes f0 at y in [-w/2, w/2], f1 left of it)
    and an oncoming roadblock ``B`` (lane b0 further left). Route = f0, f1; centerline = lane f0 centre.
    ``intersection=(x0, x1)`` adds an intersection polygon across all lanes; ``split_every_m`` cuts the
    road into roadblocks of that length (to test the 100 m map patch)."""
    w = lane_width_m
    x_end = start_x_m + length_m
    cuts = [start_x_m, x_end] if split_every_m is None else list(np.arange(start_x_m, x_end, split_every_m)) + [x_end]
    roadblocks = []
    route = []
    for k, (a, b) in enumerate(itertools.pairwise(cuts)):
        sfx = "" if split_every_m is None else f"_{k}"
        roadblocks.append((f"F{sfx}", rect(a, b, -w / 2, 1.5 * w),
                           [(f"f0{sfx}", rect(a, b, -w / 2, w / 2)), (f"f1{sfx}", rect(a, b, w / 2, 1.5 * w))]))
        roadblocks.append((f"B{sfx}", rect(a, b, 1.5 * w, 2.5 * w), [(f"b0{sfx}", rect(a, b, 1.5 * w, 2.5 * w))]))
        route += [f"f0{sfx}", f"f1{sfx}"]
    xs = np.arange(start_x_m, x_end + 1e-9, 0.5)
    centerline = np.stack([xs, np.zeros_like(xs), np.zeros_like(xs)], axis=1)
    intersections = [] if intersection is None else [("junction", rect(intersection[0], intersection[1], -w / 2 - 2, 2.5 * w + 2))]
    carparks = [] if carpark is None else [("lot", rect(*carpark))]
    return {"roadblocks": roadblocks, "intersections": intersections, "carparks": carparks,
            "route": route, "centerline": centerline}


def map_context(road: dict, rotation_rad: float = 0.0, shift_xy=(0.0, 0.0), patch_center_xy=None) -> MapContext:
    def tf(ring):
        return transform_points(ring, rotation_rad, shift_xy)

    line = road["centerline"].copy()
    line[:, :2] = tf(line[:, :2])
    line[:, 2] = line[:, 2] + rotation_rad
    return MapContext.from_layers(
        roadblocks=[(i, tf(p), [(li, tf(lp)) for li, lp in lanes]) for i, p, lanes in road["roadblocks"]],
        intersections=[(i, tf(p)) for i, p in road["intersections"]],
        carparks=[(i, tf(p)) for i, p in road["carparks"]],
        route_lane_ids=road["route"], centerline=line, patch_center_xy=patch_center_xy,
    )


def track(track_id: str, kind: str, x0: float, y0: float, heading: float = 0.0, vx: float = 0.0,
          vy: float = 0.0, length: float = 4.5, width: float = 2.0, ax: float = 0.0) -> dict:
    """A constant-velocity (or constant-acceleration along x) box over the 51 observation steps."""
    t = np.arange(STEPS) * 0.1
    x = x0 + vx * t + 0.5 * ax * t**2
    y = y0 + vy * t
    v = np.stack([vx + ax * t, np.full_like(t, vy)], axis=1)
    return {"id": track_id, "type": kind, "xy": np.stack([x, y], axis=1), "heading": np.full(STEPS, heading),
            "velocity": v, "length": length, "width": width}


def observation(tracks: list[dict], rotation_rad: float = 0.0, shift_xy=(0.0, 0.0)) -> Observation:
    m = len(tracks)
    centers = np.zeros((STEPS, m, 2))
    headings = np.zeros((STEPS, m))
    vel = np.zeros((STEPS, m, 2))
    present = np.ones((STEPS, m), dtype=bool)
    for j, tr in enumerate(tracks):
        centers[:, j] = transform_points(tr["xy"], rotation_rad, shift_xy)
        headings[:, j] = tr["heading"] + rotation_rad
        vel[:, j] = transform_points(tr["velocity"], rotation_rad, (0.0, 0.0))
        if "present" in tr:
            present[:, j] = tr["present"]
    return Observation.from_boxes([t["id"] for t in tracks], [t["type"] for t in tracks], centers, headings,
                                  [t["length"] for t in tracks], [t["width"] for t in tracks], vel, present)


def straight_poses(speed_mps: float, accel_mps2: float = 0.0, lateral_m: float = 0.0, n: int = 8,
                   interval_s: float = 0.5) -> np.ndarray:
    """Ego-frame poses of a constant-acceleration drive along x (stopping, not reversing, when braking),
    with a smooth lateral shift of ``lateral_m`` over the horizon."""
    t = (np.arange(n) + 1) * interval_s
    if accel_mps2 < 0 and speed_mps > 0:
        t_stop = speed_mps / -accel_mps2
        tc = np.minimum(t, t_stop)
    else:
        tc = t
    x = speed_mps * tc + 0.5 * accel_mps2 * tc**2
    vx = np.where(t <= tc, speed_mps + accel_mps2 * tc, 0.0) if accel_mps2 < 0 else speed_mps + accel_mps2 * t
    frac = t / t[-1]
    y = lateral_m * (3 * frac**2 - 2 * frac**3)
    vy = lateral_m * (6 * frac - 6 * frac**2) / t[-1]
    heading = np.where((np.abs(vx) + np.abs(vy)) > 1e-9, np.arctan2(vy, np.maximum(vx, 1e-9)), 0.0)
    return np.stack([x, y, heading], axis=1)


def context(road: dict, tracks: list[dict], speed_mps: float, reference_poses: np.ndarray | None = None,
            y0: float = 0.0, ax: float = 0.0, rotation_rad: float = 0.0, shift_xy=(0.0, 0.0),
            patch: bool = False) -> ScoringContext:
    """A scene on ``road`` with the ego at (0, y0) heading +x, optionally rigidly moved."""
    pose = transform_points(np.array([0.0, y0]), rotation_rad, shift_xy)
    init = make_state(pose[0], pose[1], rotation_rad, vx=speed_mps, ax=ax)
    center = init[:2] + CFG.rear_axle_to_center_m * np.array([np.cos(rotation_rad), np.sin(rotation_rad)])
    mp = map_context(road, rotation_rad, shift_xy, patch_center_xy=center if patch else None)
    ref = straight_poses(speed_mps) if reference_poses is None else reference_poses
    return ScoringContext.from_reference_poses(init, ref, observation(tracks, rotation_rad, shift_xy), mp)


def random_scene(seed: int, n_proposals: int = 12, n_tracks: int = 8, rotation_rad: float | None = None,
                 shift_xy=None, ego_speed_mps: float | None = None) -> tuple[ScoringContext, np.ndarray]:
    """A busy straight road (maybe with an intersection) and varied proposals, rigidly placed at random
    (or at the given rotation / shift)."""
    rng = np.random.default_rng(seed)
    inter = (20.0, 35.0) if rng.random() < 0.5 else None
    road = straight_road(intersection=inter)
    speed = float(rng.uniform(0.0, 14.0))
    if ego_speed_mps is not None:
        speed = ego_speed_mps
    kinds = ["vehicle", "vehicle", "vehicle", "pedestrian", "bicycle", "traffic_cone", "barrier", "generic_object"]
    tracks = []
    for j in range(n_tracks):
        kind = kinds[rng.integers(len(kinds))]
        static = kind in ("traffic_cone", "barrier", "generic_object")
        x0 = float(rng.uniform(-15.0, 55.0))
        y0 = float(rng.choice([0.0, 3.5, 7.0, -2.0]) + rng.normal(0, 0.8))
        heading = float(rng.choice([0.0, np.pi, np.pi / 2, -np.pi / 2]) + rng.normal(0, 0.3))
        spd = 0.0 if static or rng.random() < 0.25 else float(rng.uniform(0.5, 12.0))
        size = (0.5, 0.5) if kind in ("traffic_cone", "pedestrian") else ((1.8, 0.7) if kind == "bicycle" else (4.6, 2.0))
        tr = track(f"t{j}", kind, x0, y0, heading, spd * np.cos(heading), spd * np.sin(heading), *size)
        if rng.random() < 0.2:  # appears late / vanishes early
            pres = np.zeros(STEPS, dtype=bool)
            a = int(rng.integers(0, 30))
            pres[a: a + int(rng.integers(5, 40))] = True
            tr["present"] = pres
        tracks.append(tr)
    rotation = float(rng.uniform(-np.pi, np.pi))
    shift = rng.uniform(-500.0, 500.0, size=2)
    rotation = rotation if rotation_rad is None else rotation_rad
    shift = shift if shift_xy is None else np.asarray(shift_xy, dtype=np.float64)
    ctx = context(road, tracks, speed, rotation_rad=rotation, shift_xy=shift, y0=float(rng.normal(0, 0.3)))
    props = []
    for _ in range(n_proposals):
        style = rng.integers(5)
        v = max(0.0, speed + float(rng.normal(0, 3.0)))
        if style == 0:
            p = straight_poses(v)
        elif style == 1:
            p = straight_poses(v, lateral_m=float(rng.choice([3.5, -3.5, 7.0, 1.8])))
        elif style == 2:
            p = straight_poses(v, accel_mps2=float(rng.uniform(-6.0, 3.0)))
        elif style == 3:
            p = np.zeros((8, 3)) if rng.random() < 0.5 else straight_poses(0.3)
        else:
            p = straight_poses(v) + rng.normal(0, 0.4, size=(8, 3)) * np.array([1.0, 1.0, 0.1])
        props.append(p)
    return ctx, np.stack(props)
