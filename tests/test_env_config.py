"""EnvConfig's layout: sub-configs, flat keys routed to them, config.json in both forms,
and one validation mechanism (hrp4_mjx.control.validation) for every class. No env is built."""

import dataclasses
import json

import pytest

from hrp4_mjx.rl import env_config as ec
from hrp4_mjx.rl.env_config import (
    FIELD_SECTION,
    SECTIONS,
    ActionConfig,
    CurriculumConfig,
    DisturbanceConfig,
    EnvConfig,
    EvaluationConfig,
    ObservationConfig,
    ResidualConfig,
    RewardConfig,
    env_config_from_dict,
    make_env_config,
)

TOP_LEVEL = ("robot", "step_timing", "id_knows_slope", "max_agent_steps")


def test_field_names_are_unique_across_sub_configs():
    names = [f.name for f in dataclasses.fields(EnvConfig) if f.name not in SECTIONS]
    for cls in SECTIONS.values():
        names += [f.name for f in dataclasses.fields(cls)]
    assert len(names) == len(set(names)), sorted(n for n in names if names.count(n) > 1)
    assert not set(names) & set(SECTIONS)  # a flat key never names a sub-config
    assert tuple(FIELD_SECTION) == tuple(names)
    assert {f.name for f in dataclasses.fields(EnvConfig)} == set(TOP_LEVEL) | set(SECTIONS)
    # the flat EnvConfig's fields, all kept (70 + step_timing_bound, slope_box, flat_fraction,
    # gate_open_cost, flat_push_force_min/max, flat_push_probability, gate_open_cost_slope,
    # slope_box_mirrored, timing_change_cost, floor_tilt_obs, flat_push_direction_extra,
    # flat_push_body, gate_open_cost_after_push, gate_push_window, act_after_push_window,
    # flat_push_once, flat_push_from_step, residual_kind, force_threshold, force_window,
    # residual_hold)
    assert len(names) == 92


def test_layout_of_the_sub_configs():
    assert {name: cls.__name__ for name, cls in SECTIONS.items()} == {
        "action": "ActionConfig", "observation": "ObservationConfig", "reward": "RewardConfig",
        "disturbance": "DisturbanceConfig", "levels": "CurriculumConfig", "evaluation": "EvaluationConfig",
        "residual": "ResidualConfig"}
    expect = {"ticks_per_step": "action", "anti_collision": "action", "collision_box_y": "action",
              "frame_stack": "observation", "terminate_on_mpc_failure": "reward", "reward_floor": "reward",
              "push_ticks": "disturbance", "slope_max": "disturbance", "curriculum": "levels",
              "training_plans": "levels", "force_full_level": "levels", "eval_plan": "evaluation",
              "fixed_slope_y": "evaluation", "residual_gate": "residual", "max_agent_steps": None}
    assert {k: FIELD_SECTION[k] for k in expect} == expect


def test_flat_keys_route_to_their_sub_config():
    cfg = make_env_config("hybrid", xi=0.5, frame_stack=2, w_height=0.3, push_ticks=2, start_level=3,
                          eval_plan="straight", residual_window=7, max_agent_steps=40)
    assert cfg.action == ActionConfig(xi=0.5, gate=True)
    assert cfg.observation == ObservationConfig(frame_stack=2)
    assert cfg.reward == RewardConfig(w_height=0.3)
    assert cfg.disturbance == DisturbanceConfig(push_ticks=2)
    assert cfg.levels == CurriculumConfig(start_level=3)
    assert cfg.evaluation == EvaluationConfig(eval_plan="straight")
    assert cfg.residual == ResidualConfig(residual_window=7)
    assert cfg.max_agent_steps == 40 and cfg.robot == "hrp4"
    # flat() is the inverse; replace takes flat keys or sub-configs (then flat keys on top)
    assert EnvConfig().replace(**cfg.flat()) == cfg == make_env_config(None, **cfg.flat())
    assert set(cfg.flat()) == set(FIELD_SECTION)
    other = cfg.replace(action=ActionConfig(xi=0.1, learn_xi=True), xi_max=0.8)
    assert other.action == ActionConfig(xi=0.1, learn_xi=True, xi_max=0.8)
    assert other.observation is cfg.observation
    hash(cfg)  # a static jit argument


def test_unknown_keys_and_old_flat_attributes_are_clear_errors():
    with pytest.raises(ValueError, match=r"unknown EnvConfig key\(s\) \['not_a_key'\]; valid keys: "):
        make_env_config(not_a_key=1)
    with pytest.raises(ValueError, match="unknown EnvConfig key"):
        EnvConfig().replace(actions=ActionConfig())
    with pytest.raises(AttributeError, match=r"EnvConfig.action.action_bound \(ActionConfig\)"):
        EnvConfig().action_bound  # noqa: B018
    with pytest.raises(AttributeError, match="nope"):
        EnvConfig().nope  # noqa: B018
    with pytest.raises(ValueError, match="EnvConfig.action = 3: must be an ActionConfig"):
        EnvConfig(action=3)
    with pytest.raises(ValueError, match="EnvConfig.levels = 'x': must be a CurriculumConfig"):
        EnvConfig().replace(levels="x", start_level=2)


