"""Fixed-iteration ADMM (OSQP's iteration) for a family of QPs with constant matrices.

    minimise 0.5 x'P x + q'x   subject to   l <= A x <= u

P (n, n) and A (m, n) are fixed when the solver is built; q, l, u change per problem
(per robot, per tick). Everything that only depends on P and A is done once in float64
numpy at construction and stored as float32 jnp arrays, so that one iteration is one
mat-vec (a GEMM once vmapped over a batch):

- equality rows (rows declared as such: l == u for every problem) are eliminated
  exactly with a null-space parametrisation x = x_eq + Z v, x_eq = A_eq^+ b. OSQP keeps
  them as rows with rho * 1e3; in float32 that large rho sets an error floor (measured on
  the IS-MPC QP: ~1e-3 m/s on the first input with rho_eq = 1e3 rho, ~1e-4 with 1e1-1e2;
  with the elimination the floor is ~1e-5 and equalities hold to rounding);
- the reduced problem (variables v, the inequality rows) is Ruiz-equilibrated, so that
  one rho suits every row whatever the units;
- the linear system of the ADMM x-update, P + sigma I + rho A'A, is inverted once, and
  the x-update and the z-prediction A x are fused in one (n_r + m_i)-square matrix.

All functions are pure, single-problem, jittable and vmappable; q, l, u (and the state)
may also carry leading batch dimensions (e.g. 3 axes sharing one P, A), which turns the
mat-vecs into one GEMM. Differentiable by unrolling (the only non-linearity is a clip).

Residuals follow OSQP, in the units of the original (unscaled, un-reduced) problem:
primal = ||A x - z||_inf (z in [l, u] is ADMM's constraint copy; with soft rows, also the
largest violation of [l, u] by A x), dual =
||P x + q + A'y||_inf. Equality rows have z = b, and their multipliers are recovered by
least squares from stationarity, so the dual residual is the reduced-gradient residual.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hrp4_mjx.control.linalg import mm as _mm

HIGHEST = jax.lax.Precision.HIGHEST


@struct.dataclass
class AdmmQP:
    """Constant data of one QP family (a pytree; arrays float32).

    Shapes: n variables, m constraint rows (m_e equality, m_i = m - m_e inequality),
    n_r = n - rank(A_eq) reduced variables.
    """

    p: jax.Array  # (n, n) original Hessian (for the dual residual)
    a: jax.Array  # (m, n) original constraint matrix
    eq_pinv: jax.Array  # (n, m_e) A_eq^+ : x_eq = A_eq^+ b
    basis: jax.Array  # (n, n_r) orthonormal null-space basis Z of A_eq, pre-scaled by D
    a_in: jax.Array  # (m_i, n) A_in, to shift the inequality bounds by A_in x_eq
    eq_mult: jax.Array  # (m_e, n) -(A_eq A_eq')^-1 A_eq: y_eq from stationarity
    step: jax.Array  # (n_r + m_i, n_r + m_i) fused iteration matrix, row-vector form
    q_step: jax.Array  # (n_r, n_r + m_i) maps scaled q to its part of [v_tilde, z_tilde]
    d_scale: jax.Array  # (n_r,) Ruiz variable scaling D (v = D v_bar)
    e_scale: jax.Array  # (m_i,) Ruiz row scaling E (z_bar = E z)
    rho: jax.Array  # (m_i,) ADMM penalty per (scaled) inequality row
    # (m_i,) soft rows: rho / (rho + mu), mu the row's scaled violation weight; None: every
    # inequality row is hard (the plain OSQP iteration, unchanged)
    soft_keep: jax.Array | None
    cost_scale: float = struct.field(pytree_node=False)  # Ruiz cost scaling c
    sigma: float = struct.field(pytree_node=False)
    alpha: float = struct.field(pytree_node=False)  # over-relaxation
    eq_rows: tuple = struct.field(pytree_node=False)  # static row indices
    in_rows: tuple = struct.field(pytree_node=False)


@struct.dataclass
class AdmmState:
    """ADMM iterate in original coordinates (also the warm start).

    x (..., n) primal; z (..., m) constraint copy (in [l, u] after an iteration);
    y (..., m) constraint multipliers (OSQP sign: y > 0 on an active upper bound).
    """

    x: jax.Array
    z: jax.Array
    y: jax.Array


@struct.dataclass
class AdmmInfo:
    """Unscaled OSQP residuals (max-norm over rows / variables), shape (...)."""

    primal_residual: jax.Array
    dual_residual: jax.Array


def _ruiz(p: np.ndarray, a: np.ndarray, iters: int) -> tuple[np.ndarray, np.ndarray, float]:
    """OSQP's modified Ruiz equilibration of the KKT matrix [[P, A'], [A, 0]].

    Returns D (n,), E (m,), c such that c D P D and E A D are equilibrated. The cost
    scaling uses P only (q is not known at construction).
    """
    n, m = p.shape[0], a.shape[0]
    d, e, c = np.ones(n), np.ones(m), 1.0
    ps, as_ = p.copy(), a.copy()
    clip = lambda v: np.clip(v, 1e-4, 1e4)
    for _ in range(iters):
        col = np.maximum(np.abs(ps).max(axis=0), np.abs(as_).max(axis=0) if m else 0.0)
        dd = 1.0 / np.sqrt(clip(col))
        de = 1.0 / np.sqrt(clip(np.abs(as_).max(axis=1))) if m else np.ones(0)
        ps = dd[:, None] * ps * dd[None, :]
        as_ = de[:, None] * as_ * dd[None, :]
        d, e = d * dd, e * de
        cc = 1.0 / float(clip(np.abs(ps).max(axis=0).mean()))
        ps, c = ps * cc, c * cc
    return d, e, c


def reduced_problem(p: np.ndarray, a: np.ndarray, eq_rows: tuple, ruiz_iters: int = 10) -> dict:
    """The equality-eliminated, equilibrated problem that `make_admm_qp` iterates on.

    x = A_eq^+ b + Z v (Z an orthonormal basis of null(A_eq)); the reduced Hessian
    p_r = Z'P Z and rows a_r = A_in Z are Ruiz-equilibrated (c D p_r D, E a_r D). A scaled
    penalty rho on row i is the unscaled penalty rho E_i^2 / c on the original row: that
    is how a solver iterating in other coordinates reproduces this one's iteration.
    Returns dict(in_rows, basis, eq_pinv, eq_mult, p_r, a_r, d, e, c), float64.
    """
    n, m = p.shape[0], a.shape[0]
    in_rows = tuple(i for i in range(m) if i not in set(eq_rows))
    a_eq, a_in = a[list(eq_rows)], a[list(in_rows)]
    if eq_rows:
        _, s, vt = np.linalg.svd(a_eq)
        rank = int(np.sum(s > s.max() * 1e-12))
        if rank < len(eq_rows):
            raise ValueError("equality rows must be linearly independent")
        basis = vt[rank:].T  # (n, n - rank), orthonormal
        eq_pinv = np.linalg.pinv(a_eq)
        eq_mult = -np.linalg.solve(a_eq @ a_eq.T, a_eq)
    else:
        basis, eq_pinv, eq_mult = np.eye(n), np.zeros((n, 0)), np.zeros((0, n))
    p_r = basis.T @ p @ basis
    a_r = a_in @ basis
    d, e, c = _ruiz(p_r, a_r, ruiz_iters)
    return dict(in_rows=in_rows, basis=basis, eq_pinv=eq_pinv, eq_mult=eq_mult, p_r=p_r, a_r=a_r,
                d=d, e=e, c=c)


def make_admm_qp(p, a, *, eq_rows=(), rho=0.1, sigma=1e-6, alpha=1.6, ruiz_iters=10,
                 soft_weight=None) -> AdmmQP:
    """Builds the constant solver data (numpy float64, once).

    With `soft_weight` (M > 0, scalar or (m_i,), in the units of the original problem) the
    inequality rows are soft: the QP solved is

        minimise 0.5 x'P x + q'x + sum_i (M_i / 2) dist(a_i x, [l_i, u_i])^2

    (equivalently, slacks s with l - s <= A x <= u + s at the cost (M/2)||s||^2). It is
    feasible whatever the bounds, so the iterate converges and the multipliers stay
    bounded (|y_i| = M_i dist_i) where a hard infeasible QP lets them grow without bound.
    In ADMM only the z-update changes: the projection on the box becomes the prox of the
    soft penalty, z = clip(v) + (v - clip(v)) rho / (rho + mu), mu = c M / E^2 in the
    equilibrated coordinates. Equality rows stay exact.

    Args:
      p: (n, n) positive semi-definite Hessian (positive definite on null(A_eq) is what
        makes the fixed-iteration solve well behaved).
      a: (m, n) constraint matrix.
      eq_rows: indices of rows with l == u in every problem (eliminated exactly).
      rho: ADMM penalty on the *equilibrated* inequality rows, scalar or (m_i,).
        It is the one knob: too small and active-set changes take long to settle, too
        large and the unconstrained directions converge slowly.
      sigma: proximal term on x (OSQP default); alpha: over-relaxation (OSQP default).
      ruiz_iters: equilibration passes (0 disables it).
    """
    p = np.asarray(p, np.float64)
    a = np.asarray(a, np.float64)
    eq_rows = tuple(int(i) for i in eq_rows)
    red = reduced_problem(p, a, eq_rows, ruiz_iters)
    in_rows, basis, d, e, c = red["in_rows"], red["basis"], red["d"], red["e"], red["c"]
    p_s = c * d[:, None] * red["p_r"] * d[None, :]
    a_s = e[:, None] * red["a_r"] * d[None, :]
    n_r, m_i = p_s.shape[0], a_s.shape[0]
    rho_v = np.broadcast_to(np.asarray(rho, np.float64), (m_i,)).copy()
    if np.any(rho_v <= 0):
        raise ValueError("rho must be > 0")

    if soft_weight is None:
        soft_keep = None
    else:
        mu = np.broadcast_to(np.asarray(soft_weight, np.float64), (m_i,))
        if not np.all(np.isfinite(mu) & (mu > 0)):
            raise ValueError(f"soft_weight must be finite and > 0, got {soft_weight!r}")
        soft_keep = rho_v / (rho_v + c * mu / (e * e))

    k_inv = np.linalg.inv(p_s + sigma * np.eye(n_r) + a_s.T @ (rho_v[:, None] * a_s))
    # [v_tilde; z_tilde] = [K^-1; A K^-1] (sigma v - q + A'w), w = rho z - y. In row-vector
    # form [v, w] @ step - q @ q_step, so batched iterates multiply from the left.
    out = np.vstack([k_inv, a_s @ k_inv])  # (n_r + m_i, n_r)
    step = np.hstack([sigma * out, out @ a_s.T]).T  # rows: [v; w] inputs
    q_step = out.T  # (n_r, n_r + m_i)

    f32 = lambda v: jnp.asarray(v, jnp.float32)
    return AdmmQP(
        p=f32(p), a=f32(a), eq_pinv=f32(red["eq_pinv"]), basis=f32(basis * d[None, :]),
        a_in=f32(a[list(in_rows)]), eq_mult=f32(red["eq_mult"]), step=f32(step), q_step=f32(q_step),
        d_scale=f32(d), e_scale=f32(e), cost_scale=float(c), rho=f32(rho_v),
        soft_keep=None if soft_keep is None else f32(soft_keep),
        sigma=float(sigma), alpha=float(alpha), eq_rows=eq_rows, in_rows=in_rows)


def init_state(qp: AdmmQP, batch_shape: tuple = ()) -> AdmmState:
    """All-zero iterate, shapes batch_shape + (n,), (m,), (m,)."""
    n, m = qp.a.shape[1], qp.a.shape[0]
    zeros = lambda k: jnp.zeros(batch_shape + (k,), jnp.float32)
    return AdmmState(x=zeros(n), z=zeros(m), y=zeros(m))


def relaxed_box_step(z_tilde, z, y, rho, lower, upper, alpha: float, soft_keep=None):
    """OSQP's z- and y-updates on box rows lower <= z <= upper, after the x-update gave the
    rows' values z_tilde: over-relaxation by alpha, projection onto the box (or, for a soft
    box, the prox of its penalty: the fraction soft_keep = rho / (rho + M), in the rows'
    units, of the overshoot is kept), dual ascent. Returns (z, y). Shared by the
    condensed-input and the ZMP-offset iterations."""
    z_relaxed = alpha * z_tilde + (1.0 - alpha) * z
    target = z_relaxed + y / rho
    z_new = jnp.clip(target, lower, upper)
    if soft_keep is not None:
        z_new = z_new + soft_keep * (target - z_new)
    return z_new, y + rho * (z_relaxed - z_new)


def solve(qp: AdmmQP, q, lower, upper, warm: AdmmState, iters: int) -> tuple[AdmmState, AdmmInfo]:
    """Runs `iters` (static) ADMM iterations from `warm`.

    Args:
      q: (..., n) linear cost.
      lower, upper: (..., m) bounds l, u; +-inf is allowed (one-sided rows). Equality
        rows must have l = u = b; only l is read for them.
      warm: iterate to start from (original coordinates), e.g. the previous solution.
    Returns:
      the final iterate (x feasible for the equality rows to rounding) and residuals.
    """
    eq, ineq = list(qp.eq_rows), list(qp.in_rows)
    q = jnp.asarray(q, jnp.float32)
    lower = jnp.asarray(lower, jnp.float32)
    upper = jnp.asarray(upper, jnp.float32)
    b = lower[..., eq]
    x_eq = _mm(b, qp.eq_pinv.T)  # (..., n)
    shift = _mm(x_eq, qp.a_in.T)  # (..., m_i) A_in x_eq
    e, rho, c = qp.e_scale, qp.rho, qp.cost_scale
    # scaled reduced problem: v = D v_bar, z_bar = E (z - A_in x_eq), y_bar = c y / E
    q_bar = c * _mm(q + _mm(x_eq, qp.p), qp.basis)  # c D Z'(P x_eq + q); P symmetric
    l_bar = e * (lower[..., ineq] - shift)
    u_bar = e * (upper[..., ineq] - shift)
    d2 = qp.d_scale * qp.d_scale
    v_bar = _mm(warm.x - x_eq, qp.basis) / d2  # Z' (x - x_eq) / D, Z orthonormal
    z_bar = e * (warm.z[..., ineq] - shift)
    y_bar = c * warm.y[..., ineq] / e
    q_part = _mm(q_bar, qp.q_step)  # constant over the iterations
    n_r = qp.d_scale.shape[0]
    alpha = qp.alpha

    def body(carry, _):
        v, z, y = carry
        out = _mm(jnp.concatenate([v, rho * z - y], axis=-1), qp.step) - q_part
        v_t, z_t = out[..., :n_r], out[..., n_r:]
        v = alpha * v_t + (1.0 - alpha) * v
        z_new, y = relaxed_box_step(z_t, z, y, rho, l_bar, u_bar, alpha, qp.soft_keep)
        return (v, z_new, y), None

    (v_bar, z_bar, y_bar), _ = jax.lax.scan(body, (v_bar, z_bar, y_bar), None, length=iters)

    x = x_eq + _mm(v_bar, qp.basis.T)
    z_in = z_bar / e + shift
    y_in = y_bar * e / c
    m = qp.a.shape[0]
    batch = x.shape[:-1]
    z = jnp.zeros(batch + (m,), jnp.float32).at[..., ineq].set(z_in).at[..., eq].set(b)
    y = jnp.zeros(batch + (m,), jnp.float32).at[..., ineq].set(y_in)
    grad = _mm(x, qp.p) + q + _mm(y, qp.a)  # P x + q + A_in' y_in
    y = y.at[..., eq].set(_mm(grad, qp.eq_mult.T))
    grad = grad + _mm(y[..., eq], qp.a[eq, :]) if eq else grad
    ax = _mm(x, qp.a.T)
    primal = jnp.max(jnp.abs(ax - z), axis=-1)
    if qp.soft_keep is not None:
        # soft rows: z may leave [l, u], so the status also reports how far A x does
        # (hard rows: z is in [l, u], and this adds nothing)
        over = jnp.maximum(ax[..., ineq] - upper[..., ineq], lower[..., ineq] - ax[..., ineq])
        primal = jnp.maximum(primal, jnp.max(jnp.maximum(over, 0.0), axis=-1))
    info = AdmmInfo(primal_residual=primal, dual_residual=jnp.max(jnp.abs(grad), axis=-1))
    return AdmmState(x=x, z=z, y=y), info
