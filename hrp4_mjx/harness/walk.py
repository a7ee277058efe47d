"""Nominal walking (no agent): N robots walk a plan to its end; metrics per robot.

Criteria (physical, checked every tick on the measured state):
  fell       the state went non-finite, or the CoM dropped more than `FALL_COM_DROP_M`
             below the LIP height h, or the torso tilted more than `FALL_TILT_RAD` from
             vertical (a humanoid that far gone does not recover): terminations.fallen /
             nonfinite_ticks, the same tests that end an RL episode.
  completed  did not fall, walked every footstep (reached the plan's end tick) and then
             stood still in the final double support for `settle_ticks`: final CoM
             horizontal speed below `STILL_SPEED_MPS` and both soles on the floor; and the
             IS-MPC converged on every tick (primal residual below its threshold: an
             unconverged MPC means its constraints could not be met, i.e. falling).
"""

from __future__ import annotations

import dataclasses
import time

import jax
import jax.numpy as jnp
import numpy as np

from hrp4_mjx.control import controller as ctl
from hrp4_mjx.control import disturbances
from hrp4_mjx.control import plan as plan_lib
from hrp4_mjx.rl.terminations import FALL_COM_DROP_M, FALL_TILT_RAD, fallen, nonfinite_ticks

STILL_SPEED_MPS = 0.05
SOLE_ON_FLOOR_M = 0.01


