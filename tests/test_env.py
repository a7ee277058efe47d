"""The RL environment (env.py and its stages), jitted on the CPU.

Compiles are the cost here (~40 s each on 2 cores): one single-env step and one batched
step are compiled once per module and shared.
"""

import dataclasses
import json

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from hrp4_mjx.control import disturbances
from hrp4_mjx.control.robot import SCENE_XML, load_robot
from hrp4_mjx.rl import rewards, terminations
from hrp4_mjx.rl.env import METRIC_NAMES, FootstepEnv, wrap_for_training
from hrp4_mjx.rl.env_config import env_config_from_dict, make_env_config
from hrp4_mjx.rl.env_state import PUSH_FREE, EnvState, ForcedDisturbance
from hrp4_mjx.rl.observation import OBS_LAYOUT, observation_layout
from hrp4_mjx.rl.terminations import REASONS, TERMINATIONS, terminal_reasons

BATCH = 3


@pytest.fixture(scope="module")
def env():
    return FootstepEnv(make_env_config("approach3", disturbances=False))


@pytest.fixture(scope="module")
def single(env):
    return jax.jit(env.reset), jax.jit(env.step)


@pytest.fixture(scope="module")
def batched(env):
    wrapped = wrap_for_training(env)
    return jax.jit(wrapped.reset), jax.jit(wrapped.step)


def test_reset_and_step_shapes_and_finite(env, batched):
    reset, step = batched
    state = reset(jax.random.split(jax.random.PRNGKey(0), BATCH))
    assert state.obs.shape == (BATCH, env.observation_size) == (BATCH, 27)
    assert env.action_size == 3
    actions = jax.random.uniform(jax.random.PRNGKey(1), (BATCH, env.action_size), minval=-1, maxval=1)
    for _ in range(3):
        state = step(state, actions)
    assert np.all(np.isfinite(state.obs)) and np.all(np.isfinite(state.reward))
    assert state.reward.shape == state.done.shape == (BATCH,)
    for name, value in state.metrics.items():
        assert value.shape == (BATCH,), name
        assert np.all(np.isfinite(value)), name
    assert "reward/state" in state.metrics and "termination/fall" in state.metrics
    assert set(state.metrics) == set(METRIC_NAMES)
    # the env's state is typed (pipeline_state); brax's info holds only brax's and the
    # wrappers' entries
    assert isinstance(state.pipeline_state, EnvState)
    assert set(state.info) == {"truncation", "steps", "episode_done", "episode_metrics"}


def test_same_key_same_trajectory(single):
    reset, step = single
    runs = []
    for _ in range(2):
        state = reset(jax.random.PRNGKey(7))
        obs = []
        for i in range(4):
            state = step(state, jnp.array([0.5, -0.3, 0.1]) * (i % 2))
            obs.append(np.asarray(state.obs))
        runs.append(np.stack(obs))
    np.testing.assert_array_equal(runs[0], runs[1])


def test_zero_action_straight_completes_with_end_bonus(env, single):
    """No disturbances, zero actions: the straight plan (20 steps) is truncated as
    complete at step index 17 = n - 3, earning the end-of-plan bonus."""
    reset, step = single
    state = reset(jax.random.PRNGKey(0))
    total, steps = 0.0, 0
    while True:
        state = step(state, jnp.zeros(3))
        total += float(state.reward)
        steps += 1
        if float(state.done) or steps > 400:
            break
    assert float(state.done) == 1.0 and float(state.info["truncation"]) == 1.0
    assert float(state.metrics["plan_completed"]) == 1.0
    assert float(state.metrics["reward/checkpoint"]) >= env.cfg.reward.end_of_plan_bonus
    assert all(float(state.metrics[f"termination/{r}"]) == 0.0 for r in
               ("mpc_inaccurate", "mpc_max_iters", "id_infeasible", "feet_collision", "fall", "nonfinite"))
    # step index 17 starts after the first step (initial double support) and 16 more
    # footsteps of ss + ds ticks; K ticks per agent step
    c = env.ctrl.cfg
    expected = (c.first_step_ticks + 16 * (c.ss_ticks + c.ds_ticks)) / env.cfg.action.ticks_per_step
    assert expected <= steps <= expected + 2
    # after the reset the curriculum kept its experience (+2 for a completed plan)
    assert int(state.pipeline_state.curriculum.experience) == env.cfg.levels.experience_completed
    assert total > 0


def test_nan_in_one_env_is_contained(env, batched):
    reset, step = batched
    state = reset(jax.random.split(jax.random.PRNGKey(3), BATCH))
    state = step(state, jnp.zeros((BATCH, 3)))
    clean = step(state, jnp.zeros((BATCH, 3)))
    walker = state.pipeline_state.walker
    poisoned = state.replace(pipeline_state=state.pipeline_state.replace(
        walker=walker.replace(data=walker.data.replace(qvel=walker.data.qvel.at[1, 7].set(jnp.nan)))))
    out = step(poisoned, jnp.zeros((BATCH, 3)))
    assert np.asarray(out.done).tolist() == [0.0, 1.0, 0.0]
    assert float(out.metrics["termination/nonfinite"][1]) == 1.0
    assert float(out.info["truncation"][1]) == 0.0
    # the poisoned env restarted from a fresh, finite episode
    leaves = jax.tree_util.tree_leaves(out.pipeline_state)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in leaves if jnp.issubdtype(x.dtype, jnp.floating))
    assert int(out.pipeline_state.walker.controller.tick[1]) == 0
    assert np.all(np.isfinite(out.obs)) and np.all(np.isfinite(out.reward))
    # the other envs are untouched
    for b in (0, 2):
        np.testing.assert_array_equal(np.asarray(out.obs[b]), np.asarray(clean.obs[b]))
        assert float(out.reward[b]) == float(clean.reward[b])


