"""The report's MDP as a batched, jittable brax environment on the nominal controller.

One agent step is a pipeline of small pure stages over a typed state (`EnvState`,
env_state.py), each a function of the static `EnvSpec` (config, controller, plan pool):

  decode_action     the action -> displacement, xi, gate (displacement.py)
  apply_action      the displaced plan and the known gravity into the walker
  force_push        an evaluation's `ForcedDisturbance` (explicit argument, optional)
  sample_push       a random push (curriculum-scaled) if none is in progress
  run_ticks         K control ticks in a lax.scan (controller.py) under the slope and the
                    push, with the residual observer (residual.py)
  episode_outcome   terminations (terminations.py), plan completion, truncation
  reward_inputs     -> rewards.compute_rewards (eq. 6-13, + eq. 18 for approach 4)
  observe           eq. (5)'s named blocks (observation.py), frame-stacked
  step_metrics      `metrics['reward/<name>']`, `termination/<reason>`, ...
  update_curriculum (curriculum.py)

`advance_state` composes them (EnvState -> EnvState + `Transition`), brax-free.
`FootstepEnv` is the thin brax adapter: `State.pipeline_state` is the EnvState,
`State.info` holds only brax's conventions (`truncation`, `steps`) and what wrappers add.

Episodes end by termination, decided by the physics as in the report's code (ID
infeasible, feet collision, fall, non-finite state; IS-MPC not converged only with
`terminate_on_mpc_failure`, otherwise it is a metric) or truncation (plan complete:
step index >= plan length - 3; or `max_agent_steps`). The environment resets ITSELF
when an episode ends: the returned state is the first state of a fresh episode (new
plan from the curriculum, new slope, new randomness, the whole controller state
re-initialised), with `done` = 1 and `info['truncation']` telling truncation from
termination, exactly as brax's training loop expects. Do not put brax's AutoResetWrapper
around it (that wrapper replays one cached initial state for every episode): use
`wrap_for_training`.

NaN containment: a robot whose state went non-finite is terminated and reset by the
same `jnp.where`, its reward and observation are replaced by finite values first, so
nothing non-finite leaves `step` (batch statistics and PPO updates stay clean).
"""

from __future__ import annotations

import dataclasses
import hashlib
import os

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import VmapWrapper
from flax import struct

from hrp4_mjx.control import controller as ctl
from hrp4_mjx.control import disturbances, geometry, kinematics, residual
from hrp4_mjx.control import plan as plan_lib
from hrp4_mjx.control.config import STEP_TIMINGS
from hrp4_mjx.control.robot import load_robot
from hrp4_mjx.rl import curriculum, displacement, gated_loss, observation, rewards, terminations
from hrp4_mjx.rl.env_config import PUSH_DIRECTIONS_DEG, EnvConfig
from hrp4_mjx.rl.env_state import (
    PUSH_BODY_NAMES,
    PUSH_FREE,
    Disturbance,
    EnvState,
    ForcedDisturbance,
    quiet_disturbance,
)
from hrp4_mjx.rl.observation import OBS_LAYOUT, OBS_SIZE, ObsLayout, observation_layout
from hrp4_mjx.rl.terminations import REASONS, TERMINATIONS, terminal_reasons

# per-step metrics besides reward/<term> and termination/<reason> (brax sums each over an
# episode: the level at the episode's end, success 0/1, pushes received, ...)
STEP_METRICS = ("level", "plan_completed", "pushes", "displacement_norm", "com_vel_error", "intervened",
                "gate_open", "residual_flagged", "mpc/failed_ticks", "mpc/max_primal_residual")
METRIC_NAMES = (tuple(f"reward/{k}" for k in rewards.REWARD_NAMES)
                + tuple(f"termination/{t.name}" for t in TERMINATIONS) + STEP_METRICS)


def make_env_controller(cfg: EnvConfig, robot=None) -> ctl.Controller:
    """The controller an env of this config walks: its robot (loaded unless given) with the
    config's step timing (config.STEP_TIMINGS[cfg.step_timing])."""
    robot = robot or load_robot(cfg.robot)
    return ctl.make_controller(robot, ctl.default_controller_config(robot, timing=cfg.step_timing))


# ---- the static part ---------------------------------------------------------------------

@dataclasses.dataclass(frozen=True, eq=False)
class EnvSpec:
    """Everything the stages read that never changes (constants under jit).

    cfg: the EnvConfig (its collision box filled in from the robot's sole).
    ctrl: the controller (robot, ControllerConfig, IS-MPC matrices).
    layout: the observation's named blocks.
    pool: plan names; pool_vrefs (P, S, 3) their reference velocities padded to the plan
      capacity; pool_lengths (P,) their footstep counts.
    residual_params: the residual observer's (cfg.residual.residual_kind).
    init_walker: the walker of an episode's first tick (its plan replaced per episode).
    push_bodies: (4,) body ids in PUSH_BODY_NAMES order (torso, base, left, right foot).
    l_des: (P, T, 3) nominal angular momentum (approach 4), or None.
    """

    cfg: EnvConfig
    ctrl: ctl.Controller
    layout: ObsLayout
    pool: tuple
    pool_vrefs: jax.Array
    pool_lengths: jax.Array
    residual_params: residual.ResidualParams
    init_walker: ctl.WalkerState
    push_bodies: np.ndarray
    l_des: jax.Array | None


