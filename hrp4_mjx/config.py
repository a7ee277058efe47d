"""Controller configuration: the reference figures of the IS-MPC + ID controller.

Everything here is static (Python floats/ints fixed at construction): horizon length,
plan capacity and iteration counts decide array shapes and loop lengths.
"""

from __future__ import annotations

import dataclasses
import math


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    """Static controller parameters (SI units; ticks are control ticks of dt_s)."""

    g: float = 9.81  # m/s^2
    # LIP height. The reference controller uses 0.72 m for a model whose CoM sits at
    # 0.724 m *with* 2 kg of placeholder soles. Our model has no placeholder soles and its
    # CoM sits at ~0.762 m at the initial posture; the LIP height must match the CoM
    # height the ID holds, so h is the measured initial CoM height (robot.py checks).
    h: float = 0.762  # m
    foot_size: float = 0.1  # m, side of the ZMP constraint box
    step_height: float = 0.02  # m
    ss_ticks: int = 70  # single-support duration
    ds_ticks: int = 30  # double-support duration
    dt_s: float = 0.01  # control tick = physics step
    horizon: int = 100  # IS-MPC preview N (ticks)
    mu: float = 0.5  # friction coefficient used by the ID QP
    first_swing_left: bool = False  # reference: first swing is the right foot
    lateral_offset: float = 0.1  # m, foot offset from the unicycle path
    plan_capacity: int = 64  # fixed number of footstep slots in a plan

    # IS-MPC solver (fixed-iteration ADMM)
    mpc_zmp_weight: float = 100.0
    mpc_admm_iters: int = 100
    mpc_admm_rho: float = 10.0

    # Whole-body ID: task weights / gains (feet, com, torso, base, posture)
    w_feet: float = 1.0
    w_com: float = 1.0
    w_torso: float = 1.0
    w_base: float = 1.0
    w_posture: float = 1e-2
    kp_feet: float = 10.0
    kp_com: float = 5.0
    kp_torso: float = 1.0
    kp_base: float = 1.0
    kp_posture: float = 10.0
    kd_feet: float = 10.0
    kd_com: float = 10.0
    kd_torso: float = 2.0
    kd_base: float = 2.0
    kd_posture: float = 1.0
    wrench_reg: float = 1e-6  # eps on ||wrench||^2
    id_ipm_iters: int = 12

    # Kalman filter (per axis, state [c, c_dot, z]): Q = q I, R = diag(r)
    kf_q: float = 1.0
    kf_r: tuple = (10.0, 100.0, 1e4)

    @property
    def eta(self) -> float:
        """LIP natural frequency sqrt(g/h), 1/s."""
        return math.sqrt(self.g / self.h)

    def __post_init__(self):
        positive = dict(g=self.g, h=self.h, foot_size=self.foot_size, dt_s=self.dt_s,
                        mu=self.mu, mpc_admm_rho=self.mpc_admm_rho,
                        wrench_reg=self.wrench_reg)
        for name, value in positive.items():
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"ControllerConfig.{name} must be a finite number > 0, got {value!r}")
        for name in ("ss_ticks", "ds_ticks", "horizon", "plan_capacity", "mpc_admm_iters",
                     "id_ipm_iters"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ValueError(f"ControllerConfig.{name} must be an int >= 1, got {value!r}")
        if self.step_height < 0:
            raise ValueError(f"ControllerConfig.step_height must be >= 0, got {self.step_height!r}")
