#!/usr/bin/env bash
# One link of a chain of GPU trainings: each preset in $PRESETS trains side by side on one
# card for BUDGET s; a run folder found under $IN (carried from the previous link, e.g.
# .gpu_in/runs) is continued with --resume, with the same settings. Optionally, the
# agents' checkpoints are then evaluated on $EVAL_SCENARIOS (EVAL_EPISODES each) in what is
# left of the DEADLINE. Results: $OUT/runs.tgz (run folders: config, checkpoints,
# metrics), $OUT/evals.tgz, $OUT/logs.tgz. Unpack with `tar -xzf runs.tgz -C .gpu_in`.
# Usage: scripts/gpu_train_chain.sh [budget_s] [deadline_s]
# Env: PRESETS (default "approach3 hybrid"; an entry "label=preset" names its run folder
#   label, so one preset can train twice), RUN_SETS_<label> ("key=value ..." passed to that
#   run only, after the profile's), INIT_FROM_<label> (a run or agent folder a fresh run of
#   that label starts from, `--init-from`; ignored when the run is resumed), IN (default
#   .gpu_in/runs), NUM_ENVS (4096),
#   PROFILE (a file of key=value lines passed to every training as --set; default
#   scripts/train_profile_sim3_family.txt; PROFILE_<label> replaces it for that run),
#   EVAL_SCENARIOS (default none), EVAL_EPISODES (256),
#   EVAL_NOMINAL (1: the nominal controller is evaluated on the same scenarios beside the
#   agents, on the same card; default 0), EVAL_PUSH_FORCES (forces, as sweep-push's --forces:
#   every agent's push ring, EVAL_PUSH_EPISODES (5) episodes per direction and force, 8
#   directions; default none. Episode e is pushed at agent step 40 + e % EVAL_PUSH_PHASES
#   (5; 14 spans a gait cycle) and the walk is deterministic, so more episodes than
#   phases repeat the same cases).
set -u
BUDGET=${1:-450}
DEADLINE=${2:-560}
PRESETS=${PRESETS:-approach3 hybrid}
IN=${IN:-.gpu_in/runs}
NUM_ENVS=${NUM_ENVS:-4096}
PROFILE=${PROFILE:-scripts/train_profile_sim3_family.txt}
EVAL_SCENARIOS=${EVAL_SCENARIOS:-}
EVAL_EPISODES=${EVAL_EPISODES:-256}
EVAL_NOMINAL=${EVAL_NOMINAL:-0}
EVAL_PUSH_FORCES=${EVAL_PUSH_FORCES:-}
EVAL_PUSH_EPISODES=${EVAL_PUSH_EPISODES:-5}
EVAL_PUSH_PHASES=${EVAL_PUSH_PHASES:-5}
OUT=${OUT:-/tmp/out}
T0=$(date +%s)
left() { echo $((DEADLINE - ($(date +%s) - T0))); }
. "$(dirname "$0")/gpu_jobs.sh"
gpu_jobs_setup "${WORK:-/tmp/work}/chain"
mkdir -p "$W/runs" "$W/evals"
profile_sets() {  # file: its key=value lines as --set items, in SETS
  SETS=()
  while read -r kv; do
    case "$kv" in ''|'#'*) continue ;; esac
    SETS+=(--set "$kv")
  done < "$1"
}
# hard cap: a run stops at the last checkpoint before its budget (an interval longer than
# the one before it may still carry it past), so 60 s over it is a margin, not a stop
LIMIT=$((BUDGET + 60))
RUNS=()
for item in $PRESETS; do
  name=${item%%=*}; preset=${item#*=}  # "label=preset", or a preset that is its own label
  RUNS+=("$name")
  profile_var="PROFILE_$name"  # PROFILE_<label>: this run's own profile instead of $PROFILE
  profile_sets "${!profile_var:-$PROFILE}"
  EXTRA=()  # RUN_SETS_<label>: "key=value ..." for this run only, after the profile's
  extra_var="RUN_SETS_$name"
  for kv in ${!extra_var:-}; do EXTRA+=(--set "$kv"); done
  START=()
  init_var="INIT_FROM_$name"
  if [ -d "$IN/$name/checkpoints" ]; then
    cp -r "$IN/$name" "$W/runs/$name" && START=(--resume)
  elif [ -n "${!init_var:-}" ]; then
    START=(--init-from "${!init_var}")  # a fresh run: started from a trained agent
  fi
  launch "train_$name" python3 -m train --preset "$preset" \
    --out "$W/runs/$name" --num-envs "$NUM_ENVS" --timesteps 200000000 \
    --set "max_train_s=$BUDGET" "${SETS[@]}" ${EXTRA[@]+"${EXTRA[@]}"} ${START[@]+"${START[@]}"}
done
wait "${PIDS[@]}"
echo "training done after $(( $(date +%s) - T0 )) s"
# checkpoints are kept whole; brax's step-0 checkpoint of a fresh run is dropped later
tar -czf "$OUT/runs.tgz" -C "$W" runs
PIDS=()
T=$(left)
if { [ -n "$EVAL_SCENARIOS" ] || [ -n "$EVAL_PUSH_FORCES" ]; } && [ "$T" -gt 60 ]; then
  LIMIT=$T
  for name in "${RUNS[@]}"; do
    if [ -n "$EVAL_PUSH_FORCES" ]; then
      launch "eval_push_$name" python3 -m eval sweep-push --checkpoint "$W/runs/$name" \
        --forces "$EVAL_PUSH_FORCES" --episodes "$EVAL_PUSH_EPISODES" --phases "$EVAL_PUSH_PHASES" \
        --out "$W/evals/push_$name"
    fi
    for s in $EVAL_SCENARIOS; do
      launch "eval_${s}_$name" python3 -m eval scenario --checkpoint "$W/runs/$name" --scenario "$s" \
        --episodes "$EVAL_EPISODES" --out "$W/evals/${s}_$name"
    done
  done
  if [ "$EVAL_NOMINAL" = 1 ]; then
    for s in $EVAL_SCENARIOS; do
      launch "eval_${s}_nominal" python3 -m eval scenario --scenario "$s" \
        --episodes "$EVAL_EPISODES" --out "$W/evals/${s}_nominal"
    done
  fi
  wait "${PIDS[@]}"
  tar -czf "$OUT/evals.tgz" -C "$W" evals
fi
tar -czf "$OUT/logs.tgz" -C "$W" logs
for f in "$W"/logs/*.log; do echo "== $f"; tail -c 600 "$f"; done
echo "done after $(( $(date +%s) - T0 )) s"
