"""Footstep plan: hand-computed timing/poses, a float64 per-tick oracle of the reference
planner, validation, moving ZMP constraint, batching."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrp4_mjx.control.config import ControllerConfig
from hrp4_mjx.control.plan import (
    NAMED_PLANS,
    OPEN_ENDED_TICKS,
    build_plan,
    make_plan,
    plan_end_tick,
    step_timing,
    zmp_centres,
)

CFG = ControllerConfig()
S = CFG.plan_capacity
LEFT0 = np.array([0.0, 0.1, 0.0])
RIGHT0 = np.array([0.0, -0.1, 0.0])

make_plan_j = jax.jit(make_plan, static_argnames="cfg")
step_timing_j = jax.jit(step_timing)
zmp_centres_j = jax.jit(zmp_centres, static_argnames="horizon")


def pad(rows):
    out = np.zeros((S, 3), np.float32)
    out[: len(rows)] = rows
    return out


def assert_trees_close(got, want, index=None):
    """Integers/bools exactly, floats to float32 round-off (jit/vmap may fuse differently)."""
    for g, w in zip(jax.tree.leaves(got), jax.tree.leaves(want), strict=True):
        g = np.asarray(g) if index is None else np.asarray(g)[index]
        w = np.asarray(w)
        if np.issubdtype(w.dtype, np.floating):
            np.testing.assert_allclose(g, w, atol=1e-6, rtol=0)
        else:
            np.testing.assert_array_equal(g, w)


def plan_of(rows, left=LEFT0, right=RIGHT0):
    return make_plan_j(pad(rows), len(rows), left, right, cfg=CFG)


# ---------------------------------------------------------------- independent oracle
def oracle_plan(vrefs, init_left, init_right, cfg):
    """The reference planner as a plain float64 per-tick loop, plus this project's
    end-of-plan convention (last step: ss = 0, open-ended ds)."""
    pos = [(init_left[0] + init_right[0]) / 2, (init_left[1] + init_right[1]) / 2]
    theta = (init_left[2] + init_right[2]) / 2
    left = cfg.first_swing_left
    steps = []
    for j, (vx, vy, om) in enumerate(vrefs):
        ss, ds = cfg.ss_ticks, cfg.ds_ticks
        if j == 0:
            ss, ds = 0, 2 * (cfg.ss_ticks + cfg.ds_ticks)
        for _ in range(ss + ds):
            if j > 1:
                theta += om * cfg.dt_s
                c, s = math.cos(theta), math.sin(theta)
                pos[0] += (c * vx - s * vy) * cfg.dt_s
                pos[1] += (s * vx + c * vy) * cfg.dt_s
        d = cfg.lateral_offset if left else -cfg.lateral_offset
        steps.append(dict(pose=[pos[0] - math.sin(theta) * d, pos[1] + math.cos(theta) * d,
                                theta], left=left, ss=ss, ds=ds))
        left = not left
    steps[-1]["ss"], steps[-1]["ds"] = 0, None  # None: never ends
    start, t = [], 0
    for st in steps:
        start.append(t)
        if st["ds"] is not None:
            t += st["ss"] + st["ds"]
    return steps, start


def oracle_centre(steps, start, init_left, init_right, t):
    """The reference's generate_moving_constraint at one tick, with c_{n-1} = midpoint of
    the last two footsteps."""
    n = len(steps)
    c = [np.array([(init_left[0] + init_right[0]) / 2, (init_left[1] + init_right[1]) / 2])]
    c += [np.array(steps[j]["pose"][:2]) for j in range(1, n)]
    if n > 1:
        c[n - 1] = (np.array(steps[n - 2]["pose"][:2]) + np.array(steps[n - 1]["pose"][:2])) / 2
    out = c[0].copy()
    for j in range(n - 1):
        t0 = start[j] + steps[j]["ss"]
        t1 = t0 + steps[j]["ds"]
        out += np.clip((t - t0) / (t1 - t0), 0.0, 1.0) * (c[j + 1] - c[j])
    return out


# ---------------------------------------------------------------- timing
def test_straight_timing_hand_values():
    plan = build_plan("straight", LEFT0, RIGHT0, CFG)
    n = 20
    assert int(plan.num_steps) == n
    start = np.asarray(plan.start_tick)
    assert start[0] == 0 and start[1] == 200
    np.testing.assert_array_equal(start[1:n], 200 + 100 * np.arange(n - 1))
    assert np.all(start[n:] == 2000)
    assert int(plan_end_tick(plan)) == 2000
    np.testing.assert_array_equal(np.asarray(plan.ss_ticks)[:n], [0] + [70] * 18 + [0])
    np.testing.assert_array_equal(np.asarray(plan.ds_ticks)[:n - 1], [200] + [30] * 18)
    assert np.all(np.asarray(plan.ds_ticks)[n - 1:] == OPEN_ENDED_TICKS)
    # first support = the first swing foot (right), then alternating
    np.testing.assert_array_equal(np.asarray(plan.support_left)[:4], [False, True, False, True])

    # tick: (index, time_in_step, single_support, swing_remaining, support_left)
    expected = {
        0: (0, 0, False, 0.0, False),
        199: (0, 199, False, 0.0, False),
        200: (1, 0, True, 1.0, True),
        235: (1, 35, True, 0.5, True),
        269: (1, 69, True, 1 / 70, True),
        270: (1, 70, False, 0.0, True),
        299: (1, 99, False, 0.0, True),
        300: (2, 0, True, 1.0, False),
        1969: (18, 69, True, 1 / 70, False),  # the last swing is in step n-2
        1970: (18, 70, False, 0.0, False),
        1999: (18, 99, False, 0.0, False),
        2000: (19, 0, False, 0.0, True),  # final open-ended double support
        123456: (19, 121456, False, 0.0, True),
        10**9: (19, 10**9 - 2000, False, 0.0, True),
    }
    for tick, (idx, tis, single, rem, left) in expected.items():
        tm = step_timing_j(plan, tick)
        assert int(tm.index) == idx, tick
        assert int(tm.time_in_step) == tis, tick
        assert bool(tm.single_support) == single, tick
        assert float(tm.swing_remaining) == pytest.approx(rem, abs=1e-6), tick
        assert bool(tm.support_left) == left, tick


def test_initial_double_support_override():
    """initial_ds_ticks shortens only step 0: every later step starts that much earlier,
    footstep poses are unchanged (the unicycle does not move in steps 0 and 1)."""
    short = dataclasses.replace(CFG, initial_ds_ticks=30)
    assert CFG.first_step_ticks == 200 and short.first_step_ticks == 30
    ref, plan = build_plan("straight", LEFT0, RIGHT0, CFG), build_plan("straight", LEFT0, RIGHT0, short)
    n = int(plan.num_steps)
    np.testing.assert_array_equal(np.asarray(plan.ds_ticks)[:n - 1], [30] + [30] * (n - 2))
    np.testing.assert_array_equal(np.asarray(plan.start_tick)[1:n], 30 + 100 * np.arange(n - 1))
    np.testing.assert_array_equal(np.asarray(plan.start_tick), np.asarray(ref.start_tick) - 170 *
                                  (np.arange(plan.start_tick.shape[0]) > 0))
    np.testing.assert_allclose(np.asarray(plan.pose), np.asarray(ref.pose), atol=0, rtol=0)
    assert int(step_timing_j(plan, 29).index) == 0 and bool(step_timing_j(plan, 30).single_support)
    for bad in (0, -5, 2.5):
        with pytest.raises(ValueError, match="initial_ds_ticks"):
            dataclasses.replace(CFG, initial_ds_ticks=bad)


def test_single_and_two_step_plans():
    one = plan_of([(0.1, 0.0, 0.0)])
    assert int(plan_end_tick(one)) == 0
    for tick in (0, 199, 200, 5000):
        tm = step_timing_j(one, tick)
        assert int(tm.index) == 0 and not bool(tm.single_support)
    zc = np.asarray(zmp_centres_j(one, 150, LEFT0, RIGHT0, horizon=100))
    np.testing.assert_allclose(zc, 0.0, atol=1e-7)  # stays at the initial midpoint

    two = plan_of([(0.1, 0.0, 0.0)] * 2)
    assert int(plan_end_tick(two)) == 200
    assert int(step_timing_j(two, 250).index) == 1
    assert not bool(step_timing_j(two, 250).single_support)


# ---------------------------------------------------------------- footstep poses
def test_straight_footsteps_hand_values():
    left0, right0 = np.array([0.3, 0.0, 0.0]), np.array([0.3, -0.4, 0.0])  # midpoint (0.3, -0.2)
    plan = build_plan("straight", left0, right0, CFG)
    pose = np.asarray(plan.pose)
    for j in range(20):
        x = 0.3 + 0.1 * min(max(j - 1, 0), 13)  # 0.1 m/s * 1.0 s per step from step 2 to 14
        y = -0.2 + (0.1 if j % 2 == 1 else -0.1)  # step 0: right, 1: left, ...
        np.testing.assert_allclose(pose[j], [x, y, 0.0], atol=2e-6, err_msg=f"step {j}")
    np.testing.assert_allclose(pose[20:], np.tile(pose[19], (S - 20, 1)))  # padding


def test_straight_with_heading_and_lateral():
    yaw0 = 0.5
    left0 = np.array([-0.1 * math.sin(yaw0), 0.1 * math.cos(yaw0), yaw0])
    rows = [(0.1, 0.05, 0.0)] * 6
    pose = np.asarray(plan_of(rows, left0, -left0 * [1, 1, -1]).pose)
    fwd = np.array([math.cos(yaw0), math.sin(yaw0)])
    lat = np.array([-math.sin(yaw0), math.cos(yaw0)])
    for j in range(6):
        uni = max(j - 1, 0) * (0.1 * fwd + 0.05 * lat)
        xy = uni + (0.1 if j % 2 else -0.1) * lat
        np.testing.assert_allclose(pose[j], [*xy, yaw0], atol=2e-6, err_msg=f"step {j}")


def test_pure_rotation_hand_values():
    yaw0, om = 0.2, 0.3
    left0, right0 = np.array([1.0, 2.1, yaw0 - 0.05]), np.array([1.0, 1.9, yaw0 + 0.05])
    pose = np.asarray(plan_of([(0.0, 0.0, om)] * 8, left0, right0).pose)
    for j in range(8):
        yaw = yaw0 + om * 1.0 * max(j - 1, 0)  # omega * (ss + ds) dt per step from step 2
        d = 0.1 if j % 2 else -0.1
        expect = [1.0 - math.sin(yaw) * d, 2.0 + math.cos(yaw) * d, yaw]
        np.testing.assert_allclose(pose[j], expect, atol=2e-6, err_msg=f"step {j}")


@pytest.mark.parametrize("omega", [1e-9, 1e-20, 1e-40])
def test_tiny_turn_rate_is_straight(omega):
    rows = [(0.1, 0.02, 0.0)] * 10
    want = np.asarray(plan_of(rows).pose)
    got = np.asarray(plan_of([(0.1, 0.02, omega)] * 10).pose)
    np.testing.assert_allclose(got, want, atol=1e-6, rtol=0)


@pytest.mark.parametrize("name", ["reference", "sine", "diagonal", "left_right"])
def test_make_plan_matches_per_tick_oracle(name):
    left0 = np.array([0.05, 0.11, 0.03])
    right0 = np.array([0.02, -0.09, -0.01])
    rows = NAMED_PLANS[name]
    plan = build_plan(name, left0, right0, CFG)
    steps, start = oracle_plan(rows, left0, right0, CFG)
    n = len(rows)
    assert int(plan.num_steps) == n
    np.testing.assert_allclose(np.asarray(plan.pose)[:n], [s["pose"] for s in steps],
                               atol=5e-6, rtol=0)
    np.testing.assert_array_equal(np.asarray(plan.support_left)[:n], [s["left"] for s in steps])
    np.testing.assert_array_equal(np.asarray(plan.ss_ticks)[:n], [s["ss"] for s in steps])
    np.testing.assert_array_equal(np.asarray(plan.ds_ticks)[:n - 1],
                                  [s["ds"] for s in steps[:-1]])
    np.testing.assert_array_equal(np.asarray(plan.start_tick)[:n], start)


def test_traced_num_steps_and_garbage_padding():
    rows = NAMED_PLANS["reference"]
    vrefs = pad(rows)
    vrefs[len(rows):] = np.nan  # padding content must not matter
    plan = make_plan_j(vrefs, jnp.int32(len(rows)), LEFT0, RIGHT0, cfg=CFG)
    ref = build_plan("reference", LEFT0, RIGHT0, CFG)
    assert_trees_close(plan, ref)
    assert np.all(np.isfinite(np.asarray(plan.pose)))


# ---------------------------------------------------------------- validation
@pytest.mark.parametrize("spec, fragment", [
    ("walk_on_water", "walk_on_water"),
    ([], "empty"),
    ([(0.1, 0.0, 0.0), (0.1, float("nan"), 0.0)], "nan"),
    ([(0.1, 0.0, float("inf"))], "inf"),
    ([(0.1, 0.0, 0.0), (0.1, 0.0)], "(0.1, 0.0)"),
    ([(0.1, 0.0, 0.0, 0.0)], "(0.1, 0.0, 0.0, 0.0)"),
    ([(0.1, "fast", 0.0)], "fast"),
    ([0.1, 0.0, 0.0], "0.1"),
    ([(0.1, 0.0, 0.0)] * (S + 1), str(S + 1)),
])
def test_build_plan_rejects(spec, fragment):
    with pytest.raises(ValueError) as err:
        build_plan(spec, LEFT0, RIGHT0, CFG)
    assert fragment in str(err.value)


def test_build_plan_rejects_bad_initial_pose():
    with pytest.raises(ValueError, match="init_left"):
        build_plan("spot", [0.0, 0.1], RIGHT0, CFG)
    with pytest.raises(ValueError, match="nan"):
        build_plan("spot", LEFT0, [0.0, float("nan"), 0.0], CFG)


def test_named_plans_build():
    for name, rows in NAMED_PLANS.items():
        plan = build_plan(name, LEFT0, RIGHT0, CFG)
        assert int(plan.num_steps) == len(rows)
        assert np.all(np.isfinite(np.asarray(plan.pose)))
    assert len(NAMED_PLANS["sine"]) == 35 and len(NAMED_PLANS["validation"]) == 30


# ---------------------------------------------------------------- moving ZMP constraint
def test_zmp_centres_hand_values():
    plan = build_plan("straight", LEFT0, RIGHT0, CFG)
    zc = np.asarray(zmp_centres_j(plan, 0, LEFT0, RIGHT0, horizon=CFG.horizon))
    assert zc.shape == (2, CFG.horizon) and zc.dtype == np.float32
    # step 0: from the initial midpoint (0, 0) to footstep 1 (0, 0.1) over ticks 0..200
    np.testing.assert_allclose(zc[:, 0], [0.0, 0.0], atol=1e-7)
    np.testing.assert_allclose(zc[:, 50], [0.0, 0.025], atol=1e-7)

    def at(tick):
        return np.asarray(zmp_centres_j(plan, tick, LEFT0, RIGHT0, horizon=CFG.horizon))[:, 0]

    np.testing.assert_allclose(at(100), [0.0, 0.05], atol=1e-7)
    np.testing.assert_allclose(at(200), [0.0, 0.1], atol=1e-7)
    np.testing.assert_allclose(at(269), [0.0, 0.1], atol=1e-7)  # single support: on footstep
    np.testing.assert_allclose(at(285), [0.05, 0.0], atol=1e-7)  # half of ds 1 -> footstep 2
    np.testing.assert_allclose(at(300), [0.1, -0.1], atol=1e-7)
    # last ds (step 18: 1970..2000) ramps from footstep 18 (1.3, -0.1) to the midpoint
    # of footsteps 18 and 19 (1.3, 0), where it then rests forever.
    np.testing.assert_allclose(at(1960), [1.3, -0.1], atol=1e-6)
    np.testing.assert_allclose(at(1985), [1.3, -0.05], atol=1e-6)
    zc = np.asarray(zmp_centres_j(plan, 1990, LEFT0, RIGHT0, horizon=CFG.horizon))
    np.testing.assert_allclose(zc[:, 0], [1.3, -0.1 + 0.1 * 20 / 30], atol=1e-6)
    mid = np.asarray(plan.pose)[18:20, :2].mean(axis=0)
    np.testing.assert_allclose(zc[:, 10:], np.tile(mid[:, None], (1, 90)), atol=1e-7)
    far = np.asarray(zmp_centres_j(plan, 10**6, LEFT0, RIGHT0, horizon=CFG.horizon))
    np.testing.assert_array_equal(far, np.tile(mid[:, None], (1, CFG.horizon)))


def test_zmp_centres_match_reference_formula():
    left0, right0 = np.array([0.05, 0.11, 0.03]), np.array([0.02, -0.09, -0.01])
    rows = NAMED_PLANS["reference"]
    plan = build_plan(rows, left0, right0, CFG)
    steps, start = oracle_plan(rows, left0, right0, CFG)
    horizon = 2800  # covers the whole plan plus standing, in one call
    zc = np.asarray(zmp_centres_j(plan, -5, left0, right0, horizon=horizon))
    want = np.stack([oracle_centre(steps, start, left0, right0, t)
                     for t in range(-5, horizon - 5)], axis=1)
    np.testing.assert_allclose(zc, want, atol=1e-5, rtol=0)
    # the preview window at tick t is the same curve shifted
    win = np.asarray(zmp_centres_j(plan, 1234, left0, right0, horizon=horizon))
    np.testing.assert_array_equal(win[:, :100], zc[:, 1239:1339])


# ---------------------------------------------------------------- batching
def test_vmap_over_plans_matches_single_calls():
    specs = [NAMED_PLANS["reference"], NAMED_PLANS["left_right"], [(0.0, 0.0, 0.4)] * 7]
    vrefs = np.stack([pad(r) for r in specs])
    n = np.array([len(r) for r in specs], np.int32)
    lefts = np.array([[0.0, 0.1, 0.0], [0.5, 0.3, 0.2], [-1.0, 0.0, -0.3]], np.float32)
    rights = lefts - np.array([0.0, 0.2, 0.0], np.float32)
    batched = jax.jit(jax.vmap(make_plan, in_axes=(0, 0, 0, 0, None)),
                      static_argnums=4)(vrefs, n, lefts, rights, CFG)
    ticks = jnp.array([250, 1234, 640], jnp.int32)
    tm_b = jax.jit(jax.vmap(step_timing))(batched, ticks)
    zc_b = jax.jit(jax.vmap(zmp_centres, in_axes=(0, 0, 0, 0, None)),
                   static_argnums=4)(batched, ticks, lefts, rights, CFG.horizon)
    for b in range(3):
        single = plan_of(specs[b], lefts[b], rights[b])
        assert_trees_close(batched, single, b)
        assert_trees_close(tm_b, step_timing_j(single, ticks[b]), b)
        zc = zmp_centres_j(single, ticks[b], lefts[b], rights[b], horizon=CFG.horizon)
        np.testing.assert_allclose(np.asarray(zc_b)[b], np.asarray(zc), atol=1e-7)
