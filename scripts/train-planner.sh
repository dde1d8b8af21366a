#!/usr/bin/env bash
# The stages that made the shipped planner weights (assets/planner/README.md). Planner data from
# buildings 0-7 (the evaluations use 1000 and up): wandering walks for the goal encoder's warm
# start on the temporal distance, recovery walks (--drift) for the goal-pose warm start and for
# NoMaD's objective with the auxiliary goal-pose loss. Goals behind the current frame are shown
# to the distance head as negatives (--behind-probability), as localization on a topological
# graph asks it about them; the goal-pose losses leave them out (stages 2 and 3 ran with them in,
# at commit ef2fbb1, and their probes never learned the goal's position, so stage 4 redoes the
# goal-pose warm start without them). Each command
# resumes where it stopped; about 15 minutes of collection, 25 of distance pretraining, 16 of
# goal-pose pretraining and 200 of training on 2 cores.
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
# stage 3's weights were exported.
$q planner train --data runs/data/sim-drift --init runs/planner-goal-pose/nomad.safetensors --epochs 3 --lr 5e-4 \
    --warmup-steps 100 --distance-weight 0.01 --goal-pose-weight 0.05 --behind-probability 0.2 \
    --checkpoint-every 200 --until-step 2400 --out runs/planner-behind --resume
$q planner train --data runs/data/sim-drift --objective goal-pose --init runs/planner-behind/nomad.safetensors \
    --lr 1e-3 --warmup-steps 100 --drop-connect 0 --distance-weight 1 --epochs 1 \
    --checkpoint-every 200 --out runs/planner-pose-re --resume
# Begun with --epochs 1.5, stretched to 2.5 from its checkpoint at step 1,000, stopped at step
# 1,600: its diffusion policy, trained on encodings without the goal, kept ignoring it.
$q planner train --data runs/data/sim-drift --init runs/planner-pose-re/nomad.safetensors --epochs 1.5 --lr 5e-4 \
    --warmup-steps 100 --distance-weight 0.01 --goal-pose-weight 0.05 --behind-probability 0.2 \
    --checkpoint-every 200 --until-step 1000 --out runs/planner-c8 --resume
$q planner train --data runs/data/sim-drift --init runs/planner-pose-re/nomad.safetensors --epochs 2.5 --lr 5e-4 \
    --warmup-steps 100 --distance-weight 0.01 --goal-pose-weight 0.05 --behind-probability 0.2 \
    --checkpoint-every 200 --until-step 1600 --out runs/planner-c8 --resume
# The same objective with a fresh diffusion policy over that encoder.
$q planner train --data runs/data/sim-drift --init runs/planner-c8/nomad.safetensors --fresh noise_pred_net \
    --epochs 2 --lr 5e-4 --warmup-steps 100 --distance-weight 0.01 --goal-pose-weight 0.05 \
    --behind-probability 0.2 --checkpoint-every 200 --out runs/planner-c8-fresh --resume
# Crossed goals (frames of other walks in the same building where this one passes), from stage 6's
# export (the committed warm start was its f16 copy).
$q planner train --data runs/data/sim-drift --init runs/planner-c8-fresh/nomad.safetensors --epochs 2 --lr 3e-4 \
    --warmup-steps 100 --distance-weight 0.01 --goal-pose-weight 0.05 --behind-probability 0.2 \
    --crossing-probability 0.5 --checkpoint-every 200 --out runs/planner-c9x --resume
$q planner eval --weights runs/planner-c9x/nomad.safetensors --buildings 5 --episodes-per-building 2 \
    --offline-batches 32 --localization-frames 512 --json runs/planner-c9x/eval.json
# The shipped file: stage 7's export in float16.
$q planner convert runs/planner-c9x/nomad.safetensors runs/planner-c9x-f16.safetensors --f16
