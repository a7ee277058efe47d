"""IS-MPC (hrp4_mjx/control/ismpc.py on hrp4_mjx/control/qp.py) against an exact float64 oracle.

States come from a closed loop: a LIP with a 2.5% wrong eta on x/y, per-tick velocity
noise and random pushes, driven by the MPC itself (warm started tick to tick) along a
walking moving-constraint centre. The oracle is the same QP written independently in the
uncondensed form (states and inputs as variables, dynamics as equalities) and solved by
quadprog.

`python tests/test_ismpc.py` prints the error table at several iteration counts.
"""

from __future__ import annotations

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import quadprog

from hrp4_mjx.control import ismpc
from hrp4_mjx.control import qp as qp_lib
from hrp4_mjx.control.config import STEP_TIMINGS, ControllerConfig

CFG = ControllerConfig()
N = CFG.horizon
GZ = np.array([0.0, 0.0, -CFG.g])

# closed-loop scenario
WALK_TICKS = 600  # 200 ticks of first double support + 4 steps
SAMPLE_START, SAMPLE_EVERY = 24, 11  # 53 samples over the walk
VERTICAL_EVERY = 5  # the vertical axis (no active bounds: drift only) on every 5th sample
ETA_ERROR = 0.025  # relative error of the simulated LIP's eta (x, y)
NOISE_STD = (0.005, 0.005, 0.001)  # m/s per tick, velocity noise per axis
PUSH_PROB, PUSH_DV = 0.01, 0.05  # per tick and axis (x, y): a +-0.05 m/s kick

# accuracy bounds at the shipped iteration count (float32 vs float64 exact)
U0_TOL = 1e-3  # m/s, max over samples and axes
ZMP_TOL = 2e-4  # m, max over samples, axes and stages


# ----------------------------------------------------------------------------- helpers

def walking_centre(ticks: int, seed: int = 0, ss: int = 70, ds: int = 30, lateral: float = 0.1):
    """Moving-constraint centre (2, ticks) [x; y], m, of a straight walk.

    Footsteps alternate y = +lateral (left, the first support: the right foot swings
    first) / -lateral and advance 0.1-0.15 m per step. The first step is 2 (ss + ds)
    ticks of double support ramping from the feet midpoint (origin) to the first support
    foot; each later step is ss ticks on its support foot then ds ticks ramping linearly
    to the next footstep.
    """
    rng = np.random.default_rng(seed)
    steps = ticks // (ss + ds) + 2
    fx = np.concatenate([[0.0], np.cumsum(rng.uniform(0.1, 0.15, steps))])
    fy = lateral * np.where(np.arange(steps + 1) % 2 == 0, 1.0, -1.0)
    first = 2 * (ss + ds)
    ramp = np.arange(1, first + 1) / first
    cx, cy = [ramp * fx[0]], [ramp * fy[0]]
    ramp = np.arange(1, ds + 1) / ds
    for k in range(steps):
        cx += [np.full(ss, fx[k]), fx[k] + ramp * (fx[k + 1] - fx[k])]
        cy += [np.full(ss, fy[k]), fy[k] + ramp * (fy[k + 1] - fy[k])]
    return np.stack([np.concatenate(cx)[:ticks], np.concatenate(cy)[:ticks]])


def closed_loop(solver: ismpc.IsmpcSolver, ticks: int = WALK_TICKS, seed: int = 0):
    """Simulates the perturbed LIP driven by the MPC; returns per-tick records.

    Returns dict of numpy arrays over ticks: x0 (T, 3, 3), centre (T, 3, N), warm
    (IsmpcWarmStart with a leading T axis: the warm start each solve received), u (T, 3, N),
    zmp_traj (T, 3, N), primal/dual residuals (T,).
    """
    rng = np.random.default_rng(seed)
    centre = np.zeros((3, ticks + N + 1), np.float32)
    centre[:2] = walking_centre(ticks + N + 1, seed)
    noise = rng.standard_normal((ticks, 3)) * np.asarray(NOISE_STD)
    pushes = (rng.random((ticks, 3)) < PUSH_PROB) * rng.choice([-PUSH_DV, PUSH_DV], (ticks, 3))
    pushes[:, 2] = 0.0
    kicks = jnp.asarray(noise + pushes, jnp.float32)
    eta2_true = jnp.asarray([(CFG.eta * (1 + ETA_ERROR)) ** 2] * 2 + [CFG.eta**2], jnp.float32)
    dt = CFG.dt_s
    gz = jnp.asarray(GZ, jnp.float32)

    def tick(carry, inputs):
        x, warm = carry
        t, kick = inputs
        zc = jax.lax.dynamic_slice(centre, (0, t + 1), (3, N))
        out, new_warm = ismpc.solve_ismpc(solver, x, zc, warm)
        c, cd, z = x[:, 0], x[:, 1], x[:, 2]
        x_next = jnp.stack([c + dt * cd, cd + dt * (eta2_true * (c - z) + gz) + kick,
                            z + dt * out.zmp_vel], axis=1)
        rec = dict(x0=x, centre=zc, warm=warm, u=out.u, zmp_traj=out.zmp_traj,
                   primal=out.primal_residual, dual=out.dual_residual)
        return (x_next, new_warm), rec

    x_init = jnp.asarray([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [CFG.h, 0.0, 0.0]], jnp.float32)
    run = jax.jit(lambda: jax.lax.scan(tick, (x_init, ismpc.init_warm_start(solver)),
                                       (jnp.arange(ticks), kicks))[1])
    return jax.tree_util.tree_map(np.asarray, run())


