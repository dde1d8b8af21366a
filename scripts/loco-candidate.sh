#!/usr/bin/env bash
# Whether a locomotion checkpoint is better than the shipped policy: the same measurements for
# both, side by side (paper Table 3 on the presets and the Menagerie files, random bodies on flat
# and rough ground, turning on the spot, which the paper's commands never ask for and the
# navigation loop does, and the expert-planner navigation loop, where what remains is the policy).
# A climbing stage ships only when it is no worse on any of them (docs/training.md).
# Usage: scripts/loco-candidate.sh CHECKPOINT [EPISODES] [OUT_DIR]   (defaults: 200, out/candidate)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
candidate="$1"
episodes="${2:-200}"
out="${3:-out/candidate}"
quadnav=${QUADNAV:-target/release/quadnav}
mkdir -p "$out"
for which in shipped candidate; do
  policy=assets/policies/loco.safetensors
  [ "$which" = candidate ] && policy="$candidate"
  for robot in go2 a1 assets/robots/menagerie/unitree_go2.xml assets/robots/menagerie/unitree_a1.xml; do
    name=$(basename "$robot" .xml)
    "$quadnav" loco eval --policy "$policy" --robot "$robot" --terrain all --episodes "$episodes" --seed 12345 \
      --json "$out/${which}_loco_$name.json" --markdown "$out/${which}_loco_$name.md"
  done
  for terrain in flat rough; do
    "$quadnav" loco eval --policy "$policy" --robot random --terrain "$terrain" --episodes 100 --seed 12345 \
      --json "$out/${which}_random_$terrain.json"
  done
  for robot in go2 a1; do
    "$quadnav" loco play --policy "$policy" --robot "$robot" --command 0,0,0.8 --seconds 8 \
      --out "$out/${which}_turn_$robot.gif" | tee "$out/${which}_turn_$robot.txt"
  done
  for robot in go2 random; do
    "$quadnav" nav eval --planner expert --policy "$policy" --robot "$robot" --episodes 100 --buildings 5 --seed 1000 \
      --json "$out/${which}_nav_expert_$robot.json"
  done
done
echo "wrote the shipped policy's and the candidate's measurements to $out"
