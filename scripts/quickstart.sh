#!/usr/bin/env bash
# Quick start 1: set up .venv, write a small embedded (synthetic) world in NAVSIM's formats,
# list its scenes, render a few, and evaluate baseline agents on it. Outputs go to demo/.
set -euo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
bash scripts/setup_env.sh
NAVSAFE=.venv/bin/navsafe
OUT=${1:-demo}
$NAVSAFE world generate --preset tiny --out "$OUT/world" --seed 0
$NAVSAFE scenes ls --data-root "$OUT/world"
mkdir -p "$OUT/scenes"
for token in $(.venv/bin/python -c "
from navsafe.data.loader import SceneLoader
tokens = SceneLoader('$OUT/world', 'test').tokens()
print(' '.join(tokens[:: max(1, len(tokens) // 3)][:3]))"); do
  $NAVSAFE scenes show "$token" --data-root "$OUT/world" --out "$OUT/scenes/$token.png"
done
if $NAVSAFE eval --help > /dev/null 2>&1; then
  for agent in human constant_velocity; do
    $NAVSAFE eval --agent "$agent" --data-root "$OUT/world" --out "$OUT/runs/$agent"
  done
fi
echo "done: pictures in $OUT/scenes/, runs in $OUT/runs/"
