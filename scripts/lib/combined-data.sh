# Shared by the later training phases (sourced, not run): one data.yaml over several generated datasets, and
# rendering them in the background.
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
# the caller waits. All at once: each rendering is resumable, and no core idles. Needs H.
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

# the close-range views of scripts/train-close-range.sh (seed 1), as `harvest dataset` flags
# shellcheck disable=SC2034  # used by the scripts that source this file
CLOSE_VIEWS=(--seed 1 --randomisation.camera-distance-m 0.2,0.4 --centre-level-weights 0.15,0.2,0.3,0.35)
