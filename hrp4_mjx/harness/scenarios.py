"""The report's evaluation scenarios (section 4) as named EnvConfig overrides (flat keys,
routed to their sub-configs by make_env_config).

Pushes as in the report: 50-150 N with 3% probability per agent step (full range: the
curriculum is off and its level fixed where the push range is full), on the torso, the
base or the swing foot, each lasting the env's `push_ticks` (default 1 tick = 10 ms, the
report's one physics step). Slopes are gravity tilts (rad about x, about y), known to the
whole-body ID (`EnvConfig.id_knows_slope`). Every scenario runs with the env's defaults
otherwise: the report's step timing (40 / 30 / 150) and episodes ended by the physics.
"""

from __future__ import annotations

import math

from hrp4_mjx.rl.env_config import CurriculumConfig, EnvConfig, make_env_config

# Sim 3's slope (deg about x, about y), and the factor that makes it `sim3_hard`: the
# smallest scale on the grid 1.1, 1.2, ... at which the nominal controller fails at least
# 90% of Sim 3's episodes (256 episodes per scale; docs/evaluation.md). It is the
# scenario where a footstep policy must show what it adds.
SIM3_SLOPE_DEG = (3.0, 1.0)
SIM3_HARD_SCALE = 1.2

_PUSHES = dict(disturbances=True, push_probability=0.03, push_force_min=50.0, push_force_max=150.0,
               curriculum=False, start_level=CurriculumConfig.force_full_level)
_FLAT = dict(fixed_slope_x=0.0, fixed_slope_y=0.0)
_NO_PUSHES = dict(push_probability=0.0)

SCENARIOS = {
    "sim1": dict(eval_plan="straight", **_PUSHES, **_FLAT),
    # Sim 1 without pushes: quiet walking, where a footstep policy should leave the plan
    # alone (the hybrid's "good tracking")
    "sim1_quiet": dict(eval_plan="straight", **{**_PUSHES, **_NO_PUSHES}, **_FLAT),
    "sim2": dict(eval_plan="spot", **_PUSHES, **_FLAT),
    "sim3": dict(eval_plan="straight", **_PUSHES, fixed_slope_x=math.radians(SIM3_SLOPE_DEG[0]),
                 fixed_slope_y=math.radians(SIM3_SLOPE_DEG[1])),
    "sim3_hard": dict(eval_plan="straight", **_PUSHES,
                      fixed_slope_x=math.radians(SIM3_HARD_SCALE * SIM3_SLOPE_DEG[0]),
                      fixed_slope_y=math.radians(SIM3_HARD_SCALE * SIM3_SLOPE_DEG[1])),
    "sim4": dict(eval_plan="validation", **_PUSHES, **_FLAT),
    "sim5_pushes": dict(eval_plan="validation", anti_collision=True, **_PUSHES, **_FLAT),
    "sim5_slope": dict(eval_plan="validation", anti_collision=True, **{**_PUSHES, **_NO_PUSHES},
                       fixed_slope_x=math.radians(3.0), fixed_slope_y=math.radians(1.0)),
}


def scenario_config(name: str, approach: str = "approach3", **overrides) -> EnvConfig:
    """EnvConfig of a scenario for an approach (the agent's action layout)."""
    if name not in SCENARIOS:
        raise ValueError(f"unknown scenario {name!r}; choose one of {sorted(SCENARIOS)}")
    return make_env_config(approach, **{**SCENARIOS[name], **overrides})
