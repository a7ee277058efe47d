"""Reward terms (eq. 6-13, 18) against hand-computed values on constructed inputs; the
floor, gating by config flags, termination-reason precedence, NaN safety, vmap."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrp4_mjx.rl.env_config import make_env_config
from hrp4_mjx.rl.rewards import REWARD_NAMES, RewardInputs, compute_rewards
from hrp4_mjx.rl.terminations import REASONS

CFG = make_env_config()
CFG_L = make_env_config("approach4_L")
CFG_NO_BONUS = make_env_config(use_footstep_bonus=False)


def make_inputs(**kw):
    """Alive, double support, no action, perfect tracking, next footstep 0.2 m to the side
    and undisplaced, unless overridden; a termination reason (terminations.REASONS) by
    name, e.g. fall=True."""
    reasons = {r: jnp.asarray(bool(kw.pop(r, False))) for r in REASONS}
    base = dict(
        single_support=False, com_height=0.72, com_height_ref=0.72,
        action=[0.0, 0.0, 0.0], remaining_swing=0.5, reached_new_step=False, step_index=1,
        plan_completed=False, com_vel=[0.1, 0.0], com_vel_ref=[0.1, 0.0],
        next_footstep=[0.0, 0.2], next_footstep_orig=[0.0, 0.2], ang_mom=[0.0, 0.0],
        ang_mom_des=[0.0, 0.0])
    base.update(kw)
    out = {}
    for k, v in base.items():
        if isinstance(v, bool):
            out[k] = jnp.asarray(v)
        elif k == "step_index":
            out[k] = jnp.asarray(v, jnp.int32)
        else:
            out[k] = jnp.asarray(v, jnp.float32)
    return RewardInputs(terminations=reasons, **out)


rewards = jax.jit(compute_rewards, static_argnums=0)


def r(cfg=CFG, **kw):
    return {k: float(v) for k, v in rewards(cfg, make_inputs(**kw)).items()}


# Baseline values of the always-on terms with make_inputs() defaults:
FS1_02 = -10.0 * math.exp(-((0.2**2) / 0.15) ** 2)  # -9.3136, |df| = 0.2 m
FS2_0 = 10.0  # undisplaced
VEL_0 = 2 * 1.5  # perfect x and y tracking


def test_keys_and_baseline_total():
    assert tuple(compute_rewards(CFG, make_inputs())) == REWARD_NAMES  # (jit sorts dict keys)
    out = r()
    assert out["state"] == pytest.approx(3.0)
    assert out["phase"] == pytest.approx(0.0)
    assert out["checkpoint"] == 0.0
    assert out["com_vel"] == pytest.approx(3.0)
    assert out["footstep_close"] == pytest.approx(-9.313584, rel=1e-5)
    assert out["footstep_bonus"] == pytest.approx(10.0)
    assert out["ang_mom"] == 0.0  # off by default
    assert out["total"] == pytest.approx(3.0 + 3.0 - 9.313584 + 10.0, rel=1e-5)
    assert out["total"] == pytest.approx(sum(v for k, v in out.items() if k != "total"), rel=1e-6)


@pytest.mark.parametrize("reason, mult", [("mpc_inaccurate", 1.0), ("mpc_max_iters", 0.5),
                                          ("id_infeasible", 3.0), ("feet_collision", 5.0),
                                          ("fall", 1.0), ("nonfinite", 1.0)])
def test_state_each_reason(reason, mult):
    assert r(**{reason: True})["state"] == pytest.approx(-300.0 * mult)


def test_state_precedence_takes_largest_penalty():
    assert r(mpc_max_iters=True, mpc_inaccurate=True)["state"] == pytest.approx(-300.0)
    assert r(mpc_max_iters=True, id_infeasible=True)["state"] == pytest.approx(-900.0)
    assert r(id_infeasible=True, feet_collision=True, fall=True)["state"] == pytest.approx(-1500.0)
    every = {reason: True for reason in REASONS}
    assert r(**every)["state"] == pytest.approx(-1500.0)
    # a custom config where the order of the multipliers differs
    cfg = make_env_config(penalty_mpc_max_iters=7.0)
    assert r(cfg, mpc_max_iters=True, feet_collision=True)["state"] == pytest.approx(-2100.0)


def test_phase_single_support():
    # z_c - h = 0.72 - 0.70 = 0.02; a = (0.01, -0.02, 0.005), a'a = 1e-4 + 4e-4 + 2.5e-5 = 5.25e-4
    out = r(single_support=True, com_height=0.72, com_height_ref=0.70, action=[0.01, -0.02, 0.005],
            remaining_swing=0.25)
    expected = -0.1 * 0.02**2 - 1.0 * 5.25e-4 / (0.25 + 1e-3)  # -4e-5 - 2.09163e-3
    assert out["phase"] == pytest.approx(expected, rel=1e-4)
    assert out["phase"] < 0  # a penalty (the report's "+" sign is a typo)
    # near the end of the swing the same action costs ~250 times more
    late = r(single_support=True, action=[0.01, -0.02, 0.005], remaining_swing=0.0)["phase"]
    assert late == pytest.approx(-5.25e-4 / 1e-3, rel=1e-4)  # -0.525
    # a negative remaining time is clipped at 0 (no division blow-up / sign flip)
    neg = r(single_support=True, action=[0.01, -0.02, 0.005], remaining_swing=-0.1)["phase"]
    assert neg == pytest.approx(late, rel=1e-6)


def test_phase_double_support_ignores_height_and_dt():
    out = r(single_support=False, com_height=0.9, com_height_ref=0.7, action=[0.02, 0.0, -0.01],
            remaining_swing=0.0)
    assert out["phase"] == pytest.approx(-1.0 * (4e-4 + 1e-4), rel=1e-5)  # -5e-4


def test_checkpoint():
    assert r(reached_new_step=True, step_index=3)["checkpoint"] == pytest.approx(3.0)
    assert r(reached_new_step=True, step_index=6)["checkpoint"] == pytest.approx(3.0)
    assert r(reached_new_step=True, step_index=4)["checkpoint"] == 0.0
    assert r(reached_new_step=False, step_index=3)["checkpoint"] == 0.0  # not a *new* step
    assert r(reached_new_step=True, step_index=0)["checkpoint"] == 0.0
    # completing the plan: checkpoint + end bonus (eq. 10), once, at any index
    assert r(reached_new_step=True, step_index=17, plan_completed=True)["checkpoint"] == pytest.approx(103.0)
    assert r(reached_new_step=True, step_index=18, plan_completed=True)["checkpoint"] == pytest.approx(103.0)
    cfg = make_env_config(checkpoint_every=5, checkpoint_bonus=2.0)
    assert r(cfg, reached_new_step=True, step_index=5)["checkpoint"] == pytest.approx(2.0)
    assert r(cfg, reached_new_step=True, step_index=3)["checkpoint"] == 0.0


def test_com_vel():
    # e_x = 0.15 - 0.1 = 0.05, e_y = -0.02 - 0.0 = -0.02 (m/s)
    out = r(com_vel=[0.15, -0.02], com_vel_ref=[0.1, 0.0])
    expected = 1.5 * math.exp(-(0.05 / 0.1) ** 2) + 1.5 * math.exp(-(0.02 / 0.1) ** 2)
    assert out["com_vel"] == pytest.approx(expected, rel=1e-5)  # 1.16820 + 1.44118 = 2.60938
    assert out["com_vel"] == pytest.approx(2.609376, rel=1e-5)
    # (3,) vectors: only x, y count
    out3 = r(com_vel=[0.15, -0.02, 5.0], com_vel_ref=[0.1, 0.0, -3.0])
    assert out3["com_vel"] == pytest.approx(expected, rel=1e-5)


def test_footstep_close_on_squared_distance():
    # df = (0.1, 0.05): |df|^2 = 0.0125 m^2; Ker on the squared distance, sigma 0.15 (m^2)
    out = r(next_footstep=[0.1, 0.05], next_footstep_orig=[0.1, 0.05])
    assert out["footstep_close"] == pytest.approx(-10.0 * math.exp(-(0.0125 / 0.15) ** 2), rel=1e-5)
    assert out["footstep_close"] == pytest.approx(-9.930795, rel=1e-5)
    # yaw (a third component) does not enter the distance
    out3 = r(next_footstep=[0.1, 0.05, 0.7], next_footstep_orig=[0.1, 0.05, 0.7])
    assert out3["footstep_close"] == pytest.approx(out["footstep_close"], rel=1e-6)
    # closer feet are penalised more
    assert r(next_footstep=[0.0, 0.1], next_footstep_orig=[0.0, 0.1])["footstep_close"] < FS1_02


def test_footstep_close_has_its_own_weight():
    kw = dict(next_footstep=[0.1, 0.05], next_footstep_orig=[0.1, 0.05])
    half = r(make_env_config(w_footstep_close=5.0), **kw)
    assert half["footstep_close"] == pytest.approx(-5.0 * math.exp(-(0.0125 / 0.15) ** 2), rel=1e-5)
    assert half["footstep_bonus"] == pytest.approx(r(**kw)["footstep_bonus"])  # r_fs2 keeps w_footstep
    assert r(make_env_config(w_footstep_close=0.0), **kw)["footstep_close"] == 0.0
    for bad in (-1.0, float("nan"), True):
        with pytest.raises(ValueError, match="w_footstep_close"):
            make_env_config(w_footstep_close=bad)


def test_footstep_bonus_on_squared_distance():
    # df^r = (0.1, 0.2) - (0.0, 0.2) = (0.1, 0): |df^r|^2 = 0.01 m^2, sigma 0.2 (m^2)
    out = r(next_footstep=[0.1, 0.2], next_footstep_orig=[0.0, 0.2])
    assert out["footstep_bonus"] == pytest.approx(10.0 * math.exp(-(0.01 / 0.2) ** 2), rel=1e-5)
    assert out["footstep_bonus"] == pytest.approx(9.975031, rel=1e-5)
    # 0.2 m displacement (the saturation): (0.04 / 0.2)^2 = 0.04 -> 9.6079
    far = r(next_footstep=[0.2, 0.2], next_footstep_orig=[0.0, 0.2])
    assert far["footstep_bonus"] == pytest.approx(10.0 * math.exp(-0.04), rel=1e-5)


def test_footstep_bonus_gated():
    kw = dict(next_footstep=[0.1, 0.2], next_footstep_orig=[0.0, 0.2])
    on, off = r(CFG, **kw), r(CFG_NO_BONUS, **kw)
    assert off["footstep_bonus"] == 0.0
    assert off["footstep_close"] == pytest.approx(on["footstep_close"])  # fs1 is always on
    assert on["total"] - off["total"] == pytest.approx(9.975031, rel=1e-5)


def test_ang_mom_gated_and_value():
    # e_L = L_des - L = (0.03, -0.04) - (0.0, 0.0): |e_L| = 0.05 kg m^2/s = sigma_L
    kw = dict(ang_mom=[0.0, 0.0, 9.0], ang_mom_des=[0.03, -0.04, -9.0])
    on = r(CFG_L, **kw)
    assert on["ang_mom"] == pytest.approx(3.5 * math.exp(-1.0), rel=1e-5)  # 1.28758
    assert r(CFG_L)["ang_mom"] == pytest.approx(3.5)  # perfect tracking
    off = r(CFG, **kw)
    assert off["ang_mom"] == 0.0
    assert on["total"] - off["total"] == pytest.approx(3.5 * math.exp(-1.0), rel=1e-5)


def test_gate_cost_charges_an_open_gate_only():
    cfg = make_env_config("hybrid", gate_open_cost=0.3)
    open_, closed = r(cfg, gate=1.0), r(cfg, gate=0.0)
    assert open_["gate"] == pytest.approx(-0.3) and closed["gate"] == 0.0
    assert closed["total"] - open_["total"] == pytest.approx(0.3, rel=1e-5)
    assert r(CFG)["gate"] == 0.0  # the report's reward (cost 0): b = 1 costs nothing
    assert r(make_env_config("hybrid"), gate=1.0)["gate"] == 0.0
    with pytest.raises(ValueError, match="gate_open_cost = 0.3: charges an open hybrid gate"):
        make_env_config("approach3", gate_open_cost=0.3)
    with pytest.raises(ValueError, match="RewardConfig.gate_open_cost = -1.0"):
        make_env_config("hybrid", gate_open_cost=-1.0)


def test_gate_cost_on_sloped_floors_is_its_own():
    cfg = make_env_config("hybrid", gate_open_cost=5.0, gate_open_cost_slope=1.5)
    assert r(cfg, gate=1.0)["gate"] == pytest.approx(-5.0)  # flat floor (the default)
    assert r(cfg, gate=1.0, sloped_floor=True)["gate"] == pytest.approx(-1.5)
    assert r(cfg, gate=0.0, sloped_floor=True)["gate"] == 0.0
    flat_open, sloped_open = r(cfg, gate=1.0), r(cfg, gate=1.0, sloped_floor=True)
    assert sloped_open["total"] - flat_open["total"] == pytest.approx(3.5, rel=1e-5)
    # unset (None): one cost on every floor; 0 on slopes is a cost of its own, not unset
    same = make_env_config("hybrid", gate_open_cost=5.0)
    assert r(same, gate=1.0, sloped_floor=True)["gate"] == pytest.approx(-5.0)
    free = make_env_config("hybrid", gate_open_cost=5.0, gate_open_cost_slope=0.0)
    assert r(free, gate=1.0, sloped_floor=True)["gate"] == 0.0
    with pytest.raises(ValueError, match="gate_open_cost_slope = 2.0: charges an open hybrid gate"):
        make_env_config("approach3", gate_open_cost_slope=2.0)
    with pytest.raises(ValueError,
                       match=r"RewardConfig.gate_open_cost_slope = -1.0: must be None \(= gate_open_cost\)"):
        make_env_config("hybrid", gate_open_cost_slope=-1.0)


def test_timing_change_cost_by_hand():
    """r_timing = -c u^2 on the applied timing entry: 0 at the default cost and at u = 0,
    -0.5 at c = 2, u = 0.5, the same for -0.5, -2 at u = 1; the total moves by the term."""
    cfg = make_env_config("approach3_timing", timing_change_cost=2.0)
    assert r(timing=0.5)["timing"] == 0.0  # the default cost
    assert r(cfg)["timing"] == 0.0  # nominal timing
    assert r(cfg, timing=0.5)["timing"] == pytest.approx(-0.5)
    assert r(cfg, timing=-0.5)["timing"] == pytest.approx(-0.5)
    assert r(cfg, timing=1.0)["timing"] == pytest.approx(-2.0)
    assert r(cfg)["total"] - r(cfg, timing=1.0)["total"] == pytest.approx(2.0, rel=1e-5)
    with pytest.raises(ValueError, match="timing_change_cost = 1.0: charges the step-timing entry"):
        make_env_config("approach3", timing_change_cost=1.0)
    with pytest.raises(ValueError, match=r"RewardConfig.timing_change_cost = -1.0"):
        make_env_config("approach3_timing", timing_change_cost=-1.0)


def test_floor():
    # feet collision (-1500), DS action a'a = 8e-4, CoM velocity off by 1 m/s in x and y
    # (Ker ~ 0), feet 0.05 m apart (fs1 ~ -10), next footstep 1 m from the original (fs2 ~ 0)
    out = r(feet_collision=True, action=[0.02, 0.02, 0.0], com_vel=[1.0, 1.0], com_vel_ref=[0.0, 0.0],
            next_footstep=[0.0, 0.05], next_footstep_orig=[1.0, 0.05])
    raw = sum(v for k, v in out.items() if k != "total")
    expected = (-1500.0 - 8e-4 + 2 * 1.5 * math.exp(-100.0) - 10.0 * math.exp(-(0.0025 / 0.15) ** 2)
                + 10.0 * math.exp(-25.0))  # -1510.0 (fs1 = -9.99722)
    assert raw == pytest.approx(expected, rel=1e-6)
    assert raw < -1500.0
    assert out["total"] == -1500.0
    cfg = make_env_config(reward_floor=-100.0)
    assert r(cfg, fall=True)["total"] == -100.0
    # above the floor: unchanged
    assert r(cfg)["total"] == pytest.approx(3.0 + VEL_0 + FS1_02 + FS2_0, rel=1e-5)


def test_terminated_step_with_nan_state_is_finite():
    out = r(nonfinite=True, com_height=float("nan"), single_support=True, com_vel=[float("nan"), 0.0],
            next_footstep=[float("inf"), 0.0])
    assert all(np.isfinite(v) for v in out.values())
    assert out["state"] == -300.0
    assert out["phase"] == 0.0
    assert out["com_vel"] == 0.0


def test_vmap_equals_per_env():
    envs = [make_inputs(), make_inputs(single_support=True, action=[0.01, 0.0, 0.0], remaining_swing=0.1),
            make_inputs(id_infeasible=True, reached_new_step=True, step_index=3),
            make_inputs(plan_completed=True, com_vel=[0.3, 0.1], next_footstep=[0.05, 0.1])]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *envs)
    for cfg in (CFG, CFG_L, CFG_NO_BONUS):
        out = jax.jit(jax.vmap(compute_rewards, in_axes=(None, 0)), static_argnums=0)(cfg, batch)
        for i, e in enumerate(envs):
            single = rewards(cfg, e)
            for k in REWARD_NAMES:
                assert out[k].shape == (4,)
                np.testing.assert_allclose(out[k][i], single[k], rtol=1e-6, err_msg=k)


def test_gate_cost_after_a_push_is_its_own():
    cfg = make_env_config("hybrid", gate_open_cost=10.0, gate_open_cost_slope=2.0,
                          gate_open_cost_after_push=0.5)
    assert r(cfg, gate=1.0)["gate"] == pytest.approx(-10.0)
    assert r(cfg, gate=1.0, after_push=True)["gate"] == pytest.approx(-0.5)
    assert r(cfg, gate=1.0, sloped_floor=True, after_push=True)["gate"] == pytest.approx(-0.5)  # any floor
    assert r(cfg, gate=1.0, sloped_floor=True)["gate"] == pytest.approx(-2.0)
    assert r(cfg, gate=0.0, after_push=True)["gate"] == 0.0
    unset = make_env_config("hybrid", gate_open_cost=10.0)
    assert r(unset, gate=1.0, after_push=True)["gate"] == pytest.approx(-10.0)
    with pytest.raises(ValueError, match="gate_open_cost_after_push = 1.0: charges an open hybrid gate"):
        make_env_config("approach3", gate_open_cost_after_push=1.0)
    with pytest.raises(ValueError, match=r"RewardConfig.gate_push_window = 0: must be an int >= 1"):
        make_env_config("hybrid", gate_push_window=0)
