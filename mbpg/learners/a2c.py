"""Advantage actor-critic, batched and synchronous (A2C). Mnih et al. 2016, "Asynchronous methods for
deep reinforcement learning", ICML, Algorithm S3, in its synchronous form.

Every ``n_steps`` steps of ``num_envs`` environments, one gradient step on

    L = -E[log pi(a|s) A] + c_v E[(V(s) - R)^2] / 2 - c_e E[H[pi(.|s)]],

with ``A`` by GAE(lambda) (``gae_lambda=1`` gives the paper's n-step returns
``R_t = r_t + gamma r_{t+1} + ... + gamma^k V(s_{t+k})``, bootstrapped at the batch end and at time
limits, cut at terminal states). Defaults are Stable-Baselines3's (RMSprop, lr 7e-4, n_steps 5).
The study-guide seed (002) derives it as the online actor-critic with a critic baseline.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mbpg.interfaces import StochasticPolicy
from mbpg.learners.base import (
    BatchLearner,
    NonFiniteUpdateError,
    check_positive,
    check_unit_interval,
    require_stochastic,
)
from mbpg.learners.critics import ValueNetwork, gae_from_critic
from mbpg.rollout import Batch

OPTIMIZERS = ("rmsprop", "adam")


@dataclass(frozen=True)
class A2CConfig:
    """Configuration of :class:`A2C`."""

    learning_rate: float = 7e-4
    """Step size of the optimiser."""
    n_steps: int = 5
    """Steps per environment per update."""
    num_envs: int = 1
    """Parallel environments."""
    discount: float = 0.99
    """Discount ``gamma``."""
    gae_lambda: float = 1.0
    """GAE's ``lambda`` (1: n-step returns)."""
    ent_coef: float = 0.0
    """Weight of the entropy bonus."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Clip the global gradient norm to this."""
    normalize_advantage: bool = False
    """Normalise the advantages of each batch."""
    optimizer: str = "rmsprop"
    """``"rmsprop"`` (alpha 0.99, eps 1e-5, as SB3) or ``"adam"``."""
    value_hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layers of the critic."""
    seed: int = 0
    """Seeds environments and action noise."""

    def __post_init__(self) -> None:
        check_positive(self, "learning_rate", "vf_coef", "max_grad_norm")
        check_positive(self, "n_steps", "num_envs", integer=True)
        check_unit_interval(self, "discount", "gae_lambda")
        if self.ent_coef < 0:
            raise ValueError(f"A2CConfig.ent_coef: expected a value >= 0, got {self.ent_coef!r}")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"A2CConfig.optimizer: expected one of {OPTIMIZERS}, got {self.optimizer!r}")

    @property
    def batch_steps(self) -> int:
        return self.n_steps * self.num_envs


class A2C(BatchLearner):
    """Synchronous advantage actor-critic on any :class:`StochasticPolicy`, with its own critic."""

    name = "A2C"

    def __init__(self, policy: StochasticPolicy, config: A2CConfig | None = None) -> None:
        config = config or A2CConfig()
        require_stochastic(policy, self.name)
        super().__init__(policy, config)
        dtype = next(policy.parameters()).dtype
        self.critic = ValueNetwork(
            policy.observation_space, hidden_sizes=config.value_hidden_sizes, dtype=dtype
        )
        params = list(policy.parameters()) + list(self.critic.parameters())
        if config.optimizer == "rmsprop":
            self.optimizer = torch.optim.RMSprop(
                params, lr=config.learning_rate, alpha=0.99, eps=1e-5, foreach=True
            )
        else:
            self.optimizer = torch.optim.Adam(params, lr=config.learning_rate, foreach=True)
        self._params = params

    def collect(self, sampler: Any) -> Batch:
        return sampler.sample(self._policy, steps=self.config.batch_steps)

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        adv, ret, values = gae_from_critic(
            self.critic, batch, discount=cfg.discount, gae_lambda=cfg.gae_lambda
        )
        v = batch.valid
        obs = torch.as_tensor(batch.obs[v])
        dist = self._policy.distribution(obs)
        logp = dist.log_prob(torch.as_tensor(batch.actions[v]))
        a = torch.as_tensor(adv[v], dtype=logp.dtype)
        if cfg.normalize_advantage and len(a) > 1:
            a = (a - a.mean()) / (a.std() + 1e-8)
        value = self.critic(obs)
        pg_loss = -(logp * a).mean()
        vf_loss = 0.5 * ((value - torch.as_tensor(ret[v], dtype=value.dtype)) ** 2).mean()
        entropy = dist.entropy().mean()
        loss = pg_loss + cfg.vf_coef * vf_loss - cfg.ent_coef * entropy
        # Both checks come before optimizer.step(): a refused update leaves the parameters untouched.
        try:
            if not torch.isfinite(loss):
                raise NonFiniteUpdateError(f"{self.name}: non-finite loss at iteration {self.iteration}")
            self.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(
                self._params, cfg.max_grad_norm, error_if_nonfinite=True, foreach=True
            )
        except (NonFiniteUpdateError, RuntimeError) as exc:
            if isinstance(exc, RuntimeError) and "non-finite" not in str(exc):
                raise
            raise NonFiniteUpdateError(
                f"{self.name}: non-finite loss or gradient at iteration {self.iteration}; the update was "
                "refused and the parameters are unchanged"
            ) from exc
        self.optimizer.step()
        explained = 1.0 - float(np.var(ret[v] - values[v]) / (np.var(ret[v]) + 1e-12))
        return {
            "policy_loss": float(pg_loss.detach()),
            "value_loss": float(vf_loss.detach()),
            "entropy": float(entropy.detach()),
            "explained_variance": explained,
        }

    def extra_state(self) -> dict[str, Any]:
        return {"critic": self.critic.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.critic.load_state_dict(state["critic"])
        self.optimizer.load_state_dict(state["optimizer"])
