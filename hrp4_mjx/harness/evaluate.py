"""Scenario evaluation: many episodes of one scenario, agent or nominal IS-MPC, at once.

Every environment of the batch runs exactly ONE episode from its own reset (its own
randomness: pushes, offsets) until that episode ends; then it is frozen (the env's
`advance`, which does not reset, plus a `where`), so the batch's final state holds every
episode's end. Nothing is averaged over a moving population of episodes, so the success
rate is over exactly `episodes` episodes.

Success = the episode ended without a termination (IS-MPC failure, ID failure, feet
collision, fall, non-finite state). Every scenario's plan is shorter than the env's
`max_agent_steps`, so that is "the plan was completed" (step index >= n - 3); an episode
cut by `max_agent_steps` is counted apart as `timeouts` (sweeps may shorten episodes).

Per episode: success, termination reason, agent steps, pushes received, interventions
(agent steps whose displacement was applied: gate open, non-zero action), mean CoM-velocity
tracking error |v_xy - v_ref,xy|, footstep deviation of the executed plan from the
nominal one (mean and max over the plan's footsteps), each swing's change of length
from the nominal (the step-timing action; mean and max), the return (the sum of the reward
PPO is given) and every reward term's sum. The residual observer runs in every
env: detection delay (ticks from a push's onset to the first flag, missed if no flag
within `DETECTION_HORIZON_TICKS`) and the flag rate on quiet ticks (no push active or
within the horizon after one): a false-alarm rate on flat ground, a detection rate on a
slope. The first `record` episodes keep a per-tick trace for plots and videos.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os
import time
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from hrp4_mjx.harness.scenarios import SCENARIOS
from hrp4_mjx.rl.env import FootstepEnv
from hrp4_mjx.rl.env_config import EnvConfig, make_env_config
from hrp4_mjx.rl.env_state import PUSH_BODY_NAMES, ForcedDisturbance
from hrp4_mjx.rl.rewards import REWARD_NAMES
from hrp4_mjx.rl.terminations import REASONS

DETECTION_HORIZON_TICKS = 100  # 1 s: a push not flagged by then counts as missed
# the hybrid's p(act): "after a push" = the agent steps 1..5 after its onset (the 5 steps
# the report's Fig. 21 shows the gate opening in); "quiet" = more than 20 agent steps
# (2 s) after the last push, or before the first
GATE_AFTER_PUSH = 5
GATE_QUIET_AFTER = 20
# episode resamples of the p(act) ratio's bootstrap interval (gate_ratio_interval)
GATE_RATIO_RESAMPLES = 2000
SLOPE_DIRECTIONS = ("+X", "-X", "+Y", "-Y")
# the reward's terms, summed per episode beside the return (the floored total PPO is given)
REWARD_TERMS = tuple(k for k in REWARD_NAMES if k != "total")


@dataclasses.dataclass(frozen=True)
class Agent:
    """What acts in an evaluation. `act(obs (B, n), key) -> action (B, m)`; `gate_prob(obs)
    -> (B,)` p(act) of a hybrid policy (None otherwise); `env_cfg` the config it was trained
    with (action layout, observation)."""

    name: str
    env_cfg: EnvConfig
    act: Callable
    gate_prob: Callable | None = None
    nominal: bool = False


def nominal_agent(approach: str = "approach3") -> Agent:
    """The plain IS-MPC: a zero action (no displacement; with a gate, the gate is closed)."""
    env_cfg = make_env_config(approach)
    size = FootstepEnv.sizes_only(env_cfg)["action_size"]

    def act(obs, key):
        del key
        action = jnp.zeros(obs.shape[:-1] + (size,))
        return action.at[..., -1].set(-1.0) if env_cfg.action.gate else action
    return Agent(name="nominal", env_cfg=env_cfg, act=act, nominal=True)


def load_agent(run_dir: str, deterministic: bool = True, exploration_std_scale: float | None = None) -> Agent:
    """A trained agent from a run folder (newest checkpoint) or one of its checkpoint
    folders (RUN/checkpoints/<step>), named "<run folder's name>@<step>";
    exploration_std_scale replaces the run's for sampled actions (deterministic=False)."""
    from brax.training.agents.ppo import networks as ppo_networks

    from hrp4_mjx.rl import training

    env_cfg, networks, params, step = training.load_networks(run_dir, exploration_std_scale)
    policy = ppo_networks.make_inference_fn(networks)(params, deterministic=deterministic)

    def act(obs, key):
        return policy(obs, key)[0]
    gate_prob = None
    if env_cfg.action.gate:
        dist = networks.parametric_action_distribution

        def gate_prob(obs):
            logits = networks.policy_network.apply(params[0], params[1], obs)
            return dist.gate_prob(logits)
    run_name = os.path.basename(training.resolve_checkpoint(run_dir)[0])
    name = f"{run_name}@{step}"
    return Agent(name=name, env_cfg=env_cfg, act=act, gate_prob=gate_prob)


REFERENCE_ACTIONS = "reference_actions.npz"  # a shipped agent's fingerprint (scripts/ship_agent.py)


