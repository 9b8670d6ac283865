"""Parity against NAVSIM's own scores: load a shared parity case, score it, compare with ``expected``.

Case format: ``shared/pdms-parity/README.md`` (format_version 1). Tolerances are the README's:
NC, DAC, DDC, TTC, C exact; EP and PDMS ``|d| <= 1e-4``; interpolated states ``<= 1e-6``; simulated
positions ``<= 1e-4`` m, headings ``<= 1e-5`` rad, velocities ``<= 1e-4`` m/s.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from navsafe.errors import NavsafeError
from navsafe.geometry import wrap_angle
from navsafe.pdms.api import ScoringContext
from navsafe.pdms.config import DEFAULT_CONFIG, PDMSConfig
from navsafe.pdms.interpolation import interpolate_trajectories
from navsafe.pdms.map_context import MapContext
from navsafe.pdms.observation import Observation
from navsafe.pdms.scorer import aggregate, score_states
from navsafe.pdms.simulation import simulate
from navsafe.pdms.states import State, make_state

#: expected-block key -> our column
METRIC_KEYS = {
    "NC": "no_at_fault_collisions",
    "DAC": "drivable_area_compliance",
    "DDC": "driving_direction_compliance",
    "TTC": "time_to_collision_within_bound",
    "EP": "ego_progress",
    "C": "comfort",
    "PDMS": "score",
}
EXACT_KEYS = ("NC", "DAC", "DDC", "TTC", "C")


@dataclass(frozen=True)
class Tolerances:
    """README tolerances."""

    ep: float = 1e-4
    pdms: float = 1e-4
    interpolated: float = 1e-6
    position_m: float = 1e-4
    heading_rad: float = 1e-5
    velocity_mps: float = 1e-4


@dataclass(frozen=True, eq=False)
class ParityCase:
    """One parity case: the scene, the proposal and NAVSIM's expected block."""

    case_id: str
    path: Path
    context: ScoringContext
    proposal_poses: np.ndarray
    proposal_interval_s: float
    reference_poses: np.ndarray
    reference_interval_s: float
    expected: dict
    description: str = ""


@dataclass
class ParityResult:
    """Our numbers, NAVSIM's, and whether they agree within tolerance."""

    case_id: str
    ours: dict[str, float]
    navsim: dict[str, float]
    state_diffs: dict[str, float]
    failures: list[str] = field(default_factory=list)
    info: dict[str, object] = field(default_factory=dict)

    @property
    def passed(self) -> bool:
        return not self.failures

    def to_dict(self) -> dict:
        return {
            "case_id": self.case_id,
            "passed": self.passed,
            "failures": self.failures,
            "ours": self.ours,
            "navsim": self.navsim,
            "state_diffs": self.state_diffs,
            "info": self.info,
        }


class ParityFileError(NavsafeError):
    """A parity file that cannot be read; the message is one line naming the file."""


def _need(obj: dict, key: str, where: str, path: Path):
    if not isinstance(obj, dict) or key not in obj:
        raise ParityFileError(f"{path}: missing key {where}{key!r}")
    return obj[key]


def _poses(block: dict, where: str, path: Path) -> tuple[np.ndarray, float]:
    poses = np.asarray(_need(block, "poses", where, path), dtype=np.float64)
    interval = float(_need(block, "interval_s", where, path))
    if poses.ndim != 2 or poses.shape[1] != 3:
        raise ParityFileError(f"{path}: {where}poses must be [[x, y, heading], ...], got shape {poses.shape}")
    return poses, interval


