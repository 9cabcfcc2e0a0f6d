"""What the online actor-critics share: linear state values, per-sample value gradients, the update.

The online actor-critic family of Silver's UCL RL lecture 7, "Policy Gradient" (seed 001), and the
study guide's "Online Actor-Critic" (seed 002, Algorithm 2) lives in :mod:`mbpg.learners.qac`
(:class:`QAC`, a linear action-value critic by TD(0)), :mod:`mbpg.learners.td_actor_critic`
(:class:`TDActorCritic`, the TD error as the advantage, with eligibility traces) and
:mod:`mbpg.learners.copdac` (:class:`COPDACQ`, the compatible deterministic actor-critic).

All of them work online on incomplete episodes: a time limit (truncation) bootstraps from the true
final observation, a terminal state does not. Each update uses ``n_steps`` steps of ``num_envs``
environments with the parameters held fixed and applies the mean of the per-step increments;
``n_steps = num_envs = 1`` (the default) is exactly the one-transition-at-a-time algorithm of the
lecture and of the paper.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn
from torch.func import functional_call, grad, vmap

from mbpg.interfaces import StochasticPolicy
from mbpg.learners.base import (
    BatchLearner,
    check_finite,
    check_positive,
    check_unit_interval,
    flat_parameters,
    require_stochastic,
    set_flat_parameters,
)
from mbpg.learners.scores import per_sample_scores
from mbpg.rollout import Batch
from mbpg.spaces import obs_to_tensor


def example_observation(space: spaces.Space) -> Any:
    """One valid observation, batched ``[1, ...]``, to read feature sizes from."""
    if isinstance(space, spaces.Discrete):
        return np.asarray([space.start])
    return np.clip(np.zeros((1, *space.shape)), space.low, space.high)


class LinearValue(nn.Module):
    """``V_v(s) = x(s)^T v`` (``v`` from zero) on state features ``x(s) [B, P]``.

    Default features: the one-hot of a Discrete observation (tabular), or the flattened Box
    observation with a constant 1 appended. ``features(obs [B, ...] tensor) -> [B, P]`` overrides.
    """

    def __init__(self, observation_space: spaces.Space, *, features: Callable | None = None) -> None:
        super().__init__()
        if features is not None and not callable(features):
            raise ValueError(
                f"state_features: expected a callable obs [B, ...] -> [B, P] or None, got {features!r}"
            )
        self.observation_space = observation_space
        self.feature_fn = features
        size = self.state_features(torch.as_tensor(example_observation(observation_space))).shape[1]
        self.weight = nn.Parameter(torch.zeros(size, dtype=torch.float64))

    def state_features(self, obs: Any) -> torch.Tensor:
        """``x(s)``: ``[B, P]`` float64."""
        if self.feature_fn is not None:
            out = self.feature_fn(torch.as_tensor(obs))
            if not isinstance(out, torch.Tensor) or out.ndim != 2:
                raise ValueError(f"state_features: expected a tensor [B, P], got {type(out).__name__}")
            return out.double()
        x = obs_to_tensor(self.observation_space, obs, dtype=torch.float64)[0]
        if isinstance(self.observation_space, spaces.Discrete):
            return x
        return torch.cat([x, torch.ones(len(x), 1, dtype=x.dtype)], dim=1)

    def forward(self, obs: Any) -> torch.Tensor:
        return self.state_features(obs) @ self.weight


def value_gradients(critic: nn.Module, obs: torch.Tensor) -> torch.Tensor:
    """``grad_v V_v(s_i)`` per sample: ``[M, P]`` (float64), in ``critic.parameters()`` order."""
    if isinstance(critic, LinearValue):
        return critic.state_features(obs)
    params = {n: p.detach() for n, p in critic.named_parameters()}

    def value(p: dict[str, torch.Tensor], o: torch.Tensor) -> torch.Tensor:
        return functional_call(critic, p, (o[None],))[0]

    grads = vmap(grad(value), in_dims=(None, 0))(params, obs)
    return torch.cat([grads[n].reshape(len(obs), -1) for n in params], dim=1).double()


def policy_scores(policy: StochasticPolicy, obs: Any, actions: Any) -> torch.Tensor:
    """``grad_theta log pi(a_i|s_i)`` per sample: ``[M, D]`` float64 (see :func:`per_sample_scores`)."""
    if len(obs) == 1:  # the fully online case: plain autograd costs a tenth of vmap's set-up
        obs_t, act_t = torch.as_tensor(np.asarray(obs)), torch.as_tensor(np.asarray(actions))
        params = list(policy.parameters())
        with torch.enable_grad():  # callers may hold no_grad; torch.func.grad ignores it, autograd not
            grads = torch.autograd.grad(policy.log_prob(obs_t, act_t).sum(), params)
        return torch.cat([g.reshape(-1) for g in grads])[None].double()
    return per_sample_scores(policy, obs, actions).double()


def apply_increments(name: str, iteration: int, **increments: tuple[Any, torch.Tensor]) -> None:
    """Add each increment to its module's flat parameters (or to a plain tensor, in place).

    Every new value is checked first, so a refused (non-finite) update leaves all of them unchanged.
    """
    news = []
    for what, (target, inc) in increments.items():
        old = flat_parameters(target) if isinstance(target, nn.Module) else target
        new = old + inc.to(old.dtype)
        check_finite(name, iteration, **{f"{what} update": new})
        news.append((target, new))
    for target, new in news:
        if isinstance(target, nn.Module):
            set_flat_parameters(target, new)
        else:
            target.copy_(new)


@dataclass(frozen=True)
class OnlineConfig:
    """Fields every online actor-critic has (see the subclasses for the rest)."""

    actor_learning_rate: float = 0.01
    """Actor step size ``alpha`` (0 freezes the actor: the critic then evaluates the policy)."""
    critic_learning_rate: float = 0.1
    """Critic step size ``beta`` (of ``w`` and of the state value ``v``)."""
    discount: float = 0.99
    """Discount ``gamma``."""
    n_steps: int = 1
    """Steps per environment per update (1: fully online)."""
    num_envs: int = 1
    """Parallel environments; their increments are averaged."""
    seed: int = 0
    """Seeds the environments, the action noise and the learner's own draws."""

    def __post_init__(self) -> None:
        name = type(self).__name__
        if not self.actor_learning_rate >= 0:
            raise ValueError(
                f"{name}.actor_learning_rate: expected a value >= 0, got {self.actor_learning_rate!r}"
            )
        check_positive(self, "critic_learning_rate")
        check_positive(self, "n_steps", "num_envs", integer=True)
        check_unit_interval(self, "discount")

    @property
    def batch_steps(self) -> int:
        return self.n_steps * self.num_envs


class OnlineActorCritic(BatchLearner):
    """Base of QAC and TDActorCritic: a stochastic policy, step batches, the learner's own generator."""

    def __init__(self, policy: StochasticPolicy, config: Any) -> None:
        require_stochastic(policy, self.name)
        super().__init__(policy, config)
        self.generator = torch.Generator().manual_seed(int(config.seed) + 104_729)

    def collect(self, sampler: Any) -> Batch:
        return sampler.sample(self._policy, steps=self.config.batch_steps)
