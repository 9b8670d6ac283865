"""Pictures for docs/concepts.md: one failing case per PDMS subscore, from finished eval runs.

    python scripts/concept_pictures.py --data-root demo/world --runs demo/runs --out docs/img/concepts

For each subscore (NC, DAC, TTC, EP, C) it picks, among the runs' tokens, the first token (sorted,
so the choice is reproducible) where one planner fails *that* subscore and passes the multiplied
ones it can (NC and DAC), and draws the scene with the planner's and the human's trajectory.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import pandas as pd

CASES = (  # file, run, what fails, condition, caption
    ("nc", "constant_velocity", "NC = 0: an at-fault collision",
     lambda r: (r.no_at_fault_collisions == 0) & (r.drivable_area_compliance == 1)),
    ("dac", "constant_velocity", "DAC = 0: leaves the drivable area",
     lambda r: (r.drivable_area_compliance == 0) & (r.no_at_fault_collisions == 1)),
    ("ttc", "constant_velocity", "TTC = 0: time to collision under 0.9 s (no collision)",
     lambda r: (r.time_to_collision_within_bound == 0) & (r.no_at_fault_collisions == 1)
     & (r.drivable_area_compliance == 1)),
    ("ep", "hydra_fallback", "EP low: safe but slow (progress against PDM-Closed's)",
     lambda r: (r.ego_progress < 0.5) & (r.no_at_fault_collisions == 1) & (r.drivable_area_compliance == 1)
     & (r.time_to_collision_within_bound == 1)),
    ("c", "ego_status_mlp", "C = 0: exceeds a comfort bound (acceleration, jerk or yaw rate)",
     lambda r: (r.comfort == 0) & (r.no_at_fault_collisions == 1) & (r.drivable_area_compliance == 1)),
)


def main(argv: list[str] | None = None) -> int:
    from navsafe.data.loader import SceneLoader
    from navsafe.data.scene import SensorConfig
    from navsafe.data.scene_filter import read_scene_filter
    from navsafe.evaluate.results import read_trajectories
    from navsafe.render.bev import render_scene
    from navsafe.world.labels import synthetic_label

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data-root", type=Path, required=True)
    ap.add_argument("--runs", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args(argv)
    sf = a.data_root / "scene_filters" / "navtest.yaml"
    loader = SceneLoader(a.data_root, "test", read_scene_filter(sf) if sf.is_file() else None)
    note = synthetic_label(a.data_root)
    a.out.mkdir(parents=True, exist_ok=True)
    for key, run, caption, cond in CASES:
        res = pd.read_parquet(a.runs / run / "results.parquet")
        res = res[res["valid"]].sort_values("token")
        hit = res[cond(res)]
        if hit.empty:
            print(f"{key}: no token of {run} matches; skipped")
            continue
        row = hit.iloc[0]
        token = str(row["token"])
        poses = read_trajectories(a.runs / run)[token]
        scene = loader.load(token, sensor_config=SensorConfig(cam_f0=(loader.scene_filter.num_history_frames - 1,)))
        human = loader.human_trajectory(token).poses
        title = (f"{caption} | {run}: NC {row.no_at_fault_collisions:.0f} DAC {row.drivable_area_compliance:.0f} "
                 f"TTC {row.time_to_collision_within_bound:.0f} EP {row.ego_progress:.2f} C {row.comfort:.0f} "
                 f"-> PDMS {row.pdms:.2f}")
        path = render_scene(scene, a.out / f"{key}.png", synthetic_note=note, dpi=80, title=title,
                            trajectories={"human": (human, "#1565c0"), run: (poses, "#d81b60")})
        print(f"{key}: {token} ({run}) -> {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
