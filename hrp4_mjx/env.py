"""The report's MDP as a batched, jittable brax-style environment on the nominal controller.

One agent step: the action displaces the footstep plan (displacement.py), then K control
ticks run in a lax.scan (controller.py) under the episode's disturbances (pushes,
slope); the observation is eq. (5)'s 27-vector, the reward eq. (6)-(13) (+ eq. 18 for
approach 4), every term logged in `metrics['reward/<name>']`.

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
import functools
import hashlib
import os

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State, Wrapper
from brax.envs.wrappers.training import VmapWrapper

from hrp4_mjx import controller as ctl
from hrp4_mjx import curriculum, displacement, disturbances, kinematics, residual, rewards, walk
from hrp4_mjx import plan as plan_lib
from hrp4_mjx.config import STEP_TIMINGS
from hrp4_mjx.env_config import EnvConfig
from hrp4_mjx.robot import load_robot

OBS_SIZE = 27
REASONS = ("mpc_inaccurate", "mpc_max_iters", "id_infeasible", "feet_collision", "fall", "nonfinite")


def _yaw_rot2(yaw):
    c, s = jnp.cos(yaw), jnp.sin(yaw)
    return jnp.array([[c, -s], [s, c]])


def _in_frame(pose, vec3):
    """World vector (3,) in the frame of a footstep pose [x, y, yaw] (rotation only)."""
    xy = _yaw_rot2(pose[2]).T @ vec3[:2]
    return jnp.concatenate([xy, vec3[2:]])


def _rel_pose(ref, pose):
    """pose [x, y, yaw] relative to ref [x, y, yaw], in ref's frame."""
    xy = _yaw_rot2(ref[2]).T @ (pose[:2] - ref[:2])
    dyaw = jnp.arctan2(jnp.sin(pose[2] - ref[2]), jnp.cos(pose[2] - ref[2]))
    return jnp.concatenate([xy, dyaw[None]])


def terminal_reasons(cfg: EnvConfig, reasons: dict) -> dict:
    """The reasons that end the episode this step, from every failure detected ({name: ()
    bool}, keys = REASONS). A non-finite state hides the others (they are read from it);
    with cfg.terminate_on_mpc_failure off the IS-MPC failures do not end it (the walk
    goes on with the ADMM's best iterate until the physics ends it)."""
    nonfinite = reasons["nonfinite"]
    out = {k: v & ~nonfinite if k != "nonfinite" else v for k, v in reasons.items()}
    if not cfg.terminate_on_mpc_failure:
        out["mpc_inaccurate"] = out["mpc_max_iters"] = jnp.zeros_like(out["mpc_inaccurate"])
    return out


def make_env_controller(cfg: EnvConfig, robot=None) -> ctl.Controller:
    """The controller an env of this config walks: its robot (loaded unless given) with the
    config's step timing (config.STEP_TIMINGS[cfg.step_timing])."""
    robot = robot or load_robot(cfg.robot)
    return ctl.make_controller(robot, ctl.default_controller_config(robot, timing=cfg.step_timing))


