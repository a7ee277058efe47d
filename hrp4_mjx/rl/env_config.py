"""Configuration of the RL environment (report sections 2.2-3.5; seed constants).

`EnvConfig` holds four top-level fields and one frozen sub-config per concern:

  robot, step_timing, id_knows_slope, max_agent_steps
  action       ActionConfig       what an action does: K ticks per step, bound, xi, gate,
                                  saturation, the anti-collision box
  observation  ObservationConfig  what the agent observes (approach 4's L, frame stacking)
  reward       RewardConfig       the reward terms and which failures end an episode
  disturbance  DisturbanceConfig  random pushes and slopes (full ranges)
  levels       CurriculumConfig   the curriculum: levels, experience, the plan pool
  evaluation   EvaluationConfig   evaluation-only: a fixed plan, a fixed slope
  residual     ResidualConfig     the residual observer, energy-based or LIP force (and its gate)

so `cfg.action.action_bound`, `cfg.levels.start_level`, ... "What an agent is" (the
networks' input and output, how its action acts) is robot, step_timing, `action` and
`observation`: an evaluation (hrp4_mjx.harness.evaluate) keeps those of the agent's config.
(The curriculum's sub-config is `levels`, not `curriculum`: `curriculum` stays the name
of its on/off field, so that old code reading `cfg.curriculum` fails instead of seeing a
sub-config, always true.)

Every field name is unique across the sub-configs, so users keep typing flat keys:
`make_env_config(approach, **overrides)`, `EnvConfig.replace(**changes)`, `--set
key=value` and the `APPROACHES` presets and evaluation scenarios route a flat field name
to its sub-config (`FIELD_SECTION`); `EnvConfig.flat()` is the inverse. Every class is
validated on construction (hrp4_mjx.control.validation: unknown keys, negative probabilities, xi
outside [0, 1], K < 1, ...) before anything compiles. `env_config_from_dict` reads a run
folder's config.json, nested (this layout) or flat (run folders written before it).
"""

from __future__ import annotations

import dataclasses
import math

from hrp4_mjx.control.validation import (
    bool_rules,
    boolean,
    fail,
    int_at_least,
    non_negative,
    one_of,
    optional,
    positive,
    unit_interval,
    validate,
)

TRAINING_PLANS = ("spot", "forward", "backward", "left_right", "right_left")
VALIDATION_PLANS = ("validation", "diagonal", "sine")  # never drawn in training


def _ordered(obj, lo: str, hi: str) -> None:
    if getattr(obj, lo) > getattr(obj, hi):
        fail(obj, lo, f"must be <= {hi} = {getattr(obj, hi)}")


@dataclasses.dataclass(frozen=True)
class ActionConfig:
    """What an agent's action does (with ObservationConfig, what an agent is)."""

    ticks_per_step: int = 10  # K control ticks per agent step (the report's MPC-frequency)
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
    # Step-timing action (0: none). An action entry u in [-1, 1] sets the single support
    # of the next swing not yet begun to its nominal length + round(u x this) ticks
    # (displacement.retime_plan); must stay below the controller's ss_ticks.
    step_timing_bound: int = 0
    # Privileged, not the report's (0: off). N > 0 applies the action (displacement and
    # timing) only on the N agent steps after the one a push began in; the env knows when
    # it pushes. The policy then walks the nominal plan until pushed and learns only its
    # answer, as the oracle's causal search from nominal's walk does (which may act on
    # every step after the push). Not a deployable gate: with a push detector in its place,
    # the pair does at most as well where the detector opens it on at most those N steps.
    act_after_push_window: int = 0

    def __post_init__(self):
        validate(self, _ACTION_RULES)
        _ordered(self, "xi_min", "xi_max")


_ACTION_RULES = {
    **bool_rules(ActionConfig),
    "ticks_per_step": int_at_least(1),
    "step_timing_bound": int_at_least(0),
    "act_after_push_window": int_at_least(0),
    **{name: unit_interval for name in ("xi", "xi_min", "xi_max")},
    **{name: optional(positive, "from the robot's sole") for name in ("collision_box_x", "collision_box_y")},
    **{name: positive for name in ("action_bound", "saturation_xy", "saturation_yaw")},
}