def test_push_changes_momentum_by_the_impulse():
    """A push through xfrc_applied on a floating robot (no gravity, no contact) changes the
    total linear momentum by F * T (within 10%), the wrench the env applies."""
    robot = load_robot()
    model = mujoco.MjModel.from_xml_path(SCENE_XML)
    model.opt.gravity[:] = 0.0
    m = mjx.put_model(model)
    data = mjx.make_data(model).replace(qpos=jnp.asarray(robot.init_qpos).at[2].add(0.5))
    torso = disturbances.body_id(robot, "torso")
    force = jnp.array([80.0, -40.0, 0.0])
    xfrc = disturbances.push_wrench(robot, torso, force, True)
    ticks = 10

    def step(d, _):
        return mjx.step(m, d.replace(xfrc_applied=xfrc)), None

    d1 = jax.jit(lambda d: jax.lax.scan(step, d, None, length=ticks)[0])(data)
    jac = np.zeros((3, model.nv))
    md = mujoco.MjData(model)
    mjx.get_data_into(md, model, d1)
    mujoco.mj_forward(model, md)
    mujoco.mj_jacSubtreeCom(model, md, jac, robot.base_body)
    p = robot.total_mass * jac @ md.qvel
    impulse = np.asarray(force) * ticks * model.opt.timestep
    np.testing.assert_allclose(p, impulse, rtol=0.1, atol=0.1 * np.linalg.norm(impulse))


def test_config_rejects_bad_values():
    with pytest.raises(ValueError, match="unknown EnvConfig key"):
        make_env_config(not_a_key=1)
    with pytest.raises(ValueError, match="push_probability"):
        make_env_config(push_probability=-0.1)
    with pytest.raises(ValueError, match="xi"):
        make_env_config(xi=1.2)
    with pytest.raises(ValueError, match="ticks_per_step"):
        make_env_config(ticks_per_step=0)
    with pytest.raises(ValueError, match="validation"):
        make_env_config(training_plans=("spot", "validation"))
    with pytest.raises(ValueError, match="unknown approach"):
        make_env_config("approach9")
    with pytest.raises(ValueError, match="terminate_on_mpc_failure = 1: must be True or False"):
        make_env_config(terminate_on_mpc_failure=1)
    with pytest.raises(ValueError, match="step_timing"):
        make_env_config(step_timing="fast")


def test_env_defaults_are_the_reports_physics(env):
    """One-tick pushes, the report's 40 / 30 / 150 timing, episodes ended by the physics,
    an ID that knows the slope; a controller of another timing is refused."""
    from hrp4_mjx.control import controller as ctl

    assert env.cfg.disturbance.push_ticks == 1 and env.cfg.id_knows_slope
    assert not env.cfg.reward.terminate_on_mpc_failure
    c = env.ctrl.cfg
    assert (c.ss_ticks, c.ds_ticks, c.horizon, c.first_step_ticks) == (40, 30, 150, 140)
    with pytest.raises(ValueError, match="step_timing"):
        FootstepEnv(make_env_config(), controller=ctl.make_controller(load_robot()))
    with pytest.raises(ValueError, match="step timing 'fast'"):
        ctl.default_controller_config(load_robot(), timing="fast")
    reference = FootstepEnv(make_env_config(step_timing="reference"))
    assert (reference.ctrl.cfg.ss_ticks, reference.ctrl.cfg.horizon) == (70, 100)


@pytest.mark.parametrize("strict", [True, False])
def test_terminal_reasons(strict):
    """Hand cases: NaN hides the rest; MPC failures end the episode only when configured."""
    cfg = make_env_config("approach3", terminate_on_mpc_failure=strict)

    def case(**true):
        return {r: jnp.asarray(r in true) for r in REASONS}
    got = terminal_reasons(cfg, case(mpc_inaccurate=1, mpc_max_iters=1, fall=1))
    assert {k for k, v in got.items() if bool(v)} == ({"mpc_inaccurate", "mpc_max_iters", "fall"} if strict
                                                      else {"fall"})
    got = terminal_reasons(cfg, case(mpc_inaccurate=1, id_infeasible=1, nonfinite=1))
    assert {k for k, v in got.items() if bool(v)} == {"nonfinite"}
    got = terminal_reasons(cfg, case(mpc_inaccurate=1))
    assert any(bool(v) for v in got.values()) == strict