@dataclasses.dataclass(frozen=True)
class WalkOptions:
    """What to walk and under which disturbances (all robots share them)."""

    plan: object = "straight"  # a plan name or a list of (vx, vy, omega)
    num_envs: int = 4
    slope_x_deg: float = 0.0  # floor tilt about x
    slope_y_deg: float = 0.0  # floor tilt about y
    push_body: str = "torso"
    push_force: tuple = (0.0, 0.0, 0.0)  # N, world frame
    push_tick: int = 0
    push_ticks: int = 0  # duration; 0 = no push
    # True: the whole-body ID compensates the slope's gravity exactly (the report's
    # setting); False: the ID assumes vertical gravity, a blind controller on a slope
    id_knows_slope: bool = True
    settle_ticks: int = 200
    chunk_ticks: int = 100

    def __post_init__(self):
        if not isinstance(self.num_envs, int) or self.num_envs < 1:
            raise ValueError(f"num_envs must be an int >= 1, got {self.num_envs!r}")
        for name in ("settle_ticks", "chunk_ticks"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)!r}")
        for name in ("push_tick", "push_ticks"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
        if len(self.push_force) != 3 or not np.all(np.isfinite(self.push_force)):
            raise ValueError(f"push_force must be 3 finite numbers, got {self.push_force!r}")
        for name in ("slope_x_deg", "slope_y_deg"):
            value = getattr(self, name)
            if not np.isfinite(value) or abs(value) >= 45:
                raise ValueError(f"{name} must be finite and within (-45, 45) deg, got {value!r}")


def make_disturbed_tick(ctrl: ctl.Controller, opts: WalkOptions):
    """Single-robot tick with the slope field and the push applied as xfrc_applied."""
    robot = ctrl.robot
    slope = disturbances.slope_wrench(robot, ctrl.cfg.g, np.deg2rad(opts.slope_x_deg),
                                      np.deg2rad(opts.slope_y_deg))
    body = disturbances.body_id(robot, opts.push_body)
    force = jnp.asarray(opts.push_force, jnp.float32)

    def tick(state: ctl.WalkerState):
        t = state.controller.tick
        active = (t >= opts.push_tick) & (t < opts.push_tick + opts.push_ticks)
        xfrc = slope + disturbances.push_wrench(robot, body, force, active)
        state = state.replace(data=state.data.replace(xfrc_applied=xfrc))
        return ctl.control_tick(ctrl, state)

    return tick


def make_batched_chunk(ctrl: ctl.Controller, opts: WalkOptions, num_ticks: int):
    """jit(vmap(scan of `num_ticks` ticks)) -> (states, TickInfo (B, T, ...))."""
    tick = make_disturbed_tick(ctrl, opts)

    def chunk(state):
        return jax.lax.scan(lambda s, _: tick(s), state, None, length=num_ticks)

    return jax.jit(jax.vmap(chunk))


def _landings(plan: plan_lib.Plan):
    """[(footstep index k, landing tick, foot 0/1)] for footsteps 2..n-1: the tick in the
    middle of the double support after the swing that lands on k (the sole has settled)."""
    n = int(plan.num_steps)
    start, ss, ds = (np.asarray(a) for a in (plan.start_tick, plan.ss_ticks, plan.ds_ticks))
    left = np.asarray(plan.support_left)
    return [(j + 1, int(start[j] + ss[j] + ds[j] // 2), 0 if left[j + 1] else 1) for j in range(1, n - 1)]


def footstep_errors(plan: plan_lib.Plan, sole_xy: np.ndarray) -> np.ndarray:
    """Distance (m) between each planned footstep 2..n-1 and where that sole landed.

    The landing position is read in the middle of the double support that follows the
    swing (the sole has settled). sole_xy: (T, 2, 2) [tick, foot (left, right), xy].
    Returns (n - 2,) errors; NaN for footsteps whose landing tick was not reached.
    """
    pose = np.asarray(plan.pose)
    return np.asarray([float(np.linalg.norm(sole_xy[land, foot] - pose[k, :2]))
                       if land < sole_xy.shape[0] else np.nan
                       for k, land, foot in _landings(plan)])


def run_walk(ctrl: ctl.Controller, opts: WalkOptions, progress=None) -> dict:
    """Walks `opts.plan` with `opts.num_envs` robots; returns metrics and trajectories."""
    plan = ctl.build_plan(ctrl, opts.plan)
    end_tick = int(plan_lib.plan_end_tick(plan))
    total = end_tick + opts.settle_ticks
    chunk_len = min(opts.chunk_ticks, total)
    num_chunks = -(-total // chunk_len)
    gravity = ctl.known_gravity(ctrl, np.deg2rad(opts.slope_x_deg), np.deg2rad(opts.slope_y_deg),
                                opts.id_knows_slope)
    state = ctl.init_walker(ctrl, plan, gravity=gravity)
    state = jax.tree_util.tree_map(lambda x: jnp.broadcast_to(x, (opts.num_envs,) + x.shape), state)
    chunk = make_batched_chunk(ctrl, opts, chunk_len)

    keep = ("com_pos", "com_vel", "com_ref", "zmp_measured", "zmp_ref", "sole_pos", "sole_yaw",
            "torso_tilt",
            "mpc_primal_residual", "mpc_converged", "id_ok", "finite")
    record = {k: [] for k in keep}
    compile_s, run_s = 0.0, 0.0
    for c in range(num_chunks):
        t0 = time.perf_counter()
        state, info = chunk(state)
        jax.block_until_ready(info.com_pos)
        dt = time.perf_counter() - t0
        if c == 0:
            compile_s = dt  # includes the compile; excluded from the rate
        else:
            run_s += dt
        for k in keep:
            record[k].append(np.asarray(getattr(info, k)))
        if progress:
            progress(c + 1, num_chunks)
    rec = {k: np.concatenate(v, axis=1)[:, :total] for k, v in record.items()}

    cfg = ctrl.cfg
    com = rec["com_pos"]
    fell_tick = nonfinite_ticks(rec["finite"], com) | fallen(com[..., 2], rec["torso_tilt"], cfg.h)
    fell = fell_tick.any(axis=1)
    mpc_ok = np.all(rec["mpc_converged"], axis=1)
    final_speed = np.linalg.norm(rec["com_vel"][:, -1, :2], axis=-1)
    soles_down = np.all(np.abs(rec["sole_pos"][:, -1, :, 2]) < SOLE_ON_FLOOR_M, axis=-1)
    completed = ~fell & mpc_ok & (final_speed < STILL_SPEED_MPS) & soles_down

    errors = np.stack([footstep_errors(plan, rec["sole_pos"][b, :, :, :2])
                       for b in range(opts.num_envs)])
    com_dev = np.nanmax(np.abs(com[..., 2] - cfg.h), axis=1)
    steady = max(total - chunk_len, 1)
    metrics = {
        "plan": opts.plan if isinstance(opts.plan, str) else [list(map(float, v)) for v in opts.plan],
        "num_envs": opts.num_envs,
        "device": str(jax.devices()[0].device_kind),
        "platform": jax.default_backend(),
        "ticks": total,
        "plan_end_tick": end_tick,
        "ticks_per_s": (opts.num_envs * steady / run_s) if run_s > 0 else None,
        "compile_and_first_chunk_s": compile_s,
        "completed": completed.tolist(),
        "fell": fell.tolist(),
        "fell_at_tick": [int(np.argmax(f)) if f.any() else None for f in fell_tick],
        "mpc_converged": mpc_ok.tolist(),
        "id_ok_fraction": rec["id_ok"].mean(axis=1).tolist(),
        "final_com": com[:, -1].tolist(),
        "final_com_speed_mps": final_speed.tolist(),
        "max_com_height_error_m": com_dev.tolist(),
        "max_footstep_error_m": np.nanmax(np.where(np.isnan(errors), -np.inf, errors), axis=1).tolist(),
        "mean_footstep_error_m": np.nanmean(errors, axis=1).tolist(),
        "lip_height_m": cfg.h,
        "criteria": {
            "fell": f"non-finite state, CoM z < h - {FALL_COM_DROP_M} m, or torso tilt > {FALL_TILT_RAD} rad",
            "completed": (f"not fell, plan end reached + {opts.settle_ticks} ticks standing, final CoM "
                          f"speed < {STILL_SPEED_MPS} m/s, both soles within {SOLE_ON_FLOOR_M} m of the "
                          f"floor, IS-MPC converged on every tick (residuals below cfg.mpc_primal_tol / "
                          f"mpc_dual_tol = {ctrl.mpc.primal_tol} / {ctrl.mpc.dual_tol})"),
        },
    }
    return {"metrics": metrics, "record": rec, "plan": plan, "footstep_errors": errors}


def landed_soles(plan: plan_lib.Plan, sole_pos: np.ndarray, sole_yaw: np.ndarray):
    """[(foot 0/1, x, y, yaw)] where each swing landed (read as in `footstep_errors`).

    sole_pos: (T, 2, 3), sole_yaw: (T, 2): one robot's recorded soles.
    """
    landed = [(f, *sole_pos[0, f, :2], sole_yaw[0, f]) for f in (0, 1)]
    landed += [(foot, *sole_pos[land, foot, :2], sole_yaw[land, foot])
               for _, land, foot in _landings(plan) if land < sole_pos.shape[0]]
    return landed