def deterministic_actions(agent: Agent, obs) -> tuple[np.ndarray, np.ndarray]:
    """(actions (B, m), p_act (B,)) of an agent loaded with deterministic=True on a batch of
    observations; p_act is zero for a policy without a gate."""
    obs = jnp.asarray(obs, jnp.float32)
    action = np.asarray(jax.jit(agent.act)(obs, jax.random.PRNGKey(0)))
    p_act = (np.asarray(jax.jit(agent.gate_prob)(obs)) if agent.gate_prob is not None
             else np.zeros(len(obs), np.float32))
    return action, p_act


def reference_action_error(agent_dir: str) -> dict:
    """How far the agent in `agent_dir` is from the one that was shipped there: its
    deterministic actions (and a hybrid's p(act)) on the observations stored beside it in
    REFERENCE_ACTIONS, against the stored ones. Returns the max |difference| of each, and
    the largest stored action (a fingerprint of zeros would not tell checkpoints apart)."""
    path = os.path.join(agent_dir, REFERENCE_ACTIONS)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{agent_dir!r} has no {REFERENCE_ACTIONS}: "
                                "ship it with scripts/ship_agent.py")
    ref = np.load(path)
    action, p_act = deterministic_actions(load_agent(agent_dir, deterministic=True), ref["obs"])
    largest = float(np.abs(ref["action"]).max())
    if action.shape != ref["action"].shape:  # another action layout: another agent
        return {"action": math.inf, "p_act": math.inf, "max_abs_reference_action": largest}
    return {"action": float(np.abs(action - ref["action"]).max()),
            "p_act": float(np.abs(p_act - ref["p_act"]).max()),
            "max_abs_reference_action": largest}


def scenario_env_config(agent: Agent, scenario: str, **overrides) -> EnvConfig:
    """The agent's own env config (action layout, observation) under a scenario."""
    if scenario not in SCENARIOS:
        raise ValueError(f"unknown scenario {scenario!r}; choose one of {sorted(SCENARIOS)}")
    return agent_env_config(agent, **{**SCENARIOS[scenario], **overrides})


def agent_env_config(agent: Agent, **overrides) -> EnvConfig:
    """The defaults with what the agent is, from its own config: its robot, step timing,
    and its `action` and `observation` sub-configs (what it observes, how its action
    acts; approach 4 also keeps its reward switch use_ang_mom_reward; an agent gated by
    the residual observer, its `residual` sub-config), plus `overrides` (flat keys: the
    plan, disturbances, curriculum of an evaluation), which win."""
    own = agent.env_cfg
    mine = {"robot": own.robot, "step_timing": own.step_timing, "action": own.action,
            "observation": own.observation}
    if own.observation.angular_momentum_obs:
        mine["use_ang_mom_reward"] = own.reward.use_ang_mom_reward
    if own.residual.residual_gate:  # the observer's gate is part of such an agent
        mine["residual"] = own.residual
    return make_env_config(None, **{**mine, **overrides})


def sweep_env_config(agent: Agent, plan: str, **overrides) -> EnvConfig:
    """A sweep's episodes: flat floor (each episode's slope or push set per episode), no
    random pushes, no curriculum."""
    return agent_env_config(agent, **{"eval_plan": plan, "disturbances": True, "push_probability": 0.0,
                                      "curriculum": False, "fixed_slope_x": 0.0, "fixed_slope_y": 0.0,
                                      **overrides})


def _residual_record(cfg: EnvConfig) -> dict:
    """Whether the agent acted only on the residual observer's flags, and at what
    threshold (m^2/s): recorded by scenarios and sweeps alike; with the force observer or a
    hold, which (its threshold in m/s^2) and how long the gate stays open."""
    rc = cfg.residual
    out = {"residual_gate": rc.residual_gate, "residual_threshold": rc.residual_threshold}
    if rc.residual_kind != "energy":
        out.update(residual_kind=rc.residual_kind, force_threshold=rc.force_threshold,
                   force_window=rc.force_window)
    if rc.residual_hold:
        out["residual_hold"] = rc.residual_hold
    return out


def wilson_interval(successes: int, n: int, z: float = 1.959964) -> tuple[float, float]:
    """95% Wilson score interval of a binomial proportion (sound at 0% and 100%)."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclasses.dataclass(frozen=True)
class ForcedPush:
    """Per-episode pushes fixed in advance (sweeps): at agent step `step` (-1: none), force
    (3,) N on body index `body` (an index into env_state.PUSH_BODY_NAMES, i.e. into
    FootstepEnv.push_bodies: 0 torso, 1 base) at its CoM, for the env's push_ticks."""

    step: np.ndarray  # (E,) int
    force: np.ndarray  # (E, 3)
    body: int = 0


