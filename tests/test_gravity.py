"""The controller's gravity input: on a slope the whole-body ID compensates the true
(tilted) gravity g' exactly, as the report's does; on flat ground nothing changes.

Oracles: C MuJoCo with the model's gravity set to g' (its qfrc_bias is the bias the ID
must use), and the exact float64 ID solver of tests/id_oracle.py on that bias.
"""

from __future__ import annotations

import copy

import id_oracle as oracle
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

from hrp4_mjx.control import controller as ctl
from hrp4_mjx.control import disturbances, wbc
from hrp4_mjx.control.robot import load_robot

SLOPES_DEG = ((0.0, 0.0), (3.0, 1.0), (-2.0, 0.5))  # (about x, about y)
TICKS = 12


def _gravity(ctrl, sx_deg, sy_deg):
    return np.asarray(disturbances.tilted_gravity(ctrl.cfg.g, np.deg2rad(sx_deg), np.deg2rad(sy_deg)),
                      np.float32)


@pytest.fixture(scope="module")
def ctrl():
    return ctl.make_controller(load_robot("hrp4"))


@pytest.fixture(scope="module")
def rollout(ctrl):
    """jit(vmap) of TICKS ticks on per-robot slopes: physics gets the slope field, the
    controller the matching gravity. Returns (final states, TickInfo (B, T, ...))."""
    robot = ctrl.robot

    def run(state, slope_rad):
        field = disturbances.slope_wrench(robot, ctrl.cfg.g, slope_rad[0], slope_rad[1])

        def tick(s, _):
            return ctl.control_tick(ctrl, s.replace(data=s.data.replace(xfrc_applied=field)))
        return jax.lax.scan(tick, state, None, length=TICKS)

    return jax.jit(jax.vmap(run))


def _batch(ctrl, slopes_deg):
    plan = ctl.build_plan(ctrl, "straight")
    walkers = [ctl.init_walker(ctrl, plan, gravity=_gravity(ctrl, *s)) for s in slopes_deg]
    states = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *walkers)
    return states, jnp.asarray(np.deg2rad(np.asarray(slopes_deg, np.float32)))


@pytest.fixture(scope="module")
def batch_run(ctrl, rollout):
    states, slopes = _batch(ctrl, SLOPES_DEG)
    return jax.device_get(rollout(states, slopes))


def test_flat_ground_bias_unchanged_bit_for_bit(ctrl):
    """g' = the model's gravity: the gravity term is exactly zero."""
    g0 = ctl.model_gravity(ctrl)
    assert np.array_equal(_gravity(ctrl, 0.0, 0.0), g0)
    walker = ctl.init_walker(ctrl, ctl.build_plan(ctrl, "straight"))
    assert np.array_equal(np.asarray(walker.controller.gravity), g0)
    meas = _initial_measurement(ctrl)
    out = ctl.gravity_aware_bias(ctrl, meas, jnp.asarray(g0))
    assert np.array_equal(np.asarray(out), np.asarray(meas.bias))


def _initial_measurement(ctrl):
    """A Measurement of the initial posture."""
    from mujoco import mjx

    robot = ctrl.robot
    d = mjx.make_data(robot.mj_model).replace(qpos=jnp.asarray(robot.init_qpos, jnp.float32))

    def measure(d):  # jitted: op by op it takes minutes on a CPU
        d = mjx.fwd_velocity(robot.mjx_model, mjx.fwd_position(robot.mjx_model, d))
        return ctl.kinematics.measure(robot, d)
    return jax.jit(measure)(d)


def _c_mujoco_bias(ctrl, qpos, qvel, gravity):
    """qfrc_bias - qfrc_passive of C MuJoCo (float64) with its gravity set to `gravity`."""
    model = copy.deepcopy(ctrl.robot.mj_model)
    model.opt.gravity[:] = np.asarray(gravity, np.float64)
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(qpos, np.float64)
    data.qvel[:] = np.asarray(qvel, np.float64)
    mujoco.mj_forward(model, data)
    return data.qfrc_bias - data.qfrc_passive


@pytest.fixture(scope="module")
def id_problems(ctrl, batch_run):
    """The ID problem of the next tick for each robot of the batch (after TICKS ticks on
    its slope), and its state."""
    states, _ = batch_run
    problem = jax.jit(jax.vmap(lambda s: ctl.id_problem(ctrl, s)))
    return jax.device_get(problem(states)), states