def make_env_spec(cfg: EnvConfig | None = None, controller: ctl.Controller | None = None,
                  desired_angular_momentum: np.ndarray | None = None) -> EnvSpec:
    """The EnvSpec of a config: checks that the controller walks the config's robot with
    its step timing, computes L_des (cached on disk) where approach 4 needs it."""
    cfg = cfg or EnvConfig()
    timing = STEP_TIMINGS[cfg.step_timing]
    ctrl = controller or make_env_controller(cfg)
    if ctrl.robot.name != cfg.robot:
        raise ValueError(f"EnvConfig.robot = {cfg.robot!r} but the controller walks {ctrl.robot.name!r}")
    mismatch = {k: getattr(ctrl.cfg, k) for k, v in timing.items() if getattr(ctrl.cfg, k) != v}
    if mismatch:
        raise ValueError(f"EnvConfig.step_timing = {cfg.step_timing!r} is {timing} but the "
                         f"controller's config has {mismatch}")
    if cfg.action.step_timing_bound >= ctrl.cfg.ss_ticks:
        raise ValueError(f"EnvConfig.action.step_timing_bound = {cfg.action.step_timing_bound} ticks must be "
                         f"below the single support's {ctrl.cfg.ss_ticks} ticks (a swing needs >= 1 tick)")
    robot, ccfg = ctrl.robot, ctrl.cfg
    # the anti-collision box from the robot's sole where not given
    sole_length, sole_width = robot.sole_size
    cfg = cfg.replace(collision_box_x=cfg.action.collision_box_x or sole_length,
                      collision_box_y=cfg.action.collision_box_y or round(sole_width + 0.04, 6))
    # evaluation: one plan (which may be a validation plan); training: the pool
    pool = (cfg.evaluation.eval_plan,) if cfg.evaluation.eval_plan else curriculum.plan_pool(cfg)
    vrefs, lengths = [], []
    for name in pool:
        rows = np.asarray(plan_lib.NAMED_PLANS[name], np.float32)
        pad = np.repeat(rows[-1:], ccfg.plan_capacity - len(rows), axis=0)
        vrefs.append(np.concatenate([rows, pad]))
        lengths.append(len(rows))
    l_des = None
    if cfg.observation.angular_momentum_obs or cfg.reward.use_ang_mom_reward:
        if desired_angular_momentum is None:
            desired_angular_momentum = nominal_angular_momentum(ctrl, pool)
        l_des = jnp.asarray(desired_angular_momentum, jnp.float32)
    return EnvSpec(
        cfg=cfg, ctrl=ctrl, layout=observation_layout(cfg), pool=pool,
        pool_vrefs=jnp.asarray(np.stack(vrefs)), pool_lengths=jnp.asarray(lengths, jnp.int32),
        residual_params=observer_params(cfg, ccfg),
        init_walker=ctl.init_walker(ctrl, ctl.build_plan(ctrl, cfg.levels.default_plan)),
        push_bodies=np.array([robot.torso_body, robot.base_body,
                              int(robot.mj_model.site_bodyid[robot.left_sole_site]),
                              int(robot.mj_model.site_bodyid[robot.right_sole_site])]),
        l_des=l_des)


def _l_des_at(spec: EnvSpec, plan_index, tick):
    t = jnp.minimum(tick, spec.l_des.shape[1] - 1)
    return spec.l_des[plan_index, t]


# ---- episode start -----------------------------------------------------------------------

def initial_measurement(spec: EnvSpec) -> observation.Measurement:
    """What the first observation of an episode sees: the robot standing in its initial
    posture (nothing measured yet)."""
    r = spec.ctrl.robot
    com = jnp.asarray(r.init_com, jnp.float32)
    zmp = jnp.array([com[0], com[1], 0.0])
    return observation.Measurement(com_pos=com, com_vel=jnp.zeros(3),
                                   sole_pos=jnp.asarray(spec.ctrl.init_sole_pos), zmp=zmp, zmp_ref=zmp,
                                   base_angvel=jnp.zeros(3), ang_mom=jnp.zeros(3))


def sample_episode(spec: EnvSpec, key, level, slope=None):
    """(walker, plan, plan index, slope (2,)) of a new episode at curriculum `level`: its
    plan from the pool, its slope sampled from the level's range or slope_box, zero in a
    flat_fraction of episodes (cfg.fixed_slope_* or `slope`, an evaluation's, replace it;
    the draws are made all the same)."""
    cfg, ccfg, robot = spec.cfg, spec.ctrl.cfg, spec.ctrl.robot
    k_plan, k_tx, k_ty = jax.random.split(key, 3)
    if cfg.evaluation.eval_plan:
        plan_index = jnp.zeros((), jnp.int32)
    else:
        plan_index = curriculum.sample_plan_index(k_plan, level, cfg)
    plan = plan_lib.make_plan(spec.pool_vrefs[plan_index], spec.pool_lengths[plan_index],
                              robot.init_left_sole, robot.init_right_sole, ccfg)
    box = cfg.disturbance.slope_box
    if box and cfg.disturbance.disturbances:  # one scenario's family, signed, level-free
        sampled = jax.random.uniform(k_tx, (2,), minval=jnp.array([box[0], box[2]], jnp.float32),
                                     maxval=jnp.array([box[1], box[3]], jnp.float32))
        if cfg.disturbance.slope_box_mirrored:  # the floor's mirror image about the walking
            # plane in half the episodes (key folded from k_ty: the other draws stay)
            mirror = jax.random.bernoulli(jax.random.fold_in(k_ty, 2), 0.5)
            sampled = sampled.at[0].multiply(jnp.where(mirror, -1.0, 1.0))
    else:  # the level's magnitude on each axis, its sign random
        lo, hi = curriculum.slope_range(level, cfg)
        mag = jax.random.uniform(k_tx, (2,), minval=lo, maxval=hi)
        sampled = mag * jnp.where(jax.random.bernoulli(k_ty, 0.5, (2,)), 1.0, -1.0)
    if cfg.disturbance.flat_fraction > 0:  # a share of flat episodes (key folded from k_ty:
        # the other draws stay those without it)
        flat = jax.random.bernoulli(jax.random.fold_in(k_ty, 1), cfg.disturbance.flat_fraction)
        sampled = jnp.where(flat, 0.0, sampled)
    if cfg.evaluation.fixed_slope_x is not None:
        sampled = jnp.array([cfg.evaluation.fixed_slope_x, cfg.evaluation.fixed_slope_y], jnp.float32)
    if slope is not None:
        sampled = jnp.asarray(slope, jnp.float32)
    walker = spec.init_walker.replace(controller=spec.init_walker.controller.replace(plan=plan))
    return walker, plan, plan_index, sampled