def _detect_update(det, trace, horizon):
    """Residual-observer bookkeeping over the K ticks of one agent step (one env)."""
    def tick(d, x):
        active, flag = x
        onset = active & ~d["prev_active"]
        pending = d["pending"] | onset
        wait = jnp.where(onset, 0, d["wait"])
        hit = pending & flag
        d2 = dict(d)
        d2["pushes"] = d["pushes"] + onset.astype(jnp.int32)
        d2["delay_sum"] = d["delay_sum"] + jnp.where(hit, wait, 0)
        d2["detected"] = d["detected"] + hit.astype(jnp.int32)
        wait = wait + 1
        missed = pending & ~hit & (wait > horizon)
        d2["missed"] = d["missed"] + missed.astype(jnp.int32)
        d2["pending"] = pending & ~hit & ~missed
        d2["wait"] = wait
        since = jnp.where(active, 0, d["since_push"] + 1)
        quiet = ~active & (since > horizon)
        d2["quiet_ticks"] = d["quiet_ticks"] + quiet.astype(jnp.int32)
        d2["quiet_flags"] = d["quiet_flags"] + (quiet & flag).astype(jnp.int32)
        d2["since_push"] = since
        d2["prev_active"] = active
        return d2, None
    return jax.lax.scan(tick, det, (trace["push_active"], trace["residual_flag"]))[0]


def _init_detect():
    z = jnp.zeros((), jnp.int32)
    return dict(prev_active=jnp.zeros((), bool), pending=jnp.zeros((), bool), wait=z, delay_sum=z,
                detected=z, missed=z, pushes=z, since_push=jnp.asarray(10**6, jnp.int32), quiet_ticks=z,
                quiet_flags=z)


def episode_keys(seed: int, episodes: int) -> jax.Array:
    """(E, 2) reset keys of episodes 0..E-1 of an evaluation with `seed` (threefry split
    is partitionable, so episode e's key does not depend on E)."""
    return jax.random.split(jax.random.PRNGKey(seed), episodes)


@functools.lru_cache(maxsize=4)
def _episode_program(env_cfg: EnvConfig, agent: Agent, record: int, chunk: int, open_loop: bool):
    """(env, reset, run_chunk) of run_episodes, built once per configuration. Every
    per-episode input (forced pushes, open-loop actions) is an argument of run_chunk, not a
    constant baked into it, so repeated calls with the same shapes (the oracle's rounds and
    batch chunks) reuse one compiled program instead of recompiling (tens of s each)."""
    env = FootstepEnv(env_cfg)
    reset = jax.jit(jax.vmap(env.reset))
    advance = jax.vmap(env.advance)
    gate_prob = agent.gate_prob

    def one_step(inputs, carry, _):
        state, finished, acc, det, key, i = carry
        push_step, push_force, push_body, actions = inputs
        key, k_act = jax.random.split(key)
        # this step's forced pushes (at the body's CoM), handed to the env's step
        forced = ForcedDisturbance(push=push_step == i,
                                   push_body=jnp.broadcast_to(push_body, push_step.shape),
                                   push_force=push_force, push_offset=jnp.zeros_like(push_force))
        if open_loop:  # step i's row; zeros (no displacement, gate closed) past the sequence
            horizon = actions.shape[1]
            action = jnp.where(i < horizon, actions[:, jnp.minimum(i, horizon - 1)], 0.0)
        else:
            action = agent.act(state.obs, k_act)
        p_act = gate_prob(state.obs) if gate_prob is not None else jnp.zeros(state.done.shape)
        new, aux = advance(state, action, forced)
        live = ~finished
        ended = live & (new.done > 0)
        terminated = aux.terminated
        m = new.metrics
        acc = dict(acc)
        acc["steps"] = acc["steps"] + live
        # the hybrid's p(act) by context: the GATE_AFTER_PUSH agent steps after a push's
        # onset (the agent first sees a push at the step after it), and quiet walking, no
        # push for more than GATE_QUIET_AFTER agent steps (or none yet)
        since = acc["steps_since_push"]
        after = live & (since >= 1) & (since <= GATE_AFTER_PUSH)
        quiet = live & (since > GATE_QUIET_AFTER)
        acc["p_act_after_push_sum"] = acc["p_act_after_push_sum"] + after * p_act
        acc["p_act_after_push_n"] = acc["p_act_after_push_n"] + after
        acc["p_act_quiet_sum"] = acc["p_act_quiet_sum"] + quiet * p_act
        acc["p_act_quiet_n"] = acc["p_act_quiet_n"] + quiet
        # a push in this step's ticks: the next agent step is the first after it
        acc["steps_since_push"] = jnp.where(new.metrics["pushes"] > 0, 1.0, since + 1.0)
        acc["interventions"] = acc["interventions"] + live * m["intervened"]
        acc["com_vel_error_sum"] = acc["com_vel_error_sum"] + live * m["com_vel_error"]
        # the episode's return as PPO sees it (the floored total) and each term's sum
        acc["return"] = acc["return"] + live * new.reward
        for k in REWARD_TERMS:
            acc[f"reward/{k}"] = acc[f"reward/{k}"] + live * m[f"reward/{k}"]
        acc["success"] = acc["success"] + (ended & ~terminated)
        acc["timeout"] = acc["timeout"] + (ended & ~terminated & (m["plan_completed"] <= 0))
        for r in REASONS:
            acc[f"reason/{r}"] = acc[f"reason/{r}"] + (ended & (m[f"termination/{r}"] > 0))
        det_new = jax.vmap(lambda d, t: _detect_update(d, t, DETECTION_HORIZON_TICKS))(det, aux.trace)
        det = jax.tree_util.tree_map(lambda a, b: jnp.where(_bcast(live, a), a, b), det_new, det)
        state = jax.tree_util.tree_map(lambda a, b: jnp.where(_bcast(live, a), a, b), new, state)
        rec = {k: v[:record] for k, v in aux.trace.items()}
        rec["p_act"] = p_act[:record]
        rec["action"] = action[:record]  # the normalised action the env took (the oracle replays it)
        rec["live"] = live[:record]
        rec["com_vel_error"] = m["com_vel_error"][:record]
        return (state, finished | ended, acc, det, key, i + 1), rec

    @jax.jit
    def run_chunk(carry, inputs):
        return jax.lax.scan(functools.partial(one_step, inputs), carry, None, length=chunk)

    return env, reset, run_chunk


