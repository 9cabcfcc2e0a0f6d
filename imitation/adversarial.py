"""What GAIL and AIRL share: the discriminator's inputs, its loss and training, and the generator loop.

Adversarial imitation trains a discriminator ``D(s, a)`` to tell the expert's transitions from the
policy's, and trains the policy with an ordinary on-policy RL learner (PPO, TRPO, A2C, ...) on a
reward computed from ``D``:

* **GAIL** (Ho & Ermon 2016, NeurIPS, "Generative adversarial imitation learning", Eq. 17 and
  Algorithm 1): ``D`` is a free classifier on ``(s, a)`` (:mod:`imitation.gail`);
* **AIRL** (Fu, Luo & Levine 2018, ICLR, "Learning robust rewards with adversarial inverse
  reinforcement learning", Eq. 3 and Sec. 5): ``D = exp(f) / (exp(f) + pi(a|s))`` with the shaped
  ``f(s, a, s') = g(s, a) + gamma h(s') - h(s)`` (:mod:`imitation.airl`).

Here ``D`` is the probability that a transition is the **expert's** (label 1; the policy's label 0),
so both are written through the discriminator's logit ``l = log D - log(1 - D)`` (``D = sigmoid(l)``)
and the discriminator minimises the binary cross-entropy, averaged over the two sides::

    L_D = -1/2 ( E_expert[log D] + E_policy[log(1 - D)] )
        = 1/2 ( E_expert[softplus(-l)] + E_policy[softplus(l)] )          (:func:`discriminator_loss`)

with ``discriminator_batch_size`` transitions drawn (with replacement) from each side per step.

The generator loop (:class:`AdversarialImitation`, a :class:`mbpg.learners.base.BatchLearner`): the
wrapped learner collects its batch as it always does; the discriminator takes its steps on that
batch against the demonstrations; the batch's rewards are replaced by the discriminator's reward
(``dataclasses.replace(batch, rewards=...)``) and the wrapped learner's own ``update`` runs on it.
No learner's loss is touched: the reward replacement is all the learner sees. The episode returns
of the batch (what the training curve and the logger show) stay the environment's own, so the
true return can be watched while the policy imitates. Off-policy learners (a replay buffer would
keep rewards of earlier discriminators) are refused.

A discriminator's input: observations standardised by the demonstrations' mean and standard
deviation (fixed at construction), Box actions clipped to the action space (what the environment
executed: an unclipped Gaussian sample outside the bounds would tell the policy's apart) and scaled
by the half-range, Discrete actions one-hot.
"""

from __future__ import annotations

import abc
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from imitation.demonstrations import Demonstrations
from mbpg.interfaces import StochasticPolicy
from mbpg.learners.base import BatchLearner, check_finite, check_positive, config_state
from mbpg.rollout import Batch

__all__ = [
    "AdversarialConfig",
    "AdversarialImitation",
    "RewardFunctionWrapper",
    "TransitionEncoder",
    "discriminator_loss",
]


@dataclass(frozen=True)
class AdversarialConfig:
    """Settings shared by :class:`~imitation.gail.GAILConfig` and :class:`~imitation.airl.AIRLConfig`."""

    hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layers (tanh) of the discriminator's networks."""
    learning_rate: float = 3e-4
    """Adam step size of the discriminator."""
    batch_size: int = 256
    """Transitions drawn from each side (expert, policy) per discriminator step."""
    discriminator_steps: int = 10
    """Discriminator Adam steps per generator update (per collected batch)."""
    weight_decay: float = 0.0
    """L2 penalty (Adam's ``weight_decay``) on the discriminator's weights (>= 0)."""
    num_envs: int | None = None
    """Parallel environments; None: the generator's ``config.num_envs`` (the two must agree)."""
    seed: int | None = None
    """Seeds the environments and the discriminator's minibatches and initialisation; None: the
    generator's ``config.seed``."""

    def __post_init__(self) -> None:
        name = type(self).__name__
        sizes = self.hidden_sizes
        if not (
            isinstance(sizes, tuple)
            and all(isinstance(s, (int, np.integer)) and not isinstance(s, bool) and s >= 1 for s in sizes)
        ):
            raise ValueError(f"{name}.hidden_sizes: expected a tuple of positive integers, got {sizes!r}")
        check_positive(self, "learning_rate")
        check_positive(self, "batch_size", "discriminator_steps", integer=True)
        wd = self.weight_decay
        if isinstance(wd, bool) or not isinstance(wd, (int, float)) or not (math.isfinite(wd) and wd >= 0):
            raise ValueError(f"{name}.weight_decay: expected a finite value >= 0, got {wd!r}")
        if self.num_envs is not None:
            check_positive(self, "num_envs", integer=True)
        seed = self.seed
        if seed is not None and (
            isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= 2**32 - 1
        ):
            raise ValueError(f"{name}.seed: expected None or an integer in [0, 2**32 - 1], got {seed!r}")


