"""Second-stage scenes of NAVSIM v2's two-stage pseudo-simulation, rendered by the embedded world itself.

NAVSIM v2 scores a first stage at the real frame ``t`` (and at ``t - 0.5 s``) and a second stage at
synthetic scenes 4 s later whose ego starts at candidate poses near where a planner may have driven
(``run_pdm_score.py``; NAVSIM renders them with Gaussian splatting). The embedded world can render any
ego pose: this module re-simulates a test log from the world's seed (byte-identical to the written log,
checked), and for every first-stage token ``t`` at key frame ``k`` writes, per candidate offset, one
*synthetic log* of 15 key frames ``k + 4 .. k + 18`` in which the ego drives the logged human's path
shifted by that offset (longitudinal, lateral, in the human's frame at each key frame), with the
world's traffic at those times (log replay), traffic lights, and camera and lidar rendered at the
shifted pose. Its frames ``k + 7`` and ``k + 8`` are the second-stage scenes of ``t - 0.5 s`` and ``t``
(4 history and 10 future frames each, as the first stage).

Layout (beside the world's own files; everything is marked synthetic like the rest of the world)::

    navsim_logs/synthetic/<log>.s2-<token>-lon<m>-lat<m>.pkl   OpenScene logs, 17-character frame tokens
    sensor_blobs/synthetic/<log>.s2-<token>-lon<m>-lat<m>/...  their CAM_F0 and lidar
    scene_filters/<name>_two_stage.yaml                the mapping (NAVSIM's ``reactive_all_mapping``
                                                       layout) and the filters of both stages

A frame token has 17 characters because NAVSIM v2 tells a synthetic scene by that
(``MetricCacheProcessor.compute_metric_cache``: ``len(scenario.token) == 17``), which also turns its
human-penalty filter off for them. NAVSIM reads the synthetic logs as ordinary logs.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import yaml

from navsafe.data.frame_builder import build_frame
from navsafe.data.logs import read_log, write_log
from navsafe.data.scene_filter import SceneFilter, read_scene_filter, write_scene_filter
from navsafe.data.sensors import write_image, write_pcd
from navsafe.data.two_stage import SYNTHETIC_SPLIT, SYNTHETIC_TOKEN_LEN, TwoStage
from navsafe.errors import NavsafeError

#: the second stage starts 4 s (8 key frames) after the first
STAGE_GAP_FRAMES = 8
HISTORY_FRAMES = 4
FUTURE_FRAMES = 10

#: candidate start offsets (longitudinal, lateral) in metres, in the human's frame at each key frame
DEFAULT_OFFSETS_M: tuple[tuple[float, float], ...] = ((0.0, 0.0), (-3.0, 0.0), (3.0, 0.0), (0.0, -1.0), (0.0, 1.0))


class SecondStageError(NavsafeError):
    """The world cannot give second-stage scenes (not an embedded world, or files that do not match their seed)."""


def offset_key(offset: tuple[float, float]) -> str:
    """The name part of one offset, ``lon-3-lat0.5``: files and tokens follow the offset's value, not its place in
    ``--offsets``, so a second run with other offsets never overwrites the scenes of the first."""
    return f"lon{float(offset[0]):g}-lat{float(offset[1]):g}"


def synthetic_token(seed: int, first_token: str, offset: tuple[float, float], frame: int) -> str:
    key = offset_key(offset)
    return hashlib.sha1(f"{seed}/second-stage/{first_token}/{key}/{frame}".encode()).hexdigest()[:SYNTHETIC_TOKEN_LEN]


def _world_preset(world: Path):
    """The preset and seed the world was generated with (its scenario manifest records the whole preset)."""
    from navsafe.world.generate import Preset

    manifest = world / "navsafe_world" / "scenarios.json"
    if not (world / "SYNTHETIC.json").is_file() or not manifest.is_file():
        raise SecondStageError(f"{world}: not an embedded world (no SYNTHETIC.json / navsafe_world/scenarios.json); "
                               "second-stage scenes are rendered by the world itself (on real data, bring NAVSIM v2's "
                               "synthetic scenes: navsafe scenes import-synthetic)")
    doc = json.loads(manifest.read_text())
    p = dict(doc["preset"])
    for key in ("camera_px", "ordinary_mix"):
        if key in p:
            p[key] = tuple(p[key])
    return Preset(**p), int(doc["seed"])


def write_second_stage(world: str | Path, scene_filter: str | Path, name: str | None = None,
                       offsets_m: Sequence[tuple[float, float]] = DEFAULT_OFFSETS_M,
                       progress: Callable[[int, int, str], None] | None = None) -> TwoStage:
    """Render the second stage of the filter's test tokens (see the module docstring); returns the set.

    Tokens whose log ends before ``k + 18`` (no 5 s of future after the second stage), that have no frame
    0.5 s before them with 4 history frames, or whose pair would share a token with an earlier pair (the next
    frame of a kept one: NAVSIM v2's ``create_scene_aggregators`` updates its table by token and fails on a
    token in two pairs) are left out; the mapping file says how many.
    """
    from navsafe.world.generate import build_world, plan_jobs

    world = Path(world)
    preset, seed = _world_preset(world)
    sf = read_scene_filter(scene_filter)
    wanted = list(sf.tokens or [])
    if not wanted:
        raise NavsafeError(f"{scene_filter}: lists no tokens")
    name = name or Path(scene_filter).stem
    offsets = tuple((float(a), float(b)) for a, b in offsets_m)
    if not offsets or len({offset_key(o) for o in offsets}) != len(offsets):
        raise NavsafeError(f"offsets {list(offsets)}: give at least one, each once")
    logs_dir = world / "navsim_logs" / "test"
    where: dict[str, tuple[str, int]] = {}
    frames_of: dict[str, list] = {}
    for path in sorted(logs_dir.glob("*.pkl")):
        frames = read_log(path)
        frames_of[path.stem] = frames
        for i, f in enumerate(frames):
            where[str(f["token"])] = (path.stem, i)
    missing = [t for t in wanted if t not in where]
    if missing:
        raise NavsafeError(f"{scene_filter}: {len(missing)} tokens are not in {logs_dir} (e.g. {missing[0]})")
    jobs = {(split, index): scenario for split, index, scenario, _, _ in plan_jobs(preset, seed)}
    built = build_world(seed)
    by_log: dict[str, list[tuple[str, int]]] = {}
    for t in wanted:
        log, k = where[t]
        by_log.setdefault(log, []).append((t, k))
    mapping, skipped, done = [], 0, 0
    total = len(wanted)
    for log, items in sorted(by_log.items()):
        frames = frames_of[log]
        usable, used = [], set()
        for t, k in sorted(items, key=lambda x: x[1]):
            # NAVSIM's aggregation updates rows by token: a token in two pairs makes it fail, so pairs do not share one
            if k - 1 >= HISTORY_FRAMES - 1 and k + STAGE_GAP_FRAMES + FUTURE_FRAMES < len(frames) and not {k, k - 1} & used:
                usable.append((t, k))
                used |= {k, k - 1}
        skipped += len(items) - len(usable)
        if usable:
            index = int(log.rsplit("_", 1)[1])
            run = _resimulate(built, jobs[("test", index)], index, preset, seed, frames, log)
            for t, k in usable:
                pairs = []
                for off in offsets:
                    now_tok, prev_tok = _write_synthetic_log(world, run, frames, preset, seed, log, t, k, off)
                    pairs.append((now_tok, prev_tok))
                mapping.append((t, str(frames[k - 1]["token"]), tuple(pairs)))
        done += len(items)
        if progress is not None:
            progress(done, total, f"second stage {log}")
    if not mapping:
        raise NavsafeError(f"{scene_filter}: none of its {total} tokens has 9 s of log after it for a second stage")
    out = world / "scene_filters" / f"{name}_two_stage.yaml"
    two = TwoStage(tuple(mapping), offsets, out)
    first = SceneFilter(num_history_frames=HISTORY_FRAMES, num_future_frames=FUTURE_FRAMES, frame_interval=1,
                        has_route=sf.has_route, log_names=sorted({where[t][0] for t in two.first_stage_tokens}),
                        tokens=two.first_stage_tokens)
    second_logs = sorted({_synthetic_log_name(where[now][0], now, off) for now, _, _ in mapping for off in offsets})
    second = SceneFilter(num_history_frames=HISTORY_FRAMES, num_future_frames=FUTURE_FRAMES, frame_interval=1,
                         has_route=sf.has_route, log_names=second_logs, tokens=two.second_stage_tokens)
    write_scene_filter(two.first_stage_filter_path(), first)
    write_scene_filter(two.second_stage_filter_path(), second)
    doc = {"synthetic": True, "first_stage_filter": str(Path(scene_filter).name), "offsets_m": [list(o) for o in offsets],
           "n_first_stage": len(mapping), "n_left_out": skipped, "second_stage_split": SYNTHETIC_SPLIT,
           "reactive_all_mapping": [[now, prev, [list(p) for p in pairs]] for now, prev, pairs in mapping]}
    out.write_text("# navsafe two-stage set (NAVSIM v2's reactive_all_mapping layout); rendered by the embedded world\n"
                   + yaml.safe_dump(doc, sort_keys=False))
    return two


def _resimulate(built, scenario: str, index: int, preset, seed: int, frames: list, log: str):
    from navsafe.world.generate import simulate_log, token_hex

    run = simulate_log(built, "test", index, scenario, preset, seed)
    if len(run.samples) != len(frames) or str(frames[0]["token"]) != token_hex(seed, "test", index, 0):
        raise SecondStageError(f"{log}: re-simulated {len(run.samples)} key frames, the log has {len(frames)}: "
                               "the world's files do not come from this navsafe and seed")
    return run


def _synthetic_log_name(log: str, first_token: str, offset: tuple[float, float]) -> str:
    return f"{log}.s2-{first_token}-{offset_key(offset)}"


def _write_synthetic_log(world: Path, run, log_frames: list, preset, seed: int, log: str, first_token: str, k: int,
                         offset: tuple[float, float]) -> tuple[str, str]:
    """The synthetic log of one offset: key frames ``k + 4 .. k + 18``; returns (token at k + 8, token at k + 7)."""
    from navsafe.world.generate import (
        KEYFRAME_EVERY,
        _boxes_to_global,
        _ground_cache,
        _to_global,
        annotated_actors,
    )
    from navsafe.world.sensors_render import render_front_camera, render_lidar
    from navsafe.world.traffic import REAR_AXLE_TO_CENTER_M

    name = _synthetic_log_name(log, first_token, offset)
    start = k + STAGE_GAP_FRAMES - HISTORY_FRAMES  # k + 4
    stop = k + STAGE_GAP_FRAMES + FUTURE_FRAMES  # k + 18
    ground = _ground_cache(run.net)
    headings = np.unwrap(run.ego_track[:, 2])
    dlon, dlat = offset
    tokens = [synthetic_token(seed, first_token, offset, j) for j in range(start, stop + 1)]
    log_token = hashlib.sha1(f"{seed}/second-stage-log/{name}".encode()).hexdigest()[:16]
    frames = []
    weather = run.setup.weather
    blob = world / "sensor_blobs" / SYNTHETIC_SPLIT
    for n, j in enumerate(range(start, stop + 1)):
        snap = run.samples[j]
        cx, cy, _, v = run.ego_track[j]
        h = headings[j]
        c, s = math.cos(h), math.sin(h)
        cx, cy = cx + dlon * c - dlat * s, cy + dlon * s + dlat * c
        rear = np.array([cx - REAR_AXLE_TO_CENTER_M * c, cy - REAR_AXLE_TO_CENTER_M * s, h])
        accel, yaw_rate = run.accel10[j * KEYFRAME_EVERY], run.yaw_rate10[j * KEYFRAME_EVERY]
        boxes, names, vels, tracks = annotated_actors(snap, cx, cy)
        cmd = run.spec.driving_command(run.setup.ego.path, snap["ego_s"], rear)
        frame = build_frame(
            token=tokens[n], timestamp_us=int(log_frames[j]["timestamp"]), log_name=name, log_token=log_token,
            scene_token=log_token, scene_name=f"navsafe-second-stage-{first_token}-{offset_key(offset)}",
            map_location=run.location, frame_idx=n, ego_pose_global=_to_global(run.net, rear),
            ego_velocity_mps=(v, 0.0), ego_acceleration_mps2=(accel, v * yaw_rate), driving_command=cmd,
            roadblock_ids=run.setup.route_roadblock_ids, traffic_lights=snap["lights"],
            boxes_global=_boxes_to_global(run.net, np.array(boxes).reshape(-1, 7)), box_names=names,
            box_velocities_global=np.array(vels).reshape(-1, 2), track_tokens=tracks,
            sample_prev=tokens[n - 1] if n > 0 else None, sample_next=tokens[n + 1] if n + 1 < len(tokens) else None,
            camera_sizes={"CAM_F0": preset.camera_px},
        )
        frames.append(frame)
        boxes_cls = list(zip(names, boxes, strict=True))
        img = render_front_camera(ground, np.array([cx, cy, h]), boxes_cls, snap["light_heads"], preset.camera_px, weather)
        write_image(blob / frame["cams"]["CAM_F0"]["data_path"], img)
        rng = np.random.default_rng([seed, int(first_token[:8], 16), int(hashlib.sha1(offset_key(offset).encode())
                                                                         .hexdigest()[:8], 16), j, 98])
        write_pcd(blob / frame["lidar_path"], render_lidar(rear, boxes_cls, rng, weather))
    write_log(world / "navsim_logs" / SYNTHETIC_SPLIT / f"{name}.pkl", frames)
    return tokens[HISTORY_FRAMES], tokens[HISTORY_FRAMES - 1]  # key frames k + 8 and k + 7
