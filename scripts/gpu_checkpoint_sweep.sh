#!/usr/bin/env bash
# The push polygon of many checkpoints of one or more runs, side by side on one card: which
# checkpoint of a run to ship. A run's newest checkpoint is not its best on the polygon
# (training metrics plateau while the polygon moves), so each listed checkpoint gets its own
# sweep-push process (`--checkpoint RUN/checkpoints/<step>`; compiles are CPU-bound: JOBS
# processes compile side by side). The nominal controller is
# swept first on the same card, so the comparison does not mix devices. Every process is
# cut by DEADLINE_S, and results are packed however many finished: $OUT/sweeps.tgz
# (sweeps/<name>/sweep_push.json) and $OUT/logs.tgz.
# Usage: scripts/gpu_checkpoint_sweep.sh DEADLINE_S RUN_DIR:STEP... (in priority order;
#   STEP as in the checkpoints/ folder's names; nominal is always first)
# Env: FORCES (sweep-push --forces, default 200:600:100), EPISODES (5), PHASES (5),
#   JOBS (8), OUT.
set -u
DEADLINE=${1:?usage: gpu_checkpoint_sweep.sh DEADLINE_S RUN_DIR:STEP...}
shift
FORCES=${FORCES:-200:600:100}
EPISODES=${EPISODES:-5}
PHASES=${PHASES:-5}
JOBS=${JOBS:-8}
OUT=${OUT:-/tmp/out}
T0=$(date +%s)
. "$(dirname "$0")/gpu_jobs.sh"
gpu_jobs_setup "${WORK:-/tmp/work}/ckpt_sweep"
mkdir -p "$W/sweeps"
ENTRIES=(nominal=)
for item in "$@"; do
  run=${item%%:*}; step=${item#*:}
  ckpt="$run/checkpoints/$step"
  if [ ! -d "$ckpt" ] || [ ! -f "$run/config.json" ]; then
    echo "no checkpoint $ckpt (or no $run/config.json)" >&2; exit 2
  fi
  ENTRIES+=("$(basename "$run")_$step=$ckpt")
done
# every process ends 20 s before the deadline, leaving time to pack what finished; one
# that would start with less than 30 s left is not started
END=$((T0 + DEADLINE - 20))
sweep_one() {  # name=checkpoint_dir ("" = the nominal controller)
  local name=${1%%=*} run=${1#*=} ck=() left=$((END - $(date +%s)))
  [ -n "$run" ] && ck=(--checkpoint "$run")
  if [ "$left" -lt 30 ]; then echo "$name: not started, ${left} s left"; return; fi
  timeout "$left" python3 -m eval sweep-push ${ck[@]+"${ck[@]}"} --forces "$FORCES" \
    --episodes "$EPISODES" --phases "$PHASES" --out "$W/sweeps/$name" > "$W/logs/$name.log" 2>&1
  echo "$name rc=$? at $(( $(date +%s) - T0 )) s"
}
export -f sweep_one
export END FORCES EPISODES PHASES W T0
printf '%s\n' "${ENTRIES[@]}" | xargs -P "$JOBS" -I{} bash -c 'sweep_one "$1"' _ {}
tar -czf "$OUT/sweeps.tgz" -C "$W" sweeps
tar -czf "$OUT/logs.tgz" -C "$W" logs
echo "done after $(( $(date +%s) - T0 )) s"
