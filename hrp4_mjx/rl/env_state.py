"""The RL environment's state, typed (one env; vmap adds a leading (B,) axis everywhere).

`EnvState` is everything an episode carries from one agent step to the next; the brax
adapter (env.FootstepEnv) keeps it as brax's `State.pipeline_state`, so brax's own
`State.info` holds only brax's conventions (`truncation`, `steps`) and what wrappers add.
Every stage of env.py reads and returns these structs; nothing is keyed by strings.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from hrp4_mjx.control import controller as ctl
from hrp4_mjx.control import plan as plan_lib
from hrp4_mjx.control import residual as residual_lib
from hrp4_mjx.rl.curriculum import CurriculumState

# the bodies a push may hit, in the order of FootstepEnv.push_bodies (a random push picks
# torso or base, or in single support the swing foot)
PUSH_BODY_NAMES = ("torso", "base", "left_foot", "right_foot")


@struct.dataclass
class Disturbance:
    """The episode's disturbances.

    slope: (2,) float32 floor tilt (about x, about y), rad, fixed for the episode.
    push_ticks_left: () int32 control ticks the current push still acts (0: none).
    push_body: () int32 body id of the current push.
    push_force: (3,) float32 its force, N, world frame (0 once it is over).
    push_offset: (3,) float32 its point of application from the body's CoM, m.
    """

    slope: jax.Array
    push_ticks_left: jax.Array
    push_body: jax.Array
    push_force: jax.Array
    push_offset: jax.Array


def quiet_disturbance(slope) -> Disturbance:
    """No push in progress, on a floor of `slope`."""
    return Disturbance(slope=slope, push_ticks_left=jnp.zeros((), jnp.int32),
                       push_body=jnp.zeros((), jnp.int32), push_force=jnp.zeros(3),
                       push_offset=jnp.zeros(3))


@struct.dataclass
class ForcedDisturbance:
    """A push an evaluation imposes at one agent step (sweeps, the oracle), passed to
    `step`/`advance` next to the action: where `push` is True a push of the env's
    push_ticks starts this step on body id `push_body` with `push_force` (3,) N at
    `push_offset` (3,) m from its CoM, replacing any push in progress (a random push
    cannot start over it; the random draws are made all the same, so the rest of the
    episode's randomness does not depend on the forcing)."""

    push: jax.Array
    push_body: jax.Array
    push_force: jax.Array
    push_offset: jax.Array


@struct.dataclass
class EnvState:
    """One env's episode state between agent steps.

    walker: the controller and physics (controller.WalkerState; its plan is the
      displaced one).
    nominal_plan: the episode's original plan (reference of the displacement's
      saturation and of the reward's r_fs2).
    plan_index: () int32 index of the episode's plan in the env's pool.
    disturbance: the slope and the push in progress.
    curriculum: level and experience (survives the resets).
    residual: the residual observer's memory; residual_flag () bool its flag at the last tick.
    obs_history: (frame_stack x frame size,) the stacked observation, oldest frame first.
    rng: the episode's key, split once per agent step.
    agent_steps: () int32 agent steps of this episode.
    last_step_index: () int32 footstep index at the previous agent step (r_cp's "new step").
    steps_since_push: () int32 agent steps completed since the one a push began in (0
      right after it; PUSH_FREE at the start of an episode and after it, capped there):
      the reward's gate_push_window.
    steps_since_flag: () int32 the same count from the last step in which the residual
      observer flagged on any tick (PUSH_FREE before the first): the residual gate's hold.
    """

    walker: ctl.WalkerState
    nominal_plan: plan_lib.Plan
    plan_index: jax.Array
    disturbance: Disturbance
    curriculum: CurriculumState
    residual: residual_lib.ResidualState
    residual_flag: jax.Array
    obs_history: jax.Array
    rng: jax.Array
    agent_steps: jax.Array
    last_step_index: jax.Array
    steps_since_push: jax.Array
    steps_since_flag: jax.Array


# EnvState.steps_since_push of an episode without a push yet (and its cap)
PUSH_FREE = 1_000_000


__all__ = ["EnvState", "Disturbance", "ForcedDisturbance", "quiet_disturbance", "PUSH_BODY_NAMES",
           "PUSH_FREE"]
