"""Footstep plan as fixed-size arrays: unicycle planner, timing, moving ZMP constraint.

A plan is ``S = cfg.plan_capacity`` footstep slots (static) of which the first
``num_steps`` (traced) are real. Footstep ``j`` is the pose the *support* foot of step
``j`` stands on. Conventions mirror the reference IS-MPC footstep planner:

* the unicycle starts at the midpoint of the initial feet (x, y), yaw = their mean;
* step 0 is an initial double support of ``cfg.first_step_ticks`` ticks (``ss = 0``;
  default ``2 * (ss + ds)``, the reference's) in which
  both feet stay at their *initial* poses; its "support foot" is the first swing foot
  (right by default), so the right foot swings first, from footstep 0 to footstep 2;
* the unicycle moves only from step 2 on: for ``j > 1`` it is integrated over the
  step's nominal ``ss + ds`` ticks (per tick: yaw first, then position) *before* the
  footstep is placed at ±``lateral_offset`` to its left (support left) / right;
* support feet alternate every step.

End of plan (the reference has none): the last footstep ``n - 1`` has ``ss = 0`` and an
open-ended double support (``ds_ticks = OPEN_ENDED_TICKS``), so the last swing happens in
step ``n - 2`` (landing on footstep ``n - 1``) and the robot then stands forever in
double support on footsteps ``n - 2`` and ``n - 1``. Its *pose* still uses the nominal
``ss + ds`` unicycle integration, so footstep poses equal the reference's exactly.
Padding slots (``j >= num_steps``) are copies of the last footstep (same pose, support
foot, start tick and open-ended timing); timing clamps the step index to ``n - 1`` so
they are never reached.

All functions are pure JAX (jittable, vmappable) except :func:`build_plan`, the
Python-level front door that validates its input (:func:`check_plan_rows`: names, shapes,
finite values, and the speed bounds ``MAX_PLAN_SPEED_MPS`` / ``MAX_PLAN_YAW_RATE_RPS``).
"""

from __future__ import annotations

import math
from typing import Sequence, Union

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from hrp4_mjx.control.config import ControllerConfig

# Double-support length stored for the last footstep (and padding): "never ends".
# 2**30 ticks (~124 days at 100 Hz) leaves start_tick + ss + ds far from int32 overflow.
OPEN_ENDED_TICKS = 2**30

# Per-footstep unicycle velocity references (vx m/s, vy m/s, omega rad/s); vy > 0 is to
# the robot's left. Note that, as in the reference, the references of steps 0 and 1 are
# never integrated (the unicycle only moves from step 2 on).
_REFERENCE = [(0.1, 0.0, 0.2)] * 5 + [(0.1, 0.0, -0.1)] * 10 + [(0.1, 0.0, 0.0)] * 10
NAMED_PLANS: dict[str, list[tuple[float, float, float]]] = {
    "reference": _REFERENCE,
    "straight": [(0.1, 0.0, 0.0)] * 15 + [(0.0, 0.0, 0.0)] * 5,  # report Sim 1
    "spot": [(0.0, 0.0, 0.0)] * 10,  # Sim 2
    "forward": [(0.1, 0.0, 0.0)] * 15,
    "backward": [(-0.1, 0.0, 0.0)] * 15,
    "left_right": [(0.0, 0.1, 0.0)] * 15 + [(0.0, -0.1, 0.0)] * 15,
    "right_left": [(0.0, -0.1, 0.0)] * 15 + [(0.0, 0.1, 0.0)] * 15,
    # changes of walking direction for training, neither of them Sim 4's (forward, then to
    # the left): forward then to the right (its mirror image), and to the left then forward
    # (its reverse order)
    "forward_right": [(0.1, 0.0, 0.0)] * 15 + [(0.0, -0.1, 0.0)] * 15,
    "left_forward": [(0.0, 0.1, 0.0)] * 15 + [(0.1, 0.0, 0.0)] * 15,
    "validation": [(0.15, 0.0, 0.0)] * 15 + [(0.0, 0.1, 0.0)] * 15,  # Sim 4; not for training
    "diagonal": [(0.12, 0.05, 0.0)] * 20,  # not for training
    "sine": _REFERENCE + [(0.0, 0.0, 0.0)] * 10,  # not for training
}