def episode_program(env_cfg: EnvConfig, agent: Agent, record: int, chunk: int, open_loop: bool):
    """_episode_program, cached where its arguments hash (a list-valued config field does
    not: then it is built afresh)."""
    try:
        hash((env_cfg, agent))
    except TypeError:
        return _episode_program.__wrapped__(env_cfg, agent, record, chunk, open_loop)
    return _episode_program(env_cfg, agent, record, chunk, open_loop)


def run_episodes(env_cfg: EnvConfig, agent: Agent, episodes: int, seed: int = 0, record: int = 1,
                 slopes: np.ndarray | None = None, forced_push: ForcedPush | None = None,
                 chunk: int = 20, log=None, actions: np.ndarray | None = None,
                 reset_keys: jax.Array | None = None) -> dict:
    """`episodes` episodes in one batch; returns per-episode arrays and traces of the first
    `record` episodes. slopes (E, 2): per-episode (about x, about y) rad, replacing the
    scenario's. See the module docstring for what is measured.

    actions (E, T, A): open-loop NORMALISED actions instead of `agent.act` (which is then
    not called): env e takes actions[e, i] at agent step i, zeros (the nominal action in
    every layout) from T on. reset_keys (E, 2): per-env reset keys instead of
    `episode_keys(seed, E)`, e.g. C copies of one episode sharing its key (the oracle)."""
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    if slopes is not None and np.shape(slopes) != (episodes, 2):
        raise ValueError(f"slopes must have shape ({episodes}, 2), got {np.shape(slopes)}")
    if actions is not None:
        size = FootstepEnv.sizes_only(env_cfg)["action_size"]
        if np.ndim(actions) != 3 or np.shape(actions)[0] != episodes or np.shape(actions)[2] != size:
            raise ValueError(f"actions must have shape ({episodes}, T, {size}), got {np.shape(actions)}")
    if reset_keys is not None and np.shape(reset_keys) != (episodes, 2):
        raise ValueError(f"reset_keys must have shape ({episodes}, 2), got {np.shape(reset_keys)}")
    record = max(0, min(record, episodes))
    env, reset, run_chunk = episode_program(env_cfg, agent, record, chunk, actions is not None)
    state = reset(episode_keys(seed, episodes) if reset_keys is None else jnp.asarray(reset_keys),
                  None if slopes is None else jnp.asarray(slopes, jnp.float32))
    push_step = jnp.full((episodes,), -1, jnp.int32)
    push_force = jnp.zeros((episodes, 3))
    push_body = jnp.asarray(env.push_bodies)[0]
    if forced_push is not None:
        push_step = jnp.asarray(forced_push.step, jnp.int32)
        push_force = jnp.asarray(forced_push.force, jnp.float32)
        push_body = jnp.asarray(env.push_bodies)[forced_push.body]
    inputs = (push_step, push_force, push_body,
              None if actions is None else jnp.asarray(actions, jnp.float32))

    z = jnp.zeros((episodes,))
    acc = dict(steps=z, interventions=z, com_vel_error_sum=z, success=z, timeout=z,
               p_act_after_push_sum=z, p_act_after_push_n=z, p_act_quiet_sum=z, p_act_quiet_n=z,
               steps_since_push=jnp.full((episodes,), 1e9), **{f"reason/{r}": z for r in REASONS},
               **{"return": z}, **{f"reward/{k}": z for k in REWARD_TERMS})
    det = jax.vmap(lambda _: _init_detect())(z)
    finished = jnp.zeros((episodes,), bool)

    carry = (state, finished, acc, det, jax.random.PRNGKey(seed + 1), jnp.zeros((), jnp.int32))
    traces, t0 = [], time.time()
    while True:
        carry, rec = run_chunk(carry, inputs)
        traces.append(jax.device_get(rec))
        done_count = int(jnp.sum(carry[1]))
        steps = int(carry[5])
        if log:
            log(f"[eval] agent step {steps}: {done_count}/{episodes} episodes ended "
                f"({time.time() - t0:.0f} s)")
        if done_count == episodes or steps >= env_cfg.max_agent_steps + chunk:
            break
    state, finished, acc, det = carry[:4]
    plan = state.pipeline_state.walker.controller.plan
    nominal = state.pipeline_state.nominal_plan
    real = jnp.arange(plan.pose.shape[1])[None, :] < plan.num_steps[:, None]  # (E, S)

    def over_plan(per_step):
        """(max, mean) per episode of a (E, S) quantity over the plan's real steps."""
        masked = jnp.where(real, per_step, 0.0)
        return (np.asarray(jnp.max(masked, axis=1)),
                np.asarray(jnp.sum(masked, axis=1) / jnp.maximum(plan.num_steps, 1)))
    out = {k: np.asarray(v) for k, v in acc.items()}
    out["finished"] = np.asarray(finished)
    out["footstep_dev_max"], out["footstep_dev_mean"] = over_plan(
        jnp.linalg.norm(plan.pose[..., :2] - nominal.pose[..., :2], axis=-1))
    # the step-timing action's effect: each swing's change from its nominal length, ticks
    out["swing_change_ticks_max"], out["swing_change_ticks_mean"] = over_plan(
        jnp.abs(plan.ss_ticks - nominal.ss_ticks).astype(jnp.float32))
    out["detect"] = {k: np.asarray(v) for k, v in det.items()}
    out["trace"] = {k: np.concatenate([t[k] for t in traces], axis=0).swapaxes(0, 1)
                    for k in traces[0]}  # (record, steps, ...)
    out["plan_pose"] = np.asarray(plan.pose[:record])
    out["plan_support_left"] = np.asarray(plan.support_left[:record])
    out["nominal_pose"] = np.asarray(nominal.pose[:record])
    out["plan_ss_ticks"] = np.asarray(plan.ss_ticks[:record])  # each step's executed swing
    out["nominal_ss_ticks"] = np.asarray(nominal.ss_ticks[:record])
    out["num_steps"] = np.asarray(plan.num_steps[:record])
    out["slope"] = np.asarray(state.pipeline_state.disturbance.slope)
    out["wall_s"] = time.time() - t0
    out["env"] = env
    return out


