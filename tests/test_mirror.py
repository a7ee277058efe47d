"""The sagittal mirror map (hrp4_mjx/rl/mirror.py) and the mirror-symmetric policy.

The observation map is checked against the observation code itself: a world built as the
mirror image of another (footsteps, feet, CoM, ZMP and angular rates reflected by hand)
must be observed as the map says. The policy is checked for pi(M o) = M pi(o) on random
parameters and observations, and the same parameters without the mirror must break it.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from hrp4_mjx.rl import mirror
from hrp4_mjx.rl.env_config import make_env_config
from hrp4_mjx.rl.observation import (
    ANG_MOM_FIELDS,
    BASE_FIELDS,
    TILT_FIELDS,
    TIMING_FIELDS,
    Measurement,
    ObsLayout,
    observation_layout,
    observe,
)

FULL_LAYOUT = ObsLayout(fields=BASE_FIELDS + ANG_MOM_FIELDS + TIMING_FIELDS + TILT_FIELDS, frame_stack=1)


def _reflect_points(p):
    """World points or velocities (..., 3) reflected in the x-z plane, by hand."""
    return p * jnp.array([1.0, -1.0, 1.0])


def _reflect_rates(w):
    """Angular velocities or momenta (..., 3) (pseudo-vectors) reflected in the x-z plane."""
    return w * jnp.array([-1.0, 1.0, -1.0])


def _reflect_plan(plan):
    """The plan's mirror image: footstep y and yaw negated, the support feet swapped."""
    return plan.replace(pose=plan.pose * jnp.array([1.0, -1.0, -1.0]), support_left=~plan.support_left)


def _world(key):
    """A curved plan with one swing retimed, a nominal plan, and a random measurement."""
    from hrp4_mjx.control.config import ControllerConfig
    from hrp4_mjx.control.plan import make_plan, retime_next_swing, step_timing

    ccfg = ControllerConfig()
    s = ccfg.plan_capacity
    vrefs = jnp.tile(jnp.array([0.12, 0.03, 0.15]), (s, 1))
    nominal = make_plan(vrefs, 8, jnp.array([0.0, 0.1, 0.0]), jnp.array([0.0, -0.1, 0.0]), ccfg)
    tick = int(nominal.start_tick[3]) + 5  # early in step 3's single support
    plan = retime_next_swing(nominal, step_timing(nominal, tick), int(nominal.ss_ticks[4]) - 9)
    plan = plan.replace(pose=plan.pose.at[4].add(jnp.array([0.03, -0.02, 0.05])))  # a displaced step
    k = jax.random.split(key, 7)
    sole_pos = jnp.stack([jnp.append(plan.pose[3, :2], 0.0), jnp.append(plan.pose[2, :2], 0.02)])
    sole_pos = sole_pos if bool(plan.support_left[3]) else sole_pos[::-1]
    meas = Measurement(com_pos=jnp.append(plan.pose[3, :2], 0.78) + 0.05 * jax.random.normal(k[0], (3,)),
                       com_vel=jax.random.normal(k[1], (3,)) * 0.2, sole_pos=sole_pos,
                       zmp=jnp.append(plan.pose[3, :2], 0.0) + 0.03 * jax.random.normal(k[2], (3,)),
                       zmp_ref=jnp.append(plan.pose[3, :2], 0.0) + 0.03 * jax.random.normal(k[3], (3,)),
                       base_angvel=jax.random.normal(k[4], (3,)), ang_mom=jax.random.normal(k[5], (3,)))
    step_vrefs = vrefs + 0.01 * jax.random.normal(k[6], vrefs.shape)
    ang_mom_des = jax.random.normal(jax.random.fold_in(key, 9), (3,))
    gravity = 9.81 * jnp.array([-np.sin(0.02), np.cos(0.02) * np.sin(0.05), -np.cos(0.02) * np.cos(0.05)])
    return plan, nominal, tick, meas, step_vrefs, ang_mom_des, gravity