def oracle_axis(s0, zc, gz, cfg: ControllerConfig = CFG, reg: float = 1e-9):
    """Exact float64 solution of one axis' IS-MPC QP in the uncondensed form.

    Variables [u_0..u_{N-1}, s_1..s_N] (s_k = [c, c_dot, zmp]_k), dynamics and the
    stability constraint as equalities, ZMP box as inequalities. quadprog needs a
    positive definite Hessian, so c and c_dot carry `reg` (their cost is 0 otherwise):
    its effect on u is O(reg |c|) ~ 1e-9.
    Returns u (N,), zmp (N,) for stages 1..N.
    """
    n, dt, eta, w, half = cfg.horizon, cfg.dt_s, cfg.eta, cfg.mpc_zmp_weight, cfg.foot_size / 2
    s0 = np.asarray(s0, np.float64)
    zc = np.asarray(zc, np.float64)
    nv = 4 * n
    a = np.array([[1.0, dt, 0.0], [dt * eta**2, 1.0, -dt * eta**2], [0.0, 0.0, 1.0]])
    b = np.array([0.0, 0.0, dt])
    drift = np.array([0.0, dt * gz, 0.0])
    hess = np.diag(np.concatenate([np.full(n, 2.0), np.tile([reg, reg, 2.0 * w], n)]))
    lin = np.zeros(nv)
    lin[n + 2::3] = 2.0 * w * zc
    eq = np.zeros((3 * n + 1, nv))
    rhs = np.zeros(3 * n + 1)
    for k in range(n):  # s_{k+1} - A s_k - B u_k = drift
        rows = slice(3 * k, 3 * k + 3)
        eq[rows, n + 3 * k:n + 3 * k + 3] = np.eye(3)
        eq[rows, k] = -b
        if k:
            eq[rows, n + 3 * (k - 1):n + 3 * k] = -a
            rhs[rows] = drift
        else:
            rhs[rows] = drift + a @ s0
    e = np.array([eta, 1.0, -eta])
    eq[-1, n + 3 * (n - 1):] = e
    rhs[-1] = e @ s0
    zsel = np.zeros((n, nv))
    zsel[np.arange(n), n + 2 + 3 * np.arange(n)] = 1.0
    cons = np.vstack([eq, zsel, -zsel]).T
    bounds = np.concatenate([rhs, zc - half, -(zc + half)])
    x = quadprog.solve_qp(hess, lin, cons, bounds, eq.shape[0])[0]
    return x[:n], x[n + 2::3]


def sample_errors(rec: dict, ticks) -> dict:
    """Per (sample, axis) errors of the recorded MPC solutions vs the oracle.

    x and y on every sample, z on every VERTICAL_EVERY-th (quadprog takes ~0.1 s each).
    """
    eu, ez = [], []
    for i, t in enumerate(ticks):
        for ax in (0, 1, 2) if i % VERTICAL_EVERY == 0 else (0, 1):
            u_ex, z_ex = oracle_axis(rec["x0"][t, ax], rec["centre"][t, ax], GZ[ax])
            eu.append(abs(float(rec["u"][t, ax, 0]) - u_ex[0]))
            ez.append(np.max(np.abs(rec["zmp_traj"][t, ax] - z_ex)))
    return dict(u0=np.array(eu), zmp=np.array(ez), primal=rec["primal"][ticks],
                dual=rec["dual"][ticks])


def _pct(v) -> str:
    p50, p95, pmax = np.percentile(v, [50, 95, 100])
    return f"{p50:.1e} / {p95:.1e} / {pmax:.1e}"


SAMPLES = np.arange(SAMPLE_START, WALK_TICKS, SAMPLE_EVERY)


# ----------------------------------------------------------------------------- fixtures

@pytest.fixture(scope="module")
def solver():
    return ismpc.make_ismpc(CFG)


@pytest.fixture(scope="module")
def walk(solver):
    return closed_loop(solver)


