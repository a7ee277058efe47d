"""Throughput of the batched controller on the current device.

Per batch size B: control ticks/s of the full loop (physics + estimator + IS-MPC + ID,
B robots walking the 'straight' plan from its start), raw `mjx.step` steps/s of the
same model at the same batch (zero torques), and the time of the IS-MPC and ID stages
alone on the same batch; 'rest' is the full tick minus physics, IS-MPC and ID
(kinematics, Jacobians, estimator, plan and swing, task assembly).

Every figure is a lax.scan of `ticks` iterations inside one jit call, timed after a
warm-up call (so compiles are excluded), on the device JAX picks.
"""

from __future__ import annotations

import os
import subprocess
import time

import jax
import jax.numpy as jnp
from mujoco import mjx

from hrp4_mjx.control import controller as ctl
from hrp4_mjx.control import ismpc, kinematics, wbc
from hrp4_mjx.control.robot import load_robot

REFERENCE_CPU_TICK_S = 2.5e-3  # reference controller, one CPU core (shared/reference/README)


def _time(fn, *args, repeats: int = 2) -> float:
    jax.block_until_ready(fn(*args))  # compile + warm-up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t0)
    return best


def _batched(tree, batch: int):
    return jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (batch,) + x.shape), tree)


def run_bench(batch_sizes, ticks: int, log=print, on_row=None, robot: str = "hrp4",
              timing: str = "report", mpc_vertical: str = "closed_form",
              mpc_admm_coords: str = "zmp") -> dict:
    """Control ticks/s vs batch, with the stage split and raw mjx.step at the same batch.
    timing: the step timing (config.STEP_TIMINGS); the default is the environment's, the
    report's 40 / 30 / 150, whose 150-tick preview sizes the IS-MPC's QP. mpc_vertical:
    ControllerConfig.mpc_vertical ("admm" times the solver before the closed form);
    mpc_admm_coords: ControllerConfig.mpc_admm_coords ("input" times the solver before the
    ZMP-coordinate iteration)."""
    robot = load_robot(robot)
    solver_choice = dict(mpc_vertical=mpc_vertical, mpc_admm_coords=mpc_admm_coords)
    ctrl = ctl.make_controller(robot, ctl.default_controller_config(robot, timing=timing, **solver_choice))
    plan = ctl.build_plan(ctrl, "straight")
    m = robot.mjx_model
    results = []
    for batch in batch_sizes:
        state = _batched(ctl.init_walker(ctrl, plan), batch)

        # warm the state up through the initial transient so every stage sees walking data
        full = jax.jit(jax.vmap(lambda s: ctl.rollout(ctrl, s, ticks)[0]))
        full_s = _time(full, state)

        data = state.data

        def physics(d):
            return jax.lax.scan(lambda d, _: (mjx.step(m, d), None), d, None, length=ticks)[0]
        physics_s = _time(jax.jit(jax.vmap(physics)), data)

        # IS-MPC alone: the solve of tick 0 of the plan, iterated with its own warm start
        x0 = state.controller.kalman.mean
        centres = jnp.zeros((batch, 3, ctrl.cfg.horizon)) + x0[:, :, :1] * jnp.array([1.0, 1.0, 0.0])[:, None]
        warm = state.controller.mpc_warm

        def mpc_loop(x0, c, w):
            def body(w, _):
                out, w = ismpc.solve_ismpc(ctrl.mpc, x0, c, w)
                return w, out.zmp_vel
            return jax.lax.scan(body, w, None, length=ticks)[1]
        mpc_s = _time(jax.jit(jax.vmap(mpc_loop)), x0, centres, warm)

        # ID alone: the problem of the first tick, its task targets perturbed per
        # iteration by the previous torques (so the loop is not hoisted)
        problem = _first_problem(ctrl, state)

        def id_loop(p):
            def body(acc, _):
                sol = wbc.solve_id(p.replace(task_acc=acc), ctrl.cfg)
                return p.task_acc + 1e-6 * jnp.tanh(sol.tau.sum()), sol.tau
            return jax.lax.scan(body, p.task_acc, None, length=ticks)[1]
        id_s = _time(jax.jit(jax.vmap(id_loop)), problem)

        # measurement alone: kinematics.measure (the Jacobians, their bias accelerations,
        # the mass matrix, the bias forces) on forwarded data; the fields its products read are
        # nudged by the previous iteration's output, so that the loop is not hoisted
        forwarded = jax.jit(jax.vmap(lambda d: mjx.fwd_velocity(m, mjx.fwd_position(m, d))))(data)

        def measure_loop(d):
            def body(c, _):
                nudged = d.replace(cvel=d.cvel + c, cdof=d.cdof + c, cdof_dot=d.cdof_dot + c,
                                   subtree_com=d.subtree_com + c, xpos=d.xpos + c,
                                   site_xpos=d.site_xpos + c, qvel=d.qvel + c)
                meas = kinematics.measure(robot, nudged)
                out = (meas.com_jac.sum() + meas.sole_jac.sum() + meas.sole_bias_acc.sum()
                       + meas.torso_jac.sum() + meas.base_bias_acc.sum())
                return 1e-9 * jnp.tanh(out), meas.com_vel
            return jax.lax.scan(body, jnp.zeros(()), None, length=ticks)[1]
        measure_s = _time(jax.jit(jax.vmap(measure_loop)), forwarded)

        row = {
            "num_envs": batch,
            "ticks": ticks,
            "control_ticks_per_s": batch * ticks / full_s,
            "mjx_step_steps_per_s": batch * ticks / physics_s,
            "ratio_control_to_mjx_step": physics_s / full_s,
            "speedup_vs_reference_cpu_core": (batch * ticks / full_s) * REFERENCE_CPU_TICK_S,
            "time_per_tick_ms": {
                "full": 1e3 * full_s / ticks,
                "physics": 1e3 * physics_s / ticks,
                "ismpc": 1e3 * mpc_s / ticks,
                "id": 1e3 * id_s / ticks,
                "measure": 1e3 * measure_s / ticks,
                "rest": 1e3 * max(full_s - physics_s - mpc_s - id_s - measure_s, 0.0) / ticks,
            },
        }
        log(f"[bench] B={batch}: {row['control_ticks_per_s']:.0f} ticks/s, mjx.step "
            f"{row['mjx_step_steps_per_s']:.0f} steps/s, split {row['time_per_tick_ms']}")
        results.append(row)
        if on_row:
            on_row(_summary(results, timing, solver_choice))
    return _summary(results, timing, solver_choice)


