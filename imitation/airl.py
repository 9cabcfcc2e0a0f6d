"""AIRL: adversarial inverse reinforcement learning. Fu, Luo & Levine 2018, ICLR, arXiv:1710.11248.

The discriminator has the structure (Eq. 3 and Sec. 5)::

    D(s, a, s') = exp(f(s, a, s')) / (exp(f(s, a, s')) + pi(a | s)),
    f(s, a, s') = g(s, a) + gamma (1 - terminated) h(s') - h(s),

so its logit is ``l = log D - log(1 - D) = f(s, a, s') - log pi(a | s)``, with ``pi`` the current
policy (the collecting policy's log-probabilities for the policy's samples, recomputed for the
expert's at every update). ``g`` (the reward approximator; on the state alone with
``AIRLConfig.state_only``, the form Fu et al. show disentangles the reward from the dynamics) and
``h`` (the shaping potential) are MLPs; ``h(s')`` is dropped at a terminal transition (the
absorbing state's potential is 0), not at a time-limit truncation, where ``s'`` is the true next
observation. The discriminator is trained by the same cross-entropy as GAIL's
(:func:`~imitation.adversarial.discriminator_loss`), the generator (any on-policy learner: PPO, TRPO,
A2C) on the reward

    r(s, a, s') = log D - log(1 - D) = f(s, a, s') - log pi(a | s),

which is an entropy-regularised reward ``f`` (Fu et al., Sec. 4: the policy maximising it maximises
``E[sum_t gamma^t f] + H(pi)``). After training, :meth:`AIRL.reward_function` gives the recovered
reward (``g``, or the shaped ``f``) as a function to train a fresh learner on, through
:class:`~imitation.adversarial.RewardFunctionWrapper`.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from torch import nn

from imitation.adversarial import (
    AdversarialConfig,
    AdversarialImitation,
    RewardFunctionWrapper,
    Samples,
    TransitionEncoder,
    make_mlp,
)
from imitation.demonstrations import Demonstrations

__all__ = ["AIRL", "AIRLConfig", "RecoveredReward", "airl_logits", "recovered_reward_env"]

RECOVERED_KINDS = ("g", "f")


def airl_logits(
    g: torch.Tensor,
    h: torch.Tensor,
    h_next: torch.Tensor,
    terminated: torch.Tensor,
    log_probs: torch.Tensor,
    discount: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(f, l)``: ``f = g + discount (1 - terminated) h_next - h`` and the logit ``l = f - log_probs``
    (all ``[M]``)."""
    f = g + discount * (1.0 - terminated) * h_next - h
    return f, f - log_probs


