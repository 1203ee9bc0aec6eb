#!/usr/bin/env bash
# Record `harvest demo` to MCAP with every Foxglove channel (docs/record.md, "Foxglove"):
#   tools/foxglove/record_demo.sh [OUT.mcap] [extra `harvest demo` arguments]
# The demo runs its Zenoh router on a loopback port; the recorder joins it once it listens and stops when the
# demo ends. Default: one trial at the "low" occlusion level with the committed model.
set -euo pipefail
cd "$(dirname "$0")/../.."
VENV=${VENV:-.venv}
PY="$VENV/bin/python"
OUT=${1:-runs/foxglove/demo.mcap}
shift || true
PORT=${PORT:-$("$PY" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')}
ENDPOINT="tcp/127.0.0.1:$PORT"
mkdir -p "$(dirname "$OUT")"
LOGS=$(mktemp -d)

# python -m: the same commands as `harvest demo` / `harvest record`, whatever entry points are installed
"$PY" -m harvest_bringup demo --router "$ENDPOINT" --levels low --trials-per-level 1 \
  --out "$(dirname "$OUT")/demo-runs" "$@" >"$LOGS/demo.out" 2>"$LOGS/demo.err" &
DEMO=$!
trap 'kill "$DEMO" 2>/dev/null || true; [ -n "${REC:-}" ] && kill "$REC" 2>/dev/null || true' EXIT
for _ in $(seq 300); do  # up to 30 s for the router to listen
  "$PY" -c "import socket,sys; s=socket.socket(); sys.exit(s.connect_ex(('127.0.0.1', $PORT)))" && break
  kill -0 "$DEMO" 2>/dev/null || { cat "$LOGS/demo.err" >&2; exit 1; }
  sleep 0.1
done
"$PY" -m harvest_record record -o "$OUT" --force -e "$ENDPOINT" >"$LOGS/record.out" 2>"$LOGS/record.err" &
REC=$!
wait "$DEMO" || { echo "demo failed:" >&2; tail -20 "$LOGS/demo.err" >&2; exit 1; }
kill -TERM "$REC"
wait "$REC" || { tail -20 "$LOGS/record.err" >&2; exit 1; }
cat "$LOGS/demo.out"
echo "recorded $OUT (logs in $LOGS)"
