"""Finite-horizon LQR: time-varying gains by the backward Riccati recursion (Anderson & Moore,
*Optimal Control: Linear Quadratic Methods*, Sec. 2.4)::

    P_H = Q_f,
    K_t = gamma (R_t + gamma B_t' P_{t+1} B_t)^{-1} B_t' P_{t+1} A_t,
    P_t = Q_t + K_t' R_t K_t + gamma (A_t - B_t K_t)' P_{t+1} (A_t - B_t K_t).

Shapes: ``A_t [n, n]``, ``B_t [n, m]``, ``Q_t [n, n]``, ``R_t [m, m]``, ``K [H, m, n]``, ``P [H + 1, n, n]``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
from gymnasium import spaces

from mbpg import lq
from mbpg.results import PlanResult
from mbpg.validation import check_discount
from planners._state_feedback import _check_horizon, _psd, _StateFeedback, _vector
from planners.lqr import LQRResult, _set_point

# -- finite-horizon, time-varying LQR -----------------------------------------------------------


def _sequence(value: Any, horizon: int | None, *, name: str) -> tuple[list, int | None]:
    """A constant matrix or a ``[H, ...]`` stack of them, as a list (one or H entries)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 3:
        if horizon is not None and arr.shape[0] != horizon:
            raise ValueError(f"{name}: expected {horizon} matrices (the horizon), got shape {arr.shape}")
        return list(arr), arr.shape[0]
    if arr.ndim > 3:
        raise ValueError(f"{name}: expected a matrix or a [horizon, ...] stack, got shape {arr.shape}")
    return [arr], horizon


PAST_HORIZON = ("raise", "restart")