def load_case(path: str | Path, config: PDMSConfig = DEFAULT_CONFIG) -> ParityCase:
    """Read one case file into a :class:`ScoringContext` plus proposal; errors name the file."""
    path = Path(path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise ParityFileError(f"{path}: cannot read ({exc.__class__.__name__}: {exc})") from None
    except json.JSONDecodeError as exc:
        raise ParityFileError(f"{path}: not valid JSON ({exc.msg} at line {exc.lineno})") from None
    if not isinstance(data, dict):
        raise ParityFileError(f"{path}: expected a JSON object")
    version = data.get("format_version")
    if version != 1:
        raise ParityFileError(f"{path}: unsupported format_version {version!r} (expected 1)")
    try:
        return _build_case(data, path, config)
    except ParityFileError:
        raise
    except (ValueError, TypeError, KeyError, IndexError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else exc.__class__.__name__
        raise ParityFileError(f"{path}: {message}") from None


def _build_case(data: dict, path: Path, config: PDMSConfig) -> ParityCase:
    ego = _need(data, "ego", "", path)
    init = make_state(
        x=float(_need(ego, "x", "ego.", path)), y=float(_need(ego, "y", "ego.", path)),
        heading=float(_need(ego, "heading", "ego.", path)),
        vx=float(ego.get("vx", 0.0)), vy=float(ego.get("vy", 0.0)), ax=float(ego.get("ax", 0.0)),
        ay=float(ego.get("ay", 0.0)), steering_angle=float(ego.get("steering_angle", 0.0)),
        yaw_rate=float(ego.get("yaw_rate", 0.0)), yaw_accel=float(ego.get("yaw_accel", 0.0)),
    )
    timestamp_us = int(ego.get("timestamp_us", 0))

    agents = _need(data, "agents", "", path)
    steps = config.num_observation_steps
    m = len(agents)
    centers = np.zeros((steps, m, 2))
    headings = np.zeros((steps, m))
    velocities = np.zeros((steps, m, 2))
    present = np.zeros((steps, m), dtype=bool)
    ids, types, lengths, widths = [], [], np.zeros(m), np.zeros(m)
    for j, agent in enumerate(agents):
        where = f"agents[{j}]."
        ids.append(str(_need(agent, "id", where, path)))
        types.append(str(_need(agent, "type", where, path)))
        lengths[j] = float(_need(agent, "length", where, path))
        widths[j] = float(_need(agent, "width", where, path))
        poses = _need(agent, "poses", where, path)
        if len(poses) != steps:
            raise ParityFileError(f"{path}: {where}poses has {len(poses)} entries, expected {steps}")
        for s, pose in enumerate(poses):
            if pose is None:
                continue
            if len(pose) < 3:
                raise ParityFileError(f"{path}: {where}poses[{s}] must be [x, y, heading, vx, vy]")
            centers[s, j] = pose[0], pose[1]
            headings[s, j] = pose[2]
            if len(pose) >= 5:
                velocities[s, j] = pose[3], pose[4]
            present[s, j] = True
    observation = Observation.from_boxes(ids, types, centers, headings, lengths, widths, velocities, present,
                                         config)

    mp = _need(data, "map", "", path)

    def blocks(key: str, inner: str):
        return [(b["id"], b["polygon"], [(lane["id"], lane["polygon"]) for lane in b.get(inner, [])])
                for b in mp.get(key, [])]

    center0 = init[:2] + config.rear_axle_to_center_m * np.array([np.cos(init[2]), np.sin(init[2])])
    map_context = MapContext.from_layers(
        roadblocks=blocks("roadblocks", "lanes"),
        roadblock_connectors=blocks("roadblock_connectors", "lane_connectors"),
        intersections=[(o["id"], o["polygon"]) for o in mp.get("intersections", [])],
        carparks=[(o["id"], o["polygon"]) for o in mp.get("carparks", [])],
        route_lane_ids=[str(i) for i in _need(data, "route_lane_ids", "", path)],
        centerline=np.asarray(_need(data, "centerline", "", path), dtype=np.float64),
        patch_center_xy=center0,
        map_radius_m=config.map_radius_m,
    )
    ref_poses, ref_interval = _poses(_need(data, "reference_trajectory", "", path), "reference_trajectory.", path)
    prop_poses, prop_interval = _poses(_need(data, "proposal_trajectory", "", path), "proposal_trajectory.", path)
    context = ScoringContext.from_reference_poses(init, ref_poses, observation, map_context, ref_interval,
                                                  timestamp_us, config)
    expected = _need(data, "expected", "", path)
    for key in METRIC_KEYS:
        _need(expected, key, "expected.", path)
    return ParityCase(
        case_id=str(data.get("case_id", path.stem)), path=path, context=context, proposal_poses=prop_poses,
        proposal_interval_s=prop_interval, reference_poses=ref_poses, reference_interval_s=ref_interval,
        expected=expected, description=str(data.get("description", "")),
    )


def _state_diff(ours: np.ndarray, theirs: np.ndarray) -> np.ndarray:
    diff = np.abs(ours - theirs)
    diff[..., State.HEADING] = np.abs(wrap_angle(ours[..., State.HEADING] - theirs[..., State.HEADING]))
    return diff


def _time_idx(value: float) -> int | None:
    return None if not np.isfinite(value) else int(value)


def compare_case(case: ParityCase, tolerances: Tolerances = Tolerances()) -> ParityResult:
    """Score the case the way NAVSIM did and compare every checked quantity."""
    ctx = case.context
    cfg = ctx.config
    proposal_ref = interpolate_trajectories(case.proposal_poses[None], ctx.initial_state, case.proposal_interval_s,
                                            ctx.timestamp_us, cfg)
    batch = np.concatenate([ctx.reference_states[None], proposal_ref])
    states = simulate(batch, ctx.initial_state, cfg)
    metrics = score_states(states, ctx.observation, ctx.map_context, cfg)
    agg = aggregate(metrics, cfg)
    exp = case.expected

    ours = {key: float(agg[col][0]) for key, col in METRIC_KEYS.items()}
    ours["progress_raw_m"] = float(agg["progress_raw_m"][0])
    navsim = {key: float(exp[key]) for key in METRIC_KEYS}
    if "proposal_progress_raw_m" in exp:
        navsim["progress_raw_m"] = float(exp["proposal_progress_raw_m"])

    failures: list[str] = []
    for key in EXACT_KEYS:
        if ours[key] != navsim[key]:
            failures.append(f"{key}: ours {ours[key]:g} vs NAVSIM {navsim[key]:g}")
    for key, tol in (("EP", tolerances.ep), ("PDMS", tolerances.pdms)):
        if not abs(ours[key] - navsim[key]) <= tol:
            failures.append(f"{key}: |{ours[key]:.6g} - {navsim[key]:.6g}| > {tol:g}")

    diffs: dict[str, float] = {}
    checks = (
        ("proposal_interpolated_states", proposal_ref[0], None),
        ("reference_interpolated_states", ctx.reference_states, None),
        ("proposal_simulated_states", states[1], "sim"),
        ("reference_simulated_states", states[0], "sim"),
    )
    for key, mine, kind in checks:
        if key not in exp:
            continue
        theirs = np.asarray(exp[key], dtype=np.float64)
        if theirs.shape != mine.shape:
            failures.append(f"{key}: shape {theirs.shape} vs ours {mine.shape}")
            continue
        d = _state_diff(mine, theirs)
        short = key.replace("_states", "")
        if kind is None:
            diffs[f"{short}_max"] = float(d.max())
            if not d.max() <= tolerances.interpolated:
                failures.append(f"{short}: max |d| {d.max():.3g} > {tolerances.interpolated:g}")
            continue
        pos = float(d[:, [State.X, State.Y]].max())
        head = float(d[:, State.HEADING].max())
        vel = float(d[:, [State.VELOCITY_X, State.VELOCITY_Y]].max())
        diffs[f"{short}_position_m"] = pos
        diffs[f"{short}_heading_rad"] = head
        diffs[f"{short}_velocity_mps"] = vel
        diffs[f"{short}_other_max"] = float(np.delete(d, [State.X, State.Y, State.HEADING, State.VELOCITY_X,
                                                         State.VELOCITY_Y], axis=1).max())
        for name, value, tol in (("position", pos, tolerances.position_m), ("heading", head, tolerances.heading_rad),
                                 ("velocity", vel, tolerances.velocity_mps)):
            if not value <= tol:
                failures.append(f"{short} {name}: max |d| {value:.3g} > {tol:g}")

    info: dict[str, object] = {
        "collision_time_idx": [_time_idx(metrics.collision_time_idx[1]), exp.get("proposal_collision_time_idx")],
        "ttc_time_idx": [_time_idx(metrics.ttc_time_idx[1]), exp.get("proposal_ttc_time_idx")],
    }
    ref_exp = exp.get("reference_metrics") or {}
    if ref_exp:
        ref_ours = {
            "NC": float(metrics.no_at_fault_collisions[0]), "DAC": float(metrics.drivable_area_compliance[0]),
            "DDC": float(metrics.driving_direction_compliance[0]),
            "TTC": float(metrics.time_to_collision_within_bound[0]), "C": float(metrics.comfort[0]),
            "progress_raw_m": float(metrics.progress_raw_m[0]),
        }
        info["reference_metrics"] = {k: [v, ref_exp.get(k)] for k, v in ref_ours.items()}
    return ParityResult(case.case_id, ours, navsim, diffs, failures, info)


def run_parity(paths: Iterable[Path], tolerances: Tolerances = Tolerances(),
               progress: Callable[[int, int, str], None] | None = None) -> list[ParityResult | ParityFileError]:
    """Compare every case file; an unreadable file yields its :class:`ParityFileError` in place."""
    paths = list(paths)
    out: list[ParityResult | ParityFileError] = []
    for i, path in enumerate(paths):
        if progress is not None:
            progress(i, len(paths), path.name)
        try:
            out.append(compare_case(load_case(path), tolerances))
        except ParityFileError as exc:
            out.append(exc)
    if progress is not None:
        progress(len(paths), len(paths), "")
    return out
