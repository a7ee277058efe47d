"""Configuration of the RL environment (report sections 2.2-3.5; seed constants).

One frozen dataclass; `make_env_config(**overrides)` validates names and values before
anything compiles (unknown keys, negative probabilities, xi outside [0, 1], K < 1, ...).
Presets for the report's approaches are in `APPROACHES`.
"""

from __future__ import annotations

import dataclasses
import math

TRAINING_PLANS = ("spot", "forward", "backward", "left_right", "right_left")
VALIDATION_PLANS = ("validation", "diagonal", "sine")  # never drawn in training


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    robot: str = "hrp4"  # hrp4_mjx.robots.ROBOTS
    # the controller's step timing, a name in config.STEP_TIMINGS: "report" (single support
    # 40 ticks, double support 30, IS-MPC preview 150: the report's experiments) or
    # "reference" (70 / 30 / 100: the reference CPU controller)
    step_timing: str = "report"
    # True: the whole-body ID compensates the slope's gravity exactly, as the report's does
    # (its simulator's gravity is the tilted one); only the IS-MPC's LIP assumes vertical
    # gravity. False: a blind ID that assumes vertical gravity on a slope
    id_knows_slope: bool = True

    # --- agent step --------------------------------------------------------------
    ticks_per_step: int = 10  # K control ticks per agent step (the report's MPC-frequency)
    max_agent_steps: int = 1000  # truncation

    # --- actions -----------------------------------------------------------------
    action_bound: float = 0.02  # |dx|, |dy| (m) and |dtheta| (rad) per agent step
    xi: float = 0.9  # geometric scaling of the displacement over later footsteps (eq. 17)
    learn_xi: bool = False  # approach 3b: xi is an action, mapped to [xi_min, xi_max]
    xi_min: float = 0.0
    xi_max: float = 1.0
    gate: bool = False  # hybrid policy: a Bernoulli gate b decides whether to act
    saturation_xy: float = 0.2  # m, cumulative displacement per footstep
    saturation_yaw: float = math.pi / 3  # rad
    anti_collision: bool = False  # Sim 5: keep the next footstep out of a box around the support foot
    # None: from the robot's sole (length x width + 0.04 m): 0.25 x 0.17 m for HRP-4
    collision_box_x: float | None = None  # m, half-length of that box along the support foot's x
    collision_box_y: float | None = None  # m, half-width along its y

    # --- observation -------------------------------------------------------------
    angular_momentum_obs: bool = False  # approach 4: add L about the support pivot and L_des
    frame_stack: int = 1  # the seed code stacked 4 (used by training)

    # --- reward (eq. 6-13, 18) ---------------------------------------------------
    alive_bonus: float = 3.0
    w_height: float = 0.1  # w_h in eq. 8 (the seed's w_ZH)
    w_vel_ref: float = 1.5
    sigma_vel_ref: float = 0.1
    w_ang_mom: float = 3.5  # eq. 18 (approach 4 only)
    sigma_ang_mom: float = 0.05
    use_ang_mom_reward: bool = False
    w_footstep: float = 10.0
    sigma_footstep: float = 0.15  # r_fs1: feet too close
    # r_fs1's own weight; None = w_footstep (eq. 12 has one w_f for both terms). At the
    # nominal step lengths (0.2-0.3 m) r_fs1 is still -9.3 to -7.0 per agent step, so
    # lengthening a step by 0.1 m pays +2 to +4 per agent step (eq. 12 by hand), a reward
    # agents can learn to chase; 0 leaves the feet_collision termination alone to keep the
    # feet apart
    w_footstep_close: float | None = None
    sigma_footstep_bonus: float = 0.2  # r_fs2: close to the original footstep
    use_footstep_bonus: bool = True
    w_action_swing: float = 1.0
    w_action_ds: float = 1.0
    action_damping: float = 1e-3  # the 1e-3 in eq. 8
    terminated_penalty: float = -300.0
    penalty_mpc_inaccurate: float = 1.0
    penalty_mpc_max_iters: float = 0.5
    # False (the report's code: its IS-MPC solver never raises): the controller keeps
    # walking on the ADMM's iterate (ZMP plan outside its box) and only the physics ends an
    # episode (a fall, an infeasible ID, a feet collision, a non-finite state); the IS-MPC's
    # status stays in the metrics (`mpc/failed_ticks`) and the evaluation trace. True: an
    # IS-MPC failure ends the episode, with the penalties below.
    terminate_on_mpc_failure: bool = False
    penalty_id_infeasible: float = 3.0
    penalty_feet_collision: float = 5.0
    penalty_fall: float = 1.0  # falls / non-finite state (not in eq. 7: counted as MPC failure)
    end_of_plan_bonus: float = 100.0
    checkpoint_bonus: float = 3.0
    checkpoint_every: int = 3
    reward_floor: float = -1500.0

    # --- disturbances ------------------------------------------------------------
    disturbances: bool = True  # False: flat floor, no pushes
    push_probability: float = 0.03  # per agent step
    push_force_min: float = 50.0  # N (full range; scaled by the curriculum)
    push_force_max: float = 150.0
    push_ticks: int = 1  # duration of a push, control ticks (the report's: one 10 ms physics step)
    push_offset_min: float = 0.001  # m, random offset from the body CoM
    push_offset_max: float = 0.05
    slope_min: float = 0.06  # rad x level x 0.01 (seed code)
    slope_max: float = 0.12

    # --- curriculum (section 3.5.1) ------------------------------------------------
    curriculum: bool = True
    start_level: int = 20
    max_level: int = 100
    level_up_experience: int = 6
    experience_completed: int = 2
    experience_failed: int = -1
    pool_from_level: int = 26  # straight plan below, a pool of training plans from here on
    force_full_level: int = 30  # push range reaches its full size at this level
    training_plans: tuple = TRAINING_PLANS
    default_plan: str = "straight"

    # --- evaluation scenarios (never used in training) -------------------------------
    eval_plan: str = ""  # non-empty: every episode walks this named plan (validation plans allowed)
    fixed_slope_x: float | None = None  # rad about x; with fixed_slope_y replaces the sampled slope
    fixed_slope_y: float | None = None

    # --- energy-based residual observer (report sec. 5.1; residual.py) ---------------
    # Always run inside the tick loop (a few flops per tick) so r(t) is logged; with
    # residual_gate the agent's displacement is applied only while it flags a disturbance.
    residual_gate: bool = False
    residual_gain: float = 100.0  # G, 1/s
    residual_threshold: float = 0.02  # on |r|, m^2/s (calibrated on nominal walks: see README)
    residual_window: int = 5  # ticks above threshold before a flag

    def __post_init__(self):
        _validate(self)


