"""Kalman filter (estimator.py) against a hand-written float64 NumPy filter."""

import jax
import jax.numpy as jnp
import numpy as np

from hrp4_mjx.control import estimator
from hrp4_mjx.control.config import ControllerConfig


def numpy_kalman(cfg, mean, cov, u, z):
    """Textbook predict/update for one axis: x = A x + B u + d, P = A P A' + Q; H = I."""
    eta2, dt = cfg.g / cfg.h, cfg.dt_s
    a = np.eye(3) + dt * np.array([[0, 1, 0], [eta2, 0, -eta2], [0, 0, 0]])
    b = np.array([0, 0, dt])
    out_mean, out_cov = [], []
    for axis in range(3):
        d = np.array([0.0, -dt * cfg.g, 0.0]) if axis == 2 else np.zeros(3)
        x = a @ mean[axis] + b * u[axis] + d
        p = a @ cov[axis] @ a.T + cfg.kf_q * np.eye(3)
        k = p @ np.linalg.inv(p + np.diag(cfg.kf_r))
        out_mean.append(x + k @ (z[axis] - x))
        out_cov.append((np.eye(3) - k) @ p)
    return np.array(out_mean), np.array(out_cov)


def test_kalman_matches_numpy_filter():
    cfg = ControllerConfig()
    rng = np.random.default_rng(0)
    mean = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.1], [cfg.h, 0.0, 0.0]])
    state = estimator.init_kalman(jnp.asarray(mean, jnp.float32))
    cov = np.broadcast_to(np.eye(3), (3, 3, 3)).copy()
    step = jax.jit(lambda s, u, z: estimator.kalman_step(cfg, s, u, z))
    for _ in range(50):
        u = rng.normal(0.0, 0.1, 3)
        z = mean + rng.normal(0.0, 0.01, (3, 3))
        mean, cov = numpy_kalman(cfg, mean, cov, u, z)
        state = step(state, jnp.asarray(u, jnp.float32), jnp.asarray(z, jnp.float32))
    np.testing.assert_allclose(state.mean, mean, atol=1e-5)
    np.testing.assert_allclose(state.cov, cov, rtol=1e-4, atol=1e-6)


def test_kalman_holds_a_resting_lip():
    """A LIP at rest above its ZMP, measured exactly, stays put (the z drift cancels)."""
    cfg = ControllerConfig()
    rest = jnp.array([[0.05, 0.0, 0.05], [-0.1, 0.0, -0.1], [cfg.h, 0.0, 0.0]], jnp.float32)
    state = estimator.init_kalman(rest)
    for _ in range(20):
        state = estimator.kalman_step(cfg, state, jnp.zeros(3), rest)
    np.testing.assert_allclose(state.mean, rest, atol=1e-5)
