#!/usr/bin/env bash
# Models v2, second phase (issue 12): both models continue from their committed epoch-40 weights
# (lab/training/v2/<model_id>/portable.pt) for EPOCHS more epochs on the same data, seed and settings, with a
# fresh linear schedule from lr0 0.002 (the first phase's rate near its epoch 32 of 40) and no warm-up, so the
# tail of the schedule is repeated at four times its length instead of restarting at 0.01. Resumable like the first phase:
#   bash lab/scripts/continue-models-v2.sh          # start/resume both in the background (1 torch thread each)
#   bash lab/scripts/continue-models-v2.sh --sync   # snapshot progress into lab/training/v2-continued for a commit
# A later phase sets where it starts from and its schedule, e.g. the third (a finish at a higher input size):
#   STAGE=480 FROM=lab/training/v2-continued IMGSZ=480 EPOCHS=4 LR0=0.001 LRF=0.1 CLOSE_MOSAIC=2 \
#     bash lab/scripts/continue-models-v2.sh        # runs/train-v2-480, lab/training/v2-480
set -euo pipefail
cd "$(dirname "$0")/../.."
export MUJOCO_GL=${MUJOCO_GL:-egl} YOLO_OFFLINE=1 YOLO_AUTOINSTALL=False
H=.venv/bin/harvest
DATA=${DATA:-data/citrus-amodal-v2/data.yaml}  # a later phase may add data (lab/scripts/train-close-range.sh)
STAGE=${STAGE:-continued}
FROM=${FROM:-lab/training/v2}    # the portable.pt of the run before (not committed), per model; "installed": models/<id>.pt
FREEZE=${FREEZE:-0}          # train only the layers from this index on (24: the Segment head alone)
EPOCHS=${EPOCHS:-20}
IMGSZ=${IMGSZ:-320}
LR0=${LR0:-0.002}
LRF=${LRF:-0.01}
CLOSE_MOSAIC=${CLOSE_MOSAIC:-4}
PROJECT=runs/train-v2-$STAGE
OUT=lab/training/v2-$STAGE
mkdir -p "$PROJECT" runs/logs "$OUT"

LOG_TAG="$STAGE-"
# shellcheck source=lab/scripts/lib/training-phase.sh
source lab/scripts/lib/training-phase.sh

if [ "${1:-}" = "--sync" ]; then
  sync_one gda-yolo11n; sync_one yolo11n; exit 0
fi

# the default data is dataset v2 (it predates `texture`); a phase with its own data renders it itself
if [ "$DATA" = data/citrus-amodal-v2/data.yaml ] && [ ! -f data/citrus-amodal-v2/READY ]; then
  $H dataset --out data/citrus-amodal-v2 --domain all,-texture --no-progress
fi

for pair in ${MODELS:-GDA:gda-yolo11n B:yolo11n}; do  # MODELS="B:yolo11n": one model only
  id=${pair#*:}
  weights=$FROM/$id/portable.pt
  [ "$FROM" = installed ] && weights=services/perception/harvest_perception/models/$id.pt
  start_one "${pair%%:*}" "$id" --data "$DATA" --imgsz "$IMGSZ" --epochs "$EPOCHS" --weights "$weights" \
    --lr0 "$LR0" --lrf "$LRF" --warmup-epochs 0 --close-mosaic "$CLOSE_MOSAIC" --freeze "$FREEZE"
done
