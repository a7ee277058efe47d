"""Swing-foot targets: hand values, derivatives vs finite differences, continuity, a
float64 oracle of the reference trajectory generator, batching."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrp4_mjx.control.config import ControllerConfig
from hrp4_mjx.control.plan import NAMED_PLANS, build_plan, make_plan, plan_end_tick
from hrp4_mjx.control.swing import foot_targets, swing_profile

CFG = ControllerConfig()
HS, DT, T = CFG.step_height, CFG.dt_s, CFG.ss_ticks
# Initial soles with their own z and yaw (what the robot measures at reset).
INIT_POS = np.array([[0.01, 0.095, 0.003], [-0.01, -0.105, 0.002]], np.float32)
INIT_YAW = np.array([0.02, -0.01], np.float32)
LEFT0 = np.array([*INIT_POS[0, :2], INIT_YAW[0]])
RIGHT0 = np.array([*INIT_POS[1, :2], INIT_YAW[1]])
FIELDS = ("pos", "yaw", "lin_vel", "yaw_rate", "lin_acc", "yaw_acc")


@jax.jit
def targets_over(plan, ticks):
    return jax.vmap(foot_targets, in_axes=(None, 0, None, None, None))(
        plan, ticks, INIT_POS, INIT_YAW, CFG)


@pytest.fixture(scope="module")
def reference_run():
    plan = build_plan("reference", LEFT0, RIGHT0, CFG)
    ticks = np.arange(-1, int(plan_end_tick(plan)) + 300)
    ft = targets_over(plan, jnp.asarray(ticks, jnp.int32))
    return plan, ticks, {f: np.asarray(getattr(ft, f), np.float64) for f in FIELDS}


def oracle_targets(plan, tick):
    """The reference generator in float64 on the plan's footsteps (this project's
    end-of-plan: the last step n-1 stands on footsteps n-2 and n-1 forever)."""
    pose = np.asarray(plan.pose, np.float64)
    ss, ds = np.asarray(plan.ss_ticks), np.asarray(plan.ds_ticks)
    start, n = np.asarray(plan.start_tick), int(plan.num_steps)
    j = 0
    while j < n - 1 and tick >= start[j] + ss[j] + ds[j]:
        j += 1
    t = tick - start[j]
    zeros = np.zeros((2, 3)), np.zeros(2), np.zeros((2, 3)), np.zeros(2)
    if j == 0:
        return (INIT_POS.astype(np.float64), INIT_YAW.astype(np.float64)) + zeros
    sup = 0 if bool(plan.support_left[j]) else 1
    pos, yaw = np.zeros((2, 3)), np.zeros(2)
    vel, rate, acc, racc = (np.zeros((2, 3)), np.zeros(2), np.zeros((2, 3)), np.zeros(2))
    pos[sup, :2], yaw[sup] = pose[j, :2], pose[j, 2]
    if t >= ss[j]:  # double support
        other = pose[j + 1] if j < n - 1 else pose[j - 1]
        pos[1 - sup, :2], yaw[1 - sup] = other[:2], other[2]
        return pos, yaw, vel, rate, acc, racc
    p0, p1, tt = pose[j - 1], pose[j + 1], float(ss[j])
    a, b = -2 / tt**3, 3 / tt**2
    q = p0 + (p1 - p0) * (a * t**3 + b * t**2)
    qd = (p1 - p0) * (3 * a * t**2 + 2 * b * t) / DT
    qdd = (p1 - p0) * (6 * a * t + 2 * b) / DT**2
    a4, b4, c4 = 16 * HS / tt**4, -32 * HS / tt**3, 16 * HS / tt**2
    w = 1 - sup
    pos[w] = [q[0], q[1], a4 * t**4 + b4 * t**3 + c4 * t**2]
    vel[w] = [qd[0], qd[1], (4 * a4 * t**3 + 3 * b4 * t**2 + 2 * c4 * t) / DT]
    acc[w] = [qdd[0], qdd[1], (12 * a4 * t**2 + 6 * b4 * t + 2 * c4) / DT**2]
    yaw[w], rate[w], racc[w] = q[2], qd[2], qdd[2]
    return pos, yaw, vel, rate, acc, racc


def test_profile_hand_values():
    p0 = jnp.array([0.0, -0.1, 0.1], jnp.float32)
    p1 = jnp.array([0.2, -0.1, 0.3], jnp.float32)
    prof = jax.jit(swing_profile, static_argnums=(4, 5))
    for t, frac in ((0, 0.0), (T / 2, 0.5), (T, 1.0)):
        pos, yaw, vel, rate, acc, _ = prof(p0, p1, t, T, HS, DT)
        z = HS if t == T / 2 else 0.0
        np.testing.assert_allclose(pos, [0.2 * frac, -0.1, z], atol=1e-7)
        assert float(yaw) == pytest.approx(0.1 + 0.2 * frac, abs=1e-7)
        if t != T / 2:  # at rest at lift-off and touch-down
            np.testing.assert_allclose(vel, 0.0, atol=1e-7)
            assert float(rate) == pytest.approx(0.0, abs=1e-7)
        else:  # peak speed 1.5 (p1 - p0) / T, apex: no vertical velocity
            np.testing.assert_allclose(vel, [1.5 * 0.2 / (T * DT), 0.0, 0.0], atol=1e-6)
            assert float(rate) == pytest.approx(1.5 * 0.2 / (T * DT), abs=1e-6)
            assert float(acc[0]) == pytest.approx(0.0, abs=1e-5)  # cubic inflection
            assert float(acc[2]) == pytest.approx(-16 * HS / (T * DT) ** 2, rel=1e-5)


def test_profile_derivatives_are_exact():
    """vel/acc are the time derivatives of pos (jvp in continuous time)."""
    p0 = jnp.array([0.1, 0.2, -0.3], jnp.float32)
    p1 = jnp.array([0.35, 0.05, 0.1], jnp.float32)

    def pos_yaw(t):
        pos, yaw, *_ = swing_profile(p0, p1, t * (1 / DT), T, HS, DT)  # t in seconds
        return jnp.concatenate([pos, yaw[None]])

    def vel_yaw(t):
        _, _, vel, rate, _, _ = swing_profile(p0, p1, t * (1 / DT), T, HS, DT)
        return jnp.concatenate([vel, rate[None]])

    for t in (0.0, 0.13, 0.35, 0.61, 0.7):
        _, d1 = jax.jvp(pos_yaw, (jnp.float32(t),), (jnp.float32(1.0),))
        np.testing.assert_allclose(d1, vel_yaw(t), rtol=1e-4, atol=1e-5)
        _, d2 = jax.jvp(vel_yaw, (jnp.float32(t),), (jnp.float32(1.0),))
        _, _, _, _, acc, racc = swing_profile(p0, p1, t / DT, T, HS, DT)
        np.testing.assert_allclose(d2, jnp.concatenate([acc, racc[None]]), rtol=1e-4,
                                   atol=1e-4)


def test_straight_first_swing_hand_values():
    plan = build_plan("straight", [0.0, 0.1, 0.0], [0.0, -0.1, 0.0], CFG)
    ticks = jnp.array([0, 199, 200, 235, 270, 300, 335], jnp.int32)
    ft = targets_over(plan, ticks)
    pos, vel = np.asarray(ft.pos), np.asarray(ft.lin_vel)
    np.testing.assert_allclose(pos[0], INIT_POS)  # step 0: initial soles, at rest
    np.testing.assert_allclose(pos[1], INIT_POS)
    np.testing.assert_allclose(np.asarray(ft.yaw)[0], INIT_YAW)
    np.testing.assert_array_equal(vel[:2], 0.0)
    # step 1 (200..269): left supports on footstep 1, right swings footstep 0 -> 2
    np.testing.assert_allclose(pos[2], [[0.0, 0.1, 0.0], [0.0, -0.1, 0.0]], atol=1e-7)
    np.testing.assert_allclose(pos[3], [[0.0, 0.1, 0.0], [0.05, -0.1, HS]], atol=1e-7)
    np.testing.assert_allclose(vel[3], [[0, 0, 0], [1.5 * 0.1 / (T * DT), 0, 0]], atol=1e-6)
    np.testing.assert_allclose(pos[4], [[0.0, 0.1, 0.0], [0.1, -0.1, 0.0]], atol=1e-7)
    np.testing.assert_array_equal(vel[4], 0.0)
    # step 2: right supports on footstep 2, left swings footstep 1 (0, .1) -> 3 (.2, .1)
    np.testing.assert_allclose(pos[5], [[0.0, 0.1, 0.0], [0.1, -0.1, 0.0]], atol=1e-7)
    np.testing.assert_allclose(pos[6], [[0.1, 0.1, HS], [0.1, -0.1, 0.0]], atol=1e-7)
    # the end: standing on footsteps 18 (right) and 19 (left) forever
    far = targets_over(plan, jnp.array([1999, 2000, 10**7], jnp.int32))
    for k in range(3):
        np.testing.assert_allclose(np.asarray(far.pos)[k], [[1.3, 0.1, 0], [1.3, -0.1, 0]],
                                   atol=1e-6)
        for f in FIELDS[2:]:
            np.testing.assert_array_equal(np.asarray(getattr(far, f))[k], 0.0)


def test_matches_reference_generator(reference_run):
    plan, ticks, got = reference_run
    for k, tick in enumerate(ticks):
        want = oracle_targets(plan, int(tick))
        for f, w in zip(FIELDS, want, strict=True):
            np.testing.assert_allclose(got[f][k], w, atol=2e-5, rtol=1e-5,
                                       err_msg=f"{f} at tick {tick}")


def test_velocity_and_acceleration_vs_finite_differences(reference_run):
    plan, ticks, got = reference_run
    ss, start = np.asarray(plan.ss_ticks), np.asarray(plan.start_tick)
    # interior single-support ticks of every swing (central differences stay inside)
    inner = np.zeros(len(ticks), bool)
    for j in range(1, int(plan.num_steps) - 1):
        inner |= (ticks > start[j]) & (ticks < start[j] + ss[j] - 1)
    k = np.nonzero(inner)[0]
    assert len(k) == (int(plan.num_steps) - 2) * (T - 2)
    for p, v, a in (("pos", "lin_vel", "lin_acc"), ("yaw", "yaw_rate", "yaw_acc")):
        fd_v = (got[p][k + 1] - got[p][k - 1]) / (2 * DT)
        np.testing.assert_allclose(got[v][k], fd_v, atol=5e-4, err_msg=v)
        fd_a = (got[v][k + 1] - got[v][k - 1]) / (2 * DT)
        np.testing.assert_allclose(got[a][k], fd_a, atol=2e-3, err_msg=a)


def test_continuity_across_phases(reference_run):
    plan, ticks, got = reference_run
    start, ss = np.asarray(plan.start_tick), np.asarray(plan.ss_ticks)
    # Continuous-time continuity: the swing at t = T is the landing pose the next double
    # support holds, and at t = 0 the pose the previous double support held.
    prof = jax.jit(swing_profile, static_argnums=(4, 5))
    pose = np.asarray(plan.pose)
    for j in range(1, int(plan.num_steps) - 1):
        side = 1 if bool(plan.support_left[j]) else 0  # the swing foot
        land = ticks.tolist().index(start[j] + ss[j])
        lift = ticks.tolist().index(start[j])
        for t, k in ((ss[j], land), (0, lift)):
            pos, yaw, vel, rate, _, _ = prof(pose[j - 1], pose[j + 1], t, ss[j], HS, DT)
            np.testing.assert_allclose(pos, got["pos"][k, side], atol=1e-6)
            assert float(yaw) == pytest.approx(got["yaw"][k, side], abs=1e-6)
            np.testing.assert_allclose(vel, 0.0, atol=1e-6)
            assert float(rate) == pytest.approx(0.0, abs=1e-6)
    # Tick-level: no jumps anywhere after step 0 (the support foot included), beyond
    # what the largest swing speed moves in one tick.
    after = ticks >= start[1]
    step = np.abs(np.diff(got["pos"][after], axis=0)).max()
    vmax = np.abs(got["lin_vel"][after]).max()
    assert step <= vmax * DT * 1.001
    ystep = np.abs(np.diff(got["yaw"][after], axis=0)).max()
    assert ystep <= np.abs(got["yaw_rate"][after]).max() * DT * 1.001


def test_vmap_over_plans_matches_single_calls():
    specs = [NAMED_PLANS["reference"], NAMED_PLANS["diagonal"], [(0.0, 0.0, 0.4)] * 7]
    s = CFG.plan_capacity
    vrefs = np.zeros((3, s, 3), np.float32)
    for b, r in enumerate(specs):
        vrefs[b, : len(r)] = r
    n = np.array([len(r) for r in specs], np.int32)
    init_pos = np.stack([INIT_POS, INIT_POS + 0.5, INIT_POS - 0.3])
    init_yaw = np.stack([INIT_YAW, INIT_YAW + 0.1, INIT_YAW - 0.2])
    lefts = np.concatenate([init_pos[:, 0, :2], init_yaw[:, :1]], axis=1)
    rights = np.concatenate([init_pos[:, 1, :2], init_yaw[:, 1:]], axis=1)
    ticks = np.array([235, 1337, 760], np.int32)

    @jax.jit
    def batched(vrefs, n, lefts, rights, ticks, init_pos, init_yaw):
        plans = jax.vmap(make_plan, in_axes=(0, 0, 0, 0, None))(vrefs, n, lefts, rights, CFG)
        return jax.vmap(foot_targets, in_axes=(0, 0, 0, 0, None))(
            plans, ticks, init_pos, init_yaw, CFG)

    @jax.jit
    def single(vrefs, n, left, right, tick, init_pos, init_yaw):
        return foot_targets(make_plan(vrefs, n, left, right, CFG), tick, init_pos, init_yaw,
                            CFG)

    got = batched(vrefs, n, lefts, rights, ticks, init_pos, init_yaw)
    for b in range(3):
        want = single(vrefs[b], n[b], lefts[b], rights[b], ticks[b], init_pos[b], init_yaw[b])
        for f in FIELDS:
            np.testing.assert_allclose(np.asarray(getattr(got, f))[b],
                                       np.asarray(getattr(want, f)), atol=1e-6, rtol=0)
