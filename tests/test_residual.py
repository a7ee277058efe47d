"""Energy-based disturbance observer (residual.py) against hand-integrated LIP cases.

No MJX: the "robot" is a LIP point mass whose motion is known in closed form, so the
observer's discrete response can be compared with the exact Tustin recursion and with
the continuous first-order filter of eq. (23-24).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrp4_mjx.control import residual
from hrp4_mjx.control.config import ControllerConfig

CFG = ControllerConfig()
ETA = CFG.eta
H = CFG.g / ETA**2  # = CFG.h


def params(gain=100.0, threshold=1.0, window=5):
    return residual.make_residual_params(CFG, gain=gain, threshold=threshold, window=window)


def run(p, com_pos, com_vel, zmp, dt, primed=True):
    """Observer over (T, 3) input sequences (tick 0 primes it) -> r (T-1,), flagged (T-1,)."""
    inputs = residual.ResidualInputs(com_pos=jnp.asarray(com_pos, jnp.float32),
                                     com_vel=jnp.asarray(com_vel, jnp.float32),
                                     zmp=jnp.asarray(zmp, jnp.float32))
    first = jax.tree.map(lambda x: x[0], inputs)
    rest = jax.tree.map(lambda x: x[1:], inputs)
    state = residual.init_residual(p, first if primed else None)

    def body(s, inp):
        s, r, flagged = residual.residual_step(p, s, inp, dt)
        return s, (r, flagged)

    _, (r, flagged) = jax.lax.scan(body, state, rest)
    return r, flagged


_run_jit = jax.jit(run, static_argnames=("primed",))


def _run(*args, **kwargs):
    return tuple(np.asarray(x) for x in _run_jit(*args, **kwargs))


def constant_push(v, c, dt, ticks, t_on=0):
    """CoM gliding at constant velocity v (3,) with the ZMP held at p_c - c (3,) from tick
    t_on on (c = 0 before, at rest on its ZMP): the LIP predicts p_c'' = eta^2 c but the
    CoM does not accelerate, i.e. a constant external force F = -m eta^2 c acts, and
    n = p_c'^T F / (m eta^2) = -v.c is constant (E' = 0, P = v.c).
    """
    v, c = np.asarray(v, float), np.asarray(c, float)
    t = np.arange(ticks + 1) * dt
    com_pos = np.array([0.0, 0.0, H]) + t[:, None] * v
    com_vel = np.broadcast_to(v, com_pos.shape)
    offset = np.where((np.arange(ticks + 1) >= t_on)[:, None], c, 0.0)
    zmp = com_pos - offset - np.array([0.0, 0.0, H])
    return com_pos, com_vel, zmp


def lip_closed_form(p0, v0, zmp, a_ext, t):
    """Exact LIP + constant external acceleration, per axis:
    p'' = eta^2 (p - zmp) - g e_z + a_ext  =>  y = p - zmp - h e_z + a_ext/eta^2 obeys y'' = eta^2 y.
    Returns com_pos, com_vel (T, 3) at times t (T,)."""
    shift = zmp + np.array([0.0, 0.0, H]) - a_ext / ETA**2
    y0 = p0 - shift
    ch, sh = np.cosh(ETA * t)[:, None], np.sinh(ETA * t)[:, None]
    pos = shift + y0 * ch + v0 / ETA * sh
    vel = y0 * ETA * sh + v0 * ch
    return pos, vel


def filtered_power(p0, v0, zmp, a_ext, gain, t):
    """Closed form of eq. (23) r' = G (n - r), r(0) = 0, for n = p_c'^T a_ext / eta^2 on the
    exact LIP: n = alpha e^{eta t} + beta e^{-eta t}, and e^{lam t} -> G/(G+lam)(e^{lam t} - e^{-G t})."""
    shift = zmp + np.array([0.0, 0.0, H]) - a_ext / ETA**2
    y0 = p0 - shift
    alpha = np.sum(a_ext / ETA**2 * (y0 * ETA + v0)) / 2
    beta = np.sum(a_ext / ETA**2 * (-y0 * ETA + v0)) / 2
    decay = np.exp(-gain * t)
    return (alpha * gain / (gain + ETA) * (np.exp(ETA * t) - decay)
            + beta * gain / (gain - ETA) * (np.exp(-ETA * t) - decay))


def report_form(p, com_pos, com_vel, zmp, dt):
    """Eq. (22) literally, float64: r_k = G (E_k - I_k - E_0), the integral I of (P + r)
    accumulated by Tustin (25), r_k solved from its implicit appearance in I_k."""
    g, eta = p.gain, p.eta
    energy = 0.5 * np.sum(com_vel**2, -1) / eta**2
    power = np.sum(com_vel * (com_pos - zmp), -1) - p.g / eta**2 * com_vel[:, 2]
    integral, r_prev, out = 0.0, 0.0, []
    for k in range(1, len(energy)):
        # r_k = G (E_k - E_0 - I_{k-1} - dt/2 (P_{k-1} + r_{k-1} + P_k + r_k))
        known = energy[k] - energy[0] - integral - 0.5 * dt * (power[k - 1] + r_prev + power[k])
        r = g * known / (1 + 0.5 * g * dt)
        integral += 0.5 * dt * (power[k - 1] + r_prev + power[k] + r)
        r_prev = r
        out.append(r)
    return np.array(out)


@pytest.mark.parametrize("gain,dt", [(100.0, 0.01), (100.0, 0.002), (30.0, 0.01), (300.0, 0.01)])
def test_step_response_matches_discrete_closed_form(gain, dt):
    """Constant external force from t = 0: r_k = n0 (1 - beta^k), beta = (1 - a)/(1 + a)."""
    ticks = 60
    v, c = np.array([0.3, -0.1, 0.0]), np.array([0.05, 0.02, 0.0])
    r, _ = _run(params(gain), *constant_push(v, c, dt, ticks), dt)
    n0 = -v @ c
    a = 0.5 * gain * dt
    k = np.arange(1, ticks + 1)
    expected = n0 * (1 - ((1 - a) / (1 + a)) ** k)
    np.testing.assert_allclose(r, expected, rtol=1e-5, atol=1e-5 * abs(n0))


def test_step_response_tends_to_continuous_first_order():
    """G dt = 0.01: the Tustin pole is e^{-G dt} up to (G dt)^3/12, so r_k matches
    n0 (1 - e^{-G t_k}) to ~ (G dt)^2 / 12 ~ 1e-5 of n0."""
    gain, dt, ticks = 100.0, 1e-4, 600
    v, c = np.array([0.3, 0.0, 0.0]), np.array([0.05, 0.0, 0.0])
    r, _ = _run(params(gain), *constant_push(v, c, dt, ticks), dt)
    n0 = -v @ c
    t = np.arange(1, ticks + 1) * dt
    np.testing.assert_allclose(r, n0 * (1 - np.exp(-gain * t)), rtol=0, atol=1e-5 * abs(n0))


def test_increment_form_equals_report_integral_form():
    """residual_step (increments) == eq. (22) with the Tustin integral (25), on arbitrary inputs."""
    rng = np.random.default_rng(0)
    ticks, dt = 80, 0.01
    com_pos = np.array([0.0, 0.0, H]) + np.cumsum(rng.normal(0, 0.01, (ticks + 1, 3)), 0)
    com_vel = rng.normal(0, 0.3, (ticks + 1, 3))
    zmp = com_pos - np.array([0.0, 0.0, H]) + rng.normal(0, 0.03, (ticks + 1, 3))
    p = params(100.0)
    r, _ = _run(p, com_pos, com_vel, zmp, dt)
    np.testing.assert_allclose(r, report_form(p, com_pos, com_vel, zmp, dt), rtol=1e-4, atol=1e-5)


def test_real_lip_under_external_force_follows_eq_24():
    """Exact LIP motion (moving CoM, fixed ZMP, 3-D push incl. a vertical part): r tracks
    the continuous filter of n = p_c'^T F / (m eta^2); the error is second order in dt."""
    gain, t_end = 100.0, 0.4
    p0, v0 = np.array([0.01, -0.02, H + 0.0]), np.array([0.2, 0.1, 0.0])
    zmp, a_ext = np.array([0.0, 0.0, 0.0]), np.array([2.0, -1.5, 0.5])
    errors = []
    for dt in (4e-3, 2e-3):
        t = np.arange(int(round(t_end / dt)) + 1) * dt
        pos, vel = lip_closed_form(p0, v0, zmp, a_ext, t)
        r, _ = _run(params(gain), pos, vel, np.broadcast_to(zmp, pos.shape), dt)
        exact = filtered_power(p0, v0, zmp, a_ext, gain, t[1:])
        scale = np.max(np.abs(exact))
        errors.append(np.max(np.abs(r - exact)) / scale)
        # steady state: r ~ n, lagging by ~ n'/G = eta n / G (3.6 % here)
        n_end = vel[-1] @ a_ext / ETA**2
        assert abs(r[-1] - n_end) < 0.05 * abs(n_end)
    assert errors[0] < 1e-3 and errors[1] < 2.5e-4, errors  # measured 2.0e-4, 5.0e-5
    assert 3.0 < errors[0] / errors[1] < 5.0, errors  # Tustin is second order


