"""Small dense linear-algebra kernels (Cholesky, triangular solves, SPD inverse) in plain jnp.

Plain jnp ops, no LAPACK / cuSolver custom calls. Why: on CPU, jaxlib 0.10's batched
LAPACK kernels fan the batch out over XLA's intra-op thread pool and block waiting for
it; two such kernels running at once on a 2-core machine deadlock the pool (seen here at
batch >= 2048: every worker parked in jax::ParallelBatchMap; jax 0.11 builds compile that
path out). On GPU each is a separate batched library call, so on GPU "auto" keeps the
library (see `DenseKernels`). Sizes <= 8 are masked column/row sweeps in a
lax.fori_loop; larger ones loop over 8-wide block columns (an 8x8 kernel plus one masked
full-size matmul each). Measured on this 2-core CPU at batch 1024 (the ID solver,
hrp4_mjx/control/wbc.py): masked rank-1 sweeps were ~15x slower than LAPACK for 30x30, fully
unrolled code took ~50 s to compile, statically blocked code 5-10 s; this layout
compiles the whole ID solver in ~4 s and runs it at ~100 us/robot (LAPACK: ~60 us).

All functions are pure, single-problem (vmap for a batch), static-shaped and
differentiable. No jax.jit here.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax.scipy.linalg import solve_triangular

HIGHEST = jax.lax.Precision.HIGHEST
_UNROLL_MAX = 8


def mm(a, b):
    """a @ b at full precision (the default rounds float32 operands to TF32 on recent GPUs)."""
    return jnp.matmul(a, b, precision=HIGHEST)


def safe_norm(x, axis=-1, keepdims=False):
    """sqrt(sum x^2 + tiny): finite gradient at x = 0 (e.g. rows switched off by a mask)."""
    tiny = jnp.finfo(x.dtype).tiny
    return jnp.sqrt(jnp.sum(x * x, axis=axis, keepdims=keepdims) + tiny)


def chol(a):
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
        lkk = chol(jax.lax.dynamic_slice(rem, (k, k), (bs, bs)))
        panel = solve_lower(lkk, jax.lax.dynamic_slice(rem, (0, k), (n, bs)).T).T
        panel = jnp.where(below >= k + bs, panel, 0.0)  # (n, bs): rows under the block
        rem = rem - jnp.matmul(panel, panel.T, precision=HIGHEST)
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


def solve_lower(lo, b):
    """x with lo x = b; lo (n, n) lower triangular, b (n,) or (n, k)."""
    n = lo.shape[-1]
    if n <= _UNROLL_MAX:
        def row_step(i, x):  # rows >= i of x are still 0: the full-row product is exact
            return x.at[i].set((b[i] - jnp.matmul(lo[i], x, precision=HIGHEST)) / lo[i, i])

        return jax.lax.fori_loop(0, n, row_step, jnp.zeros_like(b))
    lo, n0 = _pad_eye(lo)
    n, bs = lo.shape[-1], _UNROLL_MAX
    b = _pad_rows(b, n - n0)

    def body(kb, x):  # block rows >= k of x are still 0: full-width products are exact
        k = kb * bs
        rows = jax.lax.dynamic_slice_in_dim(lo, k, bs, axis=0)  # (bs, n)
        r = jax.lax.dynamic_slice_in_dim(b, k, bs, axis=0) - jnp.matmul(rows, x, precision=HIGHEST)
        xk = solve_lower(jax.lax.dynamic_slice(lo, (k, k), (bs, bs)), r)
        return jax.lax.dynamic_update_slice_in_dim(x, xk, k, axis=0)

    return jax.lax.fori_loop(0, n // bs, body, jnp.zeros_like(b))[:n0]


def solve_lower_t(lo, b):
    """x with lo^T x = b; lo (n, n) lower triangular, b (n,) or (n, k)."""
    n = lo.shape[-1]
    if n <= _UNROLL_MAX:
        def row_step(j, x):  # rows <= i of x are still 0
            i = n - 1 - j
            return x.at[i].set((b[i] - jnp.matmul(lo[:, i], x, precision=HIGHEST)) / lo[i, i])

        return jax.lax.fori_loop(0, n, row_step, jnp.zeros_like(b))
    lo, n0 = _pad_eye(lo)
    n, bs = lo.shape[-1], _UNROLL_MAX
    b = _pad_rows(b, n - n0)
    nb = n // bs

    def body(j, x):  # block rows <= k of x are still 0
        k = (nb - 1 - j) * bs
        cols = jax.lax.dynamic_slice_in_dim(lo, k, bs, axis=1)  # (n, bs)
        r = jax.lax.dynamic_slice_in_dim(b, k, bs, axis=0) - jnp.matmul(cols.T, x, precision=HIGHEST)
        xk = solve_lower_t(jax.lax.dynamic_slice(lo, (k, k), (bs, bs)), r)
        return jax.lax.dynamic_update_slice_in_dim(x, xk, k, axis=0)

    return jax.lax.fori_loop(0, nb, body, jnp.zeros_like(b))[:n0]


def spd_inv(a):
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



class DenseKernels:
    """The dense kernels a solver uses, all from one implementation.

    "jnp": the plain-jnp kernels above (required on CPU with jax 0.10, see the module
    docstring). "library": LAPACK / cuSolver / cuBLAS custom calls. Measured on one H100
    (jax 0.11.2, float32, the ID solver of hrp4_mjx/control/wbc.py): 1.9 / 4.2 / 13.5 ms at batch
    1024 / 8192 / 32768 against 7.5 / 8.8 / 22 ms for "jnp", whose loops become sequential
    kernel launches.
    """

    def __init__(self, kind: str):
        self.kind = kind
        if kind == "jnp":
            self.chol, self.solve_lower, self.solve_lower_t = chol, solve_lower, solve_lower_t
            self.spd_inv = spd_inv
        else:
            self.chol = jnp.linalg.cholesky
            self.solve_lower = lambda lo, b: solve_triangular(lo, b, lower=True)
            self.solve_lower_t = lambda lo, b: solve_triangular(lo, b, lower=True, trans="T")
            self.spd_inv = lambda a: _jacobi_scaled(jnp.linalg.inv, a)

    def cho_solve(self, lo, b):
        """x with (lo lo^T) x = b."""
        return self.solve_lower_t(lo, self.solve_lower(lo, b))


def dense_kernels(kind: str, what: str = "kind") -> DenseKernels:
    """kind: "auto" (library on GPU/TPU, jnp on CPU), "jnp" or "library".

    `what` names the setting in the error message (e.g. "ControllerConfig.id_linalg").
    """
    if kind == "auto":
        kind = "jnp" if jax.default_backend() == "cpu" else "library"
    if kind not in ("jnp", "library"):
        raise ValueError(f"{what} must be auto, jnp or library, got {kind!r}")
    return DenseKernels(kind)
