"""The agent's observation (report eq. 5, + eq. 18's L, L_des for approach 4) by name.

The observation is a flat vector (brax and the policy networks want one), but nothing
outside this module should know where a quantity sits in it: `ObsLayout` names every
block, and scripts, tests and the evaluation slice with `layout["com_vel"]` instead of
`obs[..., 6:9]`. `observation_layout(cfg)` is the layout of an env of that config
(`OBS_LAYOUT` the default's: 27 entries, one frame).

Frames are relative to the support foot (its footstep pose in the current plan; its
measured sole position for points): a policy then sees the same numbers wherever on the
floor, and whichever way round, the robot walks.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from flax import struct

from hrp4_mjx.control import geometry
from hrp4_mjx.control import plan as plan_lib
from hrp4_mjx.rl.env_config import EnvConfig

# (name, size) in order: eq. (5)'s blocks
BASE_FIELDS = (
    ("support", 2),  # one-hot [left, right] support foot
    ("swing_remaining", 1),  # normalised remaining single-support time (0 in double support)
    ("com_pos", 3),  # CoM - support sole, support frame, m
    ("com_vel", 3),  # CoM velocity, support frame, m/s
    ("zmp", 3),  # measured ZMP - support sole, support frame, m
    ("vref", 3),  # the plan's reference velocity of the current step (vx, vy, omega)
    ("zmp_ref", 3),  # the IS-MPC's ZMP - support sole, support frame, m
    ("base_angvel", 3),  # base angular velocity, support frame, rad/s
    ("next_footstep", 3),  # the (displaced) next footstep relative to the support footstep
    ("next_footstep_nominal", 3),  # the nominal plan's next footstep, same frame
)
# approach 4 (cfg.observation.angular_momentum_obs): L about the support sole and the nominal L_des
ANG_MOM_FIELDS = (("ang_mom", 3), ("ang_mom_des", 3))
# with a step-timing action (cfg.action.step_timing_bound > 0): the relative change of the
# current and of the next single support, (ss - nominal ss) / nominal ss (0 without a swing)
TIMING_FIELDS = (("step_timing", 2),)
# with cfg.observation.floor_tilt_obs: the horizontal part (x, y) of the unit gravity the
# controller knows, in the support frame (sin of the floor's tilt; 0 on a flat floor)
TILT_FIELDS = (("floor_tilt", 2),)


@dataclasses.dataclass(frozen=True)
class ObsLayout:
    """Named slices of an observation of `frame_stack` frames, oldest first.

    `layout[name]` is the slice of block `name` in the NEWEST frame of the stacked vector
    (what the agent sees now); `layout.slice(name, frame)` selects another frame
    (0 = oldest, -1 = newest); `layout.get(obs, name)` = obs[..., layout[name]].
    """

    fields: tuple = BASE_FIELDS
    frame_stack: int = 1

    @property
    def names(self) -> tuple:
        return tuple(name for name, _ in self.fields)

    @property
    def frame_size(self) -> int:
        """Entries of one frame."""
        return sum(size for _, size in self.fields)

    @property
    def size(self) -> int:
        """Entries of the stacked observation."""
        return self.frame_size * self.frame_stack

    def slice(self, name: str, frame: int = -1) -> slice:
        frame = frame % self.frame_stack
        start = frame * self.frame_size
        for field, size in self.fields:
            if field == name:
                return slice(start, start + size)
            start += size
        raise KeyError(f"no observation block {name!r}; blocks: {list(self.names)}")

    def __getitem__(self, name: str) -> slice:
        return self.slice(name)

    def __contains__(self, name: str) -> bool:
        return name in self.names

    def get(self, obs, name: str, frame: int = -1):
        """Block `name` of (..., size) observations."""
        return obs[..., self.slice(name, frame)]

    def as_dict(self, frame: int = -1) -> dict:
        return {name: self.slice(name, frame) for name in self.names}


def observation_layout(cfg: EnvConfig) -> ObsLayout:
    """The layout of an env of this config (approach 4 adds L, L_des, a step-timing action
    the timing's change, floor_tilt_obs the floor's tilt; frame_stack frames)."""
    fields = (BASE_FIELDS + (ANG_MOM_FIELDS if cfg.observation.angular_momentum_obs else ())
              + (TIMING_FIELDS if cfg.action.step_timing_bound else ())
              + (TILT_FIELDS if cfg.observation.floor_tilt_obs else ()))
    return ObsLayout(fields=fields, frame_stack=cfg.observation.frame_stack)


OBS_LAYOUT = ObsLayout()
OBS_SIZE = OBS_LAYOUT.frame_size  # 27: eq. (5)


@struct.dataclass
class Measurement:
    """What the observation reads from the robot after an agent step (world frame).

    com_pos, com_vel (3,); sole_pos (2, 3) [left, right]; zmp (3,) measured; zmp_ref (3,)
    the IS-MPC's ZMP; base_angvel (3,); ang_mom (3,) about the support sole (zeros
    unless approach 4).
    """

    com_pos: jax.Array
    com_vel: jax.Array
    sole_pos: jax.Array
    zmp: jax.Array
    zmp_ref: jax.Array
    base_angvel: jax.Array
    ang_mom: jax.Array


def measurement_from_ticks(ticks, ang_mom) -> Measurement:
    """The Measurement at the last of an agent step's stacked controller.TickInfo."""
    return Measurement(com_pos=ticks.com_pos[-1], com_vel=ticks.com_vel[-1], sole_pos=ticks.sole_pos[-1],
                       zmp=ticks.zmp_measured[-1], zmp_ref=ticks.zmp_ref[-1],
                       base_angvel=ticks.base_angvel[-1], ang_mom=ang_mom)


