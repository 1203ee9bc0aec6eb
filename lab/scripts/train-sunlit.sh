#!/usr/bin/env bash
# Models v2, phase 7 (issue 12): sunlit leaves. The photo check's contact sheets (`harvest photo-check --sheets`)
# show the highest-scored false positives to be leaves in the sun, bright yellow-green: the colour of dataset v2's
# unripe fruit, which its darker green leaves never take. The `sunlit_leaves` factor turns 5-40 % of a view's
# leaves that colour; in the ablation protocol (lab/scripts/domain-ablation.py +sunlit_leaves) it raised the check from
# 0.414 (mean of three `all` runs) to 0.561. This phase is phase 4 (lab/training/v2-close) again with that one change:
# both models continue from phase 4 for 3 epochs at 480 on phase 4's scenes (dataset v2's training views and the
# close-range views, the same seeds) re-rendered with sunlit leaves, validated on dataset v2's own val split.
# Evaluation stays on dataset v2's test split and subsets and the close-range test split, rendered as before
# (same seeds and factors: the same bytes; the training views are not rendered a second time).
#   bash lab/scripts/train-sunlit.sh              # render what is missing, start/resume both in the background
#   bash lab/scripts/train-sunlit.sh --data-only  # render, write data/citrus-v2-sunlit.yaml, no training
#   bash lab/scripts/train-sunlit.sh --sync       # snapshot progress into lab/training/v2-sunlit for a commit
#   EVAL_DATA=data/citrus-v2-eval CLOSE_DATA=data/citrus-close-eval PHASE=sunlit \
#     BAR=lab/training/v2-close/eval/<model_id>-results.json bash lab/scripts/finish-models-v2.sh <model_id> [--install]
set -euo pipefail
cd "$(dirname "$0")/../.."
# shellcheck source=lab/scripts/lib/combined-data.sh
source lab/scripts/lib/combined-data.sh
COMBINED=data/citrus-v2-sunlit.yaml
if [ "${1:-}" != "--sync" ]; then
  mkdir -p runs/logs
  # training views: phase 4's, with sunlit leaves (dataset v2 predates `texture`); evaluation views as before
  render_phase4_views sunlit all,-texture,sunlit_leaves
  render_eval_views
  wait_rendered data/citrus-v2-sunlit data/citrus-close-sunlit data/citrus-v2-eval data/citrus-close-eval
  combined_yaml "$COMBINED" citrus-v2-eval/images/val citrus-v2-eval/images/test \
    citrus-v2-sunlit/images/train citrus-close-sunlit/images/train
fi
[ "${1:-}" = "--data-only" ] && exit 0
STAGE=sunlit FROM=lab/training/v2-close DATA=$COMBINED IMGSZ=480 EPOCHS=${EPOCHS:-3} LR0=0.0005 LRF=0.2 CLOSE_MOSAIC=1 \
  bash lab/scripts/continue-models-v2.sh "$@"