@dataclasses.dataclass(frozen=True)
class ObservationConfig:
    """What an agent observes (observation.observation_layout)."""

    angular_momentum_obs: bool = False  # approach 4: add L about the support pivot and L_des
    # add the floor's tilt: the horizontal part of the unit gravity the controller knows
    # (the ID's, id_knows_slope), in the support foot's frame; 0 on a flat floor. Not the
    # report's (its policy does not observe the slope); a robot knows it from its IMU
    floor_tilt_obs: bool = False
    frame_stack: int = 1  # the seed code stacked 4 (used by training)

    def __post_init__(self):
        validate(self, _OBSERVATION_RULES)


_OBSERVATION_RULES = {**bool_rules(ObservationConfig), "frame_stack": int_at_least(1)}


@dataclasses.dataclass(frozen=True)
class RewardConfig:
    """The reward (eq. 6-13, 18), and which failures end an episode: terminations are
    what r_state (eq. 7) charges, terminated_penalty x a reason's multiplier, so the
    switch that makes an IS-MPC failure a termination lives with its penalties."""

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
    # not the report's: charged on every agent step the hybrid's gate is open (r_gate =
    # -this x b). The report's reward charges acting only through a^T a (eq. 8-9), which at
    # 1-10 cm displacements is 1e-4-1e-2 per step against an alive bonus of 3: too little to
    # teach the gate when not to act. 0 (the default) is the report's reward.
    gate_open_cost: float = 0.0
    # not the report's: the cost of an open gate on a sloped floor (any nonzero tilt);
    # None = gate_open_cost everywhere. On flat ground the nominal controller survives what
    # training pushes it with, so acting there earns little and an open gate only leaves
    # the plan; on slopes acting is what completes `sim3_hard`. One cost closes the gate on
    # both, and the hybrid gives up slopes to track the plan on flat ground; a lower cost
    # here lets it keep its gate open where acting pays. The slope is the episode's, which
    # the reward may know and the policy does not observe.
    gate_open_cost_slope: float | None = None
    # not the report's: the cost of an open gate in the gate_push_window agent steps after
    # the one a push began in (the steps on which the policy has observed it), whatever
    # the floor; None = the costs above there too. The gate's goal is to open after a
    # push and stay shut otherwise; one cost everywhere charges the opening the push calls
    # for as it charges one on quiet walking, so a cost that keeps the gate shut on quiet
    # walking also keeps it shut after pushes. 0 here with a high cost elsewhere rewards
    # exactly the goal. The reward knows the push; the policy observes only its effect
    gate_open_cost_after_push: float | None = None
    gate_push_window: int = 5
    # not the report's (it has no timing action): charged on every agent step as
    # -this x u^2, u in [-1, 1] the step-timing entry applied (0 with the gate shut). The
    # entry is otherwise free, and trained timing agents walk quiet flat ground with every
    # left-support step lengthened and every right-support one shortened; a push toward
    # the lengthened step's swing side then comes while that swing cannot be cut short
    # (docs/gpu_training.md, the sixth set). It charges the entry, not the plan's
    # deviation: a hybrid that sets a swing and then shuts its gate keeps the change
    # uncharged. 0 (the default): the timing is free.
    timing_change_cost: float = 0.0
    action_damping: float = 1e-3  # the 1e-3 in eq. 8
    terminated_penalty: float = -300.0
    penalty_mpc_inaccurate: float = 1.0
    penalty_mpc_max_iters: float = 0.5
    # False (the report's code: its IS-MPC solver never raises): the controller keeps
    # walking on the ADMM's iterate (ZMP plan outside its box) and only the physics ends an
    # episode (a fall, an infeasible ID, a feet collision, a non-finite state); the IS-MPC's
    # status stays in the metrics (`mpc/failed_ticks`) and the evaluation trace. True: an
    # IS-MPC failure ends the episode, with the penalties above.
    terminate_on_mpc_failure: bool = False
    penalty_id_infeasible: float = 3.0
    penalty_feet_collision: float = 5.0
    penalty_fall: float = 1.0  # falls / non-finite state (not in eq. 7: counted as MPC failure)
    end_of_plan_bonus: float = 100.0
    checkpoint_bonus: float = 3.0
    checkpoint_every: int = 3
    reward_floor: float = -1500.0

    def __post_init__(self):
        validate(self, _REWARD_RULES)


