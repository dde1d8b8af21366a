#!/usr/bin/env bash
# The planner run on record (docs/results/planner.md, seventh session). Planner data from
# buildings 0-7 (the evaluations use 1000 and up): wandering walks for the goal encoder's warm
# start on the temporal distance, recovery walks (--drift) for the goal-pose warm start and for
# NoMaD's objective with the auxiliary goal-pose loss. The last two stages also show the distance
# head goals behind the current frame as negatives (--behind-probability), as localization on a
# topological graph asks it about them (the distance pretraining stalls with them). Its
# waypoints do not read the goal yet, so it is kept as a warm start (training/planner/), not
# shipped. Each command resumes where it stopped; about 15 minutes of collection, 25 of distance
# pretraining, 9 of goal-pose pretraining and 75 of training on 2 cores.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release -p quadnav-cli
q=./target/release/quadnav
$q planner collect --buildings 8 --seed 0 --trajectories 15 --heading-noise 0.5 --out runs/data/sim-wander
$q planner collect --buildings 8 --seed 0 --trajectories 20 --heading-noise 0.3 --drift 0.5 --out runs/data/sim-drift
$q planner train --data runs/data/sim-wander --objective goal-distance --lr 1e-3 --warmup-steps 100 \
    --drop-connect 0 --distance-weight 1 --epochs 5 --until-step 3000 --checkpoint-every 200 \
    --out runs/planner-goal-pretrain --resume
$q planner train --data runs/data/sim-drift --objective goal-pose --init runs/planner-goal-pretrain/nomad.safetensors \
    --lr 1e-3 --warmup-steps 100 --drop-connect 0 --distance-weight 1 --behind-probability 0.3 --epochs 1 \
    --checkpoint-every 200 --out runs/planner-goal-pose --resume
$q planner train --data runs/data/sim-drift --init runs/planner-goal-pose/nomad.safetensors --epochs 1.2 --lr 5e-4 \
    --warmup-steps 100 --distance-weight 0.01 --goal-pose-weight 0.05 --behind-probability 0.2 \
    --checkpoint-every 200 --out runs/planner-behind --resume
# The same run extended (the cosine schedule stretched to 3 epochs from step 1,328), stopped where
# training/planner/nomad.safetensors was exported.
$q planner train --data runs/data/sim-drift --init runs/planner-goal-pose/nomad.safetensors --epochs 3 --lr 5e-4 \
    --warmup-steps 100 --distance-weight 0.01 --goal-pose-weight 0.05 --behind-probability 0.2 \
    --checkpoint-every 200 --until-step 2400 --out runs/planner-behind --resume
$q planner eval --weights runs/planner-behind/nomad.safetensors --buildings 5 --episodes-per-building 2 \
    --offline-batches 32 --json runs/planner-behind/eval.json