@struct.dataclass
class Plan:
    """A footstep plan of ``S`` slots (``S = cfg.plan_capacity``, static).

    Attributes:
      pose: (S, 3) float32 footstep [x m, y m, yaw rad] in the world (z = 0, flat floor).
        Yaw is the unwrapped unicycle heading (continuous from step to step).
      support_left: (S,) bool, True if the support foot of step j is the left foot.
      ss_ticks: (S,) int32 single-support ticks of step j (0 for step 0 and for j >= n-1).
      ds_ticks: (S,) int32 double-support ticks of step j (cfg.first_step_ticks for step 0,
        ``OPEN_ENDED_TICKS`` for j >= n-1).
      start_tick: (S,) int32 first tick of step j (j >= n-1: the last step's start).
      num_steps: () int32 number of real footsteps n (1 <= n <= S).
    """

    pose: jnp.ndarray
    support_left: jnp.ndarray
    ss_ticks: jnp.ndarray
    ds_ticks: jnp.ndarray
    start_tick: jnp.ndarray
    num_steps: jnp.ndarray


@struct.dataclass
class StepTiming:
    """Where a tick falls in the plan (all scalars).

    Attributes:
      index: () int32 step index j in [0, n-1].
      time_in_step: () int32 ticks since the start of step j.
      single_support: () bool, True during the single support of step j.
      swing_remaining: () float32 normalised remaining single-support time
        (ss_j - time_in_step) / ss_j in (0, 1] during single support, 0 in double support.
      support_left: () bool, support foot of step j.
    """

    index: jnp.ndarray
    time_in_step: jnp.ndarray
    single_support: jnp.ndarray
    swing_remaining: jnp.ndarray
    support_left: jnp.ndarray


def _mean_yaw(yaw_a, yaw_b):
    """Mean of two yaws (rad). Equals (a + b) / 2 when |b - a| < pi (the reference's
    arithmetic mean); beyond that it takes the short way round instead of pointing the
    unicycle backwards."""
    d = yaw_b - yaw_a
    d = d - 2.0 * jnp.pi * jnp.round(d / (2.0 * jnp.pi))  # exactly d when |d| < pi
    return yaw_a + 0.5 * d


