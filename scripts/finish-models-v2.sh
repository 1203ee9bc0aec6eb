#!/usr/bin/env bash
# Models v2 (issue 12), after `scripts/train-models-v2.sh` has finished a model: export its best.pt to ONNX,
# evaluate it on dataset v2's test set and occlusion subsets (the paper's Table I layout), run the real-photo
# check, and write everything under runs/finish-v2/<model_id>/. With --install the ONNX, the stripped best.pt
# and a model card go into the perception package, but only when the v2 model beats the committed v1 model on
# dataset v2's test mask mAP@50 (the bar in training/v2/eval-v1-models-on-v2.json).
#   bash scripts/finish-models-v2.sh yolo11n              # export + eval + photo check, nothing installed
#   bash scripts/finish-models-v2.sh yolo11n --install    # also replace the committed model if it is better
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl} YOLO_OFFLINE=1 YOLO_AUTOINSTALL=False
H=.venv/bin/harvest
PY=.venv/bin/python
ID=${1:?usage: finish-models-v2.sh MODEL_ID [--install]}
INSTALL=${2:-}
RUN=runs/train-v2/$ID
OUT=runs/finish-v2/$ID
MODELS=services/perception/harvest_perception/models
DATA=data/citrus-amodal-v2
[ -f "$RUN/weights/best.pt" ] || { echo "no $RUN/weights/best.pt: train first" >&2; exit 1; }
mkdir -p "$OUT"

# each step is skipped when its output exists (rerun with a fresh runs/finish-v2/<id> to redo)
[ -f "$OUT/$ID.onnx" ] || $H export "$RUN/weights/best.pt" --output "$OUT/$ID.onnx" --model-id "$ID"
[ -f "$OUT/eval/results.json" ] || $H eval --model "$ID=$OUT/$ID.onnx" --data "$DATA/data.yaml" --subsets-root "$DATA/occlusion" --output "$OUT/eval"
[ -f "$OUT/photo-check/photo_check.json" ] || $H photo-check ../shared/real-citrus --model "$OUT/$ID.onnx" --out "$OUT/photo-check" --no-progress

# Better than v1 on dataset v2's test set? (mask mAP@50; the subsets are reported, not used to choose)
better=$($PY - "$ID" "$OUT/eval/results.json" training/v2/eval-v1-models-on-v2.json <<'EOF'
import json, sys
model_id, new_path, old_path = sys.argv[1:]
def test_map50(path, name):
    rows = [r for r in json.load(open(path))["results"] if r["model"] == name and r["dataset"] == "test"]
    return rows[0]["mask"]["map50"]
v1_name = {"gda-yolo11n": "gda-v1", "yolo11n": "b-v1"}[model_id]  # the names in eval-v1-models-on-v2.json
new, old = test_map50(new_path, model_id), test_map50(old_path, v1_name)
print("yes" if new > old else "no", file=sys.stdout)
print(f"{model_id}: v2 test mask mAP@50 {new:.3f} vs v1 {old:.3f}", file=sys.stderr)
EOF
)
echo "$ID better than v1: $better"
if [ "$INSTALL" = "--install" ]; then
  [ "$better" = "yes" ] || { echo "not installing $ID: v2 is not better than v1 on the test set" >&2; exit 2; }
  cp "$OUT/$ID.onnx" "$MODELS/$ID.onnx"
  cp "$RUN/weights/best.pt" "$MODELS/$ID.pt"   # Ultralytics strips the optimizer from best.pt at the end of training
  $H model-card --onnx "$MODELS/$ID.onnx" --run "$RUN" --eval-json "$OUT/eval/results.json" --eval-name "$ID" \
    --notes "$(cat training/v2/card-notes.md)"
  echo "installed $MODELS/$ID.onnx, $ID.pt and $ID.md"
fi
