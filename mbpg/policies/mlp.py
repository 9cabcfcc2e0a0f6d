"""Neural-network policies: Gaussian and categorical MLPs (stochastic) and a deterministic MLP.

* ``GaussianMLPPolicy``: ``a ~ N(mu_w(s), diag(sigma^2))`` with a state-independent learnable
  ``log sigma``, the continuous-action actor of PPO / TRPO (Schulman et al. 2015, 2017) as in
  CleanRL's ``ppo_continuous_action.py`` (``Agent.actor_mean`` and ``actor_logstd``).
* ``CategoricalMLPPolicy``: ``pi(.|s) = softmax(f_w(s))``, CleanRL's ``ppo.py`` actor.
* ``DeterministicMLPPolicy``: ``a = mu_w(s)`` for deterministic policy gradients (DDPG, Lillicrap
  et al. 2016; TD3, Fujimoto et al. 2018), squashed into finite Box bounds by
  ``a = c + r tanh(y)`` with centre ``c = (high + low) / 2`` and radius ``r = (high - low) / 2``.

Weights are orthogonally initialised with a small last layer (gain 0.01), see
:mod:`mbpg.policies._common`. MLP policies default to float32.
"""

from __future__ import annotations

from typing import Any

import torch
from gymnasium import spaces
from torch import nn

from mbpg.interfaces import DeterministicPolicy, StochasticPolicy
from mbpg.policies._common import (
    CategoricalHead,
    CategoricalMLPActor,
    GaussianHead,
    GaussianMLPActor,
    box_bounds,
    check_hidden_sizes,
    constructor_spec,
    initial_log_std,
    make_rollout_actor,
    mlp,
    require_box_actions,
    require_discrete_actions,
    resolve_activation,
    resolve_dtype,
    run_mlp,
)
from mbpg.spaces import flat_dim


class GaussianMLPPolicy(GaussianHead, StochasticPolicy):
    """``a ~ N(mu_w(s), diag(sigma^2))``, ``mu_w`` an MLP, ``log sigma`` state-independent.

    Args:
        observation_space: Box or Discrete (one-hot input).
        action_space: Box (``act_dim = prod(shape)``).
        hidden_sizes: widths of the hidden layers; ``()`` gives a linear mean.
        activation: ``"tanh"`` (default), ``"relu"``, ``"elu"``, ``"gelu"``, ``"silu"``,
            ``"leaky_relu"`` or an ``nn.Module`` class.
        std: initial standard deviation, a positive scalar or ``[act_dim]`` values (CleanRL
            starts at 1, ``log sigma = 0``).
        learn_std: when False ``log sigma`` is a buffer, not a parameter.
        dtype: ``torch.float32`` (default) or ``torch.float64``.

    Actions are not clipped to the action space (clip in the environment if it needs it), so
    that ``log_prob`` of a stored action is the density it was sampled from.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        hidden_sizes: Any = (64, 64),
        activation: Any = "tanh",
        std: Any = 1.0,
        learn_std: bool = True,
        dtype: Any = torch.float32,
    ) -> None:
        super().__init__(observation_space, action_space)
        require_box_actions(action_space, policy="GaussianMLPPolicy", instead="CategoricalMLPPolicy")
        dtype = resolve_dtype(dtype)
        self.act_dim = flat_dim(action_space)
        self.mean_net = mlp(
            self.obs_dim,
            check_hidden_sizes(hidden_sizes),
            self.act_dim,
            activation=resolve_activation(activation),
            output_gain=0.01,
            dtype=dtype,
        )
        log_std = initial_log_std(std, self.act_dim, dtype=dtype)
        if learn_std:
            self.log_std = nn.Parameter(log_std)
        else:
            self.register_buffer("log_std", log_std)
        self._spec = constructor_spec(
            hidden_sizes=hidden_sizes, activation=activation, std=std, learn_std=learn_std, dtype=dtype
        )

    def _mean_std(self, obs: Any) -> tuple[torch.Tensor, torch.Tensor]:
        mean = run_mlp(self.mean_net, self.features(obs))
        return mean, self.log_std.exp().expand_as(mean)

    def rollout_actor(self, generator: torch.Generator | None) -> GaussianMLPActor | None:
        """A numpy actor for rollouts (see :mod:`mbpg.policies._common`); None for subclasses,
        whose forward pass may differ."""
        if type(self) is not GaussianMLPPolicy:
            return None
        log_std = self.log_std.detach().numpy()
        return make_rollout_actor(self, self.mean_net, GaussianMLPActor, generator, log_std=log_std)


class CategoricalMLPPolicy(CategoricalHead, StochasticPolicy):
    """``pi(.|s) = softmax(f_w(s))`` over Discrete actions, ``f_w`` an MLP of logits.

    Args:
        observation_space: Box or Discrete (one-hot input).
        action_space: Discrete (distribution indices ``0..n-1``; ``act`` adds
            ``action_space.start``).
        hidden_sizes: widths of the hidden layers; ``()`` gives linear logits.
        activation: as for :class:`GaussianMLPPolicy`.
        dtype: ``torch.float32`` (default) or ``torch.float64``.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        hidden_sizes: Any = (64, 64),
        activation: Any = "tanh",
        dtype: Any = torch.float32,
    ) -> None:
        super().__init__(observation_space, action_space)
        require_discrete_actions(
            action_space,
            policy="CategoricalMLPPolicy",
            instead="GaussianMLPPolicy or TanhGaussianPolicy",
        )
        dtype = resolve_dtype(dtype)
        self.n_actions = int(action_space.n)
        self.logits_net = mlp(
            self.obs_dim,
            check_hidden_sizes(hidden_sizes),
            self.n_actions,
            activation=resolve_activation(activation),
            output_gain=0.01,
            dtype=dtype,
        )
        self._spec = constructor_spec(hidden_sizes=hidden_sizes, activation=activation, dtype=dtype)

    def logits(self, obs: Any) -> torch.Tensor:
        """``f_w(s)``: ``[B, n_actions]``."""
        return run_mlp(self.logits_net, self.features(obs))

    def rollout_actor(self, generator: torch.Generator | None) -> CategoricalMLPActor | None:
        """A numpy actor for rollouts (see :mod:`mbpg.policies._common`); None for subclasses,
        whose forward pass may differ."""
        if type(self) is not CategoricalMLPPolicy:
            return None
        return make_rollout_actor(self, self.logits_net, CategoricalMLPActor, generator)