def start_episode(spec: EnvSpec, rng, key, cur: curriculum.CurriculumState, slope=None) -> EnvState:
    """The EnvState of a fresh episode drawn with `key` at cur's level (start_level without
    curriculum); `rng` becomes the episode's key; cur is carried over."""
    cfg = spec.cfg
    level = cur.level if cfg.levels.curriculum else jnp.asarray(cfg.levels.start_level, jnp.int32)
    walker, plan, plan_index, slope = sample_episode(spec, key, level, slope)
    l_des = _l_des_at(spec, plan_index, walker.controller.tick) if spec.l_des is not None else None
    # the gravity the controller will know from the first agent step on (apply_action)
    known = ctl.known_gravity(spec.ctrl, slope[0], slope[1], cfg.id_knows_slope)
    frame = observation.observe(spec.layout, walker.controller.plan, plan, walker.controller.tick,
                                initial_measurement(spec), spec.pool_vrefs[plan_index], l_des, known)
    return EnvState(
        walker=walker, nominal_plan=plan, plan_index=plan_index, disturbance=quiet_disturbance(slope),
        curriculum=cur,
        # energy-based residual observer (unprimed: its first tick only records E, P)
        residual=residual.init_residual(spec.residual_params), residual_flag=jnp.zeros((), bool),
        obs_history=observation.first_stack(spec.layout, frame), rng=rng,
        agent_steps=jnp.zeros((), jnp.int32), last_step_index=jnp.zeros((), jnp.int32),
        steps_since_push=jnp.asarray(PUSH_FREE, jnp.int32),
        steps_since_flag=jnp.asarray(PUSH_FREE, jnp.int32))


def initial_state(spec: EnvSpec, rng, slope=None) -> EnvState:
    """The first EnvState of training (curriculum at start_level)."""
    key, sub = jax.random.split(rng)
    return start_episode(spec, key, sub, curriculum.init_curriculum(spec.cfg), slope)


# ---- the stages of an agent step ----------------------------------------------------------

@struct.dataclass
class Action:
    """A decoded agent action (one env).

    delta: (3,) displacement [dx m, dy m, dyaw rad] in the support frame (action x bound).
    xi: () the geometric scaling over later footsteps (learned or the config's).
    gate: () float 0/1, whether the displacement (and the timing entry) is applied.
    timing: () the step-timing entry in [-1, 1] (0 without a timing action).
    applied: (3,) clip(delta) x gate: the reward's a (eq. 8-9), before the remaining-swing
      scaling (eq. 8 penalises it more as the swing ends; the scaled one would vanish there).
    """

    delta: jax.Array
    xi: jax.Array
    gate: jax.Array
    applied: jax.Array
    timing: jax.Array


def action_layout(cfg: EnvConfig) -> dict[str, int]:
    """Index of every entry of the action: dx, dy, dtheta, then xi (a learned xi), timing (a
    step-timing action) and gate (the hybrid's), where the config has them, in that order."""
    ac = cfg.action
    names = (["dx", "dy", "dtheta"] + ["xi"] * bool(ac.learn_xi) + ["timing"] * bool(ac.step_timing_bound > 0)
             + ["gate"] * bool(ac.gate))
    return {name: i for i, name in enumerate(names)}


def timing_entry(cfg: EnvConfig) -> int | None:
    """Index of the step-timing entry in the action, None without a timing action."""
    return action_layout(cfg).get("timing")


def observer_params(cfg: EnvConfig, ccfg) -> residual.ResidualParams:
    """The observer of cfg.residual: the energy kind with residual_threshold and _window,
    the force kind with force_threshold and force_window."""
    rc = cfg.residual
    force = rc.residual_kind == "force"
    return residual.make_residual_params(ccfg, gain=rc.residual_gain,
                                         threshold=rc.force_threshold if force else rc.residual_threshold,
                                         window=rc.force_window if force else rc.residual_window,
                                         kind=rc.residual_kind)


def observer_gate(cfg: EnvConfig, residual_flag, steps_since_flag):
    """() bool, the residual gate of the next agent step: the last tick's flag (residual_hold
    0, the report's rule), or a flag on any tick of the last residual_hold agent steps."""
    hold = cfg.residual.residual_hold
    return residual_flag if hold == 0 else jnp.asarray(steps_since_flag) < hold


def decode_action(cfg: EnvConfig, action, residual_flag, steps_since_push=PUSH_FREE) -> Action:
    """Action (3,) [+xi] [+timing] [+gate] in [-1, 1] -> Action; with cfg.residual.residual_gate (evaluation)
    the displacement acts only while residual_flag (observer_gate's) is set, and with
    cfg.action.act_after_push_window = N only on the N agent steps after a push's
    (steps_since_push < N: EnvState's count, 0 on the step after the push's)."""
    ac, layout = cfg.action, action_layout(cfg)
    delta = action[:3] * ac.action_bound
    xi = displacement.map_xi(action[layout["xi"]], cfg) if "xi" in layout else jnp.asarray(ac.xi, jnp.float32)
    gate = (action[layout["gate"]] > 0.0).astype(jnp.float32) if "gate" in layout else jnp.ones(())
    if cfg.residual.residual_gate:
        gate = gate * residual_flag.astype(jnp.float32)
    if ac.act_after_push_window > 0:
        gate = gate * (jnp.asarray(steps_since_push) < ac.act_after_push_window).astype(jnp.float32)
    applied = jnp.clip(delta, -ac.action_bound, ac.action_bound) * gate
    timing = jnp.clip(action[layout["timing"]], -1.0, 1.0) if "timing" in layout else jnp.zeros(())
    return Action(delta=delta, xi=xi, gate=gate, applied=applied, timing=timing)


