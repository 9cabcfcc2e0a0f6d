"""The data and the report of a model fit: :class:`Transitions` and :class:`FitMetrics`.

Shared by the learned models of :mod:`mbpg.models.learned` and :mod:`mbpg.models.ensemble`, with
the train/holdout split and the holdout metrics they report.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mbpg.checkpoint import CheckpointError

__all__ = ["FitMetrics", "Transitions"]

# Standard deviations below this are taken as 1 in normalisation (a constant input dimension).
_MIN_STD = 1e-12


def _as_2d(value: Any, *, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr.reshape(-1, 1)
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected shape [N, dim], got shape {arr.shape}")
    return arr


@dataclass(frozen=True)
class Transitions:
    """A set of one-step transitions ``(s, a, s')`` (and optionally ``r`` and the termination flag), float64.

    Attributes:
        states: ``[N, n]``.
        actions: ``[N, m]`` (a 1-d ``[N]`` is taken as ``[N, 1]``).
        next_states: ``[N, n]``.
        rewards: ``[N]`` or None.
        terminated: ``[N]`` bool (whether ``s'`` is terminal, gymnasium's ``terminated``) or None.
    """

    states: np.ndarray
    actions: np.ndarray
    next_states: np.ndarray
    rewards: np.ndarray | None = None
    terminated: np.ndarray | None = None

    def __post_init__(self) -> None:
        states = _as_2d(self.states, name="states")
        actions = _as_2d(self.actions, name="actions")
        next_states = _as_2d(self.next_states, name="next_states")
        n = states.shape[0]
        if actions.shape[0] != n:
            raise ValueError(f"actions: expected {n} rows (as states), got shape {actions.shape}")
        if next_states.shape != states.shape:
            raise ValueError(
                f"next_states: expected shape {states.shape} (as states), got {next_states.shape}"
            )
        rewards = self.rewards
        if rewards is not None:
            rewards = np.asarray(rewards, dtype=np.float64)
            if rewards.shape != (n,):
                raise ValueError(f"rewards: expected shape ({n},), got {rewards.shape}")
        terminated = self.terminated
        if terminated is not None:
            raw = np.asarray(terminated)
            if raw.shape != (n,):
                raise ValueError(f"terminated: expected shape ({n},), got {raw.shape}")
            if raw.dtype != bool and not np.isin(raw, (0, 1)).all():
                raise ValueError(f"terminated: expected booleans (or 0/1), got values {np.unique(raw)[:5]}")
            terminated = raw.astype(bool)
        for name, arr in (
            ("states", states),
            ("actions", actions),
            ("next_states", next_states),
            ("rewards", rewards),
        ):
            if arr is not None and not np.isfinite(arr).all():
                bad = int((~np.isfinite(arr)).reshape(len(arr), -1).any(-1).sum())
                raise ValueError(
                    f"{name}: expected finite values, got NaN or inf in {bad} of {len(arr)} rows"
                )
        object.__setattr__(self, "states", states)
        object.__setattr__(self, "actions", actions)
        object.__setattr__(self, "next_states", next_states)
        object.__setattr__(self, "rewards", rewards)
        object.__setattr__(self, "terminated", terminated)

    def __len__(self) -> int:
        return self.states.shape[0]

    @property
    def state_dim(self) -> int:
        return self.states.shape[1]

    @property
    def action_dim(self) -> int:
        return self.actions.shape[1]

    def subset(self, index: np.ndarray) -> Transitions:
        """The transitions at ``index`` (integer indices or a boolean mask)."""
        return Transitions(
            self.states[index],
            self.actions[index],
            self.next_states[index],
            None if self.rewards is None else self.rewards[index],
            None if self.terminated is None else self.terminated[index],
        )

    @classmethod
    def from_batch(cls, batch: Any) -> Transitions:
        """The valid steps of a :class:`mbpg.rollout.Batch`, observations as states (flattened).

        ``next_obs`` is the true next observation also at episode ends, so every valid step is a
        real transition; ``rewards`` and ``terminated`` come along (a truncated step is not
        terminated). Discrete actions (indices) become a column ``[N, 1]``.
        """
        valid = np.asarray(batch.valid, dtype=bool)
        m = int(valid.sum())
        return cls(
            np.asarray(batch.obs)[valid].reshape(m, -1),
            np.asarray(batch.actions)[valid].reshape(m, -1),
            np.asarray(batch.next_obs)[valid].reshape(m, -1),
            np.asarray(batch.rewards)[valid],
            np.asarray(batch.terminated, dtype=bool)[valid],
        )


@dataclass(frozen=True)
class FitMetrics:
    """What a fit reports.

    Attributes:
        train_loss: training loss at the end (mean squared residual for least squares; Gaussian
            NLL per dimension of ``[x' - x]`` or, with the reward head, ``[x' - x, r]``, averaged
            over members, for the ensemble), in normalised units.
        holdout_loss: the same loss on the holdout set (NaN without a holdout).
        holdout_normalized_mse: ``1 - R^2`` of the predicted state change on the holdout, averaged
            over state dimensions (NaN without a holdout); 0 is perfect, 1 predicts the mean change.
        epochs: passes over the training data (1 for least squares).
        calibration: fraction of holdout residuals ``|x'_j - mean_j|`` within 2 predicted standard
            deviations (0.954 for a calibrated Gaussian); NaN without a holdout.
        stopped_early: whether holdout-based early stopping ended training before ``epochs``.
        holdout_reward_normalized_mse: ``1 - R^2`` of the predicted mean reward on the holdout
            (:class:`EnsembleModel` with ``predict_reward=True``; NaN otherwise).
        holdout_termination_accuracy: share of holdout transitions whose termination flag the
            mean predicted probability classifies right at 0.5 (``predict_termination=True``;
            NaN otherwise).
        holdout_termination_balanced_accuracy: the mean of the accuracies on terminal and on
            non-terminal holdout transitions (the accuracy where the holdout has one class only;
            NaN without the termination head): termination is rare, so the plain accuracy of
            "never terminates" is high.
    """

    train_loss: float
    holdout_loss: float
    holdout_normalized_mse: float
    epochs: int
    calibration: float
    stopped_early: bool
    holdout_reward_normalized_mse: float = float("nan")
    holdout_termination_accuracy: float = float("nan")
    holdout_termination_balanced_accuracy: float = float("nan")


def _split(
    num: int, holdout_fraction: float, seed: int, *, allow_zero: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Random train/holdout indices; at least 2 samples on each side (a variance needs 2)."""
    if isinstance(holdout_fraction, bool) or not (
        isinstance(holdout_fraction, (int, float)) and 0.0 <= holdout_fraction < 1.0
    ):
        raise ValueError(f"holdout_fraction: expected a number in [0, 1), got {holdout_fraction!r}")
    if holdout_fraction == 0.0 and not allow_zero:
        raise ValueError(
            "holdout_fraction: expected a number in (0, 1), got 0 (early stopping needs a holdout)"
        )

    def holdout_size(total: int) -> int:
        return int(total * holdout_fraction)

    num_holdout = holdout_size(num)
    if holdout_fraction > 0 and (num_holdout < 2 or num - num_holdout < 2):
        first = max(4, int(2 / holdout_fraction) - 1)  # the answer is within a few of 2 / fraction
        need = next(k for k in range(first, 2**62) if holdout_size(k) >= 2 and k - holdout_size(k) >= 2)
        raise ValueError(
            f"transitions: expected at least {need} samples for holdout_fraction={holdout_fraction} "
            f"(2 in the holdout and 2 for training), got {num}"
        )
    perm = np.random.default_rng(seed).permutation(num)
    return perm[num_holdout:], perm[:num_holdout]


def _normalized_mse(pred_delta: np.ndarray, true_delta: np.ndarray) -> float:
    var = true_delta.var(0)
    var = np.where(var < _MIN_STD**2, 1.0, var)
    return float((((pred_delta - true_delta) ** 2).mean(0) / var).mean())


def _calibration(mean: np.ndarray, var: np.ndarray, target: np.ndarray) -> float:
    return float((np.abs(target - mean) <= 2.0 * np.sqrt(var)).mean())


def _check_kind(path: Path, state: dict[str, Any], kind: str) -> None:
    if not isinstance(state, dict) or state.get("kind") != kind:
        found = state.get("kind") if isinstance(state, dict) else type(state).__name__
        raise CheckpointError(f"{path}: expected a {kind} checkpoint, got {found!r}")