def make_plan(vrefs, num_steps, init_left, init_right, cfg: ControllerConfig) -> Plan:
    """Unicycle footstep planner (pure JAX).

    Args:
      vrefs: (S, 3) per-footstep velocity reference [vx m/s, vy m/s, omega rad/s] in the
        unicycle frame; rows >= num_steps are ignored (may hold anything finite or not).
      num_steps: int or () int32 number of footsteps n; clamped to [1, S].
      init_left, init_right: (3,) initial sole poses [x m, y m, yaw rad].
      cfg: static config (ss_ticks, ds_ticks, dt_s, lateral_offset, first_swing_left,
        plan_capacity).

    Returns:
      Plan. The per-tick unicycle integration of each step is done in closed form
      (sum of rotations over a constant-omega arc), which is exact to float32 rounding.
    """
    s = cfg.plan_capacity
    vrefs = jnp.asarray(vrefs, jnp.float32)
    if vrefs.shape != (s, 3):
        raise ValueError(f"vrefs must have shape ({s}, 3), got {vrefs.shape}")
    n = jnp.clip(jnp.asarray(num_steps, jnp.int32), 1, s)
    init_left = jnp.asarray(init_left, jnp.float32)
    init_right = jnp.asarray(init_right, jnp.float32)
    dt = cfg.dt_s

    j = jnp.arange(s, dtype=jnp.int32)
    # Zero the padding so garbage there can't leak into cumulative sums.
    vrefs = jnp.where((j < n)[:, None], vrefs, 0.0)
    moves = j > 1  # the reference integrates the unicycle only from step 2 on
    k = float(cfg.ss_ticks + cfg.ds_ticks)  # nominal ticks of every integrated step

    # Heading after step j: theta_j = theta_0 + sum_{i<=j, i>1} K * omega_i * dt.
    a = jnp.where(moves, vrefs[:, 2] * dt, 0.0)  # yaw increment per tick
    theta0 = _mean_yaw(init_left[2], init_right[2])
    theta = theta0 + jnp.cumsum(k * a)
    theta_prev = jnp.concatenate([theta0[None], theta[:-1]])
    # Per tick i = 1..K: pos += dt * R(theta_prev + i a) v. Sum over the arc:
    # sum_i R(theta_prev + i a) = D * R(theta_prev + (K + 1) a / 2), D = sin(K a/2)/sin(a/2).
    half = 0.5 * a
    # D -> K as a -> 0 (relative error (K^2 - 1) half^2 / 6 < 1e-20 below the cut); the cut
    # also keeps a denormal half (flushed to zero on GPU) out of the division.
    straight = jnp.abs(half) < 1e-12
    d = jnp.where(straight, k, jnp.sin(k * half) / jnp.where(straight, 1.0, jnp.sin(half)))
    phi = theta_prev + (k + 1.0) * half
    c, sn = jnp.cos(phi), jnp.sin(phi)
    vx, vy = vrefs[:, 0], vrefs[:, 1]
    step = jnp.where(moves[:, None], (dt * d)[:, None] * jnp.stack(
        [c * vx - sn * vy, sn * vx + c * vy], axis=-1), 0.0)
    centre0 = 0.5 * (init_left[:2] + init_right[:2])
    unicycle = centre0 + jnp.cumsum(step, axis=0)  # (S, 2)

    support_left = jnp.logical_xor(jnp.bool_(cfg.first_swing_left), (j % 2) == 1)
    offset = jnp.where(support_left, cfg.lateral_offset, -cfg.lateral_offset)
    xy = unicycle + offset[:, None] * jnp.stack([-jnp.sin(theta), jnp.cos(theta)], axis=-1)
    pose = jnp.concatenate([xy, theta[:, None]], axis=-1)

    # Timing. Steps >= n-1 are the open-ended final double support (and its copies).
    last = j >= n - 1
    ss = jnp.where((j == 0) | last, 0, cfg.ss_ticks).astype(jnp.int32)
    ds = jnp.where(j == 0, cfg.first_step_ticks, cfg.ds_ticks)
    ds = jnp.where(last, OPEN_ENDED_TICKS, ds).astype(jnp.int32)
    length = jnp.where(last, 0, ss + ds)  # so every slot >= n-1 starts where n-1 does
    start = (jnp.cumsum(length) - length).astype(jnp.int32)

    # Padding repeats the last footstep.
    src = jnp.minimum(j, n - 1)
    return Plan(pose=pose[src].astype(jnp.float32), support_left=support_left[src],
                ss_ticks=ss, ds_ticks=ds, start_tick=start, num_steps=n)


PlanSpec = Union[str, Sequence[Sequence[float]], np.ndarray]

# Bounds on a user plan's velocity references, generous for a humanoid (the named plans
# stay within 0.15 m/s and 0.2 rad/s; at the nominal 1 s per step, 1 m/s is a 1 m step):
# |(vx, vy)| <= MAX_PLAN_SPEED_MPS and |omega| <= MAX_PLAN_YAW_RATE_RPS. Beyond them the
# planner would place footsteps the robot cannot reach; build_plan rejects such a plan.
MAX_PLAN_SPEED_MPS = 1.0
MAX_PLAN_YAW_RATE_RPS = 2.0


