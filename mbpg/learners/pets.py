"""PETS: probabilistic ensembles with trajectory sampling.

Chua, Calandra, McAllister & Levine 2018, "Deep reinforcement learning in a handful of trials using
probabilistic dynamics models", NeurIPS. Algorithm 1: after a few random steps, repeat

1. fit the probabilistic ensemble ``p_theta(s' | s, a)`` on every real transition so far by the
   Gaussian negative log-likelihood (Eq. 1; :class:`mbpg.models.EnsembleModel`);
2. act for ``steps_per_fit`` real steps with MPC: at each step, CEM (Sec. 5) picks the action
   sequence maximising ``sum_{t<H} r(s_t, a_t)`` averaged over particles propagated by the
   ensemble, particle ``p`` by member ``p % E`` for the whole horizon (TS-infinity, Sec. 4.3),
   and the first action is applied (receding horizon).

The reward is either known and given (``reward_fn(obs, action, next_obs) -> [B]``, as in the
paper; the model works on observations, so the reward is a function of observations), or learned
(``reward_fn=None``): the ensemble then predicts ``[x' - x, r]`` as one Gaussian (MBPO, Janner et
al. 2019) and a particle's reward at each step is the one predicted by the member that propagates
it, drawn jointly with its next state when the members are sampled. The planner ignores
termination (the paper's tasks have none). The learner's ``policy`` is the planner on the current
ensemble (uniformly random actions until the ensemble is first fitted), and
``learn(env, total_steps=...)`` counts real environment steps only, so the curve lands on the
same axis as the model-free learners'.

``mbpg`` does not import ``planners`` (the layers depend one way), so the optimiser is
passed in: ``planner=planners.CEM`` (with its ``config_class``, :class:`planners.CEMConfig`), or any
class that takes the same config fields and keywords.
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
    check_reward_fn,
    concat_transitions,
    enough_for_holdout,
    ensemble_from_config,
    known_reward,
    refit_ensemble,
    transitions_from_state,
    transitions_state,
)
from mbpg.learners.base import BatchLearner, check_positive, check_seed
from mbpg.models.learned import Transitions
from mbpg.models.pendulum import pendulum_reward
from mbpg.rollout import Batch

PENDULUM_MAX_TORQUE = 2.0


def pendulum_observation_reward(obs: Any, action: Any, next_obs: Any = None) -> Any:
    """Pendulum-v1's reward from the observation ``(cos th, sin th, th_dot)``: ``[B]``.

    :func:`mbpg.models.pendulum.pendulum_reward` (``-(angle_normalize(th)^2 + 0.1 th_dot^2 +
    0.001 u^2)`` with ``u`` clipped to +-2) of the angle ``th = atan2(sin, cos)``.
    ``obs [B, 3]``, ``action [B, 1]``; ``next_obs [B, 3]`` is taken for the model-based learners'
    ``reward_fn(obs, action, next_obs)`` signature and not used (the reward is of the state before
    the step). numpy in, numpy out; torch in, torch out.
    """
    if isinstance(obs, torch.Tensor):
        u = torch.as_tensor(action, dtype=obs.dtype).reshape(obs.shape[0], -1)[:, 0]
        theta = torch.atan2(obs[:, 1], obs[:, 0])
    else:
        obs = np.asarray(obs, dtype=np.float64)
        u = np.asarray(action, dtype=np.float64).reshape(obs.shape[0], -1)[:, 0]
        theta = np.arctan2(obs[:, 1], obs[:, 0])
    return pendulum_reward(theta, obs[:, 2], u, max_torque=PENDULUM_MAX_TORQUE)


@dataclass(frozen=True)
class PETSConfig:
    """Configuration of :class:`PETS`.

    The CEM defaults are those of the PETS code (400 samples, 40 elites, 5 iterations, smoothing
    0.1, 20 particles); the network is smaller than the paper's.
    """

    initial_steps: int = 200
    """Uniformly random real steps before the first fit (one Pendulum-v1 episode)."""
    steps_per_fit: int = 200
    """Real steps between refits of the ensemble (one Pendulum-v1 episode: refit per episode)."""
    fit_epochs: int = 50
    """Most epochs of each refit (holdout early stopping may end it sooner; weights warm-start)."""
    holdout_fraction: float = 0.1
    """Share of the transitions held out for early stopping and the reported holdout MSE."""
    ensemble_size: int = 5
    """Members of the probabilistic ensemble (the paper: 5)."""
    hidden_sizes: tuple[int, ...] = (200, 200)
    """Hidden layers of each member (the paper: 3-4 layers of 200-500 units; 2 x 200 suffice here)."""
    model_learning_rate: float = 1e-3
    """Adam step size of the ensemble."""
    model_batch_size: int = 64
    """Minibatch per member per gradient step of the ensemble."""
    sample_members: bool = True
    """Propagate particles by draws from each member's Gaussian (PE-TS, the paper's choice) rather
    than by the members' means."""
    horizon: int = 30
    """Planning horizon ``H`` of the MPC."""
    num_samples: int = 400
    """Action sequences CEM samples per iteration."""
    num_elites: int = 40
    """Elites that refit the CEM distribution (at most ``num_samples``)."""
    iterations: int = 5
    """CEM iterations per real step."""
    particles: int = 20
    """Particles per sequence (trajectory sampling over the members; the paper: 20)."""
    smoothing: float = 0.1
    """CEM's ``alpha`` in ``mu <- alpha mu + (1 - alpha) mu_elite``, in [0, 1)."""
    num_envs: int = 1
    """Parallel real environments (the planner keeps one warm start per environment)."""
    seed: int = 0
    """Seeds the environments, the random steps, the ensemble and the planner."""

    def __post_init__(self) -> None:
        check_positive(
            self,
            "initial_steps",
            "steps_per_fit",
            "fit_epochs",
            "ensemble_size",
            "model_batch_size",
            "horizon",
            "num_samples",
            "num_elites",
            "iterations",
            "particles",
            "num_envs",
            integer=True,
        )
        check_positive(self, "model_learning_rate")
        if not math.isfinite(self.model_learning_rate):
            raise ValueError(
                f"PETSConfig.model_learning_rate: expected a finite value, got {self.model_learning_rate}"
            )
        if not 0.0 < self.holdout_fraction < 1.0:
            raise ValueError(
                f"PETSConfig.holdout_fraction: expected a value in (0, 1), got {self.holdout_fraction!r}"
            )
        if not 0.0 <= self.smoothing < 1.0:
            raise ValueError(f"PETSConfig.smoothing: expected a value in [0, 1), got {self.smoothing!r}")
        if self.num_elites > self.num_samples:
            raise ValueError(
                f"PETSConfig.num_elites: expected at most num_samples={self.num_samples}, "
                f"got {self.num_elites}"
            )
        sizes = tuple(self.hidden_sizes)
        if not sizes or any(
            isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1 for h in sizes
        ):
            raise ValueError(
                "PETSConfig.hidden_sizes: expected a non-empty tuple of positive integers, "
                f"got {self.hidden_sizes!r}"
            )
        object.__setattr__(self, "hidden_sizes", sizes)
        if not isinstance(self.sample_members, bool):
            raise ValueError(f"PETSConfig.sample_members: expected a bool, got {self.sample_members!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"PETSConfig.seed: expected an integer, got {self.seed!r}")


class _LearnedRewardPlanningModel:
    """What the planner rolls out when the reward is learned: ``step_members`` asks the ensemble's
    ``transition_members`` and keeps the members' predicted rewards, which :meth:`reward`, called
    next by the planner with that very next state, returns; so each particle's reward comes from
    the member (and the Gaussian draw) that moved it."""

    def __init__(self, model: Any) -> None:
        self.model = model
        self.state_dim, self.action_dim = model.state_dim, model.action_dim
        self.ensemble_size = model.ensemble_size
        self._last: tuple[np.ndarray, np.ndarray] | None = None

    def step_members(self, state: Any, action: Any, members: Any) -> np.ndarray:
        nxt, reward, _ = self.model.transition_members(state, action, members)
        self._last = (nxt, reward)
        return nxt

    def reward(self, state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> np.ndarray:
        last = self._last
        if last is None or not (next_state is last[0] or np.array_equal(next_state, last[0])):
            raise RuntimeError(
                "PETS: the planner asked for the learned reward of a next state the ensemble did not "
                "just predict (expected step_members, then reward on its result)"
            )
        return last[1]


class PETSPolicy:
    """The PETS learner's policy: uniformly random actions until the ensemble is fitted, then the
    planner on it (its first planned action). With ``explore=True`` (the behaviour policy during
    ``initial_steps``) it acts at random regardless.

    Its ``state_dict`` is the ensemble's: the model is all a planner on it learns.
    """

    def __init__(self, learner: PETS) -> None:
        self.learner = learner
        self.observation_space = learner.observation_space
        self.action_space = learner.action_space
        self.explore = False

    def reset(self) -> None:
        self.learner.planner.reset()

    def act(self, obs: Any, *, deterministic: bool = False) -> np.ndarray:
        lr = self.learner
        if self.explore or not bool(lr.model.fitted):
            o = np.asarray(obs)
            shape = self.action_space.shape
            size = shape if o.shape == self.observation_space.shape else (o.shape[0], *shape)
            return lr.rng.uniform(lr.low, lr.high, size=size).astype(self.action_space.dtype)
        start = time.perf_counter()
        action = lr.planner.act(obs, deterministic=deterministic)
        lr.plan_time += time.perf_counter() - start
        return action

    def state_dict(self) -> dict[str, Any]:
        return self.learner.model.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.learner.model.load_state_dict(state)


class PETS(BatchLearner):
    """PETS (Chua et al. 2018): CEM with trajectory sampling on a probabilistic ensemble.

    Args:
        observation_space: a 1-d ``Box`` (the model's state is the observation).
        action_space: a 1-d ``Box`` with finite bounds.
        reward_fn: the known reward ``reward_fn(obs [B, n], action [B, m], next_obs [B, n]) -> [B]``
            (numpy; for Pendulum-v1 :func:`pendulum_observation_reward`), or None to learn it with
            the dynamics (the ensemble's reward head, ``EnsembleModel(predict_reward=True)``).
        planner: the MPC class, called as ``planner(model, planner.config_class(horizon=,
            num_samples=, num_elites=, iterations=, smoothing=, particles=, seed=), reward=,
            observation_space=, action_space=)``: ``planners.CEM``.
        config: :class:`PETSConfig`.
    """

    name = "PETS"
    config_class = PETSConfig

    def __init__(
        self,
        observation_space: spaces.Box,
        action_space: spaces.Box,
        *,
        reward_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray] | None,
        planner: Callable[..., Any],
        config: PETSConfig | None = None,
    ) -> None:
        config = self.checked_config(config)
        check_seed(config)  # before the seed makes any generator
        if not isinstance(observation_space, spaces.Box) or len(observation_space.shape) != 1:
            raise TypeError(f"observation_space: expected a 1-d Box, got {observation_space!r}")
        if (
            not isinstance(action_space, spaces.Box)
            or len(action_space.shape) != 1
            or not np.all(np.isfinite(action_space.low) & np.isfinite(action_space.high))
        ):
            raise TypeError(
                f"action_space: expected a 1-d Box with finite bounds (CEM samples inside them), got "
                f"{action_space!r}"
            )
        check_reward_fn(reward_fn)
        if not callable(planner) or not callable(getattr(planner, "config_class", None)):
            raise TypeError(
                f"planner: expected a planner class with a config_class, such as planners.CEM, "
                f"got {planner!r}"
            )
        self.observation_space, self.action_space = observation_space, action_space
        self.low = action_space.low.astype(np.float64)
        self.high = action_space.high.astype(np.float64)
        self.reward_fn = reward_fn
        n, m = observation_space.shape[0], action_space.shape[0]
        self.model = ensemble_from_config(config, n, m, predict_reward=reward_fn is None)
        planning_model = self.model if reward_fn is not None else _LearnedRewardPlanningModel(self.model)
        self.planner = planner(
            planning_model,
            planner.config_class(
                horizon=config.horizon,
                num_samples=config.num_samples,
                num_elites=config.num_elites,
                iterations=config.iterations,
                smoothing=config.smoothing,
                particles=config.particles,
                seed=config.seed + 1,
            ),
            reward=self._planning_reward if reward_fn is not None else planning_model.reward,
            observation_space=observation_space,
            action_space=action_space,
        )
        self.rng = np.random.default_rng(config.seed + 2)
        self.plan_time = 0.0
        self.fit_count = 0
        self._data: Transitions | None = None
        super().__init__(PETSPolicy(self), config)

    @property
    def transitions(self) -> Transitions | None:
        """Every real transition seen so far (None before the first update)."""
        return self._data

    @property
    def learned_reward(self) -> bool:
        """Whether the reward is the ensemble's prediction (``reward_fn=None``)."""
        return self.reward_fn is None

    def _planning_reward(self, state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> np.ndarray:
        return known_reward(self.reward_fn, state, action, next_state)

    def collect(self, sampler: Any) -> Batch:
        cfg = self.config
        random_left = cfg.initial_steps - self.total_steps
        self._policy.explore = random_left > 0
        steps = min(cfg.steps_per_fit, random_left) if random_left > 0 else cfg.steps_per_fit
        self.plan_time = 0.0
        try:
            return sampler.sample(self._policy, steps=steps)
        finally:
            self._policy.explore = False

    def update(self, batch: Batch) -> dict[str, float]:
        new = Transitions.from_batch(batch)
        plan_time_per_step = self.plan_time / max(batch.num_steps, 1)
        data = concat_transitions(self._data, new)
        if not enough_for_holdout(data, self.config.holdout_fraction):
            # Too few transitions for a holdout yet: keep them and act at random a while longer.
            self._data = data
            return {"transitions": float(len(data)), "plan_time_per_step": plan_time_per_step}
        figures = refit_ensemble(self, data)
        self._data = data
        return {**figures, "plan_time_per_step": plan_time_per_step, "transitions": float(len(data))}

    def extra_state(self) -> dict[str, Any]:
        stored = transitions_state(self._data)
        return {
            "transitions": stored,
            "fit_count": self.fit_count,
            "rng": numpy_generator_state(self.rng),
            "planner_rng": numpy_generator_state(self.planner.rng),
            # The model's generator for the particles' Gaussian draws, so a resumed run plans alike.
            "model_sample_generator": self.model._sample_generator.get_state(),
        }

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self._data = transitions_from_state(state["transitions"])
        self.fit_count = int(state["fit_count"])
        restore_numpy_generator(self.rng, state["rng"])
        restore_numpy_generator(self.planner.rng, state["planner_rng"])
        self.model._sample_generator.set_state(state["model_sample_generator"])
        self.planner.reset()
