#!/usr/bin/env bash
# One-command setup on a fresh Debian/Ubuntu machine: system libraries MuJoCo needs for headless rendering,
# a virtual environment, and every service installed (editable).
#   scripts/setup.sh runtime   what the services and `make demo` need: no torch, no dev tools (make demo)
#   scripts/setup.sh [full]    runtime + the training tools on a CPU-sized torch + dev tools (make test)
# Idempotent: re-running it only installs what is missing. VENV=/path picks the environment (default .venv).
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
MODE=${1:-full}
case "$MODE" in runtime | full) ;; *) echo "usage: $0 [runtime|full]" >&2; exit 2 ;; esac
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
# Every service with the extras its commands use; `full` adds OpenVINO, the hardware backends and the dev tools.
PERCEPTION=services/perception ARM=services/arm CAMERA=services/camera DEV=()
if [ "$MODE" = full ]; then
  PERCEPTION="services/perception[openvino,plot]" ARM="services/arm[franka]" CAMERA="services/camera[realsense]"
  DEV=(-r requirements/dev.txt)
fi
PKGS=(-e services/core -e "$PERCEPTION" -e services/localiser -e "$ARM" -e services/sim
  -e "services/record[kinematics,live]" -e "services/bringup[eval]" -e "$CAMERA" -e "services/harvester[nbv]" "${DEV[@]}")
log "installing services (editable), $MODE"
$PIP install -q $C "${PKGS[@]}"
if [ "$MODE" = full ] && ! "$VENV/bin/python" -c "import torch, torchvision, ultralytics" 2>/dev/null; then
  # PyPI's torch for Linux is a CUDA build whose dependencies (CUDA toolkit, triton) fill 4 GB: take torch,
  # torchvision and the Ultralytics packages that require torch without their dependencies, and only what
  # they need on a CPU from requirements/train.txt (why each: that file).
  log "installing the training tools (torch $(grep -i '^torch==' requirements/constraints.txt | cut -d= -f3), CPU needs only)"
  $PIP install -q $C -r requirements/train.txt
  $PIP install -q $C --no-deps torch torchvision ultralytics-opencv-headless ultralytics-thop
fi
# The second, independent MCAP reader used by tests/record (npm registry; skipped with a notice without Node).
if [ "$MODE" = runtime ]; then
  :  # tests and lint only
elif command -v npm >/dev/null; then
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
log "done ($MODE): $("$VENV/bin/harvest" --version), $(du -sh "$VENV" | cut -f1) in $VENV"
