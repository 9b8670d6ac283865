#!/usr/bin/env bash
# Quick start 1: set up .venv, then run the whole loop on the embedded (synthetic) world with
# `navsafe demo`: the mini world in NAVSIM's formats -> baselines -> targets -> hydra and the Ego
# Status MLP -> Centaur, Hydra-SE, fallback -> ranking -> label queue -> simulated curators ->
# CLIP clusters -> the curated split -> leaderboard -> demo/index.html. Resumable: run it again
# after a stop and it goes on. 15-30 minutes on 2 cores (docs/benchmarks.md). Output in demo/ (or the folder given
# as $1); QUICK=1 runs `navsafe demo --quick` (a few minutes).
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup_env.sh
OUT=${1:-demo}
WORKERS=${WORKERS:-2}
EXTRA=()
if [ "${QUICK:-0}" = "1" ]; then EXTRA=(--quick); fi
.venv/bin/navsafe demo --out "$OUT" --workers "$WORKERS" "${EXTRA[@]}"
