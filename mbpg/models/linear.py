"""A known linear dynamics model ``x' = A x + B u`` with an optional quadratic reward.

The model of :class:`mbpg.envs.LinearQuadraticEnv` (the LQR benchmark of Peters & Schaal 2008,
"Natural Actor-Critic", Neurocomputing 71). ``step`` predicts the noise-free mean; the process
noise covariance is kept in :attr:`LinearModel.noise_cov` for those who sample.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from mbpg import lq
from mbpg.validation import check_covariance, check_matrix


def as_batch(value: Any, dim: int, *, name: str) -> tuple[Any, bool]:
    """Check ``value`` is ``[dim]`` or ``[B, dim]``; return it as ``[B, dim]`` and whether batched.

    numpy input comes back as float64; torch tensors keep their dtype and autograd graph.
    """
    if isinstance(value, torch.Tensor):
        arr = value
    else:
        arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1 and arr.shape[0] == dim:
        return arr.reshape(1, dim), False
    if arr.ndim == 2 and arr.shape[1] == dim:
        return arr, True
    raise ValueError(f"{name}: expected shape [{dim}] or [batch, {dim}], got shape {tuple(arr.shape)}")


def check_pair(state: Any, action: Any, state_dim: int, action_dim: int) -> tuple[Any, Any, bool]:
    """Validate a state/action pair of the same kind (both numpy or both torch) and batch size."""
    if isinstance(state, torch.Tensor) != isinstance(action, torch.Tensor):
        raise TypeError(
            f"state, action: expected both numpy arrays or both torch tensors, got "
            f"{type(state).__name__} and {type(action).__name__}"
        )
    x, batched = as_batch(state, state_dim, name="state")
    u, action_batched = as_batch(action, action_dim, name="action")
    if batched != action_batched or x.shape[0] != u.shape[0]:
        raise ValueError(
            f"action: expected the same batch layout as state {tuple(x.shape)}, got shape "
            f"{tuple(np.shape(action))}"
        )
    return x, u, batched


def unbatch(value: Any, batched: bool) -> Any:
    return value if batched else value[0]


class LinearModel:
    """``x_{t+1} = A x_t + B u_t`` (mean prediction), numpy or torch, batched.

    Args:
        A: ``[n, n]`` state matrix.
        B: ``[n, m]`` input matrix.
        Q: optional state cost matrix ``[n, n]`` (PSD). When ``Q`` and ``R`` are both given the
            model has the ``reward`` capability ``-(x' Q x + u' R u)`` of the current state and
            action; without them it has no ``reward`` method.
        R: optional action cost matrix ``[m, m]`` (PD).
        noise_cov: optional ``[n, n]`` process-noise covariance (not used by ``step``).
    """

    def __init__(self, A: Any, B: Any, *, Q: Any = None, R: Any = None, noise_cov: Any = None) -> None:
        A = check_matrix(A, name="A")
        self.state_dim = A.shape[0]
        if A.shape != (self.state_dim, self.state_dim):
            raise ValueError(f"A: expected a square matrix, got shape {A.shape}")
        B = check_matrix(B, name="B")
        if B.shape[0] != self.state_dim:
            raise ValueError(f"B: expected {self.state_dim} rows, got shape {B.shape}")
        self.action_dim = B.shape[1]
        self.A, self.B = A, B
        if (Q is None) != (R is None):
            raise ValueError("Q, R: expected both cost matrices or neither, got only one")
        self.Q = self.R = None
        if Q is not None:
            _, _, self.Q, self.R = lq.check_system(A, B, Q, R)
            # Bound only when the costs exist, so capabilities(model) reports `reward` truthfully.
            self.reward = self._quadratic_reward
        self.noise_cov = None
        if noise_cov is not None:
            self.noise_cov = check_covariance(noise_cov, self.state_dim, name="noise_cov")

    def __repr__(self) -> str:
        return f"LinearModel(state_dim={self.state_dim}, action_dim={self.action_dim})"

    def step(self, state: Any, action: Any) -> Any:
        """Next state ``[B, n]`` (or ``[n]``) from ``state [B, n]`` and ``action [B, m]``.

        numpy in, float64 numpy out; torch in, torch out (differentiable).
        """
        x, u, batched = check_pair(state, action, self.state_dim, self.action_dim)
        if isinstance(x, torch.Tensor):
            A = torch.as_tensor(self.A, dtype=x.dtype, device=x.device)
            B = torch.as_tensor(self.B, dtype=x.dtype, device=x.device)
            return unbatch(x @ A.T + u.to(x.dtype) @ B.T, batched)
        return unbatch(x @ self.A.T + u @ self.B.T, batched)

    def torch_step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Differentiable :meth:`step` on torch tensors."""
        return self.step(state, action)

    def _quadratic_reward(self, state: Any, action: Any, next_state: Any = None) -> Any:
        """``-(x' Q x + u' R u)`` of the current state and action: ``[B]`` (or a scalar)."""
        x, u, batched = check_pair(state, action, self.state_dim, self.action_dim)
        if isinstance(x, torch.Tensor):
            Q = torch.as_tensor(self.Q, dtype=x.dtype, device=x.device)
            R = torch.as_tensor(self.R, dtype=x.dtype, device=x.device)
            u = u.to(x.dtype)
            cost = ((x @ Q) * x).sum(-1) + ((u @ R) * u).sum(-1)
        else:
            cost = np.einsum("bi,ij,bj->b", x, self.Q, x) + np.einsum("bi,ij,bj->b", u, self.R, u)
        return unbatch(-cost, batched)

    def linearize(self, state: Any, action: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` — the same at every state and action (which are shape-checked)."""
        check_pair(np.asarray(state), np.asarray(action), self.state_dim, self.action_dim)
        return self.A.copy(), self.B.copy()

    def casadi_step(self, x: Any, u: Any) -> Any:
        """Symbolic next state ``A x + B u`` for casadi columns ``x [n, 1]``, ``u [m, 1]``."""
        import casadi

        return casadi.mtimes(casadi.DM(self.A), x) + casadi.mtimes(casadi.DM(self.B), u)

    def observe(self, state: Any) -> Any:
        """The observation is the state."""
        return state

    def state_from_obs(self, obs: Any) -> Any:
        """The state is the observation."""
        return obs
