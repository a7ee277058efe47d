"""The shared config validation (hrp4_mjx/control/validation.py): every config class names the
class, the field and the bad value in one ValueError."""

import math

import pytest

from hrp4_mjx.control import validation as v
from hrp4_mjx.control.config import ControllerConfig
from hrp4_mjx.harness.oracle_config import SearchConfig
from hrp4_mjx.rl.env_config import ActionConfig, DisturbanceConfig, EnvConfig, make_env_config


@pytest.mark.parametrize("rule, good, bad", [
    (v.boolean, [True, False], [0, 1, "yes", None]),
    (v.int_at_least(1), [1, 7], [0, -1, 1.0, True, "2"]),
    (v.positive, [1e-9, 3, 2.5], [0, -1, math.inf, math.nan, True, "1"]),
    (v.non_negative, [0, 0.0, 4], [-1e-9, math.inf, math.nan, False]),
    (v.unit_interval, [0, 0.5, 1.0], [-0.1, 1.01, math.nan]),
    (v.half_open_unit, [1e-9, 1.0], [0.0, 1.5]),
    (v.open_interval(0.0, 2.0), [1e-6, 1.999], [0.0, 2.0, math.nan]),
    (v.one_of(("a", "b")), ["a", "b"], ["c", None]),
    (v.optional(v.positive, "off"), [None, 2.0], [0, -1.0]),
])
def test_rules_accept_and_reject_by_hand(rule, good, bad):
    for value in good:
        assert rule(value) is None, value
    for value in bad:
        assert isinstance(rule(value), str), value


@pytest.mark.parametrize("make, message", [
    (lambda: ControllerConfig(horizon=0), "ControllerConfig.horizon = 0: must be an int >= 1"),
    (lambda: ControllerConfig(g=math.nan), "ControllerConfig.g = nan: must be a finite number > 0"),
    (lambda: ControllerConfig(mpc_admm_alpha=2.0),
     r"ControllerConfig.mpc_admm_alpha = 2.0: must be in \(0, 2\)"),
    (lambda: ControllerConfig(mpc_box_soft_weight=-1.0),
     r"ControllerConfig.mpc_box_soft_weight = -1.0: must be None \(a hard box\) or a finite number > 0"),
    (lambda: ControllerConfig(id_linalg="cuda"), "ControllerConfig.id_linalg = 'cuda': choose one of"),
    (lambda: ControllerConfig(first_swing_left=1),
     "ControllerConfig.first_swing_left = 1: must be True or False"),
    (lambda: SearchConfig(candidates=0), "SearchConfig.candidates = 0: must be an int >= 1"),
    (lambda: SearchConfig(max_s=-5), r"SearchConfig.max_s = -5: must be None \(no budget\)"),
    (lambda: SearchConfig(strategy="cem"), "SearchConfig.strategy = 'cem': choose one of"),
    # EnvConfig's sub-configs (more in test_env_config.py), flat keys routed to them
    (lambda: ActionConfig(xi=1.5), r"ActionConfig.xi = 1.5: must be in \[0, 1\]"),
    (lambda: make_env_config(xi=1.5), r"ActionConfig.xi = 1.5: must be in \[0, 1\]"),
    (lambda: DisturbanceConfig(slope_min=0.2),
     "DisturbanceConfig.slope_min = 0.2: must be <= slope_max = 0.12"),
    (lambda: EnvConfig(id_knows_slope="yes"), "EnvConfig.id_knows_slope = 'yes': must be True or False"),
])
def test_configs_name_the_bad_value(make, message):
    with pytest.raises(ValueError, match=message):
        make()


def test_defaults_are_valid():
    ControllerConfig()
    SearchConfig()
    EnvConfig()


def test_bool_rules_cover_exactly_the_bool_fields():
    from hrp4_mjx.rl.training import TrainConfig

    assert v.bool_rules(ControllerConfig) == {"first_swing_left": v.boolean}
    assert set(v.bool_rules(TrainConfig)) == {"normalize_observations", "log_training_metrics",
                                              "zero_action_layer", "action_layer_bias", "run_evals",
                                              "mirror_symmetric", "policy_loss_on_gated_steps"}
    with pytest.raises(ValueError, match="TrainConfig.run_evals = 0: must be True or False"):
        TrainConfig(run_evals=0)
    with pytest.raises(ValueError, match="TrainConfig.action_layer_bias = 1: must be True or False"):
        TrainConfig(action_layer_bias=1)