def test_approach4_observation_carries_angular_momentum(tmp_path):
    """Approach 4: obs = eq. (5) + L about the support sole + L_des, looked up by time from
    a nominal batched run (computed here on a shortened pool and cached to disk)."""
    from hrp4_mjx.rl.env import make_env_controller, nominal_angular_momentum

    cfg = make_env_config("approach4_L", disturbances=False)
    controller = make_env_controller(cfg)
    table = nominal_angular_momentum(controller, ("spot",), cache_dir=str(tmp_path))
    assert table.shape[0] == 1 and table.shape[2] == 3 and np.all(np.isfinite(table))
    # walking in place sways the CoM: |L| about the support sole is not zero, and bounded
    assert 0.1 < np.abs(table[0, 300:1000, :2]).max() < 20.0
    cached = nominal_angular_momentum(controller, ("spot",), cache_dir=str(tmp_path))
    np.testing.assert_array_equal(cached, table)
    pooled = np.repeat(table, 6, axis=0)  # the env's pool has 6 plans; reuse 'spot' for all
    env = FootstepEnv(cfg, controller=controller, desired_angular_momentum=pooled)
    assert env.observation_size == 33
    state = jax.jit(env.reset)(jax.random.PRNGKey(0))
    state = jax.jit(env.step)(state, jnp.zeros(3))
    obs = np.asarray(state.obs)
    layout = env.layout
    assert layout == observation_layout(cfg) and layout["ang_mom_des"] == slice(30, 33)
    np.testing.assert_allclose(layout.get(obs, "ang_mom_des"), table[0, 10], atol=1e-5)  # L_des at tick 10
    assert np.all(np.isfinite(obs))


def test_controller_knows_the_slope_unless_blind(env):
    """The gravity the env hands the controller each agent step: the slope's g', or the
    model's vertical gravity for a blind ID."""
    from hrp4_mjx.control import controller as ctl

    expected = disturbances.tilted_gravity(env.ctrl.cfg.g, 0.05, -0.02)
    got = ctl.known_gravity(env.ctrl, 0.05, -0.02, env.cfg.id_knows_slope)
    np.testing.assert_allclose(np.asarray(got), np.asarray(expected), rtol=1e-6)
    blind = FootstepEnv(make_env_config("approach3", disturbances=False, id_knows_slope=False))
    got = ctl.known_gravity(blind.ctrl, 0.05, -0.02, blind.cfg.id_knows_slope)
    np.testing.assert_array_equal(np.asarray(got), ctl.model_gravity(blind.ctrl))


def test_observation_layout_names_every_entry():
    """Eq. (5)'s blocks by name, contiguous, 27 entries; approach 4 appends L, L_des;
    frame stacking puts the newest frame last."""
    assert OBS_LAYOUT.frame_size == OBS_LAYOUT.size == 27
    assert OBS_LAYOUT["support"] == slice(0, 2) and OBS_LAYOUT["swing_remaining"] == slice(2, 3)
    assert OBS_LAYOUT["com_vel"] == slice(6, 9) and OBS_LAYOUT["vref"] == slice(12, 15)
    covered = sorted(i for name in OBS_LAYOUT.names for i in range(27)[OBS_LAYOUT[name]])
    assert covered == list(range(27))
    stacked = observation_layout(make_env_config("approach4_L", frame_stack=3))
    assert (stacked.frame_size, stacked.size) == (33, 99)
    assert stacked["ang_mom"] == slice(93, 96) and stacked.slice("ang_mom", 0) == slice(27, 30)
    assert FootstepEnv.sizes_only(make_env_config("approach4_L", frame_stack=3))["observation_size"] == 99
    with pytest.raises(KeyError, match="nope"):
        OBS_LAYOUT["nope"]
    timed = observation_layout(make_env_config("approach3_timing"))
    assert timed.frame_size == 29 and timed["step_timing"] == slice(27, 29)


def test_step_timing_observation_is_the_relative_change_of_the_current_and_next_swing():
    """Hand numbers on the reference timing's straight plan (70-tick swings): step 4's swing
    retimed by +14 ticks reads 0.2 as the next swing while the robot is in step 3, and as
    the current one in step 4; the nominal plan reads zeros."""
    from hrp4_mjx.control.config import ControllerConfig
    from hrp4_mjx.control.plan import build_plan, retime_next_swing, step_timing
    from hrp4_mjx.rl.observation import Measurement, observe

    ccfg = ControllerConfig()
    plan = build_plan("straight", (0, 0.1, 0), (0, -0.1, 0), ccfg)
    retimed = retime_next_swing(plan, step_timing(plan, 435), 84)  # step 3 -> step 4's swing
    layout = observation_layout(make_env_config("approach3_timing"))
    z3 = jnp.zeros(3)
    meas = Measurement(com_pos=z3, com_vel=z3, sole_pos=jnp.zeros((2, 3)), zmp=z3, zmp_ref=z3,
                       base_angvel=z3, ang_mom=z3)
    vrefs = jnp.zeros((ccfg.plan_capacity, 3))
    read = lambda p, tick: np.asarray(layout.get(observe(layout, p, plan, tick, meas, vrefs), "step_timing"))
    np.testing.assert_allclose(read(plan, 435), [0.0, 0.0])
    np.testing.assert_allclose(read(retimed, 435), [0.0, 0.2], rtol=1e-6)
    np.testing.assert_allclose(read(retimed, 510), [0.2, 0.0], rtol=1e-6)


def test_observation_blocks_read_what_they_say(env, single):
    """Walking the straight plan: the support one-hot is one-hot, the reference velocity
    is the plan's, the next footstep lies ahead of the support foot."""
    reset, step = single
    state = reset(jax.random.PRNGKey(0))
    for _ in range(20):
        state = step(state, jnp.zeros(3))
    obs = np.asarray(state.obs)
    assert sorted(OBS_LAYOUT.get(obs, "support").tolist()) == [0.0, 1.0]
    from hrp4_mjx.control.plan import NAMED_PLANS

    np.testing.assert_allclose(OBS_LAYOUT.get(obs, "vref"), NAMED_PLANS["straight"][1], atol=1e-6)
    assert OBS_LAYOUT.get(obs, "next_footstep")[0] > 0.0
    np.testing.assert_array_equal(OBS_LAYOUT.get(obs, "next_footstep"),
                                  OBS_LAYOUT.get(obs, "next_footstep_nominal"))