_REWARD_RULES = {
    **bool_rules(RewardConfig),
    "checkpoint_every": int_at_least(1),
    "w_footstep_close": optional(non_negative, "= w_footstep"),
    **{name: positive
       for name in ("sigma_vel_ref", "sigma_ang_mom", "sigma_footstep", "sigma_footstep_bonus")},
    "action_damping": non_negative,
    "gate_open_cost": non_negative,
    "timing_change_cost": non_negative,
    "gate_open_cost_slope": optional(non_negative, "= gate_open_cost"),
    "gate_open_cost_after_push": optional(non_negative, "= gate_open_cost(_slope)"),
    "gate_push_window": int_at_least(1),
}


# the directions of DisturbanceConfig.flat_push_direction_extra, deg counter-clockwise from
# the support footstep's forward (those of the push polygon's 8 directions)
PUSH_DIRECTIONS_DEG = (0.0, 45.0, 90.0, 135.0, 180.0, 225.0, 270.0, 315.0)
FLAT_PUSH_BODIES = ("any", "torso")


@dataclasses.dataclass(frozen=True)
class DisturbanceConfig:
    """Random pushes and slopes in their full ranges (the curriculum scales them)."""

    disturbances: bool = True  # False: flat floor, no pushes
    push_probability: float = 0.03  # per agent step
    push_force_min: float = 50.0  # N (full range; scaled by the curriculum)
    push_force_max: float = 150.0
    push_ticks: int = 1  # duration of a push, control ticks (the report's: one 10 ms physics step)
    push_offset_min: float = 0.001  # m, random offset from the body CoM
    push_offset_max: float = 0.05
    slope_min: float = 0.06  # rad x level x 0.01 (seed code)
    slope_max: float = 0.12
    # () : the slope's magnitude per axis from the level's range, each sign random. Else
    # (x_lo, x_hi, y_lo, y_hi), rad, signed: every episode's tilt uniform in that box
    # whatever the level, to train on one scenario's family (e.g. around Sim 3's slope)
    slope_box: tuple = ()
    # not the report's: with slope_box, half the episodes (at random) get the box's tilt
    # about x negated, the mirror image of the scenario's floor about the walking plane
    # (the tilt about y kept). The policy does not observe the slope, and one fixed tilt
    # rewards a fixed sideways bias in footsteps and swing times that it then carries onto
    # flat floors; a bias that pays on one image is charged on the other (the plans and
    # their first swing foot are not mirrored, so the two are near mirror images only).
    # False draws no extra key (the episode draws are those without it, bit for bit)
    slope_box_mirrored: bool = False
    # the share of training episodes on flat ground (slope zero, pushes as drawn), so that an
    # agent trained on a slope family also sees where nothing calls for moving the plan;
    # 0 draws no extra key (the episode draws are those without it, bit for bit)
    flat_fraction: float = 0.0
    # not the report's: the pushes of flat-floor episodes (slope exactly zero, as the
    # flat_fraction's are) from their own range and rate, so that one training run meets
    # single strong pushes on flat ground (what the push polygon measures, where the nominal
    # controller falls above 300-400 N) beside Sim 3's weaker pushes on slopes. None: the
    # flat episodes' pushes are drawn as the others' (push_force_min/max, push_probability);
    # the level scales this range as it scales the other
    flat_push_force_min: float | None = None
    flat_push_force_max: float | None = None
    flat_push_probability: float | None = None
    # not the report's: () or 8 forces, N, added to a flat episode's push magnitude by the
    # push's direction relative to the heading of the current support footstep, at 0, 45,
    # ..., 315 deg counter-clockwise from forward (linear in between, scaled by the level
    # as the range is). The nominal controller's limits differ by direction (forward and
    # backward pushes fell 100 N lower, docs/evaluation.md), so one range is either below
    # its limit in some directions or far above it in others; this lets each direction
    # draw from its own range. () (the default): the magnitude does not depend on the
    # direction
    flat_push_direction_extra: tuple = ()
    # not the report's: which body a flat episode's push acts on. "any": torso, base, or
    # the swing foot, as every other push; "torso": the torso only, the body the push
    # polygon pushes
    flat_push_body: str = "any"
    # not the report's: the push polygon's episodes get one push, after the gait has settled
    # (agent steps 40-44), while flat_push_probability alone may push a flat episode several
    # times from its first step, so that its failures mix several pushes' effects. True: a
    # flat episode is pushed at most once. flat_push_from_step: no flat push starts before
    # that agent step of the episode (0: from the first)
    flat_push_once: bool = False
    flat_push_from_step: int = 0

    def __post_init__(self):
        validate(self, _DISTURBANCE_RULES)
        for lo, hi in (("push_force_min", "push_force_max"), ("push_offset_min", "push_offset_max"),
                       ("slope_min", "slope_max")):
            _ordered(self, lo, hi)
        if (self.flat_push_force_min is None) != (self.flat_push_force_max is None):
            fail(self, "flat_push_force_min", f"and flat_push_force_max = {self.flat_push_force_max} "
                                              "must be set together (or both None)")
        if self.flat_push_force_min is not None:
            _ordered(self, "flat_push_force_min", "flat_push_force_max")
        extra = self.flat_push_direction_extra
        if extra != () and not (isinstance(extra, tuple) and len(extra) == len(PUSH_DIRECTIONS_DEG) and all(
                non_negative(v) is None for v in extra)):
            toward = ", ".join(f"{d:g}" for d in PUSH_DIRECTIONS_DEG)
            fail(self, "flat_push_direction_extra",
                 f"must be () or a tuple of 8 finite forces >= 0, N, toward {toward} deg")
        if self.flat_push_force_min is None:
            shaping = {"flat_push_direction_extra": extra != (),
                       "flat_push_body": self.flat_push_body != "any",
                       "flat_push_once": self.flat_push_once,
                       "flat_push_from_step": self.flat_push_from_step != 0}
            for name, set_here in shaping.items():
                if set_here:
                    fail(self, name, "shapes the flat episodes' own pushes: set flat_push_force_min/max too")
        box = self.slope_box
        if box != ():
            angles = isinstance(box, tuple) and len(box) == 4 and all(
                v is not None and _slope_angle(v) is None for v in box)
            if not angles:
                fail(self, "slope_box", "must be () or (x_lo, x_hi, y_lo, y_hi): 4 finite angles "
                                        "within (-0.5, 0.5) rad")
            if box[0] > box[1] or box[2] > box[3]:
                fail(self, "slope_box", "needs x_lo <= x_hi and y_lo <= y_hi")
        elif self.slope_box_mirrored:
            fail(self, "slope_box_mirrored", "mirrors slope_box's tilts: set a slope_box too")


