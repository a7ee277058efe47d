"""kinematics.py (MJX, float64 state; the mjx.Model constants are float32) against C MuJoCo
and finite differences."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hrp4_mjx.control import kinematics
from hrp4_mjx.control.robot import load_robot


@pytest.fixture(scope="module")
def setup():
    robot = load_robot()
    rng = np.random.default_rng(0)
    qpos = robot.init_qpos.copy()
    qpos[7:] += rng.normal(0.0, 0.1, robot.nu)
    quat = np.array([0.98, 0.05, -0.1, 0.1])
    qpos[3:7] = quat / np.linalg.norm(quat)
    qvel = rng.normal(0.0, 0.5, robot.nv)
    with jax.enable_x64(True):
        m = robot.mjx_model
        d = mjx.make_data(robot.mj_model).replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel))
        fn = jax.jit(lambda d: kinematics.measure(robot, mjx.fwd_velocity(m, mjx.fwd_position(m, d))))
        meas = jax.tree_util.tree_map(np.asarray, fn(d))
    return robot, qpos, qvel, meas


def _c_data(robot, qpos, qvel):
    d = mujoco.MjData(robot.mj_model)
    d.qpos[:], d.qvel[:] = qpos, qvel
    mujoco.mj_forward(robot.mj_model, d)
    return d


def _velocity_fd(robot, qpos, qvel, fn, eps=1e-6):
    """Central difference of fn(q) along qvel (the manifold path q (+) qvel t)."""
    qp, qm = qpos.copy(), qpos.copy()
    mujoco.mj_integratePos(robot.mj_model, qp, qvel, eps)
    mujoco.mj_integratePos(robot.mj_model, qm, qvel, -eps)
    return (fn(qp) - fn(qm)) / (2 * eps)


def test_jacobians_match_c_mujoco(setup):
    robot, qpos, qvel, meas = setup
    m, nv = robot.mj_model, robot.nv
    d = _c_data(robot, qpos, qvel)
    for i, site in enumerate((robot.left_sole_site, robot.right_sole_site)):
        jp, jr = np.zeros((3, nv)), np.zeros((3, nv))
        mujoco.mj_jacSite(m, d, jp, jr, site)
        np.testing.assert_allclose(meas.sole_jac[i], np.vstack([jp, jr]), atol=1e-6)
        jdp, jdr = np.zeros((3, nv)), np.zeros((3, nv))
        mujoco.mj_jacDot(m, d, jdp, jdr, d.site_xpos[site], m.site_bodyid[site])
        np.testing.assert_allclose(meas.sole_bias_acc[i], np.concatenate([jdp @ qvel, jdr @ qvel]),
                                   atol=1e-6)
        np.testing.assert_allclose(meas.sole_vel[i], np.concatenate([jp @ qvel, jr @ qvel]), atol=1e-6)
    jc = np.zeros((3, nv))
    mujoco.mj_jacSubtreeCom(m, d, jc, robot.base_body)
    np.testing.assert_allclose(meas.com_jac, jc, atol=1e-6)
    np.testing.assert_allclose(meas.com_pos, d.subtree_com[robot.base_body], atol=1e-6)
    full_m = np.zeros((nv, nv))
    mujoco.mj_fullM(m, full_m, d.qM) if hasattr(d, "qM") else mujoco.mj_fullM(m, d, full_m)
    np.testing.assert_allclose(meas.mass_matrix, full_m, atol=1e-6)
    np.testing.assert_allclose(meas.bias, d.qfrc_bias - d.qfrc_passive, atol=1e-6)


def test_bias_accelerations_match_finite_differences(setup):
    robot, qpos, qvel, meas = setup
    m, nv = robot.mj_model, robot.nv

    def com_velocity(q):
        d = _c_data(robot, q, qvel)
        jc = np.zeros((3, nv))
        mujoco.mj_jacSubtreeCom(m, d, jc, robot.base_body)
        return jc @ qvel

    def angular_velocity(body):
        def fn(q):
            d = _c_data(robot, q, qvel)
            jp, jr = np.zeros((3, nv)), np.zeros((3, nv))
            mujoco.mj_jacBody(m, d, jp, jr, body)
            return jr @ qvel
        return fn

    fd = _velocity_fd(robot, qpos, qvel, com_velocity)
    np.testing.assert_allclose(meas.com_bias_acc, fd, atol=1e-6)
    fd = _velocity_fd(robot, qpos, qvel, angular_velocity(robot.torso_body))
    np.testing.assert_allclose(meas.torso_bias_acc, fd, atol=1e-6)
    fd = _velocity_fd(robot, qpos, qvel, angular_velocity(robot.base_body))
    np.testing.assert_allclose(meas.base_bias_acc, fd, atol=1e-6)


def test_zmp_from_forces_hand_computed():
    # two vertical forces at (0.1, 0) 300 N and (-0.1, 0.2) 100 N: ZMP = weighted mean
    points = jnp.array([[0.1, 0.0, 0.0], [-0.1, 0.2, 0.0]])
    forces = jnp.array([[0.0, 0.0, 300.0], [0.0, 0.0, 100.0]])
    com = jnp.array([0.0, 0.0, 0.76])
    mass, g, h = 400.0 / 9.81, 9.81, 0.76
    zmp = kinematics.zmp_from_forces(points, forces, com, jnp.zeros(3), mass, g, h)
    np.testing.assert_allclose(zmp, [0.05, 0.05, 0.0], atol=1e-6)
    # a horizontal force component shifts the ZMP by (z_zmp - p_z) f_x / F_z
    forces = forces.at[0, 0].set(40.0)
    zmp = kinematics.zmp_from_forces(points, forces, com + jnp.array([0, 0, 0.1]), jnp.zeros(3),
                                     mass, g, h)
    z = 0.86 - 400.0 / (mass * g / h)
    np.testing.assert_allclose(zmp, [0.05 + z * 40.0 / 400.0, 0.05, z], atol=1e-6)
    # airborne: the previous value is held
    held = kinematics.zmp_from_forces(points, 0.0 * forces, com, jnp.array([1.0, 2.0, 3.0]), mass, g, h)
    np.testing.assert_allclose(held, [1.0, 2.0, 3.0])


def test_angular_momentum_matches_c_mujoco(setup):
    """L about a point = C MuJoCo's subtree angular momentum about the CoM (mj_subtreeVel)
    + M (c - p) x v_c."""
    robot, qpos, qvel, _ = setup
    m = robot.mj_model
    d = _c_data(robot, qpos, qvel)
    mujoco.mj_subtreeVel(m, d)
    point = np.array([0.1, -0.05, 0.0])
    com = d.subtree_com[robot.base_body]
    expected = (d.subtree_angmom[robot.base_body]
                + robot.total_mass * np.cross(com - point, d.subtree_linvel[robot.base_body]))
    with jax.enable_x64(True):
        md = mjx.make_data(m).replace(qpos=jnp.asarray(qpos), qvel=jnp.asarray(qvel))
        md = jax.jit(lambda x: mjx.fwd_velocity(robot.mjx_model, mjx.fwd_position(robot.mjx_model, x)))(md)
        got = np.asarray(kinematics.angular_momentum(robot, md, jnp.asarray(point)))
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-6)
