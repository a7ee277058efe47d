"""Reward terms of the footstep-displacement agent (report eq. 6-13, and eq. 18).

One small pure function per term on a single environment (jnp scalars; jit/vmap over
the batch outside), and `compute_rewards(cfg, inputs)` that returns every term by name
plus their floored sum as 'total'. The env logs each entry as ``metrics['reward/<name>']``;
the set of names is `REWARD_NAMES` whatever the config (gated-off terms are 0), so the
metrics pytree has the same structure in every approach.

    R = r_state + r_phase + r_cp + r_CoM + r_fs1 + r_fs2 [+ r_L]          (6), (18)
        [+ r_gate + r_timing]   (not the report's: 0 at the default costs)
    total = max(R, cfg.reward.reward_floor)

Kernel (eq. 13): Ker_v(e) = w_v exp(-(e / sigma_v)^2).

Choices where the report is loose (each also stated at its function):
* r_state: several termination reasons at once -> the largest penalty (the most
  negative terminated_penalty * multiplier, multipliers from terminations.TERMINATIONS);
  a terminated step gets no alive bonus.
* r_swing (eq. 8): the report writes "+ w_a a'a / (dt_r + 1e-3)" but describes it as a
  penalty; it is applied with a minus sign.
* r_cp (eq. 10): completing the plan pays checkpoint + end bonus (eq. 10's second case)
  whether or not the final step index is a multiple of checkpoint_every; the checkpoint
  bonus is never paid twice in one step.
* r_fs (eq. 12/13): the kernel is applied to the *squared* distance, as written, so
  sigma_footstep (0.15) and sigma_footstep_bonus (0.2) are in m^2: the kernels fall to
  1/e at |df| = sqrt(sigma) = 0.39 m and 0.45 m, and are flat near 0 (exp(-d^4/sigma^2)).
  r_fs1 = -10.0, -9.3, -7.0 at |df| = 0, 0.2, 0.3 m (feet in contact: |df| >= ~0.2 m);
  r_fs2 = +10.0, +9.98, +9.6 at |df^r| = 0, 0.1, 0.2 m (0.2 m = the saturation): both
  shape weakly over the distances that occur.
* Non-finite terms are set to 0 (a NaN/inf state ends the episode with penalty_fall, its
  `nonfinite` reason; a NaN reward would poison the whole PPO batch).
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from hrp4_mjx.rl import terminations as terminations_lib
from hrp4_mjx.rl.env_config import EnvConfig

REWARD_NAMES = ("state", "phase", "checkpoint", "com_vel", "footstep_close", "footstep_bonus",
                "ang_mom", "gate", "timing", "total")


@struct.dataclass
class RewardInputs:
    """Everything the reward terms read, for one env after an agent step (vmap adds a
    leading (B,) axis to every field). Booleans may be bool or 0/1 arrays.

    Termination (all False = alive):
      terminations: {name: () bool} for every name of terminations.REASONS: the reasons
        that end the episode this step (terminations.terminal_reasons).

    Gait phase (r_phase, eq. 8-9):
      single_support: () bool, True in single support (swing), False in double support.
      com_height: () float32 CoM height z_c, m (same frame as com_height_ref).
      com_height_ref: () float32 LIP height h, m.
      action: (3,) float32 displacement actually applied this step [dx m, dy m, dyaw rad]
        (after the dt_r scaling in single support, the gate and the saturation; zeros if
        the gate is closed).
      remaining_swing: () float32 normalised remaining single-support time dt_r in [0, 1]
        (ignored in double support).

    Plan progress (r_cp, eq. 10):
      reached_new_step: () bool, the footstep index advanced during this agent step.
      step_index: () int32, the footstep index after the step.
      plan_completed: () bool, the plan was completed at this step (True on one step only).

    Tracking (eq. 11, 12, 18); only x, y (the first two components) are used, so (3,)
    vectors may be passed as they are:
      com_vel: (2,) float32 CoM velocity, m/s (world x, y).
      com_vel_ref: (2,) float32 reference CoM velocity, m/s (same frame).
      next_footstep: (2,) float32 the (displaced) next footstep relative to, and in the
        frame of, the support foot, m.
      next_footstep_orig: (2,) float32 the original (undisplaced) next footstep in the same
        support frame, m.
      ang_mom: (2,) float32 angular momentum L about the support contact point, kg m^2/s.
      ang_mom_des: (2,) float32 desired L_des (from nominal runs), kg m^2/s; zeros when
        cfg.reward.use_ang_mom_reward is off.

    Gate (r_gate, not in the report):
      gate: () float 0/1, the hybrid's gate this step (default 1: a policy without one).
      sloped_floor: () bool, the episode's floor is tilted (gate_open_cost_slope applies).
      after_push: () bool, this step is within gate_push_window agent steps after the one
        a push began in (gate_open_cost_after_push applies).

    Step timing (r_timing, not in the report):
      timing: () float in [-1, 1], the step-timing entry applied this step (0 without a
        timing action, or with the gate shut).
    """

    terminations: dict
    single_support: jnp.ndarray
    com_height: jnp.ndarray
    com_height_ref: jnp.ndarray
    action: jnp.ndarray
    remaining_swing: jnp.ndarray
    reached_new_step: jnp.ndarray
    step_index: jnp.ndarray
    plan_completed: jnp.ndarray
    com_vel: jnp.ndarray
    com_vel_ref: jnp.ndarray
    next_footstep: jnp.ndarray
    next_footstep_orig: jnp.ndarray
    ang_mom: jnp.ndarray
    ang_mom_des: jnp.ndarray
    # the hybrid's gate b in {0, 1} this step (1 for a policy without a gate): r_gate
    gate: jnp.ndarray | float = 1.0
    sloped_floor: jnp.ndarray | bool = False
    after_push: jnp.ndarray | bool = False
    timing: jnp.ndarray | float = 0.0


def _f32(x):
    return jnp.asarray(x, jnp.float32)


def _bool(x):
    return jnp.asarray(x).astype(bool)


def kernel(e, w, sigma):
    """Ker_v(e) = w exp(-(e / sigma)^2) (eq. 13); e and sigma in the same units."""
    return w * jnp.exp(-jnp.square(_f32(e) / sigma))


def _sq_norm_xy(v):
    v = _f32(v)[..., :2]
    return jnp.sum(v * v, axis=-1)


def state_reward(cfg: EnvConfig, terminations: dict):
    """r_state (eq. 7), (): alive_bonus if no reason holds, else terminated_penalty x the
    reason's multiplier (terminations.TERMINATIONS). Several reasons at once -> the
    largest penalty (the minimum of terminated_penalty * multiplier, i.e. the largest
    multiplier for a negative penalty): the worst failure is what the step is charged
    for, and penalties never add up past the floor. A fall or a non-finite state is not
    in eq. 7; both use penalty_fall."""
    flags = jnp.stack([_bool(terminations[t.name]) for t in terminations_lib.TERMINATIONS])
    worst = jnp.min(jnp.where(flags, terminations_lib.penalties(cfg), jnp.inf))
    return jnp.where(jnp.any(flags), worst, _f32(cfg.reward.alive_bonus))


def swing_reward(cfg: EnvConfig, com_height, com_height_ref, action, remaining_swing):
    """r_swing (eq. 8), (): -w_h (z_c - h)^2 - w_a a'a / (dt_r + action_damping).

    The report prints "+ w_a a'a/(dt_r + 1e-3)" while calling it a penalty on actions
    near the end of the swing; the minus sign implements the stated intent. a'a mixes m^2
    and rad^2 (dx, dy, dyaw), as in the report. dt_r is clipped at 0 so a slightly
    negative remaining time cannot flip the sign or blow up the division."""
    a = _f32(action)
    height_err = _f32(com_height) - _f32(com_height_ref)
    dt_r = jnp.maximum(_f32(remaining_swing), 0.0)
    return (-cfg.reward.w_height * jnp.square(height_err)
            - cfg.reward.w_action_swing * jnp.sum(a * a) / (dt_r + cfg.reward.action_damping))


def double_support_reward(cfg: EnvConfig, action):
    """r_ds (eq. 9), (): -w_a a'a."""
    a = _f32(action)
    return -cfg.reward.w_action_ds * jnp.sum(a * a)


