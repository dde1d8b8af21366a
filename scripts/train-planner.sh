#!/usr/bin/env bash
# The shipped planner weights (assets/planner/nomad-sim.safetensors): planner data from buildings
# 0-11 (the evaluations use 1000 and up), then NoMaD's objective on the CPU configuration with
# the distance loss weighted 0.01 (docs/planner.md says why). Each command resumes where it
# stopped; about 17 minutes of collection and an hour of training on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p quadnav-cli
q=./target/release/quadnav
$q planner collect --buildings 12 --seed 0 --trajectories 20 --out runs/data/sim
$q planner train --data runs/data/sim --epochs 1.25 --lr 5e-4 --distance-weight 0.01 --out runs/planner-cpu --resume
