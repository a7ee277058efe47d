"""The closed loop: the full controller walking in MJX on the CPU (float32).

One traced rollout (2 robots, different plans, vmapped) is shared by the tests: it gives
the states on which the IS-MPC and ID solvers are checked against exact float64 QP
solutions (quadprog), the batching check, and the walking checks.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from id_oracle import solve_oracle
from test_ismpc import oracle_axis

from hrp4_mjx.control import controller as ctl
from hrp4_mjx.control import wbc
from hrp4_mjx.control.robot import load_robot
from hrp4_mjx.harness import walk

TRACE_TICKS = 700  # initial double support + 5 steps: lift-offs, swings, touch-downs
PLANS = ("straight", "left_right")


@pytest.fixture(scope="module")
def ctrl():
    return ctl.make_controller(load_robot())


def _stack(states):
    return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *states)


@pytest.fixture(scope="module")
def traced(ctrl):
    """(TickInfo, TickTrace subset) of 2 robots over TRACE_TICKS ticks, NumPy (B, T, ...)."""
    state = _stack([ctl.init_walker(ctrl, ctl.build_plan(ctrl, p)) for p in PLANS])

    def run(s):
        def body(s, _):
            s, info, tr = ctl.control_tick_traced(ctrl, s)
            keep = dict(problem=tr.problem, x0=tr.mpc_x0, centres=tr.mpc_centres,
                        u=tr.mpc_out.u, zmp_traj=tr.mpc_out.zmp_traj, single=tr.timing.single_support)
            return s, (info, keep)
        return jax.lax.scan(body, s, None, length=TRACE_TICKS)[1]

    info, keep = jax.jit(jax.vmap(run))(state)
    return jax.tree_util.tree_map(np.asarray, info), jax.tree_util.tree_map(np.asarray, keep)


def test_closed_loop_walks(ctrl, traced):
    info, _ = traced
    assert np.all(info.finite)
    assert np.all(info.id_ok)
    assert np.all(info.mpc_converged)
    # CoM height within 3 cm of the LIP height throughout (measured: ~3 mm)
    assert np.max(np.abs(info.com_pos[..., 2] - ctrl.cfg.h)) < 0.03
    # the CoM follows the IS-MPC's plan (1 cm) and the robot has walked its steps
    assert np.max(np.abs(info.com_pos - info.com_ref)) < 0.01
    assert info.step_index[0, -1] == 5
    assert info.com_pos[0, -1, 0] > 0.25  # straight: ~0.1 m per step from step 2


def test_ismpc_matches_exact_qp_on_walk_states(ctrl, traced):
    """First input and predicted ZMP vs quadprog (float64) on closed-loop states."""
    _, keep = traced
    gz = (0.0, 0.0, -ctrl.cfg.g)
    err_u, err_z = [], []
    for b in range(len(PLANS)):
        for t in range(5, TRACE_TICKS, 23):
            for ax in (0, 1):
                u_ex, z_ex = oracle_axis(keep["x0"][b, t, ax], keep["centres"][b, t, ax], gz[ax], ctrl.cfg)
                err_u.append(abs(keep["u"][b, t, ax, 0] - u_ex[0]))
                err_z.append(np.max(np.abs(keep["zmp_traj"][b, t, ax] - z_ex)))
    err_u, err_z = np.array(err_u), np.array(err_z)
    print(f"IS-MPC vs exact on {len(err_u)} walk samples: u0 p50 {np.median(err_u):.2e} "
          f"p95 {np.percentile(err_u, 95):.2e} max {err_u.max():.2e} m/s; ZMP max {err_z.max():.2e} m")
    assert err_u.max() < 1e-3  # m/s, the shipped iteration count
    assert err_z.max() < 1e-3  # m


def test_id_matches_exact_qp_on_walk_states(ctrl, traced):
    """Torques vs quadprog (float64) on closed-loop states; wrench cone feasibility."""
    _, keep = traced
    cfg = ctrl.cfg
    limit = ctrl.robot.torque_limit
    errors, rel_limit, singles = [], [], []
    solve = jax.jit(lambda p: wbc.solve_id(p, cfg))
    for b in range(len(PLANS)):
        for t in range(0, TRACE_TICKS, 7):
            p = {k: np.asarray(getattr(keep["problem"], k)[b, t], np.float64)
                 for k in ("mass_matrix", "bias", "task_jac", "task_acc", "task_weight", "contact_jac",
                           "contact_active")}
            exact = solve_oracle(p, cfg.mu, cfg.foot_size, cfg.wrench_reg)
            sol = solve(jax.tree_util.tree_map(lambda x, b=b, t=t: x[b, t], keep["problem"]))
            err = np.abs(np.asarray(sol.tau) - exact["tau"])
            errors.append(err)
            rel_limit.append(np.max(err / limit))
            singles.append(bool(keep["single"][b, t]))
            assert float(sol.cone_violation) < 1e-4
    errors = np.concatenate(errors)
    print(f"ID vs exact on {len(rel_limit)} walk samples ({sum(singles)} single support): p50 "
          f"{np.median(errors):.2e} p95 {np.percentile(errors, 95):.2e} max {errors.max():.2e} N*m, "
          f"worst {100 * max(rel_limit):.3f}% of a torque limit")
    assert 0 < sum(singles) < len(singles)
    assert np.percentile(errors, 95) < 1.0
    assert max(rel_limit) < 0.02


def test_batch_equals_single_robot_calls(ctrl, traced):
    """B robots in one vmapped rollout == B single-robot rollouts (float32 tolerance)."""
    info, _ = traced
    ticks = 300  # through the first lift-off and touch-down
    single = jax.jit(lambda s: ctl.rollout(ctrl, s, ticks)[1])
    for b, name in enumerate(PLANS):
        one = single(ctl.init_walker(ctrl, ctl.build_plan(ctrl, name)))
        np.testing.assert_allclose(np.asarray(one.com_pos), info.com_pos[b, :ticks], atol=1e-4)
        np.testing.assert_allclose(np.asarray(one.tau), info.tau[b, :ticks], atol=0.5)


def test_short_plan_walked_to_completion(ctrl):
    """`run_walk` (the `eval walk` library call): the plan ends standing, no fall."""
    opts = walk.WalkOptions(plan=[(0.1, 0.0, 0.0)] * 6, num_envs=2, settle_ticks=150, chunk_ticks=200)
    result = walk.run_walk(ctrl, opts)
    m = result["metrics"]
    assert m["completed"] == [True, True]
    assert m["fell"] == [False, False]
    assert max(m["max_com_height_error_m"]) < 0.03
    assert max(m["max_footstep_error_m"]) < 0.01
    final_mid = np.asarray(result["plan"].pose)[4:6, :2].mean(axis=0)
    assert np.linalg.norm(np.asarray(m["final_com"][0][:2]) - final_mid) < 0.03


def test_walk_options_reject_bad_values():
    with pytest.raises(ValueError, match="num_envs"):
        walk.WalkOptions(num_envs=0)
    with pytest.raises(ValueError, match="slope_x_deg"):
        walk.WalkOptions(slope_x_deg=float("nan"))
    with pytest.raises(ValueError, match="push_force"):
        walk.WalkOptions(push_force=(1.0, 2.0))
