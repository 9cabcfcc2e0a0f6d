"""GAIL: generative adversarial imitation learning. Ho & Ermon 2016, NeurIPS, arXiv:1606.03476.

A discriminator ``D(s, a)`` (an MLP on the encoded observation and action,
:class:`~imitation.adversarial.TransitionEncoder`) is trained to tell the expert's transitions
(label 1) from the policy's (label 0) by the binary cross-entropy
:func:`~imitation.adversarial.discriminator_loss`; any on-policy learner of this library (PPO, TRPO,
A2C) is the generator, trained on the reward below in place of the environment's (see
:class:`~imitation.adversarial.AdversarialImitation` for the loop). With ``l = log D - log(1 - D)``
the discriminator's logit, ``GAILConfig.reward`` chooses the reward:

* ``"positive"`` (default): ``r = -log(1 - D(s, a)) = softplus(l) > 0``. This is Ho & Ermon's own
  objective: their Algorithm 1 minimises the cost ``log D_HE(s, a)`` where ``D_HE`` is the
  probability of the *policy*, ``D_HE = 1 - D`` here, so ``r = -log D_HE``. It is positive, a
  survival bonus: on tasks that end on failure (CartPole, InvertedPendulum, Hopper) it pushes the
  policy to live long (Kostrikov et al. 2019, "Discriminator-actor-critic", Sec. 4.1, name the
  bias), which agrees with those tasks and is why it is the default here.
* ``"logit"``: ``r = log D - log(1 - D) = l``, at the optimal discriminator the log density ratio
  ``log(rho_E(s, a) / rho_pi(s, a))``: of either sign, so no bias towards long or short episodes
  (the reward of AIRL's form; Fu et al. 2018; also Ghasemipour et al. 2019's reverse-KL reward).

Ho & Ermon also add a causal-entropy bonus ``-lambda H(pi)``; here that is the generator's own
entropy coefficient (PPO's ``ent_coef``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import torch
from torch import nn

from imitation.adversarial import AdversarialConfig, AdversarialImitation, Samples, make_mlp
from imitation.demonstrations import Demonstrations

__all__ = ["GAIL", "GAILConfig", "GAIL_REWARDS", "gail_reward"]

GAIL_REWARDS = ("positive", "logit")


def gail_reward(logits: torch.Tensor, kind: str = "positive") -> torch.Tensor:
    """GAIL's reward from the discriminator's logits ``l = log D - log(1 - D)`` (``[M]`` -> ``[M]``):
    ``"positive"``: ``-log(1 - D) = softplus(l)``; ``"logit"``: ``log D - log(1 - D) = l``."""
    if kind == "positive":
        return nn.functional.softplus(logits)
    if kind == "logit":
        return logits
    raise ValueError(f"kind: expected one of {GAIL_REWARDS}, got {kind!r}")


@dataclass(frozen=True)
class GAILConfig(AdversarialConfig):
    """Settings of :class:`GAIL` (those of :class:`~imitation.adversarial.AdversarialConfig` and the
    reward)."""

    reward: Literal["positive", "logit"] = "positive"
    """``"positive"``: ``-log(1 - D)`` (Ho & Ermon's, the default); ``"logit"``: ``log D - log(1 - D)``."""

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.reward not in GAIL_REWARDS:
            raise ValueError(f"GAILConfig.reward: expected one of {GAIL_REWARDS}, got {self.reward!r}")


class GAIL(AdversarialImitation):
    """GAIL with ``learner`` (PPO, TRPO, A2C, ...) as the generator; ``learn(env, total_steps=...)``
    trains the learner's policy (in place) to imitate ``demonstrations``.

    ``discriminator``: the MLP ``[obs_dim + act_dim] -> hidden_sizes -> 1`` giving the logit.
    """

    name = "GAIL"
    config_class = GAILConfig

    def __init__(
        self, learner: Any, demonstrations: Demonstrations, config: GAILConfig | None = None
    ) -> None:
        super().__init__(learner, demonstrations, config)

    def _build(self, dtype: torch.dtype) -> None:
        enc = self.encoder
        self.discriminator = make_mlp(enc.obs_dim + enc.act_dim, self.config.hidden_sizes, dtype=dtype)

    def logits(self, samples: Samples) -> torch.Tensor:
        enc = self.encoder
        x = torch.cat([enc.observations(samples.obs), enc.actions(samples.actions)], dim=1)
        return self.discriminator(x).squeeze(-1)

    def reward_from_logits(self, logits: torch.Tensor) -> torch.Tensor:
        return gail_reward(logits, self.config.reward)
