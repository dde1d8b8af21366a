#!/usr/bin/env bash
# The shipped planner fine-tuned on four layout families in rich views, with `wings` held out
# entirely, and judged per family (docs/planner.md, "Layout families"). Collection: buildings 0-2
# of each family, 20 recovery walks each (240 walks, 59,529 frames, about 5 minutes on 2 cores);
# training: one epoch, 1,612 steps of 32 samples (about 25 minutes); evaluation: `nav eval` with
# random bodies, 50 episodes per family in buildings 1000-1004 (about 6 minutes each). Every
# command resumes where it stopped or skips what is done.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p quadnav-cli
q=./target/release/quadnav
data=()
for family in corridor branching ring hall; do
  $q planner collect --family $family --views rich --buildings 3 --seed 0 --trajectories 20 \
    --heading-noise 0.3 --drift 0.5 --out runs/data/rich-$family
  data+=(--data runs/data/rich-$family)
done
$q planner train "${data[@]}" --init assets/planner/nomad-sim.safetensors --epochs 1 --lr 3e-4 \
  --warmup-steps 100 --distance-weight 0.01 --goal-pose-weight 0.05 --behind-probability 0.2 \
  --crossing-probability 0.5 --checkpoint-every 200 --out runs/planner-families --resume
mkdir -p runs/eval-families
for weights in assets/planner/nomad-sim.safetensors runs/planner-families/nomad.safetensors; do
  name=$(basename "$(dirname "$weights")")
  for family in corridor branching ring hall wings; do
    out=runs/eval-families/${name}_$family
    [ -f "$out.json" ] || $q nav eval --weights "$weights" --robot random --family $family --views rich \
      --episodes 50 --seed 1000 --json "$out.json" --markdown "$out.md"
  done
done
