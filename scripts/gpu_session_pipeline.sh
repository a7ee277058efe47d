#!/usr/bin/env bash
# The stages of one GPU session, in order, started in the background by
# scripts/gpu_session.sh (read that first). Every stage is cut at its own limit, so the
# pipeline ends within about BENCH_S + CHAIN_S + BENCH_ENV_S seconds; `$S/stages` logs
# when each began, `$S/done` marks the end.
#   1. `eval bench` (the control tick vs batch size, raw mjx.step beside it) on the idle card;
#   2. scripts/gpu_train_chain.sh: the PRESETS trained side by side for TRAIN_S s (a run
#      folder under $IN is continued with --resume), then every agent and the nominal
#      controller evaluated on EVAL_SCENARIOS;
#   3. `eval bench-env` (RL environment agent steps/s).
# Usage: scripts/gpu_session_pipeline.sh SESSION_DIR   (env: see the defaults below)
set -u
S=$1
BENCH_S=${BENCH_S:-200}
BENCH_ENVS=${BENCH_ENVS:-4096,16384}
TRAIN_S=${TRAIN_S:-680}
CHAIN_S=${CHAIN_S:-1000}
BENCH_ENV_S=${BENCH_ENV_S:-120}
export XLA_PYTHON_CLIENT_PREALLOCATE=false JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache PYTHONUNBUFFERED=1
stage() { echo "$(date +%s) $*" | tee -a "$S/stages"; }
stage bench
timeout "$BENCH_S" python3 -m eval bench --num-envs "$BENCH_ENVS" --ticks 200 --out "$S/bench" \
  > "$S/bench.log" 2>&1
stage train
OUT="$S/chain_out" WORK="$S" EVAL_NOMINAL=1 timeout "$((CHAIN_S + 30))" \
  bash scripts/gpu_train_chain.sh "$TRAIN_S" "$CHAIN_S" > "$S/chain.log" 2>&1
stage bench-env
timeout "$BENCH_ENV_S" python3 -m eval bench-env --num-envs 4096 --agent-steps 50 --out "$S/bench_env" \
  > "$S/bench_env.log" 2>&1
stage done
touch "$S/done"
