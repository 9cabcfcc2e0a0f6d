"""Action-value actor-critic (QAC) with a linear critic learned by TD(0).

Silver, UCL RL lecture 7, "Policy Gradient" (seed 001), slide "Action-Value Actor-Critic":

    delta = r + gamma Q_w(s', a') - Q_w(s, a),      Q_w(s, a) = phi(s, a)^T w,
    theta <- theta + alpha grad_theta log pi(a|s) Q_w(s, a),      w <- w + beta delta phi(s, a).

The default features are the *compatible* ones, ``phi(s, a) = grad_theta log pi(a|s)`` (slide
"Compatible Function Approximation": with ``w`` at its least-squares fit,
``E[grad log pi Q_w]`` is the exact policy gradient), and the critic adds a linear state baseline
``V_v(s) = x(s)^T v`` learned by the same TD error (``state_baseline``); the actor then follows
``Q_w - V_v = phi^T w``, the lecture's advantage critic ("Estimating the Advantage Function (1)").
The split into ``phi^T w`` and ``V_v`` is meaningful when ``phi`` has mean zero under the policy, as
the compatible features do; with other features turn the baseline off. A user callable
``features(obs, actions) -> [B, F]`` replaces the compatible features. ``a'`` is a fresh draw from
``pi(.|s')`` with the learner's own generator (an unbiased stand-in for the next action the
sampler will take). Batching, bootstrapping: see :mod:`mbpg.learners.online_ac`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch

from mbpg.interfaces import StochasticPolicy
from mbpg.learners.base import check_finite
from mbpg.learners.online_ac import (
    LinearValue,
    OnlineActorCritic,
    OnlineConfig,
    apply_increments,
    example_observation,
    policy_scores,
)
from mbpg.rollout import Batch


@dataclass(frozen=True)
class QACConfig(OnlineConfig):
    """Configuration of :class:`QAC`."""

    features: Callable[[torch.Tensor, torch.Tensor], torch.Tensor] | None = None
    """``features(obs [B, ...], actions [B, ...]) -> phi [B, F]`` (tensors); None: compatible features."""
    state_baseline: bool = True
    """Add ``V_v(s) = x(s)^T v`` to the critic; the actor then uses ``Q_w - V_v = phi^T w``."""
    state_features: Callable[[torch.Tensor], torch.Tensor] | None = None
    """Features ``x(s) [B, P]`` of the baseline; None: see :class:`LinearValue`."""

    def __post_init__(self) -> None:
        super().__post_init__()
        for field in ("features", "state_features"):
            value = getattr(self, field)
            if value is not None and not callable(value):
                raise ValueError(f"QACConfig.{field}: expected a callable or None, got {value!r}")


class QAC(OnlineActorCritic):
    """Action-value actor-critic with a linear TD(0) critic (see the module docstring)."""

    name = "QAC"
    config_class = QACConfig

    def __init__(self, policy: StochasticPolicy, config: QACConfig | None = None) -> None:
        config = self.checked_config(config)
        super().__init__(policy, config)
        self.baseline = (
            LinearValue(policy.observation_space, features=config.state_features)
            if config.state_baseline
            else None
        )
        obs = torch.as_tensor(example_observation(policy.observation_space))
        with torch.no_grad():
            size = self.features(obs, policy.sample(obs, generator=torch.Generator().manual_seed(0))).shape[1]
        self.critic_weight = torch.zeros(size, dtype=torch.float64)
        """``w [F]``."""

    def features(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """``phi(s, a) [B, F]``: the configured features, or ``grad log pi(a|s)``."""
        if self.config.features is None:
            return policy_scores(self._policy, obs, actions)
        out = self.config.features(obs, actions)
        if not isinstance(out, torch.Tensor) or out.ndim != 2 or out.shape[0] != len(obs):
            raise ValueError(f"QACConfig.features: expected a tensor [{len(obs)}, F], got {out!r:.80}")
        return out.double()

    def update(self, batch: Batch) -> dict[str, float]:
        cfg, f = self.config, batch.flat()
        obs, next_obs = torch.as_tensor(f["obs"]), torch.as_tensor(f["next_obs"])
        actions = torch.as_tensor(f["actions"])
        # Only transitions that bootstrap need Q_w(s', a'): terminal ones (every step of a bandit) do not.
        boot = torch.as_tensor(~f["terminated"]) & torch.tensor(cfg.discount > 0)
        with torch.no_grad():
            phi = self.features(obs, actions)
            adv = phi @ self.critic_weight  # Q_w - V_v: what the actor follows
            q, next_q = adv.clone(), torch.zeros_like(adv)
            if self.baseline is not None:
                x = self.baseline.state_features(obs)
                q = q + x @ self.baseline.weight
            if boot.any():
                s2 = next_obs[boot]
                a2 = self._policy.sample(s2, generator=self.generator)
                next_q[boot] = self.features(s2, a2) @ self.critic_weight
                if self.baseline is not None:
                    next_q[boot] += self.baseline(s2)
        delta = torch.as_tensor(f["rewards"]) + cfg.discount * next_q - q  # truncation bootstraps
        check_finite(self.name, self.iteration, td_error=delta)
        scores = phi if cfg.features is None else policy_scores(self._policy, obs, actions)
        increments: dict[str, Any] = {
            "policy": (self._policy, cfg.actor_learning_rate * (scores * adv[:, None]).mean(0)),
            "critic": (self.critic_weight, cfg.critic_learning_rate * (delta[:, None] * phi).mean(0)),
        }
        if self.baseline is not None:
            increments["baseline"] = (self.baseline, cfg.critic_learning_rate * (delta[:, None] * x).mean(0))
        apply_increments(self.name, self.iteration, **increments)
        return {"td_error": float(delta.mean()), "td_error_rms": float(delta.pow(2).mean().sqrt())}

    def extra_state(self) -> dict[str, Any]:
        state = {"critic_weight": self.critic_weight.clone(), "generator": self.generator.get_state()}
        if self.baseline is not None:
            state["baseline"] = self.baseline.state_dict()
        return state

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.critic_weight = state["critic_weight"].clone()
        self.generator.set_state(state["generator"])
        if self.baseline is not None:
            self.baseline.load_state_dict(state["baseline"])
