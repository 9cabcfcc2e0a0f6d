"""Pieces the model-based learners share (PETS, DynaPG, BackpropThroughModel): the ensemble built
from their configuration and refitted on the growing set of real transitions, that set's
checkpoint form, the check of a known reward function's signature and output, and the choice
between a known and a learned reward.

Every model-based learner takes its reward as ``reward_fn(obs [B, n], action [B, m], next_obs
[B, n]) -> [B]``, the argument order of ``termination_fn`` and of :class:`mbpg.models.ModelEnv`'s
reward (MuJoCo rewards such as HalfCheetah's forward velocity need ``next_obs``), or
``reward_fn=None`` to learn it: the ensemble then predicts ``[x' - x, r]`` as one Gaussian output
(MBPO, Janner et al. 2019; :class:`mbpg.models.EnsembleModel` with ``predict_reward=True``).

Kept as small pure functions so each learner file still holds its own algorithm.
"""

from __future__ import annotations

import inspect
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from mbpg.learners.base import check_finite
from mbpg.models.learned import EnsembleModel, Transitions

_FIELDS = ("states", "actions", "next_states", "rewards", "terminated")

REWARD_SIGNATURE = "reward_fn(obs [B, n], action [B, m], next_obs [B, n]) -> [B]"


def check_reward_fn(reward_fn: Any) -> None:
    """Refuse, naming ``reward_fn``, anything but None (learn the reward) or a function of the three
    positional arguments ``(obs, action, next_obs)``: a two-argument ``(obs, action)`` reward is
    refused here rather than failing deep inside a rollout. Callables whose signature Python cannot
    inspect are accepted."""
    if reward_fn is None:
        return
    if not callable(reward_fn):
        raise TypeError(
            f"reward_fn: expected None (learn the reward) or a function {REWARD_SIGNATURE}, got {reward_fn!r}"
        )
    try:
        signature = inspect.signature(reward_fn)
    except (TypeError, ValueError):  # a builtin or extension callable without a signature
        return
    try:
        signature.bind(None, None, None)
    except TypeError:
        name = getattr(reward_fn, "__qualname__", type(reward_fn).__name__)
        raise TypeError(
            f"reward_fn: expected a function {REWARD_SIGNATURE} taking three positional arguments (or None "
            f"to learn the reward), got {name}{signature}"
        ) from None


def ensemble_from_config(
    config: Any,
    state_dim: int,
    action_dim: int,
    *,
    predict_reward: bool = False,
    predict_termination: bool = False,
) -> EnsembleModel:
    """The probabilistic ensemble a model-based learner's config describes (its ``ensemble_size``,
    ``hidden_sizes``, ``model_learning_rate``, ``model_batch_size``, ``sample_members`` if it has
    one (else the model's default, the members' means), and ``seed``), with the reward and
    termination heads asked for."""
    return EnsembleModel(
        state_dim,
        action_dim,
        ensemble_size=config.ensemble_size,
        hidden_sizes=config.hidden_sizes,
        learning_rate=config.model_learning_rate,
        batch_size=config.model_batch_size,
        sample_members=getattr(config, "sample_members", False),  # EnsembleModel's own default
        predict_reward=predict_reward,
        predict_termination=predict_termination,
        seed=config.seed,
    )


def check_learned_heads(model: Any, *, reward: bool, termination: bool = False) -> None:
    """Refuse, naming ``model``, a given model that cannot predict what the learner is to learn
    (``reward_fn=None`` needs ``predict_reward``; a learned termination ``predict_termination``)
    and so needs ``transition_members``."""
    for needed, option in ((reward, "predict_reward"), (termination, "predict_termination")):
        if needed and not (
            getattr(model, option, False) and callable(getattr(model, "transition_members", None))
        ):
            raise TypeError(
                f"model: expected an ensemble with {option}=True and transition_members (as EnsembleModel("
                f"..., {option}=True)) to learn it, got {model!r}"
            )


def enough_for_holdout(data: Transitions, holdout_fraction: float) -> bool:
    """Whether ``data`` splits into at least two holdout and two training transitions."""
    num_holdout = int(len(data) * holdout_fraction)
    return num_holdout >= 2 and len(data) - num_holdout >= 2


def refit_ensemble(learner: Any, data: Transitions) -> dict[str, float]:
    """Refit ``learner.model`` on ``data`` (warm start, holdout early stopping; the fit's seed is
    ``seed + 1000 * fit_count``), refuse a non-finite holdout loss naming the learner and its
    iteration, count the fit, and return the figures worth logging (the reward and termination
    heads' holdout figures too where the model has them)."""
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
    figures = {
        "model_holdout_mse": metrics.holdout_normalized_mse,
        "model_holdout_nll": metrics.holdout_loss,
        "model_train_nll": metrics.train_loss,
        "model_calibration": metrics.calibration,
        "model_epochs": float(metrics.epochs),
        "fit_time": time.perf_counter() - start,
    }
    if getattr(learner.model, "predict_reward", False):
        figures["model_reward_holdout_mse"] = metrics.holdout_reward_normalized_mse
    if getattr(learner.model, "predict_termination", False):
        figures["model_termination_accuracy"] = metrics.holdout_termination_accuracy
        figures["model_termination_balanced_accuracy"] = metrics.holdout_termination_balanced_accuracy
    return figures


def concat_transitions(old: Transitions | None, new: Transitions) -> Transitions:
    """``old`` followed by ``new`` (``new`` alone when ``old`` is None)."""
    if old is None:
        return new

    def both(name: str) -> np.ndarray | None:
        a, b = getattr(old, name), getattr(new, name)
        return None if a is None or b is None else np.concatenate([a, b])

    return Transitions(*(both(name) for name in _FIELDS))


def transitions_state(data: Transitions | None) -> dict[str, torch.Tensor]:
    """``data`` as checkpoint-safe tensors (an empty dict for None; rewards and termination flags
    where present)."""
    if data is None:
        return {}
    return {
        k: torch.from_numpy(np.ascontiguousarray(getattr(data, k)))
        for k in _FIELDS
        if getattr(data, k) is not None
    }


def transitions_from_state(stored: dict[str, torch.Tensor]) -> Transitions | None:
    """Inverse of :func:`transitions_state`."""
    if not stored:
        return None
    return Transitions(*(None if stored.get(k) is None else stored[k].numpy() for k in _FIELDS))


def known_reward(
    reward_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], Any],
    obs: np.ndarray,
    action: np.ndarray,
    next_obs: np.ndarray,
) -> np.ndarray:
    """``reward_fn(obs [B, n], action [B, m], next_obs [B, n])`` as float64 ``[B]``; ``ValueError``
    on another shape."""
    r = np.asarray(reward_fn(obs, action, next_obs), dtype=np.float64)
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
