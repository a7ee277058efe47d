"""Scenario configs equal the report's parameters (section 4)."""

import math

import pytest

from hrp4_mjx.harness.scenarios import SCENARIOS, scenario_config
from hrp4_mjx.rl import curriculum


def test_scenarios_match_the_report():
    for name in SCENARIOS:
        cfg = scenario_config(name)
        lo, hi = curriculum.push_force_range(cfg.levels.start_level, cfg)
        if name in ("sim5_slope", "sim1_quiet"):
            assert cfg.disturbance.push_probability == 0.0
        else:
            assert cfg.disturbance.push_probability == 0.03 and (lo, hi) == (50.0, 150.0)
        assert not cfg.levels.curriculum and cfg.disturbance.disturbances
    assert scenario_config("sim1").evaluation.eval_plan == "straight"
    quiet = scenario_config("sim1_quiet")  # Sim 1 without its pushes, nothing else changed
    assert {k: v for k, v in quiet.flat().items() if k != "push_probability"} == {
        k: v for k, v in scenario_config("sim1").flat().items() if k != "push_probability"}
    assert scenario_config("sim2").evaluation.eval_plan == "spot"
    assert scenario_config("sim4").evaluation.eval_plan == "validation"
    sim3 = scenario_config("sim3")
    assert sim3.evaluation.eval_plan == "straight"
    assert math.degrees(sim3.evaluation.fixed_slope_x) == pytest.approx(3.0)
    assert math.degrees(sim3.evaluation.fixed_slope_y) == pytest.approx(1.0)
    hard = scenario_config("sim3_hard")  # Sim 3 with its slope scaled up, nothing else changed
    from hrp4_mjx.harness.scenarios import SIM3_HARD_SCALE
    assert SIM3_HARD_SCALE > 1.0
    assert math.degrees(hard.evaluation.fixed_slope_x) == pytest.approx(3.0 * SIM3_HARD_SCALE)
    assert math.degrees(hard.evaluation.fixed_slope_y) == pytest.approx(1.0 * SIM3_HARD_SCALE)
    assert {k: v for k, v in hard.flat().items() if not k.startswith("fixed_slope")} == {
        k: v for k, v in sim3.flat().items() if not k.startswith("fixed_slope")}
    assert sim3.disturbance.push_ticks == 1  # the report's one-step pushes
    for name in ("sim1", "sim2", "sim4", "sim5_pushes"):
        assert scenario_config(name).evaluation.fixed_slope_x == 0.0
    assert all(scenario_config(name).action.anti_collision for name in ("sim5_pushes", "sim5_slope"))
    assert not scenario_config("sim4").action.anti_collision
    assert scenario_config("sim3", "hybrid").action.gate


def test_bad_scenario_names_and_eval_settings():
    with pytest.raises(ValueError, match="sim9"):
        scenario_config("sim9")
    from hrp4_mjx.rl.env_config import make_env_config

    with pytest.raises(ValueError, match="eval_plan"):
        make_env_config(eval_plan="moonwalk")
    with pytest.raises(ValueError, match="together"):
        make_env_config(fixed_slope_x=0.1)
