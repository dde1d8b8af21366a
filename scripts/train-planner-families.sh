#!/usr/bin/env bash
# The planner of the layout families (assets/planner/README.md): the corridor-only planner of
# scripts/train-planner.sh fine-tuned on four families in rich views, with `wings` held out
# entirely, and judged per family (docs/planner.md, "Layout families").
# Collection: buildings 0-3 of each family, 20 recovery walks each along centred expert routes
# (320 walks, 80,683 frames, about 10 minutes on 2 cores); training: one epoch of 32-sample
# steps (about 45 minutes);
# evaluation: `nav eval` with random bodies, 50 episodes per family in buildings 1000-1004, and
# the navigation table's rows (docs/results/navigation.md), all in rich views and with the
# controller's avoidance off, as those rows were measured.
# Every command resumes where it stopped or skips what is done.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p quadnav-cli
q=./target/release/quadnav
# The starting point: stage 7 of scripts/train-planner.sh, or, without that run, the weights the
# repository shipped before these (the same file).
init=runs/planner-c9x-f16.safetensors
if [ ! -f "$init" ]; then
  mkdir -p runs
  git show c3ba4fb:assets/planner/nomad-sim.safetensors > "$init"
fi
data=()
for family in corridor branching ring hall; do
  $q planner collect --family $family --views rich --buildings 4 --seed 0 --trajectories 20 \
    --heading-noise 0.3 --drift 0.5 --out runs/data/centred-$family
  data+=(--data runs/data/centred-$family)
done
$q planner train "${data[@]}" --init "$init" --epochs 1 --lr 3e-4 \
  --warmup-steps 100 --distance-weight 0.01 --goal-pose-weight 0.05 --behind-probability 0.2 \
  --crossing-probability 0.5 --checkpoint-every 200 --out runs/planner-centred --resume
[ -f runs/planner-centred-f16.safetensors ] ||
  $q planner convert runs/planner-centred/nomad.safetensors runs/planner-centred-f16.safetensors --f16
weights=runs/planner-centred-f16.safetensors
out=runs/eval-families
mkdir -p $out
for family in branching ring hall wings; do
  [ -f $out/family_$family.json ] || $q nav eval --weights $weights --robot random --family $family --views rich --avoid-margin 0 \
    --episodes 50 --seed 1000 --json $out/family_$family.json --markdown $out/family_$family.md
done
# The corridor family's row is the first 50 of these 100 episodes.
[ -f $out/nomad_random.json ] || $q nav eval --weights $weights --robot random --views rich --avoid-margin 0 \
  --episodes 100 --seed 1000 --json $out/nomad_random.json --markdown $out/nomad_random.md
for robot in go2 a1; do
  [ -f $out/nomad_$robot.json ] || $q nav eval --weights $weights --robot $robot --views rich --avoid-margin 0 \
    --episodes 50 --seed 1000 --json $out/nomad_$robot.json --markdown $out/nomad_$robot.md
done
