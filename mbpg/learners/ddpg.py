"""Deep deterministic policy gradient (DDPG) and TD3.

Deterministic policy gradient theorem (Silver et al. 2014, ICML, Theorem 1):
``grad J = E_s[grad_theta mu(s) grad_a Q(s, a)|_{a = mu(s)}]``. DDPG (Lillicrap et al. 2016,
Algorithm 1) learns ``Q`` off-policy from a replay buffer with target networks updated by Polyak
averaging ``theta' <- tau theta + (1 - tau) theta'`` and explores with Gaussian or
Ornstein-Uhlenbeck noise. TD3 (Fujimoto et al. 2018, Algorithm 1) adds clipped double-Q targets
``y = r + gamma min_i Q'_i(s', mu'(s') + clip(eps, -c, c))`` (target policy smoothing) and delayed
actor updates; :class:`TD3` is DDPG with those options on.

Targets bootstrap through time limits (only ``terminated`` cuts them). Exploration noise and the
initial uniformly random steps are drawn from the learner's own seeded generator.

Loss terms (:mod:`mbpg.learners.loss_terms`, ``TD3(policy, config, loss_terms=(...))``) are added to
the actor's loss ``-mean Q(s, mu(s))`` at every actor step, e.g.
:class:`~mbpg.learners.loss_terms.SquaredDistanceAnchor` (TD3+BC's pull towards a cloned policy) or
:class:`~mbpg.learners.loss_terms.BehaviorCloningTerm`; their ``after_update`` runs after every
actor step.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from gymnasium import spaces

from mbpg.checkpoint import numpy_generator_state, restore_numpy_generator
from mbpg.interfaces import DeterministicPolicy
from mbpg.learners.base import (
    BatchLearner,
    check_finite,
    check_positive,
    check_unit_interval,
)
from mbpg.learners.critics import QNetwork
from mbpg.learners.loss_terms import DPG_FIELDS, LossTerm
from mbpg.learners.replay import (
    ReplayBuffer,
    actor_backward,
    adam,
    check_buffer_holds_batch,
    checked_transitions,
    parameter_pairs,
    polyak_update,
)
from mbpg.rollout import Batch

NOISES = ("gaussian", "ornstein-uhlenbeck")
WARMUP_ACTIONS = ("uniform", "policy")


@dataclass(frozen=True)
class DDPGConfig:
    """Configuration of :class:`DDPG` (and :class:`TD3`, whose defaults switch the TD3 options on)."""

    actor_learning_rate: float = 1e-3
    """Adam step size of the actor."""
    critic_learning_rate: float = 1e-3
    """Adam step size of the critic(s)."""
    buffer_size: int = 1_000_000
    """Transitions kept in the replay buffer (oldest dropped first)."""
    learning_starts: int = 1000
    """Steps of ``warmup_actions`` before learning starts."""
    warmup_actions: Literal["uniform", "policy"] = "uniform"
    """Actions before ``learning_starts``: ``"uniform"`` (random in the box) or ``"policy"`` (the
    policy plus exploration noise: for an actor that starts trained, e.g. cloned from an expert)."""
    actor_warmup_updates: int = 0
    """Critic steps before the actor's first step: a started actor keeps its behaviour while the
    critic learns its values (the targets still follow the critic by Polyak averaging)."""
    batch_size: int = 256
    """Minibatch size of each gradient step."""
    train_freq: int = 1
    """Environment steps between rounds of gradient steps."""
    gradient_steps: int = 1
    """Gradient steps per round."""
    discount: float = 0.99
    """Discount ``gamma``."""
    tau: float = 0.005
    """Polyak factor of the target networks."""
    noise: Literal["gaussian", "ornstein-uhlenbeck"] = "gaussian"
    """Exploration noise: ``"gaussian"`` or ``"ornstein-uhlenbeck"``."""
    noise_std: float = 0.1
    """Exploration noise scale, as a fraction of the action range's half-width."""
    twin_critics: bool = False
    """TD3's clipped double-Q."""
    policy_delay: int = 1
    """Update the actor and the targets every ``policy_delay`` critic steps (TD3: 2)."""
    target_policy_noise: float = 0.0
    """TD3's target smoothing noise (fraction of the half-width; 0 disables it)."""
    target_noise_clip: float = 0.5
    """Clip of the target smoothing noise (fraction of the half-width)."""
    critic_hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layers of the critic(s)."""
    num_envs: int = 1
    """Parallel environments."""
    seed: int = 0
    """Seeds environments, exploration noise and minibatches."""

    def __post_init__(self) -> None:
        check_positive(self, "actor_learning_rate", "critic_learning_rate", "noise_std", "target_noise_clip")
        check_positive(
            self,
            "buffer_size",
            "batch_size",
            "train_freq",
            "gradient_steps",
            "policy_delay",
            "num_envs",
            integer=True,
        )
        check_unit_interval(self, "discount", "tau")
        check_buffer_holds_batch(self)
        if self.noise not in NOISES:
            raise ValueError(f"DDPGConfig.noise: expected one of {NOISES}, got {self.noise!r}")
        if self.warmup_actions not in WARMUP_ACTIONS:
            raise ValueError(
                f"DDPGConfig.warmup_actions: expected one of {WARMUP_ACTIONS}, got {self.warmup_actions!r}"
            )
        for name in ("learning_starts", "actor_warmup_updates", "target_policy_noise"):
            value = getattr(self, name)
            if isinstance(value, bool) or value < 0:
                raise ValueError(f"DDPGConfig.{name}: expected a value >= 0, got {value!r}")

    @property
    def batch_steps(self) -> int:
        return self.train_freq * self.num_envs


@dataclass(frozen=True)
class TD3Config(DDPGConfig):
    """TD3's defaults: twin critics, actor delay 2, target smoothing 0.2 clipped at 0.5."""

    twin_critics: bool = True
    policy_delay: int = 2
    target_policy_noise: float = 0.2


