"""Policy side of PPO: the hybrid Gaussian-Bernoulli action distribution (report 5.2) and
the report's network factories (2x64 tanh, no bias on the policy's action layer).

Both factories return brax `PPONetworks` and have brax's `NetworkFactory` signature, so
they plug straight into brax's trainer and checkpoints:

    ppo.train(..., network_factory=functools.partial(make_hybrid_ppo_networks, ...))
    brax.training.agents.ppo.checkpoint.load_policy(path, network_factory=<same factory>)

Conventions of the hybrid action (n continuous dims + 1 gate, env action_size = n + 1):

- policy output (2n + 1,) = [loc (n), scale_raw (n), gate_logit (1)];
  scale = (softplus(scale_raw) + min_std) * var_scale, as brax's NormalTanhDistribution.
- raw action (what brax stores as `raw_action`, pre-tanh) (n + 1,) = [u (n), b_enc],
  u ~ N(loc, scale), b ~ Bernoulli(sigmoid(gate_logit)), b_enc = +1.0 if b else -1.0.
- env action = postprocess(raw) = [tanh(u) (n), b_enc]; the env reads gate = action[-1] > 0.
  The gate entry is never squashed (tanh(+1) = 0.76 would still read as open, but the
  encoding is kept exact so that log_prob can decode it from either form).
"""

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import jax
import jax.numpy as jnp
from brax.training import distribution, networks, types
from brax.training.agents.ppo import networks as ppo_networks
from flax import linen

__all__ = [
    "GatedTanhBijector",
    "HybridGaussianBernoulli",
    "PolicyMLP",
    "make_hybrid_ppo_networks",
    "make_policy_network",
    "make_standard_ppo_networks",
]

_tanh = distribution.TanhBijector()


def _split_gate(x: jax.Array) -> tuple[jax.Array, jax.Array]:
    """(..., n + 1) -> continuous (..., n), gate (...,)."""
    return x[..., :-1], x[..., -1]


class GatedTanhBijector:
    """brax postprocessor for [u (n), b_enc]: tanh on the continuous part, identity on the
    gate. `forward_log_det_jacobian` is elementwise (..., n + 1), 0 in the gate column."""

    def forward(self, x: jax.Array) -> jax.Array:
        u, g = _split_gate(x)
        return jnp.concatenate([_tanh.forward(u), g[..., None]], axis=-1)

    def inverse(self, y: jax.Array) -> jax.Array:
        a, g = _split_gate(y)
        return jnp.concatenate([_tanh.inverse(a), g[..., None]], axis=-1)

    def forward_log_det_jacobian(self, x: jax.Array) -> jax.Array:
        u, g = _split_gate(x)
        return jnp.concatenate([_tanh.forward_log_det_jacobian(u), jnp.zeros_like(g)[..., None]], axis=-1)


