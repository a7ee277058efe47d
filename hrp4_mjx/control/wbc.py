"""Whole-body inverse dynamics (ID) QP -> joint torques. Pure JAX, fixed cost, differentiable.

This module is the ID itself: the tasks built from the robot's measured state
(`make_problem`: one small pure function per task, each returning (J, a, w), stacked by
`stack_tasks`), the contact terms, and the reduction of the ID QP to a small projection
QP that hrp4_mjx/control/ipqp.py solves (dense kernels: hrp4_mjx/control/linalg.py).

Tasks (each row J qdd = a_ff + Kv e_v + Kp e_p - Jdot v, the reference ID's): both soles
(6 rows each, yaw-only orientation), CoM (the IS-MPC reference against the filtered CoM
state), torso and base orientation (level, yaw = mean of the feet), posture (redundant
joints to the initial posture).

The reference QP (per robot; nv = 30 dofs, the first 6 the floating base):

    min_{qdd, tau, w}  sum_i weight_i (J_i qdd - a_i)^2 + eps ||w||^2
    s.t.  M qdd + bias = S^T tau + Jc^T w                       (nv rows)
          per active foot (sole frame, about the sole site):
          |m_x| <= d f_z,  |m_y| <= d f_z,  |f_x| <= mu f_z,  |f_y| <= mu f_z   (8 rows)

with w = [w_left, w_right], each [f_x, f_y, f_z, m_x, m_y, m_z] (N, N*m), d = foot_size/2,
eps = cfg.wrench_reg. A swing foot's wrench is exactly 0 (it does not enter the dynamics).

Why this solver (see shared/DESIGN.md, "ID QP"): fixed-iteration ADMM on the 72-variable
problem is badly conditioned (eps = 1e-6 alone fixes the internal forces of double
support), so the problem is reduced exactly before any iteration:

1. tau is eliminated with the actuated rows: tau = (M qdd + bias - Jc^T w)[6:].
2. qdd is eliminated by equality-constrained least squares with the base rows
   M_b qdd + bias_b = B w (B = Jc_b^T, 6x12) as the equality: qdd is affine in B w and
   the task cost becomes ||R_s^{-1}(B w - d)||^2 + const (S_b = M_b H^{-1} M_b^T = R_s R_s^T).
3. The 12 wrench variables are rotated to w = V1 y1 + V2 y2, V1 an orthonormal basis of
   range(B^T), V2 one of null(B) (the internal forces). Because B V2 = 0 by construction,
   the y2 block of the Hessian is *set* to eps*I, never formed as V2^T (B^T P B + eps I) V2
   (in float32 that subtraction would cancel eps away and leave the internal forces to
   rounding noise). Whitening z1 = L11^T y1 (L11 L11^T = F^T F + eps I), z2 = sqrt(eps) y2
   turns the QP into a projection onto a polyhedral cone,
       min_z ||z - z*||^2  s.t.  A z >= 0     (16 rows, unit-normalised, swing rows off),
   solved at the scale where the slacks of z* are O(1) (the solution is positively
   homogeneous in z*; scaling by |z*| instead would leave eps-level multipliers).
4. cfg.id_ipm_iters Mehrotra predictor-corrector interior-point iterations (ipqp.ipm, stop-
   gradient; Newton systems in constraint space), then cfg.id_polish_iters exact solves
   on the active set (lambda > slack; each after the first re-derives the set from the
   previous solve, a primal-dual active-set step). An unloaded support foot (f_z = 0:
   its 8 rows are dependent) is solved as 5 equalities with a closed-form dual-cone
   check (`_polish`, around ipqp.active_set_solve). The last solve is kept only if
   primal and dual feasible, else the IPM iterate.
   Gradients flow through the last active-set solve only: that is the exact implicit
   derivative of the QP solution wherever the active set is locally constant.
5. The wrench is clipped into the cones (a rounding-level move) and qdd, tau are
   recomputed from it, so the floating-base dynamics hold to rounding.

Measured (tests/test_wbc.py, float32 against a float64 quadprog oracle, 12 IPM
iterations): states of a real walk p50 1.4e-4 / p95 4e-4 / max 9e-4 N*m; random
near-walk states with 4x task accelerations (saturated CoPs, unloaded feet) p95 5e-3 /
max 1e-2 N*m. Float64: 1e-11 N*m.

Everything is dense small linear algebra (30x30, 16x16, 6x6) with static shapes and
iteration counts: jit-, vmap- and grad-friendly. No jax.jit here. Dense kernels: see
linalg.DenseKernels (plain jnp on CPU, cuSolver/cuBLAS on GPU).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hrp4_mjx.control import geometry, ipqp
from hrp4_mjx.control.config import ControllerConfig
from hrp4_mjx.control.ismpc import IsmpcOutput
from hrp4_mjx.control.kinematics import Measurement
from hrp4_mjx.control.linalg import DenseKernels, dense_kernels, mm, safe_norm
from hrp4_mjx.control.plan import StepTiming
from hrp4_mjx.control.robot import Robot
from hrp4_mjx.control.swing import FootTargets

N_BASE = 6  # floating-base dofs (MuJoCo free joint: world linear, body angular velocity)
N_CONE = 8  # cone rows per foot
_HI = jax.lax.Precision.HIGHEST

# One ID task: (J (k, nv), a (k,), w): k rows J qdd ~ a, each with the weight w (>= 0).
Task = tuple


@struct.dataclass
class IdProblem:
    """One robot's ID QP data (add a leading batch axis and vmap for many robots).

    mass_matrix:    (nv, nv) joint-space inertia M (kg, kg*m, kg*m^2).
    bias:           (nv,) qfrc_bias = Coriolis + centrifugal + gravity (N, N*m).
    task_jac:       (T, nv) stacked task rows J.
    task_acc:       (T,) desired task accelerations a (= a_ff + Kv e_v + Kp e_p - Jdot v;
                    m/s^2 or rad/s^2).
    task_weight:    (T,) per-row weights (>= 0).
    contact_jac:    (2, 6, nv) sole-frame contact Jacobians [left, right],
                    [R^T Jp; R^T Jr] of the sole sites.
    contact_active: (2,) {0., 1.} [left, right]; an inactive foot's wrench is 0.
    """

    mass_matrix: jax.Array
    bias: jax.Array
    task_jac: jax.Array
    task_acc: jax.Array
    task_weight: jax.Array
    contact_jac: jax.Array
    contact_active: jax.Array


@struct.dataclass
class IdSolution:
    """Solution and solver status of one ID QP.

    tau:             (nu,) joint torques (N*m), = the actuated rows (6:) of S^T tau.
    qdd:             (nv,) generalized accelerations.
    wrench:          (2, 6) sole-frame wrenches [left, right], [f (N), m (N*m)] about the
                     sole sites; exactly 0 for an inactive foot.
    cone_violation:  () max over active cone rows of the QP solution's relative violation
                     max(0, -c.w) / (c_fz * (|f_z,left| + |f_z,right|)), c_fz = d for CoP
                     rows, mu for friction rows, *before* the final clean-up clip (the
                     returned wrench satisfies the rows to rounding): 1e-4 means a CoP
                     out of its box by 1e-4 of the half-size at full body load.
    complementarity: () max_i lambda_i * slack_i of the accepted wrench QP iterate, in the
                     unit-scaled coordinates (0 up to rounding for the active-set solve).
    ipm_residual:    () max primal/dual residual of the last interior-point iterate (scaled).
    polished:        () bool, the exact active-set solve was accepted.
    ok:              () bool, a usable solution: finite, and either polished or an
                     interior-point iterate with residual and complementarity below
                     cfg.id_ipm_tol. False = "ID infeasible" for the caller (the QP itself
                     is always feasible: w = 0 meets the cones, the tasks are soft).
    """

    tau: jax.Array
    qdd: jax.Array
    wrench: jax.Array
    cone_violation: jax.Array
    complementarity: jax.Array
    ipm_residual: jax.Array
    polished: jax.Array
    ok: jax.Array


def cone_matrix(mu: float, foot_size: float, dtype=jnp.float32) -> jax.Array:
    """(8, 6) rows c with c . w >= 0 <=> |m_x|, |m_y| <= d f_z and |f_x|, |f_y| <= mu f_z."""
    d = 0.5 * foot_size
    rows = []
    for i in (3, 4):  # CoP rows: d f_z -+ m
        for s in (1.0, -1.0):
            r = [0.0] * 6
            r[2], r[i] = d, -s
            rows.append(r)
    for i in (0, 1):  # friction rows: mu f_z -+ f
        for s in (1.0, -1.0):
            r = [0.0] * 6
            r[2], r[i] = mu, -s
            rows.append(r)
    return jnp.asarray(rows, dtype=dtype)


# --- the ID tasks: one pure function each, returning (J, a, w).


def rotation_error(r_des: jax.Array, r_cur: jax.Array) -> jax.Array:
    """World-frame rotation vector of R_des R_cur^T (3,), NaN-safe at zero angle."""
    r = jnp.dot(r_des, r_cur.T, precision=_HI)
    axis = jnp.array([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]])
    sin2 = jnp.linalg.norm(axis)  # 2 sin(angle)
    cos = 0.5 * (jnp.trace(r) - 1.0)
    angle = jnp.arctan2(0.5 * sin2, cos)
    # angle / sin(angle) -> 1 as angle -> 0; guard the division (and its gradient)
    safe = sin2 > 1e-6
    scale = jnp.where(safe, angle / jnp.where(safe, 0.5 * sin2, 1.0), 1.0)
    return 0.5 * scale * axis


def foot_task(meas: Measurement, feet: FootTargets, i: int, cfg: ControllerConfig) -> Task:
    """Sole i (0 left, 1 right): 6 rows [linear; angular] towards the swing targets.

    The desired orientation is yaw only (the sole stays level), so a support foot's
    target is the flat pose it was planned at.
    """
    r_des = geometry.yaw_rotation(feet.yaw[i], 3)
    e_p = jnp.concatenate([feet.pos[i] - meas.sole_pos[i], rotation_error(r_des, meas.sole_rot[i])])
    v_des = jnp.concatenate([feet.lin_vel[i], jnp.array([0.0, 0.0, 1.0]) * feet.yaw_rate[i]])
    a_des = jnp.concatenate([feet.lin_acc[i], jnp.array([0.0, 0.0, 1.0]) * feet.yaw_acc[i]])
    acc = (a_des + cfg.kd_feet * (v_des - meas.sole_vel[i]) + cfg.kp_feet * e_p
           - meas.sole_bias_acc[i])
    return meas.sole_jac[i], acc, cfg.w_feet


def com_task(meas: Measurement, com_state: jax.Array, mpc_out: IsmpcOutput,
             cfg: ControllerConfig) -> Task:
    """CoM (3 rows) towards the IS-MPC's stage-1 state.

    com_state (3 axes, >= 2): the Kalman mean, columns [position, velocity, ...]. The
    reference's ID compares against the *filtered* CoM state, not the raw measurement.
    """
    com_pos, com_vel = com_state[:, 0], com_state[:, 1]
    acc = (mpc_out.com_acc + cfg.kd_com * (mpc_out.com_vel - com_vel)
           + cfg.kp_com * (mpc_out.com_pos - com_pos) - meas.com_bias_acc)
    return meas.com_jac, acc, cfg.w_com


def _level_yaw_task(rot, angvel, jac, bias_acc, feet: FootTargets, kp, kd, weight) -> Task:
    """Angular rows (3) of a body held level (roll = pitch = 0) with the mean yaw of the
    feet's targets (the reference ID's torso and base orientation tasks)."""
    yaw = 0.5 * (feet.yaw[0] + feet.yaw[1])
    yaw_rate = 0.5 * (feet.yaw_rate[0] + feet.yaw_rate[1])
    yaw_acc = 0.5 * (feet.yaw_acc[0] + feet.yaw_acc[1])
    ez = jnp.array([0.0, 0.0, 1.0])
    acc = (ez * yaw_acc + kd * (ez * yaw_rate - angvel)
           + kp * rotation_error(geometry.yaw_rotation(yaw, 3), rot) - bias_acc)
    return jac, acc, weight


def torso_task(meas: Measurement, feet: FootTargets, cfg: ControllerConfig) -> Task:
    """Torso orientation (3 rows): level, yaw = mean of the feet."""
    return _level_yaw_task(meas.torso_rot, meas.torso_angvel, meas.torso_jac, meas.torso_bias_acc,
                           feet, cfg.kp_torso, cfg.kd_torso, cfg.w_torso)


def base_task(meas: Measurement, feet: FootTargets, cfg: ControllerConfig) -> Task:
    """Floating-base (pelvis) orientation (3 rows): level, yaw = mean of the feet."""
    return _level_yaw_task(meas.base_rot, meas.base_angvel, meas.base_jac, meas.base_bias_acc,
                           feet, cfg.kp_base, cfg.kd_base, cfg.w_base)


def posture_task(robot: Robot, qpos: jax.Array, qvel: jax.Array, cfg: ControllerConfig) -> Task:
    """Redundant joints (robot.posture_dofs, one row each) back to the initial posture:
    the joints the sole, CoM, torso and base tasks leave undetermined."""
    dofs = robot.posture_dofs
    qpos_adr = robot.mj_model.jnt_qposadr[robot.mj_model.dof_jntid[dofs]]
    q_init = jnp.asarray(robot.init_qpos[qpos_adr], jnp.float32)
    sel = jnp.asarray(np.eye(robot.nv, dtype=np.float32)[dofs])
    acc = cfg.kp_posture * (q_init - qpos[qpos_adr]) - cfg.kd_posture * qvel[dofs]
    return sel, acc, cfg.w_posture


def stack_tasks(tasks) -> tuple[jax.Array, jax.Array, jax.Array]:
    """A list of (J, a, w) -> stacked task_jac (T, nv), task_acc (T,), task_weight (T,)
    (the scalar weight of each task repeated over its rows, float32)."""
    jacs = [jac for jac, _, _ in tasks]
    accs = [acc for _, acc, _ in tasks]
    weights = [jnp.full(acc.shape, weight, jnp.float32) for _, acc, weight in tasks]
    return jnp.concatenate(jacs), jnp.concatenate(accs), jnp.concatenate(weights)


def _sole_frame(sole_rot: jax.Array) -> jax.Array:
    """(2, 6, 6) block-diag(R^T, R^T): world [lin; ang] rows -> sole-frame rows."""
    rt = jnp.swapaxes(sole_rot, -1, -2)
    zero = jnp.zeros_like(rt)
    return jnp.concatenate([jnp.concatenate([rt, zero], -1), jnp.concatenate([zero, rt], -1)], -2)


def contact_terms(meas: Measurement, timing: StepTiming) -> tuple[jax.Array, jax.Array]:
    """contact_jac (2, 6, nv) sole-frame [R^T Jp; R^T Jr], contact_active (2,) {0., 1.}.

    Sole-frame rows make the cone constraints constant (cone_matrix); a foot is in
    contact in double support and when it is the support foot of single support.
    """
    left_active = jnp.where(timing.single_support, timing.support_left, True)
    right_active = jnp.where(timing.single_support, ~timing.support_left, True)
    contact_active = jnp.stack([left_active, right_active]).astype(jnp.float32)
    contact_jac = jnp.einsum("fij,fjn->fin", _sole_frame(meas.sole_rot), meas.sole_jac,
                             precision=_HI)
    return contact_jac, contact_active


def make_problem(robot: Robot, cfg: ControllerConfig, meas: Measurement, bias: jax.Array,
                 com_state: jax.Array, mpc_out: IsmpcOutput, feet: FootTargets,
                 timing: StepTiming, qpos: jax.Array, qvel: jax.Array) -> IdProblem:
    """The ID QP of one robot at one tick, from its measured state and the references.

    bias: (nv,) the bias forces the ID compensates (meas.bias, or the gravity-aware one
    of controller.gravity_aware_bias); com_state: the filtered CoM state (com_task).
    The task order fixes the row order of task_jac: left sole, right sole, CoM, torso,
    base, posture.
    """
    tasks = [foot_task(meas, feet, 0, cfg), foot_task(meas, feet, 1, cfg),
             com_task(meas, com_state, mpc_out, cfg), torso_task(meas, feet, cfg),
             base_task(meas, feet, cfg), posture_task(robot, qpos, qvel, cfg)]
    task_jac, task_acc, task_weight = stack_tasks(tasks)
    contact_jac, contact_active = contact_terms(meas, timing)
    return IdProblem(mass_matrix=meas.mass_matrix, bias=bias, task_jac=task_jac,
                     task_acc=task_acc, task_weight=task_weight, contact_jac=contact_jac,
                     contact_active=contact_active)


# --- the ID QP's solve: reduction to a cone projection (ipqp), polish, back-substitution.


def _kernels(cfg: ControllerConfig) -> DenseKernels:
    """cfg.id_linalg: "auto" (library on GPU/TPU, jnp on CPU), "jnp" or "library"."""
    return dense_kernels(cfg.id_linalg, what="ControllerConfig.id_linalg")


def _polish(a_n, qmat, zs, active, mu: float, d: float, la: DenseKernels):
    """Exact solve on the active set identified by the IPM, with its dual check.

    a_n (16, 12) unit cone rows in z, qmat (12, 12) (w = Q z), zs (12,), active (16,) bool.
    Returns z (12,), lambda (16,) and dual_ok(tol_abs, tol_rel) -> bool (multipliers of
    loaded feet >= -tol_abs; unloaded feet: the dual-cone margin >= -tol_rel * |nu|_1).

    With f_z > 0 a foot has at most 4 active rows, all independent; an opposite pair
    (e.g. m_x <= d f_z and -m_x <= d f_z) active at once means the foot is unloaded
    (f_z = 0: all 8 rows active but spanning only 5 dimensions, multipliers
    non-unique). Such a foot's 8 rows are replaced by the 5 independent equalities
    f_x = f_y = f_z = m_x = m_y = 0, and its dual feasibility becomes membership of their
    multiplier nu (w units) in the dual of the friction/CoP cone, whose extreme rays are
    (+-mu, +-mu, 1, +-d, +-d): nu_fz >= mu (|nu_fx| + |nu_fy|) + d (|nu_mx| + |nu_my|).
    """
    dtype = a_n.dtype
    act8 = active.reshape(2, 4, 2)
    unloaded = jnp.any(act8[..., 0] & act8[..., 1], axis=-1)  # (2,)
    # rows of Q for (f_x, f_y, f_z, m_x, m_y) of each foot, unit-normalised, padded to 8
    q5 = qmat.reshape(2, 6, -1)[:, :5]
    n5 = safe_norm(q5, keepdims=True)
    eq = jnp.concatenate([q5 / n5, jnp.zeros((2, 3, qmat.shape[1]), dtype)], axis=1)
    rows = jnp.where(unloaded[:, None, None], eq, a_n.reshape(2, 8, -1)).reshape(16, -1)
    eq_mask = jnp.asarray([True] * 5 + [False] * 3)
    mask = jnp.where(unloaded[:, None], eq_mask[None, :], active.reshape(2, 8)).reshape(16)
    z, lam = ipqp.active_set_solve(rows, zs, mask, la)

    def dual_ok(tol_abs, tol_rel):
        lam2 = lam.reshape(2, 8)
        loaded_ok = jnp.all(lam2 >= -tol_abs, axis=1)
        nu = lam2[:, :5] / n5[..., 0]  # multipliers of the w-space equalities
        margin = nu[:, 2] - mu * (jnp.abs(nu[:, 0]) + jnp.abs(nu[:, 1])) \
            - d * (jnp.abs(nu[:, 3]) + jnp.abs(nu[:, 4]))
        unloaded_ok = margin >= -tol_rel * jnp.sum(jnp.abs(nu), axis=1)
        return jnp.all(jnp.where(unloaded, unloaded_ok, loaded_ok))

    return z, lam, dual_ok


def _clip_to_cone(w, mu: float, d: float):
    """Clip (2, 6) sole wrenches into f_z >= 0, |m_x|, |m_y| <= d f_z, |f_x|, |f_y| <= mu f_z."""
    fz = jnp.maximum(w[:, 2], 0.0)
    fxy = jnp.clip(w[:, 0:2], -mu * fz[:, None], mu * fz[:, None])
    mxy = jnp.clip(w[:, 3:5], -d * fz[:, None], d * fz[:, None])
    return jnp.concatenate([fxy, fz[:, None], mxy, w[:, 5:6]], axis=1)


def _qdd_elimination(problem: IdProblem, la: DenseKernels):
    """Steps 1-2: qdd by equality-constrained least squares, affine in r = B w - bias_b.

    Returns (xu, ru, rs, gq): the unconstrained qdd xu, ru = M_b xu, the Cholesky factor
    rs of S_b = M_b H^{-1} M_b^T and gq = H^{-1} M_b^T Rs^{-T}, so that
    qdd = xu + gq Rs^{-1} (r - ru).
    """
    mass = problem.mass_matrix
    # H = J^T W J, g = J^T W a formed without sqrt(W): a zero weight (a task switched
    # off) must not give an infinite derivative.
    wj = problem.task_weight[:, None] * problem.task_jac
    h = mm(wj.T, problem.task_jac)
    h = 0.5 * (h + h.T)
    lh = la.chol(h)
    mb = mass[:N_BASE]
    e = la.solve_lower(lh, mb.T)  # (nv, 6) = Lh^{-1} M_b^T
    s_b = mm(e.T, e)  # M_b H^{-1} M_b^T, formed as E^T E: symmetric PSD by construction
    rs = la.chol(s_b)
    xu = la.cho_solve(lh, mm(wj.T, problem.task_acc))  # unconstrained qdd
    ru = mm(mb, xu)
    # qdd = xu + gq @ Rs^{-1} (r - ru), gq = H^{-1} M_b^T Rs^{-T}
    gq = la.solve_lower_t(lh, la.solve_lower(rs, e.T).T)
    return xu, ru, rs, gq


def _wrench_coordinates(problem: IdProblem, rs, ru, eps, la: DenseKernels):
    """Step 3: wrench coordinates w = Q z, range(B^T) / null(B), swing foot masked.

    Returns (act, jc, bm, zstar, qmat): act (2,) {0, 1} active feet, jc the masked
    contact Jacobians, bm = B (6, 12), z* (12,) the unconstrained minimiser in z and
    Q (12, 12).
    """
    dtype = problem.mass_matrix.dtype
    eye6 = jnp.eye(N_BASE, dtype=dtype)
    zero6 = jnp.zeros((N_BASE, N_BASE), dtype)
    act = (problem.contact_active > 0.5).astype(dtype)  # {0, 1}: a foot is in or out
    jc = problem.contact_jac * act[:, None, None]
    b_l, b_r = jc[0, :, :N_BASE].T, jc[1, :, :N_BASE].T  # (6, 6) sole wrench -> base force
    bm = jnp.concatenate([b_l, b_r], axis=1)  # (6, 12)
    n_act = act[0] + act[1]
    flight = n_act < 0.5
    double = n_act > 1.5
    lb = la.chol(mm(bm, bm.T) + jnp.where(flight, 1.0, 0.0) * eye6)
    v1 = la.solve_lower(lb, bm).T  # (12, 6) = B^T Lb^{-T}; swing rows exactly 0
    # Double support: null(B) = span [I; -T], T = B_r^{-1} B_l, orthonormalised.
    # T = B_r^{-1} B_l by normal equations: B_r is a wrench transform (rotations and a
    # ~0.8 m lever arm), cond ~2, so squaring it costs nothing in float32.
    b_r_safe = jnp.where(double, b_r, eye6)
    t = la.cho_solve(la.chol(mm(b_r_safe.T, b_r_safe)), mm(b_r_safe.T, b_l))
    l2 = la.chol(eye6 + mm(t.T, t))
    v2_ds = la.solve_lower(l2, jnp.concatenate([eye6, -t], axis=0).T).T
    # Single support: null(B) = the swing foot's coordinates, exactly.
    v2_ss = jnp.where(act[0] > 0.5,
                      jnp.concatenate([zero6, eye6], axis=0),
                      jnp.concatenate([eye6, zero6], axis=0))
    v2 = jnp.where(double, v2_ds, v2_ss)

    f = la.solve_lower(rs, mm(bm, v1))  # (6, 6)
    hvec = la.solve_lower(rs, problem.bias[:N_BASE] + ru)
    l11 = la.chol(mm(f.T, f) + eps * eye6)
    z1s = la.solve_lower(l11, mm(f.T, hvec))
    zstar = jnp.concatenate([z1s, jnp.zeros((N_BASE,), dtype)])
    q1 = la.solve_lower(l11, v1.T).T  # V1 L11^{-T}
    qmat = jnp.concatenate([q1, v2 / jnp.sqrt(eps)], axis=1)  # (12, 12): w = Q z
    return act, jc, bm, zstar, qmat


def _cone_rows(act, qmat, zstar, cfg: ControllerConfig):
    """Cone rows in z, unit-normalised; rows of an inactive foot are 0 z >= -1.

    Returns (cone (8, 6), row_on (16,), a_n (16, 12), b_n (16,), zs (12,), scale ()):
    the projection QP min ||z - zs||^2 s.t. a_n z >= b_n, at z* / scale.
    """
    dtype = act.dtype  # the problem's dtype (act is cast to it)
    cone = cone_matrix(cfg.mu, cfg.foot_size, dtype)
    cc = jnp.zeros((2 * N_CONE, 12), dtype)
    cc = cc.at[:N_CONE, :6].set(cone).at[N_CONE:, 6:].set(cone)
    row_on = jnp.repeat(act, N_CONE)
    a_z = mm(cc, qmat) * row_on[:, None]
    a_n = a_z / safe_norm(a_z, keepdims=True)
    b_n = row_on - 1.0
    # Scale so the slacks of z* (and hence the multipliers) are O(1): in double support
    # the rows are dominated by the internal-force block z2 (1/sqrt(eps) in Q), so
    # |A z*| << |z*| and scaling by |z*| would leave eps-level multipliers.
    scale = safe_norm(mm(a_n, zstar)) + jnp.finfo(dtype).eps * safe_norm(zstar)
    zs = zstar / scale
    return cone, row_on, a_n, b_n, zs, scale


def _solve_wrench_qp(a_n, b_n, zs, qmat, row_on, cfg: ControllerConfig, la: DenseKernels):
    """Step 4: IPM (no gradient) -> active set -> exact solve (carries the gradient).

    Returns (z_sol, comp, res, polished, ipm_converged): the accepted z (value of the
    polished solve if accepted, else the IPM iterate; gradient of the polished solve),
    its complementarity, the IPM residual and the two acceptance flags.
    """
    z_ipm, s_ipm, l_ipm, res = ipqp.ipm(jax.lax.stop_gradient(a_n), jax.lax.stop_gradient(b_n),
                                        jax.lax.stop_gradient(zs), cfg.id_ipm_iters, la)
    active = (l_ipm > s_ipm) & (row_on > 0.5)
    # Primal-dual active-set corrections (no gradient): in float32 the IPM can leave a
    # weakly inactive row marked active with a small negative multiplier; re-deriving
    # the set from the exact solve (active iff lambda > slack, the IPM's own rule)
    # drops it. An unloaded foot (opposite pair active) keeps its set.
    sg = jax.lax.stop_gradient
    for _ in range(cfg.id_polish_iters - 1):
        z_k, l_k, _ = _polish(sg(a_n), sg(qmat), sg(zs), active, cfg.mu, 0.5 * cfg.foot_size, la)
        slack_k = mm(sg(a_n), z_k) - sg(b_n)
        act8 = active.reshape(2, 4, 2)
        unloaded = jnp.repeat(jnp.any(act8[..., 0] & act8[..., 1], axis=-1), N_CONE)
        active = jnp.where(unloaded, active, (l_k > slack_k) & (row_on > 0.5))
    # Acceptance tolerances are relative to the multiplier size: nearly parallel active
    # rows (the two feet's CoP rows seen through the internal-force coordinates) give
    # multipliers ~1e2 at unit slack scale, and float32 rounding in the solve scales
    # with them.
    z_pol, l_pol, dual_ok = _polish(a_n, qmat, zs, active, cfg.mu, 0.5 * cfg.foot_size, la)
    slack_pol = mm(a_n, z_pol) - b_n
    tol_pol = cfg.id_tol * (1.0 + jnp.max(jnp.abs(l_pol)))
    polished = (jnp.all(slack_pol >= -tol_pol) & dual_ok(tol_pol, cfg.id_tol)
                & jnp.all(jnp.isfinite(z_pol)))
    z_val = jnp.where(polished, z_pol, z_ipm)
    z_sol = z_pol + jax.lax.stop_gradient(z_val - z_pol)
    comp = jnp.where(polished, jnp.max(jnp.abs(l_pol * slack_pol)), jnp.max(l_ipm * s_ipm))
    # Fallback acceptance is absolute: the IPM iterate's torque error follows its
    # complementarity (measured: <= ~0.3 N*m at 1e-4, 1-4 N*m at 1e-3).
    ipm_converged = (res <= cfg.id_ipm_tol) & (jnp.max(l_ipm * s_ipm) <= cfg.id_ipm_tol)
    return z_sol, comp, res, polished, ipm_converged


def solve_id(problem: IdProblem, cfg: ControllerConfig) -> IdSolution:
    """Solve one ID QP (vmap for a batch). Differentiable w.r.t. every problem field.

    Cost per robot (defaults, counted): ~0.3 Mflop = task Hessian J^T W J 56k + rest of
    the qdd elimination 27k + wrench coordinates 20k + 12 interior-point iterations
    12.5k each (a 16x16 Gauss-Jordan inverse is 8k of it) + 2 active-set solves 17k each.
    Fixed: no data-dependent control flow.
    """
    la = _kernels(cfg)
    mass, bias = problem.mass_matrix, problem.bias
    dtype = mass.dtype
    nv = mass.shape[-1]
    eps = jnp.asarray(cfg.wrench_reg, dtype)

    xu, ru, rs, gq = _qdd_elimination(problem, la)
    act, jc, bm, zstar, qmat = _wrench_coordinates(problem, rs, ru, eps, la)
    cone, row_on, a_n, b_n, zs, scale = _cone_rows(act, qmat, zstar, cfg)
    z_sol, comp, res, polished, ipm_converged = _solve_wrench_qp(a_n, b_n, zs, qmat, row_on, cfg, la)

    w_qp = mm(qmat, scale * z_sol).reshape(2, 6) * act[:, None]
    # Feasibility clean-up: rounding in w = Q z (Q carries 1/sqrt(eps)) leaves the cone
    # rows satisfied only to ~1e-6 of the internal-force size, which is a large fraction
    # of a lightly loaded foot's f_z. Clipping to the (box-shaped, given f_z) cone moves
    # w by that rounding amount only, and qdd and tau below are recomputed from the
    # clipped w, so the dynamics stay exact. On active constraints the clip's derivative
    # is the linearised constraint, as the active-set solve's is.
    w = _clip_to_cone(w_qp, cfg.mu, 0.5 * cfg.foot_size)

    # --- back-substitute qdd and tau.
    r = mm(bm, w.reshape(12)) - bias[:N_BASE]
    qdd = xu + mm(gq, la.solve_lower(rs, r - ru))
    tau_full = mm(mass, qdd) + bias - mm(jc.reshape(12, nv).T, w.reshape(12))
    tau = tau_full[N_BASE:]

    # --- status (cone violation of the QP solution before the clean-up clip, relative to
    # the total normal force: a lightly loaded foot's rounding is judged at body scale)
    viol = -jnp.einsum("rk,fk->fr", cone, w_qp, precision=_HI)  # (2, 8)
    load = jnp.sum(jnp.abs(w_qp[:, 2])) + 1e-9
    rel = jnp.maximum(viol, 0.0) / (cone[:, 2][None, :] * load)
    cone_violation = jnp.max(rel * act[:, None])
    finite = jnp.all(jnp.isfinite(tau)) & jnp.all(jnp.isfinite(w))
    ok = finite & (polished | ipm_converged)
    return IdSolution(tau=tau, qdd=qdd, wrench=w, cone_violation=cone_violation,
                      complementarity=comp, ipm_residual=res, polished=polished, ok=ok)