def _bcast(mask, x):
    return mask.reshape(mask.shape + (1,) * (x.ndim - 1))


def summarize(res: dict) -> dict:
    """metrics.json of one evaluation (all episodes of the batch)."""
    n = len(res["success"])
    succ = int(np.sum(res["success"] > 0))
    lo, hi = wilson_interval(succ, n)
    det = res["detect"]
    pushes_detected = int(det["detected"].sum())
    pushes_missed = int(det["missed"].sum())
    quiet = int(det["quiet_ticks"].sum())
    steps = np.maximum(res["steps"], 1)
    return {
        "episodes": n,
        "successes": succ,
        "success_rate": succ / n,
        "success_rate_ci95": [lo, hi],
        "timeouts": int(np.sum(res["timeout"] > 0)),
        "unfinished": int(np.sum(~res["finished"])),
        # episodes ending with several reasons at once count under each of them
        "falls_by_reason": {r: int(np.sum(res[f"reason/{r}"] > 0)) for r in REASONS},
        "failed_episodes": failed_episodes(res),
        "footstep_deviation_m": {"mean": float(np.mean(res["footstep_dev_mean"])),
                                 "max": float(np.max(res["footstep_dev_max"]))},
        "com_velocity_error_mps": {"mean": float(np.mean(res["com_vel_error_sum"] / steps))},
        # |single support - its nominal length| over the plan's steps (0 without a timing action)
        "swing_change_ticks": {"mean": float(np.mean(res["swing_change_ticks_mean"])),
                               "max": float(np.max(res["swing_change_ticks_max"]))},
        "gate_p_act": _gate_stats(res),
        "interventions_per_episode": float(np.mean(res["interventions"])),
        "intervention_fraction": float(np.sum(res["interventions"]) / np.sum(steps)),
        "pushes_per_episode": float(np.mean(det["pushes"])),
        "agent_steps_per_episode": float(np.mean(res["steps"])),
        # the undiscounted episode return (the reward PPO is given) and each term's share
        "return_per_episode": {"mean": float(np.mean(res["return"])),
                               **{k: float(np.mean(res[f"reward/{k}"])) for k in REWARD_TERMS}},
        "residual_observer": {
            "pushes_detected": pushes_detected, "pushes_missed": pushes_missed,
            "mean_detection_delay_ticks": (float(det["delay_sum"].sum()) / pushes_detected
                                           if pushes_detected else None),
            "flag_rate_quiet_ticks": float(det["quiet_flags"].sum()) / quiet if quiet else None,
            "quiet_ticks": quiet, "horizon_ticks": DETECTION_HORIZON_TICKS},
        "wall_s": res["wall_s"],
        "device": str(jax.devices()[0].device_kind),
    }