@dataclass(frozen=True)
class AIRLConfig(AdversarialConfig):
    """Settings of :class:`AIRL` (those of :class:`~imitation.adversarial.AdversarialConfig` and
    these)."""

    discount: float | None = None
    """``gamma`` of the shaping ``gamma h(s') - h(s)``; None: the learner's ``config.discount``."""
    state_only: bool = False
    """``g(s)`` instead of ``g(s, a)`` (Fu et al.'s disentangled reward, for transfer)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        d = self.discount
        if d is not None and (isinstance(d, bool) or not isinstance(d, (int, float)) or not 0.0 <= d <= 1.0):
            raise ValueError(f"AIRLConfig.discount: expected None or a value in [0, 1], got {d!r}")
        if not isinstance(self.state_only, bool):
            raise ValueError(f"AIRLConfig.state_only: expected a bool, got {self.state_only!r}")


class RecoveredReward:
    """AIRL's recovered reward, frozen (copies of the networks): ``(obs [B, ...], actions [B, ...],
    next_obs [B, ...], terminated [B]) -> [B]`` float64 (numpy in, numpy out).

    ``kind="g"``: ``g(s, a)`` (or ``g(s)``), the reward approximator; ``kind="f"``: the shaped
    ``g + gamma (1 - terminated) h(s') - h(s)``.
    """

    def __init__(
        self,
        encoder: TransitionEncoder,
        g: nn.Module,
        h: nn.Module,
        *,
        discount: float,
        state_only: bool,
        kind: str,
    ) -> None:
        if kind not in RECOVERED_KINDS:
            raise ValueError(f"kind: expected one of {RECOVERED_KINDS}, got {kind!r}")
        self.encoder, self.g, self.h = copy.deepcopy(encoder), copy.deepcopy(g), copy.deepcopy(h)
        self.discount, self.state_only, self.kind = float(discount), bool(state_only), kind
        for p in [*self.g.parameters(), *self.h.parameters()]:
            p.requires_grad_(False)

    def torch_terms(
        self, obs: Any, actions: Any, next_obs: Any
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(g, h(s), h(s'))``, each ``[B]``."""
        enc = self.encoder
        x = enc.observations(obs)
        g_in = x if self.state_only else torch.cat([x, enc.actions(actions)], dim=1)
        return self.g(g_in).squeeze(-1), self.h(x).squeeze(-1), self.h(enc.observations(next_obs)).squeeze(-1)

    def __call__(self, obs: Any, actions: Any, next_obs: Any, terminated: Any) -> np.ndarray:
        with torch.no_grad():
            g, h, h_next = self.torch_terms(obs, actions, next_obs)
            if self.kind == "g":
                return g.double().numpy()
            term = torch.as_tensor(np.asarray(terminated, dtype=np.float64)).to(g.dtype)
            return (g + self.discount * (1.0 - term) * h_next - h).double().numpy()


class AIRL(AdversarialImitation):
    """AIRL with ``learner`` (PPO, TRPO, A2C, ...) as the generator; ``learn(env, total_steps=...)``
    trains the learner's policy (in place); :meth:`reward_function` returns the recovered reward.

    ``discriminator``: a module holding ``g`` (``[obs_dim (+ act_dim)] -> hidden_sizes -> 1``) and
    ``h`` (``[obs_dim] -> hidden_sizes -> 1``).
    """

    name = "AIRL"
    config_class = AIRLConfig
    uses_log_probs = True

    def __init__(
        self, learner: Any, demonstrations: Demonstrations, config: AIRLConfig | None = None
    ) -> None:
        config = self.checked_config(config)
        if config.discount is None:
            discount = getattr(getattr(learner, "config", None), "discount", None)
            if discount is None:
                raise ValueError(
                    f"AIRLConfig.discount: the learner {type(learner).__name__} has no config.discount; "
                    "give one"
                )
            config = dataclasses.replace(config, discount=float(discount))
        super().__init__(learner, demonstrations, config)

    def _build(self, dtype: torch.dtype) -> None:
        enc, sizes = self.encoder, self.config.hidden_sizes
        g_in = enc.obs_dim if self.config.state_only else enc.obs_dim + enc.act_dim
        self.discriminator = nn.ModuleDict(
            {"g": make_mlp(g_in, sizes, dtype=dtype), "h": make_mlp(enc.obs_dim, sizes, dtype=dtype)}
        )

    def _frozen(self, kind: str) -> RecoveredReward:
        d = self.discriminator
        return RecoveredReward(
            self.encoder,
            d["g"],
            d["h"],
            discount=self.config.discount,
            state_only=self.config.state_only,
            kind=kind,
        )

    def f_and_logits(self, samples: Samples) -> tuple[torch.Tensor, torch.Tensor]:
        """``(f(s, a, s'), f - log pi(a|s))`` of each transition: ``[M]`` each."""
        enc, d = self.encoder, self.discriminator
        x = enc.observations(samples.obs)
        g_in = x if self.config.state_only else torch.cat([x, enc.actions(samples.actions)], dim=1)
        g = d["g"](g_in).squeeze(-1)
        h = d["h"](x).squeeze(-1)
        h_next = d["h"](enc.observations(samples.next_obs)).squeeze(-1)
        term = torch.as_tensor(samples.terminated, dtype=g.dtype)
        log_probs = torch.as_tensor(samples.log_probs, dtype=g.dtype)
        return airl_logits(g, h, h_next, term, log_probs, self.config.discount)

    def logits(self, samples: Samples) -> torch.Tensor:
        return self.f_and_logits(samples)[1]

    def reward_from_logits(self, logits: torch.Tensor) -> torch.Tensor:
        """``log D - log(1 - D) = f - log pi``: the logit itself."""
        return logits

    def reward_function(self, kind: Literal["g", "f"] = "g") -> RecoveredReward:
        """The recovered reward as it is now, frozen: ``g`` (default) or the shaped ``f``
        (:class:`RecoveredReward`); wrap an environment in it with :func:`recovered_reward_env`.

        It is determined up to a constant, and on a task that ends on failure the constant decides
        whether living long pays: on CartPole-v1 (4 LQR demonstrations, 15,000 AIRL steps, 2 seeds)
        a fresh PPO trained for 15,000 steps on ``g`` or ``f`` learned to fall at once (return ~10),
        where the generator itself had trained on ``f - log pi``, whose ``-log pi`` adds about
        ``log 2`` a step.
        """
        return self._frozen(kind)


def recovered_reward_env(env: Any, reward_fn: Any) -> RewardFunctionWrapper:
    """``env`` with its reward replaced by ``reward_fn`` (e.g. :meth:`AIRL.reward_function`), the
    environment's own kept in ``info["env_reward"]``: to train a fresh learner on the recovered reward."""
    return RewardFunctionWrapper(env, reward_fn)
