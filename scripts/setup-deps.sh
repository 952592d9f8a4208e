#!/usr/bin/env bash
# Installs the native libraries dmcm links into the checkout (git-ignored .deps/):
# libtorch from PyPI torch==2.13.0 (tch 0.26) and libmujoco from PyPI mujoco==3.17.0
# (mujoco-rs 7.0.0). Idempotent: a second run only checks and returns.
# .cargo/config.toml points LIBTORCH and MUJOCO_DYNAMIC_LINK_DIR here and sets an rpath,
# so plain `cargo build` / `cargo test` / `cargo run` need no variables afterwards.
set -euo pipefail
TORCH_VERSION=2.13.0
MUJOCO_VERSION=3.17.0
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
deps="$root/.deps"
py="$deps/py"

installed() {
  [ -d "$py/torch-$TORCH_VERSION.dist-info" ] && [ -d "$py/mujoco-$MUJOCO_VERSION.dist-info" ] &&
    [ -f "$py/torch/lib/libtorch_cpu.so" ] && [ -f "$py/mujoco/libmujoco.so.$MUJOCO_VERSION" ]
}

if ! installed; then
  PYTHON="${PYTHON:-python3}"
  if ! command -v "$PYTHON" >/dev/null 2>&1; then
    echo "dmcm set-up: $PYTHON not found. Install Python 3 with pip (Debian: apt-get install python3 python3-pip), or set PYTHON=/path/to/python3." >&2
    exit 1
  fi
  if ! "$PYTHON" -m pip --version >/dev/null 2>&1; then
    echo "dmcm set-up: pip is missing for $PYTHON. Install it (Debian: apt-get install python3-pip) and run again." >&2
    exit 1
  fi
  # The wheels unpack to about 5 GB and pip stages the downloads beside them: refuse early
  # with a clear message instead of failing halfway with ENOSPC.
  need_gb=8
  free_kb="$(df -Pk "$root" | awk 'NR == 2 { print $4 }')"
  if [ -n "$free_kb" ] && [ "$free_kb" -lt $((need_gb * 1024 * 1024)) ]; then
    echo "dmcm set-up: only $((free_kb / 1024 / 1024)) GB free on the disk holding $root; installing torch and mujoco needs about $need_gb GB (and the cargo build about 8 GB more). Free some space and run again." >&2
    exit 1
  fi
  echo "dmcm set-up: installing torch==$TORCH_VERSION and mujoco==$MUJOCO_VERSION from PyPI into .deps/ (about 5 GB, once)" >&2
  rm -rf "$py.partial"
  "$PYTHON" -m pip install --quiet --disable-pip-version-check --no-cache-dir --target "$py.partial" \
    "torch==$TORCH_VERSION" "mujoco==$MUJOCO_VERSION"
  rm -rf "$py"
  mv "$py.partial" "$py"
fi

# MuJoCo: mujoco-rs links `libmujoco.so` from MUJOCO_DYNAMIC_LINK_DIR; the wheel ships the versioned file.
mkdir -p "$deps/mujoco"
ln -sfn "../py/mujoco/libmujoco.so.$MUJOCO_VERSION" "$deps/mujoco/libmujoco.so"
ln -sfn "../py/mujoco/libmujoco.so.$MUJOCO_VERSION" "$deps/mujoco/libmujoco.so.$MUJOCO_VERSION"
installed || { echo "dmcm set-up: the install finished but the libraries are not where expected under $py" >&2; exit 1; }