def apply_action(spec: EnvSpec, walker: ctl.WalkerState, nominal_plan, act: Action, slope):
    """(walker, timing, DisplacementInfo): the walker with its plan displaced by the action
    and retimed by the action (the timing action, if any) and the gravity the controller
    knows (the slope's, not the pushes'); timing is the step timing at the current tick,
    which neither edit changes (the retimed step has not begun)."""
    cs = walker.controller
    timing = plan_lib.step_timing(cs.plan, cs.tick)
    new_plan, disp_info = displacement.displace_plan(cs.plan, nominal_plan, timing, act.delta, act.xi,
                                                     act.gate, spec.cfg)
    new_plan = displacement.retime_plan(new_plan, nominal_plan, timing, act.timing, act.gate, spec.cfg)
    known = ctl.known_gravity(spec.ctrl, slope[0], slope[1], spec.cfg.id_knows_slope)
    return walker.replace(controller=cs.replace(plan=new_plan, gravity=known)), timing, disp_info


def force_push(cfg: EnvConfig, dist: Disturbance, forced: ForcedDisturbance | None) -> Disturbance:
    """The disturbance with an evaluation's forced push started where `forced.push`."""
    if forced is None:
        return dist
    on = forced.push
    return dist.replace(push_ticks_left=jnp.where(on, cfg.disturbance.push_ticks, dist.push_ticks_left),
                        push_body=jnp.where(on, forced.push_body, dist.push_body),
                        push_force=jnp.where(on, forced.push_force, dist.push_force),
                        push_offset=jnp.where(on, forced.push_offset, dist.push_offset))


def flat_floor(slope) -> jax.Array:
    """() bool: the episode's floor is untilted. The flat-floor push range and rate and
    the gate's flat-floor cost apply where it is; sampled slopes are exactly 0 on flat
    episodes (flat_fraction), so no tolerance is needed."""
    return jnp.all(jnp.asarray(slope) == 0.0)


def direction_extra_force(cfg: EnvConfig, relative_angle) -> jax.Array:
    """() float32, N: flat_push_direction_extra at `relative_angle` (rad, counter-clockwise
    from the support footstep's forward), linear between its 8 directions and periodic;
    0 where it is ()."""
    extra = cfg.disturbance.flat_push_direction_extra
    if extra == ():
        return jnp.zeros((), jnp.float32)
    return jnp.interp(relative_angle, jnp.deg2rad(jnp.asarray(PUSH_DIRECTIONS_DEG, jnp.float32)),
                      jnp.asarray(extra, jnp.float32), period=2.0 * jnp.pi)


def sample_push(spec: EnvSpec, dist: Disturbance, key, timing: plan_lib.StepTiming, level,
                heading=0.0, pushed_before=False, agent_step=0) -> Disturbance:
    """Start a push with push_probability if none is active (body: torso, base, or the
    swing foot, the latter only in single support); force horizontal, random direction,
    magnitude from the level's range (a flat floor's own range and rate where
    flat_push_* are set, its own body with flat_push_body, and its magnitude raised by
    flat_push_direction_extra at the push's direction relative to `heading`, the support
    footstep's yaw, rad); a finished push's force is cleared. On a flat floor
    flat_push_once starts none where `pushed_before` (the episode has had a push), and
    flat_push_from_step none before that `agent_step` (agent steps done this episode)."""
    cfg, dc, bodies = spec.cfg, spec.cfg.disturbance, spec.push_bodies
    k_p, k_body, k_mag, k_dir, k_off, k_offdir = jax.random.split(key, 6)
    flat = flat_floor(dist.slope)
    lo, hi = curriculum.push_force_range(level, cfg, flat)
    probability = dc.push_probability
    if dc.flat_push_probability is not None:
        probability = jnp.where(flat, dc.flat_push_probability, probability)
    start = (jax.random.uniform(k_p) < probability) & (dist.push_ticks_left <= 0)
    start = start & (hi > 0)
    if dc.flat_push_once:
        start = start & ~(flat & jnp.asarray(pushed_before))
    if dc.flat_push_from_step > 0:
        start = start & ~(flat & (jnp.asarray(agent_step) < dc.flat_push_from_step))
    choices = jnp.where(timing.single_support, 3, 2)  # swing foot only in single support
    pick = jnp.minimum(jnp.floor(jax.random.uniform(k_body) * choices).astype(jnp.int32), choices - 1)
    if dc.flat_push_body == "torso":
        pick = jnp.where(flat, 0, pick)
    swing_body = jnp.where(timing.support_left, bodies[3], bodies[2])
    body = jnp.where(pick == 2, swing_body, jnp.asarray(bodies)[pick])
    mag = jax.random.uniform(k_mag, minval=lo, maxval=hi)
    ang = jax.random.uniform(k_dir, minval=-jnp.pi, maxval=jnp.pi)
    if dc.flat_push_direction_extra != ():
        scale = curriculum.push_force_scale(level, cfg)
        mag = mag + jnp.where(flat, scale * direction_extra_force(cfg, ang - heading), 0.0)
    force = mag * jnp.array([jnp.cos(ang), jnp.sin(ang), 0.0])
    off_dir = jax.random.normal(k_offdir, (3,))
    off_dir = off_dir / jnp.maximum(jnp.linalg.norm(off_dir), 1e-6)
    offset = off_dir * jax.random.uniform(k_off, minval=dc.push_offset_min, maxval=dc.push_offset_max)
    ticks_left = jnp.where(start, dc.push_ticks, dist.push_ticks_left)
    still = ticks_left > 0
    return dist.replace(push_ticks_left=ticks_left, push_body=jnp.where(start, body, dist.push_body),
                        push_force=jnp.where(start, force, jnp.where(still, dist.push_force, 0.0)),
                        push_offset=jnp.where(start, offset, dist.push_offset))


