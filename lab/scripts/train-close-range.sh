#!/usr/bin/env bash
# Models v2, phase 4 (issue 12): the harvest camera's close-range view. The pre-grasp view has its target fruit
# ~0.28 m away, 114-161 px wide at 640x480 (10th-90th percentile); dataset v2 holds almost no fruit that large at
# high occlusion (>= 100 px wide with occlusion >= 0.5: 22 of its 4575 training and 3 of its 654 test fruits), and
# the 480 finish lost mask quality exactly there (docs/results.md, "The close-range view"). This renders the close-range set
# (data/citrus-close: 300 train + 100 test views, camera 0.2-0.4 m from a fruit, an occlusion class forced on the
# centre fruit, leaning high) and continues both models from phase 3 on dataset v2 + that set, at 480:
#   bash lab/scripts/train-close-range.sh            # start/resume both in the background (1 torch thread each)
#   bash lab/scripts/train-close-range.sh --sync     # snapshot progress into lab/training/v2-close for a commit
#   bash lab/scripts/train-close-range.sh --data-only  # render the data and write data/citrus-v2-close.yaml, no training
#   PHASE=close BAR=lab/training/v2-480/eval/<model_id>-results.json bash lab/scripts/finish-models-v2.sh <model_id> [--install]
set -euo pipefail
cd "$(dirname "$0")/../.."
# shellcheck source=lab/scripts/lib/combined-data.sh
source lab/scripts/lib/combined-data.sh
export MUJOCO_GL=${MUJOCO_GL:-egl}
H=.venv/bin/harvest
CLOSE=data/citrus-close
COMBINED=data/citrus-v2-close.yaml
if [ "${1:-}" != "--sync" ]; then
  [ -f data/citrus-amodal-v2/READY ] || $H dataset --out data/citrus-amodal-v2 --domain all,-texture --no-progress
  [ -f $CLOSE/READY ] || $H dataset --out $CLOSE --seed 1 --n-train 300 --n-val 0 --n-test 100 --subset-crops 0 \
    --domain all,-texture --randomisation.camera-distance-m 0.2,0.4 --centre-level-weights 0.15,0.2,0.3,0.35 --no-progress
  # both training sets; validation stays dataset v2's, so the curves continue those of the earlier phases
  combined_yaml "$COMBINED" citrus-amodal-v2/images/val citrus-amodal-v2/images/test \
    citrus-amodal-v2/images/train citrus-close/images/train
fi
[ "${1:-}" = "--data-only" ] && exit 0
STAGE=close FROM=lab/training/v2-480 DATA=$COMBINED IMGSZ=480 EPOCHS=${EPOCHS:-3} LR0=0.0005 LRF=0.2 CLOSE_MOSAIC=1 \
  bash lab/scripts/continue-models-v2.sh "$@"