def test_one_termination_table():
    """Every reason has one row: the metrics, the reward's penalties and the evaluation
    all follow it; "terminated" is their disjunction."""
    cfg = make_env_config()
    assert REASONS == tuple(t.name for t in TERMINATIONS)
    assert [k for k in METRIC_NAMES if k.startswith("termination/")] == [f"termination/{r}" for r in REASONS]
    np.testing.assert_allclose(np.asarray(terminations.penalties(cfg)),
                               [cfg.reward.terminated_penalty * getattr(cfg.reward, t.penalty_field)
                                for t in TERMINATIONS])
    for t in TERMINATIONS:
        inputs = {r: jnp.asarray(r == t.name) for r in REASONS}
        assert bool(terminations.terminated(inputs))
        assert float(rewards.state_reward(cfg, inputs)) == pytest.approx(
            cfg.reward.terminated_penalty * getattr(cfg.reward, t.penalty_field))
    assert not bool(terminations.terminated({r: jnp.asarray(False) for r in REASONS}))


def test_fall_test_is_shared_with_the_walk():
    from hrp4_mjx.harness import walk

    assert walk.fallen is terminations.fallen and walk.FALL_TILT_RAD == terminations.FALL_TILT_RAD
    com_z = np.array([0.70, 0.60, 0.70])
    tilt = np.array([0.1, 0.1, 0.6])
    np.testing.assert_array_equal(terminations.fallen(com_z, tilt, 0.762), [False, True, True])
    traced = terminations.fallen(jnp.asarray(com_z), jnp.asarray(tilt), 0.762)
    np.testing.assert_array_equal(np.asarray(traced), [False, True, True])


def test_forced_push_is_an_argument_of_the_step():
    """A ForcedDisturbance handed to step starts that push (the metrics count it, the
    robot is knocked over by a big one); no forced push leaves the step as it was."""
    env = FootstepEnv(make_env_config("approach3", eval_plan="straight", push_probability=0.0,
                                      curriculum=False, fixed_slope_x=0.0, fixed_slope_y=0.0))
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    state = reset(jax.random.PRNGKey(0))
    forced = ForcedDisturbance(push=jnp.asarray(True), push_body=jnp.asarray(env.push_bodies[0], jnp.int32),
                               push_force=jnp.array([0.0, 400.0, 0.0]), push_offset=jnp.zeros(3))
    quiet = forced.replace(push=jnp.asarray(False))
    pushed = step(state, jnp.zeros(3), forced)
    unpushed = step(state, jnp.zeros(3), quiet)
    plain = step(state, jnp.zeros(3))
    assert float(pushed.metrics["pushes"]) == 1.0 and float(unpushed.metrics["pushes"]) == 0.0
    np.testing.assert_array_equal(np.asarray(unpushed.obs), np.asarray(plain.obs))
    assert not np.array_equal(np.asarray(pushed.obs), np.asarray(plain.obs))
    # the push is over after push_ticks: nothing left in the state
    assert int(pushed.pipeline_state.disturbance.push_ticks_left) == 0


def test_forced_slope_at_reset():
    env = FootstepEnv(make_env_config("approach3", disturbances=False))
    state = jax.jit(env.reset)(jax.random.PRNGKey(0), jnp.array([0.01, -0.02]))
    np.testing.assert_allclose(np.asarray(state.pipeline_state.disturbance.slope), [0.01, -0.02])
    np.testing.assert_array_equal(np.asarray(jax.jit(env.reset)(jax.random.PRNGKey(0)).pipeline_state.disturbance.slope),
                                  [0.0, 0.0])


def test_slope_box_draws_signed_slopes_in_the_box_whatever_the_level():
    """slope_box replaces the level's magnitudes and random signs with one signed box;
    without it the draw is the curriculum's (magnitudes in slope_range, both signs)."""
    from hrp4_mjx.rl.curriculum import slope_range
    from hrp4_mjx.rl.env import make_env_spec, sample_episode

    keys = jax.random.split(jax.random.PRNGKey(3), 64)
    draw = lambda spec, level: np.asarray(jax.vmap(lambda k: sample_episode(spec, k, level)[3])(keys))
    box = (0.045, 0.07, -0.024, -0.014)
    for level in (0, 50):
        spec = make_env_spec(make_env_config("approach3", slope_box=box, start_level=level))
        slopes = draw(spec, level)
        assert np.all((slopes[:, 0] >= box[0]) & (slopes[:, 0] <= box[1])), slopes
        assert np.all((slopes[:, 1] >= box[2]) & (slopes[:, 1] <= box[3])), slopes
        assert np.ptp(slopes[:, 0]) > 0.5 * (box[1] - box[0])  # spread over the box, not one value
    spec = make_env_spec(make_env_config("approach3"))
    slopes = draw(spec, 50)
    lo, hi = (float(v) for v in slope_range(50, spec.cfg))
    assert np.all((np.abs(slopes) >= lo - 1e-7) & (np.abs(slopes) <= hi + 1e-7))
    assert np.any(slopes < 0) and np.any(slopes > 0)
    with pytest.raises(ValueError, match=r"slope_box = \(0.07, 0.045, 0, 0\): needs x_lo <= x_hi"):
        make_env_config(slope_box=(0.07, 0.045, 0, 0))


