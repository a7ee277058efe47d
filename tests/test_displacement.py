"""Footstep displacement: hand-computed poses on the straight plan for xi = 0, 1, 0.9 in
single and double support, support-frame rotation, cumulative saturation,
anti-collision projection, gate, untouched slots, end of plan, batching, map_xi."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrp4_mjx.control.config import ControllerConfig
from hrp4_mjx.control.plan import build_plan, step_timing
from hrp4_mjx.rl.displacement import displace_plan, first_displaced_index, map_xi, retime_plan
from hrp4_mjx.rl.env_config import EnvConfig, make_env_config

CFG = ControllerConfig()
ENV = EnvConfig()  # action_bound 0.02, saturation 0.2 m / pi/3, anti_collision off
ENV_AC = make_env_config(anti_collision=True, collision_box_x=0.25, collision_box_y=0.17)  # HRP-4 box

# Straight plan (n = 20): footstep 0 = right (0, -0.1), 1 = left (0, 0.1); for
# 2 <= j <= 14 footstep j is at x = 0.1 (j - 1), y = -0.1 (j even, right) / +0.1 (j odd,
# left); footsteps 15..19 on the spot at x = 1.3; all yaws 0. Step 0 is ticks 0-199
# (double support); step j >= 1 starts at 200 + 100 (j - 1): 70 ticks of single
# support then 30 of double support.
STRAIGHT = build_plan("straight", init_left=(0, 0.1, 0), init_right=(0, -0.1, 0), cfg=CFG)
# The same walk facing world +y (yaw pi/2): the robot's left is world -x, footstep 3
# (left) is at (-0.1, 0.2), footstep 4 (right) at (0.1, 0.3).
TURNED = build_plan("straight", init_left=(-0.1, 0, math.pi / 2),
                    init_right=(0.1, 0, math.pi / 2), cfg=CFG)
N = 20
S = CFG.plan_capacity

TICK_SS3_HALF = 435  # step 3, time_in_step 35 of 70: swing_remaining = 0.5
TICK_DS3 = 480  # step 3 double support
TICK_DS2 = 380  # step 2 double support

displace_j = jax.jit(displace_plan, static_argnames="cfg")
timing_j = jax.jit(step_timing)


def run(plan, tick, delta, xi=0.9, gate=1.0, cfg=ENV, nominal=None):
    timing = timing_j(plan, tick)
    nominal = STRAIGHT if nominal is None else nominal
    new, info = displace_j(plan, nominal, timing, jnp.asarray(delta, jnp.float32),
                           jnp.float32(xi), jnp.float32(gate), cfg=cfg)
    return np.asarray(new.pose, np.float64), info, new


def straight_pose():
    return np.asarray(STRAIGHT.pose, np.float64)


def test_first_displaced_index():
    assert int(first_displaced_index(timing_j(STRAIGHT, 0))) == 2  # initial double support
    assert int(first_displaced_index(timing_j(STRAIGHT, 199))) == 2
    assert int(first_displaced_index(timing_j(STRAIGHT, 200))) == 2  # step 1 single support
    assert int(first_displaced_index(timing_j(STRAIGHT, TICK_SS3_HALF))) == 4
    assert int(first_displaced_index(timing_j(STRAIGHT, TICK_DS3))) == 5


def test_plan_layout_is_what_the_hand_numbers_assume():
    p = straight_pose()
    np.testing.assert_allclose(p[3], [0.2, 0.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(p[4], [0.3, -0.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(p[19], [1.3, 0.1, 0.0], atol=1e-6)
    t = timing_j(STRAIGHT, TICK_SS3_HALF)
    assert int(t.index) == 3 and bool(t.single_support) and float(t.swing_remaining) == 0.5
    np.testing.assert_allclose(np.asarray(TURNED.pose[3]), [-0.1, 0.2, math.pi / 2], atol=1e-6)
    np.testing.assert_allclose(np.asarray(TURNED.pose[4]), [0.1, 0.3, math.pi / 2], atol=1e-6)


# Raw action (0.05, 0.01, -0.03) clips to (0.02, 0.01, -0.02); at half the swing it is
# (0.01, 0.005, -0.01) on footstep 4 (support yaw 0: world = support frame).
RAW = (0.05, 0.01, -0.03)


def test_xi0_single_support_only_next_footstep():
    got, info, _ = run(STRAIGHT, TICK_SS3_HALF, RAW, xi=0.0)
    want = straight_pose()
    want[4] = [0.31, -0.095, -0.01]
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert int(info.first_index) == 4
    np.testing.assert_allclose(np.asarray(info.delta_support), [0.01, 0.005, -0.01], atol=1e-7)
    np.testing.assert_allclose(np.asarray(info.applied_first), [0.01, 0.005, -0.01], atol=1e-6)
    assert not bool(info.saturated) and not bool(info.collision_projected)


def test_xi1_single_support_whole_rest_of_plan():
    got, _, _ = run(STRAIGHT, TICK_SS3_HALF, RAW, xi=1.0)
    want = straight_pose()
    want[4:N] += [0.01, 0.005, -0.01]
    np.testing.assert_allclose(got[4], [0.31, -0.095, -0.01], atol=1e-6)
    np.testing.assert_allclose(got[19], [1.31, 0.105, -0.01], atol=1e-6)
    np.testing.assert_allclose(got, want, atol=1e-6)  # 0..3 and padding 20.. untouched


def test_xi09_single_support_geometric():
    got, _, _ = run(STRAIGHT, TICK_SS3_HALF, RAW, xi=0.9)
    p = straight_pose()
    np.testing.assert_allclose(got[4], [0.31, -0.095, -0.01], atol=1e-6)
    np.testing.assert_allclose(got[5], [0.409, 0.1045, -0.009], atol=1e-6)
    np.testing.assert_allclose(got[6], [0.5081, -0.09595, -0.0081], atol=1e-6)
    # footstep 19 = 4 + 15: 0.9**15 = 0.2058911320946491
    np.testing.assert_allclose(got[19], [1.3 + 0.002058911, 0.1 + 0.0010294557,
                                         -0.002058911], atol=1e-6)
    want = p.copy()
    want[4:N] += 0.9 ** np.arange(16)[:, None] * np.array([0.01, 0.005, -0.01])
    np.testing.assert_allclose(got, want, atol=1e-6)


@pytest.mark.parametrize("xi", [0.0, 0.9, 1.0])
def test_double_support_starts_one_later_unscaled(xi):
    got, info, _ = run(STRAIGHT, TICK_DS3, RAW, xi=xi)
    assert int(info.first_index) == 5
    want = straight_pose()
    want[5:N] += xi ** np.arange(15)[:, None] * np.array([0.02, 0.01, -0.02])
    np.testing.assert_allclose(got[5], [0.42, 0.11, -0.02], atol=1e-6)  # full action
    np.testing.assert_allclose(got[4], [0.3, -0.1, 0.0], atol=1e-7)  # already landed
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_initial_double_support_displaces_from_footstep_2():
    got, info, _ = run(STRAIGHT, 50, (0.02, 0.0, 0.0), xi=0.0)
    assert int(info.first_index) == 2
    want = straight_pose()
    want[2] = [0.12, -0.1, 0.0]
    np.testing.assert_allclose(got, want, atol=1e-6)


def test_support_frame_rotation():
    # Facing +y: support-frame forward dx -> world +y, left dy -> world -x.
    got, info, _ = run(TURNED, TICK_SS3_HALF, (0.02, 0.01, 0.0), xi=0.0, nominal=TURNED)
    want = np.asarray(TURNED.pose, np.float64).copy()
    want[4, :2] = [0.1 - 0.005, 0.3 + 0.01]
    np.testing.assert_allclose(got, want, atol=1e-6)
    np.testing.assert_allclose(np.asarray(info.delta_world), [-0.005, 0.01, 0.0], atol=1e-7)


def test_support_frame_rotation_on_a_turning_plan():
    ref = build_plan("reference", init_left=(0, 0.1, 0), init_right=(0, -0.1, 0), cfg=CFG)
    yaw3 = float(ref.pose[3, 2])  # 0.4 rad: steps 2 and 3 each turn 0.2 rad/s for 1 s
    assert abs(yaw3 - 0.4) < 1e-5
    got, _, _ = run(ref, TICK_DS2 + 100, (0.02, 0.0, 0.0), xi=0.0, nominal=ref)  # DS of 3
    d = got[5] - np.asarray(ref.pose[5], np.float64)
    np.testing.assert_allclose(d, [0.02 * math.cos(0.4), 0.02 * math.sin(0.4), 0.0], atol=1e-6)


def test_cumulative_saturation():
    plan = STRAIGHT
    nominal = straight_pose()
    for i in range(1, 61):
        _, info, plan = run(plan, TICK_DS3, (0.02, -0.02, 0.02), xi=1.0)
        cum = np.asarray(plan.pose, np.float64)[5:N] - nominal[5:N]
        if i == 5:
            np.testing.assert_allclose(cum, np.tile([0.1, -0.1, 0.1], (15, 1)), atol=1e-6)
            assert not bool(info.saturated)
        if i == 15:  # x, y at the limit; yaw (0.3 rad) still free
            np.testing.assert_allclose(cum[:, :2], np.tile([0.2, -0.2], (15, 1)), atol=1e-6)
            np.testing.assert_allclose(cum[:, 2], 0.3, atol=1e-5)
            assert bool(info.saturated)
    got = np.asarray(plan.pose)
    # Exactly nominal +- limit in float32, no further.
    f32 = np.float32
    np.testing.assert_array_equal(got[5:N, 0], STRAIGHT.pose[5:N, 0] + f32(0.2))
    np.testing.assert_array_equal(got[5:N, 1], STRAIGHT.pose[5:N, 1] - f32(0.2))
    np.testing.assert_array_equal(got[5:N, 2], STRAIGHT.pose[5:N, 2] + f32(math.pi / 3))
    np.testing.assert_array_equal(got[:5], np.asarray(STRAIGHT.pose[:5]))
    np.testing.assert_array_equal(got[N:], np.asarray(STRAIGHT.pose[N:]))
    np.testing.assert_allclose(np.asarray(info.cumulative_first), [0.2, -0.2, math.pi / 3],
                               atol=1e-6)
    np.testing.assert_allclose(np.asarray(info.applied_first), 0.0, atol=1e-7)


def _pre_displaced(plan, row, dxy):
    return plan.replace(pose=plan.pose.at[row, :2].add(jnp.asarray(dxy, jnp.float32)))


def test_anti_collision_projects_inside_box():
    # Step 2 double support: first displaced = 4 (right foot), box around footstep 3
    # (left, (0.2, 0.1)). Nominal rel of 4: (0.1, -0.2). Pre-displaced +0.02 in y
    # (rel -0.18), the action dy = +0.02 puts it at rel -0.16: inside -> y_rel = -0.17.
    plan = _pre_displaced(STRAIGHT, 4, (0.0, 0.02))
    got, info, _ = run(plan, TICK_DS2, (0.01, 0.02, 0.0), xi=0.0, cfg=ENV_AC)
    want = np.asarray(plan.pose, np.float64).copy()
    want[4, :2] = [0.31, 0.1 - 0.17]
    np.testing.assert_allclose(got, want, atol=1e-6)
    assert bool(info.collision_projected)
    np.testing.assert_allclose(np.asarray(info.applied_first), [0.01, 0.01, 0.0], atol=1e-6)
    np.testing.assert_allclose(np.asarray(info.cumulative_first), [0.01, 0.03, 0.0], atol=1e-6)


def test_anti_collision_outside_box_untouched():
    plan = _pre_displaced(STRAIGHT, 4, (0.0, 0.02))
    got, info, _ = run(plan, TICK_DS2, (0.0, 0.005, 0.0), xi=0.0, cfg=ENV_AC)  # rel -0.175
    np.testing.assert_allclose(got[4, :2], [0.3, -0.075], atol=1e-6)
    assert not bool(info.collision_projected)
    # Laterally inside but beyond the box along x (pre-displaced x_rel 0.26): untouched.
    plan = _pre_displaced(STRAIGHT, 4, (0.16, 0.02))
    got, info, _ = run(plan, TICK_DS2, (0.0, 0.02, 0.0), xi=0.0, cfg=ENV_AC)
    np.testing.assert_allclose(got[4, :2], [0.46, -0.06], atol=1e-6)
    assert not bool(info.collision_projected)


def test_anti_collision_off_by_default():
    plan = _pre_displaced(STRAIGHT, 4, (0.0, 0.02))
    got, info, _ = run(plan, TICK_DS2, (0.01, 0.02, 0.0), xi=0.0, cfg=ENV)
    np.testing.assert_allclose(got[4, :2], [0.31, -0.06], atol=1e-6)
    assert not bool(info.collision_projected)


def test_anti_collision_left_foot_goes_to_plus_side_in_a_turned_frame():
    # TURNED, step 3 double support: first displaced 5 (left, nominal (-0.1, 0.4)), box
    # around footstep 4 (right at (0.1, 0.3), yaw pi/2); rel of 5 = R(-pi/2)(-0.2, 0.1)
    # = (0.1, 0.2). Pre-displace 5 by world +x 0.02 (= footstep 4's -y: rel -> 0.18);
    # action dy = -0.02 in footstep 3's frame (yaw pi/2) is world +x again: rel 0.16,
    # inside -> projected to +0.17 (left foot), i.e. world x = 0.1 - 0.17, y kept.
    plan = _pre_displaced(TURNED, 5, (0.02, 0.0))
    got, info, _ = run(plan, TICK_DS3, (0.0, -0.02, 0.0), xi=0.0, cfg=ENV_AC, nominal=TURNED)
    assert bool(info.collision_projected)
    np.testing.assert_allclose(got[5, :2], [0.1 - 0.17, 0.4], atol=1e-6)


def test_gate_zero_leaves_plan_unchanged():
    for tick in (50, TICK_SS3_HALF, TICK_DS3):
        _, info, new = run(STRAIGHT, tick, (0.02, 0.02, 0.02), xi=1.0, gate=0.0, cfg=ENV_AC)
        for a, b in zip(jax.tree.leaves(new), jax.tree.leaves(STRAIGHT), strict=True):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        assert not bool(info.saturated) and not bool(info.collision_projected)


def test_timing_support_and_padding_never_change():
    _, _, new = run(STRAIGHT, TICK_SS3_HALF, (0.02, 0.02, 0.02), xi=1.0, cfg=ENV_AC)
    for name in ("support_left", "ss_ticks", "ds_ticks", "start_tick", "num_steps"):
        np.testing.assert_array_equal(np.asarray(getattr(new, name)),
                                      np.asarray(getattr(STRAIGHT, name)))
    np.testing.assert_array_equal(np.asarray(new.pose[:4]), np.asarray(STRAIGHT.pose[:4]))
    np.testing.assert_array_equal(np.asarray(new.pose[N:]), np.asarray(STRAIGHT.pose[N:]))


def test_end_of_plan():
    # Step 18 single support: the last swing, to footstep 19 only.
    tick = 200 + 100 * 17 + 10
    got, info, _ = run(STRAIGHT, tick, (0.02, 0.0, 0.0), xi=1.0)
    assert int(info.first_index) == 19
    want = straight_pose()
    want[19, 0] += 0.02 * 60 / 70
    np.testing.assert_allclose(got, want, atol=1e-6)
    # Step 18 double support and the final open-ended double support: nothing left.
    for tick in (200 + 100 * 17 + 80, 10_000):
        got, info, new = run(STRAIGHT, tick, (0.02, 0.02, 0.02), xi=1.0, cfg=ENV_AC)
        np.testing.assert_array_equal(np.asarray(new.pose), np.asarray(STRAIGHT.pose))
        np.testing.assert_array_equal(np.asarray(info.applied_first), 0.0)


def test_vmap_equals_single_calls():
    plans = [STRAIGHT, TURNED, _pre_displaced(STRAIGHT, 4, (0.0, 0.02)), STRAIGHT]
    noms = [STRAIGHT, TURNED, STRAIGHT, STRAIGHT]
    ticks = [TICK_SS3_HALF, TICK_DS3, TICK_DS2, 50]
    deltas = [(0.05, 0.01, -0.03), (0.01, -0.02, 0.01), (0.0, 0.02, 0.0), (0.02, 0.02, 0.02)]
    xis = [0.9, 0.0, 1.0, 0.5]
    gates = [1.0, 1.0, 1.0, 0.0]
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a), *xs)
    timings = [timing_j(p, t) for p, t in zip(plans, ticks, strict=True)]
    batched = jax.jit(jax.vmap(lambda p, nm, t, d, x, g: displace_plan(p, nm, t, d, x, g, ENV_AC)))
    bp, binfo = batched(stack(plans), stack(noms), stack(timings),
                        jnp.asarray(deltas, jnp.float32), jnp.asarray(xis, jnp.float32),
                        jnp.asarray(gates, jnp.float32))
    for i in range(4):
        sp, sinfo = displace_j(plans[i], noms[i], timings[i], jnp.asarray(deltas[i], jnp.float32),
                               jnp.float32(xis[i]), jnp.float32(gates[i]), cfg=ENV_AC)
        for a, b in zip(jax.tree.leaves((sp, sinfo)), jax.tree.leaves((bp, binfo)), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b)[i], atol=1e-7)
    assert bool(binfo.collision_projected[2]) and not bool(binfo.collision_projected[0])


def test_map_xi():
    cfg = make_env_config(learn_xi=True, xi_min=0.75, xi_max=1.0)
    got = np.asarray(map_xi(jnp.array([-5.0, -1.0, 0.0, 0.5, 1.0, 7.0]), cfg))
    np.testing.assert_allclose(got, [0.75, 0.75, 0.875, 0.9375, 1.0, 1.0], atol=1e-7)
    assert float(map_xi(0.0, ENV)) == 0.5


# ---- the step-timing action (retime_plan) ----------------------------------------------
ENV_T = make_env_config(step_timing_bound=15)
retime_j = jax.jit(retime_plan, static_argnames="cfg")


def retime(plan, tick, u, gate=1.0, cfg=ENV_T, nominal=STRAIGHT):
    return retime_j(plan, nominal, timing_j(plan, tick), jnp.float32(u), jnp.float32(gate), cfg=cfg)


def assert_same_plan(a, b):
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("tick", [TICK_SS3_HALF, TICK_DS3])
def test_retime_sets_the_next_swing_and_shifts_later_steps(tick):
    # Step 3 (single or double support): the next swing not begun is step 4's, which
    # starts at tick 500; u = 1 makes its single support 70 + 15 = 85 ticks, so step 5
    # starts at 615 instead of 600, and every later step (and the padding) 15 ticks later.
    new = retime(STRAIGHT, tick, 1.0)
    ss, start = np.asarray(STRAIGHT.ss_ticks), np.asarray(STRAIGHT.start_tick)
    want_ss = ss.copy()
    want_ss[4] = 85
    want_start = start.copy()
    want_start[5:] += 15
    assert start[4] == 500 and start[5] == 600
    np.testing.assert_array_equal(np.asarray(new.ss_ticks), want_ss)
    np.testing.assert_array_equal(np.asarray(new.start_tick), want_start)
    for name in ("pose", "support_left", "ds_ticks", "num_steps"):
        np.testing.assert_array_equal(np.asarray(getattr(new, name)), np.asarray(getattr(STRAIGHT, name)))
    # the current tick's timing (and the tracked swing) is untouched
    for a, b in zip(jax.tree.leaves(timing_j(new, tick)), jax.tree.leaves(timing_j(STRAIGHT, tick)),
                    strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # ... and step 4's swing now ends at 585, its double support at 615
    t = timing_j(new, 584)
    assert int(t.index) == 4 and bool(t.single_support)
    t = timing_j(new, 600)
    assert int(t.index) == 4 and not bool(t.single_support)
    assert int(timing_j(new, 615).index) == 5


def test_retime_rounds_clips_and_is_absolute():
    # u = -0.4: round(-6.0) = -6 -> 64 ticks; u = -3 clips to -1 -> 55 ticks
    assert int(retime(STRAIGHT, TICK_SS3_HALF, -0.4).ss_ticks[4]) == 64
    assert int(retime(STRAIGHT, TICK_SS3_HALF, -3.0).ss_ticks[4]) == 55
    # a second action sets the length again from the nominal one, not from the first
    once = retime(STRAIGHT, TICK_SS3_HALF, 1.0)
    twice = retime(once, TICK_SS3_HALF + 10, -1.0)
    assert int(twice.ss_ticks[4]) == 55
    np.testing.assert_array_equal(np.asarray(twice.start_tick[5:]), np.asarray(STRAIGHT.start_tick[5:]) - 15)


def test_retime_zero_action_gate_zero_no_bound_and_end_of_plan_leave_the_plan():
    assert_same_plan(retime(STRAIGHT, TICK_SS3_HALF, 0.0), STRAIGHT)
    once = retime(STRAIGHT, TICK_SS3_HALF, 1.0)
    assert_same_plan(retime(once, TICK_SS3_HALF + 10, -1.0, gate=0.0), once)  # the gate keeps it
    assert_same_plan(retime(STRAIGHT, TICK_SS3_HALF, 1.0, cfg=ENV), STRAIGHT)  # bound 0: no action
    # step 18 (the last swing): the next step is the last footstep, which has no swing
    assert_same_plan(retime(STRAIGHT, 200 + 100 * 17 + 10, 1.0), STRAIGHT)
    assert_same_plan(retime(STRAIGHT, 10_000, 1.0), STRAIGHT)


def test_retime_in_the_initial_double_support_sets_step_1():
    new = retime(STRAIGHT, 50, -1.0)
    assert int(new.ss_ticks[1]) == 55
    np.testing.assert_array_equal(np.asarray(new.start_tick[2:]), np.asarray(STRAIGHT.start_tick[2:]) - 15)
    assert int(new.start_tick[1]) == 200
