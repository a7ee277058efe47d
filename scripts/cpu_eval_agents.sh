#!/usr/bin/env bash
# The agents' evaluations on the CPU (when the GPU call could only train): scenarios in
# order of importance, then the residual-gated runs, then the sweeps, one at a time.
# Usage (venv active): scripts/cpu_eval_agents.sh RUNS_DIR OUT_DIR [episodes]
set -u
RUN_NAMES=${RUN_NAMES:-approach3 hybrid}
RUNS=$1
R=$2
EPISODES=${3:-256}
mkdir -p "$R/logs"
# a training killed before its first checkpoint leaves an empty checkpoints/ folder
has_checkpoint() { [ -n "$(ls -A "$RUNS/$1/checkpoints" 2>/dev/null)" ]; }
for s in sim3 sim1 sim2 sim4 sim5_pushes sim5_slope; do
  for run in $RUN_NAMES; do
    has_checkpoint "$run" || continue
    python -m eval scenario --checkpoint "$RUNS/$run" --scenario $s --episodes "$EPISODES" \
      --out "$R/$s/${s}_$run" > "$R/logs/${s}_$run.log" 2>&1
  done
  if [ $s = sim1 ]; then
    for run in $RUN_NAMES; do
      has_checkpoint "$run" || continue
      python -m eval scenario --checkpoint "$RUNS/$run" --scenario sim1 --episodes "$EPISODES" \
        --residual-gate --out "$R/gated/sim1_$run" > "$R/logs/gated_sim1_$run.log" 2>&1
    done
  fi
done
for run in $RUN_NAMES; do
  has_checkpoint "$run" || continue
  python -m eval sweep-slope --checkpoint "$RUNS/$run" --episodes 4 --angles 0,0.5,1,1.5,2,3,4 \
    --out "$R/sweep_slope_$run" > "$R/logs/sweep_slope_$run.log" 2>&1
done
for run in $RUN_NAMES; do
  has_checkpoint "$run" || continue
  python -m eval sweep-push --checkpoint "$RUNS/$run" --episodes 4 --forces 0:150:25 \
    --out "$R/sweep_push_$run" > "$R/logs/sweep_push_$run.log" 2>&1
done
