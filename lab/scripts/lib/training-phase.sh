# Shared by lab/scripts/train-models-v2.sh and lab/scripts/continue-models-v2.sh (sourced, not run). The caller sets
# H (the harvest command), DATA, PROJECT (runs/... of this phase), OUT (lab/training/... committed) and LOG_TAG.

# Copy a run's portable checkpoint, results and run info into $OUT/<id> (commit the results and run info; the
# checkpoint, which the next run starts from, is ignored by git).
sync_one() {
  local id=$1 run=$PROJECT/$1
  [ -f "$run/weights/portable.pt" ] || return 0
  mkdir -p "$OUT/$id"
  cp "$run/weights/portable.pt" "$OUT/$id/portable.pt"
  cp "$run/results.csv" "$OUT/$id/results.csv" 2>/dev/null || true
  cp "$run/harvest_run.json" "$run/args.yaml" "$OUT/$id/" 2>/dev/null || true
  echo "synced $id: $(tail -n +2 "$run/results.csv" | wc -l) epochs"
}

# start_one MODEL ID FRESH_ARGS...: resume this machine's run, else the committed checkpoint in $OUT/<id>, else
# start a new run with FRESH_ARGS (data, size, schedule); in the background at nice 5, one torch thread (THREADS=2:
# two, for one model alone on the 2-core machine).
start_one() {
  local model=$1 id=$2 run=$PROJECT/$2 log=runs/logs/train-$LOG_TAG$2.log
  shift 2
  if [ -f "$run/weights/last.pt" ]; then
    nohup nice -n 5 $H train --resume "$run" --threads "${THREADS:-1}" --workers 0 >>"$log" 2>&1 &
  elif [ -f "$OUT/$id/portable.pt" ]; then
    nohup nice -n 5 $H train --resume "$OUT/$id/portable.pt" --data "$DATA" --save-dir "$run" \
      --threads "${THREADS:-1}" --workers 0 >>"$log" 2>&1 &
  else
    nohup nice -n 5 $H train --model "$model" --model-id "$id" "$@" --seed 0 --workers 0 --threads "${THREADS:-1}" --cache \
      --project "$PROJECT" --exist-ok >>"$log" 2>&1 &
  fi
  echo "$id: pid $! (log $log)"
}
