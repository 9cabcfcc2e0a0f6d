"""Named entries for comparisons: ``factory(env, seed) -> Learner | Policy`` with sensible defaults.

The command line (``mbpg compare --entries ...``) and the demos pick entries from :data:`ENTRIES` by
name. Every factory is a module-level function, so the process runner can pickle it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class RandomPolicy:
    """Uniformly random actions from the action space, drawn from its own seeded generator."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, *, seed: int) -> None:
        self.observation_space = observation_space
        self.action_space = action_space
        self._seed = seed
        self.reset()

    def reset(self) -> None:
        self.action_space.seed(self._seed)

    def act(self, obs: Any, *, deterministic: bool = False) -> np.ndarray:
        obs = np.asarray(obs)
        single = obs.shape == self.observation_space.shape
        n = 1 if single else obs.shape[0]
        space = self.action_space
        if isinstance(space, spaces.Box) and not np.all(np.isfinite(space.low) & np.isfinite(space.high)):
            raise ValueError(f"action_space: a random policy needs finite bounds, got {space}")
        acts = np.stack([np.asarray(space.sample()) for _ in range(n)])
        return acts[0] if single else acts


def random_policy(env: gym.Env, seed: int) -> RandomPolicy:
    return RandomPolicy(env.observation_space, env.action_space, seed=seed)


def lqr_optimal(env: gym.Env, seed: int) -> Any:
    """The Riccati-optimal state feedback of a linear-quadratic environment (a fixed policy)."""
    from mbpg.policies import LinearFeedbackPolicy

    base = env.unwrapped
    if not hasattr(base, "riccati"):
        raise TypeError(f"lqr_optimal: needs a linear-quadratic environment with riccati(), got {base!r}")
    K, _ = base.riccati()
    return LinearFeedbackPolicy(env.observation_space, env.action_space, feedback_gain=K)


def _default_policy(env: gym.Env) -> Any:
    """A linear policy for small problems: linear-Gaussian for Box actions, softmax for Discrete."""
    from mbpg.policies import LinearGaussianPolicy, SoftmaxPolicy

    if isinstance(env.action_space, spaces.Discrete):
        return SoftmaxPolicy(env.observation_space, env.action_space)
    return LinearGaussianPolicy(env.observation_space, env.action_space, std=1.0)


def _discount(env: gym.Env) -> float:
    return float(getattr(env.unwrapped, "discount", 0.99))


def gpomdp(env: gym.Env, seed: int) -> Any:
    """GPOMDP with the optimal baseline and Adam on a linear policy."""
    from mbpg.learners.likelihood_ratio import GPOMDP, LikelihoodRatioConfig

    cfg = LikelihoodRatioConfig(learning_rate=0.05, optimizer="adam", discount=_discount(env), seed=seed)
    return GPOMDP(_default_policy(env), cfg)


def reinforce(env: gym.Env, seed: int) -> Any:
    """REINFORCE with the optimal baseline and Adam on a linear policy."""
    from mbpg.learners.likelihood_ratio import LikelihoodRatioConfig, Reinforce

    cfg = LikelihoodRatioConfig(learning_rate=0.05, optimizer="adam", discount=_discount(env), seed=seed)
    return Reinforce(_default_policy(env), cfg)


ENTRIES: dict[str, Callable[[gym.Env, int], Any]] = {
    "random": random_policy,
    "lqr": lqr_optimal,
    "gpomdp": gpomdp,
    "reinforce": reinforce,
}


def get(name: str) -> Callable[[gym.Env, int], Any]:
    """The factory called ``name``; an unknown name raises listing the known ones."""
    try:
        return ENTRIES[name]
    except KeyError:
        raise ValueError(f"entry: expected one of {sorted(ENTRIES)}, got {name!r}") from None