class _HybridDist:
    """Pre-tanh hybrid distribution for one batch of parameters.

    loc, scale: (..., n) Gaussian of the pre-tanh continuous action; logit: (...,) gate logit.
    `loc` and `scale` carry brax's names because brax's PPO loss logs them as metrics.
    """

    def __init__(self, loc: jax.Array, scale: jax.Array, logit: jax.Array):
        self.loc = loc
        self.scale = scale
        self.logit = logit
        self.normal = distribution._NormalDistribution(loc=loc, scale=scale)

    @property
    def prob(self) -> jax.Array:
        """(...,) gate-open probability p = sigmoid(logit)."""
        return jax.nn.sigmoid(self.logit)

    def sample(self, seed: jax.Array) -> jax.Array:
        """(..., n + 1) raw action [u, b_enc]."""
        key_u, key_b = jax.random.split(seed)
        u = self.normal.sample(key_u)
        b = jax.random.bernoulli(key_b, self.prob)
        b_enc = jnp.where(b, 1.0, -1.0).astype(u.dtype)
        return jnp.concatenate([u, b_enc[..., None]], axis=-1)

    def mode(self) -> jax.Array:
        """(..., n + 1) raw mode [loc, +1 if p > 0.5 else -1] (p > 0.5 <=> logit > 0)."""
        b_enc = jnp.where(self.logit > 0.0, 1.0, -1.0).astype(self.loc.dtype)
        return jnp.concatenate([self.loc, b_enc[..., None]], axis=-1)

    def bernoulli_log_prob(self, b: jax.Array) -> jax.Array:
        """(...,) log Bern(b | p) for b in {0, 1} (bool), via log-sigmoid (no log(0))."""
        return jnp.where(b, jax.nn.log_sigmoid(self.logit), jax.nn.log_sigmoid(-self.logit))

    def bernoulli_entropy(self) -> jax.Array:
        """(...,) H(p) = -p log p - (1 - p) log(1 - p), nats."""
        p = self.prob
        return -(p * jax.nn.log_sigmoid(self.logit) + (1.0 - p) * jax.nn.log_sigmoid(-self.logit))

    def kl_divergence(self, old_dist: "_HybridDist") -> jax.Array:
        """(...,) KL(old || self) of the gated distribution whose density `log_prob` is:
        KL_bern(p_old || p) + p_old * KL_gauss(old || self), the Gaussian term exactly as
        brax's `_NormalDistribution.kl_divergence` (pre-tanh; tanh is a bijection, so it
        does not change a KL). brax's PPO reports its mean as `kl_mean`, which only the
        ADAPTIVE_KL learning-rate schedule uses."""
        p_old = old_dist.prob
        kl_bern = p_old * (jax.nn.log_sigmoid(old_dist.logit) - jax.nn.log_sigmoid(self.logit)) + (
            1.0 - p_old
        ) * (jax.nn.log_sigmoid(-old_dist.logit) - jax.nn.log_sigmoid(-self.logit))
        return kl_bern + p_old * self.normal.kl_divergence(old_dist.normal)


class HybridGaussianBernoulli(distribution.ParametricDistribution):
    """Hybrid Gaussian-Bernoulli policy distribution, a drop-in brax
    `parametric_action_distribution` (brax's PPO inference fn and `compute_ppo_loss` call
    `sample_no_postprocessing`, `log_prob`, `postprocess`, `mode`, `entropy`, `create_dist`).

    Shapes: parameters (..., 2n + 1) = [loc, scale_raw, gate_logit]; raw actions
    (..., n + 1) = [u (pre-tanh), b_enc (+1 open / -1 closed)]; log_prob, entropy (...,).

    - log_prob(params, raw) = log Bern(b | p) + b * sum_i [log N(u_i | loc_i, scale_i)
      - log|d tanh(u_i)/du_i|], the continuous term exactly brax's NormalTanhDistribution
      log_prob. With the gate closed (b = 0) it is exactly log(1 - p), independent of u:
      when the agent does not act its continuous action is irrelevant (and gets no gradient).
    - entropy(params, seed) = H_bern(p) + H_gauss, with H_gauss brax's one-sample
      estimate for the tanh-Gaussian (analytic Gaussian entropy + the tanh log-det-Jacobian
      at a sample drawn with `seed`, exactly what NormalTanhDistribution.entropy returns for
      the same seed). H_gauss is NOT weighted by p (DESIGN: H = H_bern + H_gauss), so the
      Gaussian keeps its exploration bonus while the gate is mostly closed.
    - mode(params) = [tanh(loc), +1 if p > 0.5 else -1] (report: act only if p > 0.5).
    - sample(params, seed) = postprocess(raw sample) = [tanh(u), b_enc].
    - create_dist(params).kl_divergence(old) = KL_bern + p_old * KL_gauss (see _HybridDist).

    `reparametrizable` is False (the Bernoulli part is not); PPO does not need it.
    """

    def __init__(self, event_size: int, min_std: float = 0.001, var_scale: float = 1.0):
        """event_size: n + 1 (the env's action_size: n continuous dims + the gate)."""
        if event_size < 2:
            raise ValueError(f"event_size = n + 1 must be >= 2 (got {event_size})")
        self._n = event_size - 1
        super().__init__(
            param_size=2 * self._n + 1,
            postprocessor=GatedTanhBijector(),
            event_ndims=1,
            reparametrizable=False,
        )
        self._min_std = min_std
        self._var_scale = var_scale

    @property
    def event_size(self) -> int:
        return self._n + 1

    @property
    def continuous_size(self) -> int:
        return self._n

    def create_dist(self, parameters: jax.Array) -> _HybridDist:
        n = self._n
        loc = parameters[..., :n]
        scale = (jax.nn.softplus(parameters[..., n : 2 * n]) + self._min_std) * self._var_scale
        return _HybridDist(loc=loc, scale=scale, logit=parameters[..., 2 * n])

    def gate_prob(self, parameters: jax.Array) -> jax.Array:
        """(...,) p_theta(s) = sigmoid(gate_logit), e.g. to plot the report's Fig. 21."""
        return jax.nn.sigmoid(parameters[..., 2 * self._n])

    def log_prob(self, parameters: jax.Array, actions: jax.Array) -> jax.Array:
        """(...,) log pi of raw (pre-tanh) actions (..., n + 1); gate open iff actions[-1] > 0."""
        dist = self.create_dist(parameters)
        u, g = _split_gate(actions)
        b = g > 0.0
        log_gauss = jnp.sum(dist.normal.log_prob(u) - _tanh.forward_log_det_jacobian(u), axis=-1)
        # where, not b * log_gauss: the closed-gate value is exactly log(1 - p).
        return dist.bernoulli_log_prob(b) + jnp.where(b, log_gauss, 0.0)

    def entropy(self, parameters: jax.Array, seed: jax.Array) -> jax.Array:
        """(...,) H_bern(p) + H_gauss (unweighted), H_gauss as brax's NormalTanhDistribution."""
        dist = self.create_dist(parameters)
        h_gauss = dist.normal.entropy() + _tanh.forward_log_det_jacobian(dist.normal.sample(seed=seed))
        return dist.bernoulli_entropy() + jnp.sum(h_gauss, axis=-1)