def phase_reward(cfg: EnvConfig, single_support, com_height, com_height_ref, action, remaining_swing):
    """r_phase, (): r_swing in single support, r_ds in double support."""
    return jnp.where(_bool(single_support),
                     swing_reward(cfg, com_height, com_height_ref, action, remaining_swing),
                     double_support_reward(cfg, action))


def checkpoint_reward(cfg: EnvConfig, reached_new_step, step_index, plan_completed):
    """r_cp (eq. 10), (): checkpoint_bonus when the footstep index has just advanced to a
    positive multiple of checkpoint_every; checkpoint_bonus + end_of_plan_bonus on the step
    that completes the plan (eq. 10's second case, whatever the final index). Paid at most
    once per step."""
    idx = jnp.asarray(step_index, jnp.int32)
    at_checkpoint = _bool(reached_new_step) & (idx > 0) & (idx % cfg.reward.checkpoint_every == 0)
    done = _bool(plan_completed)
    return (jnp.where(at_checkpoint | done, _f32(cfg.reward.checkpoint_bonus), 0.0)
            + jnp.where(done, _f32(cfg.reward.end_of_plan_bonus), 0.0))


def com_vel_reward(cfg: EnvConfig, com_vel, com_vel_ref):
    """r_CoM (eq. 11), (): Ker(vx - vx_ref) + Ker(vy - vy_ref), w_vel_ref, sigma_vel_ref (m/s).
    Maximum 2 w_vel_ref at perfect tracking."""
    e = _f32(com_vel)[..., :2] - _f32(com_vel_ref)[..., :2]
    return jnp.sum(kernel(e, cfg.reward.w_vel_ref, cfg.reward.sigma_vel_ref), axis=-1)


