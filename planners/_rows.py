"""Plumbing shared by the receding-horizon planners that keep one warm start per batch row
(:class:`~planners.MPC`, :class:`~planners.CEM`, :class:`~planners.MPPI`)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces

from mbpg.results import PlanResult


def observation_state(
    obs: Any, observation_space: spaces.Box, state_from_obs: Callable[[np.ndarray], Any] | None, n: int
) -> np.ndarray:
    """The model state ``[n]`` of one observation (``state_from_obs`` where the model has one)."""
    o = np.asarray(obs, dtype=np.float64)
    if o.shape != observation_space.shape:
        raise ValueError(f"obs: expected shape {observation_space.shape}, got {o.shape}")
    state = np.asarray(state_from_obs(o) if state_from_obs else o, dtype=np.float64)
    if state.shape != (n,):
        raise ValueError(f"obs: its state has shape {state.shape}, expected ({n},)")
    return state


def first_actions_by_row(
    plan: Callable[..., PlanResult],
    state_of: Callable[[Any], np.ndarray],
    obs: Any,
    observation_space: spaces.Box,
    action_dtype: Any,
) -> np.ndarray:
    """The first planned action of one observation (slot 0), or of each row ``i`` of a batch, each
    planned from its own warm start (slot ``i``), as a vector env's ``i``-th environment needs.

    ``plan(state, slot=...)`` solves from a state; ``state_of(obs)`` maps one observation to it.
    """
    o = np.asarray(obs, dtype=np.float64)
    shape = observation_space.shape
    if o.shape == shape:
        return plan(state_of(o), slot=0).actions[0].astype(action_dtype)
    if o.ndim == len(shape) + 1 and o.shape[1:] == shape:
        return np.stack([plan(state_of(row), slot=i).actions[0] for i, row in enumerate(o)]).astype(
            action_dtype
        )
    raise ValueError(f"obs: expected shape {shape} or [batch, *{shape}], got {o.shape}")
