# Shared by the one-call GPU scripts (source it): a fresh work folder and the environment
# for processes side by side on one card, and `launch LOG CMD...` to start one of them in
# the background, cut at $LIMIT s, its output in $W/logs/LOG.log (pids in $PIDS).
gpu_jobs_setup() {  # work_dir
  W=$1
  rm -rf "$W"  # a warm machine keeps /tmp: never pack an earlier call's results
  mkdir -p "$OUT" "$W/logs"
  export XLA_PYTHON_CLIENT_PREALLOCATE=false JAX_COMPILATION_CACHE_DIR=/tmp/jax_cache PYTHONUNBUFFERED=1
  nvidia-smi --query-gpu=name --format=csv,noheader 2>/dev/null | tee "$W/gpu.txt"
  PIDS=()
}
launch() {  # log_name command...
  local log=$1; shift
  timeout "$LIMIT" "$@" > "$W/logs/$log.log" 2>&1 &
  PIDS+=($!)
}
