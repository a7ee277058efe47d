"""One push of the push polygon, traced agent step by agent step: the IS-MPC's convergence
and ADMM primal residual, the CoM, and whether the physics state is finite. It shows how
a push that fails ends (CPU, a minute).

The polygon's episode e of a direction is pushed at agent step 40 + e % 5 (see
`evaluate.push_sweep_grid`), so `--push-step` 40-44 picks one of its five cases.

With `--lp` it also says, at the first tick of each agent step, whether the IS-MPC's QP
has a solution at all (the least ZMP-box violation any plan can reach, an exact float64
LP: `hrp4_mjx.control.feasibility`) and where the agent has put the next footstep
relative to the nominal plan (a slower Python loop over the same env steps).

Usage: python scripts/trace_push.py --checkpoint agents/approach3 --force 300 \
           --direction 270 --push-step 44 [--from-step 40] [--lp]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from hrp4_mjx.harness import evaluate
from hrp4_mjx.harness.evaluate import PUSH_BODIES, ForcedPush


def feasibility_trace(cfg, agent, push: ForcedPush, steps: int) -> list[dict]:
    """Per agent step 0..steps-1 of the episode (until it ends): the least box violation
    (x, y; m) of the IS-MPC QP at its first tick, and the next footstep's offset from the
    nominal plan (x, y; m). The same env steps as run_episodes (one episode, seed 0)."""
    import jax
    import jax.numpy as jnp

    from hrp4_mjx.control import controller as ctl
    from hrp4_mjx.control import plan as plan_lib
    from hrp4_mjx.control.feasibility import least_box_violation
    from hrp4_mjx.rl.env import FootstepEnv
    from hrp4_mjx.rl.env_state import ForcedDisturbance

    env = FootstepEnv(cfg)
    ctrl = env.spec.ctrl
    state = jax.jit(jax.vmap(env.reset))(evaluate.episode_keys(0, 1), None)
    advance = jax.jit(jax.vmap(env.advance))
    act = jax.jit(agent.act)
    mpc_input = jax.jit(lambda w: ctl.control_tick_traced(ctrl, w)[2])
    body = jnp.asarray(env.push_bodies)[push.body][None]
    force = jnp.asarray(push.force, jnp.float32)
    rows = []
    for i in range(steps):
        es = jax.tree_util.tree_map(lambda a: a[0], state.pipeline_state)
        pre = mpc_input(es.walker)
        d = least_box_violation(ctrl.cfg, ctrl.mpc, np.asarray(pre.mpc_x0), np.asarray(pre.mpc_centres))
        cs = es.walker.controller
        nxt = int(plan_lib.step_timing(cs.plan, cs.tick).index) + 1
        offset = np.asarray(cs.plan.pose[nxt, :2] - es.nominal_plan.pose[nxt, :2])
        rows.append({"step": i, "violation": d, "next_offset": offset})
        forced = ForcedDisturbance(push=jnp.asarray([push.step[0] == i]), push_body=body,
                                   push_force=force, push_offset=jnp.zeros_like(force))
        state, _ = advance(state, act(state.obs, jax.random.PRNGKey(i)), forced)
        if float(state.done[0]) > 0:
            break
    return rows


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", default=None, help="agent folder (default: the nominal IS-MPC)")
    ap.add_argument("--force", type=float, required=True, help="N, > 0")
    ap.add_argument("--direction", type=float, required=True, help="deg, 0 = +X, 90 = +Y")
    ap.add_argument("--push-step", type=int, default=44, help="agent step of the push (default: 44)")
    ap.add_argument("--from-step", type=int, default=None,
                    help="first agent step printed (default: the push's)")
    ap.add_argument("--lp", action="store_true",
                    help="add the IS-MPC QP's least box violation (exact LP) and the next footstep's "
                         "offset from the nominal plan, per agent step")
    args = ap.parse_args(argv)
    if args.force <= 0:
        ap.error(f"--force must be > 0 N, got {args.force}")
    if args.push_step < 0:
        ap.error(f"--push-step must be >= 0, got {args.push_step}")
    agent = evaluate.load_agent(args.checkpoint) if args.checkpoint else evaluate.nominal_agent()
    a = math.radians(args.direction)
    push = ForcedPush(step=np.array([args.push_step], np.int32),
                      force=np.array([[args.force * math.cos(a), args.force * math.sin(a), 0.0]], np.float32),
                      body=PUSH_BODIES["torso"])
    cfg = evaluate.sweep_env_config(agent, "straight")  # the polygon's episodes
    res = evaluate.run_episodes(cfg, agent, 1, seed=0, record=1, forced_push=push)
    reasons = [r for r in evaluate.REASONS if res[f"reason/{r}"][0] > 0]
    print(f"{agent.name}: {args.force:g} N toward {args.direction:g} deg at agent step {args.push_step}: "
          f"{'completed' if res['success'][0] else 'ended by ' + ', '.join(reasons)} "
          f"after {int(res['steps'][0])} agent steps")
    tr = res["trace"]
    live, conv, resid = tr["live"][0], tr["mpc_converged"][0], tr["mpc_primal_residual"][0]
    com, qpos = tr["com_pos"][0], tr["qpos"][0]
    first = args.push_step if args.from_step is None else args.from_step
    lp = feasibility_trace(cfg, agent, push, len(live)) if args.lp else None
    print("agent step | IS-MPC ticks converged | max primal residual | CoM x, y, z (m) | finite"
          + (" | least box violation x, y (m) | next footstep - nominal x, y (cm)" if lp else ""))
    for s in range(max(0, first), len(live)):
        if not live[s]:
            break
        c = com[s, -1]
        line = (f"{s:10d} | {int(conv[s].sum()):2d}/{conv.shape[1]} | {np.max(resid[s]):.3g} | "
                f"{c[0]:.3f}, {c[1]:.3f}, {c[2]:.3f} | {bool(np.isfinite(qpos[s]).all())}")
        if lp and s < len(lp):
            v, o = lp[s]["violation"], 100 * lp[s]["next_offset"]
            line += f" | {v[0]:.3g}, {v[1]:.3g} | {o[0]:+.1f}, {o[1]:+.1f}"
        print(line)


if __name__ == "__main__":
    main()