_DISTURBANCE_RULES = {
    **bool_rules(DisturbanceConfig),
    "push_ticks": int_at_least(1),
    "push_probability": unit_interval,
    "flat_fraction": unit_interval,
    "flat_push_probability": optional(unit_interval, "= push_probability"),
    "flat_push_body": one_of(FLAT_PUSH_BODIES),
    "flat_push_from_step": int_at_least(0),
    **{name: optional(non_negative, "= " + name.replace("flat_", ""))
       for name in ("flat_push_force_min", "flat_push_force_max")},
    **{name: non_negative for name in ("push_force_min", "push_force_max", "push_offset_min",
                                       "push_offset_max", "slope_min", "slope_max")},
}


@dataclasses.dataclass(frozen=True)
class CurriculumConfig:
    """The curriculum (section 3.5.1): levels, experience, the plan pool by level
    (EnvConfig.levels)."""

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

    def __post_init__(self):
        validate(self, _CURRICULUM_RULES)
        if not 0 <= self.start_level <= self.max_level:
            fail(self, "start_level", f"must be in [0, max_level = {self.max_level}]")
        from hrp4_mjx.control.plan import NAMED_PLANS  # local: plan imports nothing from here

        for plan in tuple(self.training_plans) + (self.default_plan,):
            if plan not in NAMED_PLANS:
                fail(self, "training_plans", f"unknown plan {plan!r}")
            if plan in VALIDATION_PLANS:
                fail(self, "training_plans", f"{plan!r} is a validation plan and is never used in training")