@struct.dataclass
class Ticks:
    """The K control ticks of one agent step (leading axis K).

    info: stacked controller.TickInfo; residual_r, residual_flag: the observer's r and
    flag; push_active: bool, the push acted on that tick; qpos: (K, nq) for videos;
    push_point: (3,) where the step's push acts (world, at the step's start).
    """

    info: ctl.TickInfo
    residual_r: jax.Array
    residual_flag: jax.Array
    push_active: jax.Array
    qpos: jax.Array
    push_point: jax.Array


def run_ticks(spec: EnvSpec, walker: ctl.WalkerState, dist: Disturbance, res: residual.ResidualState):
    """(walker, disturbance, residual state, Ticks) after cfg.action.ticks_per_step control ticks
    under the slope's wrench and the push (xfrc_applied), the observer run on every tick."""
    cfg, ccfg, robot = spec.cfg, spec.ctrl.cfg, spec.ctrl.robot
    slope_w = disturbances.slope_wrench(robot, ccfg.g, dist.slope[0], dist.slope[1])
    push_torque = jnp.cross(dist.push_offset, dist.push_force)
    bodies = jnp.arange(robot.mj_model.nbody)[:, None] == dist.push_body
    push_point = walker.data.xipos[dist.push_body] + dist.push_offset
    push_wrench = jnp.concatenate([dist.push_force, push_torque])[None, :]
    params = spec.residual_params

    def tick(carry, _):
        w, ticks_left, r_state = carry
        active = ticks_left > 0
        push = jnp.where(bodies & active, push_wrench, 0.0)
        w = w.replace(data=w.data.replace(xfrc_applied=slope_w + push))
        w, tinfo = ctl.control_tick(spec.ctrl, w)
        r_state, r, flag = residual.residual_step(params, r_state, residual.inputs_from_tick(tinfo),
                                                  ccfg.dt_s)
        if params.kind == "force":  # logged as |r|, m/s^2 (the energy kind's r is a signed scalar)
            r = residual.residual_magnitude(r)
        return (w, ticks_left - 1, r_state), (tinfo, r, flag, active, w.data.qpos)

    (walker, ticks_left, res), (tinfo, res_r, res_flag, active, qpos) = jax.lax.scan(
        tick, (walker, dist.push_ticks_left, res), None, length=cfg.action.ticks_per_step)
    dist = dist.replace(push_ticks_left=jnp.maximum(ticks_left, 0))
    return walker, dist, res, Ticks(info=tinfo, residual_r=res_r, residual_flag=res_flag,
                                    push_active=active, qpos=qpos, push_point=push_point)


@struct.dataclass
class Outcome:
    """How the agent step ended the episode (or not).

    reasons: {name: () bool} the termination reasons that end it (terminal_reasons);
    terminated, completed (the plan, not terminated), truncated (completed or
    max_agent_steps, not terminated), done = terminated | truncated; timing: the step
    timing after the step.
    """

    reasons: dict
    terminated: jax.Array
    completed: jax.Array
    truncated: jax.Array
    done: jax.Array
    timing: plan_lib.StepTiming


def episode_outcome(spec: EnvSpec, walker: ctl.WalkerState, ticks: Ticks, agent_steps) -> Outcome:
    """Terminations (the physics of the K ticks), plan completion (step index >= n - 3)
    and truncation, `agent_steps` counting this step."""
    cfg, ctrl = spec.cfg, spec.ctrl
    found = terminations.detect(ticks.info, ctrl.mpc.primal_tol, ctrl.cfg.h, ctrl.robot.sole_size)
    reasons = terminal_reasons(cfg, found)
    terminated = terminations.terminated(reasons)
    cs = walker.controller
    timing = plan_lib.step_timing(cs.plan, cs.tick)
    completed = (timing.index >= cs.plan.num_steps - 3) & ~terminated
    truncated = (completed | (agent_steps >= cfg.max_agent_steps)) & ~terminated
    return Outcome(reasons=reasons, terminated=terminated, completed=completed, truncated=truncated,
                   done=terminated | truncated, timing=timing)


@struct.dataclass
class Tracking:
    """What the reward and the metrics compare after the step: CoM velocity and its
    world-frame reference (3,), L and L_des (3,) about the support sole (zeros unless
    approach 4)."""

    com_vel: jax.Array
    vref_world: jax.Array
    ang_mom: jax.Array
    ang_mom_des: jax.Array


def tracking(spec: EnvSpec, state: EnvState, walker: ctl.WalkerState, ticks: Ticks,
             timing: plan_lib.StepTiming) -> Tracking:
    """Tracking after the step (state: the EnvState before it; timing: after it): the
    plan's reference velocity of the current step rotated to the world by its footstep's
    yaw; L about the support sole and L_des at the tick only where approach 4 has L_des."""
    cs = walker.controller
    vref = spec.pool_vrefs[state.plan_index, timing.index]
    vref_world = geometry.to_world(cs.plan.pose[timing.index, 2], vref)
    l_now = l_des = jnp.zeros(3)
    if spec.l_des is not None:
        support_xyz = ticks.info.sole_pos[-1, jnp.where(timing.support_left, 0, 1)]
        l_now = kinematics.angular_momentum(spec.ctrl.robot, walker.data, support_xyz)
        l_des = _l_des_at(spec, state.plan_index, cs.tick)
    return Tracking(com_vel=ticks.info.com_vel[-1], vref_world=vref_world, ang_mom=l_now, ang_mom_des=l_des)