@pytest.mark.parametrize("robot_index", [1, 2])
def test_id_bias_equals_c_mujoco_with_tilted_gravity(ctrl, id_problems, robot_index):
    problems, states = id_problems
    sx, sy = SLOPES_DEG[robot_index]
    g_tilt = _gravity(ctrl, sx, sy)
    qpos = states.data.qpos[robot_index]
    qvel = states.data.qvel[robot_index]
    ours = np.asarray(problems.bias[robot_index], np.float64)
    c_tilted = _c_mujoco_bias(ctrl, qpos, qvel, g_tilt)
    c_vertical = _c_mujoco_bias(ctrl, qpos, qvel, ctl.model_gravity(ctrl))
    err = np.abs(ours - c_tilted).max()
    slope_effect = np.abs(c_tilted - c_vertical).max()
    print(f"\n[slope {sx}, {sy} deg] |bias - C MuJoCo(g')| max {err:.2e} N (slope's own effect "
          f"{slope_effect:.1f} N)")
    assert slope_effect > 5.0  # the test can tell a blind ID apart
    assert err <= 2e-3 * max(1.0, np.abs(c_tilted).max())


@pytest.mark.parametrize("robot_index", [1, 2])
@pytest.mark.parametrize("support", ["double", "left"])
def test_id_solution_equals_float64_oracle_with_tilted_gravity(ctrl, id_problems, robot_index, support):
    """The ID's torques and wrenches on a slope equal the exact float64 solution of the same
    QP whose bias comes from C MuJoCo with the tilted gravity."""
    problems, states = id_problems
    p = {k: np.asarray(getattr(problems, k)[robot_index], np.float64) for k in oracle_fields()}
    if support == "left":
        p["contact_active"] = np.array([1.0, 0.0])
    sx, sy = SLOPES_DEG[robot_index]
    p["bias"] = _c_mujoco_bias(ctrl, states.data.qpos[robot_index], states.data.qvel[robot_index],
                               _gravity(ctrl, sx, sy))
    ref = oracle.solve_oracle(p, ctrl.cfg.mu, ctrl.cfg.foot_size, ctrl.cfg.wrench_reg)
    assert ref["kkt"] < 1e-6
    ours_problem = jax.tree_util.tree_map(lambda x: x[robot_index], problems)
    if support == "left":
        ours_problem = ours_problem.replace(contact_active=jnp.array([1.0, 0.0], jnp.float32))
    sol = jax.device_get(jax.jit(lambda q: wbc.solve_id(q, ctrl.cfg))(ours_problem))
    tau_err = np.abs(np.asarray(sol.tau, np.float64) - ref["tau"]).max()
    wrench_err = np.abs(np.asarray(sol.wrench, np.float64) - ref["wrench"]).max()
    print(f"\n[slope {sx}, {sy} deg, {support}] |tau - oracle| max {tau_err:.2e} N*m, "
          f"|wrench - oracle| max {wrench_err:.2e}")
    assert bool(sol.ok)
    assert tau_err <= 5e-3
    assert wrench_err <= 5e-3


def oracle_fields():
    return ("mass_matrix", "bias", "task_jac", "task_acc", "task_weight", "contact_jac", "contact_active")


def test_robots_on_different_slopes_in_one_batch_equal_single_runs(ctrl, rollout, batch_run):
    states, info = batch_run
    for i, slope in enumerate(SLOPES_DEG):
        one_states, one_slopes = _batch(ctrl, [slope])
        s1, i1 = jax.device_get(rollout(one_states, one_slopes))
        np.testing.assert_allclose(i1.tau[0], info.tau[i], atol=1e-3, rtol=1e-4)
        np.testing.assert_allclose(s1.data.qpos[0], states.data.qpos[i], atol=1e-6, rtol=0)
        np.testing.assert_allclose(s1.data.qvel[0], states.data.qvel[i], atol=1e-4, rtol=0)
    # and the slopes do act: the torques of the tilted robots differ from the flat one's
    assert np.abs(info.tau[1] - info.tau[0]).max() > 1.0