def test_flat_fraction_zeroes_that_share_of_slopes_and_leaves_the_other_draws_alone():
    """flat_fraction = f: about f of the episodes are flat (both angles exactly zero); every
    other episode keeps the slope it draws without the knob (same keys, same value)."""
    from hrp4_mjx.rl.env import make_env_spec, sample_episode

    keys = jax.random.split(jax.random.PRNGKey(5), 512)
    box = (0.045, 0.07, 0.014, 0.024)
    draw = lambda spec: np.asarray(jax.vmap(lambda k: sample_episode(spec, k, 30)[3])(keys))
    base = draw(make_env_spec(make_env_config("approach3", slope_box=box)))
    mixed = draw(make_env_spec(make_env_config("approach3", slope_box=box, flat_fraction=0.3)))
    flat = np.all(mixed == 0.0, axis=1)
    assert 0.22 < flat.mean() < 0.38, flat.mean()  # binomial(512, 0.3): sd 0.02
    np.testing.assert_array_equal(mixed[~flat], base[~flat])
    assert not np.any(np.all(base == 0.0, axis=1))  # the box excludes zero: the zeros are the knob's
    with pytest.raises(ValueError, match=r"flat_fraction = 1.5"):
        make_env_config(flat_fraction=1.5)


def test_mirrored_slope_box_negates_the_sideways_tilt_of_half_the_episodes():
    """slope_box_mirrored: about half the episodes keep the box's draw, the others get its
    mirror image (tilt about x negated, about y kept), the same keys otherwise; it needs
    a slope_box, and composes with flat_fraction (flat stays flat)."""
    from hrp4_mjx.rl.env import make_env_spec, sample_episode

    keys = jax.random.split(jax.random.PRNGKey(7), 512)
    box = (0.045, 0.07, 0.014, 0.024)
    draw = lambda spec: np.asarray(jax.vmap(lambda k: sample_episode(spec, k, 30)[3])(keys))
    base = draw(make_env_spec(make_env_config("approach3", slope_box=box)))
    mirrored = draw(make_env_spec(make_env_config("approach3", slope_box=box, slope_box_mirrored=True)))
    flipped = mirrored[:, 0] < 0
    assert 0.42 < flipped.mean() < 0.58, flipped.mean()  # binomial(512, 0.5): sd 0.022
    np.testing.assert_array_equal(mirrored[:, 1], base[:, 1])
    np.testing.assert_array_equal(mirrored[~flipped], base[~flipped])
    np.testing.assert_array_equal(mirrored[flipped, 0], -base[flipped, 0])
    both = draw(make_env_spec(make_env_config("approach3", slope_box=box, slope_box_mirrored=True,
                                              flat_fraction=0.3)))
    flat = np.all(both == 0.0, axis=1)
    np.testing.assert_array_equal(both[~flat], mirrored[~flat])
    with pytest.raises(ValueError, match=r"slope_box_mirrored = True: mirrors slope_box's tilts"):
        make_env_config(slope_box_mirrored=True)


def test_flat_floor_pushes_have_their_own_range_and_rate():
    """flat_push_*: a flat floor's pushes start at flat_push_probability with magnitudes in
    the flat range (scaled by the level as the other range is); a sloped floor's keep
    push_probability and push_force_min/max; unset, both floors draw alike."""
    from hrp4_mjx.control import plan as plan_lib
    from hrp4_mjx.rl import curriculum
    from hrp4_mjx.rl.env import make_env_spec, quiet_disturbance, sample_push

    cfg = make_env_config("approach3", push_probability=0.0, flat_push_probability=1.0,
                          flat_push_force_min=400.0, flat_push_force_max=500.0)
    spec = make_env_spec(cfg)
    timing = plan_lib.step_timing(spec.init_walker.controller.plan, spec.init_walker.controller.tick)
    keys = jax.random.split(jax.random.PRNGKey(7), 64)
    push = lambda spec, slope, level: jax.vmap(lambda k: sample_push(
        spec, quiet_disturbance(jnp.asarray(slope, jnp.float32)), k, timing, level))(keys)
    flat = push(spec, [0.0, 0.0], 30)
    size = np.linalg.norm(np.asarray(flat.push_force), axis=1)
    assert np.all(np.asarray(flat.push_ticks_left) == 1)  # every flat step starts a push
    assert np.all((size >= 400.0 - 1e-3) & (size <= 500.0 + 1e-3)) and np.ptp(size) > 50, size
    half = np.linalg.norm(np.asarray(push(spec, [0.0, 0.0], 15).push_force), axis=1)
    assert np.all((half >= 200.0 - 1e-3) & (half <= 250.0 + 1e-3)), half  # level 15 of 30: half
    sloped = push(spec, [0.05, 0.0], 30)  # push_probability 0: no push on a slope
    assert np.all(np.asarray(sloped.push_ticks_left) == 0) and np.all(np.asarray(sloped.push_force) == 0)
    lo, hi = curriculum.push_force_range(30, cfg, jnp.asarray(False))
    assert (float(lo), float(hi)) == (50.0, 150.0)
    plain = make_env_spec(make_env_config("approach3", push_probability=1.0))
    for slope in ([0.0, 0.0], [0.05, 0.0]):
        size = np.linalg.norm(np.asarray(push(plain, slope, 30).push_force), axis=1)
        assert np.all((size >= 50.0 - 1e-3) & (size <= 150.0 + 1e-3)), size
    with pytest.raises(ValueError, match=r"flat_push_force_min = 400.0: and flat_push_force_max = None"):
        make_env_config(flat_push_force_min=400.0)
    with pytest.raises(ValueError, match=r"flat_push_force_min = 600.0: must be <= flat_push_force_max"):
        make_env_config(flat_push_force_min=600.0, flat_push_force_max=500.0)
    with pytest.raises(ValueError, match=r"flat_push_probability = 1.5"):
        make_env_config(flat_push_probability=1.5)
    with pytest.raises(ValueError, match=r"flat_push_force_max = -1.0"):
        make_env_config(flat_push_force_min=0.0, flat_push_force_max=-1.0)


