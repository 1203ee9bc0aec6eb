#!/usr/bin/env bash
# Models v2 (issue 12): both models from scratch on dataset v2, same data, seed and budget, spread over as many
# sessions as it takes. Starts a run, or resumes it from the committed portable checkpoint under
# training/v2/<model_id>/ when this machine has no run directory yet. `--sync` copies each run's portable.pt,
# results.csv and run info into training/v2/ (commit those: the next machine continues from them).
#   bash scripts/train-models-v2.sh            # start/resume both in the background (1 torch thread each)
#   bash scripts/train-models-v2.sh --sync     # snapshot progress into training/v2 for a commit
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl} YOLO_OFFLINE=1 YOLO_AUTOINSTALL=False
H=.venv/bin/harvest
DATA=data/citrus-amodal-v2/data.yaml
EPOCHS=${EPOCHS:-40}
IMGSZ=${IMGSZ:-320}
CLOSE_MOSAIC=${CLOSE_MOSAIC:-4}  # Ultralytics' 10 of 100, scaled to the budget
PROJECT=runs/train-v2
mkdir -p "$PROJECT" runs/logs training/v2

sync_one() {
  local id=$1 run=$PROJECT/$1
  [ -f "$run/weights/portable.pt" ] || return 0
  mkdir -p "training/v2/$id"
  cp "$run/weights/portable.pt" "training/v2/$id/portable.pt"
  cp "$run/results.csv" "training/v2/$id/results.csv" 2>/dev/null || true
  cp "$run/harvest_run.json" "$run/args.yaml" "training/v2/$id/" 2>/dev/null || true
  echo "synced $id: $(tail -n +2 "$run/results.csv" | wc -l) epochs"
}

if [ "${1:-}" = "--sync" ]; then
  sync_one gda-yolo11n; sync_one yolo11n; exit 0
fi

[ -f data/citrus-amodal-v2/READY ] || $H dataset --out data/citrus-amodal-v2 --domain all,-texture --no-progress  # v2 predates `texture`

start_one() {
  local model=$1 id=$2 run=$PROJECT/$2
  if [ -f "$run/weights/last.pt" ]; then
    nohup nice -n 5 $H train --resume "$run" --threads 1 --workers 0 >>"runs/logs/train-$id.log" 2>&1 &
  elif [ -f "training/v2/$id/portable.pt" ]; then
    nohup nice -n 5 $H train --resume "training/v2/$id/portable.pt" --data "$DATA" --save-dir "$run" \
      --threads 1 --workers 0 >>"runs/logs/train-$id.log" 2>&1 &
  else
    nohup nice -n 5 $H train --model "$model" --model-id "$id" --data "$DATA" --imgsz "$IMGSZ" --epochs "$EPOCHS" \
      --close-mosaic "$CLOSE_MOSAIC" --seed 0 --workers 0 --threads 1 --cache --project "$PROJECT" --exist-ok \
      >>"runs/logs/train-$id.log" 2>&1 &
  fi
  echo "$id: pid $! (log runs/logs/train-$id.log)"
}
start_one GDA gda-yolo11n
start_one B yolo11n