def discriminator_loss(expert_logits: torch.Tensor, policy_logits: torch.Tensor) -> torch.Tensor:
    """``1/2 (mean softplus(-l_E) + mean softplus(l_pi))``: the binary cross-entropy of the
    discriminator with the expert labelled 1 and the policy 0, each side's mean weighted 1/2.

    ``expert_logits [B_E]``, ``policy_logits [B_pi]``: ``l = log D - log(1 - D)``; a scalar.
    """
    if expert_logits.ndim != 1 or policy_logits.ndim != 1 or not len(expert_logits) or not len(policy_logits):
        raise ValueError(
            "expert_logits, policy_logits: expected non-empty 1-d tensors, got shapes "
            f"{list(expert_logits.shape)} and {list(policy_logits.shape)}"
        )
    return 0.5 * (
        nn.functional.softplus(-expert_logits).mean() + nn.functional.softplus(policy_logits).mean()
    )


def make_mlp(in_dim: int, hidden_sizes: tuple[int, ...], *, dtype: torch.dtype) -> nn.Sequential:
    """``in_dim -> hidden_sizes (tanh) -> 1``, PyTorch's default initialisation."""
    sizes = (in_dim, *hidden_sizes)
    layers: list[nn.Module] = []
    for n_in, n_out in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [nn.Linear(n_in, n_out, dtype=dtype), nn.Tanh()]
    layers.append(nn.Linear(sizes[-1], 1, dtype=dtype))
    return nn.Sequential(*layers)