class _Explorer:
    """The behaviour policy: uniformly random actions first, then ``mu(s)`` plus noise, clipped."""

    def __init__(self, learner: DDPG) -> None:
        self.learner = learner
        self.observation_space = learner.policy.observation_space
        self.action_space = learner.policy.action_space
        self._ou = None

    def reset(self) -> None:
        self._ou = None

    def act(self, obs: Any, *, deterministic: bool = False) -> np.ndarray:
        lr = self.learner
        low, high = lr.low, lr.high
        n = len(obs)
        if lr.total_steps < lr.config.learning_starts and lr.config.warmup_actions == "uniform":
            return lr.rng.uniform(low, high, size=(n, len(low)))
        action = lr.policy.act(obs)
        scale = lr.config.noise_std * (high - low) / 2
        if lr.config.noise == "gaussian":
            noise = lr.rng.normal(size=action.shape) * scale
        else:  # Ornstein-Uhlenbeck, theta 0.15, dt 1e-2 (Lillicrap et al. 2016, Sec. 7)
            prev = self._ou if self._ou is not None else np.zeros_like(action)
            noise = prev - 0.15 * prev * 1e-2 + scale * np.sqrt(1e-2) * lr.rng.normal(size=action.shape)
            self._ou = noise
        return np.clip(action + noise, low, high)


