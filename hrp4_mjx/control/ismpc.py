"""IS-MPC: the reference's condensed LIP QP, solved by fixed-iteration ADMM (qp.py).

Per axis a in {x, y, z} (identical matrices for all three), state [c, c_dot, zmp], input
u = zmp_dot, forward Euler at dt:

    c_{k+1}     = c_k + dt c_dot_k
    c_dot_{k+1} = c_dot_k + dt (eta^2 (c_k - zmp_k) + gz)      gz = -g on z, 0 on x, y
    zmp_{k+1}   = zmp_k + dt u_k

Unknowns u_0..u_{N-1}. Cost sum_k u_k^2 + w sum_{k=1..N} (zmp_k - zc_k)^2 (zc = moving
constraint centre, 0 on the vertical axis), ZMP box zc_k -+ foot_size/2 on stages 1..N,
stability constraint c_dot_0 + eta (c_0 - zmp_0) = c_dot_N + eta (c_N - zmp_N).

Condensed: zmp_k = zmp_0 + dt sum_{j<k} u_j, so with L the lower-triangular ones matrix

    P = 2 (I + w dt^2 L'L),   q = 2 w dt L'(zmp_0 - zc),   box rows dt L,
    stability row a_j = e' A^(N-1-j) B  (e = [eta, 1, -eta]),  a'u = b,
    b = e'(I - A^N)(s_0 - s*),  s* = [-gz/eta^2, 0, 0] the resting state (A s* + d = s*).

Writing b about s* folds the gravity drift in without the cancellation of two ~100-sized
terms (vertical axis) in float32; and since [1, 0, 1] is a fixed point of A (shifting c
and zmp together), e'(I - A^N) has equal and opposite c and zmp entries, so b only needs
c - zmp, which keeps it exact far from the origin.

P and A depend on neither state nor plan: the solver is built once and shared by every
robot and tick; the axes under ADMM are solved as one iterate (one GEMM per iteration).

The ADMM iterates in ZMP coordinates (cfg.mpc_admm_coords = "zmp", the default): the
unknowns are the ZMP offsets zeta = dt L u (zeta_k = zmp_{k+1} - zmp_0), in which the box
rows are the identity and the cost is banded,

    P_zeta = (2 / dt^2) D'D + 2 w I   (D = L^-1: first differences),   q_zeta = 2 w (zmp_0 - zc),

and the stability row becomes a~ = D'a / dt. OSQP's iteration (the x-update exact, the
z-update a clip) does not depend on the coordinates of x, only on the rows and their
penalties, so with the penalties of the "input" solver (qp.py's Ruiz-equilibrated rho,
unscaled: rho_i = rho E_i^2 / c) both produce the same iterates. Here the x-update with
the stability equality is one fixed (N, N) matrix S = (I - h a~') K^-1 (K = P_zeta + R,
h = K^-1 a~ / (a~'K^-1 a~)), and the z-prediction A x is x itself: one horizon-square
mat-vec per axis and iteration, against a (2N - 1)-square one in the condensed inputs
(the null-space reduction leaves N - 1 variables and N box rows, fused in one matrix).

The vertical axis only rests: its ZMP (the ground height, zc = 0) moves by rounding
errors, never near its box. Its QP is then the equality-constrained one, solved exactly
(cfg.mpc_vertical = "closed_form", the default) from the KKT system

    u = -P^-1 q - g lam,   g = P^-1 a,   lam = -(b + g'q) / (a'g),

one (N, N) mat-vec per robot instead of the ADMM's iterations on a third row; a box the
ZMP would leave shows up as the primal residual (not_converged), never silently.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hrp4_mjx.control import qp as qp_lib
from hrp4_mjx.control.config import ControllerConfig
from hrp4_mjx.control.linalg import mm


@struct.dataclass
class VerticalSolve:
    """Constant data of the vertical axis' equality-constrained QP (float32)."""

    p_inv: jax.Array  # (N, N) P^-1
    gain_b: jax.Array  # (N,) g / (a'g), g = P^-1 a: u = -P^-1 q + gain_b (b + g'q)
    g: jax.Array  # (N,) P^-1 a
    stab_row: jax.Array  # (N,) a
    stab_mult: jax.Array  # () 1 / (a'g): lam = -(b + g'q) / (a'g)


