#!/usr/bin/env bash
# Issue 5's GPU run for trained agents: every scenario for approach3 and hybrid (256
# episodes each), the residual-gated agents on sim1 and sim3, and both sweeps, as parallel
# processes on one GPU (compiles are CPU-bound: one process per (scenario, agent) compiles
# them side by side, and one cut process loses only its own result). The nominal
# controller's 256-episode tables come from the CPU (docs/eval/nominal); NOMINAL=1 runs
# them here too. Results are packed into $OUT/report.tgz (the device returns at most 8
# files, 2 folders down); unpack it and run `python -m eval report --collect --out <folder>`.
# Usage: scripts/gpu_eval_all.sh [runs_dir or runs.tgz from gpu_train_eval.sh]
#   [episodes] [sweep_episodes] [limit_s]
# Env: SCENARIOS (default: all six), GATED (default "sim1 sim3"), SWEEPS=1, NOMINAL=0.
set -u
RUNS=${1:-/tmp/runs}
if [ -f "$RUNS" ]; then  # a runs.tgz (its top folder is runs/)
  rm -rf /tmp/runs_in && mkdir -p /tmp/runs_in && tar -xzf "$RUNS" -C /tmp/runs_in || exit 1
  RUNS=/tmp/runs_in/runs
fi
EPISODES=${2:-256}
SWEEP=${3:-16}
LIMIT=${4:-560}  # every process is cut here, so the call returns inside its limit
SCENARIOS=${SCENARIOS-sim1 sim2 sim3 sim4 sim5_pushes sim5_slope}
GATED=${GATED-sim1 sim3}
SWEEPS=${SWEEPS:-1}
NOMINAL=${NOMINAL:-0}
OUT=${OUT:-/tmp/out}
W=${WORK:-/tmp/work}
R="$W/report"
rm -rf "$R"  # a warm machine keeps /tmp: never pack an earlier call's report
mkdir -p "$OUT" "$R/logs"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # ~20 processes share the card
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache
nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | tee "$R/gpu.txt" "$OUT/gpu.txt"
AGENTS=()  # name=checkpoint ("" = the nominal controller)
[ "$NOMINAL" = 1 ] && AGENTS+=("nominal=")
for run in approach3 hybrid; do
  if [ -z "$(ls -A "$RUNS/$run/checkpoints" 2>/dev/null)" ]; then echo "no checkpoint in $RUNS/$run: skipped"; continue; fi
  AGENTS+=("$run=$RUNS/$run")
done
launch() {  # log_name command...: one evaluation process, cut at LIMIT
  local log=$1; shift
  timeout -k 5 "$LIMIT" python3 -m eval "$@" > "$R/logs/$log.log" 2>&1 &
}
for a in ${AGENTS[@]+"${AGENTS[@]}"}; do
  name=${a%%=*}; ck=${a#*=}
  CK=(); [ -n "$ck" ] && CK=(--checkpoint "$ck")
  for s in $SCENARIOS; do
    launch "${s}_$name" scenario ${CK[@]+"${CK[@]}"} --scenario $s --episodes "$EPISODES" --out "$R/$s/${s}_$name"
  done
  if [ -n "$ck" ]; then
    for s in $GATED; do
      launch "gated_${s}_$name" scenario "${CK[@]}" --scenario $s --episodes "$EPISODES" --residual-gate \
        --out "$R/gated/${s}_$name"
    done
  fi
  if [ "$SWEEPS" = 1 ]; then
    launch "sweep_slope_$name" sweep-slope ${CK[@]+"${CK[@]}"} --episodes "$SWEEP" --angles 0:8:1 \
      --out "$R/sweep_slope/$name"
    launch "sweep_push_$name" sweep-push ${CK[@]+"${CK[@]}"} --episodes "$SWEEP" --forces 0:300:25 \
      --out "$R/sweep_push/$name"
  fi
done
wait
tar -czf "$OUT/report.tgz" -C "$W" report
for f in "$R"/logs/*.log; do echo "== $f"; tail -n 2 "$f" | cut -c1-300; done
