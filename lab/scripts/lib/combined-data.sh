# Shared by the later training phases (sourced, not run): one data.yaml over several generated datasets, and
# rendering them in the background.
export MUJOCO_GL=${MUJOCO_GL:-egl}
H=${H:-.venv/bin/harvest}
# combined_yaml OUT VAL_DIR TEST_DIR TRAIN_DIR...: the folders relative to data/ (e.g. citrus-amodal-v2/images/val);
# the dataset hash of such a file is a hash of its datasets' READY hashes.
combined_yaml() {
  local out=$1 val=$2 test=$3
  shift 3
  local train
  train=$(printf '%s, ' "$@")
  cat >"$out" <<YAML
path: $(pwd)/data
train: [${train%, }]
val: $val
test: $test
names:
  0: citrus
YAML
}
# render OUT ARGS...: `harvest dataset --out OUT ARGS...` in the background unless OUT is already rendered (READY);
# the caller waits. All at once: each rendering is resumable, and no core idles.
render() {
  local out=$1
  shift
  [ -f "$out/READY" ] || { $H dataset --out "$out" "$@" --no-progress >"runs/logs/render-$(basename "$out").log" 2>&1 & }
}

# wait_rendered DIR...: wait for the background renderings, fail naming the first that did not finish
wait_rendered() {
  wait
  local d
  for d in "$@"; do
    [ -f "$d/READY" ] || { echo "rendering $d failed: runs/logs/render-$(basename "$d").log" >&2; return 1; }
  done
}

# the close-range views of lab/scripts/train-close-range.sh (seed 1), as `harvest dataset` flags
# shellcheck disable=SC2034  # used by the scripts that source this file
CLOSE_VIEWS=(--seed 1 --randomisation.camera-distance-m 0.2,0.4 --centre-level-weights 0.15,0.2,0.3,0.35)

# render_phase4_views NAME DOMAIN: phase 4's training scenes (dataset v2's 700 training views, seed 0, and the 300
# close-range views, seed 1) into data/citrus-v2-NAME and data/citrus-close-NAME, with the factors DOMAIN (and any
# further `harvest dataset` flags)
render_phase4_views() {
  local name=$1 domain=$2
  shift 2
  render "data/citrus-v2-$name" --n-train 700 --n-val 0 --n-test 0 --subset-crops 0 --domain "$domain" "$@"
  render "data/citrus-close-$name" "${CLOSE_VIEWS[@]}" --n-train 300 --n-val 0 --n-test 0 --subset-crops 0 \
    --domain "$domain" "$@"
}

# render_eval_views: the evaluation views of phases 7 and 8, rendered test-only: dataset v2's val, test and subsets
# (data/citrus-v2-eval) and the close-range test split (data/citrus-close-eval), as phase 4 saw them
render_eval_views() {
  render data/citrus-v2-eval --n-train 0 --domain all,-texture
  render data/citrus-close-eval "${CLOSE_VIEWS[@]}" --n-train 0 --n-val 0 --n-test 100 --subset-crops 0 \
    --domain all,-texture
}
