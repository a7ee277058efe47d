"""One push per phase of a gait cycle, and where in the gait each landed: episode e of the
straight walk on a flat floor is pushed once on the torso (one tick, FORCE N toward
DIRECTION deg) at agent step 40 + e, e = 0..13 (the gait-cycle push sweep's cases), and
for each the outcome, the footstep (plan step) the push landed in, that step's support
foot and how much the agent changed its single support from the nominal length (ticks).
It shows whether failures gather in one kind of step (CPU, about a minute per agent).

Usage: python scripts/push_phases.py FORCE DIRECTION CHECKPOINT [CHECKPOINT ...]
       ("nominal" for the nominal controller)
"""

from __future__ import annotations

import math
import sys

import numpy as np

PHASES = 14  # agent steps 40-53: one gait cycle (two steps of 40 + 30 ticks)


def footstep_at_push(step_index, push_step: int) -> int:
    """The plan step under way when a push loaded at agent step `push_step` acts: the push
    acts from that agent step's first tick, and an evaluation trace's step_index (one per
    agent step) is the step at the END of each agent step, so the one before it."""
    return int(np.ravel(step_index[push_step - 1])[0])


def main(force: float, direction: float, checkpoints: list[str]) -> None:
    from hrp4_mjx.harness import evaluate

    a = math.radians(direction)
    push = evaluate.ForcedPush(
        step=np.arange(40, 40 + PHASES),
        force=np.tile([force * math.cos(a), force * math.sin(a), 0.0], (PHASES, 1)).astype(np.float32),
        body=evaluate.PUSH_BODIES["torso"])
    for ck in checkpoints:
        agent = evaluate.nominal_agent("approach3_timing") if ck == "nominal" else evaluate.load_agent(ck)
        res = evaluate.run_episodes(evaluate.sweep_env_config(agent, "straight"), agent, PHASES, seed=0,
                                    record=PHASES, forced_push=push)
        index = res["trace"]["step_index"]  # (episodes, agent steps, ...): the plan step
        print(f"{ck} ({agent.name}): {force:g} N toward {direction:g} deg, "
              f"{int(res['success'].sum())} of {PHASES} phases completed")
        for e in range(PHASES):
            j = footstep_at_push(index[e], 40 + e)
            left = bool(res["plan_support_left"][e][j])
            change = int(res["plan_ss_ticks"][e][j] - res["nominal_ss_ticks"][e][j])
            print(f"  push at agent step {40 + e}: {'completed' if res['success'][e] else 'FAILED   '} "
                  f"footstep {j}, support {'left ' if left else 'right'}, its single support "
                  f"{change:+d} ticks; episode ended after {int(res['steps'][e])} agent steps")


if __name__ == "__main__":
    if len(sys.argv) < 4:
        sys.exit(__doc__)
    try:
        force, direction = float(sys.argv[1]), float(sys.argv[2])
    except ValueError:
        sys.exit(f"FORCE and DIRECTION must be numbers, got {sys.argv[1]!r} {sys.argv[2]!r}")
    if not force > 0:
        sys.exit(f"FORCE must be > 0 N, got {force}")
    main(force, direction, sys.argv[3:])