def test_observation_of_the_mirrored_world_is_the_mirrored_observation():
    plan, nominal, tick, meas, step_vrefs, ang_mom_des, gravity = _world(jax.random.PRNGKey(0))
    obs = observe(FULL_LAYOUT, plan, nominal, tick, meas, step_vrefs, ang_mom_des, gravity)
    mirrored_meas = Measurement(com_pos=_reflect_points(meas.com_pos), com_vel=_reflect_points(meas.com_vel),
                                sole_pos=_reflect_points(meas.sole_pos)[::-1],  # [left, right] swap
                                zmp=_reflect_points(meas.zmp), zmp_ref=_reflect_points(meas.zmp_ref),
                                base_angvel=_reflect_rates(meas.base_angvel),
                                ang_mom=_reflect_rates(meas.ang_mom))
    mirrored_obs = observe(FULL_LAYOUT, _reflect_plan(plan), _reflect_plan(nominal), tick, mirrored_meas,
                           step_vrefs * jnp.array([1.0, -1.0, -1.0]), _reflect_rates(ang_mom_des),
                           _reflect_points(gravity))
    index, sign = mirror.observation_mirror(FULL_LAYOUT)
    # the world is not trivially symmetric: the map has something to do
    assert np.abs(np.asarray(obs)[index] * sign - np.asarray(obs)).max() > 0.05
    np.testing.assert_allclose(mirrored_obs, np.asarray(obs)[index] * sign, atol=2e-6)


def test_floor_tilt_reads_the_known_gravity_in_the_support_frame():
    """Hand values: a floor tilted by 0.05 rad about x and 0.02 about y (the report's g'),
    seen from a support footstep of yaw 0 and of yaw 90 deg; a flat floor reads 0."""
    from hrp4_mjx.control.disturbances import tilted_gravity
    from hrp4_mjx.control.plan import step_timing

    plan, nominal, tick, meas, step_vrefs, _, _ = _world(jax.random.PRNGKey(0))
    layout = ObsLayout(fields=BASE_FIELDS + TILT_FIELDS)
    step = int(step_timing(plan, tick).index)  # the support footstep
    g = tilted_gravity(9.81, 0.05, 0.02)
    want = np.array([-np.sin(0.02), np.cos(0.02) * np.sin(0.05)])
    for yaw, rotated in ((0.0, want), (np.pi / 2, np.array([want[1], -want[0]]))):
        p = plan.replace(pose=plan.pose.at[step, 2].set(yaw))
        got = layout.get(observe(layout, p, nominal, tick, meas, step_vrefs, gravity=g), "floor_tilt")
        np.testing.assert_allclose(got, rotated, atol=1e-6)
    vertical = jnp.array([0.0, 0.0, -9.81])
    flat = layout.get(observe(layout, plan, nominal, tick, meas, step_vrefs, gravity=vertical), "floor_tilt")
    np.testing.assert_allclose(flat, 0.0, atol=1e-7)


def test_floor_tilt_needs_a_controller_that_knows_the_slope():
    """Without id_knows_slope the known gravity is vertical and the block would read 0 on
    every floor: the config is refused, naming both keys."""
    make_env_config("approach3_timing", floor_tilt_obs=True)  # the default knows the slope
    make_env_config("approach3_timing", id_knows_slope=False)
    with pytest.raises(ValueError, match=r"floor_tilt_obs = True.*id_knows_slope = False"):
        make_env_config("approach3_timing", floor_tilt_obs=True, id_knows_slope=False)


def test_the_maps_are_involutions_over_stacked_frames():
    layout = observation_layout(make_env_config("hybrid_timing", frame_stack=3))
    index, sign = mirror.observation_mirror(layout)
    assert sorted(index.tolist()) == list(range(layout.size))
    x = np.arange(layout.size, dtype=np.float32) + 1.0
    np.testing.assert_array_equal((x[index] * sign)[index] * sign[index], x)
    # the support one-hot of every frame swaps, within its own frame
    for frame in range(3):
        sl = layout.slice("support", frame)
        assert index[sl].tolist() == [sl.start + 1, sl.start]


