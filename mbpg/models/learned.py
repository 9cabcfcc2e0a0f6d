"""Learned dynamics models: least-squares linear regression and (re-exported) the MLP ensemble.

* :class:`LinearRegressionModel` — ``x' = A x + B u + c`` by ridge least squares (system
  identification, e.g. for LQR on a learned model). ``predict`` returns the ordinary-least-squares
  predictive variance ``sigma_j^2 (1 + phi' (Phi' Phi + lambda I)^-1 phi)`` per state dimension.
* :class:`~mbpg.models.ensemble.EnsembleModel` — the probabilistic ensemble of PETS (Chua et al.
  2018) and MBPO (Janner et al. 2019), defined in :mod:`mbpg.models.ensemble`.

Both fit on :class:`~mbpg.models.transitions.Transitions` and return
:class:`~mbpg.models.transitions.FitMetrics`. ``holdout_normalized_mse`` is on state *differences*:
``mean_j E[(d_hat_j - d_j)^2] / Var(d_j)`` over the holdout, i.e. ``1 - R^2`` of the one-step change
(the next state is close to the state, so its MSE over the next-state variance would look good for
any model that predicts ``x' = x``).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import torch

from mbpg.checkpoint import load_checkpoint, save_checkpoint
from mbpg.models.ensemble import EnsembleLinear, EnsembleModel
from mbpg.models.linear import check_pair, unbatch
from mbpg.models.transitions import (
    FitMetrics,
    Transitions,
    _calibration,
    _check_kind,
    _normalized_mse,
    _split,
)

__all__ = ["EnsembleLinear", "EnsembleModel", "FitMetrics", "LinearRegressionModel", "Transitions"]


class LinearRegressionModel:
    """``x' = A x + B u + c`` fitted by ridge least squares (the intercept is not penalised).

    Args:
        ridge: ``lambda >= 0`` added to the Gram matrix for ``A`` and ``B`` (0 is plain least
            squares, solved by ``lstsq``, so rank-deficient data still gives the minimum-norm fit).
    """

    def __init__(self, *, ridge: float = 1e-6) -> None:
        if (
            isinstance(ridge, bool)
            or not isinstance(ridge, (int, float))
            or not (ridge >= 0 and math.isfinite(ridge))
        ):
            raise ValueError(f"ridge: expected a non-negative finite number, got {ridge!r}")
        self.ridge = float(ridge)
        self.state_dim: int | None = None
        self.action_dim: int | None = None
        self.A: np.ndarray | None = None
        self.B: np.ndarray | None = None
        self.c: np.ndarray | None = None
        self.residual_var: np.ndarray | None = None
        self.gram_inv: np.ndarray | None = None

    def __repr__(self) -> str:
        return (
            f"LinearRegressionModel(ridge={self.ridge}, state_dim={self.state_dim}, "
            f"action_dim={self.action_dim})"
        )

    def _require_fitted(self) -> None:
        if self.A is None:
            raise RuntimeError("LinearRegressionModel: not fitted; call fit(transitions) first")

    def fit(self, transitions: Transitions, *, holdout_fraction: float = 0.0, seed: int = 0) -> FitMetrics:
        """Fit on ``transitions`` (a random ``holdout_fraction`` of them held out for the metrics)."""
        if not isinstance(transitions, Transitions):
            raise TypeError(f"transitions: expected Transitions, got {type(transitions).__name__}")
        n, m = transitions.state_dim, transitions.action_dim
        train_idx, hold_idx = _split(len(transitions), holdout_fraction, seed, allow_zero=True)
        train = transitions.subset(train_idx)
        num, p = len(train), n + m + 1
        if num < p:
            # Fewer samples than parameters: only the ridge would pin the fit down; say so.
            if self.ridge == 0:
                raise ValueError(
                    f"transitions: expected at least {p} training samples for ridge=0, got {num}"
                )
        phi = np.hstack([train.states, train.actions, np.ones((num, 1))])
        penalty = np.full(p, self.ridge)
        penalty[-1] = 0.0
        # Augmented least squares [Phi; sqrt(lambda) I] theta = [Y; 0]: better conditioned than
        # solving the normal equations.
        design = np.vstack([phi, np.diag(np.sqrt(penalty))[penalty > 0]])
        target = np.vstack([train.next_states, np.zeros((int((penalty > 0).sum()), n))])
        theta, *_ = np.linalg.lstsq(design, target, rcond=None)  # [p, n]
        self.state_dim, self.action_dim = n, m
        self.A, self.B, self.c = theta[:n].T.copy(), theta[n : n + m].T.copy(), theta[-1].copy()
        self.gram_inv = np.linalg.pinv(phi.T @ phi + np.diag(penalty))
        resid = train.next_states - phi @ theta
        dof = max(num - p, 1)
        self.residual_var = (resid**2).sum(0) / dof
        train_loss = float((resid**2).mean())
        holdout_loss = mse = calib = float("nan")
        if len(hold_idx):
            hold = transitions.subset(hold_idx)
            mean, var = self.predict(hold.states, hold.actions)
            holdout_loss = float(((hold.next_states - mean) ** 2).mean())
            mse = _normalized_mse(mean - hold.states, hold.next_states - hold.states)
            calib = _calibration(mean, var, hold.next_states)
        return FitMetrics(train_loss, holdout_loss, mse, 1, calib, False)

    def step(self, state: Any, action: Any) -> Any:
        """``A x + B u + c``: numpy in, float64 numpy out; torch in, torch out (differentiable)."""
        self._require_fitted()
        x, u, batched = check_pair(state, action, self.state_dim, self.action_dim)
        if isinstance(x, torch.Tensor):
            A, B, c = (torch.as_tensor(v, dtype=x.dtype, device=x.device) for v in (self.A, self.B, self.c))
            return unbatch(x @ A.T + u.to(x.dtype) @ B.T + c, batched)
        return unbatch(x @ self.A.T + u @ self.B.T + self.c, batched)

    def torch_step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Differentiable :meth:`step` on torch tensors."""
        if not isinstance(state, torch.Tensor):
            raise TypeError(f"state: expected a torch.Tensor, got {type(state).__name__}")
        return self.step(state, action)

    def predict(self, state: Any, action: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(mean [B, n], var [B, n])``, numpy: the OLS predictive variance, residual noise plus
        parameter uncertainty, so it grows away from the data."""
        self._require_fitted()
        x, u, batched = check_pair(np.asarray(state), np.asarray(action), self.state_dim, self.action_dim)
        phi = np.hstack([x, u, np.ones((x.shape[0], 1))])
        mean = phi @ np.vstack([self.A.T, self.B.T, self.c[None]])
        leverage = np.einsum("bi,ij,bj->b", phi, self.gram_inv, phi)
        var = self.residual_var[None, :] * (1.0 + leverage[:, None])
        return unbatch(mean, batched), unbatch(var, batched)

    def linearize(self, state: Any, action: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` — the same at every state and action (which are shape-checked)."""
        self._require_fitted()
        check_pair(np.asarray(state), np.asarray(action), self.state_dim, self.action_dim)
        return self.A.copy(), self.B.copy()

    def save(self, path: str | Path) -> Path:
        """Write the fitted model with :func:`mbpg.checkpoint.save_checkpoint`."""
        self._require_fitted()
        state = {"kind": "LinearRegressionModel", "ridge": self.ridge}
        for name in ("A", "B", "c", "residual_var", "gram_inv"):
            state[name] = torch.from_numpy(getattr(self, name).copy())
        return save_checkpoint(path, state)

    @classmethod
    def load(cls, path: str | Path) -> LinearRegressionModel:
        """A model read by :func:`mbpg.checkpoint.load_checkpoint` (``CheckpointError`` if bad)."""
        state = load_checkpoint(path)
        _check_kind(Path(path), state, "LinearRegressionModel")
        model = cls(ridge=state["ridge"])
        for name in ("A", "B", "c", "residual_var", "gram_inv"):
            setattr(model, name, state[name].numpy().astype(np.float64))
        model.state_dim, model.action_dim = model.B.shape
        return model