@struct.dataclass
class ZmpAdmm:
    """Constant data of the ADMM iterated on the ZMP offsets zeta (float32, see above)."""

    step: jax.Array  # (N, N) S' (row-vector form): zeta~ = (R z - y - q_zeta) @ step + h b
    stab_gain: jax.Array  # (N,) h: the stability rhs b's part of zeta~
    rho: jax.Array  # (N,) unscaled penalty R of each box row
    soft_keep: jax.Array | None  # (N,) R / (R + M) of soft box rows; None: a hard box
    stab_row: jax.Array  # (N,) a (u coordinates): residuals and the stability multiplier
    stab_row_sq: jax.Array  # () a'a
    alpha: float = struct.field(pytree_node=False)  # over-relaxation


@struct.dataclass
class IsmpcSolver:
    """Constant IS-MPC data (a pytree; build with `make_ismpc`)."""

    # the ADMM: on the condensed inputs (qp, cfg.mpc_admm_coords = "input") or on the ZMP
    # offsets (zmp); the other is None
    qp: qp_lib.AdmmQP | None
    zmp: ZmpAdmm | None
    stab_coef: jax.Array  # (2,) b = coef[0] (c - c* - zmp) + coef[1] c_dot
    rest_offset: jax.Array  # (3,) c* per axis: -gz/eta^2 (0, 0, h)
    gz: jax.Array  # (3,) [0, 0, -g], m/s^2
    eta: float = struct.field(pytree_node=False)  # 1/s
    dt: float = struct.field(pytree_node=False)  # s
    zmp_weight: float = struct.field(pytree_node=False)
    half_foot: float = struct.field(pytree_node=False)  # m
    horizon: int = struct.field(pytree_node=False)
    # closed-form vertical axis (None: the vertical axis runs through the ADMM)
    vertical: VerticalSolve | None
    iters: int = struct.field(pytree_node=False)
    primal_tol: float = struct.field(pytree_node=False)  # m
    dual_tol: float = struct.field(pytree_node=False)  # m/s


@struct.dataclass
class IsmpcWarmStart:
    """Previous tick's ADMM iterate, unshifted (solve_ismpc shifts it by one stage).

    u (3, N) inputs, m/s; z (3, N + 1) ADMM constraint copy (rows 0..N-1: zmp_k - zmp_0,
    m; row N: the stability row, m/s); y (3, N + 1) multipliers.
    """

    u: jax.Array
    z: jax.Array
    y: jax.Array


@struct.dataclass
class IsmpcOutput:
    """First stage of the IS-MPC solution, rows/entries = axes x, y, z."""

    com_pos: jax.Array  # (3,) predicted CoM at stage 1, m
    com_vel: jax.Array  # (3,) m/s
    com_acc: jax.Array  # (3,) eta^2 (c_1 - zmp_1) + gz, m/s^2
    zmp_pos: jax.Array  # (3,) ZMP at stage 1, m
    zmp_vel: jax.Array  # (3,) u_0, m/s
    u: jax.Array  # (3, N) all inputs, m/s
    zmp_traj: jax.Array  # (3, N) predicted ZMP at stages 1..N, m
    # Solver status (max over the 3 axes, unscaled OSQP residuals). primal: m of ZMP
    # outside its box (the stability equality is enforced exactly, so an infeasible
    # problem shows up here as the box violation needed to stay stable); dual: cost
    # gradient units (m/s). Not converged / inaccurate: see `not_converged`.
    primal_residual: jax.Array  # ()
    dual_residual: jax.Array  # ()