@pytest.fixture(scope="module")
def solve_jit():
    return jax.jit(ismpc.solve_ismpc)


# ----------------------------------------------------------------------------- tests

def test_generic_qp_matches_quadprog():
    """qp.py on a random QP with equality, two-sided and one-sided (inf) rows."""
    rng = np.random.default_rng(5)
    n, m_eq, m_in = 12, 2, 10
    half = rng.normal(size=(n, n))
    p = half @ half.T + 0.5 * np.eye(n)
    a = rng.normal(size=(m_eq + m_in, n))
    eq_rows = (3, 7)
    qp = qp_lib.make_admm_qp(p, a, eq_rows=eq_rows, rho=0.1)
    solve = jax.jit(lambda q, lo, hi: qp_lib.solve(qp, q, lo, hi, qp_lib.init_state(qp), 400))
    for _ in range(3):
        q = rng.normal(size=n)
        x_feas = rng.normal(size=n) * 0.3
        ax = a @ x_feas
        lo, hi = ax - rng.uniform(0.0, 0.5, m_eq + m_in), ax + rng.uniform(0.0, 0.5, m_eq + m_in)
        lo[1], hi[2] = -np.inf, np.inf
        lo[list(eq_rows)] = hi[list(eq_rows)] = ax[list(eq_rows)]
        state, info = solve(jnp.asarray(q), jnp.asarray(lo), jnp.asarray(hi))
        is_eq = np.isin(np.arange(m_eq + m_in), eq_rows)
        fin_lo, fin_hi = np.isfinite(lo) & ~is_eq, np.isfinite(hi) & ~is_eq
        cons = np.vstack([a[is_eq], a[fin_lo], -a[fin_hi]]).T
        bounds = np.concatenate([lo[is_eq], lo[fin_lo], -hi[fin_hi]])
        x_ex = quadprog.solve_qp(p, -q, cons, bounds, m_eq)[0]
        np.testing.assert_allclose(state.x, x_ex, atol=1e-4)
        np.testing.assert_allclose(a[is_eq] @ np.asarray(state.x, np.float64), lo[is_eq], atol=1e-5)
        assert float(info.primal_residual) < 1e-4 and float(info.dual_residual) < 1e-3


def test_walk_is_representative(walk):
    """The closed loop walks (CoM follows the footsteps) and is actually perturbed."""
    x0 = walk["x0"]
    assert np.all(np.isfinite(x0))
    centre_x_end = walk["centre"][-1, 0, 0]
    assert abs(x0[-1, 0, 0] - centre_x_end) < 0.15, "CoM x stays near the footsteps"
    assert np.max(np.abs(x0[:, 1, 0])) > 0.05, "lateral sway"
    # active ZMP bounds happen: some samples sit on the box edge
    edge = np.abs(walk["zmp_traj"][SAMPLES, :2] - walk["centre"][SAMPLES, :2])
    assert np.mean(np.max(edge, axis=-1) > CFG.foot_size / 2 - 1e-4) > 0.05


def test_oracle_matches_condensed_exact():
    """The uncondensed oracle agrees with an exact solve of the condensed QP (float64)."""
    mats = ismpc.condensed_matrices(CFG)
    rng = np.random.default_rng(3)
    for ax in range(3):
        s0 = np.array([0.01, 0.05, 0.02]) + (np.array([CFG.h, 0, 0]) if ax == 2 else 0.0)
        s0 = s0 + rng.normal(0, 0.01, 3)
        zc = np.full(N, 0.03 if ax < 2 else 0.0)
        u_ex, _ = oracle_axis(s0, zc, GZ[ax])
        q = mats["cost_lin"] @ (s0[2] - zc)
        e = np.array([CFG.eta, 1.0, -CFG.eta])
        b = e @ s0 - e @ mats["final_x0"] @ s0 - GZ[ax] * e @ mats["final_drift"]
        box = mats["box"]
        lo, hi = zc - CFG.foot_size / 2 - s0[2], zc + CFG.foot_size / 2 - s0[2]
        cons = np.vstack([mats["stab_row"][None], box, -box]).T
        u_c = quadprog.solve_qp(mats["P"], -q, cons, np.concatenate([[b], lo, -hi]), 1)[0]
        np.testing.assert_allclose(u_c, u_ex, atol=1e-7)


