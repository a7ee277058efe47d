#!/usr/bin/env bash
# The stages of one GPU session, in order, started in the background by
# scripts/gpu_session.sh (read that first). Every stage is cut at its own limit, so the
# pipeline ends within about BENCH_S + BENCH_BASE_S + CHAIN_S + BENCH_ENV_S seconds (0 skips a stage); `$S/stages` logs
# when each began, `$S/done` marks the end.
#   1. `eval bench` (the control tick vs batch size, raw mjx.step beside it) on the idle card,
#      then, for BENCH_BASE_S > 0 s, the same at BENCH_BASE_ENVS with BENCH_BASE_FLAGS (the
#      solver before a change, as the baseline on the same card);
#   2. `eval bench-env` (RL environment agent steps/s at BENCH_ENV_ENVS), so that every benchmark is done
#      before the long stage;
#   3. scripts/gpu_train_chain.sh: the PRESETS trained side by side for TRAIN_S s (a run
#      folder under $IN is continued with --resume), then every agent and the nominal
#      controller evaluated on EVAL_SCENARIOS (none: no evaluation); CHAIN_S=0 skips it.
# Usage: scripts/gpu_session_pipeline.sh SESSION_DIR   (env: see the defaults below)
set -u
S=$1
BENCH_S=${BENCH_S:-200}
BENCH_ENVS=${BENCH_ENVS:-4096,16384}
TRAIN_S=${TRAIN_S:-680}
CHAIN_S=${CHAIN_S:-1000}
BENCH_ENV_S=${BENCH_ENV_S:-120}
BENCH_ENV_ENVS=${BENCH_ENV_ENVS:-4096}
BENCH_BASE_S=${BENCH_BASE_S:-0}
BENCH_BASE_ENVS=${BENCH_BASE_ENVS:-16384}
BENCH_BASE_FLAGS=${BENCH_BASE_FLAGS:---mpc-admm-coords input}
export XLA_PYTHON_CLIENT_PREALLOCATE=false JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache PYTHONUNBUFFERED=1
stage() { echo "$(date +%s) $*" | tee -a "$S/stages"; }
# BENCH_S=0 / BENCH_ENV_S=0 skip a benchmark (`timeout 0` would run it without a limit)
if [ "$BENCH_S" -gt 0 ]; then
  stage bench
  timeout "$BENCH_S" python3 -m eval bench --num-envs "$BENCH_ENVS" --ticks 200 --out "$S/bench" \
    > "$S/bench.log" 2>&1
fi
if [ "$BENCH_BASE_S" -gt 0 ]; then
  stage bench-baseline
  # shellcheck disable=SC2086  # the flags are words
  timeout "$BENCH_BASE_S" python3 -m eval bench --num-envs "$BENCH_BASE_ENVS" --ticks 200 $BENCH_BASE_FLAGS \
    --out "$S/bench_baseline" > "$S/bench_baseline.log" 2>&1
fi
if [ "$BENCH_ENV_S" -gt 0 ]; then
  stage bench-env
  timeout "$BENCH_ENV_S" python3 -m eval bench-env --num-envs "$BENCH_ENV_ENVS" --agent-steps 50 --out "$S/bench_env" \
    > "$S/bench_env.log" 2>&1
fi
if [ "$CHAIN_S" -gt 0 ]; then  # CHAIN_S=0: the benchmarks only
  stage train
  OUT="$S/chain_out" WORK="$S" EVAL_NOMINAL=${EVAL_NOMINAL:-1} timeout "$((CHAIN_S + 30))" \
    bash scripts/gpu_train_chain.sh "$TRAIN_S" "$CHAIN_S" > "$S/chain.log" 2>&1
fi
stage done
touch "$S/done"
