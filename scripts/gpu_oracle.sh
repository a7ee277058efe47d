#!/usr/bin/env bash
# The footstep-search oracle beside the nominal controller, in ONE GPU call: sim3_hard,
# sim3, and the slope and push polygons, one `python -m eval oracle*` process each,
# side by side on one card. Each search stops starting rounds after MAX_S seconds
# (--max-s) and writes its results; the processes are cut at LIMIT. Results are packed
# into $OUT/oracle.tgz (unpack with tar -xzf).
# Usage: scripts/gpu_oracle.sh [max_s] [limit_s] [episodes]
# Env: JOBS, the searches to run (default "sim3_hard sim3 slope push").
set -u
MAX_S=${1:-300}
LIMIT=${2:-420}
EPISODES=${3:-64}
OUT=${OUT:-/tmp/out}
. "$(dirname "$0")/gpu_jobs.sh"
gpu_jobs_setup "${WORK:-/tmp/work}/oracle"
JOBS=${JOBS:-sim3_hard sim3 slope push}
job() {  # name args...
  local name=$1; shift
  case " $JOBS " in *" $name "*) ;; *) return ;; esac
  launch "$name" python -m eval "$@" --max-s "$MAX_S" --out "$W/$name"
}
job sim3_hard oracle --scenario sim3_hard --episodes "$EPISODES" --candidates 128 --rounds 6 --batch 8192
job sim3 oracle --scenario sim3 --episodes "$EPISODES" --candidates 64 --rounds 6 --batch 4096
job slope oracle-sweep-slope --angles 0:8:0.5 --episodes 1 --candidates 64 --rounds 6 --batch 4352
job push oracle-sweep-push --forces 300:1000:100 --episodes 4 --candidates 32 --rounds 6 --batch 8192
wait "${PIDS[@]}"
tail -n 3 "$W"/logs/*.log
tar -czf "$OUT/oracle.tgz" -C "$(dirname "$W")" oracle