def test_oracle_closed_loop(walk):
    """Shipped float32 ADMM vs exact float64, on closed-loop walking states."""
    err = sample_errors(walk, SAMPLES)
    print(f"\n{CFG.mpc_admm_iters} iterations, rho {CFG.mpc_admm_rho} (p50 / p95 / max):"
          f"\n  u0 {_pct(err['u0'])} m/s\n  zmp {_pct(err['zmp'])} m"
          f"\n  primal {_pct(err['primal'])} m\n  dual {_pct(err['dual'])}")
    assert err["u0"].max() < U0_TOL
    assert err["zmp"].max() < ZMP_TOL
    # no false "not converged" on a feasible walk
    assert err["primal"].max() < CFG.mpc_primal_tol
    assert err["dual"].max() < CFG.mpc_dual_tol


def test_batching(solver, solve_jit, walk):
    """vmap over 8 robots equals 8 single calls."""
    ticks = SAMPLES[::8][:8]
    x0, zc = walk["x0"][ticks], walk["centre"][ticks]
    warm = jax.tree_util.tree_map(lambda v: v[ticks], walk["warm"])
    out_b, warm_b = jax.jit(jax.vmap(ismpc.solve_ismpc, in_axes=(None, 0, 0, 0)))(
        solver, x0, zc, warm)
    for i in range(len(ticks)):
        w_i = jax.tree_util.tree_map(lambda v, i=i: v[i], warm)
        out_i, warm_i = solve_jit(solver, x0[i], zc[i], w_i)
        for name in ("u", "zmp_traj", "com_pos", "com_vel", "com_acc"):
            np.testing.assert_allclose(getattr(out_b, name)[i], getattr(out_i, name),
                                       atol=1e-5, rtol=1e-5, err_msg=name)
        np.testing.assert_allclose(warm_b.y[i], warm_i.y, atol=1e-4, rtol=1e-4)


def test_gradient_matches_finite_differences(solver, walk):
    """d u_0 / d x0 through the unrolled ADMM equals the exact QP's sensitivity (central
    differences of the float64 oracle), at a walking state with active ZMP bounds."""
    active = np.abs(walk["zmp_traj"][SAMPLES, 1] - walk["centre"][SAMPLES, 1]) > CFG.foot_size / 2 - 1e-5
    t = SAMPLES[np.argmax(np.sum(active, axis=1) > 5)]
    warm = jax.tree_util.tree_map(lambda v: jnp.asarray(v[t]), walk["warm"])
    zc = jnp.asarray(walk["centre"][t])
    grad = np.asarray(jax.jit(jax.grad(lambda x: ismpc.solve_ismpc(solver, x, zc, warm)[0].zmp_vel[1]))(
        jnp.asarray(walk["x0"][t])))
    h, fd = 1e-5, []
    for j in range(3):
        step = np.eye(3)[j] * h
        up = oracle_axis(walk["x0"][t, 1] + step, walk["centre"][t, 1], 0.0)[0][0]
        down = oracle_axis(walk["x0"][t, 1] - step, walk["centre"][t, 1], 0.0)[0][0]
        fd.append((up - down) / (2 * h))
    np.testing.assert_allclose(grad[1], fd, rtol=2e-3, atol=1e-3)
    np.testing.assert_allclose(grad[[0, 2]], 0.0, atol=1e-6)  # axes are independent


