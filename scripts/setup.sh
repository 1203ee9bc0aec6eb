#!/usr/bin/env bash
# One-command setup on a fresh Debian/Ubuntu machine: system libraries MuJoCo needs for headless rendering,
# a virtual environment, and every service installed (editable) with the training extra and dev tools.
# Idempotent: re-running it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
PY=${PYTHON:-python3}

log() { printf '\033[1;32m[setup]\033[0m %s\n' "$*"; }

# --- system packages (EGL / OSMesa for MuJoCo's offscreen renderer, libusb for pyrealsense2) -----------------------------------
APT_PKGS="libegl1 libopengl0 libgl1-mesa-dri libosmesa6 libusb-1.0-0"  # libusb: pyrealsense2
missing=""
for p in $APT_PKGS; do
  dpkg -s "$p" >/dev/null 2>&1 || missing="$missing $p"
done
if [ -n "$missing" ]; then
  if [ "$(id -u)" = "0" ] && command -v apt-get >/dev/null; then
    log "installing system packages:$missing"
    DEBIAN_FRONTEND=noninteractive apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing
  else
    log "MuJoCo rendering needs these system packages; run:"
    echo "    sudo apt-get install -y$missing"
  fi
fi

# --- python environment --------------------------------------------------------------------------------
if [ ! -x "$VENV/bin/python" ]; then
  log "creating $VENV with $($PY --version)"
  $PY -m venv "$VENV"
fi
PIP="$VENV/bin/python -m pip"
$PIP install -q --upgrade pip
C="-c requirements/constraints.txt"
# torch first and exactly pinned: a loose range would pull a multi-GB CUDA build from PyPI.
if ! "$VENV/bin/python" -c "import torch, torchvision" 2>/dev/null; then
  log "installing torch + torchvision (training extra)"
  $PIP install -q $C torch torchvision
fi
log "installing services (editable) and dev tools"
$PIP install -q $C -r requirements/dev.txt \
  -e services/core \
  -e "services/perception[train,openvino]" \
  -e services/localiser \
  -e "services/arm[franka]" \
  -e services/sim \
  -e "services/record[kinematics,live]" \
  -e "services/bringup[eval]" \
  -e "services/camera[realsense]"
# The second, independent MCAP reader used by tests/record (npm registry; skipped with a notice without Node).
if command -v npm >/dev/null; then
  if [ ! -d tools/mcap-js/node_modules/@foxglove/schemas ]; then  # @foxglove/schemas: added later
    log "installing tools/mcap-js (npm ci)"
    npm ci --prefix tools/mcap-js --no-audit --no-fund --loglevel=error
  fi
  if [ ! -x tools/buf/node_modules/.bin/buf ]; then
    log "installing tools/buf (npm ci): buf lint / buf breaking for make lint"
    npm ci --prefix tools/buf --no-audit --no-fund --loglevel=error
  fi
else
  log "Node.js/npm not found: the @mcap/core cross-check in tests/record will be skipped and make lint cannot run buf (apt-get install -y nodejs npm)"
fi
log "done: $("$VENV/bin/harvest" --version)"
