"""Footstep-plan displacement by the RL agent (report section 3, eq. 17; Sim 5).

An agent action ``delta = (dx, dy, dtheta)`` displaces the *remaining* footsteps of the
current plan. Semantics, in the order they are applied by :func:`displace_plan`:

1. **Clip**: each component of the raw action to ``[-action_bound, action_bound]``
   (m for dx, dy; rad for dtheta).
2. **Gate**: multiplied by the hybrid-policy gate ``b in {0, 1}`` (b = 0: the plan comes
   back bit-for-bit unchanged).
3. **Phase scaling**: in single support multiplied by the normalised remaining swing time
   ``StepTiming.swing_remaining`` in (0, 1] (late in the swing the foot can no longer
   follow a big change of its target); in double support not scaled.
4. **Frame**: ``delta`` is in the *current support foot's* frame (x forward along the
   support footstep's yaw, y to its left, theta about z). ``(dx, dy)`` is rotated to the
   world with the yaw of footstep ``timing.index`` of the *current* (already displaced)
   plan -- the footstep the robot stands on, so the frame is the one the agent observes;
   ``dtheta`` adds to yaw.
5. **Which footsteps**: from the *next* footstep on (:func:`first_displaced_index`):
   in single support of step j (standing on footstep j, swing foot flying to j+1) the
   first displaced is j+1; in double support of step j (both feet down on j and j+1) it
   is j+2 ("one later in double support"); step 0 (initial double support) gives 2.
6. **Geometric scaling (eq. 17)**: footstep ``first + m`` gets ``xi**m * delta`` for
   ``m = 0, 1, ...`` up to the last real footstep ``num_steps - 1`` (``0**0 = 1``).
   xi = 0 is approach 1 (next footstep only), xi = 1 approach 2 (whole rest of the plan),
   0 < xi < 1 approach 3; xi is a traced scalar (approach 3b learns it).
7. **Cumulative saturation**: each displaced footstep's total displacement from its
   *nominal* pose (the original, never-displaced plan) is clipped per axis to
   ``|x|, |y| <= saturation_xy`` in the **world** frame and ``|yaw| <= saturation_yaw``.
   World frame because the limit is a property of each footstep that must not depend on
   which foot the robot happens to stand on when the agent acts (support frames change
   every step, so a support-frame box would move under already-accumulated
   displacements); a per-axis clip is also the seed implementation's "maximum
   displacement of each footstep". Footsteps that are not touched this call are not
   re-clipped (so the rounding of a past footstep is never changed).
8. **Anti-collision (Sim 5, only if ``cfg.action.anti_collision``)**: after saturation, the
   first displaced footstep ``k`` (the one the swing foot is going to, or will go to
   next) must not lie strictly inside the box ``|x_rel| < collision_box_x,
   |y_rel| < collision_box_y`` around footstep ``k - 1`` (the support footstep of the
   step in which ``k`` is landed), in footstep ``k - 1``'s frame. A footstep inside the
   box is **projected** onto the box's lateral boundary (``y_rel = +collision_box_y`` for
   a left foot, ``-collision_box_y`` for a right foot, by ``plan.support_left[k]``; x_rel
   and yaw kept), not dropped: the report says the displacement "is prevented", but a
   projection keeps the harmless part of the action and is continuous. A footstep
   outside the box is untouched. The projection has priority over saturation (collision
   safety is the hard constraint), so it may leave footstep ``k``'s cumulative
   displacement beyond ``saturation_xy``: e.g. when the support footstep was itself
   displaced towards it, or when ``k`` had crossed to the wrong side inside the box.
   Only footstep ``k`` is projected; later footsteps are not. A footstep crossed
   *beyond* the box (outside it, on the wrong side) is left alone, as specified.

The step-timing action (``cfg.action.step_timing_bound > 0``; not in the report, whose
conclusion names fixed timings as a limit) is applied by :func:`retime_plan`, after the
displacement: an entry ``u`` in [-1, 1] sets the single support of the next swing not yet
begun (step ``timing.index + 1``) to its nominal length + ``round(u x bound)`` ticks, and
shifts the later steps. It is an absolute setting, not an increment: each agent step may
set it again until that swing begins, and the zero action keeps the nominal timing. With
a gate of 0 the timing is left as it is.

Never changed by :func:`displace_plan`: padding slots (``>= num_steps``), footsteps
before the first displaced one, support feet and all timing (``ss_ticks``, ``ds_ticks``,
``start_tick``, ``num_steps``). When the first displaced index is past the last footstep (the final
double support) nothing is displaced.

All functions are pure JAX (jittable, vmappable); ``cfg`` is static (hashable).
"""

