"""Search models for :class:`planners.MCTS` from single-agent dynamics models (the search model
protocol is in :mod:`planners.mcts`): :class:`DiscreteModelSearch` (a list of candidate action
vectors) and :class:`ContinuousModelSearch` (a Box of actions, for progressive widening).

Shapes: states ``[n]``; the model's batched ``step`` sees ``[1, n]`` and ``[1, m]``.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from gymnasium import spaces

from planners._config import finite_number, positive_int

__all__ = ["ContinuousModelSearch", "DiscreteModelSearch"]


class DiscreteModelSearch:
    """A single-agent :class:`~mbpg.interfaces.DynamicsModel` with a finite set of actions, as an
    MCTS search model.

    Args:
        model: ``state_dim``, ``action_dim``, batched numpy ``step``; ``reward(state, action,
            next_state)`` unless ``reward`` is given.
        actions: ``[A, action_dim]`` candidate action vectors (action ``i`` is ``actions[i]``), or
            an integer ``A`` for the actions ``[[0], [1], ..., [A - 1]]``.
        discount: the discount of returns.
        divergence_threshold: ``|next_state|`` beyond which a transition counts as diverged.
        observation_space: the Policy's observation space (default a Box ``[state_dim]``).
    """

    def __init__(
        self,
        model: Any,
        actions: Any,
        *,
        discount: float = 1.0,
        reward: Any = None,
        divergence_threshold: float = 1e6,
        observation_space: spaces.Space | None = None,
    ) -> None:
        self.model = model
        self.state_dim, self.action_dim = int(model.state_dim), int(model.action_dim)
        if isinstance(actions, (int, np.integer)) and not isinstance(actions, bool):
            actions = np.arange(positive_int(actions, name="actions"), dtype=np.float64)[:, None]
        acts = np.asarray(actions, dtype=np.float64)
        if acts.ndim != 2 or acts.shape[1] != self.action_dim or len(acts) == 0:
            raise ValueError(
                f"actions: expected [A, {self.action_dim}] action vectors, got shape {acts.shape}"
            )
        self.action_vectors = acts
        self.num_actions = len(acts)
        self._legal = list(range(self.num_actions))
        self.discount = finite_number(discount, name="discount", low=0.0, high=1.0)
        self.reward = _model_reward(model, reward)
        self.divergence_threshold = finite_number(
            divergence_threshold, name="divergence_threshold", low=0.0, open_low=True
        )
        self.observation_space = observation_space or spaces.Box(
            -np.inf, np.inf, (self.state_dim,), np.float64
        )
        self.action_space = spaces.Discrete(self.num_actions)

    def legal_actions(self, state: Any) -> list[int]:
        return self._legal

    def step(self, state: np.ndarray, action: int) -> tuple[np.ndarray, float, bool]:
        return _model_step(self, state, self.action_vectors[action])

    def observation(self, state: np.ndarray) -> np.ndarray:
        observe = getattr(self.model, "observe", None)
        return np.asarray(observe(state) if callable(observe) else state)

    def state_from_obs(self, obs: Any) -> np.ndarray:
        return _state_from_obs(self, obs)

    def state_vector(self, state: np.ndarray) -> np.ndarray:
        return state


class ContinuousModelSearch:
    """A single-agent DynamicsModel with Box actions, as an MCTS search model (progressive widening).

    Args are those of :class:`DiscreteModelSearch` except ``action_space``: the Box that widening
    samples from (uniformly, unless ``MCTS(widening_policy=)`` is given); it must be bounded.
    """

    def __init__(
        self,
        model: Any,
        action_space: spaces.Box,
        *,
        discount: float = 1.0,
        reward: Any = None,
        divergence_threshold: float = 1e6,
        observation_space: spaces.Space | None = None,
    ) -> None:
        self.model = model
        self.state_dim, self.action_dim = int(model.state_dim), int(model.action_dim)
        if not isinstance(action_space, spaces.Box) or action_space.shape != (self.action_dim,):
            raise ValueError(
                f"action_space: expected a Box of shape ({self.action_dim},), got {action_space!r}"
            )
        if not action_space.is_bounded():
            raise ValueError(f"action_space: expected finite bounds to sample from, got {action_space!r}")
        self.action_space = action_space
        self._low = action_space.low.astype(np.float64)
        self._high = action_space.high.astype(np.float64)
        self.discount = finite_number(discount, name="discount", low=0.0, high=1.0)
        self.reward = _model_reward(model, reward)
        self.divergence_threshold = finite_number(
            divergence_threshold, name="divergence_threshold", low=0.0, open_low=True
        )
        self.observation_space = observation_space or spaces.Box(
            -np.inf, np.inf, (self.state_dim,), np.float64
        )

    def sample_action(self, state: Any, rng: np.random.Generator) -> np.ndarray:
        return rng.uniform(self._low, self._high)

    def clip_action(self, action: np.ndarray) -> np.ndarray:
        return np.clip(np.asarray(action, dtype=np.float64).reshape(self.action_dim), self._low, self._high)

    def step(self, state: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
        return _model_step(self, state, action)

    observation = DiscreteModelSearch.observation
    state_from_obs = DiscreteModelSearch.state_from_obs
    state_vector = DiscreteModelSearch.state_vector


def _model_reward(model: Any, reward: Any) -> Any:
    if reward is None:
        reward = getattr(model, "reward", None)
        if not callable(reward):
            raise TypeError(
                f"reward: the model {type(model).__name__} has no reward(state, action, next_state); "
                f"pass reward="
            )
    elif not callable(reward):
        raise TypeError(f"reward: expected a function (state, action, next_state) -> [B], got {reward!r}")
    return reward


def _model_step(adapter: Any, state: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, float, bool]:
    x, u = state[None], np.asarray(action, dtype=np.float64)[None]
    with np.errstate(over="ignore", invalid="ignore"):  # divergence is reported just below
        nxt = np.asarray(adapter.model.step(x, u), dtype=np.float64)[0]
        r = float(np.asarray(adapter.reward(x, u, nxt[None]), dtype=np.float64).reshape(-1)[0])
    if not (np.isfinite(nxt).all() and (np.abs(nxt) <= adapter.divergence_threshold).all()):
        r = math.nan
    return nxt, r, False


def _state_from_obs(adapter: Any, obs: Any) -> np.ndarray:
    from_obs = getattr(adapter.model, "state_from_obs", None)
    o = np.asarray(obs, dtype=np.float64)
    state = np.asarray(from_obs(o) if callable(from_obs) else o, dtype=np.float64)
    if state.shape != (adapter.state_dim,):
        raise ValueError(f"obs: its state has shape {state.shape}, expected ({adapter.state_dim},)")
    return state
