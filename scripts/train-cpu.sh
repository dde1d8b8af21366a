#!/usr/bin/env bash
# The shipped locomotion policy's training on a 2-core machine, as five stages (about 2 h 20 min;
# docs/training.md says why). Each stage is resumable: rerun the script after an interruption and
# a finished stage is skipped, an unfinished one continues from its checkpoint.
# Usage: scripts/train-cpu.sh [RUNS_DIR]   (default runs/)
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
runs="${1:-runs}"
quadnav=target/release/quadnav

# stage NAME ITERATIONS ARGS...: train (or resume) the stage in runs/NAME.
stage() {
  local name=$1 iterations=$2
  shift 2
  if [ -f "$runs/$name/checkpoint.safetensors" ]; then
    "$quadnav" loco train --out "$runs/$name" --resume --iterations "$iterations"
  else
    "$quadnav" loco train --out "$runs/$name" --iterations "$iterations" "$@"
  fi
}

stage cpu-run1 1500 --preset cpu --seed 1
stage cpu-tune 600 --preset cpu-tune --seed 2 --init-from "$runs/cpu-run1/checkpoint.safetensors"
stage cpu-careful 400 --preset cpu-tune --seed 4 --envs 256 --env-config configs/cpu-tune-careful.toml \
  --init-from "$runs/cpu-tune/checkpoint.safetensors"
stage cpu-careful2 500 --preset cpu-tune --seed 5 --envs 256 --action-std 0.4 --env-config configs/cpu-tune-careful2.toml \
  --init-from "$runs/cpu-careful/checkpoint.safetensors"
stage cpu-joints 400 --preset cpu-tune --seed 6 --envs 256 --action-std 0.4 --env-config configs/cpu-tune-joints.toml \
  --init-from "$runs/cpu-careful2/checkpoint.safetensors"
"$quadnav" loco export --checkpoint "$runs/cpu-joints/checkpoint.safetensors" --out "$runs/loco.safetensors"