from __future__ import annotations

import jax.numpy as jnp
from flax import struct

from hrp4_mjx.control import geometry
from hrp4_mjx.control.plan import Plan, StepTiming, retime_next_swing
from hrp4_mjx.rl.env_config import EnvConfig


@struct.dataclass
class DisplacementInfo:
    """What one :func:`displace_plan` call did (for logging; all leaves are arrays).

    Attributes:
      first_index: () int32 first displaced footstep k (may be >= num_steps: none).
      delta_support: (3,) float32 effective displacement of footstep k before saturation
        [dx m, dy m, dtheta rad] in the support-foot frame (clipped, gated, phase-scaled).
      delta_world: (3,) float32 the same in the world frame [dx m, dy m, dyaw rad].
      applied_first: (3,) float32 change of footstep k's world pose actually applied
        (after saturation and anti-collision); zeros when nothing is displaced.
      cumulative_first: (3,) float32 footstep k's total displacement from its nominal pose
        after this call (world frame); zeros when nothing is displaced.
      saturated: () bool, the cumulative clip changed some displaced footstep.
      collision_projected: () bool, footstep k was projected out of the anti-collision box.
    """

    first_index: jnp.ndarray
    delta_support: jnp.ndarray
    delta_world: jnp.ndarray
    applied_first: jnp.ndarray
    cumulative_first: jnp.ndarray
    saturated: jnp.ndarray
    collision_projected: jnp.ndarray


def first_displaced_index(timing: StepTiming):
    """() int32 first footstep an action displaces: ``index + 1`` in single support,
    ``index + 2`` in double support (step 0, the initial double support, gives 2)."""
    return (timing.index + jnp.where(timing.single_support, 1, 2)).astype(jnp.int32)


def map_xi(raw, cfg: EnvConfig):
    """Learned scaling factor (approach 3b) from a policy output.

    ``xi = xi_min + (xi_max - xi_min) * (clip(raw, -1, 1) + 1) / 2``: an affine map of
    [-1, 1] onto [xi_min, xi_max]; an unbounded (Gaussian) sample is clipped first, as
    the seed's SB3 action-space clipping does.

    Args:
      raw: () or (...) float policy output.
      cfg: EnvConfig (cfg.action.xi_min, xi_max).

    Returns:
      float32 xi of raw's shape, in [xi_min, xi_max].
    """
    u = 0.5 * (jnp.clip(jnp.asarray(raw, jnp.float32), -1.0, 1.0) + 1.0)
    return (cfg.action.xi_min + (cfg.action.xi_max - cfg.action.xi_min) * u).astype(jnp.float32)


