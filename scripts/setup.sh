#!/usr/bin/env bash
# Idempotent setup: system libraries (as root), torch's CPU build first, then this package.
# Usage: bash scripts/setup.sh            (runtime + dev extra)
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PYTHON:-python3}

APT_PKGS="libllvm19 libusb-1.0-0 libgl1 libgomp1"
missing=""
for p in $APT_PKGS; do dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"; done
if [ -n "$missing" ]; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    echo "[setup] apt-get install$missing"
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $missing >/dev/null
  else
    echo "[setup] missing system packages:$missing"
    echo "[setup] run as root: apt-get install -y$missing"
    echo "[setup] (libllvm19 lets Mitsuba use its LLVM variant; without it renders fall back to"
    echo "[setup]  the slower scalar_rgb variant. libusb-1.0-0 is needed by open3d.)"
  fi
fi

# torch first, pinned: the CPU build lies on local disk; anything else pulls a CUDA build.
if ! $PY -c "import torch, sys; sys.exit(0 if torch.__version__.startswith('2.13.0') else 1)" 2>/dev/null; then
  $PY -m pip install -q torch==2.13.0
fi
if ! $PY -c "import smplicit, pytest, smplx, anny, mitsuba, open3d, ray" 2>/dev/null \
   || [ pyproject.toml -nt .setup-stamp ]; then
  $PY -m pip install -q -e ".[dev]"
  touch .setup-stamp
fi
echo "[setup] ok"
