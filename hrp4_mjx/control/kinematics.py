"""Kinematic and dynamic quantities the controller measures, from an MJX Data.

All functions are single-robot and pure; vmap them for a batch. They read an
`mjx.Data` on which `mjx.fwd_position` and `mjx.fwd_velocity` have run for the
current (qpos, qvel) (positions, com-based motion dofs `cdof`/`cdof_dot`, body
velocities `cvel`, mass matrix, bias forces).

Conventions: world frame; linear before angular; a Jacobian is (rows, nv);
`*_bias_acc` is J_dot @ qvel (the task acceleration at qdd = 0).
MJX expresses `cdof` and `cvel` as spatial motion vectors [angular; linear] whose
linear part is the velocity of the point `subtree_com[root]` (the robot CoM), so the
velocity of a point p on a body is  lin + ang x (p - com).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx
from mujoco.mjx._src import support

from hrp4_mjx.control.robot import Robot

HIGHEST = jax.lax.Precision.HIGHEST


@struct.dataclass
class Measurement:
    """What one control tick measures on one robot (shapes for nv = 30)."""

    com_pos: jax.Array  # (3,) m
    com_vel: jax.Array  # (3,) m/s
    com_jac: jax.Array  # (3, nv)
    com_bias_acc: jax.Array  # (3,) m/s^2
    sole_pos: jax.Array  # (2, 3) m, [left, right] sole sites
    sole_rot: jax.Array  # (2, 3, 3) world-from-sole rotations
    sole_vel: jax.Array  # (2, 6) [linear m/s, angular rad/s]
    sole_jac: jax.Array  # (2, 6, nv) [Jp; Jr]
    sole_bias_acc: jax.Array  # (2, 6)
    torso_rot: jax.Array  # (3, 3)
    torso_angvel: jax.Array  # (3,)
    torso_jac: jax.Array  # (3, nv) angular
    torso_bias_acc: jax.Array  # (3,)
    base_rot: jax.Array  # (3, 3)
    base_angvel: jax.Array  # (3,)
    base_jac: jax.Array  # (3, nv) angular
    base_bias_acc: jax.Array  # (3,)
    mass_matrix: jax.Array  # (nv, nv)
    bias: jax.Array  # (nv,) Coriolis + gravity - passive forces


@functools.lru_cache(maxsize=8)
def _ancestor_dof_mask(robot: Robot) -> np.ndarray:
    """(nbody, nv) bool: dof k moves body b (b is in the subtree of dof k's body)."""
    return _subtree_membership(robot)[robot.mj_model.dof_bodyid].T


def _quat_dof_mask(robot: Robot) -> np.ndarray:
    """(nv,) bool: rotational dofs of free/ball joints (their cdof_dot is cvel x cdof)."""
    model = robot.mj_model
    jnt = model.dof_jntid
    kind = model.jnt_type[jnt]
    adr = model.jnt_dofadr[jnt]
    free_rot = (kind == 0) & (np.arange(model.nv) >= adr + 3)
    return (kind == 1) | free_rot


def _cdof_dot(robot: Robot, d: mjx.Data) -> jax.Array:
    """cdof_dot with MJX's correction for quaternion dofs (as in support.jac_dot)."""
    quat = _quat_dof_mask(robot)
    fix = jax.vmap(support.math.motion_cross)(d.cvel[robot.mj_model.dof_bodyid], d.cdof)
    return jnp.where(quat[:, None], fix, d.cdof_dot)


def _cross_rows(a: jax.Array, b: jax.Array) -> jax.Array:
    return jnp.cross(a, jnp.broadcast_to(b, a.shape))


def point_jacobian(robot: Robot, d: mjx.Data, point: jax.Array, body: int):
    """(Jp (3, nv), Jr (3, nv)) of a world point rigidly attached to `body`."""
    mask = _ancestor_dof_mask(robot)[body]
    offset = point - d.subtree_com[robot.base_body]
    jacp = (d.cdof[:, 3:] + _cross_rows(d.cdof[:, :3], offset)) * mask[:, None]
    jacr = d.cdof[:, :3] * mask[:, None]
    return jacp.T, jacr.T


def point_bias_acc(robot: Robot, d: mjx.Data, cdof_dot: jax.Array, point: jax.Array, body: int):
    """(J_dot_p @ qvel (3,), J_dot_r @ qvel (3,)) of a point attached to `body`."""
    mask = _ancestor_dof_mask(robot)[body]
    offset = point - d.subtree_com[robot.base_body]
    cvel = d.cvel[body]
    point_vel = cvel[3:] + jnp.cross(cvel[:3], offset)
    jdp = (cdof_dot[:, 3:] + _cross_rows(cdof_dot[:, :3], offset)
           + _cross_rows(d.cdof[:, :3], point_vel)) * mask[:, None]
    jdr = cdof_dot[:, :3] * mask[:, None]
    return jnp.dot(d.qvel, jdp, precision=HIGHEST), jnp.dot(d.qvel, jdr, precision=HIGHEST)


def com_jacobian(robot: Robot, d: mjx.Data, cdof_dot: jax.Array):
    """CoM Jacobian (3, nv) and J_dot @ qvel (3,).

    The CoM velocity is sum_k qvel_k (m_sub(k)/M) (lin_k + ang_k x (c_sub(k) - com)),
    with c_sub(k) the CoM of the subtree moved by dof k: an O(nv) formula, not a sum of
    one Jacobian per body. Its time derivative adds ang_k x c_sub_dot(k).
    """
    model = robot.mj_model
    dof_body = model.dof_bodyid
    frac = model.body_subtreemass[dof_body] / robot.total_mass  # (nv,)
    com = d.subtree_com[robot.base_body]
    offset = d.subtree_com[dof_body] - com  # (nv, 3)
    jac = (d.cdof[:, 3:] + jnp.cross(d.cdof[:, :3], offset)) * frac[:, None]

    # subtree CoM velocities: mass-weighted body-CoM velocities over each subtree
    body_vel = d.cvel[:, 3:] + jnp.cross(d.cvel[:, :3], d.xipos - com)  # (nbody, 3)
    in_subtree = _subtree_membership(robot)  # (nbody, nbody) [sub, body]
    weights = in_subtree * model.body_mass[None, :]
    sub_mass = np.maximum(weights.sum(axis=1), 1e-12)
    sub_vel = jnp.dot(weights / sub_mass[:, None], body_vel, precision=HIGHEST)  # (nbody, 3)
    # cdof_dot is the derivative for a reference point fixed in the world at this
    # instant, so the moving subtree CoM contributes its absolute velocity
    jdot = (cdof_dot[:, 3:] + jnp.cross(cdof_dot[:, :3], offset)
            + jnp.cross(d.cdof[:, :3], sub_vel[dof_body])) * frac[:, None]
    return jac.T, jnp.dot(d.qvel, jdot, precision=HIGHEST)


@functools.lru_cache(maxsize=8)
def _subtree_membership(robot: Robot) -> np.ndarray:
    """(nbody, nbody) bool: [s, b] is True if body b is in the subtree rooted at s."""
    model = robot.mj_model
    member = np.zeros((model.nbody, model.nbody), dtype=bool)
    for b in range(model.nbody):
        p = b
        while p > 0:
            member[p, b] = True
            p = model.body_parentid[p]
    return member


def measure(robot: Robot, d: mjx.Data) -> Measurement:
    """All kinematic/dynamic quantities of one robot (d after fwd_position/velocity)."""
    model = robot.mj_model
    cdof_dot = _cdof_dot(robot, d)
    com = d.subtree_com[robot.base_body]
    com_jac, com_bias = com_jacobian(robot, d, cdof_dot)

    sites = (robot.left_sole_site, robot.right_sole_site)
    sole_pos, sole_rot, sole_vel, sole_jac, sole_bias = [], [], [], [], []
    for site in sites:
        body = int(model.site_bodyid[site])
        p = d.site_xpos[site]
        jp, jr = point_jacobian(robot, d, p, body)
        bp, br = point_bias_acc(robot, d, cdof_dot, p, body)
        cvel = d.cvel[body]
        sole_pos.append(p)
        sole_rot.append(d.site_xmat[site])
        sole_vel.append(jnp.concatenate([cvel[3:] + jnp.cross(cvel[:3], p - com), cvel[:3]]))
        sole_jac.append(jnp.concatenate([jp, jr], axis=0))
        sole_bias.append(jnp.concatenate([bp, br]))

    def angular(body):
        p = d.xpos[body]
        _, jr = point_jacobian(robot, d, p, body)
        _, br = point_bias_acc(robot, d, cdof_dot, p, body)
        return d.xmat[body], d.cvel[body][:3], jr, br

    torso = angular(robot.torso_body)
    base = angular(robot.base_body)
    return Measurement(
        com_pos=com,
        com_vel=jnp.dot(com_jac, d.qvel, precision=HIGHEST),
        com_jac=com_jac,
        com_bias_acc=com_bias,
        sole_pos=jnp.stack(sole_pos),
        sole_rot=jnp.stack(sole_rot),
        sole_vel=jnp.stack(sole_vel),
        sole_jac=jnp.stack(sole_jac),
        sole_bias_acc=jnp.stack(sole_bias),
        torso_rot=torso[0], torso_angvel=torso[1], torso_jac=torso[2], torso_bias_acc=torso[3],
        base_rot=base[0], base_angvel=base[1], base_jac=base[2], base_bias_acc=base[3],
        mass_matrix=support.full_m(robot.mjx_model, d),
        bias=d.qfrc_bias - d.qfrc_passive,
    )


def contact_forces_world(robot: Robot, d: mjx.Data):
    """Contact points (C, 3) and forces on the robot (C, 3), world frame.

    Reads the contacts and constraint forces of the last physics step (a force-sensor
    measurement). Contacts are (floor, sole) pairs: MuJoCo's contact force acts on
    geom2 (the sole) along the contact normal, which points from geom1 (floor) to
    geom2, so it is the ground reaction on the robot.
    """
    contact = d._impl.contact
    ncon = contact.pos.shape[0]
    forces = jnp.stack([support.contact_force(robot.mjx_model, d, i, to_world_frame=True)[:3]
                        for i in range(ncon)])
    # geom order (floor first) fixes the sign: force on geom2
    sole_is_geom2 = jnp.isin(contact.geom[:, 1], jnp.asarray(robot.sole_geoms))
    forces = jnp.where(sole_is_geom2[:, None], forces, -forces)
    return contact.pos, forces


def zmp_from_forces(points: jax.Array, forces: jax.Array, com_pos: jax.Array,
                    prev_zmp: jax.Array, mass: float, g: float, h: float,
                    min_normal_force: float = 0.1) -> jax.Array:
    """ZMP (3,) from contact points/forces (C, 3), as the reference controller computes it.

    z_zmp = c_z - F_z / (m g / h); x, y = sum_i p_i F_zi / F_z + (z_zmp - p_iz) F_i / F_z
    over the contacts carrying more than `min_normal_force` (N). While airborne (total
    F_z below it) the last value `prev_zmp` is held.
    """
    fz_total = jnp.sum(forces[:, 2])
    airborne = fz_total <= min_normal_force
    safe_fz = jnp.where(airborne, 1.0, fz_total)
    zmp_z = com_pos[2] - fz_total / (mass * g / h)
    loaded = (forces[:, 2] > min_normal_force)[:, None]
    terms = points[:, :2] * forces[:, 2:3] + (zmp_z - points[:, 2:3]) * forces[:, :2]
    xy = jnp.sum(jnp.where(loaded, terms, 0.0), axis=0) / safe_fz
    zmp = jnp.concatenate([xy, zmp_z[None]])
    return jnp.where(airborne, prev_zmp, zmp)


def angular_momentum(robot: Robot, d: mjx.Data, point: jax.Array) -> jax.Array:
    """(3,) angular momentum of the robot about a world point, kg m^2/s.

    sum_i I_i w_i + m_i (x_i - point) x v_i over the bodies (x_i body CoM, v_i its
    velocity, I_i its world-frame inertia), from the kinematics stored in `d`.
    """
    model = robot.mj_model
    com = d.subtree_com[robot.base_body]
    mass = jnp.asarray(model.body_mass, d.xipos.dtype)
    inertia = jnp.asarray(model.body_inertia, d.xipos.dtype)
    w = d.cvel[:, :3]
    v = d.cvel[:, 3:] + jnp.cross(w, d.xipos - com)
    w_body = jnp.einsum("bji,bj->bi", d.ximat, w)  # world -> inertial frame
    spin = jnp.einsum("bij,bj->bi", d.ximat, inertia * w_body)
    orbital = mass[:, None] * jnp.cross(d.xipos - point, v)
    return jnp.sum(spin + orbital, axis=0)
