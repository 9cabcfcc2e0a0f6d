"""Exact dynamic programming on tabular models: value iteration, policy evaluation, feature expectations.

A :class:`TabularModel` is ``S`` states, ``A`` actions, transitions ``P [S * A, S]`` (a
``scipy.sparse`` matrix, or a dense ``[S, A, S]`` array that is converted; row ``s * A + a`` is the
next-state distribution of action ``a`` in state ``s``), a start distribution ``[S]``, a discount
``gamma < 1`` and optionally state features ``phi [S, K]``.

* :func:`value_iteration` / :class:`ValueIteration` — ``V_{k+1}(s) = max_a r(s, a) + gamma sum_s'
  P(s' | s, a) V_k(s')``, one sparse matrix-vector product per sweep (Bellman 1957; Puterman 1994,
  *Markov Decision Processes*, Sec. 6.3). It stops with the bounds of MacQueen (Puterman Sec. 6.6.3,
  Theorem 6.6.6): with ``d = V_{k+1} - V_k``,

      V_{k+1} + gamma / (1 - gamma) min(d) <= V* <= V_{k+1} + gamma / (1 - gamma) max(d),

  so it returns the midpoint, within ``gamma / (1 - gamma) span(d) / 2`` of ``V*`` everywhere, once
  that is at most ``tolerance``. The span of ``d`` falls faster than ``gamma^k`` when the chain
  mixes, which is what makes 16,384 states at ``gamma = 0.99`` take seconds.
* :func:`policy_evaluation` — ``V_pi = (I - gamma P_pi)^{-1} r_pi`` by one sparse LU solve.
* :func:`discounted_occupancy` and :func:`feature_expectations` — ``d_pi = (I - gamma P_pi')^{-1}
  rho_0`` (the discounted state visitation, summing to ``1 / (1 - gamma)``) and
  ``mu(pi) = E[sum_t gamma^t phi(s_t)] = phi' d_pi`` (Abbeel & Ng 2004, eq. 4), one solve for all
  ``K`` features.
* :func:`sample_trajectories` — vectorised rollouts of a tabular policy, for Monte Carlo estimates.

Policies are a deterministic table ``[S]`` of action indices or a stochastic one ``[S, A]`` of
probabilities; rewards are ``[S]`` (of the state acted in) or ``[S, A]``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from gymnasium import spaces

from mbpg.results import PlanResult
from mbpg.spaces import check_observation


def transition_matrix(
    value: Any, *, num_actions: int | None = None
) -> tuple[scipy.sparse.csr_matrix, int, int]:
    """``(P [S * A, S] csr, S, A)`` from a sparse ``[S * A, S]`` matrix or a dense ``[S, A, S]``,
    checked: finite, non-negative, each row ``(s, a)`` summing to 1 (ValueError naming the row)."""
    if scipy.sparse.issparse(value):
        P = scipy.sparse.csr_matrix(value, dtype=np.float64)
        S = P.shape[1]
        if num_actions is None:
            if S == 0 or P.shape[0] % S:
                raise ValueError(f"transitions: expected a sparse [S * A, S] matrix, got shape {P.shape}")
            num_actions = P.shape[0] // S
        if P.shape[0] != S * num_actions:
            raise ValueError(f"transitions: expected shape ({S * num_actions}, {S}), got {P.shape}")
    else:
        arr = np.asarray(value, dtype=np.float64)
        if arr.ndim != 3 or arr.shape[0] != arr.shape[2]:
            raise ValueError(
                f"transitions: expected a dense [S, A, S] array or a sparse [S * A, S], got {arr.shape}"
            )
        S, num_actions = arr.shape[0], arr.shape[1]
        P = scipy.sparse.csr_matrix(arr.reshape(S * num_actions, S))
    if not np.all(np.isfinite(P.data)) or np.any(P.data < 0):
        raise ValueError("transitions: expected finite non-negative probabilities")
    sums = np.asarray(P.sum(axis=1)).ravel()
    if np.max(np.abs(sums - 1.0), initial=0.0) > 1e-8:
        bad = int(np.argmax(np.abs(sums - 1.0)))
        raise ValueError(
            f"transitions: row {bad} (state {bad // num_actions}, action {bad % num_actions}) sums to "
            f"{sums[bad]:.6g}, expected 1"
        )
    return P, S, int(num_actions)


def _discount(discount: Any) -> float:
    discount = float(discount)
    if not 0.0 <= discount < 1.0:
        raise ValueError(
            f"discount: expected a number in [0, 1) (an infinite discounted horizon), got {discount}"
        )
    return discount


@dataclass(frozen=True)
class TabularModel:
    """A finite MDP without (or with) a reward: see the module docstring.

    ``transitions`` csr ``[S * A, S]``, ``start_distribution [S]``, ``discount`` in [0, 1),
    ``features [S, K]`` or None. Construct with :meth:`create` (validates) or :meth:`from_env`.
    """

    transitions: scipy.sparse.csr_matrix
    start_distribution: np.ndarray
    discount: float
    num_states: int
    num_actions: int
    features: np.ndarray | None = None

    @classmethod
    def create(
        cls, transitions: Any, start_distribution: Any, discount: float, *, features: Any = None
    ) -> TabularModel:
        P, S, A = transition_matrix(transitions)
        rho = np.asarray(start_distribution, dtype=np.float64)
        if rho.shape != (S,) or np.any(rho < 0) or abs(rho.sum() - 1.0) > 1e-8:
            raise ValueError(
                f"start_distribution: expected {S} probabilities summing to 1, got shape {rho.shape}"
            )
        phi = None
        if features is not None:
            phi = np.asarray(features, dtype=np.float64)
            if phi.ndim != 2 or phi.shape[0] != S or not np.all(np.isfinite(phi)):
                raise ValueError(f"features: expected a finite [S={S}, K] array, got shape {phi.shape}")
        return cls(P, rho, _discount(discount), S, A, phi)

    @classmethod
    def from_env(cls, env: Any) -> TabularModel:
        """The model an environment exposes (``env.unwrapped.transitions``, ``start_distribution``,
        ``discount``, ``features``), e.g. ``mbpg/ApprenticeshipGridworld-v0``."""
        base = getattr(env, "unwrapped", env)
        missing = [k for k in ("transitions", "start_distribution", "discount") if not hasattr(base, k)]
        if missing:
            raise TypeError(f"env: {type(base).__name__} exposes no tabular model (missing {missing})")
        return cls.create(
            base.transitions, base.start_distribution, base.discount, features=getattr(base, "features", None)
        )

    def reward_table(self, reward: Any) -> np.ndarray:
        """``reward`` (``[S]`` or ``[S, A]``) as a finite ``[S, A]`` array."""
        r = np.asarray(reward, dtype=np.float64)
        S, A = self.num_states, self.num_actions
        if r.shape == (S,):
            r = np.repeat(r[:, None], A, axis=1)
        if r.shape != (S, A) or not np.all(np.isfinite(r)):
            raise ValueError(f"reward: expected finite [S={S}] or [S={S}, A={A}] values, got shape {r.shape}")
        return r

    def policy_table(self, policy: Any) -> np.ndarray:
        """``policy`` (``[S]`` action indices or ``[S, A]`` probabilities) as ``[S, A]`` probabilities."""
        pi = np.asarray(policy)
        S, A = self.num_states, self.num_actions
        if pi.shape == (S,):
            if not np.issubdtype(pi.dtype, np.integer) or np.any(pi < 0) or np.any(pi >= A):
                raise ValueError(f"policy: expected [S={S}] action indices in [0, {A}), got dtype {pi.dtype}")
            out = np.zeros((S, A))
            out[np.arange(S), pi] = 1.0
            return out
        pi = pi.astype(np.float64)
        if pi.shape != (S, A) or np.any(pi < 0) or np.max(np.abs(pi.sum(axis=1) - 1.0)) > 1e-8:
            raise ValueError(
                f"policy: expected [S={S}] action indices or [S={S}, A={A}] probabilities with rows "
                f"summing to 1, got shape {pi.shape}"
            )
        return pi

    def policy_transitions(self, policy: Any) -> scipy.sparse.csr_matrix:
        """``P_pi [S, S]``: ``P_pi[s, s'] = sum_a pi(a | s) P(s' | s, a)``."""
        pi = self.policy_table(policy)
        S, A = self.num_states, self.num_actions
        # D [S, S * A] holds pi(a | s) at column s * A + a, so D @ P mixes each state's A rows.
        D = scipy.sparse.csr_matrix(
            (pi.ravel(), np.arange(S * A), np.arange(0, S * A + 1, A)), shape=(S, S * A)
        )
        return (D @ self.transitions).tocsr()


def _solve(model: TabularModel, policy: Any, rhs: np.ndarray, *, transpose: bool) -> np.ndarray:
    P_pi = model.policy_transitions(policy)
    M = scipy.sparse.identity(model.num_states, format="csc") - model.discount * (
        P_pi.T if transpose else P_pi
    )
    return np.asarray(scipy.sparse.linalg.spsolve(M.tocsc(), rhs), dtype=np.float64)


def policy_evaluation(model: TabularModel, reward: Any, policy: Any) -> np.ndarray:
    """Exact ``V_pi [S] = (I - gamma P_pi)^{-1} r_pi`` with ``r_pi(s) = sum_a pi(a | s) r(s, a)``."""
    r_pi = np.sum(model.policy_table(policy) * model.reward_table(reward), axis=1)
    return _solve(model, policy, r_pi, transpose=False)


def discounted_occupancy(model: TabularModel, policy: Any) -> np.ndarray:
    """``d_pi [S] = sum_t gamma^t Pr(s_t = s)`` from the start distribution (sums to 1/(1-gamma))."""
    return _solve(model, policy, model.start_distribution, transpose=True)


def feature_expectations(model: TabularModel, policy: Any, features: Any = None) -> np.ndarray:
    """Exact ``mu(pi) [K] = E[sum_t gamma^t phi(s_t)] = phi' d_pi`` (Abbeel & Ng 2004, eq. 4).

    ``features [S, K]`` default to ``model.features``.
    """
    phi = model.features if features is None else np.asarray(features, dtype=np.float64)
    if phi is None or phi.ndim != 2 or phi.shape[0] != model.num_states:
        raise ValueError(
            f"features: expected a [S={model.num_states}, K] array, got {None if phi is None else phi.shape}"
        )
    return phi.T @ discounted_occupancy(model, policy)


def sample_trajectories(
    model: TabularModel, policy: Any, *, episodes: int, horizon: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """``(states [E, H], actions [E, H])``: ``episodes`` rollouts of ``policy`` in ``model``, all at once.

    Starts from ``model.start_distribution``; each step draws the next state of every episode by
    inverse-CDF sampling within its row of ``transitions`` (vectorised over episodes), so 100
    trajectories of 1000 steps on 16,384 states take a fraction of a second.
    """
    for name, value in (("episodes", episodes), ("horizon", horizon)):
        if isinstance(value, bool) or int(value) != value or value < 1:
            raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    pi = model.policy_table(policy)
    pi_cdf = np.cumsum(pi, axis=1)
    P = model.transitions
    cdf = np.cumsum(P.data)  # global; a row's part is offset by the total before it
    before = np.concatenate([[0.0], cdf])[P.indptr[:-1]]
    E, H, A = int(episodes), int(horizon), model.num_actions
    states, actions = np.empty((E, H), dtype=np.int64), np.empty((E, H), dtype=np.int64)
    s = np.searchsorted(np.cumsum(model.start_distribution), rng.random(E) * model.start_distribution.sum())
    s = np.minimum(s, model.num_states - 1)
    for t in range(H):
        a = np.minimum((pi_cdf[s] < rng.random(E)[:, None]).sum(axis=1), A - 1)
        states[:, t], actions[:, t] = s, a
        row = s * A + a
        total = cdf[P.indptr[row + 1] - 1] - before[row]
        k = np.searchsorted(cdf, before[row] + rng.random(E) * total, side="right")
        s = P.indices[np.clip(k, P.indptr[row], P.indptr[row + 1] - 1)]
    return states, actions


@dataclass(frozen=True)
class ValueIterationResult:
    """``values [S]`` (the MacQueen midpoint, within ``error_bound`` of ``V*``), ``q_values [S, A]``
    (``r + gamma P values``), ``policy [S]`` (greedy action indices), ``iterations``, ``converged``
    (``error_bound <= tolerance``), ``error_bound`` and ``status`` (in words), ``solve_time`` (s)."""

    values: np.ndarray
    q_values: np.ndarray
    policy: np.ndarray
    iterations: int
    converged: bool
    error_bound: float
    status: str
    solve_time: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "iterations": self.iterations,
            "converged": self.converged,
            "error_bound": self.error_bound,
            "status": self.status,
            "solve_time": self.solve_time,
        }


def value_iteration(
    model: TabularModel,
    reward: Any,
    *,
    tolerance: float = 1e-6,
    max_iterations: int = 100_000,
    initial_values: Any = None,
) -> ValueIterationResult:
    """Optimal values, Q-values and a greedy policy of ``model`` under ``reward`` (``[S]`` or ``[S, A]``).

    ``tolerance`` bounds ``max_s |values(s) - V*(s)|`` (see the module docstring); with
    ``max_iterations`` sweeps done first the result has ``converged=False`` and says so in ``status``.
    """
    start = time.perf_counter()
    tolerance = float(tolerance)
    if not tolerance > 0.0:
        raise ValueError(f"tolerance: expected a positive number, got {tolerance}")
    if isinstance(max_iterations, bool) or int(max_iterations) != max_iterations or max_iterations < 1:
        raise ValueError(f"max_iterations: expected a positive integer, got {max_iterations!r}")
    r = model.reward_table(reward)
    S, A, gamma = model.num_states, model.num_actions, model.discount
    V = np.zeros(S) if initial_values is None else np.asarray(initial_values, dtype=np.float64).copy()
    if V.shape != (S,) or not np.all(np.isfinite(V)):
        raise ValueError(f"initial_values: expected {S} finite numbers, got shape {V.shape}")
    # Action-major rows (a * S + s) and rewards [A, S]: the max over actions is then an elementwise
    # maximum of A contiguous rows, several times faster than numpy's max over a short last axis.
    order = (np.arange(S)[None, :] * A + np.arange(A)[:, None]).ravel()
    P = model.transitions[order]
    r_am = np.ascontiguousarray(r.T)
    scale = gamma / (1.0 - gamma) if gamma > 0 else 0.0
    bound, iterations = np.inf, 0
    Q = np.empty((A, S))
    while iterations < int(max_iterations):
        iterations += 1
        np.multiply(gamma, (P @ V).reshape(A, S), out=Q)
        Q += r_am
        V_next = np.maximum.reduce(Q, axis=0)
        d = V_next - V
        low, high = float(d.min()), float(d.max())
        V = V_next
        bound = 0.5 * scale * (high - low)
        if bound <= tolerance:
            V = V + 0.5 * scale * (high + low)  # the midpoint of MacQueen's bounds
            break
    Q = r + gamma * (model.transitions @ V).reshape(S, A)
    converged = bound <= tolerance
    status = (
        f"converged after {iterations} sweeps (error bound {bound:.3g} <= tolerance {tolerance:.3g})"
        if converged
        else f"not converged: error bound {bound:.3g} > tolerance {tolerance:.3g} after "
        f"max_iterations={iterations}"
    )
    return ValueIterationResult(
        values=V,
        q_values=Q,
        policy=np.argmax(Q, axis=1).astype(np.int64),
        iterations=iterations,
        converged=converged,
        error_bound=bound,
        status=status,
        solve_time=time.perf_counter() - start,
    )


class ValueIteration:
    """Value iteration as a planner and a greedy policy on a tabular model.

    Args:
        model: a :class:`TabularModel` (or an environment exposing one: :meth:`TabularModel.from_env`).
        reward: ``[S]`` or ``[S, A]``.
        tolerance: as :func:`value_iteration`.
        max_iterations: as :func:`value_iteration`.
        initial_values: as :func:`value_iteration`.
        observation_space: ``Discrete(S)`` when None.
        action_space: ``Discrete(A)`` when None.

    Solves at construction: ``result`` (:class:`ValueIterationResult`), ``values``, ``q_values``,
    ``policy`` (``[S]``); ``act(obs)`` is the greedy action of a state index or a batch ``[B]`` of them.
    A result that did not converge is kept (``converged`` False), not raised: callers decide.
    """

    def __init__(
        self,
        model: Any,
        reward: Any,
        *,
        tolerance: float = 1e-6,
        max_iterations: int = 100_000,
        initial_values: Any = None,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
    ) -> None:
        self.model = model if isinstance(model, TabularModel) else TabularModel.from_env(model)
        self.result = value_iteration(
            self.model,
            reward,
            tolerance=tolerance,
            max_iterations=max_iterations,
            initial_values=initial_values,
        )
        S, A = self.model.num_states, self.model.num_actions
        self.observation_space = spaces.Discrete(S) if observation_space is None else observation_space
        self.action_space = spaces.Discrete(A) if action_space is None else action_space
        for name, space, n in (
            ("observation_space", self.observation_space, S),
            ("action_space", self.action_space, A),
        ):
            if not isinstance(space, spaces.Discrete) or int(space.n) != n:
                raise ValueError(f"{name}: expected gymnasium.spaces.Discrete({n}), got {space!r}")

    @property
    def values(self) -> np.ndarray:
        return self.result.values

    @property
    def q_values(self) -> np.ndarray:
        return self.result.q_values

    @property
    def policy(self) -> np.ndarray:
        return self.result.policy

    def __repr__(self) -> str:
        m = self.model
        return f"ValueIteration(states={m.num_states}, actions={m.num_actions}, {self.result.status})"

    def act(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """The greedy action of a state (or ``[B]`` states); deterministic either way."""
        s, batched = check_observation(self.observation_space, obs)
        a = self.result.policy[np.asarray(s, dtype=np.int64)]  # check_observation subtracted start
        a = a + int(self.action_space.start)
        return a if batched else np.int64(a)

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def plan(self, obs: Any) -> PlanResult:
        """The greedy action of one state; ``cost`` is ``-V(s)``, ``states`` ``[[s]]``."""
        s, batched = check_observation(self.observation_space, obs)
        if batched:
            raise ValueError("obs: plan() takes one state index, got a batch")
        index = int(s)
        return PlanResult(
            actions=np.array([self.result.policy[index] + int(self.action_space.start)]),
            states=np.array([[index]]),
            cost=-float(self.result.values[index]),
            success=self.result.converged,
            status=self.result.status,
            solve_time=self.result.solve_time,
        )
