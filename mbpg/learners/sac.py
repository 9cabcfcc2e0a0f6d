"""Soft actor-critic (SAC) with automatic entropy tuning.

Haarnoja, Zhou, Hartikainen, Tucker, Ha, Tan, Kumar, Zhu, Gupta, Abbeel & Levine 2018, "Soft
Actor-Critic Algorithms and Applications" (arXiv:1812.05905), Algorithm 1, on a
:class:`~mbpg.policies.TanhGaussianPolicy` (squashed Gaussian, Appendix C). Per gradient step, on a
minibatch ``(s, a, r, s', d)`` of the replay buffer:

* soft Q targets (Eq. 3, with the clipped double-Q of Fujimoto et al. 2018 as in Sec. 6):
  ``y = r + gamma (1 - d) (min_i Q'_i(s', a') - alpha log pi(a'|s'))``, ``a' ~ pi(.|s')``;
* twin critics minimise ``1/2 sum_i mean (Q_i(s, a) - y)^2`` (Eq. 5);
* the actor minimises ``mean(alpha log pi(a~|s) - min_i Q_i(s, a~))`` with the reparameterised
  ``a~ = c + r tanh(mu(s) + sigma(s) eps)`` (Eq. 7 and 8);
* the temperature minimises ``J(alpha) = mean(-alpha (log pi(a~|s) + H_target))`` (Eq. 18),
  parametrised by ``log alpha`` (``-log alpha (log pi + H_target)``: its gradient is negative, so
  alpha grows, while the policy's entropy ``-log pi`` is below the target ``H_target``, default
  ``-dim(A)``, Sec. 5);
* targets follow by Polyak averaging ``theta' <- tau theta + (1 - tau) theta'``.

As in :class:`~mbpg.learners.DDPG`: targets bootstrap through time limits (only ``terminated`` cuts
them), ``learning_starts`` uniformly random steps come first, and everything random (the uniform
warm-up and minibatches from ``rng``, the policy's samples from ``generator``) is the learner's
own, seeded and checkpointed. The gradient-step mechanics (fused Adam, actor-only backward, Polyak
``lerp_``, preallocated replay storage) are those of :mod:`mbpg.learners.replay`, shared with DDPG
and TD3.

Loss terms (:mod:`mbpg.learners.loss_terms`, e.g. :class:`~mbpg.learners.loss_terms.KLAnchor`) are
added to the actor's loss at every actor step; their context holds the policy's distribution on
the minibatch.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from mbpg.checkpoint import numpy_generator_state, restore_numpy_generator
from mbpg.learners.base import BatchLearner, check_finite, check_positive, check_unit_interval
from mbpg.learners.critics import QNetwork
from mbpg.learners.loss_terms import STOCHASTIC_FIELDS, LossTerm
from mbpg.learners.replay import (
    ReplayBuffer,
    actor_backward,
    adam,
    check_buffer_holds_batch,
    checked_transitions,
    parameter_pairs,
    polyak_update,
)
from mbpg.policies.tanh import TanhGaussianPolicy
from mbpg.rollout import Batch


@dataclass(frozen=True)
class SACConfig:
    """Configuration of :class:`SAC` (Stable-Baselines3's defaults, which follow the paper's Table 1)."""

    actor_learning_rate: float = 3e-4
    """Adam step size of the actor."""
    critic_learning_rate: float = 3e-4
    """Adam step size of the twin critics."""
    alpha_learning_rate: float = 3e-4
    """Adam step size of ``log alpha``."""
    buffer_size: int = 1_000_000
    """Transitions kept in the replay buffer (oldest dropped first)."""
    learning_starts: int = 100
    """Uniformly random steps before learning starts."""
    actor_warmup_updates: int = 0
    """Critic steps before the actor's and the temperature's first step: a started actor (e.g.
    cloned from an expert) keeps its behaviour while the critics learn its values (the targets
    still follow them by Polyak averaging), as :attr:`DDPGConfig.actor_warmup_updates`."""
    batch_size: int = 256
    """Minibatch size of each gradient step."""
    train_freq: int = 1
    """Environment steps between rounds of gradient steps."""
    gradient_steps: int = 1
    """Gradient steps per round."""
    discount: float = 0.99
    """Discount ``gamma``."""
    tau: float = 0.005
    """Polyak factor of the target critics."""
    initial_alpha: float = 1.0
    """The temperature ``alpha`` at the start."""
    learn_alpha: bool = True
    """Tune ``alpha`` towards ``target_entropy`` (Sec. 5); False keeps ``initial_alpha``."""
    target_entropy: float | None = None
    """``H_target``; None: ``-dim(A)`` (Sec. 5)."""
    target_update_interval: int = 1
    """Gradient steps between Polyak updates of the targets."""
    critic_hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layers of each critic."""
    num_envs: int = 1
    """Parallel environments."""
    seed: int = 0
    """Seeds environments, the warm-up actions, minibatches and the policy's samples."""

    def __post_init__(self) -> None:
        check_positive(
            self, "actor_learning_rate", "critic_learning_rate", "alpha_learning_rate", "initial_alpha"
        )
        check_positive(
            self,
            "buffer_size",
            "batch_size",
            "train_freq",
            "gradient_steps",
            "target_update_interval",
            "num_envs",
            integer=True,
        )
        check_unit_interval(self, "discount", "tau")
        check_buffer_holds_batch(self)
        for name in ("learning_starts", "actor_warmup_updates"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 0:
                raise ValueError(f"SACConfig.{name}: expected an integer >= 0, got {value!r}")
        if not isinstance(self.learn_alpha, bool):
            raise ValueError(f"SACConfig.learn_alpha: expected a bool, got {self.learn_alpha!r}")
        if self.target_entropy is not None and not math.isfinite(self.target_entropy):
            raise ValueError(
                f"SACConfig.target_entropy: expected None or a finite value, got {self.target_entropy!r}"
            )

    @property
    def batch_steps(self) -> int:
        return self.train_freq * self.num_envs


def soft_q_target(
    rewards: torch.Tensor,
    terminated: torch.Tensor,
    next_q: torch.Tensor,
    next_log_prob: torch.Tensor,
    *,
    alpha: float | torch.Tensor,
    discount: float,
) -> torch.Tensor:
    """The soft Bellman target ``r + gamma (1 - d) (min_i Q'_i(s', a') - alpha log pi(a'|s'))``.

    Args:
        rewards: ``r [B]``.
        terminated: ``d [B]`` (1 where ``s'`` is terminal; a time limit is not).
        next_q: the target critics at ``(s', a')``, ``[n_critics, B]`` (the minimum over the first axis).
        next_log_prob: ``log pi(a'|s') [B]``.
        alpha: the temperature.
        discount: ``gamma``.

    Returns:
        ``y [B]`` (Haarnoja et al. 2018b, Eq. 3 with the soft value of Eq. 3's ``V``).
    """
    soft_value = next_q.min(0).values - alpha * next_log_prob
    return rewards + discount * (1.0 - terminated) * soft_value


def default_target_entropy(action_space: spaces.Box) -> float:
    """``-dim(A)``, the heuristic target entropy of Haarnoja et al. 2018b (Sec. 5)."""
    return -float(np.prod(action_space.shape))


class _Explorer:
    """The behaviour policy: uniformly random actions for ``learning_starts`` steps, then ``pi(.|s)``."""

    def __init__(self, learner: SAC) -> None:
        self.learner = learner
        self.observation_space = learner.policy.observation_space
        self.action_space = learner.policy.action_space

    def reset(self) -> None:
        pass

    def act(self, obs: Any, *, deterministic: bool = False) -> np.ndarray:
        lr = self.learner
        if lr.total_steps < lr.config.learning_starts:
            return lr.rng.uniform(lr.low, lr.high, size=(len(obs), len(lr.low)))
        return lr.policy.act(obs, deterministic=deterministic, generator=lr.generator)


class SAC(BatchLearner):
    """Soft actor-critic on a :class:`~mbpg.policies.TanhGaussianPolicy` (bounded Box actions).

    Use ``state_dependent_std=True`` for the paper's policy (``log sigma(s)`` from the network); a
    state-independent ``log sigma`` is accepted too. ``loss_terms`` are added to the actor's loss.

    Attributes: ``critics`` (twin :class:`~mbpg.learners.critics.QNetwork`), ``critic_target``,
    ``log_alpha`` (a scalar tensor), :attr:`alpha`, ``target_entropy``, ``buffer``
    (:class:`~mbpg.learners.replay.ReplayBuffer`), ``explorer`` (the behaviour policy),
    ``rng`` (numpy) and ``generator`` (torch).
    """

    name = "SAC"
    config_class = SACConfig
    loss_context_fields = STOCHASTIC_FIELDS

    def __init__(
        self,
        policy: TanhGaussianPolicy,
        config: SACConfig | None = None,
        *,
        loss_terms: Sequence[LossTerm] = (),
    ) -> None:
        config = self.checked_config(config)
        if not isinstance(policy, TanhGaussianPolicy):
            raise TypeError(
                f"{self.name}: needs a TanhGaussianPolicy (squashed Gaussian on bounded Box actions), got "
                f"{type(policy).__name__}; deterministic policies fit DDPG and TD3"
            )
        super().__init__(policy, config, loss_terms=loss_terms)
        space = policy.action_space
        self.low = space.low.astype(np.float64).reshape(-1)
        self.high = space.high.astype(np.float64).reshape(-1)
        dtype = next(policy.parameters()).dtype
        self.critics = torch.nn.ModuleList(
            QNetwork(policy.observation_space, space, hidden_sizes=config.critic_hidden_sizes, dtype=dtype)
            for _ in range(2)
        )
        self.critic = self.critics  # the common name checkpoints and callers use
        self.critic_target = copy.deepcopy(self.critics)
        self.critic_target.requires_grad_(False)
        self.log_alpha = torch.tensor(math.log(config.initial_alpha), dtype=dtype, requires_grad=True)
        self._actor_parameters = [p for p in policy.parameters() if p.requires_grad]
        self._target_pairs = parameter_pairs((self.critics, self.critic_target))
        self.actor_optimizer = adam(policy.parameters(), config.actor_learning_rate)
        self.critic_optimizer = adam(self.critics.parameters(), config.critic_learning_rate)
        self.alpha_optimizer = adam([self.log_alpha], config.alpha_learning_rate)
        self.buffer = ReplayBuffer(
            min(config.buffer_size, 10_000_000), policy.observation_space.shape, len(self.low)
        )
        self.rng = np.random.default_rng(config.seed)
        self.generator = torch.Generator().manual_seed(config.seed + 1)
        self.explorer = _Explorer(self)
        self.critic_updates = 0

    @property
    def target_entropy(self) -> float:
        """``H_target``: the config's, or ``-dim(A)`` where it is None."""
        target = self.config.target_entropy
        return default_target_entropy(self._policy.action_space) if target is None else float(target)

    @property
    def alpha(self) -> float:
        """The current temperature ``exp(log alpha)``."""
        return float(self.log_alpha.detach().exp())

    def collect(self, sampler: Any) -> Batch:
        return sampler.sample(self.explorer, steps=self.config.batch_steps)

    def critic_targets(
        self, rewards: torch.Tensor, next_obs: torch.Tensor, terminated: torch.Tensor
    ) -> torch.Tensor:
        """``y [B]`` of :func:`soft_q_target` for a minibatch, with ``a' ~ pi(.|s')`` drawn from
        :attr:`generator` and the current alpha (no graph is built)."""
        with torch.no_grad():
            next_actions, next_log_prob = self._policy.sample_and_log_prob(next_obs, generator=self.generator)
            next_q = torch.stack([q(next_obs, next_actions) for q in self.critic_target])
            return soft_q_target(
                rewards,
                terminated,
                next_q,
                next_log_prob,
                alpha=self.log_alpha.detach().exp(),
                discount=self.config.discount,
            )

    def alpha_loss(self, log_prob: torch.Tensor) -> torch.Tensor:
        """``-mean(log alpha (log pi + H_target))`` (Eq. 18 in ``log alpha``), ``log_prob [B]`` detached."""
        return -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        v = batch.valid
        self.buffer.add(
            batch.obs[v], batch.actions[v], batch.rewards[v], batch.next_obs[v], batch.terminated[v]
        )
        if self.total_steps + batch.num_steps < cfg.learning_starts or self.buffer.size < cfg.batch_size:
            return {}
        out: dict[str, float] = {}
        for _ in range(cfg.gradient_steps):
            obs, act, rew, nxt, term = self.buffer.sample(cfg.batch_size, self.rng)
            target = self.critic_targets(rew, nxt, term)
            critic_loss = 0.5 * sum(((q(obs, act) - target) ** 2).mean() for q in self.critics)
            check_finite(self.name, self.iteration, critic_loss=critic_loss)
            self.critic_optimizer.zero_grad()
            critic_loss.backward()
            self.critic_optimizer.step()
            self.critic_updates += 1
            out["critic_loss"] = float(critic_loss.detach())
            if self.critic_updates <= cfg.actor_warmup_updates:  # the actor and alpha wait
                if self.critic_updates % cfg.target_update_interval == 0:
                    polyak_update(self._target_pairs, cfg.tau)
                continue

            actions, log_prob = self._policy.sample_and_log_prob(obs, generator=self.generator)
            q_pi = torch.min(*(q(obs, actions) for q in self.critics))
            alpha = self.log_alpha.detach().exp()
            actor_loss = self.add_loss_terms((alpha * log_prob - q_pi).mean(), obs)
            check_finite(self.name, self.iteration, actor_loss=actor_loss)
            self.actor_optimizer.zero_grad()
            actor_backward(actor_loss, self._actor_parameters)  # no weight gradients for the critics
            self.actor_optimizer.step()
            self.loss_terms_after_update()
            if cfg.learn_alpha:
                alpha_loss = self.alpha_loss(log_prob)
                self.alpha_optimizer.zero_grad()
                alpha_loss.backward()
                self.alpha_optimizer.step()
                out["alpha_loss"] = float(alpha_loss.detach())
            if self.critic_updates % cfg.target_update_interval == 0:
                polyak_update(self._target_pairs, cfg.tau)
            out["actor_loss"] = float(actor_loss.detach())
            out["entropy"] = float(-log_prob.detach().mean())
        out["alpha"] = self.alpha
        return out | self.loss_term_metrics()

    def add_transitions(self, obs: Any, actions: Any, rewards: Any, next_obs: Any, terminated: Any) -> None:
        """Put ``M`` transitions (e.g. demonstrations) into the replay buffer, as if experienced, as
        :meth:`mbpg.learners.DDPG.add_transitions`: ``obs``, ``next_obs`` ``[M, *obs_shape]``,
        ``actions [M, act_dim]``, ``rewards [M]``, ``terminated [M]``. They are not counted as steps."""
        self.buffer.add(
            **checked_transitions(
                self._policy.observation_space.shape,
                len(self.low),
                obs,
                actions,
                rewards,
                next_obs,
                terminated,
            )
        )

    def extra_state(self) -> dict[str, Any]:
        return {
            "critics": self.critics.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "log_alpha": self.log_alpha.detach().clone(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "alpha_optimizer": self.alpha_optimizer.state_dict(),
            "buffer": self.buffer.state(),
            "critic_updates": self.critic_updates,
            "rng": numpy_generator_state(self.rng),
            "loss_terms": self.loss_terms_state(),
        }

    def load_extra_state(self, state: dict[str, Any]) -> None:
        # Checked before anything is loaded: a refused checkpoint leaves the learner as it was.
        self.load_loss_terms_state(state["loss_terms"], self.name)
        self.critics.load_state_dict(state["critics"])
        self.critic_target.load_state_dict(state["critic_target"])
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.alpha_optimizer.load_state_dict(state["alpha_optimizer"])
        self.buffer.load_state(state["buffer"])
        self.critic_updates = int(state["critic_updates"])
        restore_numpy_generator(self.rng, state["rng"])