@pytest.mark.parametrize("make, message", [
    (lambda: make_env_config(xi=1.5), r"ActionConfig.xi = 1.5: must be in \[0, 1\]"),
    (lambda: ActionConfig(xi_min=0.8, xi_max=0.2), "ActionConfig.xi_min = 0.8: must be <= xi_max = 0.2"),
    (lambda: make_env_config(ticks_per_step=0), "ActionConfig.ticks_per_step = 0: must be an int >= 1"),
    (lambda: make_env_config(collision_box_x=-1.0),
     r"ActionConfig.collision_box_x = -1.0: must be None \(from the robot's sole\) or a finite number > 0"),
    (lambda: make_env_config(gate=1), "ActionConfig.gate = 1: must be True or False"),
    (lambda: make_env_config(frame_stack=0), "ObservationConfig.frame_stack = 0: must be an int >= 1"),
    (lambda: make_env_config(terminate_on_mpc_failure=1),
     "RewardConfig.terminate_on_mpc_failure = 1: must be True or False"),
    (lambda: make_env_config(w_footstep_close=-1.0),
     r"RewardConfig.w_footstep_close = -1.0: must be None \(= w_footstep\) or a finite number >= 0"),
    (lambda: make_env_config(sigma_vel_ref=0.0),
     "RewardConfig.sigma_vel_ref = 0.0: must be a finite number > 0"),
    (lambda: make_env_config(push_probability=-0.1),
     r"DisturbanceConfig.push_probability = -0.1: must be in \[0, 1\]"),
    (lambda: make_env_config(push_force_min=200.0),
     "DisturbanceConfig.push_force_min = 200.0: must be <= push_force_max = 150.0"),
    (lambda: make_env_config(start_level=101),
     r"CurriculumConfig.start_level = 101: must be in \[0, max_level = 100\]"),
    (lambda: make_env_config(training_plans=("spot", "validation")),
     "CurriculumConfig.training_plans = .*'validation' is a validation plan"),
    (lambda: make_env_config(eval_plan="moonwalk"), "EvaluationConfig.eval_plan = 'moonwalk': unknown plan"),
    (lambda: make_env_config(fixed_slope_x=0.1), "EvaluationConfig.fixed_slope_x = 0.1: .* set together"),
    (lambda: make_env_config(fixed_slope_x=0.6, fixed_slope_y=0.0),
     r"EvaluationConfig.fixed_slope_x = 0.6: must be a finite angle within \(-0.5, 0.5\) rad"),
    (lambda: make_env_config(residual_window=0), "ResidualConfig.residual_window = 0: must be an int >= 1"),
    (lambda: make_env_config(max_agent_steps=0), "EnvConfig.max_agent_steps = 0: must be an int >= 1"),
    (lambda: make_env_config(step_timing="fast"), "EnvConfig.step_timing = 'fast': unknown step timing"),
    (lambda: make_env_config(robot="atlas"), "EnvConfig.robot = 'atlas': unknown robot"),
])
def test_every_class_names_the_bad_value(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_every_bool_field_is_checked():
    for cls in (EnvConfig, *SECTIONS.values()):
        for f in dataclasses.fields(cls):
            if f.type == "bool":
                with pytest.raises(ValueError, match=f"{cls.__name__}.{f.name} = 0: must be True or False"):
                    EnvConfig().replace(**{f.name: 0})


def test_config_json_nested_and_flat_give_the_same_config():
    cfg = make_env_config("approach4_L", frame_stack=3, start_level=4, training_plans=("spot", "forward"),
                          fixed_slope_x=0.01, fixed_slope_y=-0.02, slope_box=(0.04, 0.07, -0.02, 0.01))
    nested = json.loads(json.dumps(dataclasses.asdict(cfg)))  # what train() writes
    assert nested["action"]["xi"] == 0.9 and nested["levels"]["training_plans"] == ["spot", "forward"]
    assert nested["disturbance"]["slope_box"] == [0.04, 0.07, -0.02, 0.01]
    flat = json.loads(json.dumps(cfg.flat()))  # a run folder written before the sub-configs
    assert "xi" in flat and "action" not in flat
    assert env_config_from_dict(nested) == cfg == env_config_from_dict(flat)
    # small hand-written ones: missing keys take their defaults
    small_flat = {"robot": "hrp4", "xi": 0.5, "gate": True, "frame_stack": 2, "training_plans": ["spot"]}
    small_nested = {"robot": "hrp4", "action": {"xi": 0.5, "gate": True}, "observation": {"frame_stack": 2},
                    "levels": {"training_plans": ["spot"]}}
    want = make_env_config(xi=0.5, gate=True, frame_stack=2, training_plans=("spot",))
    assert env_config_from_dict(small_flat) == want == env_config_from_dict(small_nested)
    assert env_config_from_dict({}) == EnvConfig()
    with pytest.raises(ValueError, match=r"unknown EnvConfig key\(s\) \['old_key'\]"):
        env_config_from_dict({"old_key": 1})
    with pytest.raises(ValueError,
                       match=r"unknown ActionConfig key\(s\) \['frame_stack'\] in EnvConfig.action"):
        env_config_from_dict({"action": {"frame_stack": 2}})


def test_presets_and_scenarios_stay_flat():
    from hrp4_mjx.harness.scenarios import SCENARIOS, scenario_config

    for overrides in (*ec.APPROACHES.values(), *SCENARIOS.values()):
        assert set(overrides) <= set(FIELD_SECTION)
    assert scenario_config("sim5_pushes", "hybrid").action == ActionConfig(gate=True, anti_collision=True)


def test_action_layout_orders_the_optional_entries():
    from hrp4_mjx.rl.env import FootstepEnv, action_layout, timing_entry

    every = make_env_config("hybrid", learn_xi=True, step_timing_bound=15)
    assert action_layout(every) == {"dx": 0, "dy": 1, "dtheta": 2, "xi": 3, "timing": 4, "gate": 5}
    assert timing_entry(every) == 4 and FootstepEnv.sizes_only(every)["action_size"] == 6
    assert action_layout(make_env_config("approach3_timing"))["timing"] == 3
    plain = make_env_config("approach3")
    assert timing_entry(plain) is None and FootstepEnv.sizes_only(plain)["action_size"] == 3