def not_converged(solver: IsmpcSolver, out: IsmpcOutput) -> jax.Array:
    """() bool: the solution is inaccurate or the problem infeasible (the report's IS-MPC
    solver failure): a residual above cfg.mpc_primal_tol / mpc_dual_tol, or non-finite.

    Measured on closed-loop walking states (2.5% eta error, noise, 0.05 m/s pushes) at the
    shipped settings: primal <= 6e-6 m, dual <= 2e-5; with 0.1 m/s pushes, up to the
    tick before the walk becomes infeasible: primal <= 2e-4, dual <= 4e-3. A primal
    residual of 1 mm means the ZMP plan leaves its box by about that much to meet the
    stability constraint (infeasible), or the iterate has not settled (inaccurate).
    """
    res = jnp.stack([out.primal_residual, out.dual_residual])
    return ~jnp.all(jnp.isfinite(res)) | (out.primal_residual > solver.primal_tol) | (
        out.dual_residual > solver.dual_tol)


def _lip_matrices(eta: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    a = np.array([[1.0, dt, 0.0], [dt * eta**2, 1.0, -dt * eta**2], [0.0, 0.0, 1.0]])
    return a, np.array([0.0, 0.0, dt])


def condensed_matrices(cfg: ControllerConfig) -> dict:
    """float64 condensed QP data of one axis (also used by tests).

    Returns dict with P (N, N), box (N, N) = dt L, stab_row (N,), stab_coef (3,)
    = e'(I - A^N) (b = stab_coef @ (s_0 - s*)), cost_lin (N, N) = 2 w dt L' (q = cost_lin
    @ (zmp_0 - zc)), the LIP matrices A (3, 3), B (3,), and the final-state map
    s_N = final_x0 @ s_0 + final_u @ u + gz * final_drift: final_x0 (3, 3) = A^N,
    final_u (3, N) columns A^(N-1-j) B, final_drift (3,) = sum_j A^j [0, dt, 0].
    """
    n, dt, eta, w = cfg.horizon, cfg.dt_s, cfg.eta, cfg.mpc_zmp_weight
    a, b = _lip_matrices(eta, dt)
    ltri = np.tril(np.ones((n, n)))
    e = np.array([eta, 1.0, -eta])
    a_pow = [np.eye(3)]  # A^j, j = 0..N
    for _ in range(n):
        a_pow.append(a @ a_pow[-1])
    final_u = np.stack([a_pow[n - 1 - j] @ b for j in range(n)], axis=1)
    final_drift = sum(a_pow[:n]) @ np.array([0.0, dt, 0.0])
    return dict(P=2.0 * (np.eye(n) + w * dt**2 * ltri.T @ ltri), box=dt * ltri,
                stab_row=e @ final_u, stab_coef=e - e @ a_pow[n], cost_lin=2.0 * w * dt * ltri.T,
                A=a, B=b, final_x0=a_pow[n], final_u=final_u, final_drift=final_drift)


def make_ismpc(cfg: ControllerConfig) -> IsmpcSolver:
    """Builds (numpy float64, once) and stores (float32) the constant IS-MPC data."""
    mats = condensed_matrices(cfg)
    n = cfg.horizon
    coef = mats["stab_coef"]
    if not np.isclose(coef[0], -coef[2], rtol=1e-9, atol=1e-9):
        raise AssertionError("e'(I - A^N) must be translation invariant in (c, zmp)")
    a = np.vstack([mats["box"], mats["stab_row"][None, :]])
    vertical = None
    if cfg.mpc_vertical == "closed_form":
        p_inv = np.linalg.inv(mats["P"])
        g = p_inv @ mats["stab_row"]
        ag = float(mats["stab_row"] @ g)
        f32 = lambda v: jnp.asarray(v, jnp.float32)
        vertical = VerticalSolve(p_inv=f32(p_inv), gain_b=f32(g / ag), g=f32(g),
                                 stab_row=f32(mats["stab_row"]), stab_mult=f32(1.0 / ag))
    qp, zmp = None, None
    if cfg.mpc_admm_coords == "input":
        qp = qp_lib.make_admm_qp(mats["P"], a, eq_rows=(n,), rho=cfg.mpc_admm_rho,
                                 sigma=cfg.mpc_admm_sigma, alpha=cfg.mpc_admm_alpha,
                                 soft_weight=cfg.mpc_box_soft_weight)
    else:
        zmp = _make_zmp_admm(cfg, mats, a)
    return IsmpcSolver(
        qp=qp, zmp=zmp, vertical=vertical, stab_coef=jnp.asarray(coef[:2], jnp.float32),
        rest_offset=jnp.asarray([0.0, 0.0, cfg.g / cfg.eta**2], jnp.float32),
        gz=jnp.asarray([0.0, 0.0, -cfg.g], jnp.float32), eta=float(cfg.eta), dt=float(cfg.dt_s),
        zmp_weight=float(cfg.mpc_zmp_weight), half_foot=0.5 * float(cfg.foot_size), horizon=n,
        iters=int(cfg.mpc_admm_iters), primal_tol=float(cfg.mpc_primal_tol),
        dual_tol=float(cfg.mpc_dual_tol))


def _make_zmp_admm(cfg: ControllerConfig, mats: dict, a: np.ndarray) -> ZmpAdmm:
    """The ZMP-coordinate iteration with the "input" solver's penalties (float64 build).

    The penalties come from the equilibration of the condensed problem (qp.reduced_problem),
    so cfg.mpc_admm_rho means the same in both coordinates. sigma (the proximal term, 1e-6
    on the scaled variables) is left out: K is positive definite without it.
    """
    n, dt, w = cfg.horizon, cfg.dt_s, cfg.mpc_zmp_weight
    red = qp_lib.reduced_problem(mats["P"], a, (n,))
    rho = cfg.mpc_admm_rho * red["e"] ** 2 / red["c"]  # (N,) unscaled, one per box row
    diff = np.eye(n) - np.eye(n, k=-1)  # D = L^-1
    p_zeta = (2.0 / dt**2) * diff.T @ diff + 2.0 * w * np.eye(n)
    stab_zeta = diff.T @ mats["stab_row"] / dt  # a~: a'u = a~'zeta
    k_inv = np.linalg.inv(p_zeta + np.diag(rho))
    g = k_inv @ stab_zeta
    h = g / float(stab_zeta @ g)
    step = (np.eye(n) - np.outer(h, stab_zeta)) @ k_inv  # S
    soft_keep = None
    if cfg.mpc_box_soft_weight is not None:
        soft_keep = rho / (rho + cfg.mpc_box_soft_weight)
    f32 = lambda v: jnp.asarray(v, jnp.float32)
    stab_row = mats["stab_row"]
    return ZmpAdmm(step=f32(step.T), stab_gain=f32(h), rho=f32(rho),
                   soft_keep=None if soft_keep is None else f32(soft_keep), stab_row=f32(stab_row),
                   stab_row_sq=f32(stab_row @ stab_row), alpha=float(cfg.mpc_admm_alpha))


def init_warm_start(solver: IsmpcSolver) -> IsmpcWarmStart:
    """All-zero warm start, (3, N), (3, N + 1), (3, N + 1)."""
    n = solver.horizon
    return IsmpcWarmStart(u=jnp.zeros((3, n), jnp.float32), z=jnp.zeros((3, n + 1), jnp.float32),
                          y=jnp.zeros((3, n + 1), jnp.float32))


def _shift(v: jax.Array) -> jax.Array:
    """Drops stage 0 and repeats the last stage (the receding horizon moves one tick)."""
    return jnp.concatenate([v[:, 1:], v[:, -1:]], axis=1)


def _reverse_cumsum(v: jax.Array) -> jax.Array:
    """L'v along the last axis (L the lower-triangular ones matrix): sum_{j >= k} v_j."""
    return jnp.flip(jnp.cumsum(jnp.flip(v, -1), -1), -1)


def qp_data(solver: IsmpcSolver, x0: jax.Array, zmp_centre: jax.Array):
    """Per-problem QP vectors q (3, N), l (3, N + 1), u (3, N + 1) (float32)."""
    x0 = jnp.asarray(x0, jnp.float32)
    zmp_centre = jnp.asarray(zmp_centre, jnp.float32)
    c0, cd0, z0 = x0[:, 0], x0[:, 1], x0[:, 2]
    dev = z0[:, None] - zmp_centre  # (3, N) zmp_0 - zc_k
    # q = 2 w dt L'(zmp_0 - zc): reverse cumulative sum (exact, no N x N product)
    q = 2.0 * solver.zmp_weight * solver.dt * _reverse_cumsum(dev)
    b = solver.stab_coef[0] * (c0 - solver.rest_offset - z0) + solver.stab_coef[1] * cd0
    lo = jnp.concatenate([-dev - solver.half_foot, b[:, None]], axis=1)
    hi = jnp.concatenate([-dev + solver.half_foot, b[:, None]], axis=1)
    return q, lo, hi


def _solve_vertical(solver: IsmpcSolver, q: jax.Array, lo: jax.Array, hi: jax.Array):
    """The vertical axis' QP without its box (exact: the box is inactive at rest).

    q (N,), lo/hi (N + 1,) as qp_data gives them (row N: the stability rhs b). Returns
    u (N,), the constraint values z = A u (N + 1,), and OSQP-style residuals: primal =
    how far A u leaves [lo, hi] (the box it ignored; the equality holds to rounding),
    dual = ||P u + q + a lam||_inf (rounding: u solves the KKT system).
    """
    v = solver.vertical
    b = lo[-1]
    slack = b + jnp.dot(v.g, q, precision=qp_lib.HIGHEST)
    u = -jnp.matmul(v.p_inv, q, precision=qp_lib.HIGHEST) + v.gain_b * slack
    lam = -v.stab_mult * slack
    lu = jnp.cumsum(u)  # L u
    # A u: box rows dt L u, the stability row a'u
    ax = jnp.concatenate([solver.dt * lu, jnp.dot(v.stab_row, u, precision=qp_lib.HIGHEST)[None]])
    primal = jnp.max(jnp.maximum(jnp.maximum(ax - hi, lo - ax), 0.0))
    # P u = 2 (u + w dt^2 L'L u): cumulative sums, no (N, N) product
    grad = 2.0 * (u + solver.zmp_weight * solver.dt**2 * _reverse_cumsum(lu)) + q + lam * v.stab_row
    return u, ax, primal, jnp.max(jnp.abs(grad))


def _solve_zmp_admm(solver: IsmpcSolver, dev, q, lo, hi, u_warm, y_warm, iters: int):
    """`iters` ADMM iterations on the ZMP offsets of k axes (k, N) at once.

    dev (k, N) zmp_0 - zc; q, lo, hi as qp_data gives them for those axes; u_warm (k, N)
    the shifted inputs and y_warm (k, N + 1) the shifted multipliers of the previous tick.
    Returns (AdmmState in the input solver's terms: x = u (k, N), z (k, N + 1), y (k, N + 1)
    with the stability multiplier in row N), and the max over axes of OSQP's unscaled
    residuals of the condensed problem (so both coordinates report the same status).
    """
    zs, dt = solver.zmp, solver.dt
    b = lo[:, -1]
    lo_box, hi_box = lo[:, :-1], hi[:, :-1]  # the box rows are the identity on zeta
    rho, alpha = zs.rho, zs.alpha
    # the x-update's part that stays fixed over the iterations: -S q_zeta + h b
    fixed = -mm(2.0 * solver.zmp_weight * dev, zs.step) + zs.stab_gain * b[:, None]
    zeta_w = dt * jnp.cumsum(u_warm, axis=-1)  # OSQP's warm start z = A x

    def body(carry, _):
        x, z, y = carry
        x_new = mm(rho * z - y, zs.step) + fixed  # exact x-update on a~'zeta = b
        x = alpha * x_new + (1.0 - alpha) * x
        z_new, y = qp_lib.relaxed_box_step(x_new, z, y, rho, lo_box, hi_box, alpha, zs.soft_keep)  # rows = I
        return (x, z_new, y), None

    (zeta, z, y), _ = jax.lax.scan(body, (zeta_w, zeta_w, y_warm[:, :-1]), None, length=iters)
    u = jnp.diff(zeta, axis=-1, prepend=0.0) / dt
    stab = jnp.sum(zs.stab_row * u, axis=-1)  # a'u
    primal = jnp.maximum(jnp.max(jnp.abs(zeta - z), axis=-1), jnp.abs(stab - b))
    if zs.soft_keep is not None:  # soft rows: z may leave the box, so report how far x does
        over = jnp.maximum(zeta - hi_box, lo_box - zeta)
        primal = jnp.maximum(primal, jnp.max(jnp.maximum(over, 0.0), axis=-1))
    # dual: P u + q + A_in'y + a lam, with P u = 2 u + 2 w dt L'zeta and A_in'y = dt L'y
    # (cumulative sums), lam the least-squares stability multiplier
    grad = 2.0 * u + dt * _reverse_cumsum(2.0 * solver.zmp_weight * zeta + y) + q
    lam = -jnp.sum(zs.stab_row * grad, axis=-1) / zs.stab_row_sq
    grad = grad + lam[:, None] * zs.stab_row
    state = qp_lib.AdmmState(x=u, z=jnp.concatenate([z, b[:, None]], axis=-1),
                             y=jnp.concatenate([y, lam[:, None]], axis=-1))
    return state, jnp.max(primal), jnp.max(jnp.abs(grad))


def solve_ismpc(solver: IsmpcSolver, x0: jax.Array, zmp_centre: jax.Array,
                warm: IsmpcWarmStart) -> tuple[IsmpcOutput, IsmpcWarmStart]:
    """One IS-MPC solve for one robot.

    Args:
      x0: (3, 3) LIP state, rows = axes x, y, z, columns [c (m), c_dot (m/s), zmp (m)].
      zmp_centre: (3, N) moving-constraint centre for stages 1..N, m (row z: zeros).
      warm: previous tick's `IsmpcWarmStart` (`init_warm_start` at the start and on reset).
    Returns:
      (IsmpcOutput, new warm start = this tick's unshifted iterate).
    """
    x0 = jnp.asarray(x0, jnp.float32)
    q, lo, hi = qp_data(solver, x0, zmp_centre)
    admm = 3 if solver.vertical is None else 2  # axes solved by the ADMM (x, y[, z])
    u_w = _shift(warm.u[:admm])
    # the stability multiplier (row N) is not used by the iteration: that row is eliminated
    y_w = jnp.concatenate([_shift(warm.y[:admm, :-1]), warm.y[:admm, -1:]], axis=1)
    if solver.zmp is not None:
        dev = x0[:admm, 2:3] - jnp.asarray(zmp_centre, jnp.float32)[:admm]
        state, primal, dual = _solve_zmp_admm(solver, dev, q[:admm], lo[:admm], hi[:admm], u_w,
                                              y_w, solver.iters)
    else:
        # Warm start as OSQP does: the shifted primal, z = A x, the shifted duals.
        z_w = jnp.matmul(u_w, solver.qp.a.T, precision=qp_lib.HIGHEST)
        state, info = qp_lib.solve(solver.qp, q[:admm], lo[:admm], hi[:admm],
                                   qp_lib.AdmmState(x=u_w, z=z_w, y=y_w), solver.iters)
        primal, dual = jnp.max(info.primal_residual), jnp.max(info.dual_residual)
    if solver.vertical is not None:
        u_v, z_v, primal_v, dual_v = _solve_vertical(solver, q[2], lo[2], hi[2])
        state = qp_lib.AdmmState(x=jnp.concatenate([state.x, u_v[None]]),
                                 z=jnp.concatenate([state.z, z_v[None]]),
                                 y=jnp.concatenate([state.y, jnp.zeros_like(z_v)[None]]))
        primal, dual = jnp.maximum(primal, primal_v), jnp.maximum(dual, dual_v)
    u = state.x
    c0, cd0, z0 = x0[:, 0], x0[:, 1], x0[:, 2]
    dt, eta2 = solver.dt, solver.eta**2
    c1 = c0 + dt * cd0
    cd1 = cd0 + dt * (eta2 * (c0 - z0) + solver.gz)
    z1 = z0 + dt * u[:, 0]
    out = IsmpcOutput(
        com_pos=c1, com_vel=cd1, com_acc=eta2 * (c1 - z1) + solver.gz, zmp_pos=z1,
        zmp_vel=u[:, 0], u=u, zmp_traj=z0[:, None] + dt * jnp.cumsum(u, axis=1),
        primal_residual=primal, dual_residual=dual)
    return out, IsmpcWarmStart(u=u, z=state.z, y=state.y)
