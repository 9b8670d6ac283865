"""Package (``--ship``) or check (``--check``) the demo checkpoints that
scripts/build_demo_checkpoints.sh trained in BUILD_DIR.

--ship: copy config.json (its paths made relative to BUILD_DIR, its timings dropped), model.pt
and vocab_average.npy into centaur/resources/checkpoints/<name>/ and record the commands, seeds
and sha256 in SOURCE.json. --check: say, file by file, whether the weights trained in BUILD_DIR
are bit for bit the shipped ones (exit 1 when not).
"""

from __future__ import annotations

import hashlib
import json
import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEST = REPO / "centaur" / "resources" / "checkpoints"
#: name -> (model, what it was trained on, the command as the build script runs it)
CHECKPOINTS = {
    "hydra-mini": ("hydra", "the embedded mini world, seed 84: its filtered navtrain (early stopping on navval)",
                   "navsafe world generate --preset mini --seed 84 --out W; navsafe centaur targets --data-root W "
                   "--split trainval --filter W/scene_filters/navtrain.yaml --out T (and navval.yaml --out V); "
                   "navsafe centaur train --model hydra --data-root W --filter W/scene_filters/navtrain.yaml "
                   "--targets T --val-filter W/scene_filters/navval.yaml --val-targets V --patience 4 --epochs 30 "
                   "--seed 0 --preset mini"),
    "ego-mini": ("ego_status_mlp", "the embedded mini world, seed 84: its filtered navtrain",
                 "navsafe world generate --preset mini --seed 84 --out W; navsafe centaur train --model ego_status_mlp "
                 "--data-root W --filter W/scene_filters/navtrain.yaml --epochs 30 --seed 0 --preset mini"),
}
WEIGHTS = ("model.pt", "vocab_average.npy")  # what must be the same bits; config.json records paths


def sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _relative(value, build: str):
    if isinstance(value, str):
        return value.replace(build, "BUILD")
    if isinstance(value, dict):
        return {k: _relative(v, build) for k, v in value.items()}
    if isinstance(value, list):
        return [_relative(v, build) for v in value]
    return value


def ship(build: Path) -> None:
    source = {"what": "checkpoints navsafe demo --quick plans with; made by scripts/build_demo_checkpoints.sh",
              "checkpoints": {}}
    for name, (model, trained_on, command) in CHECKPOINTS.items():
        src, dst = build / name, DEST / name
        config = json.loads((src / "config.json").read_text())
        if not config.get("finished"):
            sys.exit(f"{src}: training is not finished")
        config.pop("timing_s", None)
        config = _relative(config, str(build.resolve()))
        config = _relative(config, str(build))
        shutil.rmtree(dst, ignore_errors=True)
        dst.mkdir(parents=True)
        (dst / "config.json").write_text(json.dumps(config, indent=1, sort_keys=True) + "\n")
        for f in WEIGHTS:
            if (src / f).is_file():
                shutil.copyfile(src / f, dst / f)
        files = sorted(p.name for p in dst.iterdir())
        source["checkpoints"][name] = {"model": model, "trained_on": trained_on, "command": command,
                                       "selected": config.get("selected"), "n_tokens": config.get("n_tokens"),
                                       "sha256": {f: sha256(dst / f) for f in files}}
        print(f"{name}: {', '.join(files)}")
    (DEST / "SOURCE.json").write_text(json.dumps(source, indent=1, sort_keys=True) + "\n")


def check(build: Path) -> int:
    shipped = json.loads((DEST / "SOURCE.json").read_text())["checkpoints"]
    bad = 0
    for name, info in shipped.items():
        for f in WEIGHTS:
            if f not in info["sha256"]:
                continue
            got = sha256(build / name / f) if (build / name / f).is_file() else "(missing)"
            same = got == info["sha256"][f]
            bad += not same
            print(f"{name}/{f}: {'the same bits' if same else 'DIFFERENT'} ({got[:16]}, shipped {info['sha256'][f][:16]})")
    return 1 if bad else 0


if __name__ == "__main__":
    build_dir, mode = Path(sys.argv[1]), (sys.argv[2] if len(sys.argv) > 2 else "--check")
    if mode == "--ship":
        ship(build_dir)
    else:
        sys.exit(check(build_dir))
