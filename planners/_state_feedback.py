"""Shared plumbing of the LQR-family planners (:mod:`planners.lqr`, :mod:`planners.finite_horizon_lqr`,
:mod:`planners.ilqr`): argument checks and the observation -> state -> action path.

Shapes: states ``[B, n]``, actions ``[B, m]``; one observation ``[obs_dim]`` or a batch ``[B, obs_dim]``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces

from mbpg.spaces import check_observation
from mbpg.validation import check_symmetric


def _vector(value: Any, dim: int, *, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1) if value is not None else np.zeros(dim)
    if arr.shape != (dim,):
        raise ValueError(f"{name}: expected {dim} numbers, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got {arr!r}")
    return arr


def _psd(value: Any, n: int, *, name: str) -> np.ndarray:
    return check_symmetric(value, name=name, shape=(n, n), definite=False)


def _check_horizon(horizon: Any, *, name: str = "horizon") -> int:
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"{name}: expected a positive integer, got {horizon!r}")
    return int(horizon)


# -- shared policy plumbing ---------------------------------------------------------------------


def _box(dim: int, space: spaces.Space | None, *, name: str) -> spaces.Box:
    if space is None:
        return spaces.Box(-np.inf, np.inf, (dim,), np.float64)
    if not isinstance(space, spaces.Box) or int(np.prod(space.shape)) != dim:
        raise ValueError(f"{name}: expected a gymnasium.spaces.Box with {dim} elements, got {space!r}")
    return space


class _StateFeedback:
    """Observations -> states -> actions, for the LQR-family policies (needs ``self._states``)."""

    observation_space: spaces.Box
    action_space: spaces.Box
    clip: bool

    def _init_io(
        self,
        n: int,
        m: int,
        *,
        model: Any,
        observation_space: spaces.Space | None,
        action_space: spaces.Space | None,
        clip: bool,
    ) -> None:
        self.state_dim, self.action_dim = n, m
        self._state_from_obs = getattr(model, "state_from_obs", None) if model is not None else None
        if observation_space is None and callable(getattr(model, "observe", None)):
            obs_dim = int(np.asarray(model.observe(np.zeros(n))).size)
            observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float64)
        if not isinstance(observation_space, (spaces.Box, type(None))):
            raise ValueError(f"observation_space: expected a gymnasium.spaces.Box, got {observation_space!r}")
        self.observation_space = (
            observation_space if observation_space is not None else _box(n, None, name="observation_space")
        )
        obs_dim = int(np.prod(self.observation_space.shape))
        if self._state_from_obs is None and obs_dim != n:
            raise ValueError(
                f"observation_space: has {obs_dim} elements but the state has {n}, and the model has no "
                f"state_from_obs to convert one into the other"
            )
        self.action_space = _box(m, action_space, name="action_space")
        self.clip = bool(clip)

    def _states(self, obs: Any) -> tuple[np.ndarray, bool]:
        """Observations (one or a batch) as float64 states ``[B, n]`` and whether batched."""
        arr, batched = check_observation(self.observation_space, obs)
        arr = np.asarray(arr, dtype=np.float64).reshape(-1, int(np.prod(self.observation_space.shape)))
        if self._state_from_obs is not None:
            arr = np.asarray(self._state_from_obs(arr), dtype=np.float64).reshape(-1, self.state_dim)
        return arr, batched

    def _output(self, u: np.ndarray, batched: bool) -> np.ndarray:
        if self.clip:
            u = np.clip(u, self.action_space.low.reshape(-1), self.action_space.high.reshape(-1))
        out = u.astype(self.action_space.dtype, copy=False).reshape((-1, *self.action_space.shape))
        return out if batched else out[0]

    def _single_state(self, obs: Any) -> np.ndarray:
        x, batched = self._states(obs)
        if batched:
            raise ValueError(
                f"obs: plan() takes one observation of shape {self.observation_space.shape}, got a batch "
                f"of {x.shape[0]}"
            )
        return x[0]
