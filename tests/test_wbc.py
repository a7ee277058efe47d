"""Whole-body ID QP (hrp4_mjx.control.wbc) against the exact float64 oracle (tests/id_oracle.py).

Problem sets (built from C MuJoCo, see id_oracle.make_problems), half double and half
single support (left and right swing):
  walk:   states near the walking posture, support soles flat on the floor;
  stress: the same with task accelerations x4 (CoP saturation, unloaded support feet);
  tilted: leg joints perturbed too, so the two soles are tilted from each other
          (unrealistic double support, large internal yaw moments);
  recorded (optional): tests/data/id_states.npz with the IdProblem fields stacked, e.g.
          ticks recorded from a walk; skipped when the file is absent.
"""

from __future__ import annotations

import dataclasses
import os

import id_oracle as oracle
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrp4_mjx import ControllerConfig
from hrp4_mjx.control.wbc import IdProblem, cone_matrix, solve_id

CFG = ControllerConfig()
RECORDED = os.path.join(os.path.dirname(os.path.abspath(__file__)), "data", "id_states.npz")
SETS = dict(walk=dict(n=320, seed=0), stress=dict(n=160, seed=1, acc_scale=4.0),
            tilted=dict(n=80, seed=2, flat_contacts=False))
FIELDS = ("mass_matrix", "bias", "task_jac", "task_acc", "task_weight", "contact_jac",
          "contact_active")


def _to_problem(ps: dict, dtype) -> IdProblem:
    return IdProblem(**{k: jnp.asarray(ps[k], dtype) for k in FIELDS})


def _take(ps: dict, idx) -> dict:
    return {k: v[idx] for k, v in ps.items()}


@pytest.fixture(scope="module")
def model():
    return oracle.load_model()


@pytest.fixture(scope="module")
def problem_sets(model):
    sets = {name: oracle.make_problems(model=model, **kw) for name, kw in SETS.items()}
    if os.path.exists(RECORDED):
        with np.load(RECORDED) as f:
            sets["recorded"] = {k: np.asarray(f[k], np.float64) for k in FIELDS}
    return sets


@pytest.fixture(scope="module")
def oracle_solutions(problem_sets):
    return {name: oracle.solve_oracle_batch(ps, CFG.mu, CFG.foot_size, CFG.wrench_reg)
            for name, ps in problem_sets.items()}


@pytest.fixture(scope="module")
def solve_batch():
    return jax.jit(jax.vmap(lambda p: solve_id(p, CFG)))


def _solve_all(problem_sets, solve_batch, dtype):
    """One batched call over all sets (one compile per dtype); results split per set."""
    names = list(problem_sets)
    stacked = {k: np.concatenate([problem_sets[n][k] for n in names]) for k in FIELDS}
    sol = jax.device_get(solve_batch(_to_problem(stacked, dtype)))
    out, start = {}, 0
    for n in names:
        m = problem_sets[n]["task_acc"].shape[0]
        out[n] = jax.tree_util.tree_map(lambda x, a=start, b=start + m: np.asarray(x[a:b]), sol)
        start += m
    return out


@pytest.fixture(scope="module")
def solutions32(problem_sets, solve_batch):
    return _solve_all(problem_sets, solve_batch, jnp.float32)


@pytest.fixture(scope="module")
def solutions64(problem_sets, solve_batch):
    with jax.enable_x64(True):
        return _solve_all(problem_sets, solve_batch, jnp.float64)


def _set_names():
    return list(SETS) + ["recorded"]


def _maybe_skip(name, problem_sets):
    if name not in problem_sets:
        pytest.skip(f"{RECORDED} not present")


def test_oracle_is_tight(problem_sets, oracle_solutions):
    """quadprog's KKT residuals are at rounding level and the swing wrench is exactly 0."""
    for name, ref in oracle_solutions.items():
        assert ref["kkt"].max() < 1e-9, name
        assert ref["base_residual"].max() < 1e-9, name
        swing = problem_sets[name]["contact_active"] < 0.5
        assert np.all(ref["wrench"][swing] == 0.0), name


@pytest.mark.parametrize("name", _set_names())
def test_float64_matches_oracle(name, problem_sets, oracle_solutions, solutions64):
    """Two independent exact methods (quadprog on the 42-variable QP, the reduced solver in
    float64) agree to ~1e-10 N*m: the oracle is tight and the reduction exact."""
    _maybe_skip(name, problem_sets)
    sol, ref = solutions64[name], oracle_solutions[name]
    err = np.abs(sol.tau - ref["tau"]).max()
    print(f"\n[{name}] float64 max |tau - oracle| = {err:.2e} N*m, "
          f"max |w - oracle| = {np.abs(sol.wrench - ref['wrench']).max():.2e}")
    assert err < 1e-6
    assert np.all(sol.ok) and np.all(sol.polished)