def _check_pose(name, value):
    arr = np.asarray(value, dtype=np.float64)
    if arr.shape != (3,):
        raise ValueError(f"{name} must be an [x, y, yaw] triple, got {value!r}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return arr


def check_plan_rows(spec: PlanSpec) -> list:
    """The (vx, vy, omega) rows of a plan spec, validated (no capacity check: that needs
    the controller's config; build_plan does it). Cheap: plain Python, nothing compiled.

    Raises:
      ValueError naming the offending value: unknown name, empty plan, a row that is not
      a triple of numbers, a non-finite value, |(vx, vy)| > MAX_PLAN_SPEED_MPS or
      |omega| > MAX_PLAN_YAW_RATE_RPS.
    """
    if isinstance(spec, str):
        if spec not in NAMED_PLANS:
            raise ValueError(f"unknown plan name {spec!r}; known: {sorted(NAMED_PLANS)}")
        rows = NAMED_PLANS[spec]
    else:
        rows = list(spec)
    if len(rows) == 0:
        raise ValueError(f"plan is empty ({spec!r}): need at least one footstep")
    checked = []
    for i, row in enumerate(rows):
        try:
            vals = [float(v) for v in row]
        except (TypeError, ValueError):
            raise ValueError(f"footstep {i}: {row!r} is not a (vx, vy, omega) triple "
                             "of numbers") from None
        if len(vals) != 3:
            raise ValueError(f"footstep {i}: {row!r} is not a (vx, vy, omega) triple "
                             f"(has {len(vals)} values)")
        if not all(math.isfinite(v) for v in vals):
            raise ValueError(f"footstep {i}: {row!r} has a non-finite value")
        vx, vy, omega = vals
        if math.hypot(vx, vy) > MAX_PLAN_SPEED_MPS:
            raise ValueError(f"footstep {i}: {row!r}: speed |(vx, vy)| = {math.hypot(vx, vy):g} m/s "
                             f"exceeds {MAX_PLAN_SPEED_MPS:g} m/s")
        if abs(omega) > MAX_PLAN_YAW_RATE_RPS:
            raise ValueError(f"footstep {i}: {row!r}: yaw rate |omega| = {abs(omega):g} rad/s "
                             f"exceeds {MAX_PLAN_YAW_RATE_RPS:g} rad/s")
        checked.append(tuple(vals))
    return checked


def build_plan(spec: PlanSpec, init_left, init_right, cfg: ControllerConfig) -> Plan:
    """Validate a plan spec and build it (Python-level; not jittable).

    Args:
      spec: a name in ``NAMED_PLANS`` or a sequence of (vx m/s, vy m/s, omega rad/s)
        triples, one per footstep (an (n, 3) array works too).
      init_left, init_right: (3,) initial sole poses [x m, y m, yaw rad].
      cfg: static config.

    Raises:
      ValueError: unknown name, empty plan, a row that is not a triple of numbers, a
        non-finite value, a speed or yaw rate beyond the bounds above, more steps than
        ``cfg.plan_capacity``, or a bad initial pose. The message names the offending value.
    """
    rows = check_plan_rows(spec)
    if len(rows) > cfg.plan_capacity:
        raise ValueError(f"plan has {len(rows)} footsteps, more than "
                         f"cfg.plan_capacity = {cfg.plan_capacity}")
    vrefs = np.zeros((cfg.plan_capacity, 3), np.float64)
    vrefs[:len(rows)] = rows
    init_left = _check_pose("init_left", init_left)
    init_right = _check_pose("init_right", init_right)
    return make_plan(jnp.asarray(vrefs, jnp.float32), len(rows), init_left, init_right, cfg)


def step_timing(plan: Plan, tick) -> StepTiming:
    """Step index and phase at a control tick.

    Args:
      plan: Plan.
      tick: () int32 control tick (0 = start of the plan). Any tick at or after
        ``plan_end_tick(plan)`` is in the final, open-ended double support.

    Returns:
      StepTiming. The index is the first j whose end tick (start + ss + ds) is > tick,
      clamped to [0, n-1]; single support iff time_in_step < ss_j.
    """
    tick = jnp.asarray(tick, jnp.int32)
    end = plan.start_tick + plan.ss_ticks + plan.ds_ticks
    idx = jnp.sum(end <= tick).astype(jnp.int32)  # ends are non-decreasing
    idx = jnp.clip(idx, 0, plan.num_steps - 1)
    tis = tick - plan.start_tick[idx]
    ss = plan.ss_ticks[idx]
    single = (tis >= 0) & (tis < ss)
    remaining = jnp.where(single, (ss - tis).astype(jnp.float32)
                          / jnp.maximum(ss, 1).astype(jnp.float32), 0.0)
    return StepTiming(index=idx, time_in_step=tis, single_support=single,
                      swing_remaining=remaining.astype(jnp.float32),
                      support_left=plan.support_left[idx])


def retime_next_swing(plan: Plan, timing: StepTiming, ss_ticks) -> Plan:
    """The plan with the single support of step ``timing.index + 1`` set to ``ss_ticks``.

    Step ``index + 1`` has not begun at the tick ``timing`` describes (the index is the
    step whose end lies ahead), so neither its swing nor its ZMP ramp is under way: the
    change moves no reference that is being tracked, unlike a change of the current
    swing's length (the swing profile is a function of t / T). Every later step (and the
    padding, which copies the last one) starts ``ss_ticks - old`` ticks later; footstep
    poses, supports and double supports are unchanged. When step ``index + 1`` is the last
    footstep (no swing: ss = 0) or beyond, the plan comes back unchanged.

    Args:
      plan: Plan.
      timing: StepTiming of the current tick in ``plan``.
      ss_ticks: () int new single-support length, ticks (clamped to >= 1).

    Returns:
      Plan differing from ``plan`` at most in ``ss_ticks[index + 1]`` and ``start_tick[k]``
      for k > index + 1.
    """
    s = plan.ss_ticks.shape[0]
    j = jnp.arange(s, dtype=jnp.int32)
    nxt = timing.index + 1
    swings = nxt < plan.num_steps - 1  # step n - 1 (the final double support) has none
    old = plan.ss_ticks[jnp.minimum(nxt, s - 1)]
    new = jnp.where(swings, jnp.maximum(jnp.asarray(ss_ticks, jnp.int32), 1), old)
    shift = (new - old).astype(jnp.int32)
    return plan.replace(ss_ticks=jnp.where(j == nxt, new, plan.ss_ticks).astype(jnp.int32),
                        start_tick=(plan.start_tick + jnp.where(j > nxt, shift, 0)).astype(jnp.int32))


def plan_end_tick(plan: Plan):
    """() int32 start tick of the last footstep: from then on the robot only stands in
    double support on footsteps n-2 and n-1 (its swings are all done)."""
    return plan.start_tick[plan.num_steps - 1]


def zmp_centres(plan: Plan, tick, init_left, init_right, horizon: int):
    """Moving ZMP constraint centre over the MPC preview.

    The centre is the support footstep's position, ramping linearly over each step's
    double support to the next centre: c_0 = midpoint of the initial feet, c_j =
    footstep j for 1 <= j <= n-2, c_{n-1} = midpoint of footsteps n-2 and n-1 (the final
    ZMP rests between the feet; for n = 1 it stays at c_0). This equals the reference's
    c_0 + sum_j clip((t - ds_start_j) / ds_j, 0, 1) (c_{j+1} - c_j) because the double
    supports do not overlap, but is evaluated per tick from the active step only, so the
    centre is exact (no telescoping round-off).

    Args:
      plan: Plan.
      tick: () int32 current tick t; the centres are for ticks t, t+1, ..., t+horizon-1.
      init_left, init_right: (3,) initial sole poses [x, y, yaw] (only x, y are used).
      horizon: static int N.

    Returns:
      (2, horizon) float32 centre [x; y] rows, m.
    """
    n = plan.num_steps
    s = plan.pose.shape[0]
    j = jnp.arange(s)
    xy = plan.pose[:, :2]
    mid0 = 0.5 * (jnp.asarray(init_left, jnp.float32)[:2]
                  + jnp.asarray(init_right, jnp.float32)[:2])
    mid_end = 0.5 * (xy[jnp.maximum(n - 2, 0)] + xy[n - 1])
    centre = jnp.where((j == n - 1)[:, None] & (n > 1), mid_end, xy)
    centre = jnp.where((j == 0)[:, None], mid0, centre)
    centre = jnp.where((j >= n)[:, None], centre[n - 1], centre)  # nothing moves beyond

    ticks = jnp.asarray(tick, jnp.int32) + jnp.arange(horizon, dtype=jnp.int32)
    timing = jax.vmap(step_timing, in_axes=(None, 0))(plan, ticks)
    idx = timing.index
    ss, ds = plan.ss_ticks[idx], plan.ds_ticks[idx]
    sigma = jnp.clip((timing.time_in_step - ss).astype(jnp.float32)
                     / jnp.maximum(ds, 1).astype(jnp.float32), 0.0, 1.0)
    sigma = jnp.where(idx < n - 1, sigma, 0.0)  # the final double support never ramps
    c_now = centre[idx]
    c_next = centre[jnp.minimum(idx + 1, s - 1)]
    out = c_now + sigma[:, None] * (c_next - c_now)
    return out.T.astype(jnp.float32)