def reward_inputs(spec: EnvSpec, state: EnvState, walker: ctl.WalkerState, ticks: Ticks, act: Action,
                  outcome: Outcome, track: Tracking) -> rewards.RewardInputs:
    """rewards.RewardInputs of the step (state: the EnvState before it)."""
    cs, timing = walker.controller, outcome.timing
    support_pose = cs.plan.pose[timing.index]
    nxt = jnp.minimum(timing.index + 1, cs.plan.num_steps - 1)
    return rewards.RewardInputs(
        terminations=outcome.reasons,
        single_support=timing.single_support, com_height=ticks.info.com_pos[-1, 2],
        com_height_ref=jnp.asarray(spec.ctrl.cfg.h, jnp.float32),
        action=act.applied, remaining_swing=timing.swing_remaining,
        reached_new_step=timing.index > state.last_step_index, step_index=timing.index,
        plan_completed=outcome.completed, com_vel=track.com_vel[:2], com_vel_ref=track.vref_world[:2],
        next_footstep=geometry.rel_pose(support_pose, cs.plan.pose[nxt])[:2],
        next_footstep_orig=geometry.rel_pose(support_pose, state.nominal_plan.pose[nxt])[:2],
        ang_mom=track.ang_mom[:2], ang_mom_des=track.ang_mom_des[:2], gate=act.gate,
        sloped_floor=~flat_floor(state.disturbance.slope), timing=act.timing * act.gate,
        after_push=state.steps_since_push < spec.cfg.reward.gate_push_window)


def step_metrics(terms: dict, outcome: Outcome, level, push_onset, ticks: Ticks, act: Action, disp_info,
                 track: Tracking) -> dict:
    """metrics of one agent step (keys METRIC_NAMES); level: the curriculum's after it."""
    mpc = ticks.info
    metrics = {f"reward/{k}": jnp.nan_to_num(terms[k]) for k in rewards.REWARD_NAMES}
    metrics.update({f"termination/{r}": v.astype(jnp.float32) for r, v in outcome.reasons.items()})
    metrics.update({"level": jnp.where(outcome.done, level, 0).astype(jnp.float32),
                    "plan_completed": outcome.completed.astype(jnp.float32),
                    "pushes": push_onset.astype(jnp.float32),
                    # IS-MPC status (an episode end only with terminate_on_mpc_failure)
                    "mpc/failed_ticks": jnp.sum(~mpc.mpc_converged).astype(jnp.float32),
                    "mpc/max_primal_residual": jnp.nan_to_num(jnp.max(mpc.mpc_primal_residual)),
                    "displacement_norm": jnp.linalg.norm(disp_info.applied_first[:2]),
                    "com_vel_error": jnp.nan_to_num(jnp.linalg.norm(track.com_vel[:2]
                                                                    - track.vref_world[:2])),
                    "intervened": act.gate * (jnp.max(jnp.abs(act.delta)) > 0),
                    # the action's gate this step (learned, push window, residual): 1 where the
                    # env applied it; per episode, the agent steps it acted on
                    "gate_open": jnp.asarray(act.gate, jnp.float32),
                    "residual_flagged": jnp.any(ticks.residual_flag).astype(jnp.float32)})
    assert set(metrics) == set(METRIC_NAMES), sorted(set(metrics) ^ set(METRIC_NAMES))
    return metrics


def zero_metrics() -> dict:
    return {k: jnp.zeros(()) for k in METRIC_NAMES}


@struct.dataclass
class Transition:
    """What an agent step returns besides the new EnvState (one env).

    obs: the stacked observation; reward () (finite); done, truncated () bool;
    terminated () bool; metrics {METRIC_NAMES: ()}; reset_key: the key of the reset
    that replaces the episode if done; trace: per-step evaluation trace (per tick: CoM,
    ZMP, residual r and its flag, push activity, qpos, IS-MPC status; the step's push,
    xi, gate, step index, |L - L_des|).
    """

    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    truncated: jax.Array
    terminated: jax.Array
    metrics: dict
    reset_key: jax.Array
    trace: dict


def observe_step(spec: EnvSpec, state: EnvState, walker: ctl.WalkerState, ticks: Ticks, track) -> jax.Array:
    """The observation after an agent step (eq. 5 in the support foot's frame), pushed onto
    the frame stack."""
    cs = walker.controller
    meas = observation.measurement_from_ticks(ticks.info, track.ang_mom)
    frame = observation.observe(spec.layout, cs.plan, state.nominal_plan, cs.tick, meas,
                                spec.pool_vrefs[state.plan_index],
                                track.ang_mom_des if spec.l_des is not None else None, cs.gravity)
    return observation.push_frame(spec.layout, state.obs_history, frame)


def evaluation_trace(ticks: Ticks, act: Action, metrics: dict, outcome: Outcome, track, push_force) -> dict:
    """What the evaluation records of an agent step (per tick where the field has ticks)."""
    info = ticks.info
    return {"com_pos": info.com_pos, "zmp": info.zmp_measured, "residual": ticks.residual_r,
            "residual_flag": ticks.residual_flag, "push_active": ticks.push_active,
            "push_point": ticks.push_point, "push_force": push_force, "xi": act.xi,
            "acted": metrics["intervened"], "step_index": outcome.timing.index, "qpos": ticks.qpos,
            "mpc_converged": info.mpc_converged, "mpc_primal_residual": info.mpc_primal_residual,
            # approach 4: e_L = |L - L_des| (x, y) about the support sole (0 otherwise)
            "ang_mom_error": jnp.linalg.norm(track.ang_mom[:2] - track.ang_mom_des[:2])}


def steps_since(event, count):
    """An EnvState 'agent steps since' count after a step: 0 where the event happened in
    it, else one more, capped at PUSH_FREE."""
    return jnp.where(event, 0, jnp.minimum(count + 1, PUSH_FREE))