_CURRICULUM_RULES = {
    **bool_rules(CurriculumConfig),
    **{name: int_at_least(1) for name in ("level_up_experience", "max_level")},
}


def _slope_angle(v):
    ok = v is None or (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                       and abs(v) < 0.5)
    return None if ok else "must be a finite angle within (-0.5, 0.5) rad"


@dataclasses.dataclass(frozen=True)
class EvaluationConfig:
    """Evaluation scenarios only (never used in training)."""

    eval_plan: str = ""  # non-empty: every episode walks this named plan (validation plans allowed)
    fixed_slope_x: float | None = None  # rad about x; with fixed_slope_y replaces the sampled slope
    fixed_slope_y: float | None = None

    def __post_init__(self):
        from hrp4_mjx.control.plan import NAMED_PLANS

        if self.eval_plan and self.eval_plan not in NAMED_PLANS:
            fail(self, "eval_plan", f"unknown plan; choose one of {sorted(NAMED_PLANS)}")
        if (self.fixed_slope_x is None) != (self.fixed_slope_y is None):
            fail(self, "fixed_slope_x", "fixed_slope_x and fixed_slope_y are set together")
        validate(self, _EVALUATION_RULES)


_EVALUATION_RULES = {"fixed_slope_x": _slope_angle, "fixed_slope_y": _slope_angle}


@dataclasses.dataclass(frozen=True)
class ResidualConfig:
    """The energy-based residual observer (report sec. 5.1; residual.py). Always run
    inside the tick loop (a few flops per tick) so r(t) is logged; with residual_gate
    (evaluation) the agent's displacement is applied only while it flags a disturbance."""

    residual_gate: bool = False
    residual_gain: float = 100.0  # G, 1/s
    residual_threshold: float = 0.02  # on |r|, m^2/s (calibrated on nominal walks: see README)
    residual_window: int = 5  # ticks above threshold before a flag
    # "energy": the report's observer (the fields above); "force": the LIP force observer
    # (residual.py), which sees a push across the CoM's velocity as well as along it, with
    # its own threshold and window (below)
    residual_kind: str = "energy"
    # on the force residual |r|, m/s^2: nominal HRP-4's flat straight walk peaks at 1.14,
    # and a 1-tick torso push at about 0.017 per N (5.1 or more at 300 N), so 2.0 flags
    # 1-tick pushes from about 120 N and not that walk (docs/push_detector.md)
    force_threshold: float = 2.0
    force_window: int = 1  # ticks above force_threshold before a flag (a push is an impulse)
    # with residual_gate: agent steps the gate stays open after a step in which the observer
    # flagged on any tick (a detector-triggered window); 0: open only on a step after one
    # whose last tick flagged (the report's rule, which suits the energy kind's window)
    residual_hold: int = 0

    def __post_init__(self):
        validate(self, _RESIDUAL_RULES)


_RESIDUAL_RULES = {
    **bool_rules(ResidualConfig),
    "residual_window": int_at_least(1),
    "force_window": int_at_least(1),
    "residual_hold": int_at_least(0),
    "residual_kind": one_of(("energy", "force")),
    **{name: positive for name in ("residual_gain", "residual_threshold", "force_threshold")},
}

# EnvConfig's sub-config fields and their classes
SECTIONS = {"action": ActionConfig, "observation": ObservationConfig, "reward": RewardConfig,
            "disturbance": DisturbanceConfig, "levels": CurriculumConfig, "evaluation": EvaluationConfig,
            "residual": ResidualConfig}


def _a(cls) -> str:
    return f"{'an' if cls.__name__[0] in 'AEIOU' else 'a'} {cls.__name__}"


def _instance_of(cls):
    def rule(v):
        return None if isinstance(v, cls) else f"must be {_a(cls)}"
    return rule


