# Shared by the later training phases (sourced, not run): one data.yaml over several generated datasets.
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
