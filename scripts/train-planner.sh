#!/usr/bin/env bash
# The planner run on record (docs/results/planner.md): planner data from buildings 0-7 (the
# evaluations use 1000 and up) with a wandering heading, then NoMaD's objective on the CPU
# configuration with the distance loss weighted 0.01. Its weights do not navigate yet, so none
# are shipped. Each command resumes where it stopped; about 6 minutes of collection and 25 of
# training on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p quadnav-cli
q=./target/release/quadnav
$q planner collect --buildings 8 --seed 0 --trajectories 15 --heading-noise 0.5 --out runs/data/sim-wander
$q planner train --data runs/data/sim-wander --epochs 1 --lr 5e-4 --warmup-steps 100 --distance-weight 0.01 \
    --out runs/planner-wander --resume
$q planner eval --weights runs/planner-wander/nomad.safetensors --buildings 2 --episodes-per-building 2 \
    --offline-batches 4 --localization similarity --json -
