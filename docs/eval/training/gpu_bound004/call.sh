#!/usr/bin/env bash
# approach3_timing trained at action_bound 0.04 from approach3_timing_push, on the targeted
# push profile, alone on the card; the final checkpoint's 5-phase polygon after it.
set -u
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name --format=csv,noheader | tee $OUT/gpu.txt
B="mirror_symmetric=True floor_tilt_obs=True slope_box_mirrored=True timing_change_cost=1.0 exploration_std_scale=0.5"
PRESETS="a3tb=approach3_timing" NUM_ENVS=2048 PROFILE=scripts/train_profile_push_targeted.txt \
  RUN_SETS_a3tb="$B action_bound=0.04" \
  INIT_FROM_a3tb=agents/approach3_timing_push EVAL_PUSH_FORCES=200:600:100 \
  bash scripts/gpu_train_chain.sh ${BUDGET:-420} ${DEADLINE:-555}
