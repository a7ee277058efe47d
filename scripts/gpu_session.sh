#!/usr/bin/env bash
# A GPU session longer than one call (one command runs at most 10 minutes, a warm machine
# keeps its /tmp and its background process sessions for as long as calls follow each
# other). `start` launches scripts/gpu_session_pipeline.sh in a process session of its
# own (setsid), from a copy of this checkout under SESSION_DIR, so that it outlives the
# call; `wait` finds it running. Either then waits up to CALL_S s (or until the pipeline
# is done) and packs everything it has written so far into $OUT/session.tgz: bench.json,
# the run folders with their checkpoints (a link cut short can be resumed from them), the
# evaluations and the logs. Unpack with `tar -xzf session.tgz -C DIR`.
# Usage: scripts/gpu_session.sh start|wait [call_s]   (the pipeline's env: PRESETS, IN,
#   EVAL_SCENARIOS, ... as in scripts/gpu_train_chain.sh and scripts/gpu_session_pipeline.sh)
set -u
MODE=$1
CALL_S=${2:-560}
S=${SESSION_DIR:-/tmp/work/session}
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
case "$MODE" in
  start)
    if [ -f "$S/started" ]; then echo "a session is already under way in $S" >&2; exit 2; fi
    rm -rf "$S" && mkdir -p "$S"
    # its own copy: a later call replaces this checkout while the pipeline still runs
    cp -r "$PWD" "$S/code"
    nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | tee "$S/gpu.txt"
    date +%s > "$S/started"
    (cd "$S/code" && PYTHONPATH="${PYTHONPATH:+$PYTHONPATH:}$S/code" \
      setsid nohup bash scripts/gpu_session_pipeline.sh "$S" > "$S/pipeline.log" 2>&1 < /dev/null &)
    ;;
  wait)
    if [ ! -f "$S/started" ]; then
      echo "no session under way in $S: the machine was replaced; resume from the last session.tgz" >&2
      exit 3
    fi ;;
  *) echo "mode must be start or wait, not '$MODE'" >&2; exit 2 ;;
esac
T0=$(date +%s)
while [ ! -f "$S/done" ] && [ $(( $(date +%s) - T0 )) -lt "$CALL_S" ]; do sleep 5; done
echo "session at $(( $(date +%s) - $(cat "$S/started") )) s; stages:"; cat "$S/stages"
# the pipeline may be writing: pack what can be read
tar -czf "$OUT/session.tgz" --ignore-failed-read --warning=no-file-changed \
  --exclude=code --exclude=chain_out -C "$(dirname "$S")" "$(basename "$S")" || true
for f in "$S"/*.log "$S"/chain/logs/*.log; do [ -f "$f" ] && { echo "== $f"; tail -c 800 "$f"; }; done
ls -la "$OUT"
