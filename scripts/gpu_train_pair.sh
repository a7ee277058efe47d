#!/usr/bin/env bash
# Issue 4's GPU run: approach3 and hybrid trained AT THE SAME TIME on one GPU (two
# processes, each with its own share of GPU memory), each stopped by its wall-clock budget
# at the first evaluation past it. Run folders go to $OUT/runs/<name> and are copied to
# /tmp/runs for a follow-up evaluation call on the same (warm) machine.
# Usage: scripts/gpu_train_pair.sh [budget_s] [start_level]
set -u
BUDGET=${1:-450}
LEVEL=${2:-50}
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT/runs"
export XLA_PYTHON_CLIENT_MEM_FRACTION=0.45  # two processes on one card
export JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
common=(--num-envs 4096 --timesteps 10000000
        --set "max_train_s=$BUDGET" --set num_evals=10 --set num_eval_envs=256
        --set max_agent_steps=320 --set "start_level=$LEVEL" --set experience_failed=0
        --set training_metrics_steps=500000)
for name in approach3 hybrid; do
  timeout -k 10 $((BUDGET + 100)) python3 -m train --preset $name --out "$OUT/runs/$name" "${common[@]}" \
    > "$OUT/train_$name.log" 2>&1 &
done
wait
[ "$OUT/runs" != /tmp/runs ] && rm -rf /tmp/runs && cp -r "$OUT/runs" /tmp/runs
for name in approach3 hybrid; do
  echo "== $name"; tail -c 1500 "$OUT/train_$name.log"
done
