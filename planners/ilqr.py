"""Iterative LQR (Li & Todorov 2004) as a receding-horizon planner, with the regularization and
line search of Tassa, Erez & Todorov 2012 ("Synthesis and stabilization of complex behaviors through
online trajectory optimization", IROS, Sec. II.F, eqs. 10-12) and the clamped-control feedback of
Tassa, Mansard & Todorov 2014 ("Control-limited differential dynamic programming", ICRA, Sec. III).

Shapes: states ``[H + 1, n]``, actions ``[H, m]``, gains ``[H, m, n]``; costs are :class:`Cost`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from gymnasium import spaces

from mbpg import lq
from mbpg.results import PlanResult
from mbpg.validation import check_matrix
from planners._config import Configured, check_integers, check_number
from planners._state_feedback import _psd, _StateFeedback, _vector

# -- iterative LQR ------------------------------------------------------------------------------


class Cost(Protocol):
    """A trajectory cost ``sum_{t<H} stage(x_t, u_t) + final(x_H)`` with its derivatives.

    Shapes: ``x [T, n]``, ``u [T, m]``; ``stage -> [T]``; ``stage_derivatives -> (l_x [T, n],
    l_u [T, m], l_xx [T, n, n], l_uu [T, m, m], l_ux [T, m, n])``; ``final(x [n]) -> float``;
    ``final_derivatives(x [n]) -> (V_x [n], V_xx [n, n])``.
    """

    def stage(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def stage_derivatives(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]: ...

    def final(self, x: np.ndarray) -> float: ...

    def final_derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def _wrap(angle: np.ndarray) -> np.ndarray:
    return ((angle + np.pi) % (2 * np.pi)) - np.pi


class QuadraticCost:
    """``dx' Q dx + du' R du`` per stage and ``dx_H' Q_final dx_H`` at the end.

    ``dx = x - x_ref`` with the components in ``periodic`` (angles) wrapped to ``[-pi, pi)`` as
    gymnasium's ``angle_normalize`` does, ``du = u - u_ref``. The derivatives are exact (almost
    everywhere for wrapped components: the wrap is a shift by a multiple of ``2 pi``).

    Args:
        Q: ``[n, n]`` PSD. R: ``[m, m]`` PD. Q_final: ``[n, n]`` PSD (``Q`` when None).
        x_ref: ``[n]`` (zeros). u_ref: ``[m]`` (zeros). periodic: indices of angle components.
    """

    def __init__(
        self,
        Q: Any,
        R: Any,
        *,
        Q_final: Any = None,
        x_ref: Any = None,
        u_ref: Any = None,
        periodic: tuple[int, ...] = (),
    ) -> None:
        Q = check_matrix(Q, name="Q")
        R = check_matrix(R, name="R")
        n, m = Q.shape[0], R.shape[0]
        _, _, self.Q, self.R = lq.check_system(np.zeros((n, n)), np.zeros((n, m)), Q, R)
        Q_final = self.Q if Q_final is None else Q_final
        self.Q_final = _psd(Q_final, n, name="Q_final")
        self.x_ref, self.u_ref = _vector(x_ref, n, name="x_ref"), _vector(u_ref, m, name="u_ref")
        self.periodic = tuple(int(i) for i in periodic)
        if any(not 0 <= i < n for i in self.periodic):
            raise ValueError(f"periodic: expected state indices in [0, {n}), got {periodic!r}")
        self.state_dim, self.action_dim = n, m

    def _dx(self, x: np.ndarray) -> np.ndarray:
        dx = np.asarray(x, dtype=np.float64) - self.x_ref
        if self.periodic:
            dx[..., list(self.periodic)] = _wrap(dx[..., list(self.periodic)])
        return dx

    def stage(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        dx, du = self._dx(x), np.asarray(u, dtype=np.float64) - self.u_ref
        return np.einsum("ti,ij,tj->t", dx, self.Q, dx) + np.einsum("ti,ij,tj->t", du, self.R, du)

    def stage_derivatives(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        T = x.shape[0]
        dx, du = self._dx(x), np.asarray(u, dtype=np.float64) - self.u_ref
        return (
            2.0 * dx @ self.Q,
            2.0 * du @ self.R,
            np.broadcast_to(2.0 * self.Q, (T, *self.Q.shape)),
            np.broadcast_to(2.0 * self.R, (T, *self.R.shape)),
            np.zeros((T, self.action_dim, self.state_dim)),
        )

    def final(self, x: np.ndarray) -> float:
        dx = self._dx(x)
        return float(dx @ self.Q_final @ dx)

    def final_derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return 2.0 * self.Q_final @ self._dx(x), 2.0 * self.Q_final


def pendulum_swing_up_cost(*, final_weight: float = 1.0) -> QuadraticCost:
    """The cost of gymnasium's Pendulum-v1, ``angle_normalize(theta)^2 + 0.1 theta_dot^2 +
    0.001 u^2`` (its negative reward), on the state ``(theta, theta_dot)``; the terminal cost is
    ``final_weight`` times the state part."""
    Q = np.diag([1.0, 0.1])
    return QuadraticCost(Q, [[0.001]], Q_final=float(final_weight) * Q, periodic=(0,))


# Tassa et al.'s step sizes: 1 down to 1e-3 in 11 log-spaced steps.
LINE_SEARCH = tuple(float(a) for a in 10.0 ** np.linspace(0.0, -3.0, 11))


@dataclass(frozen=True)
class ILQRSolution:
    """An iLQR solve: ``states [H + 1, n]``, ``actions [H, m]``, feedback ``gains [H, m, n]``
    (``u = u_t + K_t (x - x_t)`` near the trajectory), ``cost``, ``iterations``, final
    regularisation ``mu``, ``success``, ``status``."""

    states: np.ndarray
    actions: np.ndarray
    gains: np.ndarray
    cost: float
    iterations: int
    mu: float
    success: bool
    status: str


@dataclass(frozen=True)
class ILQRConfig:
    """Tuning of :class:`ILQR`: the horizon, the stopping rule, the Levenberg-Marquardt schedule of
    ``mu`` and the line search (Tassa et al. 2012, Sec. II.F)."""

    horizon: int = 50
    """Planning horizon ``H``."""
    max_iterations: int = 50
    """Iterations per :meth:`ILQR.plan`."""
    tolerance: float = 1e-6
    """Converged when an accepted step lowers the cost by less than ``tolerance * (1 + |J|)``, or
    the predicted decrease is that small."""
    mu_init: float = 1.0
    """Initial regularization ``mu`` (>= 0)."""
    mu_min: float = 1e-6
    """Below this ``mu`` is set to 0."""
    mu_max: float = 1e10
    """Reaching this ends the solve unsuccessfully."""
    mu_factor: float = 2.0
    """``Delta_0`` of the schedule, > 1."""
    line_search: tuple[float, ...] = LINE_SEARCH
    """Step sizes ``alpha`` in (0, 1] tried, largest first."""
    acceptance: float = 1e-4
    """The ratio of actual to predicted decrease a step needs (Tassa's ``z``), in [0, 1)."""

    def __post_init__(self) -> None:
        check_integers(self, "horizon", "max_iterations")
        for name in ("tolerance", "mu_min", "mu_max"):
            check_number(self, name, low=0.0, open_low=True)
        check_number(self, "mu_init", low=0.0)
        check_number(self, "mu_factor", low=1.0, open_low=True)
        check_number(self, "acceptance", low=0.0, high=1.0, open_high=True)
        try:
            alphas = np.asarray(self.line_search, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            alphas = np.zeros(0)
        if alphas.size == 0 or np.any(~np.isfinite(alphas)) or np.any(alphas <= 0) or np.any(alphas > 1):
            raise ValueError(
                f"ILQRConfig.line_search: expected step sizes in (0, 1], got {self.line_search!r}"
            )


class ILQR(Configured, _StateFeedback):
    """Iterative LQR (Li & Todorov 2004; Tassa et al. 2012) as a receding-horizon planner.

    Each :meth:`plan` optimizes the open-loop actions over ``horizon`` steps from the current
    state: linearize the model along the trajectory (``model.linearize``), a backward pass
    computes the feedforward ``k_t`` and feedback ``K_t`` of the local quadratic problem with the
    regularized Hessians (Tassa et al. 2012, eq. 10: ``V_xx + mu I`` inside ``Q_uu``, ``Q_ux``),
    and a forward pass rolls ``u_t + alpha k_t + K_t (x - x_t)`` through the *true* model, backtracking
    ``alpha`` until the cost falls by at least ``acceptance`` times the predicted decrease.
    ``mu`` follows the Levenberg-Marquardt schedule of Tassa et al. 2012 (Sec. II.F): raised by a
    growing factor when ``Q_uu`` is not positive definite or no step is accepted, lowered after
    an accepted step. Controls are clamped to ``[action_low, action_high]``; a control at its bound
    that the step pushes outward gets no feedforward or feedback (Tassa et al. 2014, Sec. III).
    The line search rolls all ``alpha`` at once as one batch through ``model.step``.

    Args:
        model: a model with batched ``step`` and ``linearize``; observations go through its
            ``state_from_obs`` when it has one.
        cost: a :class:`Cost` (e.g. :class:`QuadraticCost`, :func:`pendulum_swing_up_cost`).
        config: :class:`ILQRConfig` (None: its defaults).
        action_low: lower control bounds ``[m]``; default the model's ``action_low`` where it has
            one, else the lower bounds of ``action_space``, else none.
        action_high: upper control bounds ``[m]``, likewise.
        initial_actions: ``[H, m]`` first guess (zeros when None).
        observation_space: a Box (see :class:`~planners.lqr.LQR`).
        action_space: a Box (see :class:`~planners.lqr.LQR`).

    Warm start: after a plan the solution is shifted by one step (the last action repeated) and
    used as the first guess of the next plan, per row of a batch of observations of the same
    size; :meth:`reset` forgets it. :attr:`last_results` holds the :class:`ILQRSolution` of each
    row of the last :meth:`act`, and ``stats`` counts plans and unsuccessful plans.
    """

    config_class = ILQRConfig

    def __init__(
        self,
        model: Any,
        cost: Cost,
        config: ILQRConfig | None = None,
        *,
        action_low: Any = None,
        action_high: Any = None,
        initial_actions: Any = None,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
    ) -> None:
        config = self.checked_config(config)
        for capability in ("step", "linearize"):
            if not callable(getattr(model, capability, None)):
                raise TypeError(f"model: expected a model with {capability}(state, action), got {model!r}")
        for capability in ("stage", "stage_derivatives", "final", "final_derivatives"):
            if not callable(getattr(cost, capability, None)):
                raise TypeError(f"cost: expected a Cost with {capability}(...), got {cost!r}")
        self.config = config
        self.model, self.cost = model, cost
        n, m = int(model.state_dim), int(model.action_dim)
        self.horizon, self.max_iterations = int(config.horizon), int(config.max_iterations)
        self.line_search = np.sort(np.asarray(config.line_search, dtype=np.float64).reshape(-1))[::-1]
        self.tolerance, self.acceptance = float(config.tolerance), float(config.acceptance)
        self.mu_init, self.mu_min = float(config.mu_init), float(config.mu_min)
        self.mu_max, self.mu_factor = float(config.mu_max), float(config.mu_factor)
        self._init_io(
            n, m, model=model, observation_space=observation_space, action_space=action_space, clip=False
        )
        space_low, space_high = self.action_space.low.reshape(-1), self.action_space.high.reshape(-1)
        low = getattr(model, "action_low", space_low) if action_low is None else action_low
        high = getattr(model, "action_high", space_high) if action_high is None else action_high
        self.action_low = np.broadcast_to(np.asarray(low, dtype=np.float64), (m,)).copy()
        self.action_high = np.broadcast_to(np.asarray(high, dtype=np.float64), (m,)).copy()
        if np.any(np.isnan(self.action_low)) or np.any(self.action_low >= self.action_high):
            raise ValueError(
                f"action_low, action_high: expected low < high, got {self.action_low!r} and "
                f"{self.action_high!r}"
            )
        if initial_actions is None:
            self.initial_actions = np.zeros((self.horizon, m))
        else:
            self.initial_actions = np.asarray(initial_actions, dtype=np.float64)
            if self.initial_actions.shape != (self.horizon, m) or not np.all(
                np.isfinite(self.initial_actions)
            ):
                raise ValueError(
                    f"initial_actions: expected finite values of shape ({self.horizon}, {m}), got "
                    f"{np.shape(initial_actions)}"
                )
        self._warm: np.ndarray | None = None  # [B, H, m]
        self.last_results: tuple[ILQRSolution, ...] = ()
        self.stats = {"plans": 0, "unsuccessful": 0}

    def __repr__(self) -> str:
        return f"ILQR(model={self.model!r}, horizon={self.horizon}, max_iterations={self.max_iterations})"

    def reset(self) -> None:
        """Forget the warm start."""
        self._warm = None

    # -- the algorithm ----------------------------------------------------------------------------

    def _rollouts(self, x0: np.ndarray, nominal: tuple | None, us: np.ndarray, k=None, K=None):
        """Roll ``u_t + alpha k_t + K_t (x - x_t)`` for every alpha (or ``us`` open loop) at once.

        Returns ``states [A, H + 1, n]``, ``actions [A, H, m]``, ``costs [A]`` (inf where a rollout
        left the finite numbers).
        """
        alphas = self.line_search if nominal is not None else np.ones(1)
        count, H = alphas.size, self.horizon
        X = np.empty((count, H + 1, self.state_dim))
        U = np.empty((count, H, self.action_dim))
        X[:, 0] = x0
        with np.errstate(all="ignore"):
            for t in range(H):
                u = np.broadcast_to(us[t], (count, self.action_dim)).copy()
                if nominal is not None:
                    u = u + alphas[:, None] * k[t] + (X[:, t] - nominal[0][t]) @ K[t].T
                U[:, t] = np.clip(u, self.action_low, self.action_high)
                X[:, t + 1] = self.model.step(X[:, t], U[:, t])
            costs = self.cost.stage(X[:, :-1].reshape(-1, self.state_dim), U.reshape(-1, self.action_dim))
            costs = costs.reshape(count, H).sum(axis=1)
            costs = costs + np.array([self.cost.final(X[i, -1]) for i in range(count)])
        finite = np.isfinite(costs) & np.all(np.isfinite(X), axis=(1, 2))
        return X, U, np.where(finite, costs, np.inf)

    def _backward(self, xs, us, derivatives, mu):
        """Gains ``k [H, m]``, ``K [H, m, n]`` and the predicted decrease terms, or None when a
        regularised ``Q_uu`` is not positive definite."""
        fx, fu, lx, lu, lxx, luu, lux = derivatives
        H, n, m = self.horizon, self.state_dim, self.action_dim
        Vx, Vxx = self.cost.final_derivatives(xs[-1])
        k, K = np.zeros((H, m)), np.zeros((H, m, n))
        dV0 = dV1 = 0.0
        at_low, at_high = us <= self.action_low, us >= self.action_high
        maybe_clamped = np.any(at_low | at_high, axis=1)
        for t in reversed(range(H)):
            A, B = fx[t], fu[t]
            At, Bt = A.T, B.T
            VA, VB = Vxx @ A, Vxx @ B
            Qx = lx[t] + At @ Vx
            Qu = lu[t] + Bt @ Vx
            Qxx = lxx[t] + At @ VA
            Quu = luu[t] + Bt @ VB
            Qux = lux[t] + Bt @ VA
            # Tassa et al. 2012, eq. 10: regularise the state-cost Hessian, V_xx + mu I, which keeps
            # the new trajectory close to the old one in state (not control) space.
            Quu_reg = Quu + mu * (Bt @ B)
            Qux_reg = Qux + mu * (Bt @ A) if mu else Qux
            Quu_reg = 0.5 * (Quu_reg + Quu_reg.T)
            try:
                np.linalg.cholesky(Quu_reg)  # the positive-definiteness test of the step
            except np.linalg.LinAlgError:
                return None
            solved = -np.linalg.solve(Quu_reg, np.column_stack([Qu, Qux_reg]))
            k_t, K_t = solved[:, 0], solved[:, 1:]
            if maybe_clamped[t]:
                # Controls at a bound that the step pushes further out are clamped: no feedforward
                # and no feedback through them (Tassa et al. 2014, Sec. III.B); re-solve the rest.
                clamped = (at_low[t] & (k_t < 0)) | (at_high[t] & (k_t > 0))
                if clamped.any():
                    free = ~clamped
                    k_t, K_t = np.zeros(m), np.zeros((m, n))
                    if free.any():
                        sub = Quu_reg[np.ix_(free, free)]
                        k_t[free] = -np.linalg.solve(sub, Qu[free])
                        K_t[free] = -np.linalg.solve(sub, Qux_reg[free])
            k[t], K[t] = k_t, K_t
            Quu_k = Quu @ k_t
            dV0 += float(k_t @ Qu)
            dV1 += 0.5 * float(k_t @ Quu_k)
            # Tassa et al. 2012, eq. 11: the value update with the unregularised Q terms.
            KtQux = K_t.T @ Qux
            Vx = Qx + K_t.T @ (Quu_k + Qu) + Qux.T @ k_t
            Vxx = Qxx + K_t.T @ Quu @ K_t + KtQux + KtQux.T
            Vxx = 0.5 * (Vxx + Vxx.T)
        return k, K, np.array([dV0, dV1])

    def _jacobians(self, xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``model.linearize`` along the trajectory as ``[H, n, n]``, ``[H, n, m]``; a model whose
        Jacobians are the same everywhere (:class:`~mbpg.models.LinearModel`) returns one pair."""
        H, n, m = self.horizon, self.state_dim, self.action_dim
        fx, fu = (np.asarray(a, dtype=np.float64) for a in self.model.linearize(xs, us))
        if fx.shape == (n, n) and fu.shape == (n, m):
            return np.broadcast_to(fx, (H, n, n)), np.broadcast_to(fu, (H, n, m))
        if fx.shape != (H, n, n) or fu.shape != (H, n, m):
            raise ValueError(
                f"model.linearize: expected Jacobians of shape ({H}, {n}, {n}) and ({H}, {n}, {m}) for a "
                f"batch of {H}, got {fx.shape} and {fu.shape}"
            )
        return fx, fu

    def _raise_mu(self, mu: float, delta: float) -> tuple[float, float]:
        delta = max(self.mu_factor, delta * self.mu_factor)
        return max(self.mu_min, mu * delta), delta

    def _lower_mu(self, mu: float, delta: float) -> tuple[float, float]:
        delta = min(1.0 / self.mu_factor, delta / self.mu_factor)
        mu = mu * delta
        return (mu if mu > self.mu_min else 0.0), delta

    def optimize(self, x0: Any, initial_actions: Any = None) -> ILQRSolution:
        """Run iLQR from state ``x0 [n]`` (a first guess ``[H, m]``; else :attr:`initial_actions`)."""
        x0 = _vector(x0, self.state_dim, name="x0")
        us = (
            self.initial_actions if initial_actions is None else np.asarray(initial_actions, dtype=np.float64)
        )
        if us.shape != (self.horizon, self.action_dim):
            raise ValueError(
                f"initial_actions: expected shape ({self.horizon}, {self.action_dim}), got {us.shape}"
            )
        X, U, J = self._rollouts(x0, None, np.clip(us, self.action_low, self.action_high))
        if not np.isfinite(J[0]) and initial_actions is not None:
            X, U, J = self._rollouts(x0, None, np.zeros_like(us))  # a diverging warm start: start cold
        if not np.isfinite(J[0]):
            raise FloatingPointError(
                f"ILQR: the rollout of the first guess from x0={x0!r} is not finite (the model diverges)"
            )
        xs, us, cost = X[0], U[0], float(J[0])
        mu, delta = self.mu_init, 1.0
        gains = np.zeros((self.horizon, self.action_dim, self.state_dim))
        status, success, iteration = "max_iterations", False, 0
        derivatives = None
        while iteration < self.max_iterations:
            iteration += 1
            if derivatives is None:
                fx, fu = self._jacobians(xs[:-1], us)
                derivatives = (fx, fu, *self.cost.stage_derivatives(xs[:-1], us))
            backward = self._backward(xs, us, derivatives, mu)
            if backward is None:
                mu, delta = self._raise_mu(mu, delta)
                if mu > self.mu_max:
                    status = f"regularization_limit: Q_uu not positive definite at mu > {self.mu_max:g}"
                    break
                continue
            k, K, dV = backward
            expected = -(self.line_search * dV[0] + self.line_search**2 * dV[1])
            if expected[0] <= self.tolerance * (1.0 + abs(cost)):
                if mu > 0.0:
                    # A regularised step may predict little only because of mu: retry without it.
                    mu, delta = 0.0, 1.0
                    continue
                gains, status, success = K, "converged: predicted decrease below tolerance", True
                break
            X, U, J = self._rollouts(xs[0], (xs, us), us, k, K)
            ratio = np.where(expected > 0, (cost - J) / np.where(expected > 0, expected, 1.0), -np.inf)
            accepted = np.flatnonzero((ratio > self.acceptance) & np.isfinite(J))
            if accepted.size == 0:
                mu, delta = self._raise_mu(mu, delta)
                if mu > self.mu_max:
                    status = f"regularization_limit: no step size lowered the cost at mu > {self.mu_max:g}"
                    break
                continue
            best = accepted[0]  # the largest accepted step
            decrease = cost - float(J[best])
            xs, us, cost, gains = X[best], U[best], float(J[best]), K
            derivatives = None
            mu, delta = self._lower_mu(mu, delta)
            # Only an unregularised step's small decrease means convergence; a damped one may
            # be small only because mu held it back (mu reaches 0 below mu_min, Tassa's schedule).
            if decrease < self.tolerance * (1.0 + abs(cost)) and mu == 0.0:
                status, success = "converged: cost decrease below tolerance", True
                break
        return ILQRSolution(
            states=xs,
            actions=us,
            gains=gains,
            cost=cost,
            iterations=iteration,
            mu=mu,
            success=success,
            status=status,
        )

    def _solve_rows(self, x: np.ndarray) -> list[ILQRSolution]:
        warm = self._warm if self._warm is not None and self._warm.shape[0] == x.shape[0] else None
        solutions = [self.optimize(x[i], None if warm is None else warm[i]) for i in range(x.shape[0])]
        # Receding horizon: the next plan starts from this one shifted by a step.
        self._warm = np.stack([np.concatenate([s.actions[1:], s.actions[-1:]]) for s in solutions])
        self.stats["plans"] += len(solutions)
        self.stats["unsuccessful"] += sum(not s.success for s in solutions)
        self.last_results = tuple(solutions)
        return solutions

    def plan(self, obs: Any) -> PlanResult:
        """Optimise from one observation: ``actions [H, m]``, ``states [H + 1, n]``, ``cost``, and
        ``success``/``status`` of the solve. An unsuccessful solve still returns the lowest-cost
        trajectory found (each iterate is a true rollout of the model, whose cost only falls), and
        says so in ``fallback="best_iterate"``."""
        start = time.perf_counter()
        solution = self._solve_rows(self._single_state(obs)[None])[0]
        return PlanResult(
            actions=solution.actions,
            states=solution.states,
            cost=solution.cost,
            success=solution.success,
            status=f"{solution.status} ({solution.iterations} iterations)",
            fallback="" if solution.success else "best_iterate",
            solve_time=time.perf_counter() - start,
        )

    def act(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """The first planned action for one observation or a batch (one plan per row).

        Deterministic; ``deterministic`` is accepted for the Policy contract.
        """
        x, batched = self._states(obs)
        solutions = self._solve_rows(x)
        return self._output(np.stack([s.actions[0] for s in solutions]), batched)