def test_no_external_force_residual_is_zero():
    gain, dt, ticks = 100.0, CFG.dt_s, 60
    # standing still on the ZMP: exactly zero
    still = np.broadcast_to(np.array([0.0, 0.0, H]), (ticks + 1, 3))
    r, flagged = _run(params(gain), still, np.zeros_like(still), still - np.array([0, 0, H]), dt)
    assert np.all(r == 0.0) and not flagged.any()
    # free LIP motion (diverging from a fixed ZMP): n = 0; only the trapezoid's
    # dt^2 eta^2 / 12 ~ 1e-4 relative error on the integral of P remains
    t = np.arange(ticks + 1) * dt
    p0, v0, zmp = np.array([0.02, -0.01, H]), np.array([0.1, 0.05, 0.0]), np.zeros(3)
    pos, vel = lip_closed_form(p0, v0, zmp, np.zeros(3), t)
    r, flagged = _run(params(gain), pos, vel, np.broadcast_to(zmp, pos.shape), dt)
    power = np.sum(vel * (pos - zmp), -1)
    assert np.max(np.abs(r)) < 1e-3 * np.max(np.abs(power))
    assert not flagged.any()


def test_flag_rises_window_minus_one_ticks_after_crossing():
    gain, dt, ticks, window = 100.0, 0.01, 40, 5
    v, c = np.array([0.3, 0.0, 0.0]), np.array([-0.1, 0.0, 0.0])
    n0 = -v @ c  # 0.03 m^2/s
    threshold = 0.9 * n0
    beta = (1 - 0.5 * gain * dt) / (1 + 0.5 * gain * dt)
    r_closed = n0 * (1 - beta ** np.arange(1, ticks + 1))
    first_above = int(np.argmax(r_closed > threshold))  # index into the step outputs
    r, flagged = _run(params(gain, threshold, window), *constant_push(v, c, dt, ticks), dt)
    assert int(np.argmax(r > threshold)) == first_above
    assert int(np.argmax(flagged)) == first_above + window - 1
    assert flagged[first_above + window - 1:].all() and not flagged[:first_above + window - 1].any()


