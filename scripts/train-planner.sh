#!/usr/bin/env bash
# The planner run on record (docs/results/planner.md, sixth session): the first whose waypoints
# read the goal. Planner data from buildings 0-7 (the evaluations use 1000 and up): wandering
# walks for the goal encoder's warm start on the temporal distance (to step 10,800), recovery
# walks (--drift) for the goal-pose warm start (3 epochs) and for NoMaD's objective with the
# auxiliary goal-pose loss (2.5 epochs). Each command resumes where it stopped; about 15 minutes
# of collection, 80 of distance pretraining, 23 of goal-pose pretraining and 95 of training on
# 2 cores. With the true position it reaches 6 of 10 held-out goals, with its own distance head
# 1, so it is not shipped yet.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p quadnav-cli
q=./target/release/quadnav
$q planner collect --buildings 8 --seed 0 --trajectories 15 --heading-noise 0.5 --out runs/data/sim-wander
$q planner collect --buildings 8 --seed 0 --trajectories 20 --heading-noise 0.3 --drift 0.5 --out runs/data/sim-drift
$q planner train --data runs/data/sim-wander --objective goal-distance --lr 1e-3 --warmup-steps 100 \
    --drop-connect 0 --distance-weight 1 --epochs 16 --checkpoint-every 200 --until-step 10800 \
    --out runs/planner-goal-pretrain --resume
[[ -f runs/goal-pretrain-10800.safetensors ]] ||
    cp runs/planner-goal-pretrain/nomad.safetensors runs/goal-pretrain-10800.safetensors
$q planner train --data runs/data/sim-drift --objective goal-pose --init runs/goal-pretrain-10800.safetensors \
    --lr 1e-3 --warmup-steps 100 --drop-connect 0 --distance-weight 1 --epochs 3 --checkpoint-every 200 \
    --out runs/planner-goal-pose --resume
[[ -f runs/goal-pose-3318.safetensors ]] || cp runs/planner-goal-pose/nomad.safetensors runs/goal-pose-3318.safetensors
$q planner train --data runs/data/sim-drift --init runs/goal-pose-3318.safetensors --epochs 2.5 --lr 5e-4 \
    --warmup-steps 100 --distance-weight 0.01 --goal-pose-weight 0.05 --checkpoint-every 200 \
    --out runs/planner-pose-aux --resume
$q planner eval --weights runs/planner-pose-aux/nomad.safetensors --buildings 5 --episodes-per-building 2 \
    --offline-batches 32 --localization position --json -
