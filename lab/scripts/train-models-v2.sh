#!/usr/bin/env bash
# Models v2: both models from scratch on dataset v2, same data, seed and budget, resumable. Starts a run, or
# resumes it from the portable checkpoint under lab/training/v2/<model_id>/ when this machine has no run
# directory yet. `--sync` copies each run's portable.pt, results.csv and run info into lab/training/v2/ (commit
# the results and run info; the checkpoint is ignored by git and travels by other means).
#   bash lab/scripts/train-models-v2.sh            # start/resume both in the background (1 torch thread each)
#   bash lab/scripts/train-models-v2.sh --sync     # snapshot progress into lab/training/v2 for a commit
set -euo pipefail
cd "$(dirname "$0")/../.."
export MUJOCO_GL=${MUJOCO_GL:-egl} YOLO_OFFLINE=1 YOLO_AUTOINSTALL=False
H=.venv/bin/harvest
DATA=data/citrus-amodal-v2/data.yaml
EPOCHS=${EPOCHS:-40}
IMGSZ=${IMGSZ:-320}
CLOSE_MOSAIC=${CLOSE_MOSAIC:-4}  # Ultralytics' 10 of 100, scaled to the budget
PROJECT=runs/train-v2
mkdir -p "$PROJECT" runs/logs lab/training/v2

OUT=lab/training/v2 LOG_TAG=""
# shellcheck source=lab/scripts/lib/training-phase.sh
source lab/scripts/lib/training-phase.sh

if [ "${1:-}" = "--sync" ]; then
  sync_one gda-yolo11n; sync_one yolo11n; exit 0
fi

[ -f data/citrus-amodal-v2/READY ] || $H dataset --out data/citrus-amodal-v2 --domain all,-texture --no-progress  # v2 predates `texture`

FRESH=(--data "$DATA" --imgsz "$IMGSZ" --epochs "$EPOCHS" --close-mosaic "$CLOSE_MOSAIC")
start_one GDA gda-yolo11n "${FRESH[@]}"
start_one B yolo11n "${FRESH[@]}"