def test_condensed_prediction_matches_rollout(solver):
    """Condensed maps (final state, ZMP, stability row, b) equal a forward-Euler rollout."""
    mats = ismpc.condensed_matrices(CFG)
    rng = np.random.default_rng(1)
    u = rng.normal(0.0, 0.3, (3, N))
    x0 = np.array([[0.3, 0.1, 0.32], [-0.05, 0.2, -0.02], [CFG.h + 0.01, -0.02, 0.001]])
    zc = np.zeros((3, N))
    zc[:2] = rng.normal(0.0, 0.05, (2, N))
    a, b_in = mats["A"], mats["B"]
    q, lo, _ = ismpc.qp_data(solver, jnp.asarray(x0, jnp.float32), jnp.asarray(zc, jnp.float32))
    e = np.array([CFG.eta, 1.0, -CFG.eta])
    for ax in range(3):
        s, traj = x0[ax].copy(), []
        for k in range(N):
            s = a @ s + b_in * u[ax, k] + np.array([0.0, CFG.dt_s * GZ[ax], 0.0])
            traj.append(s[2])
        s_n = mats["final_x0"] @ x0[ax] + mats["final_u"] @ u[ax] + GZ[ax] * mats["final_drift"]
        np.testing.assert_allclose(s_n, s, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(x0[ax, 2] + mats["box"] @ u[ax], traj, atol=1e-12)
        np.testing.assert_allclose(mats["stab_row"], e @ mats["final_u"], atol=1e-12)
        # stability row: a'u = b  <=>  e's_N = e's_0
        b_exact = e @ x0[ax] - e @ (s - mats["final_u"] @ u[ax])
        np.testing.assert_allclose(float(lo[ax, N]), b_exact, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(np.asarray(q[ax]), mats["cost_lin"] @ (x0[ax, 2] - zc[ax]),
                                   rtol=1e-5, atol=1e-5)
    # the solver's outputs: ZMP trajectory and stage-1 state are one Euler step each
    warm = ismpc.init_warm_start(solver).replace(u=jnp.asarray(np.roll(u, 1, axis=1), jnp.float32))
    out, _ = jax.jit(ismpc.solve_ismpc)(solver, jnp.asarray(x0, jnp.float32),
                                        jnp.asarray(zc, jnp.float32), warm)
    u_sol = np.asarray(out.u, np.float64)
    np.testing.assert_allclose(out.zmp_traj, x0[:, 2:3] + CFG.dt_s * np.cumsum(u_sol, 1), atol=1e-5)
    s1 = (a @ x0.T).T + np.outer(u_sol[:, 0], b_in) + np.outer(GZ * CFG.dt_s, [0.0, 1.0, 0.0])
    np.testing.assert_allclose(out.com_pos, s1[:, 0], atol=1e-6)
    np.testing.assert_allclose(out.com_vel, s1[:, 1], atol=1e-6)
    np.testing.assert_allclose(out.zmp_pos, s1[:, 2], atol=1e-6)
    np.testing.assert_allclose(out.com_acc, CFG.eta**2 * (s1[:, 0] - s1[:, 2]) + GZ, atol=1e-4)
    np.testing.assert_allclose(out.zmp_vel, u_sol[:, 0])


def test_rest_on_centre_gives_zero_input(solver, solve_jit):
    """At rest on the constraint centre, far from the origin, the solution is u = 0."""
    px, py = 3.7, -1.2
    x0 = jnp.asarray([[px, 0.0, px], [py, 0.0, py], [CFG.h, 0.0, 0.0]], jnp.float32)
    zc = jnp.asarray(np.stack([np.full(N, px), np.full(N, py), np.zeros(N)]), jnp.float32)
    out, _ = solve_jit(solver, x0, zc, ismpc.init_warm_start(solver))
    np.testing.assert_allclose(out.u, 0.0, atol=1e-5)
    np.testing.assert_allclose(out.com_acc, 0.0, atol=1e-4)
    assert not bool(ismpc.not_converged(solver, out))


@pytest.mark.parametrize("case", ["com_outside", "com_far_outside", "huge_velocity"])
def test_infeasible_flags_not_converged(solver, solve_jit, case):
    """Problems with no ZMP plan inside the boxes end with residuals above the thresholds."""
    x0 = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.1], [CFG.h, 0.0, 0.0]])
    if case == "com_outside":
        x0[0, 0] = 0.1  # CoM at rest 5 cm beyond the front edge of the foot
    elif case == "com_far_outside":
        x0[0, 0] = 0.5
    else:
        x0[1, 1] = 3.0  # 3 m/s sideways
    zc = np.stack([np.zeros(N), np.full(N, 0.1), np.zeros(N)])
    with pytest.raises(ValueError, match="inconsistent"):  # truly infeasible
        oracle_axis(x0[0 if case != "huge_velocity" else 1], zc[0 if case != "huge_velocity" else 1], 0.0)
    out, _ = solve_jit(solver, jnp.asarray(x0, jnp.float32), jnp.asarray(zc, jnp.float32),
                       ismpc.init_warm_start(solver))
    assert bool(ismpc.not_converged(solver, out)), (out.primal_residual, out.dual_residual)
    assert float(out.primal_residual) > 10 * CFG.mpc_primal_tol
    assert np.all(np.isfinite(np.asarray(out.u)))


def test_large_feasible_correction_not_flagged(solver, solve_jit):
    """ZMP 0.35 m off its box is feasible (u is unbounded: the ZMP jumps back in one
    tick): it must be solved accurately and not flagged."""
    x0 = np.array([[0.0, 0.0, 0.4], [0.1, 0.0, 0.1], [CFG.h, 0.0, 0.0]])
    zc = np.stack([np.zeros(N), np.full(N, 0.1), np.zeros(N)])
    out, _ = solve_jit(solver, jnp.asarray(x0, jnp.float32), jnp.asarray(zc, jnp.float32),
                       ismpc.init_warm_start(solver))
    u_ex, z_ex = oracle_axis(x0[0], zc[0], 0.0)
    assert not bool(ismpc.not_converged(solver, out)), (out.primal_residual, out.dual_residual)
    np.testing.assert_allclose(out.u[0, 0], u_ex[0], rtol=1e-4)
    np.testing.assert_allclose(out.zmp_traj[0], z_ex, atol=ZMP_TOL)


