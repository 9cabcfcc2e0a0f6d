"""TD actor-critic: the TD error as the advantage, with eligibility traces for TD(lambda).

Silver, UCL RL lecture 7, "Policy Gradient" (seed 001), slides "Estimating the Advantage Function
(2)" and "Policy Gradient with Eligibility Traces"; the study guide's "Online Actor-Critic" (seed
002, Algorithm 2). For the true value function the TD error
``delta = r + gamma V(s') - V(s)`` is an unbiased estimate of the advantage; here ``V_v`` is linear
in state features (default) or a :class:`~mbpg.learners.critics.ValueNetwork`. The backward view
with traces for both actor and critic (Sutton & Barto 2018, Sec. 13.6, without the ``gamma^t``
factor, as usual in practice):

    z <- gamma lambda z + grad_v V_v(s),            v <- v + beta delta z,
    e <- gamma lambda e + grad_theta log pi(a|s),   theta <- theta + alpha delta e.

``lambda = 0`` is the one-step TD actor-critic. The traces persist across updates (so learning
works online on incomplete episodes) and restart from zero at every episode end and with every new
sampler. Batching, bootstrapping: see :mod:`mbpg.learners.online_ac`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import nn

from mbpg.interfaces import StochasticPolicy
from mbpg.learners.base import check_finite, check_unit_interval, flat_parameters
from mbpg.learners.critics import ValueNetwork
from mbpg.learners.online_ac import (
    LinearValue,
    OnlineActorCritic,
    OnlineConfig,
    apply_increments,
    policy_scores,
    value_gradients,
)
from mbpg.rollout import Batch

CRITICS = ("linear", "network")


@dataclass(frozen=True)
class TDActorCriticConfig(OnlineConfig):
    """Configuration of :class:`TDActorCritic`."""

    trace_decay: float = 0.0
    """``lambda`` of the eligibility traces of actor and critic (0: TD(0) actor-critic)."""
    critic: Literal["linear", "network"] = "linear"
    """``"linear"`` (``V = x(s)^T v``) or ``"network"`` (a :class:`ValueNetwork`)."""
    state_features: Callable[[torch.Tensor], torch.Tensor] | None = None
    """Features ``x(s) [B, P]`` of the linear critic; None: see :class:`LinearValue`."""
    value_hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layers of the network critic."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_unit_interval(self, "trace_decay")
        if self.critic not in CRITICS:
            raise ValueError(f"TDActorCriticConfig.critic: expected one of {CRITICS}, got {self.critic!r}")
        if self.state_features is not None and (self.critic != "linear" or not callable(self.state_features)):
            raise ValueError(
                "TDActorCriticConfig.state_features: expected None, or a callable with critic='linear', "
                f"got {self.state_features!r} with critic={self.critic!r}"
            )


class TDActorCritic(OnlineActorCritic):
    """TD-error actor-critic, with eligibility traces when ``trace_decay > 0``."""

    name = "TDActorCritic"
    config_class = TDActorCriticConfig

    def __init__(self, policy: StochasticPolicy, config: TDActorCriticConfig | None = None) -> None:
        config = self.checked_config(config)
        super().__init__(policy, config)
        if config.critic == "linear":
            self.critic: nn.Module = LinearValue(policy.observation_space, features=config.state_features)
        else:
            dtype = next(policy.parameters()).dtype
            self.critic = ValueNetwork(
                policy.observation_space, hidden_sizes=config.value_hidden_sizes, dtype=dtype
            )
        n = config.num_envs
        self.actor_trace = torch.zeros(n, flat_parameters(policy).numel(), dtype=torch.float64)
        """``e [num_envs, D]``."""
        self.critic_trace = torch.zeros(n, flat_parameters(self.critic).numel(), dtype=torch.float64)
        """``z [num_envs, P]``."""

    def _sampler_for(self, env: Any) -> Any:
        previous = self._sampler
        sampler = super()._sampler_for(env)
        if sampler is not previous:  # a new sampler starts new episodes: traces start from zero
            self.actor_trace.zero_()
            self.critic_trace.zero_()
        return sampler

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        T, N = batch.rewards.shape
        valid = torch.as_tensor(batch.valid)
        obs = torch.as_tensor(batch.obs.reshape(T * N, *batch.obs.shape[2:]))
        next_obs = torch.as_tensor(batch.next_obs.reshape(obs.shape))
        with torch.no_grad():
            values = self.critic(torch.cat([obs, next_obs])).double()
        v, next_v = values[: T * N].reshape(T, N), values[T * N :].reshape(T, N)
        live = torch.as_tensor(~batch.terminated, dtype=torch.float64)  # truncation bootstraps
        delta = torch.where(valid, torch.as_tensor(batch.rewards) + cfg.discount * live * next_v - v, 0.0)
        check_finite(self.name, self.iteration, td_error=delta)
        scores = policy_scores(self._policy, obs, batch.actions.reshape(T * N, *batch.actions.shape[2:]))
        scores = scores.double().reshape(T, N, -1)
        grads = value_gradients(self.critic, obs).reshape(T, N, -1)
        e, z = self.actor_trace.clone(), self.critic_trace.clone()
        d_theta, d_v = torch.zeros_like(e[0]), torch.zeros_like(z[0])
        decay = cfg.discount * cfg.trace_decay
        ends = torch.as_tensor(batch.dones) & valid
        for t in range(T):
            m = valid[t, :, None]
            e = torch.where(m, decay * e + scores[t], e)
            z = torch.where(m, decay * z + grads[t], z)
            d_theta += (delta[t, :, None] * e).sum(0)
            d_v += (delta[t, :, None] * z).sum(0)
            e = torch.where(ends[t, :, None], 0.0, e)  # a new episode starts with fresh traces
            z = torch.where(ends[t, :, None], 0.0, z)
        count = max(int(valid.sum()), 1)
        apply_increments(
            self.name,
            self.iteration,
            policy=(self._policy, cfg.actor_learning_rate * d_theta / count),
            critic=(self.critic, cfg.critic_learning_rate * d_v / count),
        )
        self.actor_trace, self.critic_trace = e, z
        d = delta[valid]
        return {"td_error": float(d.mean()), "td_error_rms": float(d.pow(2).mean().sqrt())}

    def extra_state(self) -> dict[str, Any]:
        return {
            "critic": self.critic.state_dict(),
            "actor_trace": self.actor_trace.clone(),
            "critic_trace": self.critic_trace.clone(),
            "generator": self.generator.get_state(),
        }

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.critic.load_state_dict(state["critic"])
        self.actor_trace = state["actor_trace"].clone()
        self.critic_trace = state["critic_trace"].clone()
        self.generator.set_state(state["generator"])