class HRP4Env(Env):
    """brax Env: obs (27,) [+6 for approach 4] x frame_stack; action (3,) [+xi] [+gate]."""

    def __init__(self, cfg: EnvConfig | None = None, controller: ctl.Controller | None = None,
                 desired_angular_momentum: np.ndarray | None = None):
        self.cfg = cfg or EnvConfig()
        timing = STEP_TIMINGS[self.cfg.step_timing]
        self.ctrl = controller or make_env_controller(self.cfg)
        if self.ctrl.robot.name != self.cfg.robot:
            raise ValueError(f"EnvConfig.robot = {self.cfg.robot!r} but the controller walks "
                             f"{self.ctrl.robot.name!r}")
        mismatch = {k: getattr(self.ctrl.cfg, k) for k, v in timing.items() if getattr(self.ctrl.cfg, k) != v}
        if mismatch:
            raise ValueError(f"EnvConfig.step_timing = {self.cfg.step_timing!r} is {timing} but the "
                             f"controller's config has {mismatch}")
        # the anti-collision box from the robot's sole where not given
        sole_length, sole_width = self.ctrl.robot.sole_size
        self.cfg = dataclasses.replace(
            self.cfg,
            collision_box_x=self.cfg.collision_box_x or sole_length,
            collision_box_y=self.cfg.collision_box_y or round(sole_width + 0.04, 6))
        robot, ccfg = self.ctrl.robot, self.ctrl.cfg
        # evaluation: one plan (which may be a validation plan); training: the pool
        self.pool = (self.cfg.eval_plan,) if self.cfg.eval_plan else curriculum.plan_pool(self.cfg)
        vrefs, lengths = [], []
        for name in self.pool:
            rows = np.asarray(plan_lib.NAMED_PLANS[name], np.float32)
            pad = np.repeat(rows[-1:], ccfg.plan_capacity - len(rows), axis=0)
            vrefs.append(np.concatenate([rows, pad]))
            lengths.append(len(rows))
        self._pool_vrefs = jnp.asarray(np.stack(vrefs))  # (P, S, 3)
        self._pool_lengths = jnp.asarray(lengths, jnp.int32)
        self.residual_params = residual.make_residual_params(
            ccfg, gain=self.cfg.residual_gain, threshold=self.cfg.residual_threshold,
            window=self.cfg.residual_window)
        self._init_walker = ctl.init_walker(self.ctrl, ctl.build_plan(self.ctrl, self.cfg.default_plan))
        self._push_bodies = np.array([robot.torso_body, robot.base_body,
                                      int(robot.mj_model.site_bodyid[robot.left_sole_site]),
                                      int(robot.mj_model.site_bodyid[robot.right_sole_site])])
        if self.cfg.angular_momentum_obs or self.cfg.use_ang_mom_reward:
            if desired_angular_momentum is None:
                desired_angular_momentum = nominal_angular_momentum(self.ctrl, self.pool)
            self._l_des = jnp.asarray(desired_angular_momentum, jnp.float32)  # (P, T, 3)
        else:
            self._l_des = None

    # ---- sizes ----------------------------------------------------------------------
    @staticmethod
    def sizes_only(cfg: EnvConfig) -> dict:
        """observation_size / action_size of an env with this config, without building it."""
        single = OBS_SIZE + (6 if cfg.angular_momentum_obs else 0)
        return {"observation_size": single * cfg.frame_stack,
                "action_size": 3 + int(cfg.learn_xi) + int(cfg.gate)}

    @property
    def single_obs_size(self) -> int:
        return self.sizes_only(self.cfg)["observation_size"] // self.cfg.frame_stack

    @property
    def observation_size(self) -> int:
        return self.sizes_only(self.cfg)["observation_size"]

    @property
    def action_size(self) -> int:
        return self.sizes_only(self.cfg)["action_size"]

    @property
    def backend(self) -> str:
        return "mjx"

    # ---- episode start ----------------------------------------------------------------
    def _new_episode(self, key, level):
        cfg, ccfg, robot = self.cfg, self.ctrl.cfg, self.ctrl.robot
        k_plan, k_tx, k_ty = jax.random.split(key, 3)
        if cfg.eval_plan:
            plan_index = jnp.zeros((), jnp.int32)
        else:
            plan_index = curriculum.sample_plan_index(k_plan, level, cfg)
        plan = plan_lib.make_plan(self._pool_vrefs[plan_index], self._pool_lengths[plan_index],
                                  robot.init_left_sole, robot.init_right_sole, ccfg)
        lo, hi = curriculum.slope_range(level, cfg)
        mag = jax.random.uniform(k_tx, (2,), minval=lo, maxval=hi)
        sign = jnp.where(jax.random.bernoulli(k_ty, 0.5, (2,)), 1.0, -1.0)
        slope = mag * sign
        if cfg.fixed_slope_x is not None:
            slope = jnp.array([cfg.fixed_slope_x, cfg.fixed_slope_y], jnp.float32)
        walker = self._init_walker.replace(controller=self._init_walker.controller.replace(plan=plan))
        return walker, plan, plan_index, slope

    def reset(self, rng: jax.Array) -> State:
        level0 = jnp.asarray(self.cfg.start_level, jnp.int32)
        cur = curriculum.init_curriculum(self.cfg)
        key, sub = jax.random.split(rng)
        walker, plan, plan_index, slope = self._new_episode(sub, cur.level if self.cfg.curriculum else level0)
        info = self._fresh_info(key, cur, plan, plan_index, slope)
        obs1 = self._observe(walker, info, self._initial_meas())
        stack = jnp.tile(obs1, (self.cfg.frame_stack,))
        info["obs_history"] = stack
        metrics = self._zero_metrics()
        return State(pipeline_state=walker, obs=stack, reward=jnp.zeros(()), done=jnp.zeros(()),
                     metrics=metrics, info=info)

    def _fresh_info(self, key, cur, plan, plan_index, slope):
        return {
            "rng": key,
            "curriculum": cur,
            "nominal_plan": plan,
            "plan_index": plan_index,
            "slope": slope,
            "push_ticks_left": jnp.zeros((), jnp.int32),
            "push_body": jnp.zeros((), jnp.int32),
            "push_force": jnp.zeros(3),
            "push_offset": jnp.zeros(3),
            "agent_steps": jnp.zeros((), jnp.int32),
            # brax convention (EvalWrapper reads it): agent steps of the episode; on the
            # step that ends an episode it holds that episode's length
            "steps": jnp.zeros((), jnp.int32),
            "last_step_index": jnp.zeros((), jnp.int32),
            "truncation": jnp.zeros(()),
            # energy-based residual observer (unprimed: its first tick only records E, P)
            "residual": residual.init_residual(self.residual_params),
            "residual_flag": jnp.zeros((), bool),
        }

    def _zero_metrics(self):
        m = {f"reward/{k}": jnp.zeros(()) for k in rewards.REWARD_NAMES}
        m.update({f"termination/{r}": jnp.zeros(()) for r in REASONS})
        m.update({"level": jnp.zeros(()), "plan_completed": jnp.zeros(()), "pushes": jnp.zeros(()),
                  "displacement_norm": jnp.zeros(()), "com_vel_error": jnp.zeros(()),
                  "intervened": jnp.zeros(()), "residual_flagged": jnp.zeros(()),
                  "mpc/failed_ticks": jnp.zeros(()), "mpc/max_primal_residual": jnp.zeros(())})
        return m

    # ---- observation ------------------------------------------------------------------
    def _observe(self, walker: ctl.WalkerState, info, meas: dict):
        """Eq. (5) in the support foot's frame (+ L, L_des for approach 4).

        meas: com_pos (3,), com_vel (3,), sole_pos (2, 3), zmp (3,), zmp_ref (3,) (the
        IS-MPC's ZMP), base_angvel (3,), ang_mom (3,) about the support sole.
        """
        cs = walker.controller
        timing = plan_lib.step_timing(cs.plan, cs.tick)
        support_pose = cs.plan.pose[timing.index]
        support_xyz = meas["sole_pos"][jnp.where(timing.support_left, 0, 1)]
        nxt = jnp.minimum(timing.index + 1, cs.plan.num_steps - 1)
        obs = jnp.concatenate([
            jnp.where(timing.support_left, jnp.array([1.0, 0.0]), jnp.array([0.0, 1.0])),
            timing.swing_remaining[None],
            _in_frame(support_pose, meas["com_pos"] - support_xyz),
            _in_frame(support_pose, meas["com_vel"]),
            _in_frame(support_pose, meas["zmp"] - support_xyz),
            self._current_vref(info, timing.index),
            _in_frame(support_pose, meas["zmp_ref"] - support_xyz),
            _in_frame(support_pose, meas["base_angvel"]),
            _rel_pose(support_pose, cs.plan.pose[nxt]),
            _rel_pose(support_pose, info["nominal_plan"].pose[nxt]),
        ])
        if self.cfg.angular_momentum_obs:
            obs = jnp.concatenate([obs, meas["ang_mom"], self._l_des_at(info, cs.tick)])
        return jnp.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)

    def _initial_meas(self):
        r = self.ctrl.robot
        com = jnp.asarray(r.init_com, jnp.float32)
        zmp = jnp.array([com[0], com[1], 0.0])
        return dict(com_pos=com, com_vel=jnp.zeros(3), sole_pos=jnp.asarray(self.ctrl.init_sole_pos),
                    zmp=zmp, zmp_ref=zmp, base_angvel=jnp.zeros(3), ang_mom=jnp.zeros(3))

    def _l_des_at(self, info, tick):
        t = jnp.minimum(tick, self._l_des.shape[1] - 1)
        return self._l_des[info["plan_index"], t]

    def _current_vref(self, info, index):
        return self._pool_vrefs[info["plan_index"], index]

    # ---- step ---------------------------------------------------------------------------
    def step(self, state: State, action: jax.Array) -> State:
        state, aux = self.advance(state, action)
        return self._reset_where_done(state, aux["reset_key"])

    def advance(self, state: State, action: jax.Array) -> tuple[State, dict]:
        """One agent step WITHOUT the reset: the returned state is the episode's own state
        after the step (done set, but not yet replaced by a fresh episode), plus `aux`:
        the key of the reset and a per-step trace for evaluation (per tick: CoM, ZMP,
        residual r and its flag; the step's push, xi and gate). `step` = this + reset."""
        cfg, ccfg, robot = self.cfg, self.ctrl.cfg, self.ctrl.robot
        info = dict(state.info)
        walker: ctl.WalkerState = state.pipeline_state
        cs = walker.controller
        key, k_push, k_reset = jax.random.split(info["rng"], 3)

        # --- the action displaces the plan ---
        delta = action[:3] * cfg.action_bound
        xi = displacement.map_xi(action[3], cfg) if cfg.learn_xi else jnp.asarray(cfg.xi, jnp.float32)
        gate = (action[-1] > 0.0).astype(jnp.float32) if cfg.gate else jnp.ones(())
        if cfg.residual_gate:  # evaluation: act only while the observer flags a disturbance
            gate = gate * info["residual_flag"].astype(jnp.float32)
        timing = plan_lib.step_timing(cs.plan, cs.tick)
        new_plan, disp_info = displacement.displace_plan(cs.plan, info["nominal_plan"], timing, delta, xi,
                                                         gate, cfg)
        # the reward's a (eq. 8-9) is the agent's action before the remaining-swing scaling
        # (eq. 8 penalises it more as the swing ends; the scaled one would vanish there)
        applied = jnp.clip(delta, -cfg.action_bound, cfg.action_bound) * gate
        # the controller knows the true gravity (the slope), not the pushes
        known = ctl.known_gravity(self.ctrl, info["slope"][0], info["slope"][1], cfg.id_knows_slope)
        walker = walker.replace(controller=cs.replace(plan=new_plan, gravity=known))

        # --- disturbances for this agent step ---
        info = self._maybe_push(info, k_push, timing)
        # a push (random or forced by an evaluation) starts when its full duration is loaded
        push_onset = info["push_ticks_left"] == cfg.push_ticks
        slope_w = disturbances.slope_wrench(robot, ccfg.g, info["slope"][0], info["slope"][1])
        push_force = info["push_force"]
        push_torque = jnp.cross(info["push_offset"], push_force)
        bodies = jnp.arange(robot.mj_model.nbody)[:, None] == info["push_body"]
        push_point = walker.data.xipos[info["push_body"]] + info["push_offset"]
        res_params = self.residual_params

        def tick(carry, _):
            w, ticks_left, res = carry
            active = ticks_left > 0
            push = jnp.where(bodies & active, jnp.concatenate([push_force, push_torque])[None, :], 0.0)
            w = w.replace(data=w.data.replace(xfrc_applied=slope_w + push))
            w, tinfo = ctl.control_tick(self.ctrl, w)
            res, r, flag = residual.residual_step(res_params, res, residual.inputs_from_tick(tinfo),
                                                  ccfg.dt_s)
            return (w, ticks_left - 1, res), (tinfo, r, flag, active, w.data.qpos)

        (walker, ticks_left, res_state), (tinfo, res_r, res_flag, push_active, qpos) = jax.lax.scan(
            tick, (walker, info["push_ticks_left"], info["residual"]), None, length=cfg.ticks_per_step)
        info["push_ticks_left"] = jnp.maximum(ticks_left, 0)
        info["residual"] = res_state
        info["residual_flag"] = res_flag[-1]

        # --- what happened ---
        cs = walker.controller
        timing = plan_lib.step_timing(cs.plan, cs.tick)
        nonfinite = ~jnp.all(tinfo.finite) | ~jnp.all(jnp.isfinite(tinfo.com_pos))
        primal_bad = jnp.any(tinfo.mpc_primal_residual > self.ctrl.mpc.primal_tol)
        mpc_bad = ~jnp.all(tinfo.mpc_converged)
        reasons = {
            # a primal residual above tolerance: the ZMP must leave its box (infeasible /
            # inaccurate); a dual residual only: not converged in the iteration budget
            "mpc_inaccurate": mpc_bad & primal_bad,
            "mpc_max_iters": mpc_bad & ~primal_bad,
            "id_infeasible": ~jnp.all(tinfo.id_ok),
            "feet_collision": self._feet_collide(tinfo.sole_pos[-1], tinfo.sole_yaw[-1]),
            "fall": jnp.any((tinfo.com_pos[:, 2] < ccfg.h - walk.FALL_COM_DROP_M)
                            | (tinfo.torso_tilt > walk.FALL_TILT_RAD)),
            "nonfinite": nonfinite,
        }
        reasons = terminal_reasons(cfg, reasons)
        terminated = functools.reduce(jnp.logical_or, reasons.values())
        n = cs.plan.num_steps
        completed = (timing.index >= n - 3) & ~terminated
        info["agent_steps"] = info["agent_steps"] + 1
        info["steps"] = info["agent_steps"]
        truncated = (completed | (info["agent_steps"] >= cfg.max_agent_steps)) & ~terminated
        done = terminated | truncated

        # --- reward ---
        com_vel = tinfo.com_vel[-1]
        vref = self._current_vref(info, timing.index)
        yaw = cs.plan.pose[timing.index, 2]
        vref_world = jnp.concatenate([_yaw_rot2(yaw) @ vref[:2], vref[2:]])
        support_pose = cs.plan.pose[timing.index]
        nxt = jnp.minimum(timing.index + 1, n - 1)
        new_step = timing.index > info["last_step_index"]
        support_xyz = tinfo.sole_pos[-1, jnp.where(timing.support_left, 0, 1)]
        l_now = l_des = jnp.zeros(3)
        if self._l_des is not None:
            l_now = kinematics.angular_momentum(robot, walker.data, support_xyz)
            l_des = self._l_des_at(info, cs.tick)
        r_in = rewards.RewardInputs(
            mpc_inaccurate=reasons["mpc_inaccurate"], mpc_max_iters=reasons["mpc_max_iters"],
            id_infeasible=reasons["id_infeasible"], feet_collision=reasons["feet_collision"],
            fell=reasons["fall"] | reasons["nonfinite"],
            single_support=timing.single_support, com_height=tinfo.com_pos[-1, 2],
            com_height_ref=jnp.asarray(ccfg.h, jnp.float32),
            action=applied, remaining_swing=timing.swing_remaining,
            reached_new_step=new_step, step_index=timing.index, plan_completed=completed,
            com_vel=com_vel[:2], com_vel_ref=vref_world[:2],
            next_footstep=_rel_pose(support_pose, cs.plan.pose[nxt])[:2],
            next_footstep_orig=_rel_pose(support_pose, info["nominal_plan"].pose[nxt])[:2],
            ang_mom=l_now[:2], ang_mom_des=l_des[:2])
        terms = rewards.compute_rewards(cfg, r_in)
        reward = jnp.nan_to_num(terms["total"], nan=cfg.reward_floor, posinf=0.0, neginf=cfg.reward_floor)
        info["last_step_index"] = timing.index

        # --- curriculum and metrics of this step ---
        cur = curriculum.update_curriculum(cfg, info["curriculum"], completed, terminated)
        metrics = {f"reward/{k}": jnp.nan_to_num(terms[k]) for k in rewards.REWARD_NAMES}
        metrics.update({f"termination/{r}": v.astype(jnp.float32) for r, v in reasons.items()})
        # per-episode sums of these (brax's episode metrics) are: the level at the end of
        # the episode, success (0/1), pushes received
        metrics.update({"level": jnp.where(done, cur.level, 0).astype(jnp.float32),
                        "plan_completed": completed.astype(jnp.float32),
                        "pushes": push_onset.astype(jnp.float32),
                        # IS-MPC status (an episode end only with terminate_on_mpc_failure)
                        "mpc/failed_ticks": jnp.sum(~tinfo.mpc_converged).astype(jnp.float32),
                        "mpc/max_primal_residual": jnp.nan_to_num(jnp.max(tinfo.mpc_primal_residual)),
                        "displacement_norm": jnp.linalg.norm(disp_info.applied_first[:2]),
                        "com_vel_error": jnp.nan_to_num(jnp.linalg.norm(com_vel[:2] - vref_world[:2])),
                        "intervened": gate * (jnp.max(jnp.abs(delta)) > 0),
                        "residual_flagged": jnp.any(res_flag).astype(jnp.float32)})

        # --- observation of the continuing episode ---
        info["curriculum"] = cur
        meas = dict(com_pos=tinfo.com_pos[-1], com_vel=com_vel, sole_pos=tinfo.sole_pos[-1],
                    zmp=tinfo.zmp_measured[-1], zmp_ref=tinfo.zmp_ref[-1], base_angvel=tinfo.base_angvel[-1],
                    ang_mom=l_now)
        obs1 = self._observe(walker, info, meas)
        stack = jnp.concatenate([info["obs_history"][self.single_obs_size:], obs1])
        info["obs_history"] = stack
        info["rng"] = key
        info["truncation"] = truncated.astype(jnp.float32)
        trace = {"com_pos": tinfo.com_pos, "zmp": tinfo.zmp_measured, "residual": res_r,
                 "residual_flag": res_flag, "push_active": push_active, "push_point": push_point,
                 "push_force": push_force, "xi": xi, "acted": metrics["intervened"],
                 "step_index": timing.index, "qpos": qpos, "mpc_converged": tinfo.mpc_converged,
                 "mpc_primal_residual": tinfo.mpc_primal_residual,
                 # approach 4: e_L = |L - L_des| (x, y) about the support sole (0 otherwise)
                 "ang_mom_error": jnp.linalg.norm(l_now[:2] - l_des[:2])}
        out = State(pipeline_state=walker, obs=stack, reward=reward, done=done.astype(jnp.float32),
                    metrics=metrics, info=info)
        return out, {"reset_key": k_reset, "trace": trace}

    def _reset_where_done(self, state: State, k_reset: jax.Array) -> State:
        """Replace a finished episode (done) by a fresh one: new plan from the curriculum,
        slope, randomness; the whole controller state re-initialised."""
        cfg, info = self.cfg, state.info
        done = state.done > 0
        cur = info["curriculum"]
        level = cur.level if cfg.curriculum else jnp.asarray(cfg.start_level, jnp.int32)
        fresh_walker, fresh_plan, fresh_index, fresh_slope = self._new_episode(k_reset, level)
        fresh_info = self._fresh_info(info["rng"], cur, fresh_plan, fresh_index, fresh_slope)
        fresh_obs1 = self._observe(fresh_walker, fresh_info, self._initial_meas())
        fresh_stack = jnp.tile(fresh_obs1, (cfg.frame_stack,))
        fresh_info["obs_history"] = fresh_stack
        fresh_info["truncation"] = info["truncation"]

        def pick(a, b):
            return jnp.where(done, a, b)

        walker = jax.tree_util.tree_map(pick, fresh_walker, state.pipeline_state)
        obs = pick(fresh_stack, state.obs)
        keep_keys = ("truncation", "steps")
        # keys the env does not own (added by wrappers) pass through untouched
        new_info = {k: (info[k] if k in keep_keys or k not in fresh_info
                        else jax.tree_util.tree_map(pick, fresh_info[k], info[k]))
                    for k in info}
        return state.replace(pipeline_state=walker, obs=obs, info=new_info)

    # ---- helpers ------------------------------------------------------------------------
    def _maybe_push(self, info, key, timing):
        """Start a push with push_probability if none is active (body: torso, base, or the
        swing foot, the latter only in single support); force horizontal, random direction."""
        cfg = self.cfg
        k_p, k_body, k_mag, k_dir, k_off, k_offdir = jax.random.split(key, 6)
        lo, hi = curriculum.push_force_range(info["curriculum"].level, cfg)
        start = (jax.random.uniform(k_p) < cfg.push_probability) & (info["push_ticks_left"] <= 0)
        start = start & (hi > 0)
        choices = jnp.where(timing.single_support, 3, 2)  # swing foot only in single support
        pick = jnp.minimum(jnp.floor(jax.random.uniform(k_body) * choices).astype(jnp.int32), choices - 1)
        swing_body = jnp.where(timing.support_left, self._push_bodies[3], self._push_bodies[2])
        body = jnp.where(pick == 2, swing_body, jnp.asarray(self._push_bodies)[pick])
        mag = jax.random.uniform(k_mag, minval=lo, maxval=hi)
        ang = jax.random.uniform(k_dir, minval=-jnp.pi, maxval=jnp.pi)
        force = mag * jnp.array([jnp.cos(ang), jnp.sin(ang), 0.0])
        off_dir = jax.random.normal(k_offdir, (3,))
        off_dir = off_dir / jnp.maximum(jnp.linalg.norm(off_dir), 1e-6)
        offset = off_dir * jax.random.uniform(k_off, minval=cfg.push_offset_min, maxval=cfg.push_offset_max)
        info = dict(info)
        info["push_ticks_left"] = jnp.where(start, cfg.push_ticks, info["push_ticks_left"])
        info["push_body"] = jnp.where(start, body, info["push_body"])
        still = info["push_ticks_left"] > 0
        info["push_force"] = jnp.where(start, force, jnp.where(still, info["push_force"], 0.0))
        info["push_offset"] = jnp.where(start, offset, info["push_offset"])
        return info

    def _feet_collide(self, sole_pos, sole_yaw):
        """The sole boxes overlap (right sole's centre inside the left sole's rectangle
        grown by the other sole, in the left sole's frame; exact for parallel feet)."""
        sole_length, sole_width = self.ctrl.robot.sole_size
        rel = _yaw_rot2(sole_yaw[0]).T @ (sole_pos[1, :2] - sole_pos[0, :2])
        return (jnp.abs(rel[0]) < sole_length) & (jnp.abs(rel[1]) < sole_width)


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
    return np.asarray(jax.jit(jax.vmap(run))(states))


