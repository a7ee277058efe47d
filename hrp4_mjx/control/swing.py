"""Swing-foot trajectories: desired sole poses/twists/accelerations from the plan.

Mirrors the reference IS-MPC foot trajectory generator:

* step 0 (initial double support): both soles at their *initial* poses, at rest;
* single support of step j (1 <= j <= n-2): the support sole rests on footstep j; the
  swing sole goes from footstep j-1 to footstep j+1 along a cubic in x, y, yaw
  (p0 + (p1 - p0) (A t^3 + B t^2), A = -2/T^3, B = 3/T^2: zero velocity at both ends) and
  a quartic in z (16 hs s^2 (1 - s)^2, s = t/T: z = 0 at both ends, hs at mid-swing, zero
  vertical velocity at both ends); t is the time in the step and T the single-support
  length, both in ticks; derivatives are divided by dt (dt^2) to be SI;
* double support of step j >= 1: support sole on footstep j, the other on footstep j+1
  (on footstep n-2 in the final, open-ended double support of step n-1), at rest.

Accelerations are discontinuous at lift-off/touch-down (the cubic's are +-6 (p1-p0)/T^2),
as in the reference; positions and velocities are continuous. Planned footsteps lie on a
flat floor at z = 0; the initial poses keep their own z.
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from hrp4_mjx.control.config import ControllerConfig
from hrp4_mjx.control.plan import Plan, step_timing


@struct.dataclass
class FootTargets:
    """Desired sole motion; axis 0 is [left, right].

    Attributes:
      pos: (2, 3) float32 world sole position, m.
      yaw: (2,) float32 sole yaw, rad (unwrapped, continuous along the plan).
      lin_vel: (2, 3) float32 m/s.
      yaw_rate: (2,) float32 rad/s.
      lin_acc: (2, 3) float32 m/s^2.
      yaw_acc: (2,) float32 rad/s^2.
    """

    pos: jnp.ndarray
    yaw: jnp.ndarray
    lin_vel: jnp.ndarray
    yaw_rate: jnp.ndarray
    lin_acc: jnp.ndarray
    yaw_acc: jnp.ndarray


def swing_profile(start, target, t, ss_ticks, step_height, dt_s):
    """Swing trajectory between two footsteps.

    Args:
      start, target: (3,) footstep [x m, y m, yaw rad] (z = 0 at both).
      t: () time in the single support, ticks (int or float; float allows derivatives).
      ss_ticks: () single-support length T, ticks (> 0).
      step_height: swing apex height hs, m.
      dt_s: tick length, s.

    Returns:
      (pos (3,) [x, y, z] m, yaw (), lin_vel (3,) m/s, yaw_rate () rad/s,
       lin_acc (3,) m/s^2, yaw_acc () rad/s^2).
    """
    t = jnp.asarray(t, jnp.float32)
    big_t = jnp.asarray(ss_ticks, jnp.float32)
    a = -2.0 / big_t**3
    b = 3.0 / big_t**2
    s_pos = a * t**3 + b * t**2
    s_vel = (3.0 * a * t**2 + 2.0 * b * t) / dt_s
    s_acc = (6.0 * a * t + 2.0 * b) / dt_s**2
    delta = target - start  # (3,) [dx, dy, dyaw]
    a4 = 16.0 * step_height / big_t**4
    b4 = -32.0 * step_height / big_t**3
    c4 = 16.0 * step_height / big_t**2
    z = a4 * t**4 + b4 * t**3 + c4 * t**2
    z_vel = (4.0 * a4 * t**3 + 3.0 * b4 * t**2 + 2.0 * c4 * t) / dt_s
    z_acc = (12.0 * a4 * t**2 + 6.0 * b4 * t + 2.0 * c4) / dt_s**2
    xy = start[:2] + delta[:2] * s_pos
    pos = jnp.concatenate([xy, z[None]])
    vel = jnp.concatenate([delta[:2] * s_vel, z_vel[None]])
    acc = jnp.concatenate([delta[:2] * s_acc, z_acc[None]])
    return (pos, start[2] + delta[2] * s_pos, vel, delta[2] * s_vel, acc,
            delta[2] * s_acc)


def foot_targets(plan: Plan, tick, init_pos, init_yaw, cfg: ControllerConfig) -> FootTargets:
    """Desired sole motion at a control tick.

    Args:
      plan: Plan.
      tick: () int32 control tick.
      init_pos: (2, 3) initial world sole positions [left, right], m (their z is kept
        during step 0; planned footsteps have z = 0).
      init_yaw: (2,) initial sole yaws [left, right], rad.
      cfg: static config (step_height, dt_s).

    Returns:
      FootTargets (index 0 = left, 1 = right).
    """
    timing = step_timing(plan, tick)
    j, n = timing.index, plan.num_steps
    prev_fs = plan.pose[jnp.maximum(j - 1, 0)]
    next_fs = plan.pose[jnp.minimum(j + 1, n - 1)]
    support_fs = plan.pose[j]
    # Final open-ended double support: the other foot stays where it landed (n-2).
    other_fs = jnp.where(j == n - 1, prev_fs, next_fs)

    zero3 = jnp.zeros(3, jnp.float32)
    zero = jnp.zeros((), jnp.float32)

    def rest(fs):
        return (jnp.concatenate([fs[:2], zero[None]]), fs[2], zero3, zero, zero3, zero)

    sw = swing_profile(prev_fs, next_fs, timing.time_in_step,
                       jnp.maximum(plan.ss_ticks[j], 1), cfg.step_height, cfg.dt_s)
    moving = [jnp.where(timing.single_support, s, r) for s, r in zip(sw, rest(other_fs), strict=True)]
    sup = rest(support_fs)
    left_sup = timing.support_left
    # (left, right) from (support, moving) by the support side.
    fields = [jnp.stack([jnp.where(left_sup, s, m), jnp.where(left_sup, m, s)])
              for s, m in zip(sup, moving, strict=True)]

    init_pos = jnp.asarray(init_pos, jnp.float32)
    init_yaw = jnp.asarray(init_yaw, jnp.float32)
    initial = (init_pos, init_yaw, jnp.zeros((2, 3)), jnp.zeros(2), jnp.zeros((2, 3)),
               jnp.zeros(2))
    first = j == 0
    pos, yaw, vel, yaw_rate, acc, yaw_acc = [
        jnp.where(first, i, f).astype(jnp.float32) for i, f in zip(initial, fields, strict=True)]
    return FootTargets(pos=pos, yaw=yaw, lin_vel=vel, yaw_rate=yaw_rate, lin_acc=acc,
                       yaw_acc=yaw_acc)
