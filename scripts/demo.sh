#!/usr/bin/env bash
# The main job on a fresh machine: installs what is missing, builds quadnav, runs `quadnav demo`.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup.sh --render
cargo build --release --locked
target/release/quadnav demo "$@"