@dataclasses.dataclass(frozen=True)
class EnvConfig:
    """The environment's configuration: four fields and the sub-configs (module doc)."""

    robot: str = "hrp4"  # hrp4_mjx.control.robots.ROBOTS
    # the controller's step timing, a name in config.STEP_TIMINGS: "report" (single support
    # 40 ticks, double support 30, IS-MPC preview 150: the report's experiments) or
    # "reference" (70 / 30 / 100: the reference CPU controller)
    step_timing: str = "report"
    # True: the whole-body ID compensates the slope's gravity exactly, as the report's does
    # (its simulator's gravity is the tilted one); only the IS-MPC's LIP assumes vertical
    # gravity. False: a blind ID that assumes vertical gravity on a slope
    id_knows_slope: bool = True
    max_agent_steps: int = 1000  # truncation

    action: ActionConfig = dataclasses.field(default_factory=ActionConfig)
    observation: ObservationConfig = dataclasses.field(default_factory=ObservationConfig)
    reward: RewardConfig = dataclasses.field(default_factory=RewardConfig)
    disturbance: DisturbanceConfig = dataclasses.field(default_factory=DisturbanceConfig)
    levels: CurriculumConfig = dataclasses.field(default_factory=CurriculumConfig)
    evaluation: EvaluationConfig = dataclasses.field(default_factory=EvaluationConfig)
    residual: ResidualConfig = dataclasses.field(default_factory=ResidualConfig)

    def __post_init__(self):
        validate(self, _ENV_RULES)
        from hrp4_mjx.control.config import STEP_TIMINGS
        from hrp4_mjx.control.robots import ROBOTS

        if self.step_timing not in STEP_TIMINGS:
            fail(self, "step_timing", f"unknown step timing; choose one of {sorted(STEP_TIMINGS)}")
        if self.robot not in ROBOTS:
            fail(self, "robot", f"unknown robot; choose one of {sorted(ROBOTS)}")
        for name, unset in (("gate_open_cost", "0"), ("gate_open_cost_slope", "None"),
                            ("gate_open_cost_after_push", "None")):
            cost = getattr(self.reward, name)
            if cost and not self.action.gate:
                raise ValueError(f"EnvConfig.reward.{name} = {cost!r}: charges an open hybrid gate, and "
                                 f"this config has none (action.gate = False; use a hybrid preset, or "
                                 f"{unset})")
        if self.reward.timing_change_cost and not self.action.step_timing_bound:
            raise ValueError(f"EnvConfig.reward.timing_change_cost = {self.reward.timing_change_cost!r}: "
                             "charges the step-timing entry, and this config has none "
                             "(action.step_timing_bound = 0; use a timing preset, or 0)")
        if self.observation.floor_tilt_obs and not self.id_knows_slope:
            # the observed tilt is the gravity the controller knows: vertical when it is
            # told nothing of the slope, so the block would read 0 on every floor
            raise ValueError("EnvConfig.observation.floor_tilt_obs = True: observes the slope the "
                             "controller knows, and this config tells it none (id_knows_slope = "
                             "False, so the block would be 0 always); set one of them the other way")

    def replace(self, **changes) -> "EnvConfig":
        """A copy with `changes`: flat field names (routed to their sub-config, FIELD_SECTION)
        and/or sub-configs by name (action=ActionConfig(...)); a replaced sub-config is
        replaced first, the flat fields then apply on top. Unknown keys are an error."""
        _check_keys(changes)
        top, sections, per_section = {}, {}, {}
        for key, value in changes.items():
            if key in SECTIONS:
                sections[key] = value
            elif FIELD_SECTION[key] is None:
                top[key] = value
            else:
                per_section.setdefault(FIELD_SECTION[key], {})[key] = value
        for name, values in per_section.items():
            base = sections.get(name, getattr(self, name))
            if not isinstance(base, SECTIONS[name]):
                raise ValueError(f"EnvConfig.{name} = {base!r}: must be {_a(SECTIONS[name])}")
            sections[name] = dataclasses.replace(base, **values)
        return dataclasses.replace(self, **top, **sections)

    def flat(self) -> dict:
        """{flat key: value} of every field (FIELD_SECTION's order)."""
        return {key: getattr(self if section is None else getattr(self, section), key)
                for key, section in FIELD_SECTION.items()}

    def __getattr__(self, name):  # only for names that are not attributes
        section = FIELD_SECTION.get(name)
        if section is not None:
            raise AttributeError(f"EnvConfig has no attribute {name!r}: it is EnvConfig.{section}.{name} "
                                 f"({SECTIONS[section].__name__})")
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")


