#!/usr/bin/env bash
# Models v2, phase 5 (issue 12): the real photos' small fruit. On the real-photo check the committed models find
# 17 of 20 fruit at 1.3-1.7x the training width but a third of those below it (docs/real-photo-check.md, by
# width); dataset v2 renders its trees from 0.25-0.65 m (fruit 30-102 px wide, 10th-90th percentile). The
# `+far` scene of lab/scripts/domain-ablation.py (the same trees from 0.5-1.0 m) found more of the small fruit and
# fewer of the large ones, so the far views are added to dataset v2 and the close-range set, not put in their
# place. This renders the far-view set (data/citrus-far: 400 train + 100 test views) and continues both models
# from phase 4 (lab/training/v2-close) on all three, at 480:
#   bash lab/scripts/train-far-views.sh            # start/resume both in the background (1 torch thread each)
#   bash lab/scripts/train-far-views.sh --sync     # snapshot progress into lab/training/v2-far for a commit
#   PHASE=far BAR=lab/training/v2-close/eval/<model_id>-results.json bash lab/scripts/finish-models-v2.sh <model_id> [--install]
set -euo pipefail
cd "$(dirname "$0")/../.."
# shellcheck source=lab/scripts/lib/combined-data.sh
source lab/scripts/lib/combined-data.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
H=.venv/bin/harvest
FAR=data/citrus-far
COMBINED=data/citrus-v2-close-far.yaml
if [ "${1:-}" != "--sync" ]; then
  bash lab/scripts/train-close-range.sh --data-only  # dataset v2 and the close-range set, if missing
  [ -f $FAR/READY ] || $H dataset --out $FAR --seed 3 --n-train 400 --n-val 0 --n-test 100 --subset-crops 0 \
    --domain all,-texture --randomisation.camera-distance-m 0.5,1.0 --no-progress
  # validation stays dataset v2's, so the curves continue those of the earlier phases
  combined_yaml "$COMBINED" citrus-amodal-v2/images/val citrus-amodal-v2/images/test \
    citrus-amodal-v2/images/train citrus-close/images/train citrus-far/images/train
fi
STAGE=far FROM=lab/training/v2-close DATA=$COMBINED IMGSZ=480 EPOCHS=${EPOCHS:-2} LR0=0.0005 LRF=0.2 CLOSE_MOSAIC=1 \
  bash lab/scripts/continue-models-v2.sh "$@"