def observe(layout: ObsLayout, plan: plan_lib.Plan, nominal_plan: plan_lib.Plan, tick, meas: Measurement,
            step_vrefs, ang_mom_des=None, gravity=None):
    """One frame (layout.frame_size,) of the observation, non-finite entries replaced by 0.

    plan: the walker's (displaced) plan; nominal_plan: the episode's original one; tick:
    the controller's tick; step_vrefs (S, 3): the plan's reference velocity per step
    (the current step's is observed); ang_mom_des (3,): L_des at this tick (approach 4
    layouts only); gravity (3,): the gravity the controller knows, world frame (layouts
    with the floor tilt only).
    """
    timing = plan_lib.step_timing(plan, tick)
    support_pose = plan.pose[timing.index]
    support_xyz = meas.sole_pos[jnp.where(timing.support_left, 0, 1)]
    nxt = jnp.minimum(timing.index + 1, plan.num_steps - 1)
    blocks = {
        "support": jnp.where(timing.support_left, jnp.array([1.0, 0.0]), jnp.array([0.0, 1.0])),
        "swing_remaining": timing.swing_remaining[None],
        "com_pos": geometry.in_frame(support_pose, meas.com_pos - support_xyz),
        "com_vel": geometry.in_frame(support_pose, meas.com_vel),
        "zmp": geometry.in_frame(support_pose, meas.zmp - support_xyz),
        "vref": step_vrefs[timing.index],
        "zmp_ref": geometry.in_frame(support_pose, meas.zmp_ref - support_xyz),
        "base_angvel": geometry.in_frame(support_pose, meas.base_angvel),
        "next_footstep": geometry.rel_pose(support_pose, plan.pose[nxt]),
        "next_footstep_nominal": geometry.rel_pose(support_pose, nominal_plan.pose[nxt]),
    }
    if "ang_mom" in layout:
        blocks["ang_mom"] = meas.ang_mom
        blocks["ang_mom_des"] = ang_mom_des
    if "step_timing" in layout:
        steps = jnp.stack([timing.index, nxt])
        nominal_ss = nominal_plan.ss_ticks[steps].astype(jnp.float32)
        change = (plan.ss_ticks[steps].astype(jnp.float32) - nominal_ss) / jnp.maximum(nominal_ss, 1.0)
        blocks["step_timing"] = change
    if "floor_tilt" in layout:
        down = jnp.asarray(gravity, jnp.float32) / jnp.linalg.norm(gravity)
        blocks["floor_tilt"] = geometry.in_frame(support_pose, down)[:2]
    obs = jnp.concatenate([blocks[name] for name in layout.names])
    return jnp.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)


def push_frame(layout: ObsLayout, history, frame):
    """The stacked observation with `frame` appended and the oldest frame dropped."""
    return jnp.concatenate([history[layout.frame_size:], frame])


def first_stack(layout: ObsLayout, frame):
    """The stacked observation of an episode's first step: its first frame repeated."""
    return jnp.tile(frame, (layout.frame_stack,))


__all__ = ["ObsLayout", "OBS_LAYOUT", "OBS_SIZE", "BASE_FIELDS", "ANG_MOM_FIELDS", "TIMING_FIELDS",
           "TILT_FIELDS", "observation_layout",
           "Measurement", "measurement_from_ticks", "observe", "push_frame", "first_stack"]
