"""The gait an agent walks where nothing calls for moving the plan: one quiet straight walk
on a flat floor (`sim1_quiet` on the straight plan), and per footstep of the executed plan
its offset from the nominal footstep (forward and sideways, in the nominal footstep's
frame: +y is the robot's left) and the change of its step's single support from the
nominal length (ticks), averaged over the left and over the right footsteps. The nominal
controller gives zeros; a policy that carries a fixed bias onto flat ground (e.g. from
training on one slope) shows it here, and a left-right asymmetry shows as different
left and right rows (CPU, about a minute per agent).

Usage: python scripts/gait_bias.py OUT.json CHECKPOINT [CHECKPOINT ...]   ("nominal" for
       the nominal controller)
"""

from __future__ import annotations

import json
import sys

import numpy as np


def gait_bias(plan_pose, nominal_pose, support_left, plan_ss, nominal_ss, num_steps) -> dict:
    """Mean offsets of one episode's executed footsteps from the nominal ones, by foot.

    plan_pose, nominal_pose: (S, 3) footstep [x, y, yaw] in the world; support_left: (S,)
    True where footstep j is the left foot's; plan_ss, nominal_ss: (S,) single-support
    ticks of step j (the other foot swings); num_steps: the plan's real steps. Footsteps 0
    and 1 (the initial stance) are left out of the offsets, steps 0 and n - 1 (no swing)
    out of the swing changes. Returns {"left"|"right": {"forward_cm", "lateral_cm",
    "footsteps", "swing_change_ticks", "swings"}}, "left" meaning left-support steps."""
    n = int(num_steps)
    d = np.asarray(plan_pose)[2:n, :2] - np.asarray(nominal_pose)[2:n, :2]
    yaw = np.asarray(nominal_pose)[2:n, 2]
    forward = np.cos(yaw) * d[:, 0] + np.sin(yaw) * d[:, 1]
    lateral = -np.sin(yaw) * d[:, 0] + np.cos(yaw) * d[:, 1]
    swing = (np.asarray(plan_ss) - np.asarray(nominal_ss))[1:n - 1]
    support_left = np.asarray(support_left, bool)
    left, swing_left = support_left[2:n], support_left[1:n - 1]
    out = {}
    for side, mask, swing_mask in (("left", left, swing_left), ("right", ~left, ~swing_left)):
        out[side] = {"forward_cm": round(100 * float(forward[mask].mean()), 2),
                     "lateral_cm": round(100 * float(lateral[mask].mean()), 2),
                     "footsteps": int(mask.sum()),
                     "swing_change_ticks": round(float(swing[swing_mask].mean()), 2),
                     "swings": int(swing_mask.sum())}
    return out


def main(out_path: str, checkpoints: list[str]) -> None:
    from hrp4_mjx.harness import evaluate

    rows = []
    for ck in checkpoints:
        if ck == "nominal":
            agent = evaluate.nominal_agent("approach3_timing")
        else:
            agent = evaluate.load_agent(ck)
        m, res = evaluate.run_scenario(agent, "sim1_quiet", 1, seed=0, record=1)  # the straight plan
        bias = gait_bias(res["plan_pose"][0], res["nominal_pose"][0], res["plan_support_left"][0],
                         res["plan_ss_ticks"][0], res["nominal_ss_ticks"][0], res["num_steps"][0])
        rows.append({"agent": agent.name, "checkpoint": ck, "success": bool(m["successes"]), **bias})
        print(json.dumps(rows[-1]), flush=True)
    with open(out_path, "w") as f:
        json.dump(rows, f, indent=1)


if __name__ == "__main__":
    if len(sys.argv) < 3:
        sys.exit(__doc__)
    main(sys.argv[1], sys.argv[2:])