def footstep_close_reward(cfg: EnvConfig, next_footstep):
    """r_fs1 (eq. 12), (): -Ker_f(|df|^2) with w_footstep_close (None: w_footstep),
    sigma_footstep; df = the next
    footstep's (x, y) relative to the support foot, m. The kernel takes the squared
    distance as written in eq. 12, so sigma_footstep is in m^2 (see the module doc for how
    flat that makes the penalty)."""
    w = cfg.reward.w_footstep if cfg.reward.w_footstep_close is None else cfg.reward.w_footstep_close
    return -kernel(_sq_norm_xy(next_footstep), w, cfg.reward.sigma_footstep)


def footstep_bonus_reward(cfg: EnvConfig, next_footstep, next_footstep_orig):
    """r_fs2 (eq. 12), (): Ker_f(|df^r|^2) with w_footstep, sigma_footstep_bonus (m^2); df^r
    = displaced minus original next footstep (x, y) in the support frame, m. The caller
    gates it on cfg.reward.use_footstep_bonus."""
    d = _f32(next_footstep)[..., :2] - _f32(next_footstep_orig)[..., :2]
    return kernel(_sq_norm_xy(d), cfg.reward.w_footstep, cfg.reward.sigma_footstep_bonus)


def ang_mom_reward(cfg: EnvConfig, ang_mom, ang_mom_des):
    """r_L (eq. 18), (): Ker_L(|L_des - L|) with w_ang_mom, sigma_ang_mom (kg m^2/s) on the
    (x, y) components. Written with |e|^2 directly (no sqrt, so no NaN gradient at e = 0).
    The caller gates it on cfg.reward.use_ang_mom_reward."""
    e2 = _sq_norm_xy(_f32(ang_mom_des)[..., :2] - _f32(ang_mom)[..., :2])
    return cfg.reward.w_ang_mom * jnp.exp(-e2 / cfg.reward.sigma_ang_mom**2)