def advance_state(spec: EnvSpec, state: EnvState, action, forced: ForcedDisturbance | None = None):
    """One agent step WITHOUT the reset: (the episode's own EnvState after it, Transition)."""
    cfg = spec.cfg
    key, k_push, k_reset = jax.random.split(state.rng, 3)
    act = decode_action(cfg, action, observer_gate(cfg, state.residual_flag, state.steps_since_flag),
                        state.steps_since_push)
    walker, timing, disp_info = apply_action(spec, state.walker, state.nominal_plan, act,
                                             state.disturbance.slope)
    dist = force_push(cfg, state.disturbance, forced)
    heading = walker.controller.plan.pose[timing.index, 2]  # the support footstep's yaw
    dist = sample_push(spec, dist, k_push, timing, state.curriculum.level, heading,
                       pushed_before=state.steps_since_push < PUSH_FREE, agent_step=state.agent_steps)
    # a push (random or forced) starts when its full duration is loaded
    push_onset = dist.push_ticks_left == cfg.disturbance.push_ticks
    push_force = dist.push_force
    walker, dist, res, ticks = run_ticks(spec, walker, dist, state.residual)

    agent_steps = state.agent_steps + 1
    outcome = episode_outcome(spec, walker, ticks, agent_steps)
    track = tracking(spec, state, walker, ticks, outcome.timing)
    terms = rewards.compute_rewards(cfg, reward_inputs(spec, state, walker, ticks, act, outcome, track))
    floor = cfg.reward.reward_floor
    reward = jnp.nan_to_num(terms["total"], nan=floor, posinf=0.0, neginf=floor)
    cur = curriculum.update_curriculum(cfg, state.curriculum, outcome.completed, outcome.terminated)
    metrics = step_metrics(terms, outcome, cur.level, push_onset, ticks, act, disp_info, track)

    stack = observe_step(spec, state, walker, ticks, track)
    new_state = state.replace(walker=walker, disturbance=dist, residual=res,
                              residual_flag=ticks.residual_flag[-1], obs_history=stack, rng=key,
                              curriculum=cur, agent_steps=agent_steps, last_step_index=outcome.timing.index,
                              steps_since_push=steps_since(push_onset, state.steps_since_push),
                              steps_since_flag=steps_since(jnp.any(ticks.residual_flag),
                                                           state.steps_since_flag))
    trace = evaluation_trace(ticks, act, metrics, outcome, track, push_force)
    return new_state, Transition(obs=stack, reward=reward, done=outcome.done, truncated=outcome.truncated,
                                 terminated=outcome.terminated, metrics=metrics, reset_key=k_reset,
                                 trace=trace)


def reset_where_done(spec: EnvSpec, state: EnvState, done, reset_key) -> EnvState:
    """The EnvState with a finished episode (done) replaced by a fresh one: new plan from
    the curriculum, slope, randomness; the whole controller state re-initialised; the
    curriculum and the key carried over."""
    fresh = start_episode(spec, state.rng, reset_key, state.curriculum)
    return jax.tree_util.tree_map(lambda a, b: jnp.where(done, a, b), fresh, state)


# ---- the brax adapter ----------------------------------------------------------------------

@struct.dataclass
class StepAux:
    """`advance`'s second output: reset_key (the reset `step` would do), terminated () bool
    (the episode ended by a failure this step), trace (Transition.trace)."""

    reset_key: jax.Array
    terminated: jax.Array
    trace: dict


class FootstepEnv(Env):
    """brax Env of the footstep-adaptation agent on any robot of robots.ROBOTS: obs
    (observation_layout(cfg).size,), action (3,) [+xi] [+gate]. A thin adapter over the
    pure stages above (`EnvSpec` + `EnvState`)."""

    def __init__(self, cfg: EnvConfig | None = None, controller: ctl.Controller | None = None,
                 desired_angular_momentum: np.ndarray | None = None):
        self.spec = make_env_spec(cfg, controller, desired_angular_momentum)

    @property
    def cfg(self) -> EnvConfig:
        return self.spec.cfg

    @property
    def ctrl(self) -> ctl.Controller:
        return self.spec.ctrl

    @property
    def pool(self) -> tuple:
        return self.spec.pool

    @property
    def layout(self) -> ObsLayout:
        """The observation's named blocks (observation.ObsLayout)."""
        return self.spec.layout

    @property
    def push_bodies(self) -> np.ndarray:
        """(4,) body ids a push may hit, in env_state.PUSH_BODY_NAMES order."""
        return self.spec.push_bodies

    @property
    def desired_angular_momentum(self):
        """(P, T, 3) L_des of the pool (approach 4), or None: hand it to an env of the same
        controller and pool to skip its nominal rollouts."""
        return self.spec.l_des

    # ---- sizes ----------------------------------------------------------------------
    @staticmethod
    def sizes_only(cfg: EnvConfig) -> dict:
        """observation_size / action_size of an env with this config, without building it."""
        return {"observation_size": observation_layout(cfg).size, "action_size": len(action_layout(cfg))}

    @property
    def single_obs_size(self) -> int:
        return self.spec.layout.frame_size

    @property
    def observation_size(self) -> int:
        return self.spec.layout.size

    @property
    def action_size(self) -> int:
        return self.sizes_only(self.cfg)["action_size"]

    @property
    def backend(self) -> str:
        return "mjx"

    # ---- brax API ---------------------------------------------------------------------
    def reset(self, rng: jax.Array, slope: jax.Array | None = None) -> State:
        """The first state; `slope` (2,) rad replaces the sampled floor tilt (evaluations)."""
        es = initial_state(self.spec, rng, slope)
        # brax conventions: `steps` (EvalWrapper reads it) counts the episode's agent steps
        # and on the step that ends an episode holds that episode's length
        info = {"truncation": jnp.zeros(()), "steps": jnp.zeros((), jnp.int32)}
        return State(pipeline_state=es, obs=es.obs_history, reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics=zero_metrics(), info=info)

    def step(self, state: State, action: jax.Array, forced: ForcedDisturbance | None = None) -> State:
        state, aux = self.advance(state, action, forced)
        return self.reset_where_done(state, aux.reset_key)

    def advance(self, state: State, action: jax.Array,
                forced: ForcedDisturbance | None = None) -> tuple[State, StepAux]:
        """One agent step WITHOUT the reset: the returned state is the episode's own state
        after the step (done set, but not yet replaced by a fresh episode), plus StepAux.
        `step` = this + `reset_where_done`. `forced`: an evaluation's push this step."""
        es, tr = advance_state(self.spec, state.pipeline_state, action, forced)
        info = {**state.info, "steps": es.agent_steps, "truncation": tr.truncated.astype(jnp.float32)}
        out = State(pipeline_state=es, obs=tr.obs, reward=tr.reward, done=tr.done.astype(jnp.float32),
                    metrics=tr.metrics, info=info)
        return out, StepAux(reset_key=tr.reset_key, terminated=tr.terminated, trace=tr.trace)

    def reset_where_done(self, state: State, reset_key: jax.Array) -> State:
        """A finished episode (done) replaced by a fresh one; brax's info (truncation,
        steps: the ended episode's) and the wrappers' entries pass through."""
        done = state.done > 0
        es = reset_where_done(self.spec, state.pipeline_state, done, reset_key)
        return state.replace(pipeline_state=es, obs=jnp.where(done, es.obs_history, state.obs))


