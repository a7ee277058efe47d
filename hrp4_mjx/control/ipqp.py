"""Small dense projection QP, min 1/2 ||z - z*||^2 s.t. A z >= b: interior point + active set.

Two solvers for the same problem, independent of what it models (hrp4_mjx/control/wbc.py uses
them for the whole-body ID's wrench QP, after reducing it to this form):

- `ipm`: a fixed number of Mehrotra predictor-corrector interior-point iterations. Robust
  from a cold start and needs no active-set guess, but in float32 it stops short of the
  exact solution (complementarity ~ rounding times the iteration count).
- `active_set_solve`: the exact projection onto {z : a_i z = 0, i active} for a given
  active set, e.g. the one the IPM identifies. It is a fixed linear solve, so its
  derivative is the exact implicit derivative of the QP wherever the active set is
  locally constant (the IPM iterate is not differentiated).

Fixed shapes and iteration counts, no data-dependent control flow: jit-, vmap- and
grad-friendly. The dense kernels come from a `linalg.DenseKernels`. No jax.jit here.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from hrp4_mjx.control.linalg import DenseKernels, mm


def _max_step(v, dv):
    """Largest alpha in (0, 1] with v + alpha dv >= 0 (v > 0)."""
    ratio = jnp.where(dv < 0, -v / jnp.where(dv < 0, dv, -1.0), jnp.inf)
    return jnp.minimum(1.0, jnp.min(ratio))


def ipm(a, b, zstar, iters: int, la: DenseKernels):
    """Mehrotra predictor-corrector IPM for min 1/2||z - z*||^2 s.t. a z >= b.

    a (m, n), b (m,), z* (n,), scaled so slacks and multipliers are O(1). Zero rows
    with b = -1 are always inactive. Returns (z, slack, lambda, residual).

    Newton steps are solved in constraint space, (A A^T + S/Lambda) dlambda = rhs
    (m x m, Jacobi-scaled Gauss-Jordan inverse shared by the predictor and corrector;
    dz = -r_d + A^T dlambda): as the iterates converge, S/Lambda goes
    to 0 on active rows (leaving the well-conditioned A_act A_act^T) and to infinity on
    inactive ones (a benign diagonal), whereas the primal form I + A^T (Lambda/S) A
    loses all float32 digits once Lambda/S passes ~1e6. S/Lambda is floored at
    100 * machine eps so that dependent active rows (e.g. the ID's unloaded foot: its 8
    rows span 5 dimensions) leave the matrix safely invertible; the floor only makes the step
    slightly inexact (the residuals stay exact), so convergence continues.
    """
    m = a.shape[0]
    dtype = a.dtype
    finfo = jnp.finfo(dtype)
    gram = mm(a, a.T)
    floor = 100.0 * finfo.eps
    cap = 1.0 / (100.0 * finfo.eps) ** 2  # keeps S/Lambda finite when lambda underflows

    def body(carry, _):
        z, s, lam = carry
        rd = z - zstar - mm(a.T, lam)
        rp = mm(a, z) - s - b
        inv_lam = 1.0 / jnp.maximum(lam, finfo.tiny)
        kinv = la.spd_inv(gram + jnp.diag(jnp.clip(s * inv_lam, floor, cap)))
        base = mm(a, rd) - rp

        def solve(rc):
            dlam = mm(kinv, base + rc * inv_lam)
            dz = -rd + mm(a.T, dlam)
            ds = mm(a, dz) + rp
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
    rd = z - zstar - mm(a.T, lam)
    rp = mm(a, z) - s - b
    res = jnp.maximum(jnp.max(jnp.abs(rd)), jnp.max(jnp.abs(rp)))
    return z, s, lam, res


def active_set_solve(a, zstar, active, la: DenseKernels, refine: int = 3):
    """Exact projection of z* onto {z : a_i z = 0, i active}: z = z* + a^T lambda.

    (m,) lambda solves (A_act A_act^T) lambda_act = -A_act z* (inactive lambda = 0). The
    system is regularised by delta*I (dependent active rows, e.g. the ID's unloaded foot) and
    the regularisation is removed by iterative refinement, which converges wherever the
    active rows are independent; dependent rows leave lambda non-unique but z exact.
    """
    m = a.shape[0]
    dtype = a.dtype
    act = active.astype(dtype)
    gram = mm(a, a.T) * act[:, None] * act[None, :]
    gram_exact = gram + jnp.diag(1.0 - act)
    delta = 1000.0 * jnp.finfo(dtype).eps
    kinv = la.spd_inv(gram_exact + delta * jnp.eye(m, dtype=dtype))
    rhs = -act * mm(a, zstar)
    lam = mm(kinv, rhs)
    for _ in range(refine):
        lam = lam + mm(kinv, rhs - mm(gram_exact, lam))
    lam = lam * act
    return zstar + mm(a.T, lam), lam