def gate_reward(cfg: EnvConfig, gate, sloped_floor=False, after_push=False):
    """r_gate, (): -c x b, the cost of an open hybrid gate (not in the report), with c =
    gate_open_cost, or gate_open_cost_slope where the floor is sloped and that is set, or
    gate_open_cost_after_push within the window after a push where that is set. 0 with
    the default costs, and for a policy without a gate only if the costs are 0: the
    caller passes b = 1 there, and EnvConfig refuses a cost without a gate."""
    r = cfg.reward
    cost = r.gate_open_cost
    if r.gate_open_cost_slope is not None:
        cost = jnp.where(_bool(sloped_floor), r.gate_open_cost_slope, r.gate_open_cost)
    if r.gate_open_cost_after_push is not None:
        cost = jnp.where(_bool(after_push), r.gate_open_cost_after_push, cost)
    return -_f32(cost) * _f32(gate)


def timing_reward(cfg: EnvConfig, timing):
    """r_timing, (): -c x u^2, the cost of moving a swing's length (not in the report), with
    c = timing_change_cost and u the applied step-timing entry in [-1, 1]. 0 with the
    default cost; EnvConfig refuses a cost without a timing action."""
    return -_f32(cfg.reward.timing_change_cost) * jnp.square(_f32(timing))


def compute_rewards(cfg: EnvConfig, inputs: RewardInputs) -> dict:
    """Every reward term of one env step by name, plus 'total'.

    Args:
      cfg: static env config (flags gate r_fs2 and r_L in Python: no traced branch).
      inputs: `RewardInputs` of one env (vmap for a batch).

    Returns:
      dict with keys `REWARD_NAMES`, each a () float32: the terms (0 when gated off or
      non-finite) and 'total' = max(sum of the terms, cfg.reward.reward_floor).
    """
    zero = jnp.zeros((), jnp.float32)
    terms = {
        "state": state_reward(cfg, inputs.terminations),
        "phase": phase_reward(cfg, inputs.single_support, inputs.com_height, inputs.com_height_ref,
                              inputs.action, inputs.remaining_swing),
        "checkpoint": checkpoint_reward(cfg, inputs.reached_new_step, inputs.step_index,
                                        inputs.plan_completed),
        "com_vel": com_vel_reward(cfg, inputs.com_vel, inputs.com_vel_ref),
        "footstep_close": footstep_close_reward(cfg, inputs.next_footstep),
        "footstep_bonus": (footstep_bonus_reward(cfg, inputs.next_footstep, inputs.next_footstep_orig)
                           if cfg.reward.use_footstep_bonus else zero),
        "ang_mom": (ang_mom_reward(cfg, inputs.ang_mom, inputs.ang_mom_des)
                    if cfg.reward.use_ang_mom_reward else zero),
        "gate": gate_reward(cfg, inputs.gate, inputs.sloped_floor, inputs.after_push),
        "timing": timing_reward(cfg, inputs.timing),
    }
    terms = {k: jnp.where(jnp.isfinite(v), _f32(v), 0.0) for k, v in terms.items()}
    terms["total"] = jnp.maximum(sum(terms.values()), _f32(cfg.reward.reward_floor))
    return terms


__all__ = ["REWARD_NAMES", "RewardInputs", "kernel", "state_reward", "swing_reward",
           "double_support_reward", "phase_reward", "checkpoint_reward", "com_vel_reward",
           "footstep_close_reward", "footstep_bonus_reward", "ang_mom_reward", "gate_reward",
           "timing_reward", "compute_rewards"]