class EpisodeStatsWrapper(Wrapper):
    """brax's EpisodeWrapper bookkeeping (info['episode_metrics'], info['episode_done'])
    for an env that ends and resets its own episodes: sums of the reward and of every
    metric over the current episode, restarted after a done. No step counting, no
    forced truncation (the env truncates itself)."""

    def reset(self, rng: jax.Array) -> State:
        state = self.env.reset(rng)
        zeros = jnp.zeros(rng.shape[:-1])
        state.info["episode_done"] = zeros
        metrics = {"sum_reward": zeros, "length": zeros}
        metrics.update({k: zeros for k in state.metrics})
        state.info["episode_metrics"] = metrics
        return state

    def step(self, state: State, action: jax.Array) -> State:
        prev_done = state.info["episode_done"]
        previous = state.info["episode_metrics"]
        state = self.env.step(state, action)
        keep = 1.0 - prev_done
        metrics = {"sum_reward": previous["sum_reward"] * keep + state.reward,
                   "length": previous["length"] * keep + 1.0}
        metrics.update({k: previous[k] * keep + v for k, v in state.metrics.items()})
        state.info["episode_metrics"] = metrics
        state.info["episode_done"] = state.done
        return state


def wrap_for_training(env: Env, episode_length: int = 1000, action_repeat: int = 1,
                      randomization_fn=None) -> Env:
    """brax `wrap_env_fn`: vmap + episode statistics, no AutoResetWrapper (the env ends
    and resets its own episodes; `episode_length` is EnvConfig.max_agent_steps)."""
    del episode_length, randomization_fn
    if action_repeat != 1:
        raise ValueError(f"action_repeat must be 1 (K ticks per step is EnvConfig.ticks_per_step), "
                         f"got {action_repeat}")
    return EpisodeStatsWrapper(VmapWrapper(env))
