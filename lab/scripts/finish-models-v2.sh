#!/usr/bin/env bash
# Models v2 (issue 12), after `lab/scripts/train-models-v2.sh` has finished a model: export its best.pt to ONNX,
# evaluate it on dataset v2's test set and occlusion subsets (the paper's Table I layout), run the real-photo
# check, and write everything under runs/finish-v2/<model_id>/. With --install the ONNX, the stripped best.pt
# and a model card go into the perception package, but only when the v2 model beats the committed v1 model on
# dataset v2's test mask mAP@50 (the bar in lab/training/v2/eval-v1-models-on-v2.json).
#   bash lab/scripts/finish-models-v2.sh yolo11n              # export + eval + photo check, nothing installed
#   bash lab/scripts/finish-models-v2.sh yolo11n --install    # also replace the committed model if it is better
#   OVERRIDE="<why>" ... --install                        # or although it is not, the reason going into the card
# PHASE=continued (or a later STAGE of lab/scripts/continue-models-v2.sh): the same for that phase
# (runs/train-v2-<PHASE>). BAR=<results.json> sets the model to beat (PHASE=close: the phase-3 model,
# lab/training/v2-480/eval/<id>-results.json); by default the bar is the epoch-40 v2 model (lab/training/v2/eval):
# better on the test set, and on no occlusion subset
# lower by more than 0.005 mAP@50 (one fruit of a 60-image subset; zero occlusion is already at 0.99).
set -euo pipefail
cd "$(dirname "$0")/../.."
export MUJOCO_GL=${MUJOCO_GL:-egl} YOLO_OFFLINE=1 YOLO_AUTOINSTALL=False
H=.venv/bin/harvest
PY=.venv/bin/python
ID=${1:?usage: finish-models-v2.sh MODEL_ID [--install]}
INSTALL=${2:-}
PHASE=${PHASE:-first}
case $PHASE in
  first) RUN=runs/train-v2/$ID OUT=runs/finish-v2/$ID BAR=lab/training/v2/eval-v1-models-on-v2.json NOTES=lab/training/v2/card-notes.md ;;
  *) RUN=runs/train-v2-$PHASE/$ID OUT=runs/finish-v2-$PHASE/$ID BAR=${BAR:-lab/training/v2/eval/$ID-results.json}
    NOTES=lab/training/v2-$PHASE/card-notes.md ;;
esac
# the close-range set's test split (lab/scripts/train-close-range.sh), when rendered, is evaluated as subset `close`
# (CLOSE_DATA: another rendering of that split, e.g. lab/scripts/train-sunlit.sh's test-only data/citrus-close-eval)
CLOSE_DATA=${CLOSE_DATA:-data/citrus-close}
CLOSE_SUBSET=()
[ -f "$CLOSE_DATA/READY" ] && CLOSE_SUBSET=(--subset "close=$CLOSE_DATA/data.yaml")
# and so is the far-view set's (lab/scripts/train-far-views.sh), as `far`
[ -f data/citrus-far/READY ] && CLOSE_SUBSET+=(--subset far=data/citrus-far/data.yaml)
MODELS=services/perception/harvest_perception/models
DATA=${EVAL_DATA:-data/citrus-amodal-v2}  # its test split and occlusion subsets (EVAL_DATA: a test-only rendering)
[ -f "$RUN/weights/best.pt" ] || { echo "no $RUN/weights/best.pt: train first" >&2; exit 1; }
mkdir -p "$OUT"

# each step is skipped when its output exists (rerun with a fresh runs/finish-v2/<id> to redo)
# --dynamic: the service may shrink the input per frame (input_size_from_depth); at the default size the outputs
# are those of a fixed-size export
[ -f "$OUT/$ID.onnx" ] || $H export "$RUN/weights/best.pt" --output "$OUT/$ID.onnx" --model-id "$ID" --dynamic
[ -f "$OUT/eval/results.json" ] || $H eval --model "$ID=$OUT/$ID.onnx" --data "$DATA/data.yaml" --subsets-root "$DATA/occlusion" "${CLOSE_SUBSET[@]}" --output "$OUT/eval"
# the check's fruit width is measured from dataset v2's training split; 50.0 px is that measurement, for a machine
# that did not render the split (lab/scripts/train-sunlit.sh)
FRUIT=()
[ -f data/citrus-amodal-v2/annotations_train.json ] || FRUIT=(--fruit-px 50)
[ -f "$OUT/photo-check/photo_check.json" ] || $H photo-check ../shared/real-citrus --model "$OUT/$ID.onnx" --out "$OUT/photo-check" --no-progress "${FRUIT[@]}"

# Better than the bar? first phase: v1 on dataset v2's test set (mask mAP@50; subsets reported, not used to
# choose). later phases: the committed v2 model on the test set, and no subset worse by more than 0.005.
better=$($PY - "$ID" "$OUT/eval/results.json" "$BAR" "$PHASE" <<'EOF'
import json, sys
model_id, new_path, old_path, phase = sys.argv[1:]
def map50(path, name):
    return {r["dataset"]: r["mask"]["map50"] for r in json.load(open(path))["results"] if r["model"] == name}
old_name = model_id if phase != "first" else {"gda-yolo11n": "gda-v1", "yolo11n": "b-v1"}[model_id]
new, old = map50(new_path, model_id), map50(old_path, old_name)
ok = new["test"] > old["test"]
for dataset in old:
    print(f"{model_id} {dataset}: mask mAP@50 {new[dataset]:.3f} vs bar {old[dataset]:.3f}", file=sys.stderr)
    if phase != "first" and dataset != "test":
        ok = ok and new[dataset] >= old[dataset] - 0.005
print("yes" if ok else "no", file=sys.stdout)
EOF
)
echo "$ID better than the bar ($BAR): $better"
if [ "$INSTALL" = "--install" ]; then
  NOTE_TEXT=$(cat "$NOTES")
  if [ "$better" != "yes" ]; then
    # OVERRIDE="<why>": install anyway, with the reason in the model card (a judgement, so it must be written down)
    [ -n "${OVERRIDE:-}" ] || { echo "not installing $ID: not better than $BAR (OVERRIDE=\"<why>\" to install anyway)" >&2; exit 2; }
    echo "installing $ID although it is not better than $BAR: $OVERRIDE" >&2
    NOTE_TEXT="$NOTE_TEXT Installed although not better than $BAR on every set: $OVERRIDE"
  fi
  cp "$OUT/$ID.onnx" "$MODELS/$ID.onnx"
  cp "$RUN/weights/best.pt" "$MODELS/$ID.pt"   # Ultralytics strips the optimizer from best.pt at the end of training
  $H model-card --onnx "$MODELS/$ID.onnx" --run "$RUN" --eval-json "$OUT/eval/results.json" --eval-name "$ID" \
    --notes "$NOTE_TEXT"
  echo "installed $MODELS/$ID.onnx, $ID.pt and $ID.md"
fi
