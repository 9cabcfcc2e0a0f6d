"""Likelihood-ratio policy gradients: REINFORCE and GPOMDP, with baselines.

REINFORCE (Williams 1992) uses the whole return of each episode,

    g = 1/E sum_e (sum_t grad log pi(a_t|s_t)) (R_e - b),          R_e = sum_t gamma^t r_t,

GPOMDP / the policy-gradient theorem (Baxter & Bartlett 2001; Sutton et al. 2000) weights each
reward only by the scores that came before it,

    g = 1/E sum_e sum_t (sum_{k<=t} grad log pi(a_k|s_k)) (gamma^t r_t - b_t).

Baselines (policy-search lecture after Deisenroth, Neumann & Peters 2013, Sec. 2.4.1; Peters &
Schaal 2008, Neural Networks 21, Eqs. 10-13): none, the average, the per-time-step average
(GPOMDP), and the component-wise optimal minimum-variance baseline. Every baseline is computed
leave-one-out, each episode's from the other episodes of the batch: fitted on the batch that holds
the episode it multiplies, a baseline biases the estimate by O(1/E) (the plain batch average gives
exactly (1 - 1/E) grad J), which measured 6-20 % of the gradient at 16 episodes.

A policy-gradient step is ``theta <- theta + learning_rate * g`` (plain ascent, as in Williams
1992 and Baxter & Bartlett 2001) or an Adam step on ``-g``.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from mbpg import estimators as est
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
from mbpg.learners.scores import episode_scores
from mbpg.rollout import Batch

REINFORCE_BASELINES = ("none", "average", "optimal")
GPOMDP_BASELINES = ("none", "average", "time", "optimal")
OPTIMIZERS = ("sgd", "adam")


@dataclass(frozen=True)
class LikelihoodRatioConfig:
    """Configuration of :class:`Reinforce` and :class:`GPOMDP`."""

    learning_rate: float = 0.01
    """Step size: of plain gradient ascent (``optimizer="sgd"``) or of Adam."""
    batch_episodes: int = 20
    """Complete episodes per gradient estimate."""
    discount: float = 0.99
    """Discount of the objective ``E[sum_t discount^t r_t]``."""
    baseline: str = "optimal"
    """``"none"``, ``"average"``, ``"time"`` (GPOMDP only) or ``"optimal"`` (minimum variance)."""
    optimizer: Literal["sgd", "adam"] = "sgd"
    """``"sgd"`` (theta += learning_rate * g) or ``"adam"``."""
    max_grad_norm: float | None = None
    """Rescale the gradient estimate to at most this norm (None: never)."""
    num_envs: int = 8
    """Parallel environments the episodes are drawn from."""
    seed: int = 0
    """Seeds the environments and the action noise."""

    def __post_init__(self) -> None:
        check_positive(self, "learning_rate")
        check_positive(self, "batch_episodes", "num_envs", integer=True)
        check_unit_interval(self, "discount")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"optimizer: expected one of {OPTIMIZERS}, got {self.optimizer!r}")
        if self.max_grad_norm is not None:
            check_positive(self, "max_grad_norm")


class _LikelihoodRatio(BatchLearner):
    baselines: tuple[str, ...] = ()
    config_class = LikelihoodRatioConfig

    def __init__(self, policy: StochasticPolicy, config: LikelihoodRatioConfig | None = None) -> None:
        config = self.checked_config(config)
        require_stochastic(policy, self.name)
        if config.baseline not in self.baselines:
            raise ValueError(
                f"{self.name}: baseline expected one of {self.baselines}, got {config.baseline!r}"
            )
        super().__init__(policy, config)
        self.optimizer = (
            torch.optim.Adam(policy.parameters(), lr=config.learning_rate)
            if config.optimizer == "adam"
            else None
        )

    def gradient(self, batch: Batch) -> tuple[torch.Tensor, dict[str, float]]:
        """The gradient estimate ``g [D]`` of ``J`` from a batch of complete episodes."""
        episodes = batch.episodes()
        scores = episode_scores(self._policy, episodes)  # [E, L, D]
        g, info = self.estimate(scores.double().numpy(), episodes.rewards, episodes.live)
        return torch.as_tensor(g), info

    @abc.abstractmethod
    def estimate(self, scores: np.ndarray, rewards: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, dict]:
        """``(g [D], figures)`` from per-step scores ``[E, L, D]``, rewards ``[E, L]``, mask ``[E, L]``.

        ``mask`` should be :attr:`Episodes.live` (real steps plus the absorbing steps after a
        terminal state), over which the per-step baselines average. Baselines are leave-one-out
        (each episode's from the other episodes), so ``g`` is unbiased.
        """

    def update(self, batch: Batch) -> dict[str, float]:
        g, info = self.gradient(batch)
        norm = float(g.norm())
        check_finite(self.name, self.iteration, gradient=g)
        if self.config.max_grad_norm is not None and norm > self.config.max_grad_norm:
            g = g * (self.config.max_grad_norm / norm)
        theta = flat_parameters(self._policy)
        if self.optimizer is None:
            new = theta + self.config.learning_rate * g.to(theta.dtype)
            check_finite(self.name, self.iteration, parameters=new)
            set_flat_parameters(self._policy, new)
        else:
            offset = 0
            for p in self._policy.parameters():
                n = p.numel()
                p.grad = -g[offset : offset + n].reshape(p.shape).to(p.dtype)
                offset += n
            self.optimizer.step()
            if not torch.isfinite(flat_parameters(self._policy)).all():
                set_flat_parameters(self._policy, theta)
                check_finite(self.name, self.iteration, parameters=torch.tensor(float("nan")))
        return {"grad_norm": norm, **info}

    def extra_state(self) -> dict[str, Any]:
        return {"optimizer": self.optimizer.state_dict()} if self.optimizer is not None else {}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        if self.optimizer is not None:
            self.optimizer.load_state_dict(state["optimizer"])


class Reinforce(_LikelihoodRatio):
    """REINFORCE: the summed score of each episode times its whole discounted return."""

    name = "REINFORCE"
    baselines = REINFORCE_BASELINES

    def estimate(self, scores: np.ndarray, rewards: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, dict]:
        returns = est.discounted_return(rewards, self.config.discount, mask)  # [E]
        g_ep = scores.sum(axis=1)  # [E, D]
        if self.config.baseline == "none":
            b = np.zeros((1, g_ep.shape[1]))
        elif self.config.baseline == "average":
            b = est.average_baseline(returns, leave_one_out=True)[:, None]  # [E, 1]
        else:
            b = est.optimal_baseline(g_ep, returns, leave_one_out=True)  # [E, D]
        g = (g_ep * (returns[:, None] - b)).mean(axis=0)
        return g, {"return": float(returns.mean())}


class GPOMDP(_LikelihoodRatio):
    """GPOMDP: each discounted reward times the scores of the actions before it."""

    name = "GPOMDP"
    baselines = GPOMDP_BASELINES

    def estimate(self, scores: np.ndarray, rewards: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, dict]:
        discount = self.config.discount
        rho = np.where(mask, rewards, 0.0) * discount ** np.arange(rewards.shape[1])  # gamma^t r_t
        cum = np.cumsum(scores, axis=1)  # [E, L, D], zero-padded scores keep padding inert
        if self.config.baseline == "none":
            b = np.zeros((1, 1, 1))
        elif self.config.baseline == "average":  # one constant per episode: the others' mean reward
            b = est.leave_one_out_ratio(rho.sum(axis=1), mask.sum(axis=1).astype(float), 0.0)[:, None, None]
        elif self.config.baseline == "time":
            b = est.time_baseline(rho, mask, leave_one_out=True)[..., None]  # [E, L, 1]
        else:
            b = est.optimal_time_baseline(scores, rho, mask, leave_one_out=True)  # [E, L, D]
        weights = np.where(mask[..., None], rho[..., None] - b, 0.0)
        g = (cum * weights).sum(axis=1).mean(axis=0)
        return g, {"return": float(rho.sum(axis=1).mean())}
