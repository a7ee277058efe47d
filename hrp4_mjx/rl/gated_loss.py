"""The PPO loss with the policy's terms over the agent steps whose action the env applied.

Where the env itself closes the action's gate (`act_after_push_window`: the action acts
only on the N agent steps after a push; the residual observer's gate), the sampled action
of a closed step changes nothing: its advantage is independent of it, so brax's policy
loss, a mean over every sample, adds zero-mean noise from those steps to the gradient,
and the entropy bonus widens the policy on them. In the push window the gate is open on
about 12% of the training samples (docs/gpu_training.md). This loss is brax's
(`brax.training.agents.ppo.losses.compute_ppo_loss`, same arguments, same metrics) with the
surrogate, the advantage normalisation and the entropy taken over the open steps only;
the value loss and the diagnostics (KL, the distribution's loc and std) stay over all
samples, as the value of every state is still learnt.

The mask travels as the env's per-step `gate_open` metric, which
`env.EpisodeStatsWrapper(loss_mask=True)` copies into info['episode_metrics'] under
MASK_KEY (brax's PPO unroll keeps only info's 'truncation', 'episode_metrics' and
'episode_done'). `patched_brax_loss()` puts this loss in brax's place for one
`ppo.train` call. A policy with a learned gate (the hybrid) must not use it: there the
gate is the action.
"""

from __future__ import annotations

import contextlib

import jax
import jax.numpy as jnp
from brax.training.agents.ppo import losses as ppo_losses

MASK_KEY = "policy_loss_mask"  # info['episode_metrics'] entry: 1 where the action acted this step


def masked_mean(x, mask):
    """Mean of x over mask (same shape, 0/1); 0 where the mask is empty."""
    return jnp.sum(x * mask) / jnp.maximum(jnp.sum(mask), 1.0)


def gated_ppo_loss(params, normalizer_params, data, rng, ppo_network, entropy_cost: float = 1e-4,
                   discounting: float = 0.9, reward_scaling: float = 1.0, gae_lambda: float = 0.95,
                   clipping_epsilon: float = 0.3, normalize_advantage: bool = True,
                   vf_coefficient: float = 0.5, clipping_epsilon_value: float | None = None,
                   use_distributional_critic: bool = False):
    """(loss, metrics) as brax's compute_ppo_loss, data [B, T], with the policy's surrogate,
    its advantage normalisation and the entropy bonus over the samples whose
    data.extras['state_extras']['episode_metrics'][MASK_KEY] is 1. With every mask entry 1
    it is brax's loss (tests/test_gated_loss.py compares them)."""
    if use_distributional_critic:
        raise ValueError("policy_loss_on_gated_steps: the distributional critic is not supported "
                         "(use_distributional_critic = True)")
    dist = ppo_network.parametric_action_distribution
    data = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), data)  # time first, as GAE scans
    policy_logits = ppo_network.policy_network.apply(normalizer_params, params.policy, data.observation)
    baseline = ppo_network.value_network.apply(normalizer_params, params.value, data.observation)
    terminal_obs = jax.tree_util.tree_map(lambda x: x[-1], data.next_observation)
    bootstrap_value = ppo_network.value_network.apply(normalizer_params, params.value, terminal_obs)

    truncation = data.extras["state_extras"]["truncation"]
    termination = (1 - data.discount) * (1 - truncation)
    mask = data.extras["state_extras"]["episode_metrics"][MASK_KEY].astype(baseline.dtype)
    vs, advantages = ppo_losses.compute_gae(truncation=truncation, termination=termination,
                                            rewards=data.reward * reward_scaling, values=baseline,
                                            bootstrap_value=bootstrap_value, lambda_=gae_lambda,
                                            discount=discounting)
    if normalize_advantage:  # over the open steps: the closed ones carry no policy gradient
        mean = masked_mean(advantages, mask)
        std = jnp.sqrt(masked_mean((advantages - mean) ** 2, mask))
        advantages = (advantages - mean) / (std + 1e-8)
    log_prob = dist.log_prob(policy_logits, data.extras["policy_extras"]["raw_action"])
    rho = jnp.exp(log_prob - data.extras["policy_extras"]["log_prob"])
    surrogate = jnp.minimum(rho * advantages,
                            jnp.clip(rho, 1 - clipping_epsilon, 1 + clipping_epsilon) * advantages)
    policy_loss = -masked_mean(surrogate, mask)

    v_loss = (vs - baseline) ** 2
    if clipping_epsilon_value is not None:
        old_values = data.extras["policy_extras"]["value"]
        eps = clipping_epsilon_value
        v_clipped = old_values + jnp.clip(baseline - old_values, -eps, eps)
        v_loss = jnp.maximum(v_loss, (vs - v_clipped) ** 2)
    v_loss = jnp.mean(v_loss) * 0.5 * vf_coefficient

    entropy = masked_mean(dist.entropy(policy_logits, rng), mask)
    entropy_loss = entropy_cost * -entropy
    total_loss = policy_loss + v_loss + entropy_loss

    new_dist = dist.create_dist(policy_logits)
    old_dist = dist.create_dist(data.extras["policy_extras"]["distribution_params"])
    kl = jnp.mean(new_dist.kl_divergence(old_dist)) if hasattr(new_dist, "kl_divergence") else jnp.zeros(())
    return total_loss, {
        "total_loss": total_loss, "policy_loss": policy_loss, "v_loss": v_loss,
        "entropy_loss": entropy_loss, "kl_mean": kl,
        "policy_dist_mean_std": jnp.mean(new_dist.scale), "policy_dist_max_std": jnp.max(new_dist.scale),
        "policy_dist_min_std": jnp.min(new_dist.scale), "policy_dist_mean_loc": jnp.mean(new_dist.loc),
        "policy_dist_max_loc": jnp.max(new_dist.loc), "policy_dist_min_loc": jnp.min(new_dist.loc),
        # the share of samples the policy's terms were taken over
        "gated_sample_fraction": jnp.mean(mask),
    }


@contextlib.contextmanager
def patched_brax_loss():
    """brax's PPO trainer with gated_ppo_loss for the duration: its train() looks
    compute_ppo_loss up in brax's losses module when it builds the loss, so the patch
    must be in place when ppo.train is called; restored afterwards, even on an error."""
    original = ppo_losses.compute_ppo_loss
    ppo_losses.compute_ppo_loss = gated_ppo_loss
    try:
        yield
    finally:
        ppo_losses.compute_ppo_loss = original


__all__ = ["MASK_KEY", "masked_mean", "gated_ppo_loss", "patched_brax_loss"]
