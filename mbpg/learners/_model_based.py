"""Pieces the model-based learners share (PETS, DynaPG, BackpropThroughModel): the ensemble built
from their configuration and refitted on the growing set of real transitions, that set's
checkpoint form, and the check of a known reward function's output.

Kept as small pure functions so each learner file still holds its own algorithm.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from mbpg.learners.base import check_finite
from mbpg.models.learned import EnsembleModel, Transitions

_FIELDS = ("states", "actions", "next_states", "rewards")


def ensemble_from_config(config: Any, state_dim: int, action_dim: int) -> EnsembleModel:
    """The probabilistic ensemble a model-based learner's config describes (its ``ensemble_size``,
    ``hidden_sizes``, ``model_learning_rate``, ``model_batch_size``, ``sample_members`` if it has
    one (else the model's default, the members' means), and ``seed``)."""
    return EnsembleModel(
        state_dim,
        action_dim,
        ensemble_size=config.ensemble_size,
        hidden_sizes=config.hidden_sizes,
        learning_rate=config.model_learning_rate,
        batch_size=config.model_batch_size,
        sample_members=getattr(config, "sample_members", False),  # EnsembleModel's own default
        seed=config.seed,
    )


def enough_for_holdout(data: Transitions, holdout_fraction: float) -> bool:
    """Whether ``data`` splits into at least two holdout and two training transitions."""
    num_holdout = int(len(data) * holdout_fraction)
    return num_holdout >= 2 and len(data) - num_holdout >= 2


def refit_ensemble(learner: Any, data: Transitions) -> dict[str, float]:
    """Refit ``learner.model`` on ``data`` (warm start, holdout early stopping; the fit's seed is
    ``seed + 1000 * fit_count``), refuse a non-finite holdout loss naming the learner and its
    iteration, count the fit, and return the figures worth logging."""
    cfg = learner.config
    start = time.perf_counter()
    metrics = learner.model.fit(
        data,
        epochs=cfg.fit_epochs,
        holdout_fraction=cfg.holdout_fraction,
        seed=cfg.seed + 1000 * learner.fit_count,
    )
    # EnsembleModel.fit restores the model before raising on a non-finite loss; this guards the
    # reported figures too.
    check_finite(learner.name, learner.iteration, model_holdout_loss=metrics.holdout_loss)
    learner.fit_count += 1
    return {
        "model_holdout_mse": metrics.holdout_normalised_mse,
        "model_holdout_nll": metrics.holdout_loss,
        "model_train_nll": metrics.train_loss,
        "model_calibration": metrics.calibration,
        "model_epochs": float(metrics.epochs),
        "fit_time": time.perf_counter() - start,
    }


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
