#!/usr/bin/env bash
# The planner run on record (docs/results/planner.md, "The warm start, measured"): planner data
# from buildings 0-7 (the evaluations use 1000 and up) with a wandering heading; the goal encoder
# alone on the temporal distance (stopped at step 5600 of 16 epochs' schedule); then NoMaD's
# objective from it on the CPU configuration with the distance loss weighted 0.01 (stopped at
# step 900). Its weights do not navigate yet, so none are shipped. Each command resumes where it
# stopped; about 6 minutes of collection, 43 of pretraining and 28 of training on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p quadnav-cli
q=./target/release/quadnav
$q planner collect --buildings 8 --seed 0 --trajectories 15 --heading-noise 0.5 --out runs/data/sim-wander
$q planner train --data runs/data/sim-wander --objective goal-distance --lr 1e-3 --warmup-steps 100 \
    --drop-connect 0 --distance-weight 1 --epochs 16 --checkpoint-every 200 --until-step 5600 \
    --out runs/planner-goal-pretrain --resume
[[ -f runs/goal-pretrain-5600.safetensors ]] ||
    cp runs/planner-goal-pretrain/nomad.safetensors runs/goal-pretrain-5600.safetensors
$q planner train --data runs/data/sim-wander --init runs/goal-pretrain-5600.safetensors --epochs 1.5 \
    --lr 5e-4 --warmup-steps 100 --distance-weight 0.01 --checkpoint-every 100 --until-step 900 \
    --out runs/planner-wander-warm --resume
$q planner eval --weights runs/planner-wander-warm/nomad.safetensors --buildings 2 --episodes-per-building 2 \
    --offline-batches 4 --json -