def test_short_spike_does_not_flag():
    """A push over 2 ticks: |r| well above threshold, but for fewer than `window` ticks
    (3 here: the Tustin pole 1/3 at G dt = 1 lets r decay within ~2 ticks)."""
    gain, dt, ticks, window = 100.0, 0.01, 30, 5
    v = np.array([0.3, 0.0, 0.0])
    pos, vel, zmp = constant_push(v, np.array([-0.5, 0.0, 0.0]), dt, ticks, t_on=10)
    zmp[12:] = pos[12:] - np.array([0.0, 0.0, H])  # force off again (n0 = 0.15 m^2/s)
    threshold = 0.04
    r, flagged = _run(params(gain, threshold, window), pos, vel, zmp, dt)
    above = np.abs(r) > threshold
    assert np.max(np.abs(r)) > 2.5 * threshold
    assert 0 < above.sum() < window
    assert not flagged.any()
    # the same push held for longer does flag
    pos, vel, zmp = constant_push(v, np.array([-0.5, 0.0, 0.0]), dt, ticks, t_on=10)
    _, flagged = _run(params(gain, threshold, window), pos, vel, zmp, dt)
    assert flagged.any()


def test_window_flag_persistence_rule():
    """flagged <=> |r| > threshold on each of the last W ticks (sign of r irrelevant)."""
    p = params(threshold=1.0, window=3)
    seq = np.array([0, 2, -2, 0.5, 2, 2, -2, 2, 1.0, 3, 3, 3])
    count, got = jnp.zeros((), jnp.int32), []
    for r in seq:
        count, flagged = residual.window_flag(p, count, jnp.float32(r))
        got.append(bool(flagged))
    above = np.abs(seq) > 1.0
    want = [bool(k >= 2 and above[k - 2:k + 1].all()) for k in range(len(seq))]
    assert got == want


def test_unprimed_init_skips_first_tick():
    dt, ticks = 0.01, 20
    inputs = constant_push([0.3, 0.0, 0.0], [0.05, 0.0, 0.0], dt, ticks)
    primed, _ = _run(params(), *inputs, dt)
    # unprimed: the first step only records tick 0 (r = 0), then the primed sequence follows
    lagged, _ = _run(params(), *[np.concatenate([x[:1], x]) for x in inputs], dt, primed=False)
    assert lagged[0] == 0.0
    np.testing.assert_allclose(lagged[1:], primed, rtol=1e-6)