@pytest.mark.parametrize("name", _set_names())
def test_float32_torques_match_oracle(name, model, problem_sets, oracle_solutions, solutions32):
    _maybe_skip(name, problem_sets)
    sol, ref = solutions32[name], oracle_solutions[name]
    limit = model.actuator_ctrlrange[:, 1]
    err = np.abs(sol.tau.astype(np.float64) - ref["tau"])  # (n, nu) N*m
    per_state = err.max(axis=1)
    p50, p95, pmax = np.percentile(per_state, 50), np.percentile(per_state, 95), per_state.max()
    worst_pct = 100.0 * (err / limit).max()
    print(f"\n[{name}] float32 |tau - oracle| (max over joints) p50 {p50:.2e} p95 {p95:.2e} "
          f"max {pmax:.2e} N*m; worst {worst_pct:.4f}% of limit; polished "
          f"{sol.polished.mean():.4f}; ok {sol.ok.mean():.4f}; "
          f"max pre-clip cone violation {sol.cone_violation.max():.1e}")
    assert per_state.shape[0] >= 80
    assert p95 <= 1.0  # specification
    assert worst_pct <= 2.0  # specification
    assert np.all(sol.ok)
    # regression guards, ~10x above the measured values
    assert p95 <= 0.05
    assert pmax <= 0.5
    assert sol.polished.mean() >= 0.98


@pytest.mark.parametrize("kind", ["jnp", "library"])
def test_linalg_kernels(kind, model, problem_sets, oracle_solutions):
    """Both dense-kernel implementations (cfg.id_linalg) meet the oracle. Unbatched calls:
    jax 0.10's CPU LAPACK kernels fan a batch out over XLA's thread pool and can deadlock
    it (see linalg.DenseKernels); with batch 1 they cannot."""
    cfg = dataclasses.replace(CFG, id_linalg=kind)
    fn = jax.jit(lambda p: solve_id(p, cfg))
    limit = model.actuator_ctrlrange[:, 1]
    for name in ("walk", "stress"):
        for i in range(12):
            sol = fn(_to_problem(_take(problem_sets[name], i), jnp.float32))
            err = np.abs(np.asarray(sol.tau, np.float64) - oracle_solutions[name]["tau"][i])
            assert bool(sol.ok), (kind, name, i)
            assert (err / limit).max() <= 0.02 and err.max() <= 0.5, (kind, name, i, err.max())


def test_walk_set_has_both_modes(problem_sets):
    act = problem_sets["walk"]["contact_active"]
    double = act.sum(1) == 2
    assert double.sum() >= 100 and (~double & (act[:, 0] > 0)).sum() >= 50 \
        and (~double & (act[:, 1] > 0)).sum() >= 50


@pytest.mark.parametrize("name", _set_names())
def test_wrench_constraints(name, problem_sets, solutions32):
    """Returned wrenches satisfy CoP and friction rows: relative violation
    max(0, -c.w) / (|f_z| + 1e-9 N) <= 1e-4 per active foot; swing wrench exactly 0."""
    _maybe_skip(name, problem_sets)
    sol = solutions32[name]
    act = problem_sets[name]["contact_active"] > 0.5
    w = sol.wrench.astype(np.float64)  # (n, 2, 6)
    cone = oracle.cone_matrix(CFG.mu, CFG.foot_size / 2)
    viol = np.maximum(0.0, -np.einsum("rk,nfk->nfr", cone, w))
    rel = viol.max(-1) / (np.abs(w[..., 2]) + 1e-9)
    print(f"\n[{name}] float32 returned-wrench max relative cone violation {rel[act].max():.1e}")
    assert rel[act].max() <= 1e-4
    assert np.all(w[~act] == 0.0)
    np.testing.assert_allclose(np.asarray(cone_matrix(CFG.mu, CFG.foot_size)), cone, atol=1e-7)


