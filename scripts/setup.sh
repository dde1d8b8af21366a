#!/usr/bin/env bash
# Installs what quadnav needs and is missing, idempotently:
#   - the MuJoCo 3.17.0 runtime, unpacked from the PyPI wheel into third_party/mujoco/lib
#     (ignored by git), with the wheel's and the library's SHA-256 checked;
#   - with --render: Debian's software EGL (Mesa) for offscreen rendering on machines without a GPU.
# The project's .cargo/config.toml points the build at that folder and sets an rpath, so after this
# plain `cargo build` and `target/*/quadnav` need no environment variables.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
lib_dir="$root/third_party/mujoco/lib"
lib="$lib_dir/libmujoco.so.3.17.0"
wheel_name="mujoco-3.17.0-cp311-cp311-manylinux_2_27_x86_64.manylinux_2_28_x86_64.whl"
wheel_sha256="d66928d86a2d1b601bbaa4dc11db50214d17d5301bb8afd84721313b67ff0874"
lib_sha256="23496b023ee80fb61ab71167e94bc649f9941710fde96b18bb8204fb332523ad"

say() { echo "[setup] $*" >&2; }

sha_ok() { [[ -f "$1" ]] && [[ "$(sha256sum "$1" | cut -d' ' -f1)" == "$2" ]]; }

install_mujoco() {
  if sha_ok "$lib" "$lib_sha256" && [[ -L "$lib_dir/libmujoco.so" ]]; then
    return
  fi
  say "installing the MuJoCo 3.17.0 runtime into third_party/mujoco/lib"
  if ! python3 -m pip --version >/dev/null 2>&1; then
    say "pip is missing: installing python3-pip from Debian"
    apt-get update -qq && apt-get install -y -qq python3-pip >/dev/null
  fi
  local tmp
  tmp="$(mktemp -d)"
  trap 'rm -rf "$tmp"' RETURN
  # The cp311 build is pinned by name and hash; any Python on this machine can download it.
  python3 -m pip download --quiet --no-deps --only-binary=:all: --python-version 3.11 \
    --implementation cp --platform manylinux_2_28_x86_64 -d "$tmp" mujoco==3.17.0
  sha_ok "$tmp/$wheel_name" "$wheel_sha256" || { say "the downloaded wheel's SHA-256 does not match $wheel_sha256"; exit 1; }
  python3 - "$tmp/$wheel_name" "$tmp" <<'PY'
import sys, zipfile
zipfile.ZipFile(sys.argv[1]).extract("mujoco/libmujoco.so.3.17.0", sys.argv[2])
PY
  sha_ok "$tmp/mujoco/libmujoco.so.3.17.0" "$lib_sha256" || { say "libmujoco.so.3.17.0's SHA-256 does not match $lib_sha256"; exit 1; }
  mkdir -p "$lib_dir"
  mv "$tmp/mujoco/libmujoco.so.3.17.0" "$lib"
  ln -sf libmujoco.so.3.17.0 "$lib_dir/libmujoco.so"
}

install_software_egl() {
  local missing=()
  for pkg in libegl1 libegl-mesa0 libgl1-mesa-dri; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing+=("$pkg")
  done
  ((${#missing[@]})) || return 0
  say "installing Debian's software EGL: ${missing[*]}"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
}

install_font() {
  # Learning curves and reports label their plots with DejaVu Sans.
  [[ -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ]] && return 0
  say "installing Debian's fonts-dejavu-core for plot labels"
  apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq fonts-dejavu-core >/dev/null || say "no font: plots will be skipped"
}

if ! command -v cargo >/dev/null 2>&1; then
  say "cargo is missing: install Rust 1.95 or newer with rustup (https://rustup.rs) and run this again"
  exit 1
fi
install_mujoco
install_font
[[ "${1:-}" == "--render" ]] && install_software_egl
exit 0
