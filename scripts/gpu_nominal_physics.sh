#!/usr/bin/env bash
# The nominal controller on the report's physics, every measurement in ONE GPU call: the
# scenario tables (256 episodes), the slope polygon with the gravity-aware and the blind
# ID, the 1-tick push polygon, and Sim 3 with its slope scaled (the search for sim3_hard).
# One process per job (scripts/nominal_physics.py), side by side on one card, each cut at
# LIMIT s; results packed into $OUT/nominal.tgz (unpack with tar -xzf).
# Usage: scripts/gpu_nominal_physics.sh [limit_s] [episodes]   Env: SCALES, JOBS (subset)
set -u
LIMIT=${1:-540}
EPISODES=${2:-256}
SCALES=${SCALES-1.25 1.5 1.75 2 2.5 3}
OUT=${OUT:-/tmp/out}
. "$(dirname "$0")/gpu_jobs.sh"
gpu_jobs_setup "${WORK:-/tmp/work}/nominal"
job() {  # log_name args...
  local log=$1; shift
  launch "$log" python scripts/nominal_physics.py "$@" --out "$W"
}
for s in sim1 sim2 sim3 sim4 sim5_pushes sim5_slope; do job "$s" scenario --scenario "$s" --episodes "$EPISODES"; done
job slope slope
job slope_blind slope --set id_knows_slope=False
job push push
for k in $SCALES; do job "scale$k" sim3-scale --scale "$k" --episodes "$EPISODES"; done
wait "${PIDS[@]}"
grep -h '^{' "$W"/logs/*.log
tar -czf "$OUT/nominal.tgz" -C "$(dirname "$W")" nominal