@pytest.mark.parametrize("dtype,tol", [(jnp.float32, 1e-5), (jnp.float64, 1e-11)])
def test_dynamics_equality(dtype, tol, problem_sets, solutions32, solutions64):
    """M qdd + bias = S^T tau + Jc^T w (all 30 rows; swing Jacobian zeroed), residual
    relative to the robot weight m g, evaluated in float64 from the returned values."""
    sols = solutions32 if dtype == jnp.float32 else solutions64
    weight = 9.81 * oracle.load_model().body_mass.sum()
    for name, ps in problem_sets.items():
        sol = sols[name]
        jc = ps["contact_jac"] * ps["contact_active"][:, :, None, None]
        nv = ps["bias"].shape[1]
        lhs = np.einsum("nij,nj->ni", ps["mass_matrix"], sol.qdd) + ps["bias"]
        rhs = np.concatenate([np.zeros_like(sol.tau[:, :6]), sol.tau], axis=1) \
            + np.einsum("nki,nk->ni", jc.reshape(-1, 12, nv), sol.wrench.reshape(-1, 12))
        res = np.abs(lhs - rhs).max() / weight
        print(f"\n[{name}] {jnp.dtype(dtype).name} dynamics residual / (m g) = {res:.1e}")
        assert res <= tol, name


def _active_sets_stable(p, perturbed):
    """True if the oracle's active set at problem p is the same at every perturbed one."""
    base = _oracle_active(p)
    return all(_oracle_active(q) == base for q in perturbed)


def _oracle_active(p):
    """Indices of the cone rows active at the oracle solution (by slack and multiplier)."""
    ref = oracle.solve_oracle(p, CFG.mu, CFG.foot_size, CFG.wrench_reg)
    cone = oracle.cone_matrix(CFG.mu, CFG.foot_size / 2)
    slack = np.einsum("rk,fk->fr", cone, ref["wrench"]).reshape(-1)
    scale = np.abs(ref["wrench"][:, 2]).sum() + 1e-9
    on = np.repeat(p["contact_active"] > 0.5, 8)
    return frozenset(np.nonzero(on & (slack < 1e-9 * scale))[0].tolist())


def test_grad_task_acc_matches_finite_differences(problem_sets):
    """float64: jax.grad of sum(c * tau) w.r.t. task_acc vs central differences (h = 1e-6)
    of the same solver and of the oracle, on double and single support states whose
    active set is constant within the step."""
    ps = problem_sets["walk"]
    rng = np.random.default_rng(7)
    h = 1e-6
    with jax.enable_x64(True):
        c = jnp.asarray(rng.normal(size=ps["bias"].shape[1] - 6))

        def scalar(p):
            return jnp.dot(c, solve_id(p, CFG).tau)

        grad_fn = jax.jit(jax.grad(lambda a, p: scalar(p.replace(task_acc=a))))
        batch_fn = jax.jit(jax.vmap(scalar))
        want = {"double": 4, "left": 2, "right": 2}
        picked = {k: 0 for k in want}
        errors = []
        for i in range(ps["task_acc"].shape[0]):
            act = ps["contact_active"][i]
            mode = "double" if act.sum() == 2 else ("left" if act[0] > 0 else "right")
            if picked[mode] >= want[mode]:
                continue
            p_np = _take(ps, i)
            n_t = p_np["task_acc"].shape[0]
            dirs = np.eye(n_t)
            if not _active_sets_stable(p_np, [dict(p_np, task_acc=p_np["task_acc"] + s * h * d)
                                              for d in dirs for s in (1.0, -1.0)]):
                continue
            p = _to_problem(p_np, jnp.float64)
            g = np.asarray(grad_fn(p.task_acc, p))
            acc_pm = np.concatenate([p_np["task_acc"] + h * dirs, p_np["task_acc"] - h * dirs])
            batch = {k: np.repeat(v[None], 2 * n_t, axis=0) for k, v in p_np.items()}
            batch["task_acc"] = acc_pm
            f = np.asarray(batch_fn(_to_problem(batch, jnp.float64)))
            g_fd = (f[:n_t] - f[n_t:]) / (2 * h)
            c_np = np.asarray(c)
            f_or = [c_np @ oracle.solve_oracle(_take(batch, j), CFG.mu, CFG.foot_size,
                                               CFG.wrench_reg)["tau"] for j in range(2 * n_t)]
            g_or = (np.asarray(f_or[:n_t]) - np.asarray(f_or[n_t:])) / (2 * h)
            rel = np.linalg.norm(g - g_fd) / np.linalg.norm(g_fd)
            rel_or = np.linalg.norm(g - g_or) / np.linalg.norm(g_or)
            errors.append((mode, rel, rel_or))
            picked[mode] += 1
        print("\ngrad vs FD (solver, oracle) relative errors:",
              ", ".join(f"{m} {a:.1e}/{b:.1e}" for m, a, b in errors))
        assert picked == want, picked
        for mode, rel, rel_or in errors:
            assert rel <= 1e-3 and rel_or <= 1e-3, (mode, rel, rel_or)


