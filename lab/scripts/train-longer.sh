#!/usr/bin/env bash
# Models v2, phase 6 (issue 12): a longer schedule, the one lever of the real-photo check left to a CPU. The check
# rose with training (0.152 at epoch 7, 0.348 at 20, 0.402 at 40, 0.439 at 60; docs/real-photo-check.md) and the
# paper trains 100 epochs. This continues both models from phase 4 (lab/training/v2-close) on the same data (dataset
# v2 + the close-range views, lab/scripts/train-close-range.sh renders them) for 6 more epochs at 480, at twice
# phase 4's starting rate, so that the weights move further:
#   bash lab/scripts/train-longer.sh            # start/resume both in the background (1 torch thread each)
#   bash lab/scripts/train-longer.sh --sync     # snapshot progress into lab/training/v2-long for a commit
#   PHASE=long BAR=lab/training/v2-close/eval/<model_id>-results.json bash lab/scripts/finish-models-v2.sh <model_id> [--install]
set -euo pipefail
cd "$(dirname "$0")/../.."
[ "${1:-}" = "--sync" ] || bash lab/scripts/train-close-range.sh --data-only  # renders only what is missing
STAGE=long FROM=lab/training/v2-close DATA=data/citrus-v2-close.yaml IMGSZ=480 EPOCHS=${EPOCHS:-6} LR0=0.001 LRF=0.1 \
  CLOSE_MOSAIC=2 bash lab/scripts/continue-models-v2.sh "$@"
