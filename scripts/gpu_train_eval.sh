#!/usr/bin/env bash
# Issues 4 + 5 in ONE GPU call (the device is scarce): approach3 and hybrid trained at the
# same time on one card, each stopped by its wall-clock budget; then the two agents'
# evaluations through scripts/gpu_eval_all.sh (parallel processes), all cut at a global
# deadline so the call returns within its limit. The device returns at most 8 files, at most 2 folders down, so
# everything is written under $WORK and packed at the end: $OUT/runs.tgz (run folders:
# config, checkpoints, metrics, tb), $OUT/report.tgz (evaluations), $OUT/logs.tgz, and
# $OUT/gpu.txt. Unpack here with `tar -xzf runs.tgz -C DIR` (the nominal controller's
# tables come from the CPU; `python -m eval report --collect` merges).
# Usage: scripts/gpu_train_eval.sh [train_budget_s] [start_level] [deadline_s] [episodes]
# Env: SCENARIOS (default "sim3 sim1"), GATED (residual-gated, default "sim3 sim1"), SWEEPS (default 0; 1 runs both sweeps),
#   EXP_FAILED (curriculum experience per failed episode; default: the config's -1, so the
#   level falls to where the agent completes plans; 0 keeps it at start_level or above),
#   TRAIN_SET (space-separated key=value pairs passed to both trainings as --set),
#   RUN_EVALS (brax's own evaluation at step 0 and every interval; default 0: skipped with
#   its compile, since the agents are judged by `eval scenario` here and the curriculum
#   level comes from the training envs' rows in train_metrics.csv).
# Training only: SCENARIOS= GATED= scripts/gpu_train_eval.sh ...
set -u
SCENARIOS=${SCENARIOS-sim3 sim1}
GATED=${GATED-sim3 sim1}
SWEEPS=${SWEEPS:-0}
NUM_ENVS=${NUM_ENVS:-4096}
# measured on an H100 (2026-12-15), two 4096-env runs sharing the card: 128 s of compile
# and brax's step-0 evaluation, then the first PPO step (655,360 agent steps: batch 1024 x
# unroll 20 x 32 minibatches, the GPU defaults, the smallest unit brax trains in) by 243 s,
# the training step's compile included. brax rounds every interval (= checkpoint
# interval) up to whole PPO steps (TIMESTEPS / (NUM_EVALS - 1) = 3M / 5 = 600k became 655,360
# steps per interval); with 10M / 10 the first checkpoint came after the 290 s cap.
# The defaults: 10 intervals of one PPO step each (a checkpoint per PPO step), more than a
# 10-minute call trains, so the budget, not the step count, ends the run.
TIMESTEPS=${TIMESTEPS:-6553600}
NUM_EVALS=${NUM_EVALS:-11}
EVAL_ENVS=${EVAL_ENVS:-256}
SWEEP_EPISODES=${SWEEP_EPISODES:-16}
EXTRA=()
[ "${RUN_EVALS:-0}" = 1 ] || EXTRA=(--set run_evals=False)
[ -n "${EXP_FAILED:-}" ] && EXTRA+=(--set "experience_failed=$EXP_FAILED")
set -f  # no globbing of the pairs
for kv in ${TRAIN_SET:-}; do EXTRA+=(--set "$kv"); done  # e.g. TRAIN_SET="zero_action_layer=True"
set +f
BUDGET=${1:-400}
LEVEL=${2:-10}
DEADLINE=${3:-570}
EPISODES=${4:-256}
OUT=${OUT:-/tmp/out}
W=${WORK:-/tmp/work}
T0=$(date +%s)
left() { echo $((DEADLINE - ($(date +%s) - T0))); }
rm -rf "$W"  # a warm machine keeps /tmp: never mix in an earlier call's runs
mkdir -p "$OUT" "$W/runs" "$W/logs"
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader 2>/dev/null | tee "$OUT/gpu.txt"
# the budget is checked at interval ends (TIMESTEPS / (NUM_EVALS - 1) steps, rounded up to
# PPO steps): a run stops at the last one before it, unless an interval runs longer than the
# one before; the hard cap leaves the evaluations at least 120 s of the deadline
CAP=$((BUDGET + 90))
[ $CAP -gt $((DEADLINE - 120)) ] && CAP=$((DEADLINE - 120))
for name in approach3 hybrid; do
  XLA_PYTHON_CLIENT_MEM_FRACTION=0.45 timeout -k 10 $CAP python3 -m train --preset $name \
    --out "$W/runs/$name" --num-envs "$NUM_ENVS" --timesteps "$TIMESTEPS" \
    --set "max_train_s=$BUDGET" --set "num_evals=$NUM_EVALS" --set "num_eval_envs=$EVAL_ENVS" --set max_agent_steps=320 \
    --set "start_level=$LEVEL" --set training_metrics_steps=500000 ${EXTRA[@]+"${EXTRA[@]}"} \
    > "$W/logs/train_$name.log" 2>&1 &
done
wait
echo "training done after $(( $(date +%s) - T0 )) s"
[ "$W/runs" != /tmp/runs ] && rm -rf /tmp/runs && cp -r "$W/runs" /tmp/runs  # for gpu_eval_all.sh
# pack the runs now, so they come back even if an evaluation overruns the call's limit
tar -czf "$OUT/runs.tgz" -C "$W" runs
tar -czf "$OUT/logs.tgz" -C "$W" logs
T=$(left)
if [ "$T" -le 30 ]; then  # timeout 0 would mean no limit at all
  echo "no time left for the evaluations ($T s)"; SCENARIOS=""; GATED=""; SWEEPS=0; T=1
fi
# the evaluations of both agents, each process cut at what is left of the deadline; they
# pack $OUT/report.tgz from $W/report
SCENARIOS="$SCENARIOS" GATED="$GATED" SWEEPS="$SWEEPS" NOMINAL=0 WORK="$W" OUT="$OUT" \
  bash "$(dirname "$0")/gpu_eval_all.sh" "$W/runs" "$EPISODES" "$SWEEP_EPISODES" "$T"
echo "evaluation done after $(( $(date +%s) - T0 )) s"
tar -czf "$OUT/logs.tgz" -C "$W" logs
for name in approach3 hybrid; do echo "== train $name"; tail -c 1200 "$W/logs/train_$name.log"; done
