#!/usr/bin/env bash
# Issue 5's GPU run: every scenario (nominal, approach3, hybrid; 256 episodes each), the
# residual-gated agents, and both sweeps, as parallel processes on one GPU (compiles are
# CPU-bound: one process per scenario compiles them side by side). Results are packed
# into $OUT/report.tgz (the device returns at most 8 files, 2 folders down); unpack it
# and run `python -m eval report --collect --out <report folder>` for the table and index.
# Usage: scripts/gpu_eval_all.sh [runs_dir or runs.tgz from gpu_train_eval.sh, carried]
#   [episodes] [sweep_episodes] [limit_s]
set -u
RUNS=${1:-/tmp/runs}
if [ -f "$RUNS" ]; then  # a runs.tgz (its top folder is runs/)
  rm -rf /tmp/runs_in && mkdir -p /tmp/runs_in && tar -xzf "$RUNS" -C /tmp/runs_in || exit 1
  RUNS=/tmp/runs_in/runs
fi
EPISODES=${2:-256}
SWEEP=${3:-16}
LIMIT=${4:-560}  # every process is cut here, so the call returns inside its limit
OUT=${OUT:-/tmp/out}
W=${WORK:-/tmp/work}
R="$W/report"
rm -rf "$R"  # a warm machine keeps /tmp: never pack an earlier call's report
mkdir -p "$OUT" "$R/logs"
export XLA_PYTHON_CLIENT_PREALLOCATE=false  # ~12 processes share the card
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache
A3=$RUNS/approach3
HY=$RUNS/hybrid
nvidia-smi --query-gpu=name --format=csv,noheader | tee "$R/gpu.txt" "$OUT/gpu.txt"
for s in sim1 sim2 sim3 sim4 sim5_pushes sim5_slope; do
  timeout -k 5 "$LIMIT" python3 -m eval report --runs "$A3" "$HY" --scenarios $s --episodes "$EPISODES" --sweep-episodes 0 \
    --out "$R/$s" > "$R/logs/$s.log" 2>&1 &
done
for s in sim1 sim3; do
  for run in approach3 hybrid; do
    timeout -k 5 "$LIMIT" python3 -m eval scenario --checkpoint "$RUNS/$run" --scenario $s --episodes "$EPISODES" --residual-gate \
      --out "$R/gated/${s}_$run" > "$R/logs/gated_${s}_$run.log" 2>&1 &
  done
done
timeout -k 5 "$LIMIT" python3 -m eval sweep-slope --nominal --checkpoint "$A3" --checkpoint "$HY" --episodes "$SWEEP" \
  --angles 0:8:1 --out "$R/sweep_slope" > "$R/logs/sweep_slope.log" 2>&1 &
timeout -k 5 "$LIMIT" python3 -m eval sweep-push --nominal --checkpoint "$A3" --checkpoint "$HY" --episodes "$SWEEP" \
  --forces 0:300:25 --out "$R/sweep_push" > "$R/logs/sweep_push.log" 2>&1 &
wait
tar -czf "$OUT/report.tgz" -C "$W" report
for f in "$R"/logs/*.log; do echo "== $f"; tail -n 3 "$f"; done