class FiniteHorizonLQR(_StateFeedback):
    """Finite-horizon LQR: time-varying gains ``K_t`` by the backward Riccati recursion.

    Minimises ``sum_{t<H} gamma^t (dx_t' Q_t dx_t + du_t' R_t du_t) + gamma^H dx_H' Q_f dx_H``
    subject to ``x_{t+1} = A_t x_t + B_t u_t`` (see the module docstring), with
    ``dx = x - x_ref``, ``du = u - u_ref``.

    Args:
        A: the state matrix ``[n, n]``, constant, or an ``[H, n, n]`` stack (time-varying); the
            horizon is the stacks' length, or ``horizon`` when all of ``A``, ``B``, ``Q``, ``R`` are
            constant.
        B: the input matrix ``[n, m]`` or an ``[H, n, m]`` stack.
        Q: the state cost ``[n, n]`` or an ``[H, n, n]`` stack.
        R: the action cost ``[m, m]`` or an ``[H, m, m]`` stack.
        horizon: ``H``, the number of controlled steps.
        Q_final: terminal cost ``Q_f [n, n]``; zeros when None, which matches an environment
            truncated after ``H`` rewards (the last gain is then zero). Pass the infinite-horizon
            ``P`` to approximate the stationary LQR.
        discount: ``gamma`` in ``(0, 1]``.
        x_ref: a constant set point ``[n]``, with ``u_ref`` an equilibrium of every
            ``(A_t, B_t)`` (checked).
        u_ref: the input ``[m]`` that holds ``x_ref``.
        past_horizon: what :meth:`act` does once ``H`` actions have been taken since
            :meth:`reset`: ``"raise"`` (``RuntimeError``) or ``"restart"`` (the time index wraps to
            0, for back-to-back episodes of length ``H`` from an evaluator that does not call
            ``reset``).
        observation_space: as for :class:`LQR`.
        action_space: as for :class:`LQR`.
        clip: as for :class:`LQR`.

    The policy has an internal time index ``t`` (:attr:`time`), 0 after :meth:`reset`, advanced
    by one on every :meth:`act` call; a batch of observations is taken to be at the same ``t``.
    """

    def __init__(
        self,
        A: Any,
        B: Any,
        Q: Any,
        R: Any,
        *,
        horizon: int | None = None,
        Q_final: Any = None,
        discount: float = 1.0,
        x_ref: Any = None,
        u_ref: Any = None,
        past_horizon: str = "raise",
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
        clip: bool = False,
    ) -> None:
        if horizon is not None:
            horizon = _check_horizon(horizon)
        As, horizon = _sequence(A, horizon, name="A")
        Bs, horizon = _sequence(B, horizon, name="B")
        Qs, horizon = _sequence(Q, horizon, name="Q")
        Rs, horizon = _sequence(R, horizon, name="R")
        if horizon is None:
            raise ValueError("horizon: expected a positive integer when A, B, Q and R are all constant")
        if past_horizon not in PAST_HORIZON:
            raise ValueError(f"past_horizon: expected one of {list(PAST_HORIZON)}, got {past_horizon!r}")
        self.past_horizon = past_horizon
        self.horizon = horizon
        self.discount = gamma = check_discount(discount)
        checked = []
        for t in range(horizon):
            at_t = [seq[t] if len(seq) > 1 else seq[0] for seq in (As, Bs, Qs, Rs)]
            try:
                checked.append(lq.check_system(*at_t))
            except ValueError as error:
                raise ValueError(f"at time step {t}: {error}") from error
        self.A = np.stack([c[0] for c in checked])
        self.B = np.stack([c[1] for c in checked])
        self.Q = np.stack([c[2] for c in checked])
        self.R = np.stack([c[3] for c in checked])
        n, m = self.B.shape[1:]
        if Q_final is None:
            Q_final = np.zeros((n, n))
        self.Q_final = _psd(Q_final, n, name="Q_final")
        self.x_ref, self.u_ref = _vector(x_ref, n, name="x_ref"), None
        for t in range(horizon):
            try:
                _, u_t = _set_point(self.A[t], self.B[t], self.x_ref, u_ref, continuous=False, tol=1e-8)
            except ValueError as error:
                raise ValueError(f"at time step {t}: {error}") from error
            if self.u_ref is not None and not np.allclose(u_t, self.u_ref, rtol=0, atol=1e-8):
                raise ValueError(
                    f"u_ref: x_ref needs a different u_ref at time step {t} ({u_t!r}) than before "
                    f"({self.u_ref!r}); a constant set point must be held by a constant input"
                )
            self.u_ref = u_t if u_ref is None else _vector(u_ref, m, name="u_ref")
        self.result = self._recursion(gamma)
        self.time = 0
        self._init_io(
            n, m, model=None, observation_space=observation_space, action_space=action_space, clip=clip
        )

    def _recursion(self, gamma: float) -> LQRResult:
        H, n, m = self.horizon, self.A.shape[1], self.B.shape[2]
        K = np.zeros((H, m, n))
        P = np.zeros((H + 1, n, n))
        P[H] = self.Q_final
        for t in reversed(range(H)):
            A, B, Q, R, P_next = self.A[t], self.B[t], self.Q[t], self.R[t], P[t + 1]
            K[t] = np.linalg.solve(R + gamma * B.T @ P_next @ B, gamma * B.T @ P_next @ A)
            closed = A - B @ K[t]
            # Joseph-like form: a sum of symmetric PSD terms, symmetric and PSD in floating point.
            P_t = Q + K[t].T @ R @ K[t] + gamma * closed.T @ P_next @ closed
            P[t] = 0.5 * (P_t + P_t.T)
        poles = np.stack([np.linalg.eigvals(self.A[t] - self.B[t] @ K[t]) for t in range(H)])
        return LQRResult(K=K, P=P, closed_loop_poles=poles, discount=gamma, continuous=False)

    @property
    def K(self) -> np.ndarray:
        return self.result.K

    @property
    def P(self) -> np.ndarray:
        return self.result.P

    def __repr__(self) -> str:
        return (
            f"FiniteHorizonLQR(state_dim={self.state_dim}, action_dim={self.action_dim}, "
            f"horizon={self.horizon}, time={self.time})"
        )

    def reset(self) -> None:
        """Back to the first time step."""
        self.time = 0

    def _current_time(self) -> int:
        if self.time < self.horizon:
            return self.time
        if self.past_horizon == "restart":
            self.time = 0
            return 0
        raise RuntimeError(
            f"FiniteHorizonLQR: all {self.horizon} steps of the horizon have been taken; call reset() "
            f"(or construct with past_horizon='restart')"
        )

    def act(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """``u_ref - K_t (x - x_ref)`` at the current time ``t``, which then advances by one.

        Deterministic; ``deterministic`` is accepted for the Policy contract.
        """
        x, batched = self._states(obs)
        t = self._current_time()
        u = self.u_ref - (x - self.x_ref) @ self.K[t].T
        self.time = t + 1
        return self._output(u, batched)

    def plan(self, obs: Any) -> PlanResult:
        """The rest of the horizon from the current time ``t`` (not advanced):
        ``actions [H - t, m]``, ``states [H - t + 1, n]`` by ``(A_s, B_s)``, ``cost`` the optimal
        cost-to-go ``dx' P_t dx`` (including the terminal cost)."""
        start = time.perf_counter()
        x = self._single_state(obs)
        t0 = self._current_time()
        states, actions = [x], []
        for t in range(t0, self.horizon):
            u = self._output(self.u_ref - self.K[t] @ (x - self.x_ref), True)[0].astype(np.float64)
            x = self.A[t] @ x + self.B[t] @ u
            actions.append(u)
            states.append(x)
        return PlanResult(
            actions=np.stack(actions),
            states=np.stack(states),
            cost=self.result.cost_to_go(states[0] - self.x_ref, time=t0),
            success=True,
            status="riccati recursion",
            solve_time=time.perf_counter() - start,
        )