class PolicyMLP(linen.Module):
    """brax's MLP (same layer names `hidden_<i>`, so param trees look like brax's) with a
    switch for the bias of the last (action) layer: the seed code's policy has none (the
    distribution parameters are a linear map of the last hidden features; hidden layers
    keep their biases). (B, obs) -> (B, layer_sizes[-1])."""

    layer_sizes: Sequence[int]
    activation: networks.ActivationFn = linen.tanh
    kernel_init: networks.Initializer = jax.nn.initializers.lecun_uniform()
    action_layer_bias: bool = False
    # zeros for the action layer's kernel: the untrained policy outputs loc 0, scale_raw 0
    # and gate logit 0 for every observation, so its deterministic action is exactly the
    # nominal plan (no displacement, gate closed at p = 0.5) and its exploration std is
    # softplus(0) = 0.69 everywhere (residual-RL practice; the report initialises at random)
    zero_action_layer: bool = False

    @linen.compact
    def __call__(self, data: jax.Array) -> jax.Array:
        hidden = data
        last = len(self.layer_sizes) - 1
        for i, size in enumerate(self.layer_sizes):
            hidden = linen.Dense(
                size,
                name=f"hidden_{i}",
                kernel_init=(jax.nn.initializers.zeros if i == last and self.zero_action_layer
                             else self.kernel_init),
                use_bias=self.action_layer_bias if i == last else True,
            )(hidden)
            if i != last:
                hidden = self.activation(hidden)
        return hidden


