#!/usr/bin/env bash
# Models v2, phase 10 (issue 12): the installed GDA model fine-tuned (whole network) on phase 4's 1000 views as phase
# 4 saw them plus their copies with ripe peel and sunlit leaves. In the ablation protocol (docs/domain-randomisation.md)
# `+ripe-sunlit` is the only training set above the photo goal (0.659 / 0.614 over two seeds), against `+sunlit_leaves`'
# 0.563 that phases 7 and 8 trained on; the plain views keep dataset v2's look, green fruit included (phase 8).
#   bash lab/scripts/train-ripe-mixed.sh              # render what is missing, start/resume in the background
#   bash lab/scripts/train-ripe-mixed.sh --data-only  # render, write data/citrus-v2-ripe-mixed.yaml, no training
#   bash lab/scripts/train-ripe-mixed.sh --sync       # snapshot progress into lab/training/v2-ripe for a commit
#   EVAL_DATA=data/citrus-v2-eval CLOSE_DATA=data/citrus-close-eval PHASE=ripe \
#     BAR=lab/training/v2-close/eval/<model_id>-results.json bash lab/scripts/finish-models-v2.sh <model_id> [--install]
set -euo pipefail
cd "$(dirname "$0")/../.."
# shellcheck source=lab/scripts/lib/combined-data.sh
source lab/scripts/lib/combined-data.sh
COMBINED=data/citrus-v2-ripe-mixed.yaml
if [ "${1:-}" != "--sync" ]; then
  mkdir -p runs/logs
  render_phase4_views plain all,-texture
  render_phase4_views ripe-sunlit all,-texture,sunlit_leaves --randomisation.domain.fruit-ripeness-min 0.5
  render_eval_views
  wait_rendered data/citrus-v2-plain data/citrus-close-plain data/citrus-v2-ripe-sunlit data/citrus-close-ripe-sunlit \
    data/citrus-v2-eval data/citrus-close-eval
  combined_yaml "$COMBINED" citrus-v2-eval/images/val citrus-v2-eval/images/test citrus-v2-plain/images/train \
    citrus-close-plain/images/train citrus-v2-ripe-sunlit/images/train citrus-close-ripe-sunlit/images/train
fi
[ "${1:-}" = "--data-only" ] && exit 0
STAGE=ripe FROM=installed DATA=$COMBINED IMGSZ=480 EPOCHS=${EPOCHS:-3} LR0=0.0005 LRF=0.2 CLOSE_MOSAIC=1 \
  MODELS=${MODELS:-GDA:gda-yolo11n} THREADS=${THREADS:-2} bash lab/scripts/continue-models-v2.sh "$@"
