"""Float64 reference for the whole-body ID QP: problem builder from C MuJoCo + exact solver.

`make_problems` builds ID problems (the fields of `hrp4_mjx.control.wbc.IdProblem`, stacked over
states, float64 numpy) for HRP-4 states near the walking posture, from C MuJoCo
(mj_forward, mj_fullM, qfrc_bias, mj_jacSite, mj_jacBody, mj_jacBodyCom).

`solve_oracle` solves the reference QP exactly with quadprog (Goldfarb-Idnani active-set
dual method, exact up to float64 rounding):

    min_{qdd, tau, w}  sum_i weight_i (J_i qdd - a_i)^2 + eps ||w||^2
    s.t.  M qdd + bias = S^T tau + Jc^T w,        (30 rows)
          per active foot, in the sole frame:  |m_x|, |m_y| <= d f_z,  |f_x|, |f_y| <= mu f_z.

tau appears in no cost or inequality row and the 24 actuated dynamics rows fix it given
(qdd, w), so it is eliminated *exactly*: the oracle solves over x = (qdd, w) (42
variables) with the 6 base rows as equalities and the 16 cone rows as inequalities, then
tau = (M qdd + bias - Jc^T w)[6:]. A swing foot's contact Jacobian is zeroed and its cone
rows dropped; its eps term is kept (so its wrench is exactly 0). The wrench variables are
rescaled by 1/sqrt(eps) inside the solve so that quadprog's Hessian is O(1)-conditioned
in both blocks; the KKT residuals of every solution are returned so tests can assert the
oracle is tight.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np
import quadprog

SCENE_XML = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "mjcf", "scene.xml")

# Initial walking posture (deg), as in the reference controller.
INITIAL_POSTURE_DEG = {
    "R_HIP_R": -3.0, "L_HIP_R": 3.0,
    "R_HIP_P": -25.0, "L_HIP_P": -25.0,
    "R_KNEE_P": 50.0, "L_KNEE_P": 50.0,
    "R_ANKLE_P": -25.0, "L_ANKLE_P": -25.0,
    "R_ANKLE_R": 3.0, "L_ANKLE_R": -3.0,
    "R_SHOULDER_P": 4.0, "L_SHOULDER_P": 4.0,
    "R_SHOULDER_R": -8.0, "L_SHOULDER_R": 8.0,
    "R_ELBOW_P": -25.0, "L_ELBOW_P": -25.0,
}
POSTURE_JOINTS = ("NECK_Y", "NECK_P", "R_SHOULDER_P", "R_SHOULDER_R", "R_SHOULDER_Y",
                  "R_ELBOW_P", "L_SHOULDER_P", "L_SHOULDER_R", "L_SHOULDER_Y", "L_ELBOW_P")
SOLE_SITES = ("l_sole", "r_sole")  # contact order: [left, right]
TASK_WEIGHTS = dict(feet=1.0, com=1.0, torso=1.0, base=1.0, posture=1e-2)


def load_model() -> mujoco.MjModel:
    return mujoco.MjModel.from_xml_path(SCENE_XML)


def initial_qpos(model: mujoco.MjModel) -> np.ndarray:
    """(nq,) initial posture with the sole midpoint at the origin and the soles at z = 0."""
    data = mujoco.MjData(model)
    qpos = model.qpos0.copy()
    qpos[:3] = 0.0
    qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
    for name, deg in INITIAL_POSTURE_DEG.items():
        qpos[model.jnt_qposadr[model.joint(name).id]] = np.deg2rad(deg)
    data.qpos[:] = qpos
    mujoco.mj_kinematics(model, data)
    soles = np.stack([data.site(s).xpos for s in SOLE_SITES])
    qpos[:2] -= soles[:, :2].mean(axis=0)
    qpos[2] -= soles[:, 2].min()
    return qpos


def _quat_small(rng, max_rad):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = rng.uniform(-max_rad, max_rad)
    return np.concatenate([[np.cos(ang / 2)], np.sin(ang / 2) * axis])


def build_problem(model, data, task_acc_parts, active):
    """ID problem (dict of float64 arrays) at the state in `data` (mj_forward is called).

    task_acc_parts: dict feet (2, 6) [left, right] (lin, ang), com (3,), torso (3,),
    base (3,), posture (10,). active: (2,) {0, 1} [left, right].
    """
    nv = model.nv
    mujoco.mj_forward(model, data)
    mass = np.zeros((nv, nv))
    mujoco.mj_fullM(model, data, mass)
    rows, acc, weight = [], [], []
    contact_jac = np.zeros((2, 6, nv))
    for k, site in enumerate(SOLE_SITES):
        jp, jr = np.zeros((3, nv)), np.zeros((3, nv))
        sid = model.site(site).id
        mujoco.mj_jacSite(model, data, jp, jr, sid)
        rot = data.site_xmat[sid].reshape(3, 3)
        contact_jac[k] = np.concatenate([rot.T @ jp, rot.T @ jr])
        rows.append(np.concatenate([jp, jr]))
        acc.append(task_acc_parts["feet"][k])
        weight.append(np.full(6, TASK_WEIGHTS["feet"]))
    jcom = np.zeros((3, nv))
    for b in range(1, model.nbody):
        jp = np.zeros((3, nv))
        mujoco.mj_jacBodyCom(model, data, jp, None, b)
        jcom += model.body_mass[b] * jp
    jcom /= model.body_mass[1:].sum()
    rows.append(jcom)
    acc.append(task_acc_parts["com"])
    weight.append(np.full(3, TASK_WEIGHTS["com"]))
    for name in ("torso", "base"):
        jr = np.zeros((3, nv))
        mujoco.mj_jacBody(model, data, None, jr, model.body(name).id)
        rows.append(jr)
        acc.append(task_acc_parts[name])
        weight.append(np.full(3, TASK_WEIGHTS[name]))
    sel = np.zeros((len(POSTURE_JOINTS), nv))
    for i, name in enumerate(POSTURE_JOINTS):
        sel[i, model.jnt_dofadr[model.joint(name).id]] = 1.0
    rows.append(sel)
    acc.append(task_acc_parts["posture"])
    weight.append(np.full(len(POSTURE_JOINTS), TASK_WEIGHTS["posture"]))
    return dict(
        mass_matrix=mass,
        bias=data.qfrc_bias.copy(),
        task_jac=np.concatenate(rows),
        task_acc=np.concatenate(acc),
        task_weight=np.concatenate(weight),
        contact_jac=contact_jac,
        contact_active=np.asarray(active, dtype=np.float64),
    )


def _rot_log(r: np.ndarray) -> np.ndarray:
    """Axis-angle vector of a rotation matrix (small/medium angles)."""
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, r.reshape(9))
    vel = np.zeros(3)
    mujoco.mju_quat2Vel(vel, quat, 1.0)
    return vel


def _euler_zyx(yaw, pitch, roll):
    cz, sz, cy, sy, cx, sx = (np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch),
                              np.cos(roll), np.sin(roll))
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    return rz @ ry @ rx


def _leg_ik(model, data, qpos, targets, iters=50):
    """Solve the 12 leg joints so both soles reach targets [(pos, rot)] (base fixed)."""
    legs = np.arange(6, 18)  # dofs of the two legs (qpos index = dof + 1)
    for _ in range(iters):
        data.qpos[:] = qpos
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        err, jac = [], []
        for site, (pos, rot) in zip(SOLE_SITES, targets, strict=True):
            sid = model.site(site).id
            jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
            mujoco.mj_jacSite(model, data, jp, jr, sid)
            err += [pos - data.site_xpos[sid], _rot_log(rot @ data.site_xmat[sid].reshape(3, 3).T)]
            jac += [jp[:, legs], jr[:, legs]]
        err = np.concatenate(err)
        qpos[legs + 1] += np.linalg.solve(np.concatenate(jac), err)
        if np.abs(err).max() < 1e-12:
            break
    return qpos, np.abs(err).max()


def make_problems(n: int, seed: int = 0, model: mujoco.MjModel | None = None,
                  flat_contacts: bool = True, acc_scale: float = 1.0):
    """n random ID problems near the walking posture, stacked (leading axis n), float64.

    Modes cycle double support, left support (right swing), double, right support, so
    half the states are double and half single support. The base is displaced by
    U(+-2 cm) (x, y), U(+-1 cm) (z) and rotated by up to 3 deg; the upper-body joints
    are perturbed by N(0, 3 deg). With flat_contacts (default, as in a walk) the leg
    joints are then solved by IK so every support sole lies flat on the floor (z = 0) at
    its nominal place moved by U(+-5 cm) (x), U(+-1 cm) (y), U(+-0.05 rad) (yaw), and a
    swing sole sits U(1, 4 cm) up, U(+-10 cm) forward, tilted by U(+-0.05 rad); the
    velocity N(0, 0.3) rad/s (joints, base angular), N(0, 0.15) m/s (base linear) is
    projected so the support soles do not move. Without flat_contacts the leg joints are
    perturbed by N(0, 3 deg) too (soles tilted several degrees from each other: harder,
    less realistic double-support problems) and the velocity is not projected.
    Task accelerations: CoM U(+-1) m/s^2 in x, y and U(+-0.3) in z; swing foot U(+-2)
    m/s^2 linear and U(+-1) rad/s^2 angular; support feet U(+-0.05) / U(+-0.1); torso
    and base angular U(+-0.5) rad/s^2; posture U(+-2) rad/s^2; all times acc_scale
    (e.g. 4 for push-recovery-like demands that saturate the CoP and unload feet).
    """
    model = load_model() if model is None else model
    data = mujoco.MjData(model)
    rng = np.random.default_rng(seed)
    q0 = initial_qpos(model)
    data.qpos[:] = q0
    mujoco.mj_kinematics(model, data)
    sole0 = [data.site(s).xpos.copy() for s in SOLE_SITES]
    modes = [(1, 1), (1, 0), (1, 1), (0, 1)]
    probs = []
    for i in range(n):
        active = np.asarray(modes[i % 4], dtype=np.float64)
        qpos = q0.copy()
        qpos[0:2] += rng.uniform(-0.02, 0.02, 2)
        qpos[2] += rng.uniform(-0.01, 0.01)
        qpos[3:7] = _quat_small(rng, np.deg2rad(3.0))
        first = 7 if not flat_contacts else 19  # qpos index of the first perturbed joint
        qpos[first:] += np.deg2rad(3.0) * rng.normal(size=model.nq - first)
        if flat_contacts:
            targets = []
            for k in range(2):
                if active[k]:
                    pos = sole0[k] + np.array([rng.uniform(-0.05, 0.05), rng.uniform(-0.01, 0.01), 0.0])
                    rot = _euler_zyx(rng.uniform(-0.05, 0.05), 0.0, 0.0)
                else:
                    pos = sole0[k] + np.array([rng.uniform(-0.1, 0.1), 0.0, rng.uniform(0.01, 0.04)])
                    rot = _euler_zyx(*rng.uniform(-0.05, 0.05, 3))
                targets.append((pos, rot))
            qpos, ik_err = _leg_ik(model, data, qpos, targets)
            if ik_err > 1e-9:
                raise RuntimeError(f"leg IK did not converge ({ik_err:.2e})")
        lo, hi = model.jnt_range[1:, 0], model.jnt_range[1:, 1]
        if np.any(qpos[7:] < lo) or np.any(qpos[7:] > hi):
            raise RuntimeError("sampled state is outside the joint ranges")
        qvel = 0.3 * rng.normal(size=model.nv)
        qvel[:3] = 0.15 * rng.normal(size=3)
        data.qpos[:] = qpos
        if flat_contacts:
            mujoco.mj_kinematics(model, data)
            mujoco.mj_comPos(model, data)
            jc = []
            for k, site in enumerate(SOLE_SITES):
                if active[k]:
                    jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
                    mujoco.mj_jacSite(model, data, jp, jr, model.site(site).id)
                    jc += [jp, jr]
            jc = np.concatenate(jc)
            qvel -= np.linalg.pinv(jc) @ (jc @ qvel)
        data.qvel[:] = qvel
        feet = np.zeros((2, 6))
        for k in range(2):
            if active[k]:
                feet[k, :3] = rng.uniform(-0.05, 0.05, 3)
                feet[k, 3:] = rng.uniform(-0.1, 0.1, 3)
            else:
                feet[k, :3] = rng.uniform(-2.0, 2.0, 3)
                feet[k, 3:] = rng.uniform(-1.0, 1.0, 3)
        parts = dict(
            feet=feet,
            com=np.concatenate([rng.uniform(-1.0, 1.0, 2), rng.uniform(-0.3, 0.3, 1)]),
            torso=rng.uniform(-0.5, 0.5, 3),
            base=rng.uniform(-0.5, 0.5, 3),
            posture=rng.uniform(-2.0, 2.0, len(POSTURE_JOINTS)),
        )
        parts = {k: acc_scale * v for k, v in parts.items()}
        probs.append(build_problem(model, data, parts, active))
    return {k: np.stack([p[k] for p in probs]) for k in probs[0]}


def cone_matrix(mu: float, d: float) -> np.ndarray:
    """(8, 6) rows c with c . w >= 0 <=> CoP and friction-pyramid bounds, w sole-frame."""
    c = np.zeros((8, 6))
    # w = [fx, fy, fz, mx, my, mz]
    for k, (i, s) in enumerate([(3, 1), (3, -1), (4, 1), (4, -1)]):
        c[k, 2], c[k, i] = d, -s
    for k, (i, s) in enumerate([(0, 1), (0, -1), (1, 1), (1, -1)]):
        c[4 + k, 2], c[4 + k, i] = mu, -s
    return c


def solve_oracle(p: dict, mu: float, foot_size: float, eps: float):
    """Exact solution of one reference ID QP (float64 quadprog). p: one (unstacked) problem.

    Returns dict tau (nv-6,), qdd (nv,), wrench (2, 6), kkt (max KKT residual, in the
    scaled variables: stationarity, equality, inequality and complementarity).
    """
    nv = p["mass_matrix"].shape[0]
    act = p["contact_active"] > 0.5
    jc = p["contact_jac"] * act[:, None, None]
    jct = jc.reshape(12, nv).T  # (nv, 12): generalized force of the stacked sole wrenches
    sw = 1.0 / np.sqrt(eps)  # w = sw * u; eps ||w||^2 = ||u||^2
    aw = np.sqrt(p["task_weight"])[:, None] * p["task_jac"]
    bw = np.sqrt(p["task_weight"]) * p["task_acc"]
    n = nv + 12
    g = np.zeros((n, n))
    g[:nv, :nv] = 2.0 * aw.T @ aw
    g[nv:, nv:] = 2.0 * np.eye(12)
    a = np.zeros(n)
    a[:nv] = 2.0 * aw.T @ bw
    # equalities: M_b qdd - Jc_b^T w = -bias_b
    ceq = np.concatenate([p["mass_matrix"][:6], -sw * jct[:6]], axis=1)  # (6, n)
    beq = -p["bias"][:6]
    cone = cone_matrix(mu, foot_size / 2)
    cin, bin_ = [], []
    for k in range(2):
        if act[k]:
            row = np.zeros((8, n))
            row[:, nv + 6 * k: nv + 6 * k + 6] = sw * cone
            cin.append(row)
            bin_.append(np.zeros(8))
    cmat = np.concatenate([ceq] + cin)
    bvec = np.concatenate([beq] + bin_)
    x, _, _, _, lag, _ = quadprog.solve_qp(g, a, cmat.T, bvec, meq=6)
    qdd, w = x[:nv], sw * x[nv:]
    # KKT residuals (scaled variables)
    stat = g @ x - a - cmat.T @ lag
    slack = cmat @ x - bvec
    kkt = max(np.abs(stat).max() / max(1.0, np.abs(a).max()),
              np.abs(slack[:6]).max() / max(1.0, np.abs(beq).max()),
              max(0.0, -slack[6:].min(initial=0.0)),
              max(0.0, -lag[6:].min(initial=0.0)),
              np.abs(slack[6:] * lag[6:]).max(initial=0.0))
    tau_full = p["mass_matrix"] @ qdd + p["bias"] - jct @ w
    return dict(tau=tau_full[6:], qdd=qdd, wrench=w.reshape(2, 6), kkt=kkt,
                base_residual=np.abs(tau_full[:6]).max())


def solve_oracle_batch(ps: dict, mu: float, foot_size: float, eps: float):
    """solve_oracle over a stacked problem dict; returns stacked results."""
    n = ps["mass_matrix"].shape[0]
    out = [solve_oracle({k: v[i] for k, v in ps.items()}, mu, foot_size, eps) for i in range(n)]
    return {k: np.stack([o[k] for o in out]) for k in out[0]}