@pytest.mark.parametrize("anti_collision", [False, True])
def test_action_signs_mirror_what_the_action_does_to_the_plan(anti_collision):
    """The action map checked against the code that applies an action: displacing and
    retiming the mirror image of a plan with the mirrored action gives the mirror image
    of the plan displaced and retimed with the action (saturation and the anti-collision
    projection included, on steps of both support feet)."""
    from hrp4_mjx.control.plan import step_timing
    from hrp4_mjx.rl.displacement import displace_plan, retime_plan
    from hrp4_mjx.rl.env import action_layout

    box = {"collision_box_x": 0.12, "collision_box_y": 0.15} if anti_collision else {}
    cfg = make_env_config("approach3_timing", anti_collision=anti_collision, **box)
    plan, nominal, tick, *_ = _world(jax.random.PRNGKey(1))
    signs = mirror.action_mirror(cfg)
    layout = action_layout(cfg)
    rng = np.random.default_rng(0)
    moved = []
    for t in (tick, tick + 60, tick + 120):  # single and double support, both feet
        raw = jnp.asarray(rng.uniform(-1, 1, len(layout)), jnp.float32)
        results = []
        for p, n, a in ((plan, nominal, raw), (_reflect_plan(plan), _reflect_plan(nominal), raw * signs)):
            timing = step_timing(p, t)
            delta = a[:3] * jnp.array([0.3, 0.3, 0.5])  # large enough to saturate and collide
            out, _ = displace_plan(p, n, timing, delta, jnp.float32(0.5), jnp.ones(()), cfg)
            results.append(retime_plan(out, n, timing, a[layout["timing"]], jnp.ones(()), cfg))
        want = _reflect_plan(results[0])
        np.testing.assert_allclose(results[1].pose, want.pose, atol=1e-6)
        np.testing.assert_array_equal(results[1].support_left, want.support_left)
        np.testing.assert_array_equal(results[1].ss_ticks, want.ss_ticks)
        np.testing.assert_array_equal(results[1].start_tick, want.start_tick)
        # every action moved a footstep and, but for the last step, a swing
        moved.append((float(np.abs(np.asarray(results[0].pose - plan.pose)).max()),
                      bool(np.asarray(results[0].ss_ticks != plan.ss_ticks).any())))
    assert all(m > 1e-3 for m, _ in moved) and sum(c for _, c in moved) >= 2, moved


@pytest.mark.parametrize("preset, signs", [
    ("approach3", [1, -1, -1]),
    ("approach3_learned_xi", [1, -1, -1, 1]),
    ("approach3_timing", [1, -1, -1, 1]),
    ("hybrid_timing", [1, -1, -1, 1, 1]),
])
def test_action_signs_by_name(preset, signs):
    np.testing.assert_array_equal(mirror.action_mirror(make_env_config(preset)), signs)


def test_distribution_signs_keep_scales_and_gate():
    np.testing.assert_array_equal(mirror.distribution_mirror(make_env_config("hybrid")),
                                  [1, -1, -1, 1, 1, 1, 1])
    np.testing.assert_array_equal(mirror.distribution_mirror(make_env_config("approach3")),
                                  [1, -1, -1, 1, 1, 1])


def test_unknown_block_is_refused():
    with pytest.raises(ValueError, match="'gait_phase'"):
        mirror.observation_mirror(ObsLayout(fields=BASE_FIELDS + (("gait_phase", 1),)))


@pytest.mark.parametrize("preset", ["approach3_timing", "hybrid_timing"])
def test_mirror_symmetric_policy_acts_mirrored_on_mirrored_observations(preset):
    """pi(M o) = M_a pi(o) for the deterministic action and the distribution parameters,
    with a non-trivial normaliser; the same parameters without the mirror break it, and
    with it the output is (f(o) + s f(M o)) / 2 of the plain network."""
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks as ppo_networks

    from hrp4_mjx.rl.env import FootstepEnv
    from hrp4_mjx.rl.training import network_factory

    cfg = make_env_config(preset, frame_stack=2)
    sizes = FootstepEnv.sizes_only(cfg)
    nets = {sym: network_factory(cfg, mirror_symmetric=sym)(
        sizes["observation_size"], sizes["action_size"],
        preprocess_observations_fn=running_statistics.normalize) for sym in (False, True)}
    key = jax.random.PRNGKey(3)
    obs = jax.random.normal(key, (16, sizes["observation_size"]))
    normalizer = running_statistics.update(
        running_statistics.init_state(specs.Array((sizes["observation_size"],), jnp.dtype("float32"))),
        0.5 + 2.0 * jax.random.normal(jax.random.fold_in(key, 1), (64, sizes["observation_size"])))
    params = nets[True].policy_network.init(jax.random.fold_in(key, 2))
    index, sign = mirror.observation_mirror(observation_layout(cfg))
    mobs = obs[:, index] * sign
    psign = mirror.distribution_mirror(cfg)
    out = {sym: lambda o, sym=sym: nets[sym].policy_network.apply(normalizer, params, o)
           for sym in (False, True)}
    np.testing.assert_allclose(out[True](mobs), psign * out[True](obs), atol=1e-5)
    assert np.abs(out[False](mobs) - psign * out[False](obs)).max() > 1e-2
    np.testing.assert_allclose(out[True](obs), 0.5 * (out[False](obs) + psign * out[False](mobs)), atol=1e-6)
    full = (normalizer, params, nets[True].value_network.init(key))
    act = ppo_networks.make_inference_fn(nets[True])(full, deterministic=True)
    a, _ = act(obs, key)
    am, _ = act(mobs, key)
    np.testing.assert_allclose(am, mirror.action_mirror(cfg) * a, atol=1e-5)
