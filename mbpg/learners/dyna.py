"""Dyna with a learned ensemble and short branched rollouts (MBPO).

Sutton 1991, "Dyna, an integrated architecture for learning, planning, and reacting": learn a model
from real experience and train the value function / policy on simulated experience too. Janner,
Fu, Zhang & Levine 2019, "When to trust your model: model-based policy optimization" (MBPO),
Algorithm 2: for each real step

1. act in the real environment with the inner learner's behaviour policy, store the transition;
2. every ``model_train_freq`` real steps refit the probabilistic ensemble on all real
   transitions (:class:`mbpg.models.EnsembleModel`, warm-started);
3. from ``rollouts_per_step`` real states drawn from the real data, roll the current policy out
   for ``rollout_length`` steps in the model, each row of each step through a member drawn
   uniformly at random (MBPO's per-step member choice; Sec. 5: short rollouts keep the
   compounding model error, bounded in Theorem 4.3 by a term growing with ``k``, small);
4. take the inner learner's gradient steps on minibatches drawn ``real_ratio`` from the real
   buffer and ``1 - real_ratio`` from the model buffer.

The reward ``reward_fn(obs, action, next_obs)`` and the termination ``termination_fn(obs,
action, next_obs)`` are either known functions (as for PETS) or learned with the dynamics as MBPO
does (``reward_fn=None``: the ensemble predicts ``[x' - x, r]`` as one Gaussian, and a branch's
reward is drawn with its next state from the same member; ``learn_termination=True``: a
Bernoulli head predicts ``P(terminated | obs, action)`` and a branch ends where it exceeds 0.5).
A model rollout row that diverges — a non-finite next observation
or reward, or a next observation beyond ``state_bound`` or beyond ``range_multiple`` widths of the
real data's range — is cut at its last valid step: the diverging transition and everything after
it are dropped, the valid prefix is kept, and ``model_diverged`` counts the cut rows.

The inner learner is an off-policy replay learner (:class:`mbpg.learners.SAC`, MBPO's own choice,
or :class:`mbpg.learners.DDPG` / :class:`mbpg.learners.TD3`): model data enter through its replay
buffer, which DynaPG replaces by a real/model mixture, and its ``gradient_steps`` per real step are
MBPO's many updates per environment step. Model rollouts act with the inner learner's policy: SAC
samples its squashed Gaussian (with DynaPG's own generator), DDPG/TD3 add Gaussian noise to
``mu(s)``. :func:`default_inner_learner` builds the default, SAC, for a bounded Box action space.
``learn(env, total_steps=...)`` counts real steps only.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from mbpg.checkpoint import numpy_generator_state, restore_numpy_generator
from mbpg.learners._model_based import (
    check_learned_heads,
    check_reward_fn,
    concat_transitions,
    ensemble_from_config,
    known_reward,
    known_termination,
    refit_ensemble,
    transitions_from_state,
    transitions_state,
)
from mbpg.learners.base import BatchLearner, check_positive, check_seed, check_unit_interval, config_state
from mbpg.learners.ddpg import DDPG
from mbpg.learners.replay import MixedReplay, ReplayBuffer
from mbpg.learners.sac import SAC, SACConfig
from mbpg.models.learned import Transitions
from mbpg.rollout import Batch


@dataclass(frozen=True)
class DynaPGConfig:
    """Configuration of :class:`DynaPG` (MBPO's Pendulum-scale defaults, adapted to small budgets).

    The gradient steps per real step (MBPO: 20-40) are the inner learner's ``gradient_steps``.
    """

    model_train_freq: int = 200
    """Real steps between refits of the ensemble; the first fit comes after this many (MBPO: 250)."""
    fit_epochs: int = 50
    """Most epochs of each refit (holdout early stopping may end it sooner; weights warm-start)."""
    holdout_fraction: float = 0.1
    """Share of the real transitions held out for early stopping."""
    ensemble_size: int = 5
    """Members of the probabilistic ensemble (MBPO: 7, keeping the best 5)."""
    hidden_sizes: tuple[int, ...] = (200, 200)
    """Hidden layers of each member."""
    model_learning_rate: float = 1e-3
    """Adam step size of the ensemble."""
    model_batch_size: int = 256
    """Minibatch per member per gradient step of the ensemble."""
    sample_members: bool = True
    """Model steps draw from the member's Gaussian (MBPO) rather than taking its mean."""
    rollout_length: int = 1
    """Steps of each branched model rollout ``k`` (MBPO: 1 on Pendulum-scale tasks, up to 15)."""
    rollouts_per_step: int = 400
    """Branched rollouts started per real step (MBPO: 100,000 every 250 steps = 400 per step)."""
    rollout_noise: float | None = None
    """Gaussian action noise of the model rollouts of a DDPG/TD3 inner learner, as a fraction of the
    action half-width (None: the inner learner's ``noise_std``); a SAC inner learner samples its own
    policy instead and ignores it."""
    model_buffer_size: int = 200_000
    """Model transitions kept (oldest dropped first; MBPO keeps about one epoch's rollouts)."""
    real_ratio: float = 0.05
    """Share of each inner minibatch drawn from real transitions (MBPO: 0.05); the rest from the
    model buffer (all real while it is empty)."""
    state_bound: float = 1e6
    """A model observation with any ``|coordinate|`` above this counts as diverged."""
    range_multiple: float | None = 1.0
    """A model observation more than this many widths of the real data's per-coordinate range
    below its minimum or above its maximum counts as diverged (None: only ``state_bound``)."""
    steps_per_update: int = 1
    """Real steps per environment between updates (must equal the inner learner's ``train_freq``)."""
    num_envs: int = 1
    """Parallel real environments (must equal the inner learner's ``num_envs``)."""
    seed: int = 0
    """Seeds the environments, the ensemble, the rollout starts, members and noise."""

    def __post_init__(self) -> None:
        check_positive(
            self,
            "model_train_freq",
            "fit_epochs",
            "ensemble_size",
            "model_batch_size",
            "rollout_length",
            "rollouts_per_step",
            "model_buffer_size",
            "steps_per_update",
            "num_envs",
            integer=True,
        )
        check_positive(self, "model_learning_rate", "state_bound")
        for name in ("model_learning_rate", "state_bound"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"DynaPGConfig.{name}: expected a finite value, got {getattr(self, name)}")
        if not 0.0 < self.holdout_fraction < 1.0:
            raise ValueError(
                f"DynaPGConfig.holdout_fraction: expected a value in (0, 1), got {self.holdout_fraction!r}"
            )
        check_unit_interval(self, "real_ratio")
        for name in ("rollout_noise", "range_multiple"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value >= 0):
                raise ValueError(f"DynaPGConfig.{name}: expected None or a finite value >= 0, got {value!r}")
        sizes = tuple(self.hidden_sizes)
        if not sizes or any(
            isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1 for h in sizes
        ):
            raise ValueError(
                "DynaPGConfig.hidden_sizes: expected a non-empty tuple of positive integers, "
                f"got {self.hidden_sizes!r}"
            )
        object.__setattr__(self, "hidden_sizes", sizes)
        if not isinstance(self.sample_members, bool):
            raise ValueError(f"DynaPGConfig.sample_members: expected a bool, got {self.sample_members!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"DynaPGConfig.seed: expected an integer, got {self.seed!r}")

    @property
    def batch_steps(self) -> int:
        return self.steps_per_update * self.num_envs


def default_inner_learner(
    observation_space: spaces.Space,
    action_space: spaces.Space,
    *,
    seed: int,
    hidden_sizes: tuple[int, ...] = (256, 256),
    **options: Any,
) -> SAC:
    """MBPO's inner learner (Janner et al. 2019, Sec. 5): SAC on a ReLU
    :class:`~mbpg.policies.TanhGaussianPolicy` with a state-dependent ``log sigma`` and critics of
    ``hidden_sizes``, for a Box action space with finite bounds; ``options`` are
    :class:`~mbpg.learners.SACConfig` fields (``gradient_steps``: the updates per real step).

    Any other action space raises ``TypeError`` naming what fits: DynaPG's inner learners (SAC, DDPG,
    TD3) all act in a bounded box."""
    from mbpg.policies import TanhGaussianPolicy

    bounded = (
        isinstance(action_space, spaces.Box)
        and np.all(np.isfinite(action_space.low))
        and np.all(np.isfinite(action_space.high))
    )
    if not bounded:
        raise TypeError(
            f"action_space: DynaPG's inner learners (SAC, DDPG, TD3) need a Box with finite bounds, got "
            f"{action_space!r}; for Discrete actions train an on-policy learner inside mbpg.models.ModelEnv"
        )
    policy = TanhGaussianPolicy(
        observation_space,
        action_space,
        hidden_sizes=hidden_sizes,
        activation="relu",
        state_dependent_std=True,
    )
    config = SACConfig(**{"critic_hidden_sizes": tuple(hidden_sizes), **options, "seed": seed})
    return SAC(policy, config)


@dataclass(frozen=True)
class ModelRollouts:
    """The valid transitions of a set of branched model rollouts (flat, ``M`` rows, float64).

    ``obs, next_obs [M, n]``, ``actions [M, m]``, ``rewards [M]``, ``terminated [M]`` bool;
    ``started`` rows began, ``diverged`` of them were cut at a diverging step.
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    started: int
    diverged: int


def branched_rollouts(
    model: Any,
    starts: np.ndarray,
    policy_fn: Callable[[np.ndarray], np.ndarray],
    *,
    length: int,
    reward_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], Any] | None,
    termination_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], Any] | None,
    lower: np.ndarray,
    upper: np.ndarray,
    rng: np.random.Generator,
    learned_termination: bool = False,
) -> ModelRollouts:
    """Roll ``policy_fn`` out from ``starts [B, n]`` for ``length`` steps in ``model``.

    Each row of each step goes through a member drawn uniformly from ``model.ensemble_size`` with
    ``rng`` (``model.step_members(obs, actions, members)``). The reward is ``reward_fn(obs, action,
    next_obs)``, or with ``reward_fn=None`` the member's own prediction
    (``model.transition_members``, which also gives the termination probability used when
    ``learned_termination`` and no ``termination_fn`` is given: terminated where it exceeds 0.5).
    A row whose next observation is not finite or leaves ``[lower, upper]`` (``[n]`` each), or
    whose reward is not finite, is cut: that transition and the rest of the row are dropped, its
    earlier transitions kept. A terminated row stops after its terminal transition.
    """
    if learned_termination and termination_fn is not None:
        raise ValueError("learned_termination: expected False when a termination_fn is given, got True")
    extras = reward_fn is None or learned_termination
    obs = np.asarray(starts, dtype=np.float64)
    parts: list[tuple[np.ndarray, ...]] = []
    diverged = 0
    for _ in range(length):
        if len(obs) == 0:
            break
        actions = np.asarray(policy_fn(obs), dtype=np.float64).reshape(len(obs), -1)
        members = rng.integers(0, model.ensemble_size, size=len(obs))
        if extras:
            nxt, predicted_reward, p_done = model.transition_members(obs, actions, members)
            if (reward_fn is None and predicted_reward is None) or (learned_termination and p_done is None):
                raise ValueError(
                    "model: expected an ensemble predicting the reward (for reward_fn=None) and the "
                    "termination (for learned_termination=True), got one whose transition_members gives None"
                )
        else:
            nxt = model.step_members(obs, actions, members)
        nxt = np.asarray(nxt, dtype=np.float64).reshape(obs.shape)
        with np.errstate(invalid="ignore", over="ignore"):  # a diverged row is cut just below
            if reward_fn is None:
                rewards = np.asarray(predicted_reward, dtype=np.float64).reshape(len(obs))
            else:
                rewards = known_reward(reward_fn, obs, actions, nxt)
            ok = np.isfinite(nxt).all(1) & np.isfinite(rewards)
            ok &= (nxt >= lower).all(1) & (nxt <= upper).all(1)
        diverged += int((~ok).sum())
        # Termination is only asked of valid rows (a diverged next observation is never shown).
        done = np.zeros(len(obs), dtype=bool)
        if learned_termination:
            done[ok] = np.asarray(p_done, dtype=np.float64).reshape(len(obs))[ok] > 0.5
        else:
            done[ok] = known_termination(termination_fn, obs[ok], actions[ok], nxt[ok])
        parts.append((obs[ok], actions[ok], rewards[ok], nxt[ok], done[ok]))
        alive = ok & ~done
        obs = nxt[alive]
    if parts:
        cat = [np.concatenate([p[i] for p in parts]) for i in range(5)]
    else:  # no starts: empty arrays of the right widths
        n, m = obs.shape[1], int(getattr(model, "action_dim", 0))
        cat = [np.zeros((0, n)), np.zeros((0, m)), np.zeros(0), np.zeros((0, n)), np.zeros(0, dtype=bool)]
    return ModelRollouts(*cat, started=len(starts), diverged=diverged)


class DynaPG(BatchLearner):
    """Dyna / MBPO: an off-policy inner learner trained on real and branched model transitions.

    Args:
        inner: the learner trained on the mixture: a :class:`SAC` (MBPO's; see
            :func:`default_inner_learner`), :class:`DDPG` or :class:`TD3`. Its ``gradient_steps``
            is the number of updates per real step, its ``learning_starts`` the uniformly random
            real steps, its ``num_envs`` and ``train_freq`` must equal the config's ``num_envs``
            and ``steps_per_update``. DynaPG takes it over: its replay buffer becomes a
            :class:`MixedReplay`.
        reward_fn: the known reward ``(obs [B, n], action [B, m], next_obs [B, n]) -> [B]`` (numpy),
            e.g. :func:`mbpg.learners.pets.pendulum_observation_reward`; or None to learn it with
            the dynamics (the ensemble's reward head).
        termination_fn: the known termination ``(obs, action, next_obs) -> [B]`` bool; None for
            never (Pendulum-v1), or for the learned one with ``learn_termination``.
        learn_termination: learn ``P(terminated | obs, action)`` with the dynamics (the
            ensemble's Bernoulli head, trained on the real ``terminated`` flags) and end model
            branches where it exceeds 0.5; needs ``termination_fn=None``.
        model: the ensemble (default: an :class:`EnsembleModel` built from the config, with the
            reward and termination heads the two options above ask for); anything with its
            ``fit``, ``step_members``, ``ensemble_size``, ``fitted``, ``state_dict`` and
            ``load_state_dict`` (and ``transition_members`` with the heads, to learn the reward
            or the termination).
        config: :class:`DynaPGConfig`.

    On-policy learners (PPO, A2C, TRPO, the likelihood-ratio family) are refused: their updates
    take whole on-policy batches with the collecting policy's log-probabilities, which a replay
    mixture of real and model rows cannot supply. Train them inside a model with
    :class:`mbpg.models.ModelEnv` instead.
    """

    name = "DynaPG"
    config_class = DynaPGConfig

    def __init__(
        self,
        inner: SAC | DDPG,
        *,
        reward_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], Any] | None,
        termination_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], Any] | None = None,
        learn_termination: bool = False,
        model: Any = None,
        config: DynaPGConfig | None = None,
    ) -> None:
        config = self.checked_config(config)
        check_seed(config)  # before the seed makes any generator
        if not isinstance(inner, (SAC, DDPG)):
            raise TypeError(
                f"inner: DynaPG trains an off-policy replay learner, SAC, DDPG or TD3 (mbpg.learners), "
                f"got {type(inner).__name__}; on-policy learners (PPO, A2C, TRPO, REINFORCE) need whole "
                "on-policy batches with the collecting policy's log-probabilities: train them inside a "
                "learned model with mbpg.models.ModelEnv instead"
            )
        if inner.config.num_envs != config.num_envs or inner.config.train_freq != config.steps_per_update:
            raise ValueError(
                f"inner: expected num_envs={config.num_envs} and train_freq={config.steps_per_update} "
                f"(DynaPGConfig.num_envs, steps_per_update), got num_envs={inner.config.num_envs} and "
                f"train_freq={inner.config.train_freq}"
            )
        if inner.total_steps or inner.iteration:
            raise ValueError(f"inner: expected a fresh learner, got one at step {inner.total_steps}")
        obs_space = inner.policy.observation_space
        if len(obs_space.shape) != 1:
            raise TypeError(f"inner: expected a 1-d Box observation space, got {obs_space!r}")
        check_reward_fn(reward_fn)
        if termination_fn is not None and not callable(termination_fn):
            raise TypeError(f"termination_fn: expected None or a function, got {termination_fn!r}")
        if not isinstance(learn_termination, bool):
            raise TypeError(f"learn_termination: expected a bool, got {learn_termination!r}")
        if learn_termination and termination_fn is not None:
            raise ValueError(
                "learn_termination: expected False when termination_fn is given (a known termination), "
                "got True"
            )
        n, m = obs_space.shape[0], len(inner.low)
        if model is None:
            model = ensemble_from_config(
                config, n, m, predict_reward=reward_fn is None, predict_termination=learn_termination
            )
        else:
            for attribute in (
                "fit",
                "step_members",
                "ensemble_size",
                "fitted",
                "state_dict",
                "load_state_dict",
            ):
                if not hasattr(model, attribute):
                    raise TypeError(f"model: expected an ensemble with `{attribute}` (as EnsembleModel)")
            check_learned_heads(model, reward=reward_fn is None, termination=learn_termination)
        self.inner = inner
        self.model = model
        self.reward_fn, self.termination_fn = reward_fn, termination_fn
        self.learn_termination = learn_termination
        self.model_buffer = ReplayBuffer(config.model_buffer_size, obs_space.shape, m)
        inner.buffer = MixedReplay(inner.buffer, self.model_buffer, config.real_ratio)
        self.rng = np.random.default_rng(config.seed + 3)
        self.generator = torch.Generator().manual_seed(config.seed + 4)  # SAC's actions in the model
        self.fit_count = 0
        self.steps_since_fit = 0
        self.diverged_total = 0
        self.lower = np.full(n, -config.state_bound)
        self.upper = np.full(n, config.state_bound)
        self._data: Transitions | None = None
        super().__init__(inner.policy, config)

    @property
    def transitions(self) -> Transitions | None:
        """Every real transition seen so far (None before the first update)."""
        return self._data

    def _rollout_action(self, obs: np.ndarray) -> np.ndarray:
        inner = self.inner
        if isinstance(inner, SAC):  # MBPO: the current stochastic policy, squashed into the box
            return inner.policy.act(obs, generator=self.generator).astype(np.float64).reshape(len(obs), -1)
        noise = self.config.rollout_noise
        noise = inner.config.noise_std if noise is None else noise
        action = np.asarray(inner.policy.act(obs), dtype=np.float64).reshape(len(obs), -1)
        if noise > 0:
            action = action + self.rng.normal(size=action.shape) * noise * (inner.high - inner.low) / 2
        return np.clip(action, inner.low, inner.high)

    def _sync_inner(self) -> None:
        # The inner learner's warm-up (random actions, learning_starts) reads its own counters.
        self.inner.total_steps, self.inner.iteration = self.total_steps, self.iteration

    def collect(self, sampler: Any) -> Batch:
        self._sync_inner()
        return sampler.sample(self.inner.explorer, steps=self.config.batch_steps)

    def _fit(self) -> dict[str, float]:
        cfg, data = self.config, self._data
        figures = refit_ensemble(self, data)
        self.steps_since_fit = 0
        both = np.concatenate([data.states, data.next_states])
        lo, hi = both.min(0), both.max(0)
        lower, upper = np.full_like(lo, -cfg.state_bound), np.full_like(hi, cfg.state_bound)
        if cfg.range_multiple is not None:
            width = hi - lo
            lower = np.maximum(lower, lo - cfg.range_multiple * width)
            upper = np.minimum(upper, hi + cfg.range_multiple * width)
        self.lower, self.upper = lower, upper
        return figures

    def update(self, batch: Batch) -> dict[str, float]:
        cfg, inner = self.config, self.inner
        self._sync_inner()
        self._data = concat_transitions(self._data, Transitions.from_batch(batch))
        self.steps_since_fit += batch.num_steps
        out: dict[str, float] = {}
        num_holdout = int(len(self._data) * cfg.holdout_fraction)
        if self.steps_since_fit >= cfg.model_train_freq and num_holdout >= 2:
            out.update(self._fit())
        learning = self.total_steps + batch.num_steps >= inner.config.learning_starts
        diverged = 0
        start = time.perf_counter()
        if bool(self.model.fitted) and learning:
            rows = self.rng.integers(0, len(self._data), size=cfg.rollouts_per_step * batch.num_steps)
            roll = branched_rollouts(
                self.model,
                self._data.states[rows],
                self._rollout_action,
                length=cfg.rollout_length,
                reward_fn=self.reward_fn,
                termination_fn=self.termination_fn,
                lower=self.lower,
                upper=self.upper,
                rng=self.rng,
                learned_termination=self.learn_termination,
            )
            self.model_buffer.add(roll.obs, roll.actions, roll.rewards, roll.next_obs, roll.terminated)
            diverged = roll.diverged
            out["model_rollout_transitions"] = float(len(roll.rewards))
        rollout_time = time.perf_counter() - start
        self.diverged_total += diverged
        start = time.perf_counter()
        out.update(inner.update(batch))
        inner_time = time.perf_counter() - start
        inner.iteration += 1
        inner.total_steps += batch.num_steps
        inner.total_episodes += batch.num_episodes
        out.update(
            {
                "model_diverged": float(diverged),
                "model_diverged_total": float(self.diverged_total),
                "model_buffer_size": float(self.model_buffer.size),
                "rollout_time": rollout_time,
                "inner_update_time": inner_time,
                "transitions": float(len(self._data)),
            }
        )
        return out

    def extra_state(self) -> dict[str, Any]:
        gen = getattr(self.model, "_sample_generator", None)
        inner = self.inner
        return {
            "inner": inner.extra_state(),  # its buffer entry holds the real and the model buffers
            "inner_counters": [inner.iteration, inner.total_steps, inner.total_episodes],
            "inner_config": config_state(inner.config),
            "model": self.model.state_dict(),
            # The members' Gaussian draws, so a resumed run rolls out alike.
            "model_sample_generator": None if gen is None else gen.get_state(),
            "transitions": transitions_state(self._data),
            "rng": numpy_generator_state(self.rng),
            "fit_count": self.fit_count,
            "steps_since_fit": self.steps_since_fit,
            "diverged_total": self.diverged_total,
            "bounds": torch.from_numpy(np.stack([self.lower, self.upper])),
        }

    def load_extra_state(self, state: dict[str, Any]) -> None:
        inner, cfg = self.inner, self.config
        # Everything comes from the file, the inner learner's configuration too; buffers of another
        # capacity are rebuilt before they are filled.
        inner.config = self.restored_config(inner.config, state["inner_config"], name="inner")
        real = inner.buffer.real
        if real.capacity != min(inner.config.buffer_size, 10_000_000):
            real = ReplayBuffer(
                min(inner.config.buffer_size, 10_000_000), real.obs.shape[1:], real.actions.shape[1]
            )
        if self.model_buffer.capacity != cfg.model_buffer_size:
            self.model_buffer = ReplayBuffer(
                cfg.model_buffer_size, self.model_buffer.obs.shape[1:], self.model_buffer.actions.shape[1]
            )
        inner.buffer = MixedReplay(real, self.model_buffer, cfg.real_ratio)
        inner.load_extra_state(state["inner"])
        inner.iteration, inner.total_steps, inner.total_episodes = (int(c) for c in state["inner_counters"])
        self.model.load_state_dict(state["model"])
        gen = getattr(self.model, "_sample_generator", None)
        if gen is not None and state["model_sample_generator"] is not None:
            gen.set_state(state["model_sample_generator"])
        self._data = transitions_from_state(state["transitions"])
        restore_numpy_generator(self.rng, state["rng"])
        self.fit_count = int(state["fit_count"])
        self.steps_since_fit = int(state["steps_since_fit"])
        self.diverged_total = int(state["diverged_total"])
        bounds = state["bounds"].numpy()
        self.lower, self.upper = bounds[0].copy(), bounds[1].copy()
