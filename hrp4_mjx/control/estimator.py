"""Kalman filter on the LIP state, as the reference controller runs it.

Per axis a in (x, y, z) the state is [c, c_dot, zmp] with the forward-Euler LIP model
  x+ = (I + dt A) x + dt B u + d,  A = [[0,1,0],[eta^2,0,-eta^2],[0,0,0]], B = [0,0,1],
  d = [0, -dt g, 0] on the vertical axis (gravity), 0 on x and y,
driven by the MPC's ZMP velocity u, and measured directly (H = I) from the CoM
position/velocity and the ZMP computed from contact forces. Q = q I, R = diag(r).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hrp4_mjx.control.config import ControllerConfig

HIGHEST = jax.lax.Precision.HIGHEST


@struct.dataclass
class KalmanState:
    """Filter estimate for one robot: mean (3 axes, 3) [c, c_dot, zmp], covariance."""

    mean: jax.Array  # (3, 3)
    cov: jax.Array  # (3, 3, 3) one 3x3 covariance per axis


def lip_matrices(cfg: ControllerConfig):
    """Discrete LIP (A_d (3,3), B_d (3,), drift (3 axes, 3)) in float64 NumPy."""
    eta2 = cfg.eta**2
    a = np.array([[0.0, 1.0, 0.0], [eta2, 0.0, -eta2], [0.0, 0.0, 0.0]])
    a_d = np.eye(3) + cfg.dt_s * a
    b_d = cfg.dt_s * np.array([0.0, 0.0, 1.0])
    drift = np.zeros((3, 3))
    drift[2, 1] = -cfg.dt_s * cfg.g
    return a_d, b_d, drift


def init_kalman(measured: jax.Array) -> KalmanState:
    """Starts at the measured state (3, 3) with unit covariance (reference: P = I)."""
    return KalmanState(mean=measured, cov=jnp.broadcast_to(jnp.eye(3), (3, 3, 3)))


def kalman_step(cfg: ControllerConfig, state: KalmanState, zmp_vel: jax.Array,
                measured: jax.Array) -> KalmanState:
    """One predict (input zmp_vel (3,)) + update (measurement (3, 3)) per axis."""
    a_d, b_d, drift = (jnp.asarray(x, dtype=measured.dtype) for x in lip_matrices(cfg))
    q = cfg.kf_q * jnp.eye(3, dtype=measured.dtype)
    r = jnp.diag(jnp.asarray(cfg.kf_r, dtype=measured.dtype))

    mean = jnp.einsum("ij,aj->ai", a_d, state.mean, precision=HIGHEST) + zmp_vel[:, None] * b_d + drift
    cov = jnp.einsum("ij,ajk,lk->ail", a_d, state.cov, a_d, precision=HIGHEST) + q
    # update with H = I: K = P (P + R)^-1, solved rather than inverted
    s = cov + r
    gain = jnp.swapaxes(jnp.linalg.solve(s, jnp.swapaxes(cov, -1, -2)), -1, -2)
    innovation = measured - mean
    mean = mean + jnp.einsum("aij,aj->ai", gain, innovation, precision=HIGHEST)
    cov = cov - jnp.einsum("aij,ajk->aik", gain, cov, precision=HIGHEST)
    cov = 0.5 * (cov + jnp.swapaxes(cov, -1, -2))
    return KalmanState(mean=mean, cov=cov)
