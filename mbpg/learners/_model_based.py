"""Pieces the model-based learners share (PETS, DynaPG): the growing set of real transitions, its
checkpoint form, and the check of a known reward function's output.

Kept as small pure functions so each learner file still holds its own algorithm.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from mbpg.models.learned import Transitions

_FIELDS = ("states", "actions", "next_states", "rewards")


def concat_transitions(old: Transitions | None, new: Transitions) -> Transitions:
    """``old`` followed by ``new`` (``new`` alone when ``old`` is None)."""
    if old is None:
        return new
    return Transitions(
        np.concatenate([old.states, new.states]),
        np.concatenate([old.actions, new.actions]),
        np.concatenate([old.next_states, new.next_states]),
        None if old.rewards is None or new.rewards is None else np.concatenate([old.rewards, new.rewards]),
    )


def transitions_state(data: Transitions | None) -> dict[str, torch.Tensor]:
    """``data`` as checkpoint-safe tensors (an empty dict for None)."""
    if data is None:
        return {}
    out = {k: torch.from_numpy(np.ascontiguousarray(getattr(data, k))) for k in _FIELDS[:3]}
    if data.rewards is not None:
        out["rewards"] = torch.from_numpy(np.ascontiguousarray(data.rewards))
    return out


def transitions_from_state(stored: dict[str, torch.Tensor]) -> Transitions | None:
    """Inverse of :func:`transitions_state`."""
    if not stored:
        return None
    rewards = stored.get("rewards")
    return Transitions(
        stored["states"].numpy(),
        stored["actions"].numpy(),
        stored["next_states"].numpy(),
        None if rewards is None else rewards.numpy(),
    )


def known_reward(
    reward_fn: Callable[[np.ndarray, np.ndarray], Any], obs: np.ndarray, action: np.ndarray
) -> np.ndarray:
    """``reward_fn(obs [B, n], action [B, m])`` as float64 ``[B]``; ``ValueError`` on another shape."""
    r = np.asarray(reward_fn(obs, action), dtype=np.float64)
    if r.shape != (obs.shape[0],):
        raise ValueError(
            f"reward_fn: expected rewards of shape ({obs.shape[0]},) for {obs.shape[0]} observations, "
            f"got {r.shape}"
        )
    return r


def known_termination(
    termination_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], Any] | None,
    obs: np.ndarray,
    action: np.ndarray,
    next_obs: np.ndarray,
) -> np.ndarray:
    """``termination_fn(obs, action, next_obs)`` as bool ``[B]`` (all False without one)."""
    if termination_fn is None:
        return np.zeros(obs.shape[0], dtype=bool)
    done = np.asarray(termination_fn(obs, action, next_obs))
    if done.shape != (obs.shape[0],):
        raise ValueError(
            f"termination_fn: expected flags of shape ({obs.shape[0]},) for {obs.shape[0]} observations, "
            f"got {done.shape}"
        )
    return done.astype(bool)