def _report(iters_list=(25, 50, 100, 200), rhos=(CFG.mpc_admm_rho,)):
    """Error table of the closed-loop walk at several iteration counts / rhos."""
    for rho in rhos:
        for iters in iters_list:
            cfg = dataclasses.replace(CFG, mpc_admm_iters=iters, mpc_admm_rho=rho)
            rec = closed_loop(ismpc.make_ismpc(cfg))
            err = sample_errors(rec, SAMPLES)
            print(f"rho {rho:<6} iters {iters:<4} u0 {_pct(err['u0'])} | zmp {_pct(err['zmp'])} | "
                  f"primal {_pct(err['primal'])} | dual {_pct(err['dual'])}")


if __name__ == "__main__":
    import sys

    rhos = tuple(float(v) for v in sys.argv[1:]) or (CFG.mpc_admm_rho,)
    _report(rhos=rhos)


# ---- infeasible ticks recorded from a real walk -------------------------------------------
# scripts/record_ismpc_infeasible.py: HRP-4, the report's timing, a 700 N one-tick push on
# the torso at tick 300; from tick ~309 no ZMP plan inside the boxes meets the stability
# constraint, and the walk goes on (as in the environment) until the robot falls.
INFEASIBLE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "ismpc_infeasible.npz")
REPORT_CFG = ControllerConfig(**STEP_TIMINGS["report"])


def _replay(cfg: ControllerConfig, cold_duals: bool = False):
    """The recorded ticks through the solver, warm-started tick to tick as in the walk
    (cold_duals: the multipliers restart from 0 on every tick). Returns per tick: u0 (3,),
    com_acc (3,), primal residual, max |u|, max |y|, the finite flag, and the u, z of
    every 15th tick for the oracle."""
    rec = np.load(INFEASIBLE)
    solver = ismpc.make_ismpc(cfg)

    def run(x0s, centres):
        def tick(warm, xs):
            if cold_duals:
                warm = warm.replace(y=jnp.zeros_like(warm.y))
            out, warm = ismpc.solve_ismpc(solver, xs[0], xs[1], warm)
            finite = jnp.all(jnp.isfinite(out.u)) & jnp.all(jnp.isfinite(warm.y)) & jnp.all(
                jnp.isfinite(warm.z))
            return warm, dict(u0=out.u[:, 0], com_acc=out.com_acc, primal=out.primal_residual,
                              u_max=jnp.max(jnp.abs(out.u)), y_max=jnp.max(jnp.abs(warm.y)),
                              finite=finite, u=out.u, zmp=out.zmp_traj,
                              flagged=ismpc.not_converged(solver, out))
        return jax.lax.scan(tick, ismpc.init_warm_start(solver), (x0s, centres))[1]

    out = jax.jit(run)(jnp.asarray(rec["x0"]), jnp.asarray(rec["centres"]))
    return jax.tree_util.tree_map(np.asarray, out), rec, solver


def exact_soft_axis(cfg: ControllerConfig, solver, x0, zc, axis: int, weight: float):
    """Exact float64 solution (quadprog) of one axis' IS-MPC QP with a soft ZMP box:
    variables [u (N), s (N)], min 0.5 u'Pu + q'u + (M/2) s's, l - s <= box u <= h + s,
    the stability row exact. Returns u (N,)."""
    mats = ismpc.condensed_matrices(cfg)
    n = cfg.horizon
    q, lo, hi = (np.asarray(v, np.float64)[axis] for v in ismpc.qp_data(solver, x0, zc))
    hess = np.zeros((2 * n, 2 * n))
    hess[:n, :n] = mats["P"]
    hess[n:, n:] = weight * np.eye(n)
    eye = np.eye(n)
    cons = np.vstack([np.hstack([mats["stab_row"], np.zeros(n)])[None],
                      np.hstack([mats["box"], eye]), np.hstack([-mats["box"], eye])])
    bounds = np.concatenate([[lo[n]], lo[:n], -hi[:n]])
    return quadprog.solve_qp(hess, -np.concatenate([q, np.zeros(n)]), cons.T, bounds, meq=1)[0][:n]


def test_recorded_ticks_are_infeasible():
    """The recording holds what it claims: feasible ticks before the push, then a long
    stretch where even the exact least-violation plan leaves the box (an LP)."""
    from hrp4_mjx.control.feasibility import least_box_violation

    rec = np.load(INFEASIBLE)
    solver = ismpc.make_ismpc(REPORT_CFG)
    violation = [least_box_violation(REPORT_CFG, solver, rec["x0"][t], rec["centres"][t]).max()
                 for t in (0, 60, 100, 140)]
    assert violation[0] < 1e-6
    assert all(v > 0.02 for v in violation[1:]), violation


