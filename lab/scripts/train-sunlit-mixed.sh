#!/usr/bin/env bash
# Models v2, phase 8 (issue 12): sunlit leaves mixed with the plain views. Phase 7 (lab/scripts/train-sunlit.sh)
# trained on phase 4's scenes re-rendered with sunlit leaves only: the real-photo check rose at every epoch (0.455
# -> 0.538 one view, 0.591 with --tta) but the synthetic test set fell 0.021, likely because no training view
# looked like the test views any more. This phase continues from phase 7's last epoch on both renderings of phase
# 4's scenes (the plain views phase 4 trained on, rendered again from the same seeds, and phase 7's sunlit copies:
# 2000 views, half sunlit), to win the synthetic sets back while keeping the leaves learnt.
#   bash lab/scripts/train-sunlit-mixed.sh              # render what is missing, start/resume in the background
#   bash lab/scripts/train-sunlit-mixed.sh --data-only  # render, write data/citrus-v2-mixed.yaml, no training
#   bash lab/scripts/train-sunlit-mixed.sh --sync       # snapshot progress into lab/training/v2-mixed for a commit
#   EVAL_DATA=data/citrus-v2-eval CLOSE_DATA=data/citrus-close-eval PHASE=mixed \
#     BAR=lab/training/v2-close/eval/<model_id>-results.json bash lab/scripts/finish-models-v2.sh <model_id> [--install]
# MODELS=GDA:gda-yolo11n THREADS=2 trains the GDA model alone with both cores (phase 7 trained only that one).
set -euo pipefail
cd "$(dirname "$0")/../.."
# shellcheck source=lab/scripts/lib/combined-data.sh
source lab/scripts/lib/combined-data.sh
COMBINED=data/citrus-v2-mixed.yaml
if [ "${1:-}" != "--sync" ]; then
  mkdir -p runs/logs
  # phase 4's training views as phase 4 saw them (dataset v2 predates `texture`), and phase 7's sunlit copies;
  # evaluation views as in phases 4 and 7
  render_phase4_views plain all,-texture
  render_phase4_views sunlit all,-texture,sunlit_leaves
  render_eval_views
  wait_rendered data/citrus-v2-plain data/citrus-close-plain data/citrus-v2-sunlit data/citrus-close-sunlit \
    data/citrus-v2-eval data/citrus-close-eval
  combined_yaml "$COMBINED" citrus-v2-eval/images/val citrus-v2-eval/images/test citrus-v2-plain/images/train \
    citrus-close-plain/images/train citrus-v2-sunlit/images/train citrus-close-sunlit/images/train
fi
[ "${1:-}" = "--data-only" ] && exit 0
STAGE=mixed FROM=lab/training/v2-sunlit DATA=$COMBINED IMGSZ=480 EPOCHS=${EPOCHS:-3} LR0=0.0005 LRF=0.2 CLOSE_MOSAIC=1 \
  bash lab/scripts/continue-models-v2.sh "$@"
