#!/usr/bin/env bash
# Models v2, phase 9 (issue 12): the installed GDA model's Segment head alone fine-tuned on phase 8's data (phase 4's
# 1000 views plain and their 1000 sunlit copies). Phases 7 and 8 fine-tuned the whole network: the sunlit leaves
# lifted the real-photo check and the synthetic test set fell with it. Freezing the backbone and neck (layers 0-23,
# BatchNorm statistics included) keeps the features dataset v2's test set is scored on, and leaves the head to learn
# that a sunlit leaf is not a fruit (the photos' false positives, docs/real-photo-check.md) from the features it has.
#   bash lab/scripts/train-head-mixed.sh              # render what is missing, start/resume in the background
#   bash lab/scripts/train-head-mixed.sh --sync       # snapshot progress into lab/training/v2-head for a commit
#   EVAL_DATA=data/citrus-v2-eval CLOSE_DATA=data/citrus-close-eval PHASE=head \
#     BAR=lab/training/v2-close/eval/<model_id>-results.json bash lab/scripts/finish-models-v2.sh <model_id> [--install]
set -euo pipefail
cd "$(dirname "$0")/../.."
[ "${1:-}" = "--sync" ] || bash lab/scripts/train-sunlit-mixed.sh --data-only
STAGE=head FROM=installed FREEZE=${FREEZE:-24} DATA=data/citrus-v2-mixed.yaml IMGSZ=480 EPOCHS=${EPOCHS:-3} \
  LR0=${LR0:-0.001} LRF=0.2 CLOSE_MOSAIC=1 MODELS=${MODELS:-GDA:gda-yolo11n} THREADS=${THREADS:-2} \
  bash lab/scripts/continue-models-v2.sh "$@"