def test_least_box_violation_is_the_lp_optimum():
    """The LP's d: 0 on the feasible recorded tick; with every box centre moved 1 m away
    (the stability row still pins the plan to the CoM), over 0.1 m on both axes, and no
    plan that meets the stability row (50 random ones per axis) leaves the box by less."""
    from hrp4_mjx.control.feasibility import least_box_violation

    rec = np.load(INFEASIBLE)
    solver = ismpc.make_ismpc(REPORT_CFG)
    x0, zc = rec["x0"][0], rec["centres"][0]
    assert least_box_violation(REPORT_CFG, solver, x0, zc).max() < 1e-6
    far = np.array(zc, np.float32)
    far[:2] += 1.0  # every centre 1 m off: no plan inside the box meets the stability row
    d = least_box_violation(REPORT_CFG, solver, x0, far)
    assert np.all(d > 0.1), d
    mats = ismpc.condensed_matrices(REPORT_CFG)
    _, lo, hi = (np.asarray(v, np.float64) for v in ismpc.qp_data(solver, x0, far))
    rng = np.random.default_rng(0)
    n = REPORT_CFG.horizon
    for ax in range(2):  # no plan meeting the stability row does better than d (random ones)
        row = np.asarray(mats["stab_row"], np.float64)
        for _ in range(50):
            u = rng.normal(size=n)
            u += (lo[ax, n] - row @ u) / (row @ row) * row  # onto a'u = b
            z = mats["box"] @ u
            assert np.max(np.maximum(z - hi[ax, :n], lo[ax, :n] - z)) >= d[ax] - 1e-9


def test_hard_box_iterate_on_infeasible_ticks_is_finite_and_usable():
    """The shipped (hard-box) ADMM on 120 infeasible ticks: no NaN; the commands the
    controller uses (u_0, the CoM acceleration) stay bounded, and the CoM acceleration
    hardly depends on the multipliers, which grow with the violation (warm-started duals
    vs duals restarted every tick)."""
    out, rec, solver = _replay(REPORT_CFG)
    cold, _, _ = _replay(REPORT_CFG, cold_duals=True)
    infeasible = out["primal"] > REPORT_CFG.mpc_primal_tol
    assert out["finite"].all() and cold["finite"].all()
    assert infeasible.sum() >= 100 and out["flagged"][infeasible].all()
    assert not out["flagged"][:20].any()  # before the push
    assert np.abs(out["com_acc"][:, :2]).max() < 3.0  # m/s^2
    assert np.abs(out["u0"][:, :2]).max() < 20.0  # m/s (the ZMP jumps at most 0.2 m a tick)
    # the CoM acceleration the ID tracks hardly depends on them
    diff = np.abs(out["com_acc"] - cold["com_acc"])
    assert np.percentile(diff, 99) < 0.05 and diff.max() < 0.3, (np.percentile(diff, 99), diff.max())
    print(f"\n[hard box, {infeasible.sum()} infeasible ticks] max |y| {out['y_max'].max():.2e}, "
          f"max |u| {out['u_max'].max():.1f} m/s, max |u0| {np.abs(out['u0'][:, :2]).max():.2f} m/s, "
          f"max |com_acc| {np.abs(out['com_acc'][:, :2]).max():.2f} m/s^2")


@pytest.mark.parametrize("weight,coords", [(1e3, "zmp"), (1e4, "zmp"), (1e3, "input")])
def test_soft_box_matches_exact_soft_qp_on_infeasible_ticks(weight, coords):
    """With a soft ZMP box the same ticks have a solution: the ADMM iterate (in either of
    its coordinates) equals the exact float64 solution of the soft-constrained QP, and its
    multipliers stay bounded by weight x the violation."""
    cfg = dataclasses.replace(REPORT_CFG, mpc_box_soft_weight=weight, mpc_admm_coords=coords)
    out, rec, solver = _replay(cfg)
    assert out["finite"].all()
    worst_u0 = worst_zmp = 0.0
    for t in range(0, len(rec["x0"]), 15):
        for ax in range(2):
            u_ex = exact_soft_axis(cfg, solver, rec["x0"][t], rec["centres"][t], ax, weight)
            z_ex = rec["x0"][t][ax, 2] + cfg.dt_s * np.cumsum(u_ex)
            worst_u0 = max(worst_u0, abs(out["u0"][t, ax] - u_ex[0]))
            worst_zmp = max(worst_zmp, np.abs(out["zmp"][t, ax] - z_ex).max())
    print(f"\n[soft box M={weight:g}] |u0 - exact| max {worst_u0:.2e} m/s, |zmp - exact| max "
          f"{worst_zmp:.2e} m, max |y| {out['y_max'].max():.1f}")
    assert worst_u0 < 5e-4 and worst_zmp < 5e-5
    assert out["y_max"].max() <= weight * (out["primal"].max() + 1e-3)


