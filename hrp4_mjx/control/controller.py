"""One control tick: measure -> estimate -> IS-MPC -> swing -> ID -> torques -> physics.

Single-robot pure functions over explicit state; vmap `control_tick` / `rollout` for a
batch (every robot has its own plan, estimator, MPC warm start and physics state).

Physics is split around the controller so that nothing is computed twice: the tick runs
`mjx.fwd_position` + `mjx.fwd_velocity` at the current state (kinematics, mass matrix,
bias forces, collisions and constraint rows), the controller reads them, then the same
Data goes on through `fwd_actuation`, `fwd_acceleration`, the constraint solver and the
Euler integrator: exactly `mjx.step`, with the controller between its halves.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct
from mujoco import mjx
from mujoco.mjx._src import solver as mjx_solver

from hrp4_mjx.control import disturbances, estimator, ismpc, kinematics, swing, wbc
from hrp4_mjx.control import plan as plan_lib
from hrp4_mjx.control.config import STEP_TIMINGS, ControllerConfig
from hrp4_mjx.control.robot import Robot

HIGHEST = jax.lax.Precision.HIGHEST


@struct.dataclass
class ControllerState:
    """Per-robot controller memory between ticks."""

    tick: jax.Array  # () int32, control ticks since the plan started
    plan: plan_lib.Plan
    kalman: estimator.KalmanState
    mpc_warm: ismpc.IsmpcWarmStart
    zmp_measured: jax.Array  # (3,) last valid ZMP measurement (held while airborne)
    zmp_vel_command: jax.Array  # (3,) last MPC input (the Kalman filter's input)
    # (3,) the true gravity vector, m/s^2, as the robot's estimator knows it (IMU): on a
    # slope the floor-frame gravity g' (disturbances.tilted_gravity). The whole-body ID
    # compensates it exactly; the IS-MPC's LIP and the residual observer keep vertical
    # gravity (report 1.5.2, 4.3): the slope is the LIP's model error, not the ID's.
    gravity: jax.Array


@struct.dataclass
class WalkerState:
    """Physics + controller state of one robot."""

    data: mjx.Data
    controller: ControllerState


@struct.dataclass
class TickInfo:
    """Per-tick diagnostics (all small arrays; a rollout stacks them over time)."""

    com_pos: jax.Array  # (3,) measured CoM, m
    com_vel: jax.Array  # (3,)
    com_ref: jax.Array  # (3,) IS-MPC desired CoM
    zmp_measured: jax.Array  # (3,)
    zmp_ref: jax.Array  # (3,) IS-MPC ZMP at stage 1
    sole_pos: jax.Array  # (2, 3) [left, right]
    sole_yaw: jax.Array  # (2,)
    torso_tilt: jax.Array  # () rad, angle between torso z axis and world z
    base_angvel: jax.Array  # (3,) rad/s, world frame
    step_index: jax.Array  # () int32
    single_support: jax.Array  # () bool
    mpc_primal_residual: jax.Array  # ()
    mpc_dual_residual: jax.Array  # ()
    mpc_converged: jax.Array  # () bool (ismpc.not_converged negated)
    id_ok: jax.Array  # () bool
    tau: jax.Array  # (nu,) N*m
    finite: jax.Array  # () bool: physics state finite after the step


@dataclasses.dataclass(frozen=True, eq=False)
class Controller:
    """Static bundle: the robot, the config and the constant IS-MPC matrices."""

    robot: Robot
    cfg: ControllerConfig
    mpc: ismpc.IsmpcSolver

    @property
    def init_sole_pos(self) -> np.ndarray:
        r = self.robot
        z = r.init_sole_height
        return np.array([[*r.init_left_sole[:2], z], [*r.init_right_sole[:2], z]], np.float32)

    @property
    def init_sole_yaw(self) -> np.ndarray:
        return np.array([self.robot.init_left_sole[2], self.robot.init_right_sole[2]], np.float32)


def default_controller_config(robot: Robot, timing: str | None = None, **overrides) -> ControllerConfig:
    """ControllerConfig for a robot: the LIP height h is its measured initial CoM height
    (to 1 mm), plus the robot's own figures (RobotSpec.controller_overrides); HRP-4's are
    the ControllerConfig defaults. timing: a name in config.STEP_TIMINGS (None: the
    ControllerConfig defaults, the reference controller's)."""
    values = {"h": round(float(robot.init_com[2]), 3), **dict(robot.spec.controller_overrides)}
    if timing is not None:
        if timing not in STEP_TIMINGS:
            raise ValueError(f"unknown step timing {timing!r}; choose one of {sorted(STEP_TIMINGS)}")
        values.update(STEP_TIMINGS[timing])
    values.update(overrides)
    return dataclasses.replace(ControllerConfig(), **values)


def make_controller(robot: Robot, cfg: ControllerConfig | None = None) -> Controller:
    cfg = cfg or default_controller_config(robot)
    com_h = float(robot.init_com[2])
    if abs(com_h - cfg.h) > 0.01:
        raise ValueError(f"ControllerConfig.h = {cfg.h} m but the model's initial CoM height is "
                         f"{com_h:.4f} m: the LIP height must match the CoM height the ID holds")
    return Controller(robot=robot, cfg=cfg, mpc=ismpc.make_ismpc(cfg))


def build_plan(ctrl: Controller, spec) -> plan_lib.Plan:
    """Plan from a name or (vx, vy, omega) triples, starting at the initial feet."""
    return plan_lib.build_plan(spec, ctrl.robot.init_left_sole, ctrl.robot.init_right_sole, ctrl.cfg)


def model_gravity(ctrl: Controller) -> np.ndarray:
    """(3,) the model's own gravity (the physics' vertical g), float32."""
    return np.asarray(ctrl.robot.mj_model.opt.gravity, np.float32)


def known_gravity(ctrl: Controller, tilt_x, tilt_y, knows_slope: bool = True) -> jax.Array:
    """(3,) float32, the gravity the controller compensates on a floor tilted by (tilt_x,
    tilt_y) rad: the slope's g', or the model's vertical gravity for a blind ID."""
    if not knows_slope:
        return jnp.asarray(model_gravity(ctrl))
    return disturbances.tilted_gravity(ctrl.cfg.g, tilt_x, tilt_y).astype(jnp.float32)


def init_walker(ctrl: Controller, plan: plan_lib.Plan, gravity=None) -> WalkerState:
    """Robot at its initial posture, estimator at the measured state, cold MPC.

    gravity: (3,) the true gravity the controller compensates (default: the model's own,
    vertical); on a slope pass `disturbances.tilted_gravity` of it."""
    robot = ctrl.robot
    data = mjx.make_data(robot.mj_model)
    data = data.replace(qpos=jnp.asarray(robot.init_qpos, data.qpos.dtype))
    com = jnp.asarray(robot.init_com, jnp.float32)
    zmp = jnp.array([com[0], com[1], 0.0], jnp.float32)
    measured = jnp.stack([com, jnp.zeros(3, jnp.float32), zmp], axis=1)  # (3 axes, 3)
    controller = ControllerState(
        tick=jnp.zeros((), jnp.int32),
        plan=plan,
        kalman=estimator.init_kalman(measured),
        mpc_warm=ismpc.init_warm_start(ctrl.mpc),
        zmp_measured=zmp,
        zmp_vel_command=jnp.zeros(3, jnp.float32),
        gravity=jnp.asarray(model_gravity(ctrl) if gravity is None else gravity, jnp.float32),
    )
    return WalkerState(data=data, controller=controller)


@struct.dataclass
class TickTrace:
    """Everything a tick decided before the ID solve: the solvers' exact inputs, so tests
    and benchmarks can replay them against oracles (`control_tick_traced`)."""

    data: mjx.Data  # after fwd_position / fwd_velocity at the current state
    meas: kinematics.Measurement
    mpc_x0: jax.Array  # (3, 3) IS-MPC initial state (the Kalman estimate)
    mpc_centres: jax.Array  # (3, N) moving-constraint centres
    mpc_warm_in: ismpc.IsmpcWarmStart
    zmp: jax.Array
    kalman: estimator.KalmanState
    timing: plan_lib.StepTiming
    mpc_out: ismpc.IsmpcOutput
    mpc_warm: ismpc.IsmpcWarmStart
    problem: wbc.IdProblem


def _prepare(ctrl: Controller, state: WalkerState) -> TickTrace:
    """Measure, estimate, solve the IS-MPC, generate the swing, assemble the ID QP."""
    cfg, robot, m = ctrl.cfg, ctrl.robot, ctrl.robot.mjx_model
    cs = state.controller
    # force "sensors": contacts and forces of the last physics step
    contact_points, contact_forces = kinematics.contact_forces_world(robot, state.data)

    data = mjx.fwd_position(m, state.data)
    data = mjx.fwd_velocity(m, data)
    meas = kinematics.measure(robot, data)
    zmp = kinematics.zmp_from_forces(contact_points, contact_forces, meas.com_pos,
                                     cs.zmp_measured, robot.total_mass, cfg.g, cfg.h)

    measured = jnp.stack([meas.com_pos, meas.com_vel, zmp], axis=1)  # (3 axes, 3)
    kalman = estimator.kalman_step(cfg, cs.kalman, cs.zmp_vel_command, measured)

    timing = plan_lib.step_timing(cs.plan, cs.tick)
    centres = plan_lib.zmp_centres(cs.plan, cs.tick, robot.init_left_sole, robot.init_right_sole,
                                   cfg.horizon)
    centres = jnp.concatenate([centres, jnp.zeros((1, cfg.horizon), centres.dtype)])
    mpc_out, mpc_warm = ismpc.solve_ismpc(ctrl.mpc, kalman.mean, centres, cs.mpc_warm)

    feet = swing.foot_targets(cs.plan, cs.tick, ctrl.init_sole_pos, ctrl.init_sole_yaw, cfg)
    problem = wbc.make_problem(robot, cfg, meas, gravity_aware_bias(ctrl, meas, cs.gravity),
                               kalman.mean, mpc_out, feet, timing, data.qpos, data.qvel)
    return TickTrace(data=data, meas=meas, mpc_x0=kalman.mean, mpc_centres=centres,
                     mpc_warm_in=cs.mpc_warm, zmp=zmp, kalman=kalman, timing=timing,
                     mpc_out=mpc_out, mpc_warm=mpc_warm, problem=problem)


def gravity_aware_bias(ctrl: Controller, meas: kinematics.Measurement, gravity: jax.Array) -> jax.Array:
    """(nv,) the ID's bias forces under the true gravity `gravity` instead of the model's.

    MuJoCo's qfrc_bias holds -sum_i J_i^T m_i g for the model's g. Gravity is uniform, so
    replacing g by g' changes it by -sum_i J_i^T m_i (g' - g) = -M J_com^T (g' - g), with
    J_com the whole-robot CoM Jacobian and M the total mass: one (3, nv) product. On flat
    ground g' - g is exactly 0 and the bias is unchanged bit for bit."""
    delta = gravity - jnp.asarray(model_gravity(ctrl))
    return meas.bias - ctrl.robot.total_mass * jnp.dot(delta, meas.com_jac, precision=HIGHEST)


def id_problem(ctrl: Controller, state: WalkerState) -> wbc.IdProblem:
    """The ID QP the next tick would solve (for tests, benchmarks, oracles)."""
    return _prepare(ctrl, state).problem


def control_tick(ctrl: Controller, state: WalkerState) -> tuple[WalkerState, TickInfo]:
    """Advances one robot by one control tick (= one physics step)."""
    state, info, _ = control_tick_traced(ctrl, state)
    return state, info


def control_tick_traced(ctrl: Controller, state: WalkerState):
    """`control_tick` that also returns its TickTrace (unused outputs are pruned by XLA)."""
    robot, m = ctrl.robot, ctrl.robot.mjx_model
    cs = state.controller
    pre = _prepare(ctrl, state)
    meas, mpc_out, timing = pre.meas, pre.mpc_out, pre.timing
    sol = wbc.solve_id(pre.problem, ctrl.cfg)
    limit = jnp.asarray(robot.torque_limit, jnp.float32)
    tau = jnp.clip(sol.tau, -limit, limit)

    # the second half of mjx.step, on the Data the controller just read
    data = pre.data.replace(ctrl=tau)
    data = mjx.fwd_actuation(m, data)
    data = mjx.fwd_acceleration(m, data)
    data = mjx_solver.solve(m, data)
    data = mjx.euler(m, data)

    finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
    torso_z = meas.torso_rot[:, 2]
    info = TickInfo(
        com_pos=meas.com_pos, com_vel=meas.com_vel, com_ref=mpc_out.com_pos,
        zmp_measured=pre.zmp, zmp_ref=mpc_out.zmp_pos,
        sole_pos=meas.sole_pos,
        sole_yaw=jnp.arctan2(meas.sole_rot[:, 1, 0], meas.sole_rot[:, 0, 0]),
        torso_tilt=jnp.arccos(jnp.clip(torso_z[2], -1.0, 1.0)), base_angvel=meas.base_angvel,
        step_index=timing.index, single_support=timing.single_support,
        mpc_primal_residual=mpc_out.primal_residual, mpc_dual_residual=mpc_out.dual_residual,
        mpc_converged=~ismpc.not_converged(ctrl.mpc, mpc_out), id_ok=sol.ok, tau=tau,
        finite=finite)
    controller = cs.replace(tick=cs.tick + 1, kalman=pre.kalman, mpc_warm=pre.mpc_warm,
                            zmp_measured=pre.zmp, zmp_vel_command=mpc_out.zmp_vel)
    return WalkerState(data=data, controller=controller), info, pre


def rollout(ctrl: Controller, state: WalkerState, num_ticks: int):
    """`num_ticks` control ticks in a lax.scan -> (final state, TickInfo stacked (T, ...))."""
    def body(s, _):
        return control_tick(ctrl, s)
    return jax.lax.scan(body, state, None, length=num_ticks)