def test_vmap_matches_per_env():
    dt, ticks, batch = 0.01, 25, 4
    rng = np.random.default_rng(1)
    seqs = [constant_push(rng.normal(0, 0.3, 3), rng.normal(0, 0.05, 3), dt, ticks,
                          t_on=int(rng.integers(0, 10))) for _ in range(batch)]
    gains = np.array([50.0, 100.0, 150.0, 200.0], np.float32)
    thresholds = np.array([0.001, 0.002, 0.003, 0.004], np.float32)
    per_env = [_run(params(float(gains[b]), float(thresholds[b])), *seqs[b], dt) for b in range(batch)]

    def one(gain, threshold, pos, vel, zmp):
        p = residual.ResidualParams(gain=gain, threshold=threshold, eta=ETA, g=CFG.g, window=5)
        return run(p, pos, vel, zmp, dt)

    stacked = [np.stack([s[i] for s in seqs]) for i in range(3)]
    r_b, f_b = jax.jit(jax.vmap(one))(gains, thresholds, *stacked)
    # equal up to float32 rounding (XLA fuses the batched and single programs differently)
    np.testing.assert_allclose(r_b, np.stack([x[0] for x in per_env]), rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(f_b, np.stack([x[1] for x in per_env]))
    assert f_b.any() and not f_b.all()


def test_make_params_validates():
    with pytest.raises(ValueError):
        params(window=0)
    with pytest.raises(ValueError):
        params(gain=0.0)


def force_params(gain=100.0, threshold=1.0, window=1):
    return residual.make_residual_params(CFG, gain=gain, threshold=threshold, window=window, kind="force")


@pytest.mark.parametrize("gain,dt", [(100.0, 0.01), (30.0, 0.002)])
def test_force_kind_step_response_is_the_external_acceleration(gain, dt):
    """The force kind on the constant-force glide: the LIP predicts eta^2 c, the CoM does not
    accelerate, so the external force per unit mass is -eta^2 c_xy, and r_k = -eta^2 c_xy
    (1 - beta^k) (the energy kind's recursion, per axis). v is across c here, so the energy
    residual n0 = -v.c is 0: the energy observer cannot see this force at all."""
    ticks = 60
    v, c = np.array([0.0, 0.3, 0.0]), np.array([0.05, 0.0, 0.0])
    energy_r, _ = _run(params(gain), *constant_push(v, c, dt, ticks), dt)
    assert np.max(np.abs(energy_r)) < 1e-6
    half = 0.5 * ETA**2 * 0.05
    force_r, flagged = _run(force_params(gain, threshold=half), *constant_push(v, c, dt, ticks), dt)
    a = 0.5 * gain * dt
    k = np.arange(1, ticks + 1)[:, None]
    expected = -ETA**2 * c[:2] * (1 - ((1 - a) / (1 + a)) ** k)
    np.testing.assert_allclose(force_r, expected, rtol=1e-5, atol=1e-5 * ETA**2 * 0.05)
    # window 1: flagged from the first tick |r| exceeds the threshold (half the force)
    above = np.linalg.norm(expected, axis=-1) > 0.5 * ETA**2 * 0.05
    np.testing.assert_array_equal(flagged, above)


def test_force_kind_impulse_peak_by_hand():
    """A velocity jump dv over one tick (a 1-tick push of F = m dv / dt) on a CoM otherwise
    at rest on its ZMP: r jumps to G dv / (1 + G dt / 2) on that tick and decays by the
    pole beta = (1 - a) / (1 + a) on every tick after it."""
    gain, dt, ticks = 100.0, 0.01, 8
    dv = np.array([0.06, -0.08, 0.0])  # 0.1 m/s: a 1-tick 380 N push on 38 kg
    com_vel = np.zeros((ticks + 1, 3))
    com_vel[3:] = dv
    # the CoM stays (to first order) over its ZMP: no LIP acceleration on any tick
    com_pos = np.broadcast_to(np.array([0.0, 0.0, H]), (ticks + 1, 3))
    zmp = com_pos - np.array([0.0, 0.0, H])
    r, flagged = _run(force_params(gain, threshold=3.0), com_pos, com_vel, zmp, dt)
    a = 0.5 * gain * dt
    beta = (1 - a) / (1 + a)
    peak = gain * dv[:2] / (1 + a)  # 6.67 m/s^2 in norm
    expected = np.zeros((ticks, 2))
    expected[2:] = peak * beta ** np.arange(ticks - 2)[:, None]
    np.testing.assert_allclose(r, expected, rtol=1e-5, atol=1e-6)
    # |r| = 6.67 then 2.22: flagged on the push's tick only, at 3 m/s^2
    np.testing.assert_array_equal(flagged, np.arange(ticks) == 2)


def test_observer_kind_is_checked():
    with pytest.raises(ValueError, match="observer kind 'momentum'"):
        residual.make_residual_params(CFG, kind="momentum")
    state = residual.init_residual(force_params())
    assert state.r.shape == (2,) and state.quantity.shape == (2,)
    assert residual.init_residual(params()).r.shape == ()