def test_flat_pushes_by_direction_and_on_the_torso():
    """flat_push_direction_extra raises a flat push's magnitude by its direction relative
    to the support footstep's heading (linear between the 8 directions, periodic, scaled
    by the level); flat_push_body="torso" pushes only the torso on flat floors while a
    sloped floor's pushes keep every body; bad values are refused by name."""
    from hrp4_mjx.control import plan as plan_lib
    from hrp4_mjx.rl.env import make_env_spec, quiet_disturbance, sample_push

    extra = (0.0, 100.0, 200.0, 300.0, 400.0, 500.0, 600.0, 700.0)
    cfg = make_env_config("approach3", push_probability=1.0, flat_push_probability=1.0,
                          flat_push_force_min=400.0, flat_push_force_max=400.0,
                          flat_push_direction_extra=extra, flat_push_body="torso")
    spec = make_env_spec(cfg)
    timing = plan_lib.step_timing(spec.init_walker.controller.plan, spec.init_walker.controller.tick)
    keys = jax.random.split(jax.random.PRNGKey(3), 256)
    heading = 0.5 * np.pi

    def push(slope, level):
        return jax.vmap(lambda k: sample_push(spec, quiet_disturbance(jnp.asarray(slope, jnp.float32)), k,
                                              timing, level, heading))(keys)

    flat = push([0.0, 0.0], 30)
    force = np.asarray(flat.push_force)
    relative_deg = np.degrees(np.arctan2(force[:, 1], force[:, 0]) - heading) % 360.0
    expected = 400.0 + np.interp(relative_deg, np.arange(9) * 45.0, extra + extra[:1])
    np.testing.assert_allclose(np.linalg.norm(force, axis=1), expected, rtol=1e-4, atol=0.05)
    assert np.ptp(relative_deg) > 300.0  # every direction drawn
    np.testing.assert_allclose(np.linalg.norm(np.asarray(push([0.0, 0.0], 15).push_force), axis=1),
                               0.5 * expected, rtol=1e-4, atol=0.05)  # level 15 of 30
    assert np.all(np.asarray(flat.push_body) == spec.push_bodies[0])  # the torso only
    sloped = push([0.05, 0.0], 30)  # neither option touches a sloped floor's pushes
    size = np.linalg.norm(np.asarray(sloped.push_force), axis=1)
    assert np.all((size >= 50.0 - 1e-3) & (size <= 150.0 + 1e-3)), size
    assert set(np.asarray(sloped.push_body).tolist()) == set(spec.push_bodies[:2].tolist())  # double support
    again = env_config_from_dict(json.loads(json.dumps(dataclasses.asdict(cfg))))
    assert again.disturbance.flat_push_direction_extra == extra
    flat_range = dict(flat_push_force_min=400.0, flat_push_force_max=500.0)
    with pytest.raises(ValueError, match=r"flat_push_direction_extra = \(100.0,\): must be \(\) or a tuple"):
        make_env_config(**flat_range, flat_push_direction_extra=(100.0,))
    with pytest.raises(ValueError, match=r"flat_push_direction_extra = .*: must be \(\) or a tuple of 8"):
        make_env_config(**flat_range, flat_push_direction_extra=(0.0,) * 7 + (-5.0,))
    with pytest.raises(ValueError, match=r"flat_push_body = 'feet': choose one of \['any', 'torso'\]"):
        make_env_config(**flat_range, flat_push_body="feet")
    with pytest.raises(ValueError, match=r"flat_push_body = 'torso': shapes the flat episodes' own pushes"):
        make_env_config(flat_push_body="torso")


