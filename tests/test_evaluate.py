"""Scenario evaluation and sweeps (hrp4_mjx/harness/evaluate.py) on tiny batches, CPU."""

import math
import os

import jax.numpy as jnp
import numpy as np
import pytest

from hrp4_mjx.harness import evaluate, plots
from hrp4_mjx.rl.env_config import make_env_config
from hrp4_mjx.rl.observation import OBS_LAYOUT
from hrp4_mjx.rl.terminations import TERMINATIONS

STEPS = 24  # agent steps per episode (2.4 s): short episodes end by max_agent_steps


def test_wilson_interval_hand_values():
    # textbook values of the 95% Wilson score interval
    lo, hi = evaluate.wilson_interval(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    lo, hi = evaluate.wilson_interval(0, 10)
    assert lo == 0.0 and hi == pytest.approx(0.2775, abs=1e-4)
    lo, hi = evaluate.wilson_interval(256, 256)
    assert hi == 1.0 and lo == pytest.approx(0.98522, abs=1e-4)


def test_limits_stop_at_the_first_failure():
    values = [0.0, 1.0, 2.0, 3.0]
    out = evaluate._limits(values, [True, True, False, True], [True, True, True, False])
    assert out == {"all": 1.0, "any": 2.0}


def test_slope_directions_follow_tilted_gravity():
    from hrp4_mjx.control.disturbances import tilted_gravity

    for direction, downhill in (("+X", (-1, 0)), ("-X", (1, 0)), ("+Y", (0, -1)), ("-Y", (0, 1))):
        tx, ty = evaluate.slope_for_direction(direction, 0.1)
        g = np.asarray(tilted_gravity(9.81, tx, ty))
        # gravity's tangential pull points downhill, i.e. opposite to the rising direction
        assert np.sign(g[:2]).tolist() == [float(v) for v in downhill]
    with pytest.raises(ValueError, match="up"):
        evaluate.slope_for_direction("up", 0.1)


def test_an_evaluation_keeps_what_the_agent_is():
    """robot, step timing, the action and observation sub-configs (and approach 4's reward
    switch) come from the agent's config; everything else from the defaults and the
    scenario; explicit overrides win over both."""
    import dataclasses

    from hrp4_mjx.rl.env_config import CurriculumConfig, RewardConfig

    own = make_env_config("approach4_L", frame_stack=3, xi=0.5, ticks_per_step=5, collision_box_x=0.3,
                          collision_box_y=0.2, anti_collision=True, use_ang_mom_reward=False,
                          step_timing="reference", push_probability=0.5, start_level=3, w_height=7.0,
                          residual_window=9, max_agent_steps=77)
    agent = evaluate.Agent(name="own", env_cfg=own, act=None)
    cfg = evaluate.scenario_env_config(agent, "sim1", frame_stack=2)
    assert cfg.action == own.action  # anti_collision included (before: the default, unless the scenario's)
    assert cfg.observation == dataclasses.replace(own.observation, frame_stack=2)
    assert (cfg.robot, cfg.step_timing) == (own.robot, "reference")
    assert cfg.reward == RewardConfig(use_ang_mom_reward=False)  # only the switch, not w_height
    assert cfg.levels == CurriculumConfig(curriculum=False, start_level=30)
    assert cfg.disturbance.push_probability == 0.03 and cfg.evaluation.eval_plan == "straight"
    assert cfg.residual.residual_window == 5 and cfg.max_agent_steps == 1000
    default = evaluate.nominal_agent("hybrid")
    assert evaluate.scenario_env_config(default, "sim5_pushes").action.anti_collision  # the scenario's
    assert evaluate.agent_env_config(default, xi=0.1).action.xi == 0.1


def _forward_agent(value=0.25):
    """A constant action: every footstep from the next on displaced forward."""
    base = evaluate.nominal_agent()

    def act(obs, key):
        return jnp.zeros(obs.shape[:-1] + (3,)).at[..., 0].set(value)

    def gate_prob(obs):  # a p(act) that varies along the walk: the swing phase left
        return 0.1 + 0.8 * OBS_LAYOUT.get(obs, "swing_remaining")[..., 0]
    return evaluate.Agent(name="forward", env_cfg=base.env_cfg, act=act, gate_prob=gate_prob)


@pytest.fixture(scope="module")
def episodes():
    """3 episodes on the straight plan, flat, no random pushes: ep 1 is pushed with 400 N
    on the torso at agent step 8 for 0.1 s (10 ticks, not the 1-tick default: an impulse
    it cannot survive); all three displace their footsteps forward."""
    cfg = make_env_config("approach3", eval_plan="straight", disturbances=True, push_probability=0.0,
                          curriculum=False, fixed_slope_x=0.0, fixed_slope_y=0.0, max_agent_steps=STEPS,
                          push_ticks=10)
    push = evaluate.ForcedPush(step=np.array([-1, 8, -1]),
                               force=np.array([[0.0, 0, 0], [0.0, 400.0, 0], [0.0, 0, 0]]), body=0)
    res = evaluate.run_episodes(cfg, _forward_agent(), 3, seed=0, record=3, forced_push=push, chunk=12)
    return res, evaluate.summarize(res)


def test_episodes_end_once_and_are_counted(episodes):
    res, m = episodes
    assert res["finished"].all() and m["episodes"] == 3 and m["unfinished"] == 0
    # eps 0 and 2 survive to max_agent_steps (success, counted as timeouts); ep 1 falls
    assert res["success"].tolist() == [1.0, 0.0, 1.0]
    assert res["steps"][0] == STEPS and res["steps"][2] == STEPS and res["steps"][1] < STEPS
    assert m["successes"] == 2 and m["timeouts"] == 2
    assert sum(m["falls_by_reason"].values()) >= 1
    # the one failure by name: episode 1, the steps it ran, every reason it was counted under
    [failed] = m["failed_episodes"]
    assert failed["episode"] == 1 and failed["agent_steps"] == res["steps"][1] < STEPS
    assert failed["reasons"] and all(m["falls_by_reason"][r] == 1 for r in failed["reasons"])
    lo, hi = m["success_rate_ci95"]
    assert lo < 2 / 3 < hi


def test_one_episode_of_a_scenario_by_its_index():
    """`first_episode` runs episode e of a seed alone, the same episode as in a larger
    evaluation (strong random pushes make each episode its own; the nominal controller is
    deterministic), and names its failure with its index in that evaluation."""
    agent = evaluate.nominal_agent()
    rough = dict(max_agent_steps=STEPS, push_probability=0.3, push_force_min=300.0,
                 push_force_max=600.0, push_ticks=10)
    both, res_both = evaluate.run_scenario(agent, "sim1", 2, seed=3, chunk=12, **rough)
    alone, res_alone = evaluate.run_scenario(agent, "sim1", 1, seed=3, chunk=12, first_episode=1, **rough)
    assert res_both["return"][0] != pytest.approx(res_both["return"][1])  # two different episodes
    assert res_alone["return"][0] == pytest.approx(res_both["return"][1], rel=1e-5)
    assert res_alone["steps"][0] == res_both["steps"][1]
    assert alone["first_episode"] == 1 and "first_episode" not in both
    assert alone["failed_episodes"] == [f for f in both["failed_episodes"] if f["episode"] == 1]
    assert alone["failed_episodes"], "10-tick pushes of 300-600 N at 30% per step should fell it"
    with pytest.raises(ValueError, match="first_episode must be >= 0, got -1"):
        evaluate.run_scenario(agent, "sim1", 1, first_episode=-1)


def test_interventions_and_footstep_deviation(episodes):
    res, m = episodes
    # a constant non-zero action acts on every agent step of every episode
    assert np.array_equal(res["interventions"], res["steps"])
    assert m["intervention_fraction"] == pytest.approx(1.0)
    # forward displacement of 0.25 * 0.02 m per step, cumulative on the next footsteps
    assert res["footstep_dev_max"][0] > 0.005
    assert m["footstep_deviation_m"]["max"] <= 0.2 * math.sqrt(2) + 1e-6  # saturation


def test_episode_returns_by_hand(episodes):
    """The return and its terms, against hand values: r_state pays alive_bonus on every
    agent step of a surviving episode, and on the failing one every step but the last,
    which is charged terminated_penalty x its worst reason's multiplier; the return is the
    sum of the terms where no step is floored."""
    res, m = episodes
    rc = make_env_config().reward
    for e in (0, 2):
        assert res["reward/state"][e] == pytest.approx(rc.alive_bonus * STEPS, rel=1e-6)
    worst = min(rc.terminated_penalty * getattr(rc, t.penalty_field) for t in TERMINATIONS
                if res[f"reason/{t.name}"][1] > 0)
    assert res["reward/state"][1] == pytest.approx(rc.alive_bonus * (res["steps"][1] - 1) + worst, rel=1e-6)
    terms = sum(res[f"reward/{k}"] for k in evaluate.REWARD_TERMS)
    np.testing.assert_allclose(res["return"], terms, rtol=1e-5, atol=1e-3)
    assert m["return_per_episode"]["mean"] == pytest.approx(float(np.mean(res["return"])), rel=1e-6)
    assert m["swing_change_ticks"] == {"mean": 0.0, "max": 0.0}  # no timing action
    assert m["return_per_episode"]["state"] == pytest.approx(float(np.mean(res["reward/state"])), rel=1e-6)


def test_swing_changes_of_a_timing_action():
    """A constant step-timing entry of +1 lengthens every swing it can reach by exactly
    the bound (15 ticks), and nothing else; without a timing action nothing changes."""
    base = evaluate.nominal_agent("approach3_timing")
    bound = base.env_cfg.action.step_timing_bound

    def act(obs, key):
        return jnp.zeros(obs.shape[:-1] + (4,)).at[..., 3].set(1.0)
    agent = evaluate.Agent(name="slow", env_cfg=base.env_cfg, act=act)
    cfg = evaluate.agent_env_config(agent, eval_plan="straight", disturbances=False, max_agent_steps=24)
    res = evaluate.run_episodes(cfg, agent, 1, seed=0, record=1, chunk=12)
    assert res["swing_change_ticks_max"][0] == bound
    # by hand: the straight plan's initial double support lasts 140 ticks, then 40 + 30 per
    # step, lengthened to 55 + 30; in 240 ticks steps 1 and 2 begin (ticks 140, 225) and
    # step 3 is the next not begun: 3 swings changed by the bound, over the plan's steps
    assert res["swing_change_ticks_mean"][0] * res["num_steps"][0] == pytest.approx(3 * bound, rel=1e-6)
    change = res["plan_ss_ticks"][0] - res["nominal_ss_ticks"][0]  # the recorded episode's, per step
    assert sorted(change.tolist())[-3:] == [bound] * 3 and np.count_nonzero(change) == 3


def test_residual_observer_flags_the_push_and_stays_quiet_otherwise(episodes):
    res, m = episodes
    det = res["detect"]
    assert det["pushes"].tolist() == [0, 1, 0]
    window = make_env_config().residual.residual_window
    # ep 1: the 400 N push is flagged, no earlier than the window allows
    assert det["detected"][1] == 1
    assert window - 1 <= det["delay_sum"][1] <= 30
    # no flag on the undisturbed episodes' ticks
    assert det["quiet_flags"][0] == 0 and det["quiet_flags"][2] == 0 and det["quiet_ticks"][0] > 0
    assert m["residual_observer"]["pushes_detected"] == 1


def test_gate_p_act_after_pushes_and_on_quiet_walking(episodes):
    """The summary's p(act) by context equals a hand loop over the recorded traces: ep 1
    is pushed in agent step 8, so steps 9-13 are "after the push" and steps 0-8 (before
    any push) quiet; eps 0 and 2 are quiet throughout."""
    res, m = episodes
    tr = res["trace"]
    p, live = tr["p_act"], tr["live"].astype(bool)
    assert np.ptp(p[0][live[0]]) > 0.3  # the stand-in p(act) does vary
    after = [p[1, i] for i in range(9, 9 + evaluate.GATE_AFTER_PUSH) if live[1, i]]
    quiet = list(p[0][live[0]]) + list(p[2][live[2]]) + [p[1, i] for i in range(9) if live[1, i]]
    g = m["gate_p_act"]
    assert g["after_push_steps"] == len(after) >= 1 and g["quiet_steps"] == len(quiet)
    assert g["after_push"] == pytest.approx(np.mean(after), rel=1e-5)
    assert g["quiet"] == pytest.approx(np.mean(quiet), rel=1e-5)
    assert g["ratio"] == pytest.approx(np.mean(after) / np.mean(quiet), rel=1e-5)
    lo, hi = g["ratio_ci95"]  # 3 episodes: a wide interval, but one from these episodes
    assert 0 < lo <= hi and g["ratio_ci_resamples"] == evaluate.GATE_RATIO_RESAMPLES


def _gate_episodes(rng, episodes, ratio, spread=0.6, quiet_steps=200, p_quiet=0.01):
    """Per-episode p(act) sums of a simulated hybrid whose p(act) after a push is `ratio`
    times its quiet one in every episode, with an episode effect exp(N(0, spread)) shared
    by both (one episode's state makes all its steps alike) and Poisson(2) pushes of 5
    steps each; step noise is uniform about the episode's mean."""
    scale = np.exp(rng.normal(0.0, spread, episodes))
    after_n = 5.0 * rng.poisson(2.0, episodes)
    quiet_n = np.full(episodes, float(quiet_steps))
    # a sum of n steps, each mean m (1 +- 0.5 uniform): mean n m, variance n m^2 / 12
    def steps_sum(n, m):
        return n * m + np.sqrt(n / 12.0) * m * rng.standard_normal(episodes)
    return (steps_sum(after_n, ratio * p_quiet * scale), after_n,
            steps_sum(quiet_n, p_quiet * scale), quiet_n)


def test_gate_ratio_interval_covers_the_true_ratio():
    """The episode bootstrap's 95% interval holds the simulated hybrid's true ratio (2) in
    about 95% of 150 independent 256-episode evaluations: the binomial's 99.9% band for
    150 trials at 0.95 is 134-148 covered."""
    rng = np.random.default_rng(7)
    covered = 0
    for trial in range(150):
        lo, hi = evaluate.gate_ratio_interval(*_gate_episodes(rng, 256, 2.0), resamples=400, seed=trial)
        covered += lo <= 2.0 <= hi
    assert 134 <= covered <= 148, covered


def test_gate_ratio_interval_exact_cases():
    """Identical episodes: every resample is the whole, so the interval is the point;
    seeded, so the same episodes give the same interval; too few episodes or an empty
    context give None; arrays of different lengths are refused."""
    ones = np.ones(6)
    lo, hi = evaluate.gate_ratio_interval(0.3 * ones, 5 * ones, 0.1 * ones, 10 * ones)
    assert lo == pytest.approx((0.3 / 5) / (0.1 / 10)) and hi == pytest.approx(lo)
    sims = _gate_episodes(np.random.default_rng(1), 64, 2.0)
    assert evaluate.gate_ratio_interval(*sims, seed=3) == evaluate.gate_ratio_interval(*sims, seed=3)
    assert evaluate.gate_ratio_interval([0.2], [5], [0.1], [10]) is None
    assert evaluate.gate_ratio_interval(np.zeros(4), np.zeros(4), ones[:4], ones[:4]) is None
    with pytest.raises(ValueError, match="differ in length"):
        evaluate.gate_ratio_interval(ones, ones, ones, ones[:5])


def test_push_sweep_gate_stats_split_by_force():
    """A push sweep's p(act) per force pools the episodes of that force over directions
    and phases, and nothing else: hand sums on a 2-direction x 2-force x 2-episode grid."""
    grid = evaluate.push_sweep_grid([100.0, 300.0], 2, directions=2)
    # episode order: direction-major, then force, then episode (grid.points x episodes):
    # the 100 N episodes are 0, 1, 4 and 5, the 300 N ones 2, 3, 6 and 7
    after_sum = np.array([0.1, 0.2, 1.0, 2.0, 0.3, 0.4, 3.0, 4.0])
    after_n = np.array([1, 1, 2, 2, 1, 1, 2, 2], float)
    quiet_sum = np.array([1.0, 1.0, 0.5, 0.5, 1.0, 1.0, 0.5, 0.5])
    quiet_n = np.array([10, 10, 5, 5, 10, 10, 5, 5], float)
    res = dict(p_act_after_push_sum=after_sum, p_act_after_push_n=after_n,
               p_act_quiet_sum=quiet_sum, p_act_quiet_n=quiet_n)
    rows = evaluate.push_gate_stats_by_force(grid, res)
    assert [r["force_n"] for r in rows] == [100.0, 300.0]
    low, high = rows
    assert grid.episodes == 8
    assert low["after_push"] == pytest.approx(1.0 / 4) and low["after_push_steps"] == 4
    assert low["quiet"] == pytest.approx(4.0 / 40) and low["quiet_steps"] == 40
    assert high["after_push"] == pytest.approx(10.0 / 8) and high["quiet"] == pytest.approx(2.0 / 20)
    assert high["ratio"] == pytest.approx((10.0 / 8) / (2.0 / 20))
    res.update(interventions=np.array([0, 2, 4, 6, 0, 0, 8, 2], float),
               detect={"detected": np.array([0, 1, 1, 1, 0, 0, 1, 1]),
                       "missed": np.array([1, 0, 0, 0, 1, 1, 0, 0])})
    low, high = evaluate.push_acting_by_force(grid, res)
    assert low == {"force_n": 100.0, "acting_steps_per_episode": 0.5,
                   "pushes_flagged": 1, "pushes_missed": 3}
    assert high == {"force_n": 300.0, "acting_steps_per_episode": 5.0,
                    "pushes_flagged": 4, "pushes_missed": 0}


def test_push_sweep_records_the_gate_of_a_hybrid_only():
    """sweep_push end to end with the stand-in gate: per force, the 5 agent steps after
    the push in step 6 (7-11: the agent sees a push from the next step on) and the 7 up to
    and in it (steps 0-6; none of the 14 is more than 20 after it), for each of the 2
    episodes (2 directions) of a force, both survived; the nominal controller (no gate)
    gets no gate record."""
    sw = evaluate.sweep_push(_forward_agent(0.0), [0.0, 50.0], 1, directions=2, push_step=6,
                             phases=1, max_agent_steps=14)
    assert all(r["successes"] == 1 for r in sw["table"]), sw["table"]
    rows = sw["gate_p_act_by_force"]
    assert [r["force_n"] for r in rows] == [0.0, 50.0]
    for r in rows:
        assert r["after_push_steps"] == 2 * evaluate.GATE_AFTER_PUSH and r["quiet_steps"] == 2 * 7
        assert 0.1 <= r["after_push"] <= 0.9 and 0.1 <= r["quiet"] <= 0.9  # the stand-in's range
        assert r["ratio"] == pytest.approx(r["after_push"] / r["quiet"])
    assert sw["residual_gate"] is False
    # the zero action never displaces a footstep; the push at tick 60 of 140 is neither
    # flagged nor missed by the end (the observer's horizon is 100 ticks)
    assert sw["acting_by_force"] == [{"force_n": f, "acting_steps_per_episode": 0.0, "pushes_flagged": 0,
                                      "pushes_missed": 0} for f in (0.0, 50.0)]
    gated = evaluate.sweep_push(evaluate.nominal_agent(), [0.0], 1, directions=1, push_step=6,
                                max_agent_steps=8, residual_gate=True, residual_threshold=0.005)
    assert "gate_p_act_by_force" not in gated
    assert gated["residual_gate"] is True and gated["residual_threshold"] == 0.005


def test_traces_and_plots(episodes, tmp_path):
    res, _ = episodes
    tr = res["trace"]
    assert tr["com_pos"].shape[:3] == (3, tr["live"].shape[1], 10)
    assert tr["live"][0].sum() == STEPS
    assert tr["push_active"][1].any() and not tr["push_active"][0].any()
    f_path, t_path = tmp_path / "footsteps.png", tmp_path / "ts.png"
    plots.plot_scenario_footsteps(f_path, res, 1, title="test")
    plots.plot_time_series(t_path, res, 1, threshold=0.02)
    for p in (f_path, t_path):
        assert os.path.getsize(p) > 10_000


def test_slope_sweep_on_a_tiny_grid_yields_a_polygon(tmp_path):
    agent = evaluate.nominal_agent()
    sw = evaluate.sweep_slope(agent, [0.0, 25.0], 1, plan="straight", directions=("+X", "-Y"),
                              max_agent_steps=12)
    assert {row["direction"] for row in sw["table"]} == {"+X", "-Y"}
    by = {(r["direction"], r["angle_deg"]): r["successes"] for r in sw["table"]}
    # flat ground is walked, a 25 degree slope is not (in either direction)
    assert by[("+X", 0.0)] == 1 and by[("-Y", 0.0)] == 1
    assert by[("+X", 25.0)] == 0 and by[("-Y", 25.0)] == 0
    assert sw["limits"] == {"+X": {"all": 0.0, "any": 0.0}, "-Y": {"all": 0.0, "any": 0.0}}
    path = tmp_path / "sweep.png"
    plots.plot_sweep_polygon(path, [sw], title="tiny")
    assert os.path.getsize(path) > 10_000
    with pytest.raises(ValueError, match="angles"):
        evaluate.sweep_slope(agent, [], 1)


def test_load_agent_samples_at_another_exploration_std_scale():
    """exploration_std_scale replaces the run's own in the sampled policy's Gaussian: its
    std scales by new / saved and its mean is unchanged; the default keeps the run's; a bad
    value is refused by name."""
    from hrp4_mjx.rl import training
    from hrp4_mjx.rl.env import FootstepEnv

    src = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "agents",
                       "approach3_timing_push")  # trained at exploration_std_scale 0.5
    env_cfg, own, params, _ = training.load_networks(src)
    _, other, _, _ = training.load_networks(src, exploration_std_scale=0.2)
    obs = jnp.linspace(-1.0, 1.0, FootstepEnv.sizes_only(env_cfg)["observation_size"])[None]
    logits = own.policy_network.apply(params[0], params[1], obs)
    d_own = own.parametric_action_distribution.create_dist(logits)
    d_other = other.parametric_action_distribution.create_dist(logits)
    np.testing.assert_allclose(np.asarray(d_other.scale), np.asarray(d_own.scale) * 0.2 / 0.5, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(d_other.loc), np.asarray(d_own.loc))
    assert evaluate.load_agent(src, deterministic=False, exploration_std_scale=0.2).name.startswith(
        "approach3_timing_push@")
    with pytest.raises(ValueError, match=r"exploration_std_scale = 0: must be a finite number > 0"):
        training.load_networks(src, exploration_std_scale=0)
