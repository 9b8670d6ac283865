#!/usr/bin/env bash
# The checkpoints shipped in centaur/resources/checkpoints (navsafe demo --quick plans with them),
# made from nothing: the mini world of seed 84, the PDMS targets of its filtered navtrain and navval,
# Hydra (seed 0, early stopping on navval) and the Ego Status MLP (seed 0, 30 epochs).
#   scripts/build_demo_checkpoints.sh [BUILD_DIR]          # build, then compare with the shipped files
#   scripts/build_demo_checkpoints.sh [BUILD_DIR] --ship   # build, then replace the shipped files
# About an hour on 2 cores. Every step is resumable: run it again after an interruption.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
OUT=${1:-build/demo-checkpoints}
MODE=${2:---check}
PY=${PYTHON:-.venv/bin/python}
N="$PY -m navsafe.cli"
W=$OUT/world
SEED_WORLD=84
SEED_TRAIN=0
mkdir -p "$OUT"
[ -f "$W/scene_filters/navval.yaml" ] || $N world generate --preset mini --seed $SEED_WORLD --out "$W" --workers 2 --overwrite
[ -f "$OUT/targets_train/manifest.json" ] || $N centaur targets --data-root "$W" --split trainval \
  --filter "$W/scene_filters/navtrain.yaml" --vocab hydra_mdp_8192 --out "$OUT/targets_train" --workers 2
[ -f "$OUT/targets_val/manifest.json" ] || $N centaur targets --data-root "$W" --split trainval \
  --filter "$W/scene_filters/navval.yaml" --vocab hydra_mdp_8192 --out "$OUT/targets_val" --workers 2
$N centaur train --model hydra --data-root "$W" --filter "$W/scene_filters/navtrain.yaml" \
  --targets "$OUT/targets_train" --val-filter "$W/scene_filters/navval.yaml" --val-targets "$OUT/targets_val" \
  --patience 4 --epochs 30 --seed $SEED_TRAIN --preset mini --out "$OUT/hydra-mini" --workers 2
$N centaur train --model ego_status_mlp --data-root "$W" --filter "$W/scene_filters/navtrain.yaml" \
  --epochs 30 --seed $SEED_TRAIN --preset mini --out "$OUT/ego-mini" --workers 2
$PY scripts/package_checkpoints.py "$OUT" "$MODE"
