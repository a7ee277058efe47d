"""Success per curriculum level, nominal IS-MPC or a trained agent (CPU, minutes): which
level a training should start from so that episodes outlive the first second and the agent
gets a signal, and whether a trained agent completes more plans than the nominal
controller at the levels it trained on.

Each level runs the straight plan with that level's sampled disturbances (slope range
[0.06, 0.12] rad x level / 100 on both axes, push range scaled by level / 30, pushes with
3% probability per agent step), the curriculum held at that level. The same seed gives
the nominal controller and every agent the same slopes and pushes.

Usage: python scripts/success_by_level.py [episodes] [levels, e.g. 0,5,10] [out.json] [run folder]
           [deterministic|sampled]
(no run folder = the nominal IS-MPC). `sampled` draws the agent's actions from its policy
distribution, as in training (the hybrid's gate then opens with probability p(act)),
instead of the deterministic mode; the draws follow the seed, so a re-run repeats them.
"""

from __future__ import annotations

import json
import sys

from hrp4_mjx.harness import evaluate


def main(episodes: int = 32, levels: str = "0,5,10,15,20",
         out: str = "docs/eval/nominal_by_level.json", run: str | None = None,
         actions: str = "deterministic") -> None:
    if actions not in ("deterministic", "sampled"):
        raise ValueError(f"actions = {actions!r}: choose 'deterministic' or 'sampled'")
    if actions == "sampled" and not run:
        raise ValueError("actions = 'sampled' needs a run folder (the nominal controller does not act)")
    agent = (evaluate.load_agent(run, deterministic=actions == "deterministic") if run
             else evaluate.nominal_agent("approach3"))
    rows = []
    for level in (int(v) for v in levels.split(",")):
        # sim1's plan and pushes, the curriculum's sampled slope at this level
        metrics, res = evaluate.run_scenario(agent, "sim1", episodes, seed=0, record=0, start_level=level,
                                             fixed_slope_x=None, fixed_slope_y=None)
        row = {"level": level, "episodes": episodes, "success_rate": metrics["success_rate"],
               "success_rate_ci95": metrics["success_rate_ci95"],
               "falls_by_reason": metrics["falls_by_reason"],
               "agent_steps_mean": float(res["steps"].mean()),
               # how much the agent moved the plan: tells a harmful policy from an idle one
               "footstep_deviation_m": metrics["footstep_deviation_m"],
               "interventions_per_episode": metrics["interventions_per_episode"]}
        rows.append(row)
        print(json.dumps(row), flush=True)
    with open(out, "w") as f:
        json.dump({"agent": agent.name, "plan": "straight", "actions": actions, "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main(*(int(sys.argv[1]),) if len(sys.argv) > 1 else (), *sys.argv[2:6])