def failed_episodes(res: dict) -> list[dict]:
    """Every episode that did not succeed: its index in the batch (its reset key is the
    same for any batch size: `episode_keys`; with a deterministic agent it is then the same
    episode, to float tolerance), the agent steps it ran, and the reasons that ended it
    (empty for one cut off unfinished), so that a rendered or traced episode can be matched
    to its evaluation."""
    return [{"episode": int(e), "agent_steps": int(res["steps"][e]),
             "reasons": [r for r in REASONS if res[f"reason/{r}"][e] > 0]}
            for e in np.flatnonzero(res["success"] <= 0)]


def _gate_stats(res: dict) -> dict:
    """Mean p(act) after pushes and on quiet walking (all episodes; 0 for a policy
    without a gate), their ratio, and the ratio's 95% interval over episodes."""
    n_after, n_quiet = float(np.sum(res["p_act_after_push_n"])), float(np.sum(res["p_act_quiet_n"]))
    after = float(np.sum(res["p_act_after_push_sum"])) / n_after if n_after else None
    quiet = float(np.sum(res["p_act_quiet_sum"])) / n_quiet if n_quiet else None
    ratio = after / quiet if after is not None and quiet else None
    ci = (gate_ratio_interval(res["p_act_after_push_sum"], res["p_act_after_push_n"],
                              res["p_act_quiet_sum"], res["p_act_quiet_n"])
          if ratio is not None else None)
    return {"after_push": after, "quiet": quiet,
            "after_push_steps": int(n_after), "quiet_steps": int(n_quiet),
            "after_push_steps_window": GATE_AFTER_PUSH, "quiet_after_steps": GATE_QUIET_AFTER,
            "ratio": ratio, "ratio_ci95": ci, "ratio_ci_resamples": GATE_RATIO_RESAMPLES}


def gate_ratio_interval(after_sum, after_n, quiet_sum, quiet_n,
                        resamples: int = GATE_RATIO_RESAMPLES, seed: int = 0) -> list[float] | None:
    """95% percentile-bootstrap interval of the p(act) ratio (after a push / quiet) over
    EPISODES: the per-episode sums are resampled whole, since one episode's steps share its
    pushes, plan and state, and are not independent draws. A resample is a batch of as many
    episodes drawn with replacement; its ratio is (sum after_sum / sum after_n) /
    (sum quiet_sum / sum quiet_n), as the point estimate. Resamples with no after-push or no
    quiet step, or a zero quiet mean, are left out; None when fewer than 2 episodes or no
    resample has a ratio. Seeded: the same episodes give the same interval."""
    arrays = [np.asarray(a, np.float64).ravel() for a in (after_sum, after_n, quiet_sum, quiet_n)]
    n = arrays[0].size
    if any(a.size != n for a in arrays):
        raise ValueError("gate_ratio_interval: per-episode arrays differ in length: "
                         f"{[a.size for a in arrays]}")
    if n < 2:
        return None
    idx = np.random.default_rng(seed).integers(0, n, size=(resamples, n))
    a_s, a_n, q_s, q_n = (a[idx].sum(axis=1) for a in arrays)
    ok = (a_n > 0) & (q_n > 0) & (q_s > 0)
    if not ok.any():
        return None
    ratios = (a_s[ok] / a_n[ok]) / (q_s[ok] / q_n[ok])
    lo, hi = np.percentile(ratios, [2.5, 97.5])
    return [float(lo), float(hi)]


def run_scenario(agent: Agent, scenario: str, episodes: int, seed: int = 0, record: int = 1,
                 residual_gate: bool | None = None, chunk: int = 20, log=None, first_episode: int = 0,
                 **overrides) -> tuple[dict, dict]:
    """(metrics, raw results) of `episodes` episodes of a named scenario: episodes
    first_episode .. first_episode + episodes - 1 of `seed` (with a deterministic agent,
    episode e is the one of that index in any larger evaluation of the seed). residual_gate
    None: the agent's own (off, unless its config gates it by the observer)."""
    if first_episode < 0:
        raise ValueError(f"first_episode must be >= 0, got {first_episode}")
    gate = {} if residual_gate is None else {"residual_gate": residual_gate}
    cfg = scenario_env_config(agent, scenario, **gate, **overrides)
    keys = None if first_episode == 0 else episode_keys(seed, first_episode + episodes)[first_episode:]
    res = run_episodes(cfg, agent, episodes, seed=seed, record=record, chunk=chunk, log=log, reset_keys=keys)
    metrics = summarize(res)
    metrics.update({"scenario": scenario, "agent": agent.name, **_residual_record(cfg), "seed": seed})
    if first_episode:
        metrics["first_episode"] = first_episode
        for f in metrics["failed_episodes"]:
            f["episode"] += first_episode
    return metrics, res


# ---- sweeps ---------------------------------------------------------------------------

def slope_for_direction(direction: str, angle_rad: float) -> tuple[float, float]:
    """(tilt about x, tilt about y) of a floor RISING along `direction` (+X: uphill when
    walking forward). disturbances.tilted_gravity: tilt_y > 0 pulls towards -x (so +X is
    uphill), tilt_x > 0 pulls towards +y (so -Y is uphill)."""
    table = {"+X": (0.0, angle_rad), "-X": (0.0, -angle_rad), "+Y": (-angle_rad, 0.0),
             "-Y": (angle_rad, 0.0)}
    if direction not in table:
        raise ValueError(f"unknown slope direction {direction!r}; choose from {list(table)}")
    return table[direction]