_ENV_RULES = {
    "id_knows_slope": boolean,
    "max_agent_steps": int_at_least(1),
    **{name: _instance_of(cls) for name, cls in SECTIONS.items()},
}


def _field_sections() -> dict:
    """{flat key: sub-config name, or None for EnvConfig's own fields}; keys are unique."""
    out = {f.name: None for f in dataclasses.fields(EnvConfig) if f.name not in SECTIONS}
    for section, cls in SECTIONS.items():
        for f in dataclasses.fields(cls):
            if f.name in out or f.name in SECTIONS:
                raise AssertionError(f"EnvConfig key {f.name!r} is not unique ({section}, {out.get(f.name)})")
            out[f.name] = section
    return out


FIELD_SECTION = _field_sections()


def _check_keys(keys) -> None:
    unknown = sorted(set(keys) - set(FIELD_SECTION) - set(SECTIONS))
    if unknown:
        raise ValueError(f"unknown EnvConfig key(s) {unknown}; valid keys: {sorted(FIELD_SECTION)}")


# The report's approaches (section 3) as overrides of the defaults (flat keys).
APPROACHES = {
    "approach1": dict(xi=0.0),
    "approach2": dict(xi=1.0),
    "approach3": dict(xi=0.9),
    "approach3_learned_xi": dict(learn_xi=True, xi_min=0.0, xi_max=1.0),
    "approach4_L": dict(xi=0.9, angular_momentum_obs=True, use_ang_mom_reward=True),
    "hybrid": dict(xi=0.9, gate=True),
    # not the report's: approach 3 plus the step-timing action (next swing +-15 ticks)
    "approach3_timing": dict(xi=0.9, step_timing_bound=15),
    # the hybrid's gate over both: displacement and timing entry applied together or not at all
    "hybrid_timing": dict(xi=0.9, gate=True, step_timing_bound=15),
}


def make_env_config(approach: str | None = None, **overrides) -> EnvConfig:
    """EnvConfig from an approach preset plus overrides (flat keys, or sub-configs by
    name: see EnvConfig.replace); unknown keys are an error."""
    _check_keys(overrides)
    values = {}
    if approach is not None:
        if approach not in APPROACHES:
            raise ValueError(f"unknown approach {approach!r}; choose one of {sorted(APPROACHES)}")
        values.update(APPROACHES[approach])
    values.update(overrides)
    return EnvConfig().replace(**values)


def env_config_from_dict(saved: dict) -> EnvConfig:
    """The EnvConfig of a run folder's config.json "env" entry: nested ({"robot": ...,
    "action": {...}, ...}, this layout) or flat ({"robot": ..., "xi": ..., ...}, run
    folders written before the split); JSON lists become tuples. Missing keys take their
    defaults; unknown keys are an error."""
    changes = {}
    for key, value in saved.items():
        if key in SECTIONS and isinstance(value, dict):
            wrong = sorted(set(value) - {f.name for f in dataclasses.fields(SECTIONS[key])})
            if wrong:
                raise ValueError(f"unknown {SECTIONS[key].__name__} key(s) {wrong} in EnvConfig.{key}")
            changes.update(value)
        else:
            changes[key] = value
    return EnvConfig().replace(**{k: tuple(v) if isinstance(v, list) else v for k, v in changes.items()})


__all__ = ["EnvConfig", "ActionConfig", "ObservationConfig", "RewardConfig", "DisturbanceConfig",
           "CurriculumConfig", "EvaluationConfig", "ResidualConfig", "SECTIONS", "FIELD_SECTION",
           "APPROACHES", "TRAINING_PLANS", "VALIDATION_PLANS", "PUSH_DIRECTIONS_DEG", "FLAT_PUSH_BODIES",
           "make_env_config", "env_config_from_dict"]
