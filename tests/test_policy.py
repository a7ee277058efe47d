"""hrp4_mjx.rl.policy: hybrid Gaussian-Bernoulli distribution (hand-computed values, brax
parity, sampling statistics) and the PPO network factories (sizes, no action-layer bias,
brax's PPO loss, brax's checkpoint round trip). CPU, a few seconds."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training import distribution
from brax.training import types as brax_types
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks

from hrp4_mjx.compat import install_brax_shims
from hrp4_mjx.rl import policy

install_brax_shims()

N = 3  # continuous dims (dx, dy, dtheta); action_size = N + 1
MIN_STD = 0.001


def _np_softplus(x):
    return np.log1p(np.exp(x))


def _np_sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def _params(loc, scale_raw, logit):
    return jnp.asarray(np.concatenate([loc, scale_raw, [logit]]), jnp.float32)


PARAMS = [
    (np.array([0.1, -0.4, 0.7]), np.array([-1.0, 0.3, 0.0]), 0.8),
    (np.array([-1.2, 0.0, 0.25]), np.array([0.5, -2.0, 1.5]), -1.7),
]


def _np_log_gauss_tanh(loc, scale_raw, u):
    """Hand formula: sum_i log N(u_i | loc_i, scale_i) - log(1 - tanh(u_i)^2), float64."""
    scale = _np_softplus(scale_raw) + MIN_STD
    log_n = -0.5 * ((u - loc) / scale) ** 2 - 0.5 * np.log(2 * np.pi) - np.log(scale)
    return np.sum(log_n - np.log(1.0 - np.tanh(u) ** 2))


@pytest.fixture(scope="module")
def dist():
    return policy.HybridGaussianBernoulli(event_size=N + 1, min_std=MIN_STD)


def test_sizes(dist):
    assert dist.param_size == 2 * N + 1
    assert dist.event_size == N + 1
    with pytest.raises(ValueError):
        policy.HybridGaussianBernoulli(event_size=1)


@pytest.mark.parametrize("loc,scale_raw,logit", PARAMS)
def test_log_prob_gate_open(dist, loc, scale_raw, logit):
    u = np.array([0.3, -0.9, 1.4])
    raw = jnp.asarray(np.concatenate([u, [1.0]]), jnp.float32)
    expected = np.log(_np_sigmoid(logit)) + _np_log_gauss_tanh(loc, scale_raw, u)
    got = dist.log_prob(_params(loc, scale_raw, logit), raw)
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)
    # Continuous term equals brax's NormalTanhDistribution log_prob.
    brax_d = distribution.NormalTanhDistribution(event_size=N, min_std=MIN_STD)
    brax_lp = brax_d.log_prob(_params(loc, scale_raw, logit)[: 2 * N], raw[:N])
    np.testing.assert_allclose(got - jax.nn.log_sigmoid(logit), brax_lp, rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("loc,scale_raw,logit", PARAMS)
def test_log_prob_gate_closed_is_log_one_minus_p(dist, loc, scale_raw, logit):
    params = _params(loc, scale_raw, logit)
    raws = jnp.asarray([[0.3, -0.9, 1.4, -1.0], [5.0, -7.0, 0.0, -1.0], [0.0, 0.0, 0.0, -1.0]], jnp.float32)
    got = dist.log_prob(jnp.broadcast_to(params, (3, 2 * N + 1)), raws)
    np.testing.assert_allclose(got, np.log(1.0 - _np_sigmoid(logit)), rtol=1e-6)
    assert got[0] == got[1] == got[2]  # exactly independent of the continuous action
    # and the Gaussian parameters get no gradient from a closed-gate step
    grad = jax.grad(lambda p: dist.log_prob(p, raws[0]))(params)
    np.testing.assert_array_equal(grad[: 2 * N], 0.0)
    np.testing.assert_allclose(grad[2 * N], -_np_sigmoid(logit), rtol=1e-5)


def test_log_prob_batched_and_gate_decoded_from_sign(dist):
    params = jnp.stack([_params(*p) for p in PARAMS])  # (2, 7)
    u = np.array([[0.3, -0.9, 1.4], [0.3, -0.9, 1.4]])
    raw = jnp.asarray(np.concatenate([u, [[0.2], [-0.2]]], axis=1), jnp.float32)  # open, closed
    got = dist.log_prob(params, raw)
    assert got.shape == (2,)
    (l0, s0, g0), (_, _, g1) = PARAMS
    np.testing.assert_allclose(got[0], np.log(_np_sigmoid(g0)) + _np_log_gauss_tanh(l0, s0, u[0]), rtol=1e-5)
    np.testing.assert_allclose(got[1], np.log(1.0 - _np_sigmoid(g1)), rtol=1e-6)


@pytest.mark.parametrize("loc,scale_raw,logit", PARAMS)
def test_entropy(dist, loc, scale_raw, logit):
    params = _params(loc, scale_raw, logit)
    key = jax.random.PRNGKey(7)
    got = dist.entropy(params, key)
    p = _np_sigmoid(logit)
    h_bern = -p * np.log(p) - (1 - p) * np.log(1 - p)
    brax_d = distribution.NormalTanhDistribution(event_size=N, min_std=MIN_STD)
    h_gauss_brax = brax_d.entropy(params[: 2 * N], key)
    np.testing.assert_allclose(got, h_bern + h_gauss_brax, rtol=1e-6, atol=1e-6)
    # brax's estimate by hand: analytic Gaussian entropy + log|d tanh/du| at its sample.
    scale = _np_softplus(scale_raw) + MIN_STD
    u = np.asarray(jax.random.normal(key, (N,))) * scale + loc
    h_hand = np.sum(0.5 + 0.5 * np.log(2 * np.pi) + np.log(scale) + np.log(1 - np.tanh(u) ** 2))
    np.testing.assert_allclose(got, h_bern + h_hand, rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("logit", [0.8, -1.7])
def test_sampling_statistics(dist, logit):
    num = 20000
    loc, scale_raw = np.array([0.1, -0.4, 0.7]), np.array([-1.0, 0.3, 0.0])
    params = jnp.broadcast_to(_params(loc, scale_raw, logit), (num, 2 * N + 1))
    raw = jax.jit(dist.sample_no_postprocessing)(params, jax.random.PRNGKey(3))
    assert raw.shape == (num, N + 1)
    gate = np.asarray(raw[:, -1])
    assert set(np.unique(gate)) <= {-1.0, 1.0}
    p = _np_sigmoid(logit)
    freq = np.mean(gate > 0)
    assert abs(freq - p) < 3 * np.sqrt(p * (1 - p) / num)
    u = np.asarray(raw[:, :N], np.float64)
    scale = _np_softplus(scale_raw) + MIN_STD
    assert np.all(np.abs(u.mean(0) - loc) < 3 * scale / np.sqrt(num))
    assert np.all(np.abs(u.std(0) - scale) < 3 * scale / np.sqrt(2 * num))
    # postprocessed action: tanh on the continuous part, gate untouched, within [-1, 1]
    act = np.asarray(dist.postprocess(raw))
    np.testing.assert_allclose(act[:, :N], np.tanh(u), rtol=1e-6, atol=1e-6)
    np.testing.assert_array_equal(act[:, -1], gate)
    np.testing.assert_allclose(
        np.asarray(dist.inverse_postprocess(jnp.asarray(act)))[:10], raw[:10], atol=1e-4
    )
    # sample() is postprocess(sample_no_postprocessing()) with the same key
    np.testing.assert_allclose(jax.jit(dist.sample)(params, jax.random.PRNGKey(3)), act, atol=1e-6)


def test_mode(dist):
    logits = np.array([-2.0, -1e-3, 0.0, 1e-3, 2.0])
    loc = np.array([0.1, -0.4, 0.7])
    params = jnp.stack([_params(loc, np.zeros(N), g) for g in logits])
    mode = np.asarray(dist.mode(params))
    np.testing.assert_array_equal(mode[:, -1], np.where(_np_sigmoid(logits) > 0.5, 1.0, -1.0))
    np.testing.assert_array_equal(mode[:, -1], [-1, -1, -1, 1, 1])
    np.testing.assert_allclose(mode[:, :N], np.tile(np.tanh(loc), (5, 1)), rtol=1e-6)
    np.testing.assert_allclose(dist.gate_prob(params), _np_sigmoid(logits), rtol=1e-6)


def test_kl_divergence(dist):
    (l0, s0, g0), (l1, s1, g1) = PARAMS
    old, new = dist.create_dist(_params(l0, s0, g0)), dist.create_dist(_params(l1, s1, g1))
    p, q = _np_sigmoid(g0), _np_sigmoid(g1)
    kl_bern = p * np.log(p / q) + (1 - p) * np.log((1 - p) / (1 - q))
    sd0, sd1 = _np_softplus(s0) + MIN_STD, _np_softplus(s1) + MIN_STD
    kl_gauss = np.sum(np.log(sd1 / sd0) + (sd0**2 + (l0 - l1) ** 2) / (2 * sd1**2) - 0.5)
    np.testing.assert_allclose(new.kl_divergence(old), kl_bern + p * kl_gauss, rtol=1e-3)
    assert abs(float(old.kl_divergence(old))) < 1e-4  # brax's +1e-5 inside the log


def _fake_obs(key, shape, obs_size):
    return jax.random.normal(key, shape + (obs_size,))


@pytest.mark.parametrize(
    "factory,param_size",
    [
        (policy.make_hybrid_ppo_networks, 2 * N + 1),
        (policy.make_standard_ppo_networks, 2 * (N + 1)),
    ],
)
def test_network_sizes_and_no_action_bias(factory, param_size):
    obs_size = 27
    nets = factory(obs_size, N + 1)
    assert nets.parametric_action_distribution.param_size == param_size
    pp = nets.policy_network.init(jax.random.PRNGKey(0))["params"]
    vp = nets.value_network.init(jax.random.PRNGKey(1))["params"]
    assert sorted(pp) == ["hidden_0", "hidden_1", "hidden_2"]
    assert pp["hidden_0"]["kernel"].shape == (obs_size, 64)
    assert pp["hidden_1"]["kernel"].shape == (64, 64)
    assert set(pp["hidden_2"]) == {"kernel"}  # no bias on the action layer
    assert pp["hidden_2"]["kernel"].shape == (64, param_size)
    assert "bias" in pp["hidden_0"] and "bias" in pp["hidden_1"]
    assert [vp[k]["kernel"].shape for k in sorted(vp)] == [(obs_size, 64), (64, 64), (64, 1)]
    obs = _fake_obs(jax.random.PRNGKey(2), (5,), obs_size)
    assert nets.policy_network.apply(None, {"params": pp}, obs).shape == (5, param_size)
    assert nets.value_network.apply(None, {"params": vp}, obs).shape == (5,)
    # opt-in bias
    pb = factory(obs_size, N + 1, action_layer_bias=True).policy_network.init(jax.random.PRNGKey(0))
    assert pb["params"]["hidden_2"]["bias"].shape == (param_size,)


@pytest.mark.parametrize("gated", [True, False])
def test_zero_action_layer_starts_at_the_nominal_plan(gated):
    """zero_action_layer: every observation gives loc 0 (deterministic action 0: no
    displacement), std softplus(0) + min_std, and for the hybrid p = 0.5 with the gate
    closed in the mode (it opens only for p > 0.5); the hidden layers stay random."""
    from hrp4_mjx.rl import training
    from hrp4_mjx.rl.env_config import make_env_config

    cfg = make_env_config("hybrid" if gated else "approach3")
    nets = training.network_factory(cfg, zero_action_layer=True)(27, N + 1 if gated else N)
    pp = nets.policy_network.init(jax.random.PRNGKey(0))
    assert not np.any(np.asarray(pp["params"]["hidden_2"]["kernel"]))
    assert np.std(np.asarray(pp["params"]["hidden_0"]["kernel"])) > 0.05
    obs = _fake_obs(jax.random.PRNGKey(3), (7,), 27)
    out = nets.policy_network.apply(None, pp, obs)
    np.testing.assert_array_equal(np.asarray(out), 0.0)
    act = ppo_networks.make_inference_fn(nets)((None, pp, None), deterministic=True)
    a, _ = act(obs, jax.random.PRNGKey(4))
    np.testing.assert_array_equal(np.asarray(a[:, :N]), 0.0)
    dist = nets.parametric_action_distribution
    if gated:
        assert set(np.unique(np.asarray(a[:, -1]))) == {-1.0}  # gate closed
        np.testing.assert_allclose(np.asarray(dist.gate_prob(out)), 0.5)
    scale = dist.create_dist(out).scale
    np.testing.assert_allclose(np.asarray(scale), np.log(2.0) + 0.001, rtol=1e-6)
    # exploration_std_scale scales that std, and only the std: the mode is unchanged
    narrow = training.network_factory(cfg, zero_action_layer=True, exploration_std_scale=0.3)(
        27, N + 1 if gated else N)
    np.testing.assert_allclose(np.asarray(narrow.parametric_action_distribution.create_dist(out).scale),
                               0.3 * (np.log(2.0) + 0.001), rtol=1e-6)
    a_narrow, _ = ppo_networks.make_inference_fn(narrow)((None, pp, None), deterministic=True)(
        obs, jax.random.PRNGKey(4))
    np.testing.assert_array_equal(np.asarray(a_narrow), np.asarray(a))
    # the default stays the report's random init
    default = training.network_factory(cfg)(27, N + 1 if gated else N).policy_network
    assert np.any(np.asarray(default.init(jax.random.PRNGKey(0))["params"]["hidden_2"]["kernel"]))


@pytest.mark.parametrize("factory", [policy.make_hybrid_ppo_networks, policy.make_standard_ppo_networks])
def test_brax_ppo_loss_finite(factory):
    """brax's compute_ppo_loss on a tiny [B, T] batch whose extras come from brax's own
    inference fn, as its training loop collects them."""
    obs_size, batch, unroll = 27, 4, 5
    nets = factory(obs_size, N + 1, preprocess_observations_fn=running_statistics.normalize)
    normalizer = running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32")))
    params = ppo_losses.PPONetworkParams(
        policy=nets.policy_network.init(jax.random.PRNGKey(0)),
        value=nets.value_network.init(jax.random.PRNGKey(1)),
    )
    k_obs, k_act, k_rew, k_loss = jax.random.split(jax.random.PRNGKey(4), 4)
    obs = _fake_obs(k_obs, (batch, unroll + 1), obs_size)
    policy_fn = ppo_networks.make_inference_fn(nets)((normalizer, params.policy, params.value))
    action, policy_extras = jax.jit(policy_fn)(obs[:, :-1], k_act)
    assert action.shape == (batch, unroll, N + 1)
    assert jnp.all(jnp.abs(action) <= 1.0)
    data = brax_types.Transition(
        observation=obs[:, :-1],
        action=action,
        reward=jax.random.normal(k_rew, (batch, unroll)),
        discount=jnp.ones((batch, unroll)).at[:, -1].set(0.0),
        next_observation=obs[:, 1:],
        extras={"policy_extras": policy_extras, "state_extras": {"truncation": jnp.zeros((batch, unroll))}},
    )
    loss_fn = functools.partial(
        ppo_losses.compute_ppo_loss,
        ppo_network=nets,
        entropy_cost=0.01,
        discounting=0.99,
        clipping_epsilon=0.2,
    )
    (loss, metrics), grads = jax.jit(jax.value_and_grad(loss_fn, has_aux=True))(
        params, normalizer, data, k_loss
    )
    assert jnp.isfinite(loss)
    assert all(bool(jnp.all(jnp.isfinite(v))) for v in metrics.values())
    assert all(bool(jnp.all(jnp.isfinite(g))) for g in jax.tree_util.tree_leaves(grads))
    assert abs(float(metrics["policy_loss"])) < 1e-5  # ratio 1 at the behaviour params
    assert abs(float(metrics["kl_mean"])) < 1e-4
    if factory is policy.make_hybrid_ppo_networks:
        # the loss's entropy term is the hybrid one
        logits = jax.jit(nets.policy_network.apply)(
            normalizer, params.policy, jnp.swapaxes(obs[:, :-1], 0, 1)
        )
        entropy = jax.jit(nets.parametric_action_distribution.entropy)(logits, k_loss)
        np.testing.assert_allclose(metrics["entropy_loss"], -0.01 * jnp.mean(entropy), rtol=1e-5)


def test_brax_checkpoint_round_trip(tmp_path):
    """brax's checkpoint stores the factory's keyword defaults; load_policy rebuilds it."""
    from brax.training.agents.ppo import checkpoint

    obs_size = 27
    factory = functools.partial(policy.make_hybrid_ppo_networks, policy_hidden_layer_sizes=(16, 16))
    nets = factory(obs_size, N + 1, preprocess_observations_fn=running_statistics.normalize)
    normalizer = running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32")))
    params = (
        normalizer,
        nets.policy_network.init(jax.random.PRNGKey(0)),
        nets.value_network.init(jax.random.PRNGKey(1)),
    )
    cfg = checkpoint.network_config(
        observation_size=obs_size, action_size=N + 1, normalize_observations=True, network_factory=factory
    )
    checkpoint.save(tmp_path, 1, params, cfg)
    inference = checkpoint.load_policy(
        tmp_path / f"{1:012d}", network_factory=policy.make_hybrid_ppo_networks
    )
    obs = _fake_obs(jax.random.PRNGKey(2), (3,), obs_size)
    expected = ppo_networks.make_inference_fn(nets)(params, deterministic=True)(obs, jax.random.PRNGKey(0))[0]
    np.testing.assert_allclose(inference(obs, jax.random.PRNGKey(0))[0], expected, rtol=1e-6)