class DDPG(BatchLearner):
    """DDPG (and TD3 through the config) on a :class:`DeterministicPolicy` with bounded Box actions.

    ``loss_terms`` (:class:`~mbpg.learners.loss_terms.LossTerm`, bound here) are added to the
    actor's loss; their context holds the actions ``mu(s)`` and the first critic's ``Q(s, mu(s))``
    on the minibatch. Their states are kept in :meth:`extra_state` (so a :class:`DynaPG` wrapping
    this learner checkpoints them too).
    """

    name = "DDPG"
    config_class = DDPGConfig
    loss_context_fields = DPG_FIELDS

    def __init__(
        self,
        policy: DeterministicPolicy,
        config: DDPGConfig | None = None,
        *,
        loss_terms: Sequence[LossTerm] = (),
    ) -> None:
        config = self.checked_config(config)
        if not isinstance(policy, DeterministicPolicy):
            raise TypeError(
                f"{self.name}: needs a DeterministicPolicy (DeterministicMLPPolicy, LinearFeedbackPolicy), "
                f"got {type(policy).__name__}"
            )
        space = policy.action_space
        if not isinstance(space, spaces.Box) or not np.all(np.isfinite(space.low) & np.isfinite(space.high)):
            raise TypeError(
                f"{self.name}: needs a Box action space with finite bounds (continuous control), "
                f"got {space!r}; for Discrete actions use PPO, A2C or TRPO with a categorical policy"
            )
        super().__init__(policy, config, loss_terms=loss_terms)
        self.low = space.low.astype(np.float64).reshape(-1)
        self.high = space.high.astype(np.float64).reshape(-1)
        dtype = next(policy.parameters()).dtype
        n_critics = 2 if config.twin_critics else 1
        self.critics = torch.nn.ModuleList(
            QNetwork(policy.observation_space, space, hidden_sizes=config.critic_hidden_sizes, dtype=dtype)
            for _ in range(n_critics)
        )
        self.critic = self.critics  # the common name checkpoints and callers use
        self.actor_target = copy.deepcopy(policy)
        self.critic_target = copy.deepcopy(self.critics)
        for p in list(self.actor_target.parameters()) + list(self.critic_target.parameters()):
            p.requires_grad_(False)
        self._actor_parameters = [p for p in policy.parameters() if p.requires_grad]
        self._target_pairs = parameter_pairs((policy, self.actor_target), (self.critics, self.critic_target))
        self.actor_optimizer = adam(policy.parameters(), config.actor_learning_rate)
        self.critic_optimizer = adam(self.critics.parameters(), config.critic_learning_rate)
        obs_shape = policy.observation_space.shape
        self.buffer = ReplayBuffer(min(config.buffer_size, 10_000_000), obs_shape, len(self.low))
        self.rng = np.random.default_rng(config.seed)
        self.explorer = _Explorer(self)
        self.critic_updates = 0

    def collect(self, sampler: Any) -> Batch:
        return sampler.sample(self.explorer, steps=self.config.batch_steps)

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        v = batch.valid
        self.buffer.add(
            batch.obs[v], batch.actions[v], batch.rewards[v], batch.next_obs[v], batch.terminated[v]
        )
        if self.total_steps + batch.num_steps < cfg.learning_starts or self.buffer.size < cfg.batch_size:
            return {}
        half = torch.as_tensor((self.high - self.low) / 2, dtype=torch.float32)
        low, high = (
            torch.as_tensor(self.low, dtype=torch.float32),
            torch.as_tensor(self.high, dtype=torch.float32),
        )
        out: dict[str, float] = {}
        for _ in range(cfg.gradient_steps):
            obs, act, rew, nxt, term = self.buffer.sample(cfg.batch_size, self.rng)
            with torch.no_grad():
                a_next = self.actor_target(nxt)
                if cfg.target_policy_noise > 0:
                    eps = torch.as_tensor(self.rng.normal(size=a_next.shape), dtype=a_next.dtype)
                    eps = (eps * cfg.target_policy_noise * half).clamp(
                        -cfg.target_noise_clip * half, cfg.target_noise_clip * half
                    )
                    a_next = torch.max(torch.min(a_next + eps, high), low)
                q_next = torch.stack([q(nxt, a_next) for q in self.critic_target]).min(0).values
                target = rew + cfg.discount * (1.0 - term) * q_next
            critic_loss = sum(((q(obs, act) - target) ** 2).mean() for q in self.critics)
            check_finite(self.name, self.iteration, critic_loss=critic_loss)
            self.critic_optimizer.zero_grad()
            critic_loss.backward()
            self.critic_optimizer.step()
            self.critic_updates += 1
            out["critic_loss"] = float(critic_loss.detach())
            if (
                self.critic_updates % cfg.policy_delay == 0
                and self.critic_updates <= cfg.actor_warmup_updates
            ):
                self._polyak()  # the actor waits; the critic's targets move as they would
            elif self.critic_updates % cfg.policy_delay == 0:
                action = self._policy(obs)
                q = self.critics[0](obs, action)
                actor_loss = self.add_loss_terms(-q.mean(), obs, actions=action, q_values=q)
                check_finite(self.name, self.iteration, actor_loss=actor_loss)
                self.actor_optimizer.zero_grad()
                actor_backward(actor_loss, self._actor_parameters)  # no weight gradients for the critics
                self.actor_optimizer.step()
                self.loss_terms_after_update()
                out["actor_loss"] = float(actor_loss.detach())
                self._polyak()
        return out | self.loss_term_metrics()

    def add_transitions(self, obs: Any, actions: Any, rewards: Any, next_obs: Any, terminated: Any) -> None:
        """Put ``M`` transitions (e.g. demonstrations) into the replay buffer, as if experienced:
        ``obs``, ``next_obs`` ``[M, *obs_shape]``, ``actions [M, act_dim]``, ``rewards [M]``,
        ``terminated [M]`` (a time limit is not a termination). They are not counted as steps."""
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

    def _polyak(self) -> None:
        polyak_update(self._target_pairs, self.config.tau)

    def extra_state(self) -> dict[str, Any]:
        return {
            "critics": self.critics.state_dict(),
            "actor_target": self.actor_target.state_dict(),
            "critic_target": self.critic_target.state_dict(),
            "actor_optimizer": self.actor_optimizer.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "buffer": self.buffer.state(),
            "critic_updates": self.critic_updates,
            "rng": numpy_generator_state(self.rng),
            "loss_terms": self.loss_terms_state(),
        }

    def load_extra_state(self, state: dict[str, Any]) -> None:
        # Checked before anything is loaded: a refused checkpoint leaves the learner as it was.
        self.load_loss_terms_state(state["loss_terms"], self.name)
        self.critics.load_state_dict(state["critics"])
        self.actor_target.load_state_dict(state["actor_target"])
        self.critic_target.load_state_dict(state["critic_target"])
        self.actor_optimizer.load_state_dict(state["actor_optimizer"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.buffer.load_state(state["buffer"])
        self.critic_updates = int(state["critic_updates"])
        restore_numpy_generator(self.rng, state["rng"])


class TD3(DDPG):
    """TD3: DDPG with clipped double-Q, target policy smoothing and delayed actor updates."""

    name = "TD3"
    config_class = TD3Config