def test_vertical_closed_form_matches_admm_and_exact(solver, walk):
    """The vertical axis' closed form (the default) against the exact QP (quadprog, box
    included) and against the same axis run through the ADMM, on closed-loop states
    (CoM 1-2 mm off h, vertical velocity noise)."""
    assert solver.vertical is not None
    admm = ismpc.make_ismpc(dataclasses.replace(CFG, mpc_vertical="admm"))
    assert admm.vertical is None
    run = jax.jit(jax.vmap(lambda s, x0, c, w: ismpc.solve_ismpc(s, x0, c, w)[0], in_axes=(None, 0, 0, 0)))
    ticks = SAMPLES[::3]
    x0 = jnp.asarray(walk["x0"][ticks], jnp.float32)
    centre = jnp.asarray(walk["centre"][ticks], jnp.float32)
    warm = jax.tree_util.tree_map(lambda v: v[ticks], walk["warm"])
    closed, iterated = run(solver, x0, centre, warm), run(admm, x0, centre, warm)
    for i, t in enumerate(ticks):
        u_ex, z_ex = oracle_axis(walk["x0"][t, 2], walk["centre"][t, 2], GZ[2])
        np.testing.assert_allclose(closed.u[i, 2], u_ex, atol=1e-5)
        np.testing.assert_allclose(closed.zmp_traj[i, 2], z_ex, atol=1e-6)
    np.testing.assert_allclose(closed.u[:, 2], iterated.u[:, 2], atol=1e-5)
    # the horizontal axes are the same ADMM problem either way; a (2, N) GEMM rounds
    # differently from a (3, N) one (measured: up to 4e-6 m/s after 50 iterations)
    np.testing.assert_allclose(closed.u[:, :2], iterated.u[:, :2], atol=2e-5)
    assert float(jnp.max(closed.dual_residual)) < CFG.mpc_dual_tol


def test_vertical_closed_form_reports_a_box_it_would_leave(solver, solve_jit):
    """The closed form leaves the vertical box out: with the vertical ZMP 0.2 m off the
    ground (outside its +-foot_size/2 box, so the exact QP's box is active) its answer is
    not the exact one, and that must show up as a primal residual, not pass silently."""
    x0 = jnp.asarray([[0.0, 0.0, 0.0], [0.1, 0.0, 0.1], [CFG.h + 0.2, 0.0, 0.2]], jnp.float32)
    zc = jnp.asarray(np.stack([np.zeros(N), np.full(N, 0.1), np.zeros(N)]), jnp.float32)
    out, _ = solve_jit(solver, x0, zc, ismpc.init_warm_start(solver))
    assert float(out.primal_residual) > 10 * CFG.mpc_primal_tol
    assert bool(ismpc.not_converged(solver, out))


def test_zmp_and_input_coordinates_run_the_same_iteration(solver, walk):
    """The ADMM on the ZMP offsets (the default) and on the condensed inputs are one
    iteration in two coordinates: from the same warm starts, on closed-loop states with
    active boxes, they return the same inputs, multipliers and residuals to float32
    rounding (measured: u within 2e-5 m/s over a whole closed loop)."""
    assert solver.zmp is not None and solver.qp is None
    inputs = ismpc.make_ismpc(dataclasses.replace(CFG, mpc_admm_coords="input"))
    assert inputs.qp is not None and inputs.zmp is None
    run = jax.jit(jax.vmap(ismpc.solve_ismpc, in_axes=(None, 0, 0, 0)))
    x0 = jnp.asarray(walk["x0"][SAMPLES], jnp.float32)
    centre = jnp.asarray(walk["centre"][SAMPLES], jnp.float32)
    warm = jax.tree_util.tree_map(lambda v: v[SAMPLES], walk["warm"])
    (zmp, w_zmp), (inp, w_inp) = run(solver, x0, centre, warm), run(inputs, x0, centre, warm)
    np.testing.assert_allclose(zmp.u, inp.u, atol=5e-5)
    np.testing.assert_allclose(zmp.zmp_traj, inp.zmp_traj, atol=1e-6)
    np.testing.assert_allclose(w_zmp.y[:, :2, :N], w_inp.y[:, :2, :N], atol=1e-3, rtol=1e-3)
    np.testing.assert_allclose(w_zmp.z, w_inp.z, atol=1e-6)
    np.testing.assert_allclose(zmp.primal_residual, inp.primal_residual, atol=1e-5)
    np.testing.assert_allclose(zmp.dual_residual, inp.dual_residual, atol=2e-4, rtol=0.05)
    # not a vacuous comparison: the boxes are active on these states, so the multipliers
    # are not all zero
    assert float(jnp.max(jnp.abs(w_inp.y[:, :2, :N]))) > 1e-3
