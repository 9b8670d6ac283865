"""NAVSIM v2's side of ``benchmarks/bench_epdms_vs_navsim_v2.py``: a long-lived worker in the NAVSIM v2
oracle venv. Reads one JSON request per stdin line, answers one JSON line:

* ``{"token": T, "poses": [[x, y, h] x 8]}``: builds T's metric cache with NAVSIM's
  ``MetricCacheProcessor`` on first use (not timed), then times ``pdm_score`` (log replay, the
  human-penalty filter on) of the poses: ``{"token", "seconds", "row"}``;
* ``{"quit": true}``: exits.

Nothing of navsafe is imported; NAVSIM is not patched.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--world", type=Path, required=True)
    args = ap.parse_args()
    world = args.world.resolve()
    os.environ.setdefault("NUPLAN_MAPS_ROOT", str(world / "maps"))
    os.environ.setdefault("NUPLAN_MAP_VERSION", "nuplan-maps-v1.0")
    import warnings

    warnings.filterwarnings("ignore")
    from navsim.common.dataclasses import SceneFilter, SensorConfig, Trajectory
    from navsim.common.dataloader import SceneLoader
    from navsim.evaluate.pdm_score import pdm_score
    from navsim.planning.metric_caching.metric_cache_processor import MetricCacheProcessor
    from navsim.planning.scenario_builder.navsim_scenario import NavSimScenario
    from navsim.planning.simulation.planner.pdm_planner.scoring.pdm_scorer import PDMScorer, PDMScorerConfig
    from navsim.planning.simulation.planner.pdm_planner.simulation.pdm_simulator import PDMSimulator
    from navsim.traffic_agents_policies.log_replay_traffic_agents import LogReplayTrafficAgents
    from nuplan.planning.simulation.trajectory.trajectory_sampling import TrajectorySampling

    sampling = TrajectorySampling(num_poses=40, interval_length=0.1)
    processor = MetricCacheProcessor(cache_path=None, force_feature_computation=True, proposal_sampling=sampling)
    scorer = PDMScorer(sampling, PDMScorerConfig(human_penalty_filter=True))
    simulator = PDMSimulator(sampling)
    policy = LogReplayTrafficAgents(sampling)
    loaders: dict[str, SceneLoader] = {}
    caches = {}
    print(json.dumps({"ready": True}), flush=True)
    for line in sys.stdin:
        req = json.loads(line)
        if req.get("quit"):
            break
        token = req["token"]
        if token not in caches:
            loader = loaders.get("all")
            if loader is None:
                loader = loaders["all"] = SceneLoader(
                    data_path=world / "navsim_logs" / "test", original_sensor_path=None,
                    scene_filter=SceneFilter(num_history_frames=4, num_future_frames=10, frame_interval=1,
                                             tokens=req.get("all_tokens")),
                    sensor_config=SensorConfig.build_no_sensors())
            scenario = NavSimScenario(loader.get_scene_from_token(token), map_root=os.environ["NUPLAN_MAPS_ROOT"],
                                      map_version="nuplan-maps-v1.0")
            caches[token] = processor.compute_metric_cache(scenario)
        traj = Trajectory(np.asarray(req["poses"], dtype=np.float64), TrajectorySampling(num_poses=8, interval_length=0.5))
        t0 = time.perf_counter()
        row, _ = pdm_score(caches[token], traj, sampling, simulator, scorer, policy)
        seconds = time.perf_counter() - t0
        first = row.iloc[0]
        keep = ("no_at_fault_collisions", "drivable_area_compliance", "driving_direction_compliance",
                "traffic_light_compliance", "ego_progress", "time_to_collision_within_bound", "lane_keeping",
                "history_comfort")
        print(json.dumps({"token": token, "seconds": seconds, "row": {k: float(first[k]) for k in keep}}), flush=True)


if __name__ == "__main__":
    main()