class TransitionEncoder(nn.Module):
    """Observations and actions as the discriminator's float inputs.

    ``obs [B, *obs_shape]`` -> ``[B, obs_dim]``, standardised by ``obs_mean``/``obs_std`` (buffers;
    a std below 1e-6 counts as 1); ``actions [B, *act_shape]`` -> ``[B, act_dim]``: Box clipped to
    ``[low, high]`` and mapped to ``[-1, 1]`` where the bounds are finite, Discrete (indices from 0)
    one-hot over ``n``.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        observations: np.ndarray,
        *,
        dtype: torch.dtype = torch.float32,
    ) -> None:
        super().__init__()
        if not isinstance(observation_space, spaces.Box):
            raise TypeError(
                f"observation_space: adversarial imitation needs Box observations, got {observation_space}"
            )
        if not isinstance(action_space, (spaces.Box, spaces.Discrete)):
            raise TypeError(f"action_space: expected a Box or Discrete action space, got {action_space}")
        self.dtype = dtype
        flat = np.asarray(observations, dtype=np.float64).reshape(len(observations), -1)
        std = flat.std(0)
        self.register_buffer("obs_mean", torch.as_tensor(flat.mean(0), dtype=dtype))
        self.register_buffer("obs_std", torch.as_tensor(np.where(std < 1e-6, 1.0, std), dtype=dtype))
        self.discrete = isinstance(action_space, spaces.Discrete)
        if self.discrete:
            self.n = int(action_space.n)
            self.act_dim = self.n
        else:
            low = np.asarray(action_space.low, dtype=np.float64).reshape(-1)
            high = np.asarray(action_space.high, dtype=np.float64).reshape(-1)
            finite = np.isfinite(low) & np.isfinite(high)
            center = np.where(finite, (high + low) / 2, 0.0)
            half = np.where(finite, (high - low) / 2, 1.0)
            half = np.where(half > 0, half, 1.0)
            self.register_buffer("act_low", torch.as_tensor(low, dtype=dtype))
            self.register_buffer("act_high", torch.as_tensor(high, dtype=dtype))
            self.register_buffer("act_center", torch.as_tensor(center, dtype=dtype))
            self.register_buffer("act_half", torch.as_tensor(half, dtype=dtype))
            self.act_dim = len(low)
        self.obs_dim = flat.shape[1]

    def observations(self, obs: Any) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(obs) if not isinstance(obs, torch.Tensor) else obs, dtype=self.dtype)
        return (x.reshape(len(x), -1) - self.obs_mean) / self.obs_std

    def actions(self, actions: Any) -> torch.Tensor:
        a = torch.as_tensor(np.asarray(actions) if not isinstance(actions, torch.Tensor) else actions)
        if self.discrete:
            return nn.functional.one_hot(a.reshape(-1).long(), self.n).to(self.dtype)
        a = a.to(self.dtype).reshape(len(a), -1)
        a = torch.maximum(torch.minimum(a, self.act_high), self.act_low)
        return (a - self.act_center) / self.act_half


@dataclass(frozen=True)
class Samples:
    """Flat transitions: ``obs [M, ...]``, ``actions [M, ...]``, ``next_obs [M, ...]``,
    ``terminated [M]`` (float 0/1), ``log_probs [M]`` (of the actions under the current policy)."""

    obs: np.ndarray
    actions: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    log_probs: np.ndarray

    def __len__(self) -> int:
        return len(self.obs)

    def rows(self, index: torch.Tensor) -> Samples:
        i = index.numpy()
        return Samples(*(x[i] for x in dataclasses.astuple(self)))


class AdversarialImitation(BatchLearner):
    """The generator loop of GAIL and AIRL around an on-policy ``learner`` (the generator).

    Subclasses set :attr:`name`, :attr:`config_class`, build ``self.discriminator`` (a module) in
    ``_build``, and define :meth:`logits` (the discriminator's logit ``l = log D - log(1 - D)`` of
    :class:`Samples`) and :meth:`reward_from_logits` (what the generator is trained on).

    Args:
        learner: the generator, a :class:`~mbpg.learners.base.BatchLearner` with a
            :class:`~mbpg.interfaces.StochasticPolicy` that learns on-policy from each batch
            (:class:`~mbpg.learners.PPO`, :class:`~mbpg.learners.TRPO`, A2C, ...). It is driven by
            this learner: call this one's ``learn``, not the wrapped learner's.
        demonstrations: the expert's :class:`Demonstrations`, of the generator policy's spaces.
        config: the subclass's config (None: its defaults).
    """

    name = "AdversarialImitation"
    config_class: type | None = None

    def __init__(self, learner: Any, demonstrations: Demonstrations, config: Any = None) -> None:
        config = self.checked_config(config)
        if not isinstance(learner, BatchLearner) or isinstance(learner, AdversarialImitation):
            raise TypeError(
                f"{self.name}: learner: expected an mbpg on-policy learner (PPO, TRPO, A2C, ...), got "
                f"{type(learner).__name__}"
            )
        if callable(getattr(learner, "add_transitions", None)) or hasattr(learner, "buffer"):
            raise TypeError(
                f"{self.name}: learner: expected an on-policy learner, got {learner.name} (off-policy: "
                "its replay buffer would keep the rewards of earlier discriminators); use PPO, TRPO or A2C"
            )
        policy = learner.policy
        if not isinstance(policy, StochasticPolicy):
            raise TypeError(
                f"{self.name}: learner: its policy must be a StochasticPolicy, got {type(policy).__name__}"
            )
        if not isinstance(demonstrations, Demonstrations):
            raise TypeError(
                f"{self.name}: demonstrations: expected imitation.Demonstrations, got "
                f"{type(demonstrations).__name__}"
            )
        demonstrations.check_fits(policy)
        gen_cfg = learner.config
        gen_envs, gen_seed = getattr(gen_cfg, "num_envs", 1), getattr(gen_cfg, "seed", 0)
        if config.num_envs is not None and config.num_envs != gen_envs:
            raise ValueError(
                f"{type(config).__name__}.num_envs: expected the generator's num_envs {gen_envs} (or None), "
                f"got {config.num_envs}"
            )
        config = dataclasses.replace(
            config,
            num_envs=gen_envs,
            seed=gen_seed if config.seed is None else config.seed,
        )
        super().__init__(policy, config)
        self.learner = learner
        self.demonstrations = demonstrations
        dtype = next(policy.parameters()).dtype
        self.encoder = TransitionEncoder(
            policy.observation_space, policy.action_space, demonstrations.observations, dtype=dtype
        )
        torch_gen = torch.Generator().manual_seed(int(config.seed))
        self.rng = torch_gen
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(int(config.seed) + 1)
            self._build(dtype)
        self.discriminator_optimizer = torch.optim.Adam(
            self.discriminator.parameters(), lr=config.learning_rate, weight_decay=config.weight_decay
        )
        obs, act, _, next_obs, term = demonstrations.transitions()
        if len(obs) == 0:
            raise ValueError(
                f"{self.name}: demonstrations: no transition with a known next observation (each episode "
                "is one truncated step); collect longer episodes"
            )
        self.expert = Samples(obs, act, next_obs, term, np.zeros(len(obs)))

    # -- what a subclass defines --------------------------------------------------------------------

    @abc.abstractmethod
    def _build(self, dtype: torch.dtype) -> None:
        """Create ``self.discriminator`` (an ``nn.Module`` holding every trainable network)."""

    @abc.abstractmethod
    def logits(self, samples: Samples) -> torch.Tensor:
        """The discriminator's logit ``log D - log(1 - D)`` of each transition: ``[M]``."""

    @abc.abstractmethod
    def reward_from_logits(self, logits: torch.Tensor) -> torch.Tensor:
        """The generator's reward of each transition from its logit: ``[M]``."""

    uses_log_probs = False
    """Whether :meth:`logits` reads ``Samples.log_probs`` (AIRL's ``- log pi(a|s)``)."""

    # -- the loop -------------------------------------------------------------------------------------

    def _sync_learner(self) -> None:
        # Schedules of the generator (PPO's anneal_lr) read its own counters.
        g = self.learner
        g.iteration, g.total_steps, g.target_steps = self.iteration, self.total_steps, self.target_steps

    def collect(self, sampler: Any) -> Batch:
        self._sync_learner()
        return self.learner.collect(sampler)

    def _policy_log_probs(self, obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
        policy = self._policy
        dtype = next(policy.parameters()).dtype
        act = torch.as_tensor(actions)
        act = act.long() if isinstance(policy.action_space, spaces.Discrete) else act.to(dtype)
        with torch.no_grad():
            return policy.log_prob(torch.as_tensor(obs, dtype=dtype), act).double().numpy()

    def policy_samples(self, batch: Batch) -> Samples:
        """Every step of ``batch`` (valid or not) as flat :class:`Samples` ``[T * N]``; ``log_probs``
        are the collecting (current) policy's."""
        T, N = batch.rewards.shape

        def flat(x: np.ndarray) -> np.ndarray:
            return x.reshape(T * N, *x.shape[2:])

        return Samples(
            flat(batch.obs),
            flat(batch.actions),
            flat(batch.next_obs),
            flat(batch.terminated).astype(np.float64),
            flat(batch.log_probs).astype(np.float64),
        )

    def train_discriminator(self, policy_samples: Samples) -> dict[str, float]:
        """``discriminator_steps`` Adam steps of :func:`discriminator_loss` on minibatches drawn with
        replacement from the demonstrations and from ``policy_samples``; the figures of the last."""
        cfg = self.config
        expert = self.expert
        if self.uses_log_probs:
            expert = dataclasses.replace(expert, log_probs=self._policy_log_probs(expert.obs, expert.actions))
        loss = torch.zeros(())
        for _ in range(cfg.discriminator_steps):
            ie = torch.randint(len(expert), (cfg.batch_size,), generator=self.rng)
            ip = torch.randint(len(policy_samples), (cfg.batch_size,), generator=self.rng)
            le, lp = self.logits(expert.rows(ie)), self.logits(policy_samples.rows(ip))
            loss = discriminator_loss(le, lp)
            check_finite(self.name, self.iteration, discriminator_loss=loss)
            self.discriminator_optimizer.zero_grad(set_to_none=True)
            loss.backward()
            self.discriminator_optimizer.step()
        with torch.no_grad():
            le, lp = self.logits(expert), self.logits(policy_samples)
            return {
                "discriminator_loss": float(loss),
                "expert_accuracy": float((le > 0).double().mean()),
                "policy_accuracy": float((lp < 0).double().mean()),
            }

    def rewards(self, batch: Batch) -> np.ndarray:
        """The discriminator's reward of every step of ``batch``: ``[T, N]`` float64 (0 at invalid steps)."""
        with torch.no_grad():
            r = self.reward_from_logits(self.logits(self.policy_samples(batch)))
        out = r.double().numpy().reshape(batch.rewards.shape)
        return np.where(batch.valid, out, 0.0)

    def update(self, batch: Batch) -> dict[str, float]:
        valid = batch.valid.reshape(-1)
        samples = self.policy_samples(batch)
        figures = self.train_discriminator(samples.rows(torch.as_tensor(np.flatnonzero(valid))))
        rewards = self.rewards(batch)
        check_finite(self.name, self.iteration, discriminator_reward=rewards)
        imitation_batch = dataclasses.replace(batch, rewards=rewards)
        self._sync_learner()
        out = dict(self.learner.update(imitation_batch))
        g = self.learner
        g.iteration += 1
        g.total_steps += batch.num_steps
        g.total_episodes += batch.num_episodes
        out.update(figures)
        out["discriminator_reward_mean"] = float(rewards[batch.valid].mean())
        return out

    # -- persistence ----------------------------------------------------------------------------------

    def extra_state(self) -> dict[str, Any]:
        g = self.learner
        return {
            "generator": g.extra_state(),
            "generator_loss_terms": g.loss_terms_state(),
            "generator_counters": [g.iteration, g.total_steps, g.total_episodes],
            "generator_config": config_state(g.config),
            "discriminator": self.discriminator.state_dict(),
            "encoder": self.encoder.state_dict(),
            "discriminator_optimizer": self.discriminator_optimizer.state_dict(),
        }

    def load_extra_state(self, state: dict[str, Any]) -> None:
        g = self.learner
        g.config = self.restored_config(g.config, state["generator_config"], name="generator")
        g.load_extra_state(state["generator"])
        g.load_loss_terms_state(state["generator_loss_terms"], "generator")
        g.iteration, g.total_steps, g.total_episodes = (int(c) for c in state["generator_counters"])
        self.discriminator.load_state_dict(state["discriminator"])
        self.encoder.load_state_dict(state["encoder"])
        self.discriminator_optimizer.load_state_dict(state["discriminator_optimizer"])


class RewardFunctionWrapper(gym.Wrapper):
    """An environment whose reward is ``reward_fn(obs [1, ...], action [1, ...], next_obs [1, ...],
    terminated [1]) -> [1]`` of each step (the environment's own is kept in ``info["env_reward"]``):
    a recovered reward (:meth:`imitation.airl.AIRL.reward_function`) to train a fresh learner on."""

    def __init__(self, env: gym.Env, reward_fn: Callable[..., Any]) -> None:
        if not callable(reward_fn):
            raise TypeError(
                f"reward_fn: expected a callable (obs, action, next_obs, terminated) -> [B], got "
                f"{type(reward_fn).__name__}"
            )
        super().__init__(env)
        self.reward_fn = reward_fn
        self._obs: Any = None

    def reset(self, **kwargs: Any) -> Any:
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action: Any) -> Any:
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        act = np.asarray(action)
        if isinstance(self.env.action_space, spaces.Discrete):  # the reward's actions are indices from 0
            act = act - self.env.action_space.start
        r = self.reward_fn(
            np.asarray(self._obs)[None], act[None], np.asarray(obs)[None], np.asarray([float(terminated)])
        )
        self._obs = obs
        return (
            obs,
            float(np.asarray(r).reshape(-1)[0]),
            terminated,
            truncated,
            {**info, "env_reward": env_reward},
        )
