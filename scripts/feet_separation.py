"""How the feet come together before a feet collision: the lateral and forward distance
between the two soles (C MuJoCo's forward kinematics on the recorded qpos, the last tick of
every agent step), the soles' heights and the CoM's lateral position, over the last agent
steps of the first episodes of a scenario, nominal controller (CPU, a minute).

Usage: python scripts/feet_separation.py SCENARIO EPISODES LAST_STEPS OUT.json
  e.g. python scripts/feet_separation.py sim3_hard 6 12 out.json
"""

from __future__ import annotations

import json
import sys

import mujoco
import numpy as np

from hrp4_mjx.harness import evaluate


def main(scenario: str, episodes: str, last: str, out: str) -> None:
    episodes, last = int(episodes), int(last)
    _, res = evaluate.run_scenario(evaluate.nominal_agent(), scenario, episodes, seed=0, record=episodes)
    tr = res["trace"]
    robot = res["env"].ctrl.robot  # the model the episodes ran on
    model, data = robot.mj_model, mujoco.MjData(robot.mj_model)
    left, right = robot.left_sole_site, robot.right_sole_site
    rows = []
    for e in range(episodes):
        n = int(tr["live"][e].sum())
        soles = []
        for i in range(n):
            data.qpos[:] = tr["qpos"][e, i, -1]
            mujoco.mj_kinematics(model, data)
            soles.append(np.r_[data.site_xpos[left], data.site_xpos[right]])
        soles = np.array(soles)[-last:]
        pushed = np.flatnonzero(np.abs(tr["push_force"][e, :n]).sum(-1) > 0)
        rows.append({
            "episode": e, "agent_steps": n, "success": bool(res["success"][e] > 0),
            "ended_by": [r for r in evaluate.REASONS if res[f"reason/{r}"][e] > 0],
            "left_minus_right_y_m": np.round(soles[:, 1] - soles[:, 4], 4).tolist(),
            "left_minus_right_x_m": np.round(soles[:, 0] - soles[:, 3], 4).tolist(),
            "left_z_m": np.round(soles[:, 2], 4).tolist(), "right_z_m": np.round(soles[:, 5], 4).tolist(),
            "com_y_m": np.round(tr["com_pos"][e, max(0, n - last):n, -1, 1], 4).tolist(),
            "pushes_at_agent_step": pushed.tolist(),
        })
        print(json.dumps(rows[-1]), flush=True)
    with open(out, "w") as f:
        json.dump({"scenario": scenario, "seed": 0, "last_agent_steps": last, "episodes": rows}, f, indent=1)


if __name__ == "__main__":
    if len(sys.argv) != 5:
        sys.exit(__doc__)
    main(*sys.argv[1:])
