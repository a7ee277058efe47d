"""Curriculum levelling (report section 3.5.1), one state per environment.

Each env carries a `CurriculumState` (level, experience) that survives its resets. At the
end of every episode:

* plan completed          -> experience += cfg.levels.experience_completed (+2)
* terminated (a failure)  -> experience += cfg.levels.experience_failed    (-1)
* truncated by max_agent_steps without completing the plan -> no change (the robot
  neither failed nor showed it can finish the task at this level);
* experience >= cfg.levels.level_up_experience (6)  -> level += 1, experience = 0;
* experience <= -cfg.levels.level_up_experience     -> level -= 1, experience = 0 (the report
  only describes levelling up; levelling down is symmetric so that a level the agent
  keeps failing on is left after as many net failures as net successes it takes to
  climb: 6 failures, or 3 completions, per level);
* the level is clipped to [0, cfg.levels.max_level]; experience is reset on a level-up/down
  attempt even at a bound (so at max_level it keeps oscillating in (-6, 6)).
* cfg.levels.curriculum off -> the level stays at cfg.levels.start_level and experience at 0.

The level scales the disturbance ranges (`slope_range`, `push_force_range`) and picks
the plan pool (`sample_plan_index` into `plan_pool(cfg)`). All functions are pure and
vmappable over a batch of states/levels; cfg is static.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from hrp4_mjx.rl.env_config import TRAINING_PLANS, VALIDATION_PLANS, CurriculumConfig, EnvConfig


@struct.dataclass
class CurriculumState:
    """Levelling state of one env (vmap adds a leading (B,) axis).

    Attributes:
      level: () int32 difficulty level in [0, cfg.levels.max_level].
      experience: () int32 experience since the last level change, in
        (-cfg.levels.level_up_experience, cfg.levels.level_up_experience).
    """

    level: jnp.ndarray
    experience: jnp.ndarray


def init_curriculum(cfg: EnvConfig) -> CurriculumState:
    """State at the start of training: level = cfg.levels.start_level, experience = 0."""
    return CurriculumState(level=jnp.asarray(cfg.levels.start_level, jnp.int32),
                           experience=jnp.zeros((), jnp.int32))


def update_curriculum(cfg: EnvConfig, state: CurriculumState, completed, terminated) -> CurriculumState:
    """State after one agent step; only an episode that ended this step changes it.

    Args:
      cfg: static env config.
      state: the env's `CurriculumState`.
      completed: () bool, the episode ended this step by completing the plan.
      terminated: () bool, the episode ended this step by a failure (any termination
        reason). Both False: the episode goes on, or was truncated by max_agent_steps
        without completion -> no change. Both True (should not happen): the failure wins,
        as it does in the reward's r_state.

    Returns:
      the new `CurriculumState` (see the module doc for the rules).
    """
    if not cfg.levels.curriculum:
        return init_curriculum(cfg)
    completed = jnp.asarray(completed).astype(bool)
    failed = jnp.asarray(terminated).astype(bool)
    delta = jnp.where(failed, cfg.levels.experience_failed,
                      jnp.where(completed, cfg.levels.experience_completed, 0)).astype(jnp.int32)
    exp = state.experience.astype(jnp.int32) + delta
    up = exp >= cfg.levels.level_up_experience
    down = exp <= -cfg.levels.level_up_experience
    level = state.level.astype(jnp.int32) + up.astype(jnp.int32) - down.astype(jnp.int32)
    return CurriculumState(level=jnp.clip(level, 0, cfg.levels.max_level).astype(jnp.int32),
                           experience=jnp.where(up | down, 0, exp).astype(jnp.int32))


def slope_range(level, cfg: EnvConfig):
    """(lo, hi) () float32 range of the floor tilt magnitude, rad, at `level`:
    (slope_min, slope_max) * level * 0.01 (the seed code's scaling: the full range
    [0.06, 0.12] rad at level 100). Zeros when cfg.disturbance.disturbances is off. The sign / axis
    of the tilt is the sampler's business."""
    if not cfg.disturbance.disturbances:
        return jnp.zeros((), jnp.float32), jnp.zeros((), jnp.float32)
    s = jnp.asarray(level, jnp.float32) * 0.01
    return cfg.disturbance.slope_min * s, cfg.disturbance.slope_max * s


def push_force_scale(level, cfg: EnvConfig) -> jax.Array:
    """() float32: the share of the push ranges at `level`, min(1, level / force_full_level)."""
    return jnp.clip(jnp.asarray(level, jnp.float32) / cfg.levels.force_full_level, 0.0, 1.0)


def push_force_range(level, cfg: EnvConfig, flat_floor=False):
    """(lo, hi) () float32 range of the push force magnitude, N, at `level`:
    (push_force_min, push_force_max) * min(1, level / force_full_level), or the
    flat_push_force_* range where `flat_floor` (a () bool, traced or not) and that range is
    set. Zeros when cfg.disturbance.disturbances is off."""
    dc = cfg.disturbance
    if not dc.disturbances:
        return jnp.zeros((), jnp.float32), jnp.zeros((), jnp.float32)
    s = push_force_scale(level, cfg)
    lo, hi = jnp.float32(dc.push_force_min), jnp.float32(dc.push_force_max)
    if dc.flat_push_force_min is not None:
        lo = jnp.where(flat_floor, jnp.float32(dc.flat_push_force_min), lo)
        hi = jnp.where(flat_floor, jnp.float32(dc.flat_push_force_max), hi)
    return lo * s, hi * s


def plan_pool(cfg: EnvConfig) -> tuple:
    """Static tuple of plan names: (cfg.levels.default_plan,) + cfg.levels.training_plans. Index 0 is
    the plan below pool_from_level; validation plans are never in it (EnvConfig
    rejects them, and this asserts it)."""
    pool = (cfg.levels.default_plan,) + tuple(cfg.levels.training_plans)
    assert not set(pool) & set(VALIDATION_PLANS), pool
    return pool


# The pool of the default config; build your own with plan_pool(cfg) if you override
# default_plan / training_plans.
PLAN_POOL = (CurriculumConfig.default_plan,) + tuple(TRAINING_PLANS)


def sample_plan_index(key, level, cfg: EnvConfig):
    """() int32 index into `plan_pool(cfg)`: 0 (the default plan) while level <
    cfg.levels.pool_from_level; from that level on, uniform over the training plans (indices
    1..len(training_plans)); the default plan is not in that draw."""
    n = len(cfg.levels.training_plans)
    if n == 0:
        return jnp.zeros((), jnp.int32)
    pick = 1 + jax.random.randint(key, (), 0, n, dtype=jnp.int32)
    return jnp.where(jnp.asarray(level) >= cfg.levels.pool_from_level, pick, 0).astype(jnp.int32)


__all__ = ["CurriculumState", "init_curriculum", "update_curriculum", "slope_range",
           "push_force_scale", "push_force_range", "plan_pool", "PLAN_POOL", "sample_plan_index"]
