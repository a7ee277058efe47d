"""Controller configuration: the reference figures of the IS-MPC + ID controller.

Everything here is static (Python floats/ints fixed at construction): horizon length,
plan capacity and iteration counts decide array shapes and loop lengths.
"""

from __future__ import annotations

import dataclasses
import math

from hrp4_mjx.control.validation import (
    bool_rules,
    int_at_least,
    non_negative,
    one_of,
    open_interval,
    optional,
    positive,
    validate,
)

# Step timings (ticks of dt_s) as ControllerConfig overrides. "reference": the reference
# CPU controller's (the ControllerConfig defaults, which `eval walk` compares against);
# "report": the report's experiments (its section 4 and its code), the RL environment's
# default. The initial double support is 2 (ss + ds) in both.
STEP_TIMINGS = {
    "reference": dict(ss_ticks=70, ds_ticks=30, horizon=100),
    "report": dict(ss_ticks=40, ds_ticks=30, horizon=150),
}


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
    # Initial double support (plan step 0) before the first swing. None: 2 (ss + ds), the
    # reference planner's. A footstep's effect on the IS-MPC stability constraint decays as
    # exp(-eta t) with the time t until the ZMP reaches it, so the first footstep an agent
    # can move matters only once this phase is nearly over.
    initial_ds_ticks: int | None = None
    dt_s: float = 0.01  # control tick = physics step
    horizon: int = 100  # IS-MPC preview N (ticks)
    mu: float = 0.5  # friction coefficient used by the ID QP
    first_swing_left: bool = False  # reference: first swing is the right foot
    lateral_offset: float = 0.1  # m, foot offset from the unicycle path
    plan_capacity: int = 64  # fixed number of footstep slots in a plan

    # IS-MPC solver (fixed-iteration ADMM, hrp4_mjx/control/qp.py). rho acts on the Ruiz-
    # equilibrated box rows (the stability equality is eliminated exactly), so it is not
    # comparable with an unscaled OSQP rho; tuned on closed-loop walking states (ismpc.py).
    mpc_zmp_weight: float = 100.0
    mpc_admm_iters: int = 50
    mpc_admm_rho: float = 0.05
    mpc_admm_sigma: float = 1e-6
    mpc_admm_alpha: float = 1.6  # over-relaxation, in (0, 2)
    # Soft ZMP box: the box rows cost (M/2) (m of violation)^2 instead of being hard (None),
    # so an infeasible IS-MPC (after a strong push) still has a solution, the least-cost
    # trade between leaving the box and the stability constraint (kept exact), and the
    # ADMM iterate converges to it with bounded multipliers (qp.make_admm_qp). On feasible
    # ticks it moves the ZMP plan by |multiplier| / M (docs/ismpc_infeasible.md).
    mpc_box_soft_weight: float | None = None
    # The vertical axis only rests (its ZMP stays on the ground, far inside its box), so
    # its QP is the equality-constrained one: "closed_form" solves that exactly (one
    # horizon-square mat-vec, ismpc.py) and reports any box violation as its primal
    # residual; "admm" runs it through the ADMM iterations with the horizontal axes.
    mpc_vertical: str = "closed_form"
    # The coordinates the ADMM iterates in. "zmp": the ZMP offsets (zmp_k - zmp_0), where
    # the box rows are the identity, so an iteration is one horizon-square mat-vec per
    # axis; "input": the condensed inputs u, with the stability equality eliminated by a
    # null-space basis (one (2N - 1)-square mat-vec per axis). Both run the same iteration
    # (same per-row penalties, ismpc.py), so their iterates agree to rounding.
    mpc_admm_coords: str = "zmp"
    # "not converged" (the report's IS-MPC solver failure) when a residual exceeds these
    mpc_primal_tol: float = 1e-3  # m: ZMP outside its box
    mpc_dual_tol: float = 1e-2  # m/s: cost-gradient residual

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
    # ID wrench QP (hrp4_mjx/control/wbc.py), in its unit-scaled coordinates: the exact active-set
    # solve is kept if its slacks and multipliers are >= -id_tol * (1 + max multiplier);
    # otherwise the IPM iterate is used, and the solution is flagged not ok unless the
    # IPM residual and complementarity are <= id_ipm_tol.
    id_tol: float = 1e-5
    id_ipm_tol: float = 1e-4
    # exact active-set solves after the IPM (each after the first re-derives the set)
    id_polish_iters: int = 2
    # dense kernels of the ID solver: "auto" (cuSolver/cuBLAS on GPU, plain jnp on CPU,
    # where jax 0.10's batched LAPACK calls can deadlock XLA's thread pool), "jnp", "library"
    id_linalg: str = "auto"

    # Kalman filter (per axis, state [c, c_dot, z]): Q = q I, R = diag(r)
    kf_q: float = 1.0
    kf_r: tuple = (10.0, 100.0, 1e4)

    @property
    def eta(self) -> float:
        """LIP natural frequency sqrt(g/h), 1/s."""
        return math.sqrt(self.g / self.h)

    @property
    def first_step_ticks(self) -> int:
        """Length of the initial double support (plan step 0), ticks."""
        if self.initial_ds_ticks is None:
            return 2 * (self.ss_ticks + self.ds_ticks)
        return self.initial_ds_ticks

    def __post_init__(self):
        validate(self, _CONTROLLER_RULES)


_CONTROLLER_RULES = {
    **{name: positive for name in ("g", "h", "foot_size", "dt_s", "mu", "mpc_admm_rho", "mpc_admm_sigma",
                                   "mpc_primal_tol", "mpc_dual_tol", "wrench_reg", "id_tol", "id_ipm_tol")},
    **{name: int_at_least(1) for name in ("ss_ticks", "ds_ticks", "horizon", "plan_capacity",
                                          "mpc_admm_iters", "id_ipm_iters", "id_polish_iters")},
    "initial_ds_ticks": optional(int_at_least(1), "2 (ss + ds)"),
    "mpc_box_soft_weight": optional(positive, "a hard box"),
    "mpc_admm_alpha": open_interval(0.0, 2.0),
    "id_linalg": one_of(("auto", "jnp", "library")),
    "mpc_vertical": one_of(("closed_form", "admm")),
    "mpc_admm_coords": one_of(("zmp", "input")),
    "step_height": non_negative,
    **bool_rules(ControllerConfig),
}
