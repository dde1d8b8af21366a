#!/usr/bin/env bash
# Paper Table 3 for the shipped policy: every terrain for Go2, A1 (presets and MuJoCo Menagerie's
# models), JSON and markdown per robot, and a walking GIF per robot, into docs/results/.
# Usage: scripts/loco-results.sh [EPISODES]   (the paper's protocol is 1000 per robot and terrain)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
episodes="${1:-1000}"
policy=assets/policies/loco.safetensors
out=docs/results
mkdir -p "$out"
quadnav=${QUADNAV:-target/release/quadnav}
for robot in go2 a1 assets/robots/menagerie/unitree_go2.xml assets/robots/menagerie/unitree_a1.xml; do
  name=$(basename "$robot" .xml)
  "$quadnav" loco eval --policy "$policy" --robot "$robot" --terrain all --episodes "$episodes" --seed 12345 \
    --json "$out/loco_$name.json" --markdown "$out/loco_$name.md"
  "$quadnav" loco play --policy "$policy" --robot "$robot" --terrain rough --command 0.6,0,0.3 --seconds 4 \
    --out "$out/walk_$name.gif"
done