def _limits(values, ok_all, ok_any):
    """Largest grid value up to which every point passes (all / any episode succeeds)."""
    out = {}
    for name, ok in (("all", ok_all), ("any", ok_any)):
        best = 0.0
        for v, good in sorted(zip(values, ok, strict=True)):
            if not good:
                break
            best = v
        out[name] = best
    return out


@dataclasses.dataclass(frozen=True)
class SweepGrid:
    """The episodes of a slope or push sweep, point by point: point k is episodes
    k * episodes_per_point ... (k + 1) * episodes_per_point - 1, points ordered direction
    by direction, each over `values`. `slopes` (slope) or `forced_push` (push) are the
    per-episode inputs of `run_episodes` (or of the footstep-search oracle)."""

    kind: str  # "slope" | "push"
    directions: tuple  # slope: direction names; push: angles, rad
    values: tuple  # slope: angles, deg; push: forces, N
    episodes_per_point: int
    slopes: np.ndarray | None = None  # (E, 2)
    forced_push: ForcedPush | None = None
    meta: dict = dataclasses.field(default_factory=dict)  # keys of the sweep's output (push: body, push_step)

    @property
    def points(self) -> list:
        return [(d, v) for d in self.directions for v in self.values]

    @property
    def episodes(self) -> int:
        return len(self.points) * self.episodes_per_point

    def tables(self, success: np.ndarray) -> tuple[list, dict]:
        """(table rows, limits per direction: all / any) of per-episode success (E,)."""
        points = self.points
        ok = (np.asarray(success) > 0).reshape(len(points), self.episodes_per_point)
        table, limits = [], {}
        for d in self.directions:
            rows = [(v, ok[points.index((d, v))]) for v in self.values]
            if self.kind == "slope":
                key, head, value_key = d, {"direction": d}, "angle_deg"
            else:
                deg = round(math.degrees(d), 3)
                key, head, value_key = str(deg), {"direction_deg": deg}, "force_n"
            for v, o in rows:
                table.append({**head, value_key: v, "successes": int(o.sum()),
                              "episodes": self.episodes_per_point})
            limits[key] = _limits([v for v, _ in rows], [o.all() for _, o in rows],
                                  [o.any() for _, o in rows])
        return table, limits


def slope_sweep_grid(angles_deg, episodes_per_point: int, directions=SLOPE_DIRECTIONS) -> SweepGrid:
    """The episodes of `sweep_slope`: every (direction, angle) x episodes_per_point."""
    angles = [float(a) for a in angles_deg]
    if not angles or min(angles) < 0:
        raise ValueError(f"angles must be a non-empty list of degrees >= 0, got {angles_deg!r}")
    grid = SweepGrid("slope", tuple(directions), tuple(angles), episodes_per_point)
    slopes = np.array([slope_for_direction(d, math.radians(a)) for d, a in grid.points
                       for _ in range(episodes_per_point)], np.float32)
    return dataclasses.replace(grid, slopes=slopes)


# the bodies a sweep may push: indices into PUSH_BODY_NAMES (FootstepEnv.push_bodies)
PUSH_BODIES = {name: PUSH_BODY_NAMES.index(name) for name in ("torso", "base")}


# agent steps a sweep's pushes are spread over by default: 5 of the 7 of one step (40 /
# 30 ticks of single / double support, 10 ticks per agent step); 14 spans a gait cycle
PUSH_PHASES = 5


def push_sweep_grid(forces_n, episodes_per_point: int, directions: int = 8, push_step: int = 40,
                    body: str = "torso", phases: int = PUSH_PHASES) -> SweepGrid:
    """The episodes of `sweep_push`: every (direction, force) x episodes_per_point; episode
    e of a point is pushed at agent step push_step + e % phases."""
    forces = [float(f) for f in forces_n]
    if not forces or min(forces) < 0:
        raise ValueError(f"forces must be a non-empty list of N >= 0, got {forces_n!r}")
    if directions < 1:
        raise ValueError(f"directions must be >= 1, got {directions}")
    if phases < 1:
        raise ValueError(f"phases must be >= 1, got {phases}")
    if body not in PUSH_BODIES:
        raise ValueError(f"push body {body!r}: choose one of {sorted(PUSH_BODIES)}")
    angles = tuple(2 * math.pi * k / directions for k in range(directions))
    grid = SweepGrid("push", angles, tuple(forces), episodes_per_point)
    force = np.array([[f * math.cos(a), f * math.sin(a), 0.0]
                      for a, f in grid.points for _ in range(episodes_per_point)], np.float32)
    step = np.array([push_step + e % phases for _ in grid.points for e in range(episodes_per_point)],
                    np.int32)
    meta = {"body": body, "push_step": push_step}
    if phases != PUSH_PHASES:  # the default's files stay as they were
        meta["phases"] = phases
    return dataclasses.replace(grid, forced_push=ForcedPush(step=step, force=force, body=PUSH_BODIES[body]),
                               meta=meta)


