"""One BEV + camera picture per category of the embedded world, for ``docs/world.md``.

Usage::

    .venv/bin/python benchmarks/world_pictures.py WORLD_DIR [--out docs/img/world]

Picks, for every category, the last of its tokens that pass NAVSIM's filtering in the first test
log that has any (the scenes a planner is scored on): the labelled frame nearest the human's
reaction, with the cause in view and the reaction not yet in the ego status (logs by day before
logs at night, where the camera shows little). The title says how long the cause has been there
and when the human reacts.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("world", type=Path)
    ap.add_argument("--out", type=Path, default=Path("docs/img/world"))
    args = ap.parse_args()

    from navsafe.categories import navsafe_categories
    from navsafe.data.loader import SceneLoader
    from navsafe.data.root import synthetic_label
    from navsafe.data.scene import SensorConfig
    from navsafe.data.scene_filter import read_scene_filter
    from navsafe.render.bev import render_scene

    CATEGORY_CODES = {c.name: c.code for c in navsafe_categories()}

    manifest = json.loads((args.world / "navsafe_world" / "scenarios.json").read_text())
    rows = list(csv.DictReader((args.world / "navsafe_world" / "token_categories.csv").open()))
    loader = SceneLoader(args.world, "test", read_scene_filter(args.world / "scene_filters" / "navtest.yaml"))
    selected = set(loader.tokens())
    args.out.mkdir(parents=True, exist_ok=True)
    note = synthetic_label(args.world)
    for category, code in CATEGORY_CODES.items():
        # daylight first: at night (bad weather) the camera shows what the headlights reach, little
        recs = [r for r in manifest["logs"] if r["split"] == "test" and r["category"] == category]
        logs = [r["log_name"] for r in sorted(recs, key=lambda r: float((r.get("weather") or {}).get("night", 0.0)) > 0)]
        toks = []
        for log in logs:
            toks = [r["token"] for r in rows if r["log_name"] == log and r["category"] == category and r["token"] in selected]
            if toks:
                break
        if not toks:
            print(f"{category}: no token")
            continue
        token = toks[-1]
        rec = next(r for r in manifest["logs"] if r["log_name"] == log)
        t = rec["token_times_s"][rec["tokens"].index(token)]
        since = t - rec["event_window_s"][0]
        react = rec.get("reaction_s", float("inf"))
        when = f"reacts {react - t:.1f} s later" if react != float("inf") else "no reaction to wait for"
        scene = loader.load(token, sensor_config=SensorConfig(cam_f0=True))
        path = render_scene(scene, args.out / f"{code}.png", radius_m=40.0,
                            synthetic_note=f"{category} ({code}): cause in view {since:.1f} s, human {when} - {note}",
                            dpi=70)
        print(f"{category}: {path}")


if __name__ == "__main__":
    main()