def source_revision() -> str | None:
    """The commit the measured code came from, so that a figure names its code: `git rev-parse`
    in a checkout, else a REVISION file at the tree's root (an exported tree, e.g. `git
    archive` plus `git rev-parse HEAD > REVISION`, has no .git), else None."""
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
    try:
        out = subprocess.run(["git", "-C", root, "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, timeout=10)
        if out.returncode == 0 and out.stdout.strip():
            dirty = subprocess.run(["git", "-C", root, "status", "--porcelain", "--untracked-files=no"],
                                   capture_output=True, text=True, timeout=10).stdout.strip()
            return out.stdout.strip() + ("+uncommitted" if dirty else "")
    except (OSError, subprocess.TimeoutExpired):
        pass
    path = os.path.join(root, "REVISION")
    if os.path.isfile(path):
        with open(path) as f:
            return f.read().strip()[:12] or None
    return None


def _summary(results, timing: str, solver_choice: dict) -> dict:
    return {
        "revision": source_revision(),
        "step_timing": timing,
        **solver_choice,
        "device": str(jax.devices()[0].device_kind),
        "platform": jax.default_backend(),
        "jax_version": jax.__version__,
        "reference_cpu_tick_s": REFERENCE_CPU_TICK_S,
        "results": list(results),
    }


def _first_problem(ctrl: ctl.Controller, state: ctl.WalkerState) -> wbc.IdProblem:
    """The batched ID problem of the state's next tick (as control_tick builds it)."""
    return jax.jit(jax.vmap(lambda s: ctl.id_problem(ctrl, s)))(state)


def run_env_bench(batch_sizes, agent_steps: int, approach: str = "approach3", log=print, on_row=None) -> dict:
    """Agent steps/s of the RL environment (K ticks per step, disturbances and curriculum
    on, random actions), next to the bare controller loop's ticks/s at the same batch."""
    from hrp4_mjx.rl.env import FootstepEnv, wrap_for_training
    from hrp4_mjx.rl.env_config import make_env_config

    cfg = make_env_config(approach)
    env = FootstepEnv(cfg)
    wrapped = wrap_for_training(env)
    ctrl = env.ctrl
    plan = ctl.build_plan(ctrl, "straight")
    rows = []
    for batch in batch_sizes:
        state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), batch))

        def run(state, key, batch=batch):
            def body(carry, _):
                s, k = carry
                k, sub = jax.random.split(k)
                a = jax.random.uniform(sub, (batch, env.action_size), minval=-1.0, maxval=1.0)
                s = wrapped.step(s, a)
                return (s, k), s.reward.mean()
            return jax.lax.scan(body, (state, key), None, length=agent_steps)
        env_s = _time(jax.jit(run), state, jax.random.PRNGKey(1))
        walkers = _batched(ctl.init_walker(ctrl, plan), batch)
        ticks = agent_steps * cfg.action.ticks_per_step
        loop = jax.jit(jax.vmap(lambda s, ticks=ticks: ctl.rollout(ctrl, s, ticks)[0]))
        loop_s = _time(loop, walkers)
        row = {
            "num_envs": batch,
            "ticks_per_agent_step": cfg.action.ticks_per_step,
            "agent_steps_per_s": batch * agent_steps / env_s,
            "env_control_ticks_per_s": batch * ticks / env_s,
            "bare_controller_ticks_per_s": batch * ticks / loop_s,
            "env_overhead": env_s / loop_s - 1.0,
        }
        log(f"[bench-env] B={batch}: {row['agent_steps_per_s']:.0f} agent steps/s, overhead "
            f"{100 * row['env_overhead']:.1f}% over the bare controller loop")
        rows.append(row)
        if on_row:
            on_row(_env_summary(approach, cfg, rows))
    return _env_summary(approach, cfg, rows)


def _env_summary(approach: str, cfg, rows) -> dict:
    return {"revision": source_revision(), "device": str(jax.devices()[0].device_kind), "approach": approach,
            "step_timing": cfg.step_timing, "jax_version": jax.__version__, "results": list(rows)}
