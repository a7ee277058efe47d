"""Records the IS-MPC's inputs on ticks where its QP is infeasible, from a real walk.

HRP-4 walks the straight plan with the report's timing; a one-tick push on the torso
makes the IS-MPC infeasible (no ZMP plan inside the boxes meets the stability
constraint) while the walk goes on, as it does in the environment. Every tick's MPC
input (the Kalman state x0 and the moving-constraint centres) and residuals are saved,
so tests/test_ismpc.py can replay the infeasible stretch through the solver with its own
warm start. Usage: python scripts/record_ismpc_infeasible.py [force_N] [out.npz]
"""

from __future__ import annotations

import os
import sys

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from hrp4_mjx.control import controller as ctl  # noqa: E402
from hrp4_mjx.control import disturbances  # noqa: E402
from hrp4_mjx.control.robot import load_robot  # noqa: E402

PUSH_TICK = 300  # in the first single support after the initial double support (140 ticks)
TICKS = 460
KEEP_FROM = 280


def main() -> int:
    force = float(sys.argv[1]) if len(sys.argv) > 1 else 700.0
    out = sys.argv[2] if len(sys.argv) > 2 else os.path.join(
        os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "tests", "data", "ismpc_infeasible.npz")
    robot = load_robot("hrp4")
    ctrl = ctl.make_controller(robot, ctl.default_controller_config(robot, timing="report"))
    state = ctl.init_walker(ctrl, ctl.build_plan(ctrl, "straight"))
    body = disturbances.body_id(robot, "torso")
    push = jnp.asarray([0.0, force, 0.0], jnp.float32)

    def tick(s, t):
        xfrc = disturbances.push_wrench(robot, body, push, t == PUSH_TICK)
        s = s.replace(data=s.data.replace(xfrc_applied=xfrc))
        s2, info, pre = ctl.control_tick_traced(ctrl, s)
        return s2, dict(x0=pre.mpc_x0, centres=pre.mpc_centres, primal=info.mpc_primal_residual,
                        dual=info.mpc_dual_residual, com=info.com_pos, finite=info.finite)

    _, rec = jax.jit(lambda s: jax.lax.scan(tick, s, jnp.arange(TICKS)))(state)
    rec = jax.tree_util.tree_map(np.asarray, rec)
    bad = np.nonzero(rec["primal"] > ctrl.cfg.mpc_primal_tol)[0]
    print(f"push {force} N at tick {PUSH_TICK}: {len(bad)} infeasible ticks "
          f"({bad[:1]}..{bad[-1:]}), max primal {rec['primal'].max():.3g} m, "
          f"CoM z at end {rec['com'][-1, 2]:.3f} m, finite {bool(rec['finite'].all())}")
    # keep the ticks from KEEP_FROM (feasible, before the push) until the CoM has dropped
    # (the robot is falling: its state is no longer a walking state)
    end = int(np.argmax(rec["com"][:, 2] < ctrl.cfg.h - 0.05)) or TICKS
    keep = slice(KEEP_FROM, end)
    np.savez_compressed(out, force=force, push_tick=PUSH_TICK, first_tick=KEEP_FROM,
                        **{k: rec[k][keep].astype(np.float32) for k in ("x0", "centres", "primal", "com")})
    print(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
