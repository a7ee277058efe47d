"""Whole-body inverse dynamics (ID) QP -> joint torques. Pure JAX, fixed cost, differentiable.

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
4. cfg.id_ipm_iters Mehrotra predictor-corrector interior-point iterations (stop-
   gradient; Newton systems in constraint space), then cfg.id_polish_iters exact solves
   on the active set (lambda > slack; each after the first re-derives the set from the
   previous solve, a primal-dual active-set step). An unloaded support foot (f_z = 0:
   its 8 rows are dependent) is solved as 5 equalities with a closed-form dual-cone
   check. The last solve is kept only if primal and dual feasible, else the IPM iterate.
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
_Linalg (plain jnp on CPU, cuSolver/cuBLAS on GPU).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct
from jax.scipy.linalg import solve_triangular

from hrp4_mjx.config import ControllerConfig

N_BASE = 6  # floating-base dofs (MuJoCo free joint: world linear, body angular velocity)
N_CONE = 8  # cone rows per foot
_HI = jax.lax.Precision.HIGHEST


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


def _mm(a, b):
    return jnp.matmul(a, b, precision=_HI)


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


# --- small dense linear algebra in plain jnp ops (no LAPACK / cuSolver custom calls).
# Why: on CPU, jaxlib 0.10's batched LAPACK kernels fan the batch out over XLA's intra-op
# thread pool and block waiting for it; two such kernels running at once on a 2-core
# machine deadlock the pool (seen here at batch >= 2048: every worker parked in
# jax::ParallelBatchMap; jax 0.11 builds compile that path out). On GPU each is a separate
# batched library call, so on GPU "auto" keeps the library (see _Linalg). Sizes <= 8 are
# masked column/row sweeps in a lax.fori_loop; larger ones loop over 8-wide block
# columns (an 8x8 kernel plus one masked full-size matmul each). Measured on this 2-core
# CPU at batch 1024: masked rank-1 sweeps were ~15x slower than LAPACK for 30x30, fully
# unrolled code took ~50 s to compile, statically blocked code 5-10 s; this layout
# compiles the whole solver in ~4 s and runs it at ~100 us/robot (LAPACK: ~60 us).

_UNROLL_MAX = 8


def _chol(a):
    """Lower Cholesky factor of a symmetric positive definite (n, n) matrix."""
    n = a.shape[-1]
    if n <= _UNROLL_MAX:
        idx = jnp.arange(n)

        def col_step(k, carry):  # peel column k, rank-1 update of the rest (masked)
            rem, lo = carry
            col = jnp.where(idx >= k, rem[:, k] * jax.lax.rsqrt(rem[k, k]), 0.0)
            return rem - col[:, None] * col[None, :], lo + col[:, None] * (idx == k)[None, :]

        return jax.lax.fori_loop(0, n, col_step, (a, jnp.zeros_like(a)))[1]
    a, n0 = _pad_eye(a)
    n, bs = a.shape[-1], _UNROLL_MAX
    below = jnp.arange(n)[:, None]

    def body(kb, carry):  # right-looking over block columns, masked to full size
        rem, lo = carry
        k = kb * bs
        lkk = _chol(jax.lax.dynamic_slice(rem, (k, k), (bs, bs)))
        panel = _solve_lower(lkk, jax.lax.dynamic_slice(rem, (0, k), (n, bs)).T).T
        panel = jnp.where(below >= k + bs, panel, 0.0)  # (n, bs): rows under the block
        rem = rem - jnp.matmul(panel, panel.T, precision=_HI)
        col = panel + jax.lax.dynamic_update_slice(jnp.zeros_like(panel), lkk, (k, 0))
        return rem, jax.lax.dynamic_update_slice(lo, col, (0, k))

    lo = jax.lax.fori_loop(0, n // bs, body, (a, jnp.zeros_like(a)))[1]
    return lo[:n0, :n0]


def _pad_eye(a):
    """Pad (n, n) to a multiple of _UNROLL_MAX with an identity block; returns (a, n)."""
    n = a.shape[-1]
    pad = -n % _UNROLL_MAX
    if pad:
        a = jnp.eye(n + pad, dtype=a.dtype).at[:n, :n].set(a)
    return a, n


def _pad_rows(b, pad):
    return jnp.concatenate([b, jnp.zeros((pad,) + b.shape[1:], b.dtype)]) if pad else b


def _solve_lower(lo, b):
    """x with lo x = b; lo (n, n) lower triangular, b (n,) or (n, k)."""
    n = lo.shape[-1]
    if n <= _UNROLL_MAX:
        def row_step(i, x):  # rows >= i of x are still 0: the full-row product is exact
            return x.at[i].set((b[i] - jnp.matmul(lo[i], x, precision=_HI)) / lo[i, i])

        return jax.lax.fori_loop(0, n, row_step, jnp.zeros_like(b))
    lo, n0 = _pad_eye(lo)
    n, bs = lo.shape[-1], _UNROLL_MAX
    b = _pad_rows(b, n - n0)

    def body(kb, x):  # block rows >= k of x are still 0: full-width products are exact
        k = kb * bs
        rows = jax.lax.dynamic_slice_in_dim(lo, k, bs, axis=0)  # (bs, n)
        r = jax.lax.dynamic_slice_in_dim(b, k, bs, axis=0) - jnp.matmul(rows, x, precision=_HI)
        xk = _solve_lower(jax.lax.dynamic_slice(lo, (k, k), (bs, bs)), r)
        return jax.lax.dynamic_update_slice_in_dim(x, xk, k, axis=0)

    return jax.lax.fori_loop(0, n // bs, body, jnp.zeros_like(b))[:n0]


def _solve_lower_t(lo, b):
    """x with lo^T x = b; lo (n, n) lower triangular, b (n,) or (n, k)."""
    n = lo.shape[-1]
    if n <= _UNROLL_MAX:
        def row_step(j, x):  # rows <= i of x are still 0
            i = n - 1 - j
            return x.at[i].set((b[i] - jnp.matmul(lo[:, i], x, precision=_HI)) / lo[i, i])

        return jax.lax.fori_loop(0, n, row_step, jnp.zeros_like(b))
    lo, n0 = _pad_eye(lo)
    n, bs = lo.shape[-1], _UNROLL_MAX
    b = _pad_rows(b, n - n0)
    nb = n // bs

    def body(j, x):  # block rows <= k of x are still 0
        k = (nb - 1 - j) * bs
        cols = jax.lax.dynamic_slice_in_dim(lo, k, bs, axis=1)  # (n, bs)
        r = jax.lax.dynamic_slice_in_dim(b, k, bs, axis=0) - jnp.matmul(cols.T, x, precision=_HI)
        xk = _solve_lower_t(jax.lax.dynamic_slice(lo, (k, k), (bs, bs)), r)
        return jax.lax.dynamic_update_slice_in_dim(x, xk, k, axis=0)

    return jax.lax.fori_loop(0, nb, body, jnp.zeros_like(b))[:n0]


def _cho_solve(lo, b):
    """x with (lo lo^T) x = b."""
    return _solve_lower_t(lo, _solve_lower(lo, b))


def _spd_inv(a):
    """Inverse of a symmetric positive definite (n, n) matrix by Gauss-Jordan sweeps.

    Symmetrically Jacobi-scaled first (unit diagonal), so that the huge/tiny diagonal of
    the interior-point matrices costs no accuracy; no pivoting is needed for SPD input.
    One n-step loop of rank-1 updates: far fewer sequential steps than a Cholesky
    factorization followed by two triangular solves per right-hand side.
    """
    n = a.shape[-1]
    idx = jnp.arange(n)

    def body(k, m):
        e = (idx == k).astype(m.dtype)
        row = (m[k] * (1.0 - e) + e) / m[k, k]  # pivot row / pivot, with 1/pivot at k
        col = m[:, k] * (1.0 - e)
        m = m * (1.0 - e)[None, :] - col[:, None] * row[None, :]
        return m * (1.0 - e)[:, None] + e[:, None] * row[None, :]

    return _jacobi_scaled(lambda m: jax.lax.fori_loop(0, n, body, m), a)


def _jacobi_scaled(inv, a):
    dsc = jax.lax.rsqrt(jnp.diagonal(a))
    return inv(a * dsc[:, None] * dsc[None, :]) * dsc[:, None] * dsc[None, :]


class _Linalg:
    """The dense kernels the solver uses, from one implementation.

    "jnp": the plain-jnp kernels above (required on CPU with jax 0.10, see above).
    "library": LAPACK / cuSolver / cuBLAS custom calls. Measured on one H100 (jax 0.11.2,
    float32, this solver): 1.9 / 4.2 / 13.5 ms at batch 1024 / 8192 / 32768 against
    7.5 / 8.8 / 22 ms for "jnp", whose loops become sequential kernel launches.
    """

    def __init__(self, kind: str):
        self.kind = kind
        if kind == "jnp":
            self.chol, self.solve_lower, self.solve_lower_t = _chol, _solve_lower, _solve_lower_t
            self.spd_inv = _spd_inv
        else:
            self.chol = jnp.linalg.cholesky
            self.solve_lower = lambda lo, b: solve_triangular(lo, b, lower=True)
            self.solve_lower_t = lambda lo, b: solve_triangular(lo, b, lower=True, trans="T")
            self.spd_inv = lambda a: _jacobi_scaled(jnp.linalg.inv, a)

    def cho_solve(self, lo, b):
        return self.solve_lower_t(lo, self.solve_lower(lo, b))


def _linalg(cfg: ControllerConfig) -> _Linalg:
    """cfg.id_linalg: "auto" (library on GPU/TPU, jnp on CPU), "jnp" or "library"."""
    kind = cfg.id_linalg
    if kind == "auto":
        kind = "jnp" if jax.default_backend() == "cpu" else "library"
    if kind not in ("jnp", "library"):
        raise ValueError(f"ControllerConfig.id_linalg must be auto, jnp or library, got {kind!r}")
    return _Linalg(kind)


def _safe_norm(x, axis=-1, keepdims=False):
    # sqrt(sum x^2 + tiny): finite gradient at x = 0 (swing rows, flight).
    tiny = jnp.finfo(x.dtype).tiny
    return jnp.sqrt(jnp.sum(x * x, axis=axis, keepdims=keepdims) + tiny)


def _max_step(v, dv):
    """Largest alpha in (0, 1] with v + alpha dv >= 0 (v > 0)."""
    ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio))


def _ipm(a, b, zstar, iters: int, la: _Linalg):
    """Mehrotra predictor-corrector IPM for min 1/2||z - z*||^2 s.t. a z >= b.

    a (m, n), b (m,), z* (n,), scaled so slacks and multipliers are O(1). Zero rows
    with b = -1 are always inactive. Returns (z, slack, lambda, residual).

    Newton steps are solved in constraint space, (A A^T + S/Lambda) dlambda = rhs
    (m x m, Jacobi-scaled Gauss-Jordan inverse shared by the predictor and corrector;
    dz = -r_d + A^T dlambda): as the iterates converge, S/Lambda goes
    to 0 on active rows (leaving the well-conditioned A_act A_act^T) and to infinity on
    inactive ones (a benign diagonal), whereas the primal form I + A^T (Lambda/S) A
    loses all float32 digits once Lambda/S passes ~1e6. S/Lambda is floored at
    100 * machine eps so that dependent active rows (an unloaded foot: its 8 rows span
    5 dimensions) leave the matrix safely invertible; the floor only makes the step
    slightly inexact (the residuals stay exact), so convergence continues.
    """
    m = a.shape[0]
    dtype = a.dtype
    finfo = jnp.finfo(dtype)
    gram = _mm(a, a.T)
    floor = 100.0 * finfo.eps
    cap = 1.0 / (100.0 * finfo.eps) ** 2  # keeps S/Lambda finite when lambda underflows

    def body(carry, _):
        z, s, lam = carry
        rd = z - zstar - _mm(a.T, lam)
        rp = _mm(a, z) - s - b
        inv_lam = 1.0 / jnp.maximum(lam, finfo.tiny)
        kinv = la.spd_inv(gram + jnp.diag(jnp.clip(s * inv_lam, floor, cap)))
        base = _mm(a, rd) - rp

        def solve(rc):
            dlam = _mm(kinv, base + rc * inv_lam)
            dz = -rd + _mm(a.T, dlam)
            ds = _mm(a, dz) + rp
            return dz, ds, dlam

        mu = jnp.dot(s, lam) / m
        dz_a, ds_a, dl_a = solve(-s * lam)
        alpha_a = jnp.minimum(_max_step(s, ds_a), _max_step(lam, dl_a))
        mu_a = jnp.dot(s + alpha_a * ds_a, lam + alpha_a * dl_a) / m
        sigma = (mu_a / jnp.maximum(mu, finfo.tiny)) ** 3
        dz, ds, dl = solve(-s * lam - ds_a * dl_a + sigma * mu)
        alpha = 0.99 * jnp.minimum(_max_step(s, ds), _max_step(lam, dl))
        return (z + alpha * dz, s + alpha * ds, lam + alpha * dl), None

    init = (zstar, jnp.ones((m,), dtype), jnp.ones((m,), dtype))
    (z, s, lam), _ = jax.lax.scan(body, init, None, length=iters)
    rd = z - zstar - _mm(a.T, lam)
    rp = _mm(a, z) - s - b
    res = jnp.maximum(jnp.max(jnp.abs(rd)), jnp.max(jnp.abs(rp)))
    return z, s, lam, res


def _active_set_solve(a, zstar, active, la: _Linalg, refine: int = 3):
    """Exact projection of z* onto {z : a_i z = 0, i active}: z = z* + a^T lambda.

    (m,) lambda solves (A_act A_act^T) lambda_act = -A_act z* (inactive lambda = 0). The
    system is regularised by delta*I (an unloaded foot makes its 8 rows dependent) and
    the regularisation is removed by iterative refinement, which converges wherever the
    active rows are independent; dependent rows leave lambda non-unique but z exact.
    """
    m = a.shape[0]
    dtype = a.dtype
    act = active.astype(dtype)
    gram = _mm(a, a.T) * act[:, None] * act[None, :]
    gram_exact = gram + jnp.diag(1.0 - act)
    delta = 1000.0 * jnp.finfo(dtype).eps
    kinv = la.spd_inv(gram_exact + delta * jnp.eye(m, dtype=dtype))
    rhs = -act * _mm(a, zstar)
    lam = _mm(kinv, rhs)
    for _ in range(refine):
        lam = lam + _mm(kinv, rhs - _mm(gram_exact, lam))
    lam = lam * act
    return zstar + _mm(a.T, lam), lam


def _polish(a_n, qmat, zs, active, mu: float, d: float, la: _Linalg):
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
    n5 = _safe_norm(q5, keepdims=True)
    eq = jnp.concatenate([q5 / n5, jnp.zeros((2, 3, qmat.shape[1]), dtype)], axis=1)
    rows = jnp.where(unloaded[:, None, None], eq, a_n.reshape(2, 8, -1)).reshape(16, -1)
    eq_mask = jnp.asarray([True] * 5 + [False] * 3)
    mask = jnp.where(unloaded[:, None], eq_mask[None, :], active.reshape(2, 8)).reshape(16)
    z, lam = _active_set_solve(rows, zs, mask, la)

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


def solve_id(problem: IdProblem, cfg: ControllerConfig) -> IdSolution:
    """Solve one ID QP (vmap for a batch). Differentiable w.r.t. every problem field.

    Cost per robot (defaults, counted): ~0.3 Mflop = task Hessian J^T W J 56k + rest of
    the qdd elimination 27k + wrench coordinates 20k + 12 interior-point iterations
    12.5k each (a 16x16 Gauss-Jordan inverse is 8k of it) + 2 active-set solves 17k each.
    Fixed: no data-dependent control flow.
    """
    la = _linalg(cfg)
    mass, bias = problem.mass_matrix, problem.bias
    dtype = mass.dtype
    nv = mass.shape[-1]
    eps = jnp.asarray(cfg.wrench_reg, dtype)
    eye6 = jnp.eye(N_BASE, dtype=dtype)
    zero6 = jnp.zeros((N_BASE, N_BASE), dtype)

    # --- 1-2. qdd by equality-constrained least squares, affine in r = B w - bias_b.
    # H = J^T W J, g = J^T W a formed without sqrt(W): a zero weight (a task switched
    # off) must not give an infinite derivative.
    wj = problem.task_weight[:, None] * problem.task_jac
    h = _mm(wj.T, problem.task_jac)
    h = 0.5 * (h + h.T)
    lh = la.chol(h)
    mb = mass[:N_BASE]
    e = la.solve_lower(lh, mb.T)  # (nv, 6) = Lh^{-1} M_b^T
    s_b = _mm(e.T, e)  # M_b H^{-1} M_b^T, formed as E^T E: symmetric PSD by construction
    rs = la.chol(s_b)
    xu = la.cho_solve(lh, _mm(wj.T, problem.task_acc))  # unconstrained qdd
    ru = _mm(mb, xu)
    # qdd = xu + gq @ Rs^{-1} (r - ru), gq = H^{-1} M_b^T Rs^{-T}
    gq = la.solve_lower_t(lh, la.solve_lower(rs, e.T).T)

    # --- 3. wrench coordinates: range(B^T) / null(B), swing foot masked.
    act = (problem.contact_active > 0.5).astype(dtype)  # {0, 1}: a foot is in or out
    jc = problem.contact_jac * act[:, None, None]
    b_l, b_r = jc[0, :, :N_BASE].T, jc[1, :, :N_BASE].T  # (6, 6) sole wrench -> base force
    bm = jnp.concatenate([b_l, b_r], axis=1)  # (6, 12)
    n_act = act[0] + act[1]
    flight = n_act < 0.5
    double = n_act > 1.5
    lb = la.chol(_mm(bm, bm.T) + jnp.where(flight, 1.0, 0.0) * eye6)
    v1 = la.solve_lower(lb, bm).T  # (12, 6) = B^T Lb^{-T}; swing rows exactly 0
    # Double support: null(B) = span [I; -T], T = B_r^{-1} B_l, orthonormalised.
    # T = B_r^{-1} B_l by normal equations: B_r is a wrench transform (rotations and a
    # ~0.8 m lever arm), cond ~2, so squaring it costs nothing in float32.
    b_r_safe = jnp.where(double, b_r, eye6)
    t = la.cho_solve(la.chol(_mm(b_r_safe.T, b_r_safe)), _mm(b_r_safe.T, b_l))
    l2 = la.chol(eye6 + _mm(t.T, t))
    v2_ds = la.solve_lower(l2, jnp.concatenate([eye6, -t], axis=0).T).T
    # Single support: null(B) = the swing foot's coordinates, exactly.
    v2_ss = jnp.where(act[0] > 0.5,
                      jnp.concatenate([zero6, eye6], axis=0),
                      jnp.concatenate([eye6, zero6], axis=0))
    v2 = jnp.where(double, v2_ds, v2_ss)

    f = la.solve_lower(rs, _mm(bm, v1))  # (6, 6)
    hvec = la.solve_lower(rs, bias[:N_BASE] + ru)
    l11 = la.chol(_mm(f.T, f) + eps * eye6)
    z1s = la.solve_lower(l11, _mm(f.T, hvec))
    zstar = jnp.concatenate([z1s, jnp.zeros((N_BASE,), dtype)])
    q1 = la.solve_lower(l11, v1.T).T  # V1 L11^{-T}
    qmat = jnp.concatenate([q1, v2 / jnp.sqrt(eps)], axis=1)  # (12, 12): w = Q z

    # --- cone rows in z, unit-normalised; rows of an inactive foot are 0 z >= -1.
    cone = cone_matrix(cfg.mu, cfg.foot_size, dtype)
    cc = jnp.zeros((2 * N_CONE, 12), dtype)
    cc = cc.at[:N_CONE, :6].set(cone).at[N_CONE:, 6:].set(cone)
    row_on = jnp.repeat(act, N_CONE)
    a_z = _mm(cc, qmat) * row_on[:, None]
    a_n = a_z / _safe_norm(a_z, keepdims=True)
    b_n = row_on - 1.0
    # Scale so the slacks of z* (and hence the multipliers) are O(1): in double support
    # the rows are dominated by the internal-force block z2 (1/sqrt(eps) in Q), so
    # |A z*| << |z*| and scaling by |z*| would leave eps-level multipliers.
    scale = _safe_norm(_mm(a_n, zstar)) + jnp.finfo(dtype).eps * _safe_norm(zstar)
    zs = zstar / scale

    # --- 4. IPM (no gradient) -> active set -> exact solve (carries the gradient).
    z_ipm, s_ipm, l_ipm, res = _ipm(jax.lax.stop_gradient(a_n), jax.lax.stop_gradient(b_n),
                                     jax.lax.stop_gradient(zs), cfg.id_ipm_iters, la)
    active = (l_ipm > s_ipm) & (row_on > 0.5)
    # Primal-dual active-set corrections (no gradient): in float32 the IPM can leave a
    # weakly inactive row marked active with a small negative multiplier; re-deriving
    # the set from the exact solve (active iff lambda > slack, the IPM's own rule)
    # drops it. An unloaded foot (opposite pair active) keeps its set.
    sg = jax.lax.stop_gradient
    for _ in range(cfg.id_polish_iters - 1):
        z_k, l_k, _ = _polish(sg(a_n), sg(qmat), sg(zs), active, cfg.mu, 0.5 * cfg.foot_size, la)
        slack_k = _mm(sg(a_n), z_k) - sg(b_n)
        act8 = active.reshape(2, 4, 2)
        unloaded = jnp.repeat(jnp.any(act8[..., 0] & act8[..., 1], axis=-1), N_CONE)
        active = jnp.where(unloaded, active, (l_k > slack_k) & (row_on > 0.5))
    # Acceptance tolerances are relative to the multiplier size: nearly parallel active
    # rows (the two feet's CoP rows seen through the internal-force coordinates) give
    # multipliers ~1e2 at unit slack scale, and float32 rounding in the solve scales
    # with them.
    z_pol, l_pol, dual_ok = _polish(a_n, qmat, zs, active, cfg.mu, 0.5 * cfg.foot_size, la)
    slack_pol = _mm(a_n, z_pol) - b_n
    tol_pol = cfg.id_tol * (1.0 + jnp.max(jnp.abs(l_pol)))
    polished = (jnp.all(slack_pol >= -tol_pol) & dual_ok(tol_pol, cfg.id_tol)
                & jnp.all(jnp.isfinite(z_pol)))
    z_val = jnp.where(polished, z_pol, z_ipm)
    z_sol = z_pol + jax.lax.stop_gradient(z_val - z_pol)
    comp = jnp.where(polished, jnp.max(jnp.abs(l_pol * slack_pol)), jnp.max(l_ipm * s_ipm))
    # Fallback acceptance is absolute: the IPM iterate's torque error follows its
    # complementarity (measured: <= ~0.3 N*m at 1e-4, 1-4 N*m at 1e-3).
    ipm_converged = (res <= cfg.id_ipm_tol) & (jnp.max(l_ipm * s_ipm) <= cfg.id_ipm_tol)

    w_qp = _mm(qmat, scale * z_sol).reshape(2, 6) * act[:, None]
    # Feasibility clean-up: rounding in w = Q z (Q carries 1/sqrt(eps)) leaves the cone
    # rows satisfied only to ~1e-6 of the internal-force size, which is a large fraction
    # of a lightly loaded foot's f_z. Clipping to the (box-shaped, given f_z) cone moves
    # w by that rounding amount only, and qdd and tau below are recomputed from the
    # clipped w, so the dynamics stay exact. On active constraints the clip's derivative
    # is the linearised constraint, as the active-set solve's is.
    w = _clip_to_cone(w_qp, cfg.mu, 0.5 * cfg.foot_size)

    # --- back-substitute qdd and tau.
    r = _mm(bm, w.reshape(12)) - bias[:N_BASE]
    qdd = xu + _mm(gq, la.solve_lower(rs, r - ru))
    tau_full = _mm(mass, qdd) + bias - _mm(jc.reshape(12, nv).T, w.reshape(12))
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