def make_policy_network(
    param_size: int,
    obs_size: types.ObservationSize,
    preprocess_observations_fn: types.PreprocessObservationFn = types.identity_observation_preprocessor,
    hidden_layer_sizes: Sequence[int] = (64, 64),
    activation: networks.ActivationFn = linen.tanh,
    kernel_init: networks.Initializer | None = None,
    action_layer_bias: bool = False,
    obs_key: str = "state",
    zero_action_layer: bool = False,
    mirror: tuple | None = None,
) -> networks.FeedForwardNetwork:
    """brax FeedForwardNetwork around PolicyMLP, as brax's `networks.make_policy_network`
    (tanh_normal branch): init(key) -> params; apply(normalizer_params, params, obs (B, obs)
    or a Mapping with `obs_key`) -> (B, param_size) distribution parameters.
    kernel_init None: lecun_uniform, brax's default. zero_action_layer: see PolicyMLP.

    mirror: None, or (obs_index, obs_sign, param_sign) from `mirror.policy_mirror`: the
    policy is then mirror-symmetric by construction, out(o) = (f(o) + param_sign x
    f(o[obs_index] x obs_sign)) / 2 with f the MLP (each on the normalised observation), so
    out(mirror(o)) = param_sign x out(o) for every parameter set. The same parameters serve
    with or without it: an agent trained without can be evaluated (or trained on) with it."""
    module = PolicyMLP(
        layer_sizes=list(hidden_layer_sizes) + [param_size],
        activation=activation,
        kernel_init=jax.nn.initializers.lecun_uniform() if kernel_init is None else kernel_init,
        action_layer_bias=action_layer_bias,
        zero_action_layer=zero_action_layer,
    )

    def apply(processor_params, policy_params, obs):
        if isinstance(obs, Mapping):
            obs, processor_params = obs[obs_key], networks.normalizer_select(processor_params, obs_key)

        def mlp(raw):
            return module.apply(policy_params, preprocess_observations_fn(raw, processor_params))

        if mirror is None:
            return mlp(obs)
        obs_index, obs_sign, param_sign = (jnp.asarray(m) for m in mirror)
        # mirrored before the normaliser, whose statistics are the raw observations'
        return 0.5 * (mlp(obs) + param_sign * mlp(obs[..., obs_index] * obs_sign))

    dummy_obs = jnp.zeros((1, networks._get_obs_state_size(obs_size, obs_key)))
    return networks.FeedForwardNetwork(init=lambda key: module.init(key, dummy_obs), apply=apply)


def _make_networks(
    dist: distribution.ParametricDistribution,
    observation_size: types.ObservationSize,
    preprocess_observations_fn: types.PreprocessObservationFn,
    policy_hidden_layer_sizes: Sequence[int],
    value_hidden_layer_sizes: Sequence[int],
    activation: networks.ActivationFn,
    policy_obs_key: str,
    value_obs_key: str,
    action_layer_bias: bool,
    policy_network_kernel_init_fn: Callable[..., Any],
    policy_network_kernel_init_kwargs: Mapping[str, Any] | None,
    value_network_kernel_init_fn: Callable[..., Any],
    value_network_kernel_init_kwargs: Mapping[str, Any] | None,
    zero_action_layer: bool,
    mirror: tuple | None,
) -> ppo_networks.PPONetworks:
    policy_network = make_policy_network(
        dist.param_size,
        observation_size,
        preprocess_observations_fn=preprocess_observations_fn,
        hidden_layer_sizes=policy_hidden_layer_sizes,
        activation=activation,
        kernel_init=policy_network_kernel_init_fn(**(policy_network_kernel_init_kwargs or {})),
        action_layer_bias=action_layer_bias,
        obs_key=policy_obs_key,
        zero_action_layer=zero_action_layer,
        mirror=mirror,
    )
    value_network = networks.make_value_network(
        observation_size,
        preprocess_observations_fn=preprocess_observations_fn,
        hidden_layer_sizes=value_hidden_layer_sizes,
        activation=activation,
        obs_key=value_obs_key,
        kernel_init=value_network_kernel_init_fn(**(value_network_kernel_init_kwargs or {})),
    )
    return ppo_networks.PPONetworks(
        policy_network=policy_network,
        value_network=value_network,
        parametric_action_distribution=dist,
    )


# The factories' keyword names and default types follow brax's make_ppo_networks so that
# brax's checkpoint config (which stores every keyword default, and maps `activation` and
# `*_kernel_init_fn` to registered names) round-trips them.


