#!/usr/bin/env bash
# Metrics of three fixed-seed runs, for showing that a refactor changes no behaviour:
# a walk (4 robots, straight plan, a 1-tick push), a sim1 scenario (8 episodes) and a
# tiny CPU training (approach3, 8 envs, 2 PPO steps). Run it on the code before and after,
# then `python scripts/compare_metrics.py BEFORE AFTER`.
# Usage: scripts/behaviour_snapshot.sh OUT_DIR   (run from the repository root, CPU)
set -eu
OUT=$1
mkdir -p "$OUT"
export JAX_PLATFORMS=cpu
python -m eval walk --plan straight --num-envs 4 --push-force 300,0,0 --push-tick 400 --push-ticks 1 \
  --timing report --out "$OUT/walk" > "$OUT/walk.log" 2>&1
python -m eval scenario --scenario sim1 --episodes 8 --seed 3 --out "$OUT/sim1" > "$OUT/sim1.log" 2>&1
python -m train --preset approach3 --out "$OUT/train" --num-envs 8 --timesteps 640 --seed 1 \
  --set batch_size=8 --set num_minibatches=2 --set unroll_length=10 --set num_evals=2 \
  --set run_evals=False --set max_agent_steps=40 > "$OUT/train.log" 2>&1
echo "snapshot in $OUT"
