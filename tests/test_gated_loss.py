"""gated_loss: the PPO loss whose policy terms cover only the agent steps the env applied
the action on. Oracles: brax's own compute_ppo_loss (every step open), and a float64
NumPy evaluation of the masked surrogate with its own GAE."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training import types
from brax.training.acme import running_statistics
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks

from hrp4_mjx.rl import gated_loss

B, T, OBS, ACT = 3, 6, 5, 2
KW = dict(entropy_cost=0.01, discounting=0.97, reward_scaling=0.1, gae_lambda=0.9, clipping_epsilon=0.2,
          normalize_advantage=True, vf_coefficient=0.5)


@pytest.fixture(scope="module")
def setup():
    net = ppo_networks.make_ppo_networks(OBS, ACT, preprocess_observations_fn=running_statistics.normalize,
                                         policy_hidden_layer_sizes=(8,), value_hidden_layer_sizes=(8,))
    k = jax.random.split(jax.random.PRNGKey(0), 10)
    params = ppo_losses.PPONetworkParams(policy=net.policy_network.init(k[0]),
                                         value=net.value_network.init(k[1]))
    norm = running_statistics.init_state(jax.ShapeDtypeStruct((OBS,), jnp.float32))
    obs = jax.random.normal(k[2], (B, T, OBS))
    next_obs = jax.random.normal(k[3], (B, T, OBS))
    # the behaviour policy: the current one, shifted, so the ratios differ from 1 (some clipped)
    shift = 0.3 * jax.random.normal(k[4], (B, T, 2 * ACT))
    logits = net.policy_network.apply(norm, params.policy, obs) + shift
    raw = net.parametric_action_distribution.sample_no_postprocessing(logits, k[5])
    log_prob = net.parametric_action_distribution.log_prob(logits, raw)
    truncation = jnp.zeros((B, T)).at[1, 3].set(1.0)
    discount = jnp.ones((B, T)).at[0, 2].set(0.0).at[1, 3].set(0.0)  # an end and a truncation
    mask = (jax.random.uniform(k[6], (B, T)) < 0.4).astype(jnp.float32).at[0, 0].set(1.0)

    def data(mask_values):
        return types.Transition(
            observation=obs, action=jnp.tanh(raw), reward=jax.random.normal(k[7], (B, T)), discount=discount,
            next_observation=next_obs,
            extras={"state_extras": {"truncation": truncation,
                                     "episode_metrics": {gated_loss.MASK_KEY: mask_values}},
                    "policy_extras": {"raw_action": raw, "log_prob": log_prob, "distribution_params": logits,
                                      "value": jnp.zeros((B, T))}})
    return net, params, norm, data, mask


def test_with_every_step_open_it_is_brax_loss(setup):
    """Mask all 1: the same loss, metrics and gradients as brax's compute_ppo_loss (also with
    the value clipping)."""
    net, params, norm, data, _ = setup
    d = data(jnp.ones((B, T)))
    rng = jax.random.PRNGKey(3)
    for extra in ({}, {"clipping_epsilon_value": 0.1}):
        ours, ours_m = gated_loss.gated_ppo_loss(params, norm, d, rng, net, **KW, **extra)
        ref, ref_m = ppo_losses.compute_ppo_loss(params, norm, d, rng, net, **KW, **extra)
        np.testing.assert_allclose(ours, ref, rtol=1e-5)
        for key, value in ref_m.items():
            np.testing.assert_allclose(ours_m[key], value, rtol=1e-5, atol=1e-7, err_msg=key)
        assert float(ours_m["gated_sample_fraction"]) == 1.0
        kw = {**KW, **extra}
        g_ours = jax.grad(lambda p, kw=kw: gated_loss.gated_ppo_loss(p, norm, d, rng, net, **kw)[0])(params)
        g_ref = jax.grad(lambda p, kw=kw: ppo_losses.compute_ppo_loss(p, norm, d, rng, net, **kw)[0])(params)
        for a, b in zip(jax.tree_util.tree_leaves(g_ours), jax.tree_util.tree_leaves(g_ref), strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-7)


def _numpy_policy_loss(net, params, norm, d, mask, kw):
    """The masked surrogate in float64 NumPy: lambda-returns (a truncation cuts them, a
    termination does not bootstrap), brax's advantage on them, normalised over the mask,
    min(rho A, clip(rho) A) averaged over it."""
    f64 = lambda x: np.asarray(x, np.float64)  # noqa: E731
    values = f64(net.value_network.apply(norm, params.value, d.observation))  # (B, T)
    boot = f64(net.value_network.apply(norm, params.value, d.next_observation[:, -1]))  # (B,)
    rewards, disc = f64(d.reward) * kw["reward_scaling"], f64(d.discount)
    trunc = f64(d.extras["state_extras"]["truncation"])
    term = (1 - disc) * (1 - trunc)
    gamma, adv = kw["discounting"], np.zeros((B, T))
    for b in range(B):
        nxt_values = np.append(values[b, 1:], boot[b])
        vs, acc = np.zeros(T), 0.0  # the lambda-returns: V + the GAE accumulator
        for t in reversed(range(T)):
            delta = rewards[b, t] + gamma * (1 - term[b, t]) * nxt_values[t] - values[b, t]
            delta *= 1 - trunc[b, t]
            acc = delta + gamma * kw["gae_lambda"] * (1 - term[b, t]) * (1 - trunc[b, t]) * acc
            vs[t] = values[b, t] + acc
        # the advantage brax's PPO takes: one step of TD on the lambda-returns
        nxt_vs = np.append(vs[1:], boot[b])
        adv[b] = (rewards[b] + gamma * (1 - term[b]) * nxt_vs - values[b]) * (1 - trunc[b])
    m = f64(mask).astype(bool)
    adv = (adv - adv[m].mean()) / (adv[m].std() + 1e-8)
    logits = net.policy_network.apply(norm, params.policy, d.observation)
    raw = d.extras["policy_extras"]["raw_action"]
    log_prob = f64(net.parametric_action_distribution.log_prob(logits, raw))
    rho = np.exp(log_prob - f64(d.extras["policy_extras"]["log_prob"]))
    eps = kw["clipping_epsilon"]
    surrogate = np.minimum(rho * adv, np.clip(rho, 1 - eps, 1 + eps) * adv)
    return -surrogate[m].mean()


def test_masked_policy_loss_is_the_surrogate_over_the_open_steps(setup):
    """A random mask: the policy loss is the NumPy surrogate over the open steps; the value
    loss is brax's (every step); what a closed step sampled changes neither the loss nor any
    gradient; the entropy term is the mean over the open steps."""
    net, params, norm, data, mask = setup
    d = data(mask)
    rng = jax.random.PRNGKey(4)
    loss, m = gated_loss.gated_ppo_loss(params, norm, d, rng, net, **KW)
    np.testing.assert_allclose(float(m["policy_loss"]), _numpy_policy_loss(net, params, norm, d, mask, KW),
                               rtol=1e-4)
    _, ref_m = ppo_losses.compute_ppo_loss(params, norm, d, rng, net, **KW)
    np.testing.assert_allclose(m["v_loss"], ref_m["v_loss"], rtol=1e-6)
    assert abs(float(m["policy_loss"]) - float(ref_m["policy_loss"])) > 1e-4  # the mask mattered
    np.testing.assert_allclose(float(m["gated_sample_fraction"]), float(np.mean(mask)), rtol=1e-6)
    # brax's tanh-Gaussian entropy is sampled with rng: drawn, as the loss does, time first
    logits = net.policy_network.apply(norm, params.policy, jnp.swapaxes(d.observation, 0, 1))
    entropy = net.parametric_action_distribution.entropy(logits, rng)
    open_entropy = float(np.sum(entropy * mask.T) / np.sum(mask))
    np.testing.assert_allclose(float(m["entropy_loss"]), -KW["entropy_cost"] * open_entropy, rtol=1e-5)

    # another action (and its behaviour log-prob) on every closed step: nothing changes
    closed = (1 - mask)[..., None]
    pe = d.extras["policy_extras"]
    raw2 = pe["raw_action"] + 0.7 * closed
    lp2 = jnp.where(mask > 0, pe["log_prob"], pe["log_prob"] - 1.3)
    d2 = d._replace(extras={**d.extras, "policy_extras": {**pe, "raw_action": raw2, "log_prob": lp2}})
    loss2, m2 = gated_loss.gated_ppo_loss(params, norm, d2, rng, net, **KW)
    np.testing.assert_allclose(loss2, loss, rtol=1e-6)
    np.testing.assert_allclose(m2["policy_loss"], m["policy_loss"], rtol=1e-6)
    grad = lambda dd: jax.grad(lambda p: gated_loss.gated_ppo_loss(p, norm, dd, rng, net, **KW)[0])(params)  # noqa: E731
    for a, b in zip(jax.tree_util.tree_leaves(grad(d)), jax.tree_util.tree_leaves(grad(d2)), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-5, atol=1e-7)


def test_no_open_step_gives_the_policy_no_gradient(setup):
    """Mask all 0 (no push in the batch): the policy's terms are 0 and its gradient is exactly
    0, while the value network still learns."""
    net, params, norm, data, _ = setup
    d = data(jnp.zeros((B, T)))
    rng = jax.random.PRNGKey(5)
    _, m = gated_loss.gated_ppo_loss(params, norm, d, rng, net, **KW)
    assert float(m["policy_loss"]) == 0.0 and float(m["entropy_loss"]) == 0.0
    g = jax.grad(lambda p: gated_loss.gated_ppo_loss(p, norm, d, rng, net, **KW)[0])(params)
    assert all(not np.any(np.asarray(x)) for x in jax.tree_util.tree_leaves(g.policy))
    assert any(np.any(np.asarray(x)) for x in jax.tree_util.tree_leaves(g.value))


def test_patch_swaps_brax_loss_and_restores_it():
    original = ppo_losses.compute_ppo_loss
    with gated_loss.patched_brax_loss():
        assert ppo_losses.compute_ppo_loss is gated_loss.gated_ppo_loss
    assert ppo_losses.compute_ppo_loss is original
    with pytest.raises(RuntimeError), gated_loss.patched_brax_loss():
        raise RuntimeError("inside")
    assert ppo_losses.compute_ppo_loss is original
    with pytest.raises(ValueError, match="distributional critic"):
        gated_loss.gated_ppo_loss(None, None, None, None, None, use_distributional_critic=True)