def test_jvp_all_fields_matches_finite_differences(problem_sets):
    """float64: directional derivative of the torques along a random direction of every
    float field (mass matrix symmetric, contact_active excluded) vs central differences."""
    ps = problem_sets["walk"]
    rng = np.random.default_rng(11)
    with jax.enable_x64(True):
        fn = jax.jit(lambda p: solve_id(p, CFG).tau)
        h = 1e-7
        checked = 0
        for i in (0, 1, 3, 4, 5, 7):  # double, left, right support (x2)
            p_np = _take(ps, i)
            d = {k: rng.normal(size=v.shape) * (np.abs(v).mean() + 1e-3) for k, v in p_np.items()}
            d["mass_matrix"] = 0.5 * (d["mass_matrix"] + d["mass_matrix"].T)
            d["contact_active"] = np.zeros(2)
            if not _active_sets_stable(p_np, [{k: p_np[k] + s * h * d[k] for k in FIELDS}
                                              for s in (1.0, -1.0)]):
                continue
            checked += 1
            p = _to_problem(p_np, jnp.float64)
            t = _to_problem(d, jnp.float64)
            _, jvp = jax.jvp(fn, (p,), (t,))
            plus = fn(_to_problem({k: p_np[k] + h * d[k] for k in FIELDS}, jnp.float64))
            minus = fn(_to_problem({k: p_np[k] - h * d[k] for k in FIELDS}, jnp.float64))
            fd = (np.asarray(plus) - np.asarray(minus)) / (2 * h)
            rel = np.linalg.norm(np.asarray(jvp) - fd) / np.linalg.norm(fd)
            print(f"\nstate {i}: jvp (all fields) vs FD relative error {rel:.1e}")
            assert rel <= 1e-4
        assert checked >= 4


def test_grad_float32_is_finite(problem_sets):
    """float32 batched gradient (what training would use) is finite and close to float64."""
    ps = _take(problem_sets["stress"], slice(0, 16))

    def loss(a, p):
        return jnp.sum(jax.vmap(lambda pp: solve_id(pp, CFG).tau)(p.replace(task_acc=a)) ** 2)

    p32 = _to_problem(ps, jnp.float32)
    g32 = np.asarray(jax.jit(jax.grad(loss))(p32.task_acc, p32))
    with jax.enable_x64(True):
        p64 = _to_problem(ps, jnp.float64)
        g64 = np.asarray(jax.jit(jax.grad(loss))(p64.task_acc, p64))
    assert np.all(np.isfinite(g32))
    rel = np.linalg.norm(g32 - g64) / np.linalg.norm(g64)
    print(f"\nfloat32 vs float64 gradient relative difference {rel:.1e}")
    assert rel <= 1e-2


def test_vmap_equals_single_calls(problem_sets, solutions32):
    ps = problem_sets["walk"]
    single = jax.jit(lambda p: solve_id(p, CFG))
    for i in range(8):
        sol = single(_to_problem(_take(ps, i), jnp.float32))
        np.testing.assert_allclose(np.asarray(sol.tau), solutions32["walk"].tau[i], atol=1e-3)
        # the same float32 solve, batched or not, differs by reduction order only; the
        # interior-point Newton systems amplify that to ~1e-5 of a normal force of a few
        # hundred N (measured 1.5e-3 N on 257 N), so the wrench bound is relative as well
        np.testing.assert_allclose(np.asarray(sol.wrench), solutions32["walk"].wrench[i],
                                   atol=1e-3, rtol=1e-5)
        assert bool(sol.ok) == bool(solutions32["walk"].ok[i])


def test_flight_and_zeroed_swing_jacobian(problem_sets):
    """No active foot: zero wrench, finite, base rows M_b qdd + bias_b = 0. A caller may
    also pass the swing foot's Jacobian zeroed: same solution."""
    ps = problem_sets["walk"]
    single = jax.jit(lambda p: solve_id(p, CFG))
    p_np = _take(ps, 1)  # left support
    flight = dict(p_np, contact_active=np.zeros(2))
    sol = single(_to_problem(flight, jnp.float32))
    assert np.all(np.asarray(sol.wrench) == 0.0) and bool(sol.ok)
    base = np.asarray(flight["mass_matrix"][:6] @ np.asarray(sol.qdd, np.float64) + flight["bias"][:6])
    assert np.abs(base).max() < 1e-3
    zeroed = dict(p_np, contact_jac=p_np["contact_jac"] * np.array([1.0, 0.0])[:, None, None])
    a = single(_to_problem(p_np, jnp.float32))
    b = single(_to_problem(zeroed, jnp.float32))
    np.testing.assert_allclose(np.asarray(a.tau), np.asarray(b.tau), atol=1e-4)