def make_standard_ppo_networks(
    observation_size: types.ObservationSize,
    action_size: int,
    preprocess_observations_fn: types.PreprocessObservationFn = types.identity_observation_preprocessor,
    policy_hidden_layer_sizes: Sequence[int] = (64, 64),
    value_hidden_layer_sizes: Sequence[int] = (64, 64),
    activation: networks.ActivationFn = linen.tanh,
    policy_obs_key: str = "state",
    value_obs_key: str = "state",
    action_layer_bias: bool = False,
    min_std: float = 0.001,
    policy_network_kernel_init_fn: Callable[..., Any] = jax.nn.initializers.lecun_uniform,
    policy_network_kernel_init_kwargs: Mapping[str, Any] | None = None,
    value_network_kernel_init_fn: Callable[..., Any] = jax.nn.initializers.lecun_uniform,
    value_network_kernel_init_kwargs: Mapping[str, Any] | None = None,
    zero_action_layer: bool = False,
    var_scale: float = 1.0,
    mirror: tuple | None = None,
) -> ppo_networks.PPONetworks:
    """brax's make_ppo_networks (tanh_normal) with the report's architecture: policy and
    value MLPs 2x64 tanh, no bias on the policy's action layer (value net: brax's, biased).
    Policy output (B, 2 * action_size) = [loc, scale_raw]; value output (B,). var_scale
    multiplies the Gaussian's std (brax's NormalTanhDistribution's); mirror makes the policy
    mirror-symmetric (make_policy_network)."""
    return _make_networks(
        distribution.NormalTanhDistribution(event_size=action_size, min_std=min_std, var_scale=var_scale),
        observation_size,
        preprocess_observations_fn,
        policy_hidden_layer_sizes,
        value_hidden_layer_sizes,
        activation,
        policy_obs_key,
        value_obs_key,
        action_layer_bias,
        policy_network_kernel_init_fn,
        policy_network_kernel_init_kwargs,
        value_network_kernel_init_fn,
        value_network_kernel_init_kwargs,
        zero_action_layer,
        mirror,
    )


def make_hybrid_ppo_networks(
    observation_size: types.ObservationSize,
    action_size: int,
    preprocess_observations_fn: types.PreprocessObservationFn = types.identity_observation_preprocessor,
    policy_hidden_layer_sizes: Sequence[int] = (64, 64),
    value_hidden_layer_sizes: Sequence[int] = (64, 64),
    activation: networks.ActivationFn = linen.tanh,
    policy_obs_key: str = "state",
    value_obs_key: str = "state",
    action_layer_bias: bool = False,
    min_std: float = 0.001,
    policy_network_kernel_init_fn: Callable[..., Any] = jax.nn.initializers.lecun_uniform,
    policy_network_kernel_init_kwargs: Mapping[str, Any] | None = None,
    value_network_kernel_init_fn: Callable[..., Any] = jax.nn.initializers.lecun_uniform,
    value_network_kernel_init_kwargs: Mapping[str, Any] | None = None,
    zero_action_layer: bool = False,
    var_scale: float = 1.0,
    mirror: tuple | None = None,
) -> ppo_networks.PPONetworks:
    """PPO networks with the HybridGaussianBernoulli distribution. action_size = n + 1 (the
    env's, gate last). Policy output (B, 2n + 1) = [loc, scale_raw, gate_logit] from one
    bias-free action layer (set action_layer_bias=True to give the gate a learnable base
    rate); value output (B,). var_scale multiplies the Gaussian's std; mirror makes the
    policy mirror-symmetric (make_policy_network)."""
    return _make_networks(
        HybridGaussianBernoulli(event_size=action_size, min_std=min_std, var_scale=var_scale),
        observation_size,
        preprocess_observations_fn,
        policy_hidden_layer_sizes,
        value_hidden_layer_sizes,
        activation,
        policy_obs_key,
        value_obs_key,
        action_layer_bias,
        policy_network_kernel_init_fn,
        policy_network_kernel_init_kwargs,
        value_network_kernel_init_fn,
        value_network_kernel_init_kwargs,
        zero_action_layer,
        mirror,
    )
