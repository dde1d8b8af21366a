#!/usr/bin/env bash
# The whole test suite on a fresh machine: installs what is missing, then runs every test.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
scripts/setup.sh --render
# A panic anywhere prints its backtrace, so none can hide behind a test harness message.
export RUST_BACKTRACE=1
cargo test --workspace --locked "$@"