def displace_plan(plan: Plan, nominal: Plan, timing: StepTiming, delta, xi, gate,
                  cfg: EnvConfig):
    """Apply one agent action to the footstep plan (see the module docstring).

    Args:
      plan: current Plan (already holds the displacements of earlier actions).
      nominal: the original Plan of the episode (same slots/timing), reference of the
        cumulative saturation.
      timing: StepTiming of the current tick in ``plan`` (timing never changes, so
        ``step_timing(plan, t) == step_timing(nominal, t)``).
      delta: (3,) raw action [dx m, dy m, dtheta rad] in the support-foot frame.
      xi: () geometric scaling factor in [0, 1] (not clipped here; use :func:`map_xi`).
      gate: () hybrid-policy gate in {0, 1} (bool or number; 1 for non-gated policies).
      cfg: static EnvConfig (its action sub-config: action_bound, saturation_*,
        anti_collision, collision_box_*).

    Returns:
      (Plan, DisplacementInfo). The Plan differs from ``plan`` only in ``pose`` rows
      ``first .. num_steps - 1``.
    """
    pose = plan.pose
    s = pose.shape[0]
    n = plan.num_steps
    j = jnp.arange(s, dtype=jnp.int32)
    first = first_displaced_index(timing)

    # 1-3: clip, gate, phase scaling.
    d = jnp.clip(jnp.asarray(delta, jnp.float32), -cfg.action.action_bound, cfg.action.action_bound)
    phase = jnp.where(timing.single_support, timing.swing_remaining, 1.0)
    d = d * (jnp.asarray(gate, jnp.float32) * phase)

    # 4: support frame -> world.
    support_yaw = pose[timing.index, 2]
    d_world = jnp.concatenate([geometry.rotate_xy(support_yaw, d[:2]), d[2:]])

    # 5-6: weights xi**m on footsteps first + m (m >= 0) up to n - 1. A cumulative
    # product rather than jnp.power: 0**0 = 1 falls out, it is exact for xi in {0, 1}
    # and its gradient in xi has no 0 * inf at xi = 0.
    xi = jnp.asarray(xi, jnp.float32)
    powers = jnp.cumprod(jnp.where(j == 0, 1.0, xi))  # powers[m] = xi**m
    m = jnp.clip(j - first, 0, s - 1)
    moved = (j >= first) & (j < n)
    w = jnp.where(moved, powers[m], 0.0)
    new = pose + w[:, None] * d_world[None, :]

    # 7: cumulative saturation about the nominal poses (world x, y; yaw). Rows are only
    # rewritten where the clip is active, so an unclipped row keeps plan + disp exactly
    # (gate 0 returns the plan bit-for-bit).
    ac = cfg.action
    limit = jnp.array([ac.saturation_xy, ac.saturation_xy, ac.saturation_yaw], jnp.float32)
    cum = new - nominal.pose
    cum_clipped = jnp.clip(cum, -limit, limit)
    clip_active = moved[:, None] & (cum != cum_clipped)
    new = jnp.where(clip_active, nominal.pose + cum_clipped, new)
    saturated = jnp.any(clip_active)

    # 8: anti-collision box around footstep k - 1 for the first displaced footstep k.
    k = jnp.minimum(first, s - 1)
    has_first = first < n
    projected = jnp.bool_(False)
    if ac.anti_collision:  # static config flag
        anchor = new[k - 1]  # k >= 1 always; footstep k - 1 is never moved by this call
        rel = geometry.rotate_xy(-anchor[2], new[k, :2] - anchor[:2])
        inside = (jnp.abs(rel[0]) < ac.collision_box_x) & (jnp.abs(rel[1]) < ac.collision_box_y)
        projected = has_first & inside
        side = jnp.where(plan.support_left[k], ac.collision_box_y, -ac.collision_box_y)
        xy_proj = anchor[:2] + geometry.rotate_xy(anchor[2], jnp.stack([rel[0], side]))
        new = new.at[k, :2].set(jnp.where(projected, xy_proj, new[k, :2]))

    zeros3 = jnp.zeros(3, jnp.float32)
    info = DisplacementInfo(
        first_index=first,
        delta_support=d,
        delta_world=d_world,
        applied_first=jnp.where(has_first, new[k] - pose[k], zeros3),
        cumulative_first=jnp.where(has_first, new[k] - nominal.pose[k], zeros3),
        saturated=saturated,
        collision_projected=projected,
    )
    return plan.replace(pose=new.astype(pose.dtype)), info


def retime_plan(plan: Plan, nominal: Plan, timing: StepTiming, u, gate, cfg: EnvConfig) -> Plan:
    """Apply the step-timing action (see the module docstring).

    Args:
      plan: current Plan; nominal: the episode's original Plan (its ss_ticks are the
        nominal lengths); timing: StepTiming of the current tick in ``plan``.
      u: () raw timing entry (clipped to [-1, 1] here).
      gate: () hybrid-policy gate in {0, 1}; 0 leaves the plan unchanged.
      cfg: static EnvConfig (cfg.action.step_timing_bound, ticks).

    Returns:
      Plan: step ``timing.index + 1``'s single support = nominal + round(clip(u) x bound)
      ticks, later steps shifted (plan.retime_next_swing); ``plan`` itself when the bound
      is 0 (static) or the gate is closed.
    """
    bound = cfg.action.step_timing_bound
    if not bound:  # static: no timing action
        return plan
    s = plan.ss_ticks.shape[0]
    nxt = jnp.minimum(timing.index + 1, s - 1)
    change = jnp.round(jnp.clip(jnp.asarray(u, jnp.float32), -1.0, 1.0) * bound).astype(jnp.int32)
    ss = jnp.where(jnp.asarray(gate) > 0, nominal.ss_ticks[nxt] + change, plan.ss_ticks[nxt])
    return retime_next_swing(plan, timing, ss)