class DeterministicMLPPolicy(DeterministicPolicy):
    """``a = mu_w(s)``; per action dimension ``c + r tanh(y)`` where both bounds are finite, the
    plain linear output ``y`` where either bound is infinite.

    Args:
        observation_space: Box or Discrete (one-hot input).
        action_space: Box (``act_dim = prod(shape)``).
        hidden_sizes: widths of the hidden layers; default ``(256, 256)`` as in TD3.
        activation: default ``"relu"`` as in DDPG / TD3; see :class:`GaussianMLPPolicy`.
        dtype: ``torch.float32`` (default) or ``torch.float64``.

    The small last layer starts the policy near the centre of the box (near 0 if unbounded). A
    half-bounded dimension (one bound infinite) is linear, clamped at its finite bound.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        hidden_sizes: Any = (256, 256),
        activation: Any = "relu",
        dtype: Any = torch.float32,
    ) -> None:
        super().__init__(observation_space, action_space)
        require_box_actions(
            action_space,
            policy="DeterministicMLPPolicy (deterministic policy gradients)",
            instead="CategoricalMLPPolicy or SoftmaxPolicy",
        )
        dtype = resolve_dtype(dtype)
        self.act_dim = flat_dim(action_space)
        self.net = mlp(
            self.obs_dim,
            check_hidden_sizes(hidden_sizes),
            self.act_dim,
            activation=resolve_activation(activation),
            output_gain=0.01,
            dtype=dtype,
        )
        low, high = box_bounds(action_space, dtype=dtype)
        bounded = torch.isfinite(low) & torch.isfinite(high)
        self.register_buffer("bounded", bounded)
        self.register_buffer("centre", torch.where(bounded, (high + low) / 2, 0.0))
        self.register_buffer("radius", torch.where(bounded, (high - low) / 2, 1.0))
        self.register_buffer("low", low)
        self.register_buffer("high", high)
        self._spec = constructor_spec(hidden_sizes=hidden_sizes, activation=activation, dtype=dtype)

    def forward(self, obs: Any) -> torch.Tensor:
        """Actions ``[B, act_dim]`` for ``obs [B, obs_dim]`` (or one observation)."""
        y = self.net(self.features(obs))
        a = torch.where(self.bounded, self.centre + self.radius * torch.tanh(y), y)
        # c + r tanh(y) can round past a bound by an ulp; the clamp keeps act() in the space.
        return torch.clamp(a, self.low, self.high)