def _validate(cfg: EnvConfig) -> None:
    def fail(name, why):
        raise ValueError(f"EnvConfig.{name} = {getattr(cfg, name)!r}: {why}")

    for f in dataclasses.fields(cfg):
        if f.type in ("bool", bool) and not isinstance(getattr(cfg, f.name), bool):
            fail(f.name, "must be True or False")
    for name in ("ticks_per_step", "max_agent_steps", "frame_stack", "checkpoint_every",
                 "push_ticks", "level_up_experience", "max_level", "residual_window"):
        v = getattr(cfg, name)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            fail(name, "must be an int >= 1")
    for name in ("xi", "xi_min", "xi_max", "push_probability"):
        v = getattr(cfg, name)
        if not (isinstance(v, (int, float)) and 0.0 <= v <= 1.0):
            fail(name, "must be in [0, 1]")
    if cfg.xi_min > cfg.xi_max:
        fail("xi_min", f"must be <= xi_max = {cfg.xi_max}")
    v = cfg.w_footstep_close
    if v is not None and (isinstance(v, bool) or not (isinstance(v, (int, float)) and math.isfinite(v)
                                                      and v >= 0)):
        fail("w_footstep_close", "must be None (= w_footstep) or a finite number >= 0")
    for name in ("collision_box_x", "collision_box_y"):
        v = getattr(cfg, name)
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            fail(name, "must be None (from the robot's sole) or a finite number > 0")
    for name in ("action_bound", "saturation_xy", "saturation_yaw", "sigma_vel_ref", "sigma_ang_mom",
                 "sigma_footstep", "sigma_footstep_bonus", "residual_gain", "residual_threshold"):
        v = getattr(cfg, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
            fail(name, "must be a finite number > 0")
    for name in ("push_force_min", "push_force_max", "push_offset_min", "push_offset_max",
                 "slope_min", "slope_max", "action_damping"):
        v = getattr(cfg, name)
        if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
            fail(name, "must be a finite number >= 0")
    for lo, hi in (("push_force_min", "push_force_max"), ("push_offset_min", "push_offset_max"),
                   ("slope_min", "slope_max")):
        if getattr(cfg, lo) > getattr(cfg, hi):
            fail(lo, f"must be <= {hi} = {getattr(cfg, hi)}")
    if not 0 <= cfg.start_level <= cfg.max_level:
        fail("start_level", f"must be in [0, max_level = {cfg.max_level}]")
    from hrp4_mjx.config import STEP_TIMINGS
    from hrp4_mjx.plan import NAMED_PLANS  # local: plan imports nothing from here
    from hrp4_mjx.robots import ROBOTS

    if cfg.step_timing not in STEP_TIMINGS:
        fail("step_timing", f"unknown step timing; choose one of {sorted(STEP_TIMINGS)}")
    if cfg.robot not in ROBOTS:
        fail("robot", f"unknown robot; choose one of {sorted(ROBOTS)}")

    if cfg.eval_plan and cfg.eval_plan not in NAMED_PLANS:
        fail("eval_plan", f"unknown plan; choose one of {sorted(NAMED_PLANS)}")
    if (cfg.fixed_slope_x is None) != (cfg.fixed_slope_y is None):
        fail("fixed_slope_x", "fixed_slope_x and fixed_slope_y are set together")
    for name in ("fixed_slope_x", "fixed_slope_y"):
        v = getattr(cfg, name)
        if v is not None and not (isinstance(v, (int, float)) and math.isfinite(v) and abs(v) < 0.5):
            fail(name, "must be a finite angle within (-0.5, 0.5) rad")

    for plan in tuple(cfg.training_plans) + (cfg.default_plan,):
        if plan not in NAMED_PLANS:
            fail("training_plans", f"unknown plan {plan!r}")
        if plan in VALIDATION_PLANS:
            fail("training_plans", f"{plan!r} is a validation plan and is never used in training")


# The report's approaches (section 3) as overrides of the defaults.
APPROACHES = {
    "approach1": dict(xi=0.0),
    "approach2": dict(xi=1.0),
    "approach3": dict(xi=0.9),
    "approach3_learned_xi": dict(learn_xi=True, xi_min=0.0, xi_max=1.0),
    "approach4_L": dict(xi=0.9, angular_momentum_obs=True, use_ang_mom_reward=True),
    "hybrid": dict(xi=0.9, gate=True),
}


def make_env_config(approach: str | None = None, **overrides) -> EnvConfig:
    """EnvConfig from an approach preset plus overrides; unknown keys are an error."""
    fields = {f.name for f in dataclasses.fields(EnvConfig)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown EnvConfig key(s) {unknown}; valid keys: {sorted(fields)}")
    values = {}
    if approach is not None:
        if approach not in APPROACHES:
            raise ValueError(f"unknown approach {approach!r}; choose one of {sorted(APPROACHES)}")
        values.update(APPROACHES[approach])
    values.update(overrides)
    return EnvConfig(**values)