def nominal_angular_momentum(ctrl: ctl.Controller, pool, cache_dir: str | None = None) -> np.ndarray:
    """L_des (P, T, 3): angular momentum about the support sole of the nominal controller
    walking each plan of the pool on flat ground (approach 4), T = the longest plan + 1 s.

    Computed once by a batched nominal rollout and cached on disk (keyed by the model
    files, the controller config and the pool), since every approach-4 run needs it.
    """
    cache_dir = cache_dir or os.environ.get("HRP4_MJX_CACHE", os.path.expanduser("~/.cache/hrp4_mjx"))
    digest = hashlib.sha256()
    digest.update(ctrl.robot.spec.digest().encode())
    digest.update(repr((ctrl.cfg, tuple(pool))).encode())
    cache = os.path.join(cache_dir, f"l_des_{digest.hexdigest()[:16]}.npy")
    if os.path.exists(cache):
        return np.load(cache)
    table = _nominal_angular_momentum(ctrl, pool)
    os.makedirs(cache_dir, exist_ok=True)
    np.save(cache, table)
    return table


def _nominal_angular_momentum(ctrl: ctl.Controller, pool) -> np.ndarray:
    plans = [ctl.build_plan(ctrl, name) for name in pool]
    ticks = max(int(plan_lib.plan_end_tick(p)) for p in plans) + 100
    robot = ctrl.robot

    def run(state):
        def body(s, _):
            s2, info = ctl.control_tick(ctrl, s)
            support = jnp.where(plan_lib.step_timing(s.controller.plan, s.controller.tick).support_left, 0, 1)
            return s2, kinematics.angular_momentum(robot, s2.data, info.sole_pos[support])
        return jax.lax.scan(body, state, None, length=ticks)[1]

    states = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[ctl.init_walker(ctrl, p) for p in plans])
    return np.asarray(jax.vmap(run)(states))  # lax.scan compiles its body itself


class EpisodeStatsWrapper(Wrapper):
    """brax's EpisodeWrapper bookkeeping (info['episode_metrics'], info['episode_done'])
    for an env that ends and resets its own episodes: sums of the reward and of every
    metric over the current episode, restarted after a done. No step counting, no
    forced truncation (the env truncates itself). Pure: returns a new info dict.

    loss_mask: also this step's `gate_open` (not summed) under gated_loss.MASK_KEY, the
    mask of the PPO loss that trains the policy on the gated steps only (brax's unroll
    keeps info['episode_metrics'] per sample)."""

    def __init__(self, env: Env, loss_mask: bool = False):
        super().__init__(env)
        self.loss_mask = loss_mask

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        zeros = jnp.zeros(rng.shape[:-1])
        metrics = {"sum_reward": zeros, "length": zeros}
        metrics.update({k: zeros for k in state.metrics})
        if self.loss_mask:
            metrics[gated_loss.MASK_KEY] = zeros
        return state.replace(info={**state.info, "episode_done": zeros, "episode_metrics": metrics})

    def step(self, state: State, action: jax.Array) -> State:
        prev_done = state.info["episode_done"]
        previous = state.info["episode_metrics"]
        state = self.env.step(state, action)
        keep = 1.0 - prev_done
        metrics = {"sum_reward": previous["sum_reward"] * keep + state.reward,
                   "length": previous["length"] * keep + 1.0}
        metrics.update({k: previous[k] * keep + v for k, v in state.metrics.items()})
        if self.loss_mask:
            metrics[gated_loss.MASK_KEY] = state.metrics["gate_open"]
        return state.replace(info={**state.info, "episode_metrics": metrics, "episode_done": state.done})


def wrap_for_training(env: Env, episode_length: int = 1000, action_repeat: int = 1,
                      randomization_fn=None, loss_mask: bool = False) -> Env:
    """brax `wrap_env_fn`: vmap + episode statistics, no AutoResetWrapper (the env ends
    and resets its own episodes; `episode_length` is EnvConfig.max_agent_steps).
    loss_mask: the gated loss's mask in the statistics (EpisodeStatsWrapper)."""
    del episode_length, randomization_fn
    if action_repeat != 1:
        raise ValueError(f"action_repeat must be 1 (K ticks per step is EnvConfig.action.ticks_per_step), "
                         f"got {action_repeat}")
    return EpisodeStatsWrapper(VmapWrapper(env), loss_mask=loss_mask)


__all__ = ["FootstepEnv", "EnvSpec", "EnvState", "ForcedDisturbance", "Disturbance", "StepAux", "Transition",
           "Action", "Ticks", "Outcome", "Tracking", "make_env_spec", "make_env_controller", "initial_state",
           "start_episode", "sample_episode", "decode_action", "timing_entry", "apply_action", "force_push",
           "flat_floor", "direction_extra_force", "sample_push",
           "run_ticks", "episode_outcome", "tracking", "reward_inputs", "step_metrics", "advance_state",
           "reset_where_done", "nominal_angular_momentum", "EpisodeStatsWrapper", "wrap_for_training",
           "REASONS", "TERMINATIONS", "terminal_reasons", "OBS_LAYOUT", "OBS_SIZE", "PUSH_BODY_NAMES",
           "METRIC_NAMES"]