def test_flat_push_once_and_from_step():
    """flat_push_once: a flat episode that has had a push starts no other; flat_push_from_step:
    none starts before that agent step; neither touches a sloped floor's pushes. In the env
    both read the episode's own count: at rate 1, pushed exactly once, at agent step 2."""
    from hrp4_mjx.control import plan as plan_lib
    from hrp4_mjx.rl.env import make_env_spec, quiet_disturbance, sample_push

    flat_range = dict(flat_push_force_min=50.0, flat_push_force_max=50.0)
    cfg = make_env_config("approach3", eval_plan="straight", push_probability=1.0, flat_push_probability=1.0,
                          curriculum=False, fixed_slope_x=0.0, fixed_slope_y=0.0, **flat_range,
                          flat_push_once=True, flat_push_from_step=2)
    spec = make_env_spec(cfg)
    timing = plan_lib.step_timing(spec.init_walker.controller.plan, spec.init_walker.controller.tick)
    key = jax.random.PRNGKey(5)

    def started(slope, pushed_before, agent_step):
        dist = sample_push(spec, quiet_disturbance(jnp.asarray(slope, jnp.float32)), key, timing, 30,
                           pushed_before=pushed_before, agent_step=agent_step)
        return int(dist.push_ticks_left) == 1

    assert started([0.0, 0.0], False, 2) and started([0.0, 0.0], False, 7)
    assert not started([0.0, 0.0], True, 7)  # once
    assert not started([0.0, 0.0], False, 1)  # not before step 2
    assert started([0.05, 0.0], True, 0)  # a sloped floor's pushes as before
    env = FootstepEnv(cfg)
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    state = reset(jax.random.PRNGKey(0))
    pushes = []
    for _ in range(6):
        state = step(state, jnp.zeros(3))
        pushes.append(float(state.metrics["pushes"]))
    assert pushes == [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    with pytest.raises(ValueError, match=r"flat_push_once = True: shapes the flat episodes' own pushes"):
        make_env_config(flat_push_once=True)
    with pytest.raises(ValueError, match=r"flat_push_from_step = 3: shapes the flat episodes' own pushes"):
        make_env_config(flat_push_from_step=3)
    with pytest.raises(ValueError, match=r"flat_push_from_step = -1: must be an int >= 0"):
        make_env_config(**flat_range, flat_push_from_step=-1)


def test_step_timing_action_layout_decoding_and_bound():
    """The timing entry sits after xi and before the gate; it is clipped to [-1, 1]; a
    bound that would leave a swing no tick is refused, naming the value."""
    from hrp4_mjx.rl.env import decode_action, timing_entry

    sizes = lambda **kw: FootstepEnv.sizes_only(make_env_config(**kw))["action_size"]
    assert sizes(step_timing_bound=15) == 4 and timing_entry(make_env_config("approach3_timing")) == 3
    assert sizes(step_timing_bound=15, gate=True) == 5
    assert timing_entry(make_env_config(step_timing_bound=15, learn_xi=True)) == 4
    assert timing_entry(make_env_config("approach3")) is None
    cfg = make_env_config("hybrid", step_timing_bound=15)
    act = decode_action(cfg, jnp.array([0.0, 0.0, 0.0, 3.0, 1.0]), jnp.bool_(False))
    assert float(act.timing) == 1.0 and float(act.gate) == 1.0
    act = decode_action(make_env_config("approach3"), jnp.zeros(3), jnp.bool_(False))
    assert float(act.timing) == 0.0
    with pytest.raises(ValueError, match="step_timing_bound = -1: must be an int >= 0"):
        make_env_config(step_timing_bound=-1)
    with pytest.raises(ValueError,
                       match="step_timing_bound = 40 ticks must be below the single support's 40"):
        FootstepEnv(make_env_config("approach3_timing", step_timing_bound=40))


def test_gate_cost_follows_the_episodes_floor():
    """An open gate is charged gate_open_cost_slope on a tilted floor and gate_open_cost on a
    flat one: the env tells the reward which floor the episode has."""
    env = FootstepEnv(make_env_config("hybrid", disturbances=False, gate_open_cost=5.0,
                                      gate_open_cost_slope=1.5))
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    open_gate = jnp.array([0.0, 0.0, 0.0, 10.0])  # gate logit 10: open (deterministic decode)
    assert env.action_size == 4
    charged = {}
    for name, slope in (("flat", [0.0, 0.0]), ("sloped", [0.0, 0.02])):
        state = step(reset(jax.random.PRNGKey(0), jnp.array(slope)), open_gate)
        charged[name] = float(state.metrics["reward/gate"])
    assert charged == {"flat": pytest.approx(-5.0), "sloped": pytest.approx(-1.5)}


def test_gate_cost_after_a_push_covers_the_window_that_follows_it():
    """The env charges gate_open_cost_after_push on the gate_push_window agent steps after
    the one a push began in (the steps whose actions have seen it), gate_open_cost on that
    step itself and after the window, and counts the steps since the push in the state."""
    env = FootstepEnv(make_env_config("hybrid", eval_plan="straight", push_probability=0.0,
                                      curriculum=False, fixed_slope_x=0.0, fixed_slope_y=0.0,
                                      gate_open_cost=5.0, gate_open_cost_after_push=1.0, gate_push_window=2))
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    state = reset(jax.random.PRNGKey(0))
    assert int(state.pipeline_state.steps_since_push) == PUSH_FREE
    forced = ForcedDisturbance(push=jnp.asarray(True), push_body=jnp.asarray(env.push_bodies[0], jnp.int32),
                               push_force=jnp.array([0.0, 50.0, 0.0]), push_offset=jnp.zeros(3))
    quiet = forced.replace(push=jnp.asarray(False))
    open_gate = jnp.array([0.0, 0.0, 0.0, 10.0])
    charged, since = [], []
    for t in range(5):
        state = step(state, open_gate, forced if t == 1 else quiet)
        charged.append(float(state.metrics["reward/gate"]))
        since.append(int(state.pipeline_state.steps_since_push))
    assert charged == pytest.approx([-5.0, -5.0, -1.0, -1.0, -5.0])
    assert since == [PUSH_FREE, 0, 1, 2, 3]


def _straight_env_with_push(cfg, force_y):
    """(reset, step, forced, quiet) of a flat straight-plan env: `forced` pushes the torso
    force_y N along +y on the step it is passed to, `quiet` pushes nothing."""
    env = FootstepEnv(cfg)
    forced = ForcedDisturbance(push=jnp.asarray(True), push_body=jnp.asarray(env.push_bodies[0], jnp.int32),
                               push_force=jnp.array([0.0, force_y, 0.0]), push_offset=jnp.zeros(3))
    return jax.jit(env.reset), jax.jit(env.step), forced, forced.replace(push=jnp.asarray(False))


def test_act_after_push_window_applies_the_action_only_after_a_push():
    """act_after_push_window = 2: the same full action every step is applied only on the 2
    agent steps after the one a push began in (the plan is displaced there and nowhere
    else), and a hybrid's shut gate still shuts it; a negative window is refused."""
    from hrp4_mjx.rl.env import decode_action

    cfg = make_env_config("approach3", eval_plan="straight", push_probability=0.0, curriculum=False,
                          fixed_slope_x=0.0, fixed_slope_y=0.0, act_after_push_window=2)
    reset, step, forced, quiet = _straight_env_with_push(cfg, 50.0)
    state = reset(jax.random.PRNGKey(0))
    acted, moved, gate = [], [], []
    for t in range(5):
        state = step(state, jnp.array([1.0, 0.0, 0.0]), forced if t == 1 else quiet)
        acted.append(float(state.metrics["intervened"]))
        moved.append(float(state.metrics["displacement_norm"]) > 1e-6)
        gate.append(float(state.metrics["gate_open"]))
    assert acted == [0.0, 0.0, 1.0, 1.0, 0.0]
    assert gate == acted  # the gate_open metric (the gated PPO loss's mask) is the window
    assert moved == [False, False, True, True, False]
    hybrid = make_env_config("hybrid", act_after_push_window=2)
    shut, opened = jnp.array([1.0, 0.0, 0.0, -1.0]), jnp.array([1.0, 0.0, 0.0, 1.0])
    assert float(decode_action(hybrid, shut, jnp.bool_(False), 0).gate) == 0.0
    assert float(decode_action(hybrid, opened, jnp.bool_(False), 1).gate) == 1.0
    assert float(decode_action(hybrid, opened, jnp.bool_(False), 2).gate) == 0.0
    with pytest.raises(ValueError, match="act_after_push_window = -1: must be an int >= 0"):
        make_env_config(act_after_push_window=-1)


def test_force_observer_hold_opens_the_gate_after_a_detected_push():
    """residual_gate with the LIP force observer and residual_hold = 2: a 1-tick 400 N push
    across the walk (+y on the straight plan, the direction the energy observer sees least)
    flags on its own step, and the same full action every step is then applied on the 2
    agent steps after it and nowhere else; observer_gate's rule by hand; bad values named."""
    from hrp4_mjx.rl.env import observer_gate

    cfg = make_env_config("approach3", eval_plan="straight", push_probability=0.0, curriculum=False,
                          fixed_slope_x=0.0, fixed_slope_y=0.0, residual_gate=True,
                          residual_kind="force", residual_hold=2)
    reset, step, forced, quiet = _straight_env_with_push(cfg, 400.0)
    state = reset(jax.random.PRNGKey(0))
    acted, flagged, since = [], [], []
    for t in range(6):
        state = step(state, jnp.array([1.0, 0.0, 0.0]), forced if t == 2 else quiet)
        acted.append(float(state.metrics["intervened"]))
        flagged.append(float(state.metrics["residual_flagged"]))
        since.append(int(state.pipeline_state.steps_since_flag))
    assert flagged == [0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    assert since == [PUSH_FREE, PUSH_FREE, 0, 1, 2, 3]
    assert acted == [0.0, 0.0, 0.0, 1.0, 1.0, 0.0]
    # hold 0 (the report's rule) reads the last tick's flag; a hold reads the count
    report_rule = make_env_config(residual_gate=True)
    assert bool(observer_gate(report_rule, jnp.bool_(True), PUSH_FREE))
    assert not bool(observer_gate(report_rule, jnp.bool_(False), 0))
    assert [bool(observer_gate(cfg, jnp.bool_(False), n)) for n in (0, 1, 2)] == [True, True, False]
    with pytest.raises(ValueError, match="residual_kind = 'momentum'"):
        make_env_config(residual_kind="momentum")
    with pytest.raises(ValueError, match="residual_hold = -1: must be an int >= 0"):
        make_env_config(residual_hold=-1)


def test_timing_cost_charges_the_applied_timing_entry():
    """A step-timing entry of 0.5 is charged timing_change_cost x 0.25 by the env's reward;
    0 is free; the hybrid's shut gate applies no timing and is charged nothing."""
    env = FootstepEnv(make_env_config("hybrid_timing", disturbances=False, timing_change_cost=2.0))
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    state = reset(jax.random.PRNGKey(0))
    charged = {}  # layout: dx, dy, dtheta, timing, gate (logit: > 0 open)
    for name, action in (("open", [0.0, 0.0, 0.0, 0.5, 10.0]), ("nominal", [0.0, 0.0, 0.0, 0.0, 10.0]),
                         ("shut", [0.0, 0.0, 0.0, 0.5, -10.0])):
        charged[name] = float(step(state, jnp.array(action)).metrics["reward/timing"])
    assert charged == {"open": pytest.approx(-0.5), "nominal": 0.0, "shut": 0.0}