def sweep_slope(agent: Agent, angles_deg, episodes_per_point: int, plan: str = "straight",
                directions=SLOPE_DIRECTIONS, seed: int = 0, log=None, **overrides) -> dict:
    """Maximum supported slope per direction (report Figs. 22-23), no pushes: every grid
    point (direction x angle) x episodes runs in ONE batch."""
    grid = slope_sweep_grid(angles_deg, episodes_per_point, directions)
    cfg = sweep_env_config(agent, plan, **overrides)
    res = run_episodes(cfg, agent, grid.episodes, seed=seed, record=0, slopes=grid.slopes, log=log)
    table, limits = grid.tables(res["success"])
    return {"kind": "slope", "agent": agent.name, "plan": plan, "unit": "deg", "table": table,
            "limits": limits, "episodes_per_point": episodes_per_point, **_residual_record(cfg),
            "wall_s": res["wall_s"], "device": str(jax.devices()[0].device_kind)}


def sweep_push(agent: Agent, forces_n, episodes_per_point: int, directions: int = 8,
               plan: str = "straight", push_step: int = 40, body: str = "torso", seed: int = 0,
               log=None, phases: int = PUSH_PHASES, **overrides) -> dict:
    """Maximum push per horizontal direction (report Fig. 24): one push of each magnitude
    on `body` (at its CoM, horizontal, for push_ticks) on a flat floor, no other
    disturbance; every point x episode in one batch. The walk itself is deterministic, so
    the episodes of a point differ by WHEN they are pushed: episode e at agent step
    push_step + e % phases (5: most of one step; 14: a gait cycle of two steps)."""
    grid = push_sweep_grid(forces_n, episodes_per_point, directions, push_step, body, phases)
    cfg = sweep_env_config(agent, plan, **overrides)
    res = run_episodes(cfg, agent, grid.episodes, seed=seed, record=0, forced_push=grid.forced_push, log=log)
    table, limits = grid.tables(res["success"])
    out = {"kind": "push", "agent": agent.name, "plan": plan, **grid.meta, "unit": "N", "table": table,
           "limits": limits, "episodes_per_point": episodes_per_point, **_residual_record(cfg),
           "wall_s": res["wall_s"], "device": str(jax.devices()[0].device_kind)}
    out["acting_by_force"] = push_acting_by_force(grid, res)
    if agent.gate_prob is not None:
        out["gate_p_act_by_force"] = push_gate_stats_by_force(grid, res)
    return out


def _force_of_episode(grid: SweepGrid) -> np.ndarray:
    """Each episode's push force in a push sweep's batch (grid.points x episodes)."""
    return np.repeat([v for _, v in grid.points], grid.episodes_per_point)


def push_acting_by_force(grid: SweepGrid, res: dict) -> list[dict]:
    """Per force, over all directions and phases: the agent steps per episode whose
    displacement was applied (gate open, non-zero action: a residual-gated agent acts only
    on flagged steps), and the pushes the residual observer flagged or missed within
    DETECTION_HORIZON_TICKS, so a sweep shows whether a gated agent acted at all."""
    force_of_episode = _force_of_episode(grid)
    interventions = np.asarray(res["interventions"])
    flagged, missed = (np.asarray(res["detect"][k]) for k in ("detected", "missed"))
    rows = []
    for f in grid.values:
        mask = force_of_episode == f
        rows.append({"force_n": f, "acting_steps_per_episode": float(np.mean(interventions[mask])),
                     "pushes_flagged": int(flagged[mask].sum()), "pushes_missed": int(missed[mask].sum())})
    return rows


def push_gate_stats_by_force(grid: SweepGrid, res: dict) -> list[dict]:
    """A hybrid's p(act) around a push sweep's one push, per force over all directions and
    phases: the GATE_AFTER_PUSH agent steps after the push against quiet walking (the
    steps up to and in the push's own, and those more than GATE_QUIET_AFTER after it), as
    in a scenario's gate_p_act. Unlike a scenario's random pushes, the push's strength is
    known, so this shows whether the gate opens for pushes the nominal controller loses."""
    force_of_episode = _force_of_episode(grid)
    keys = ("p_act_after_push_sum", "p_act_after_push_n", "p_act_quiet_sum", "p_act_quiet_n")
    rows = []
    for f in grid.values:
        mask = force_of_episode == f
        rows.append({"force_n": f, **_gate_stats({k: np.asarray(res[k])[mask] for k in keys})})
    return rows


__all__ = ["Agent", "nominal_agent", "load_agent", "agent_env_config", "sweep_env_config", "run_episodes",
           "run_scenario",
           "summarize", "sweep_slope", "sweep_push", "push_gate_stats_by_force", "push_acting_by_force",
           "wilson_interval",
           "gate_ratio_interval",
           "slope_for_direction", "episode_keys",
           "SweepGrid", "slope_sweep_grid", "push_sweep_grid", "PUSH_PHASES"]
