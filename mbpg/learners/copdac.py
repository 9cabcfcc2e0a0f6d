"""Compatible off-policy deterministic actor-critic (COPDAC-Q).

Silver, Lever, Heess, Degris, Wierstra & Riedmiller 2014, "Deterministic Policy Gradient
Algorithms", ICML, Sec. 4.3, Eqs. 18-20. A deterministic policy ``mu_theta(s)`` is learned from the
experience of a behaviour policy ``beta(.|s) = mu_theta(s) + N(0, sigma^2 I)`` with the compatible
critic (Theorem 3)

    Q^w(s, a) = (a - mu_theta(s))^T grad_theta mu_theta(s)^T w + V^v(s),     V^v(s) = x(s)^T v,

whose advantage part is linear in the features ``phi(s, a) = grad_theta mu_theta(s) (a - mu_theta(s))``
(``grad_theta mu_theta(s)`` is ``[D, act_dim]``). Q-learning updates:

    delta = r + gamma Q^w(s', mu_theta(s')) - Q^w(s, a)           (18; Q^w(s', mu(s')) = V^v(s'))
    theta <- theta + alpha_theta grad_theta mu_theta(s) (grad_theta mu_theta(s)^T w)       (19)
    w     <- w + alpha_w delta phi(s, a),      v <- v + alpha_v delta x(s)                 (20)

With ``w`` at its least-squares fit, ``grad_theta mu grad_theta mu^T w`` is the deterministic policy
gradient ``grad_theta mu grad_a Q(s, a)|_{a = mu(s)}`` (Theorem 1). ``grad_theta mu_theta(s)`` comes
per sample from ``torch.func.vmap(jacrev(...))``. As the online actor-critics of
:mod:`mbpg.learners.online_ac`, each update averages the increments of ``n_steps`` steps of
``num_envs`` environments at fixed parameters (1 and 1: the paper's per-step algorithm); a time limit
bootstraps, a terminal state does not. The exploration noise comes from the learner's own seeded
generator, and behaviour actions are clipped to a bounded Box (the critic sees what was executed).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch.func import functional_call, jacrev, vmap

from mbpg.interfaces import DeterministicPolicy
from mbpg.learners.base import (
    BatchLearner,
    check_finite,
    check_positive,
    check_unit_interval,
    flat_parameters,
)
from mbpg.learners.online_ac import LinearValue, apply_increments
from mbpg.rollout import Batch


@dataclass(frozen=True)
class COPDACQConfig:
    """Configuration of :class:`COPDACQ`."""

    actor_learning_rate: float = 0.01
    """``alpha_theta`` (0 freezes the actor: the critic then fits ``Q`` of the fixed policy)."""
    critic_learning_rate: float = 0.1
    """``alpha_w``, step size of the advantage weights ``w``."""
    value_learning_rate: float = 0.1
    """``alpha_v``, step size of the state-value weights ``v``."""
    exploration_std: float = 0.1
    """``sigma`` of the Gaussian behaviour noise, in action units (the same for every dimension)."""
    discount: float = 0.99
    """Discount ``gamma``."""
    state_features: Callable[[torch.Tensor], torch.Tensor] | None = None
    """Features ``x(s) [B, P]`` of ``V^v``; None: see :class:`~mbpg.learners.online_ac.LinearValue`."""
    n_steps: int = 1
    """Steps per environment per update (1: fully online)."""
    num_envs: int = 1
    """Parallel environments; their increments are averaged."""
    seed: int = 0
    """Seeds the environments and the exploration noise."""

    def __post_init__(self) -> None:
        if not self.actor_learning_rate >= 0:
            raise ValueError(
                f"COPDACQConfig.actor_learning_rate: expected a value >= 0, got {self.actor_learning_rate!r}"
            )
        check_positive(self, "critic_learning_rate", "value_learning_rate", "exploration_std")
        check_positive(self, "n_steps", "num_envs", integer=True)
        check_unit_interval(self, "discount")
        if self.state_features is not None and not callable(self.state_features):
            raise ValueError(
                f"COPDACQConfig.state_features: expected a callable or None, got {self.state_features!r}"
            )

    @property
    def batch_steps(self) -> int:
        return self.n_steps * self.num_envs


class _Behavior:
    """``beta(.|s) = mu(s) + sigma N(0, I)``, clipped to the action bounds, as a Policy."""

    def __init__(self, learner: COPDACQ) -> None:
        self.learner = learner
        self.observation_space = learner.policy.observation_space
        self.action_space = learner.policy.action_space

    def reset(self) -> None:
        """Stateless."""

    def act(self, obs: Any, *, deterministic: bool = False) -> np.ndarray:
        lr = self.learner
        mu = lr.policy.act(obs)
        if deterministic:
            return mu
        noise = torch.randn(mu.shape, generator=lr.generator, dtype=torch.float64).numpy()
        return np.clip(mu + lr.config.exploration_std * noise, self.action_space.low, self.action_space.high)


class COPDACQ(BatchLearner):
    """COPDAC-Q on any differentiable :class:`DeterministicPolicy` with Box actions (Eqs. 18-20)."""

    name = "COPDACQ"
    config_class = COPDACQConfig

    def __init__(self, policy: DeterministicPolicy, config: COPDACQConfig | None = None) -> None:
        config = self.checked_config(config)
        if not isinstance(policy, DeterministicPolicy) or not isinstance(policy.action_space, spaces.Box):
            raise TypeError(
                f"{self.name}: needs a DeterministicPolicy with Box actions (LinearFeedbackPolicy, "
                f"DeterministicMLPPolicy), got {type(policy).__name__}; stochastic policies fit QAC, "
                "TDActorCritic, A2C, PPO"
            )
        super().__init__(policy, config)
        self.generator = torch.Generator().manual_seed(int(config.seed) + 104_729)
        self.value = LinearValue(policy.observation_space, features=config.state_features)
        self.critic_weight = torch.zeros(flat_parameters(policy).numel(), dtype=torch.float64)
        """``w [D]``, one weight per policy parameter."""
        self._behavior = _Behavior(self)

    @property
    def behavior(self) -> _Behavior:
        """The exploring behaviour policy (a Policy)."""
        return self._behavior

    def collect(self, sampler: Any) -> Batch:
        return sampler.sample(self._behavior, steps=self.config.batch_steps)

    def jacobians(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(mu(s) [M, act_dim], d mu / d theta [M, act_dim, D])`` per sample."""
        policy = self._policy
        params = {n: p.detach() for n, p in policy.named_parameters()}

        def mu(p: dict[str, torch.Tensor], o: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
            out = functional_call(policy, p, (o[None],))[0].reshape(-1)
            return out, out

        jac, out = vmap(jacrev(mu, has_aux=True), in_dims=(None, 0))(params, obs)
        flat = torch.cat([jac[n].reshape(len(obs), out.shape[1], -1) for n in params], dim=2)
        return out.double(), flat.double()

    def update(self, batch: Batch) -> dict[str, float]:
        cfg, f = self.config, batch.flat()
        obs, next_obs = torch.as_tensor(f["obs"]), torch.as_tensor(f["next_obs"])
        actions = torch.as_tensor(f["actions"]).double()
        mu, jac = self.jacobians(obs)
        phi = torch.einsum("mad,ma->md", jac, actions.reshape(mu.shape) - mu)
        with torch.no_grad():
            x = self.value.state_features(obs)
            q = phi @ self.critic_weight + x @ self.value.weight
            next_v = self.value(next_obs)
        live = torch.as_tensor(~f["terminated"], dtype=torch.float64)  # truncation bootstraps
        delta = torch.as_tensor(f["rewards"]) + cfg.discount * live * next_v - q
        check_finite(self.name, self.iteration, td_error=delta)
        # Eq. 19: grad mu (grad mu^T w), per sample, then averaged.
        actor_step = torch.einsum("mad,ma->d", jac, torch.einsum("mad,d->ma", jac, self.critic_weight)) / len(
            obs
        )
        apply_increments(
            self.name,
            self.iteration,
            policy=(self._policy, cfg.actor_learning_rate * actor_step),
            critic=(self.critic_weight, cfg.critic_learning_rate * (delta[:, None] * phi).mean(0)),
            value=(self.value, cfg.value_learning_rate * (delta[:, None] * x).mean(0)),
        )
        return {
            "td_error": float(delta.mean()),
            "td_error_rms": float(delta.pow(2).mean().sqrt()),
            "actor_step_norm": float(actor_step.norm()),
        }

    def extra_state(self) -> dict[str, Any]:
        return {
            "critic_weight": self.critic_weight.clone(),
            "value": self.value.state_dict(),
            "generator": self.generator.get_state(),
        }

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.critic_weight = state["critic_weight"].clone()
        self.value.load_state_dict(state["value"])
        self.generator.set_state(state["generator"])
