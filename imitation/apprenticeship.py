"""Apprenticeship learning via inverse reinforcement learning: the max-margin and projection methods.

Abbeel & Ng 2004, "Apprenticeship Learning via Inverse Reinforcement Learning", ICML. The true reward
is unknown but linear in known features, ``R(s) = w*' phi(s)`` with ``||w*||_2 <= 1``, so a policy's
value is ``w*' mu(pi)`` with the feature expectations ``mu(pi) = E[sum_t gamma^t phi(s_t) | pi]``
(eq. 4). A policy whose ``mu`` is within ``eps`` of the expert's ``mu_E`` is within ``eps`` of the
expert's value for *every* such reward. The algorithm (Sec. 3):

1. pick a policy ``pi_0`` (here: optimal for a random unit ``w_0``, seeded), compute ``mu_0``;
2. choose ``w_i`` and the margin ``t_i``:

   * **max-margin** (eq. 10-12, a QP): ``t_i = max_{t, ||w||_2 <= 1} t`` subject to
     ``w' mu_E >= w' mu_j + t`` for ``j < i`` (solved exactly through its dual, see below);
   * **projection** (Sec. 3.1): ``mu_bar_{i-1} = mu_bar_{i-2} + alpha (mu_{i-1} - mu_bar_{i-2})``
     with ``alpha = (mu_{i-1} - mu_bar)'(mu_E - mu_bar) / ||mu_{i-1} - mu_bar||^2`` (the orthogonal
     projection of ``mu_E`` onto the line through ``mu_bar`` and ``mu_{i-1}``; ``mu_bar_0 = mu_0``),
     ``w_i = mu_E - mu_bar_{i-1}``, ``t_i = ||mu_E - mu_bar_{i-1}||``;

3. stop when ``t_i <= epsilon``, or when the closest mixture of ``mu_0 .. mu_{i-1}`` (see below)
   is within ``epsilon`` of ``mu_E``; else ``pi_i`` = an optimal policy for the reward ``w_i' phi``
   (the pluggable inner solver), compute ``mu_i``, go to 2.

The tolerance bounds what is returned: the mixture's distance ``||mu_E - sum_j lambda_j mu_j||``
(Sec. 3: a mixture within ``epsilon`` is within ``epsilon`` of the expert's value for every
``||w*|| <= 1``). ``ApprenticeshipResult.converged`` is true exactly when ``mixture_distance <=
epsilon``. For max-margin the margin is that distance (duality, below); for projection the point
``mu_bar`` is one mixture and the closest one can be nearer (``mixture_distance <= t``), so a run
can meet the tolerance before its ``t`` does, and stops then.

With an exact inner solver ``alpha`` lies in (0, 1] (``w' mu_i >= w' mu_E`` and the geometry force
it), so ``mu_bar`` stays a convex combination of the ``mu_j``; an inexact solver can push it out,
and ``alpha`` is then clipped to [0, 1] (counted in ``ApprenticeshipResult.clipped_steps``).

The result is a sequence of policies, not one: the paper's final answer is the mixture
``lambda`` over them whose ``mu`` is closest to ``mu_E`` (a small QP over the simplex, solved here
for both methods; run a mixture by drawing policy ``j`` with probability ``lambda_j`` once per
episode), or one policy picked from the sequence (``best_index``: the ``mu_j`` closest to ``mu_E``).

By minimax duality the max-margin value is the distance from ``mu_E`` to the convex hull of the
``mu_j`` (``t_i = min_lambda ||mu_E - sum_j lambda_j mu_j||`` when ``mu_E`` lies outside it), so
both methods report ``distances`` on the same scale.

Inner solvers (:class:`InnerSolver`: ``solver(weights) -> InnerSolution``):

* :class:`TabularSolver` — exact value iteration (:mod:`planners.tabular`) and exact ``mu``;
* :class:`LQRSolver` — a known linear system ``x' = A x + B u + w`` with the quadratic features
  ``phi(x, u) = -(x_1^2, ..., x_n^2, u_1^2, ..., u_m^2)`` (the reward ``w' phi`` is the LQ cost
  ``-(x' diag(w_x) x + u' diag(w_u) u)``), solved by discounted LQR, with exact ``mu`` from a
  discrete Lyapunov equation. An LQ problem is only well posed for ``w_x >= 0``, ``w_u > 0``: the
  solver uses ``max(w, floor * max(w))`` (floor 1e-3) and reports how much it changed ``w``
  (``info["clipped"]``); with ``ApprenticeshipConfig(nonnegative_weights=True)`` the max-margin QP
  only proposes ``w >= 0`` in the first place (a convex constraint: still a QP). The projection
  method's ``w = mu_E - mu_bar`` has negative entries, clipping them voids its guarantee, and on
  the cart-pole LQ task it stalls 10-20% above the expert's cost (bench/apprenticeship_gridworld.py);
* :class:`LearnerSolver` — any mbpg learner trained on the reward ``w' phi``
  (:class:`FeatureRewardWrapper`), with Monte Carlo ``mu`` from its rollouts
  (:func:`monte_carlo_feature_expectations`); or any callable returning an :class:`InnerSolution`.

A solver that raises or reports ``success=False`` stops the loop with
:class:`ApprenticeshipError` naming the iteration and the status; ``error.result`` holds every
iterate computed so far.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Literal, Protocol, runtime_checkable

import gymnasium as gym
import numpy as np
import scipy.linalg
import scipy.optimize

from imitation.demonstrations import Demonstrations
from planners.tabular import TabularModel, feature_expectations, value_iteration

METHODS = ("projection", "max_margin")


# -- feature expectations -------------------------------------------------------------------------


def monte_carlo_feature_expectations(
    demonstrations: Demonstrations, features: Any, *, discount: float
) -> np.ndarray:
    """``(1/m) sum_i sum_t gamma^t phi(s_t^(i))`` over the ``m`` episodes of ``demonstrations``: ``[K]``.

    ``features``: a table ``[S, K]`` indexed by Discrete observations, or a callable
    ``(observations [M, ...], actions [M, ...]) -> [M, K]``. ``t`` restarts at 0 in each episode
    (the empirical estimate of Abbeel & Ng 2004, eq. 5; truncated episodes miss the tail beyond them).
    """
    if not isinstance(demonstrations, Demonstrations):
        raise TypeError(
            f"demonstrations: expected imitation.Demonstrations, got {type(demonstrations).__name__}"
        )
    discount = float(discount)
    if not 0.0 <= discount <= 1.0:
        raise ValueError(f"discount: expected a number in [0, 1], got {discount}")
    obs, act = demonstrations.observations, demonstrations.actions
    if callable(features):
        phi = np.asarray(features(obs, act), dtype=np.float64)
    else:
        table = np.asarray(features, dtype=np.float64)
        if demonstrations.observation_space.kind != "discrete" or table.ndim != 2:
            raise ValueError(
                "features: a [S, K] table needs Discrete observations; pass a callable "
                "(observations, actions) -> [M, K] for other spaces"
            )
        if table.shape[0] != demonstrations.observation_space.n:
            raise ValueError(
                f"features: expected {demonstrations.observation_space.n} rows (one per state), "
                f"got {table.shape[0]}"
            )
        phi = table[np.asarray(obs, dtype=np.int64)]
    if phi.ndim != 2 or phi.shape[0] != len(demonstrations) or not np.all(np.isfinite(phi)):
        raise ValueError(
            f"features: expected finite [M={len(demonstrations)}, K] values, got shape {phi.shape}"
        )
    t = np.arange(len(demonstrations)) - np.repeat(
        demonstrations.episode_starts, demonstrations.episode_lengths
    )
    return (discount**t) @ phi / demonstrations.num_episodes


def lq_feature_expectations(
    A: Any,
    B: Any,
    K: Any,
    *,
    discount: float,
    init_mean: Any = None,
    init_cov: Any = None,
    noise_cov: Any = None,
) -> np.ndarray:
    """Exact ``mu [n + m]`` of ``u = -K x`` on ``x' = A x + B u + w``, ``phi = -(x_i^2, u_j^2)``.

    With ``X = sum_t gamma^t E[x_t x_t']``, the solution of ``X = S_0 + gamma A_cl X A_cl' +
    gamma / (1 - gamma) Sigma_w`` (``A_cl = A - B K``, ``S_0 = init_cov + init_mean init_mean'``),
    ``mu = -(diag(X), diag(K X K'))``. Raises ``ValueError`` if ``sqrt(gamma) A_cl`` is unstable.
    """
    A, B, K = (np.atleast_2d(np.asarray(v, dtype=np.float64)) for v in (A, B, K))
    n, m = B.shape
    if A.shape != (n, n) or K.shape != (m, n):
        raise ValueError(
            f"A, B, K: expected shapes ({n}, {n}), ({n}, {m}), ({m}, {n}); "
            f"got {A.shape}, {B.shape}, {K.shape}"
        )
    gamma = float(discount)
    if not 0.0 < gamma < 1.0:
        raise ValueError(f"discount: expected a number in (0, 1), got {discount}")
    mean0 = np.zeros(n) if init_mean is None else np.asarray(init_mean, dtype=np.float64).reshape(n)
    S0 = (np.zeros((n, n)) if init_cov is None else np.asarray(init_cov, dtype=np.float64)) + np.outer(
        mean0, mean0
    )
    W = np.zeros((n, n)) if noise_cov is None else np.asarray(noise_cov, dtype=np.float64)
    A_cl = A - B @ K
    radius = float(np.max(np.abs(np.linalg.eigvals(np.sqrt(gamma) * A_cl))))
    if radius >= 1.0:
        raise ValueError(f"K: sqrt(discount) (A - B K) is unstable (spectral radius {radius:.4g} >= 1)")
    X = scipy.linalg.solve_discrete_lyapunov(np.sqrt(gamma) * A_cl, S0 + gamma / (1.0 - gamma) * W)
    return -np.concatenate([np.diag(X), np.diag(K @ X @ K.T)])


# -- inner solvers --------------------------------------------------------------------------------


@dataclass(frozen=True)
class InnerSolution:
    """What an inner solver returns for the weights ``w``: ``policy`` (any object; a Policy for
    rollouts), its ``feature_expectations [K]``, ``success`` and ``status`` (in the solver's words),
    and ``info`` (numbers worth logging, e.g. iterations)."""

    policy: Any
    feature_expectations: np.ndarray
    success: bool = True
    status: str = "ok"
    info: dict[str, float] = field(default_factory=dict)


@runtime_checkable
class InnerSolver(Protocol):
    """``solver(weights [K]) -> InnerSolution``: a (near-)optimal policy for the reward ``w' phi``."""

    def __call__(self, weights: np.ndarray) -> InnerSolution: ...


class TabularSolver:
    """Exact value iteration on a :class:`~planners.tabular.TabularModel` with state features.

    ``policy`` of a solution is the greedy table ``[S]``; ``feature_expectations`` are exact.
    ``tolerance`` is relative: value iteration stops at ``tolerance * max|w' phi| / (1 - gamma)``.
    """

    def __init__(
        self, model: TabularModel, *, tolerance: float = 1e-6, max_iterations: int = 100_000
    ) -> None:
        if not isinstance(model, TabularModel) or model.features is None:
            raise TypeError(f"model: expected a planners.tabular.TabularModel with features, got {model!r}")
        self.model, self.tolerance, self.max_iterations = model, float(tolerance), int(max_iterations)

    def __call__(self, weights: np.ndarray) -> InnerSolution:
        reward = self.model.features @ weights
        scale = max(float(np.max(np.abs(reward))), 1e-12) / (1.0 - self.model.discount)
        result = value_iteration(
            self.model, reward, tolerance=self.tolerance * scale, max_iterations=self.max_iterations
        )
        return InnerSolution(
            policy=result.policy,
            feature_expectations=feature_expectations(self.model, result.policy),
            success=result.converged,
            status=result.status,
            info={"iterations": float(result.iterations), "solve_time": result.solve_time},
        )


class LQRSolver:
    """Discounted LQR for the reward ``w' phi``, ``phi(x, u) = -(x_1^2 .. x_n^2, u_1^2 .. u_m^2)``.

    Args:
        A: the known system's ``A`` (``x' = A x + B u + w``).
        B: the known system's ``B``.
        discount: in (0, 1).
        init_mean: the mean of the start distribution (for the exact feature expectations).
        init_cov: the covariance of the start distribution.
        noise_cov: the covariance of the process noise ``w``.
        floor: weights below ``floor * max(w)`` are raised to it (an LQ problem needs ``Q >= 0``,
            ``R > 0``); ``info["clipped"]`` is ``||w_used - w|| / ||w||``.

    A solution's policy is a ``planners.LQR`` (a Policy; its gain is ``solution.policy.K``).
    ``success`` is False with the reason when no weight is positive or the Riccati equation has no
    stabilising solution.
    """

    def __init__(
        self,
        A: Any,
        B: Any,
        *,
        discount: float,
        init_mean: Any = None,
        init_cov: Any = None,
        noise_cov: Any = None,
        floor: float = 1e-3,
        observation_space: Any = None,
        action_space: Any = None,
    ) -> None:
        self.A, self.B = (
            np.atleast_2d(np.asarray(A, dtype=np.float64)),
            np.atleast_2d(np.asarray(B, dtype=np.float64)),
        )
        self.n, self.m = self.B.shape
        self.discount, self.floor = float(discount), float(floor)
        if not 0.0 < self.floor < 1.0:
            raise ValueError(f"floor: expected a number in (0, 1), got {floor}")
        self.init_mean, self.init_cov, self.noise_cov = init_mean, init_cov, noise_cov
        self.spaces = {"observation_space": observation_space, "action_space": action_space}

    def feature_expectations(self, K: Any) -> np.ndarray:
        return lq_feature_expectations(
            self.A,
            self.B,
            K,
            discount=self.discount,
            init_mean=self.init_mean,
            init_cov=self.init_cov,
            noise_cov=self.noise_cov,
        )

    def __call__(self, weights: np.ndarray) -> InnerSolution:
        from planners.lqr import LQR  # planners.lqr imports python-control (slow): only when used

        w = np.asarray(weights, dtype=np.float64)
        if w.shape != (self.n + self.m,):
            raise ValueError(f"weights: expected {self.n + self.m} numbers (n + m), got shape {w.shape}")
        top = float(np.max(w))
        if not top > 0.0:
            return InnerSolution(
                None, np.full(self.n + self.m, np.nan), False, f"no positive weight in w={w}"
            )
        used = np.maximum(w, self.floor * top)
        try:
            policy = LQR(
                self.A,
                self.B,
                np.diag(used[: self.n]),
                np.diag(used[self.n :]),
                discount=self.discount,
                **{k: v for k, v in self.spaces.items() if v is not None},
            )
            mu = self.feature_expectations(policy.K)
        except ValueError as error:
            return InnerSolution(None, np.full(self.n + self.m, np.nan), False, f"LQR failed: {error}")
        clipped = float(np.linalg.norm(used - w) / max(np.linalg.norm(w), 1e-300))
        return InnerSolution(policy, mu, True, "riccati solution", {"clipped": clipped})


def _feature_function(features: Any) -> Any:
    """``features`` (a ``[S, K]`` table or a callable ``(obs [M, ...], actions [M, ...]) -> [M, K]``)
    as a callable on one transition, ``(obs, action) -> [K]``."""
    if callable(features):
        return lambda obs, action: np.asarray(features(np.asarray(obs)[None], np.asarray(action)[None]))[0]
    table = np.asarray(features, dtype=np.float64)
    if table.ndim != 2:
        raise ValueError(f"features: expected a [S, K] table or a callable, got shape {table.shape}")
    return lambda obs, action: table[int(obs)]


class FeatureRewardWrapper(gym.Wrapper):
    """An environment whose reward is ``w' phi(s_t, a_t)`` of the state acted in (the env's own is
    kept in ``info["env_reward"]``): what a learner trains on inside :class:`LearnerSolver`."""

    def __init__(self, env: gym.Env, features: Any, weights: Any) -> None:
        super().__init__(env)
        self.phi, self.weights = _feature_function(features), np.asarray(weights, dtype=np.float64)
        self._obs: Any = None

    def reset(self, **kwargs: Any):
        obs, info = self.env.reset(**kwargs)
        self._obs = obs
        return obs, info

    def step(self, action: Any):
        reward = float(self.weights @ self.phi(self._obs, action))
        obs, env_reward, terminated, truncated, info = self.env.step(action)
        self._obs = obs
        return obs, reward, terminated, truncated, {**info, "env_reward": env_reward}


class LearnerSolver:
    """Any learner as the inner solver: train a fresh one on the reward ``w' phi``, then estimate
    ``mu`` of its policy by Monte Carlo.

    Args:
        make_learner: ``() -> Learner`` (an mbpg Learner: ``learn(env, total_steps=...)``, ``policy``).
        make_env: ``() -> gymnasium.Env``, the environment (its own reward is ignored).
        features: ``[S, K]`` table (Discrete observations) or ``(obs [M, ...], actions [M, ...]) -> [M, K]``.
        discount: gamma of the feature expectations; ``total_steps``: the training budget per call;
        episodes: rollouts of the trained policy for ``mu``; ``seed``: of those rollouts (call ``i``
            uses ``seed + i``); ``deterministic``: roll out the policy's mode.

    ``success`` is always True: a learner reports no convergence; judge it by ``distances``.
    ``last_demonstrations`` holds the rollouts behind the last ``mu``.
    """

    def __init__(
        self,
        make_learner: Any,
        make_env: Any,
        features: Any,
        *,
        discount: float,
        total_steps: int,
        episodes: int,
        seed: int = 0,
        deterministic: bool = False,
    ) -> None:
        if not callable(make_learner) or not callable(make_env):
            raise TypeError("make_learner, make_env: expected callables returning a Learner and an Env")
        for name, value in (("total_steps", total_steps), ("episodes", episodes)):
            if isinstance(value, bool) or int(value) != value or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")
        self.make_learner, self.make_env, self.features = make_learner, make_env, features
        self.discount, self.total_steps, self.episodes = float(discount), int(total_steps), int(episodes)
        self.seed, self.deterministic, self.calls = int(seed), bool(deterministic), 0
        self.last_demonstrations: Demonstrations | None = None

    def __call__(self, weights: np.ndarray) -> InnerSolution:
        from imitation.demonstrations import collect_demonstrations

        learner = self.make_learner()
        learner.learn(
            FeatureRewardWrapper(self.make_env(), self.features, weights),
            total_steps=self.total_steps,
            progress=False,
        )
        demos = collect_demonstrations(
            learner.policy,
            self.make_env(),
            episodes=self.episodes,
            seed=self.seed + self.calls,
            deterministic=self.deterministic,
        )
        self.calls += 1
        self.last_demonstrations = demos  # kept for inspection (e.g. the spread of the estimate)
        mu = monte_carlo_feature_expectations(demos, self.features, discount=self.discount)
        return InnerSolution(learner.policy, mu, True, "trained", {"episodes": float(self.episodes)})


# -- the two small QPs ----------------------------------------------------------------------------


def closest_mixture(mus: Any, target: Any, *, nonnegative_part: bool = False) -> tuple[np.ndarray, float]:
    """``(lambda [n], distance)``: the point of the convex hull of the rows of ``mus [n, K]`` closest
    to ``target [K]``, ``min_{lambda >= 0, sum lambda = 1} ||target - mus' lambda||_2``.

    A QP, solved exactly by non-negative least squares (Lawson & Hanson's active set,
    ``scipy.optimize.nnls``): with ``d_j = target - mu_j`` the residual is ``D' lambda``, and the
    equality ``sum lambda = 1`` is one more row of weight ``rho`` (a large multiple of the scale of
    ``D``, so it holds to about ``1e-12``; ``lambda`` is renormalised after).

    ``nonnegative_part`` measures ``||(target - mus' lambda)^+||`` instead (the max-margin value
    under ``w >= 0``): ``min_{v >= 0} ||a + v|| = ||a^+||``, so ``v [K]`` joins ``lambda`` as variables.
    """
    M, e = np.asarray(mus, dtype=np.float64), np.asarray(target, dtype=np.float64)
    if M.ndim != 2 or M.shape[1] != e.shape[0] or len(M) == 0:
        raise ValueError(f"mus: expected a non-empty [n, K={e.shape[0]}] array, got shape {M.shape}")
    n, K = M.shape
    D = e - M
    scale = max(float(np.max(np.abs(D))), 1e-300)
    rho = 1e6  # the equality row's weight relative to the scaled D
    columns = [D.T / scale]
    if nonnegative_part:
        columns.append(np.eye(K))
    design = np.hstack(columns)
    design = np.vstack([design, np.concatenate([np.full(n, rho), np.zeros(design.shape[1] - n)])])
    rhs = np.concatenate([np.zeros(K), [rho]])
    x, _ = scipy.optimize.nnls(design, rhs, maxiter=50 * design.shape[1])
    lam = x[:n] / x[:n].sum()
    residual = lam @ D
    distance = float(np.linalg.norm(np.maximum(residual, 0.0) if nonnegative_part else residual))
    return lam, distance


def max_margin_weights(mus: Any, target: Any, *, nonnegative: bool = False) -> tuple[np.ndarray, float]:
    """``(w [K], t)``: the max-margin QP of Abbeel & Ng 2004, eq. 10-12,

        max_{t, w} t  s.t.  w' target >= w' mu_j + t  for every row mu_j of mus,  ||w||_2 <= 1

    (and ``w >= 0`` if ``nonnegative``), solved through its dual: by minimax duality the optimal
    ``t`` is the distance from ``target`` to the convex hull of the ``mu_j`` (of its positive part
    with ``w >= 0``) and ``w`` the unit vector towards ``target`` from the closest point
    (:func:`closest_mixture`), exactly a hard-margin SVM between one point and a hull. When
    ``target`` lies in the hull, ``t = 0`` (no policy is separated from the expert any more).
    :func:`max_margin_primal` solves the primal directly (SLSQP), for checking.
    """
    M, e = np.asarray(mus, dtype=np.float64), np.asarray(target, dtype=np.float64)
    lam, t = closest_mixture(M, e, nonnegative_part=nonnegative)
    w = e - lam @ M
    if nonnegative:
        w = np.maximum(w, 0.0)
    norm = float(np.linalg.norm(w))
    if t <= 1e-10 * max(float(np.max(np.abs(e - M))), 1e-300) or norm == 0.0:
        return np.zeros_like(e), 0.0  # target in the hull: w = 0 attains the optimum t = 0
    w = w / norm
    # The primal optimum is >= 0 (w = 0 is feasible); the margin of the dual's w is that optimum.
    return w, max(float(np.min((e - M) @ w)), 0.0)


def max_margin_primal(mus: Any, target: Any, *, nonnegative: bool = False) -> tuple[np.ndarray, float, str]:
    """The max-margin QP over ``(w, t)`` by SLSQP (slow; for checking :func:`max_margin_weights`).

    Returns ``(w, t, status)``.
    """
    M, e = np.asarray(mus, dtype=np.float64), np.asarray(target, dtype=np.float64)
    K = e.shape[0]
    D = e - M
    ones = -np.ones((len(D), 1))
    constraints = [
        {"type": "ineq", "fun": lambda x: D @ x[:K] - x[K], "jac": lambda x: np.hstack([D, ones])},
        {
            "type": "ineq",
            "fun": lambda x: 1.0 - x[:K] @ x[:K],
            "jac": lambda x: np.concatenate([-2.0 * x[:K], [0.0]]),
        },
    ]
    bounds = [(0.0, None) if nonnegative else (None, None)] * K + [(None, None)]
    x0 = np.concatenate([np.full(K, 1.0 / np.sqrt(K)), [float(np.min(D @ np.full(K, 1.0 / np.sqrt(K))))]])
    solution = scipy.optimize.minimize(
        lambda x: (-x[K], np.concatenate([np.zeros(K), [-1.0]])),
        x0,
        jac=True,
        method="SLSQP",
        bounds=bounds,
        constraints=constraints,
        options={"ftol": 1e-12, "maxiter": 1000},
    )
    return solution.x[:K], float(solution.x[K]), str(solution.message)


# -- the algorithm --------------------------------------------------------------------------------


@dataclass(frozen=True)
class ApprenticeshipConfig:
    """Configuration of :class:`Apprenticeship`."""

    method: Literal["projection", "max_margin"] = "projection"
    """"projection" (Sec. 3.1) or "max_margin" (the QP of eq. 10-12, see :func:`max_margin_weights`)."""

    epsilon: float = 1e-3
    """Stop when the margin ``t_i <= epsilon``, in units of ``mu`` (``mu`` sums to ``1/(1-gamma)``
    for indicator features)."""

    max_iterations: int = 100
    """Most policies to compute after ``pi_0`` (iterations of steps 2-3)."""

    nonnegative_weights: bool = False
    """Max-margin only: constrain ``w >= 0`` in the QP (for solvers that need it, e.g. LQR)."""

    seed: int = 0
    """Seed of the random unit ``w_0`` that defines ``pi_0``."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method: expected one of {list(METHODS)}, got {self.method!r}")
        if not (isinstance(self.epsilon, (int, float)) and self.epsilon >= 0.0 and np.isfinite(self.epsilon)):
            raise ValueError(f"epsilon: expected a non-negative number, got {self.epsilon!r}")
        if (
            isinstance(self.max_iterations, bool)
            or not isinstance(self.max_iterations, int)
            or self.max_iterations < 1
        ):
            raise ValueError(f"max_iterations: expected a positive integer, got {self.max_iterations!r}")
        if self.nonnegative_weights and self.method != "max_margin":
            raise ValueError("nonnegative_weights: only the max_margin method takes a constraint on w")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"seed: expected an integer, got {self.seed!r}")


@dataclass(frozen=True)
class ApprenticeshipResult:
    """Every iterate of a run (``n + 1`` policies ``pi_0 .. pi_n``, ``n`` weight choices).

    * ``policies`` — ``[pi_0, ..., pi_n]``; ``feature_expectations [n + 1, K]`` their ``mu_j``;
    * ``weights [n + 1, K]`` — ``w_0`` (random, unit) then ``w_1 .. w_n`` (unit norm), the reward
      each policy was optimal for; ``margins [n + 1]`` — ``t_i`` behind ``w_i`` (nan for ``w_0``);
      ``final_margin`` — the ``t`` computed after ``pi_n`` that stopped the run (nan if a solver failed);
    * ``distances [n + 1]`` — ``min_lambda ||mu_E - sum_{j<=i} lambda_j mu_j||`` after policy ``i``
      (the projection method's ``||mu_E - mu_bar_i||`` is its own; reported in ``projection_distances``);
    * ``mixture_weights [n + 1]`` — the convex combination of all ``mu_j`` closest to ``mu_E``
      (``mixture_distance`` its distance); ``best_index`` — the single ``mu_j`` closest to ``mu_E``;
      with ``nonnegative_weights`` both distances are of the positive part ``||(mu_E - mu)^+||``,
      which bounds the value gap for every reward ``w >= 0``, ``||w|| <= 1``;
    * ``converged`` — ``mixture_distance <= epsilon``: the returned mixture meets the tolerance;
      ``status``, ``inner_statuses``, ``inner_info``, ``clipped_steps`` (projection steps whose
      ``alpha`` left [0, 1]).
    """

    method: str
    expert_feature_expectations: np.ndarray
    policies: list
    feature_expectations: np.ndarray
    weights: np.ndarray
    margins: np.ndarray
    distances: np.ndarray
    projection_distances: np.ndarray
    mixture_weights: np.ndarray
    mixture_distance: float
    best_index: int
    converged: bool
    status: str
    inner_statuses: list
    inner_info: list
    clipped_steps: int = 0
    final_margin: float = float("nan")

    @property
    def iterations(self) -> int:
        return len(self.policies) - 1

    @property
    def best_policy(self) -> Any:
        return self.policies[self.best_index]

    def mixture_value(self, true_weights: Any) -> float:
        """``w' sum_j lambda_j mu_j``: the mixture's value under a reward ``w' phi``."""
        return float(
            self.mixture_weights @ self.feature_expectations @ np.asarray(true_weights, dtype=np.float64)
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "method": self.method,
            "iterations": self.iterations,
            "margins": self.margins.tolist(),
            "distances": self.distances.tolist(),
            "mixture_weights": self.mixture_weights.tolist(),
            "mixture_distance": self.mixture_distance,
            "best_index": self.best_index,
            "converged": self.converged,
            "final_margin": self.final_margin,
            "status": self.status,
        }


class ApprenticeshipError(RuntimeError):
    """The inner solver failed at ``iteration`` (``status`` in its words) for the reward ``weights``;
    ``result`` holds every iterate computed before."""

    def __init__(
        self, message: str, *, iteration: int, status: str, weights: np.ndarray, result: ApprenticeshipResult
    ) -> None:
        super().__init__(message)
        self.iteration, self.status, self.weights, self.result = iteration, status, weights, result


class Apprenticeship:
    """Abbeel & Ng's apprenticeship learning (see the module docstring).

    ``Apprenticeship(solver, config).fit(expert_feature_expectations) -> ApprenticeshipResult``, with
    ``solver`` any :class:`InnerSolver` (:class:`TabularSolver`, :class:`LQRSolver`, or your own).
    From demonstrations: ``fit(monte_carlo_feature_expectations(demos, features, discount=gamma))``;
    from a known expert policy on a tabular model: ``fit(planners.tabular.feature_expectations(model, pi))``.
    """

    def __init__(self, solver: InnerSolver, config: ApprenticeshipConfig | None = None) -> None:
        if not callable(solver):
            raise TypeError(f"solver: expected a callable weights -> InnerSolution, got {solver!r}")
        self.solver = solver
        self.config = ApprenticeshipConfig() if config is None else config
        if not isinstance(self.config, ApprenticeshipConfig):
            raise TypeError(f"config: expected ApprenticeshipConfig, got {type(self.config).__name__}")

    def _solve(self, weights: np.ndarray, iteration: int, partial: Any) -> InnerSolution:
        try:
            solution = self.solver(weights)
        except Exception as error:
            status = f"{type(error).__name__}: {error}"
            result = partial(f"inner solver raised at iteration {iteration}: {status}")
            raise ApprenticeshipError(
                f"apprenticeship: the inner solver raised at iteration {iteration}: {status}",
                iteration=iteration,
                status=status,
                weights=weights,
                result=result,
            ) from error
        if not isinstance(solution, InnerSolution):
            raise TypeError(
                f"solver: expected an InnerSolution from solver(weights), got {type(solution).__name__}"
            )
        mu = np.asarray(solution.feature_expectations, dtype=np.float64)
        if not solution.success or mu.shape != weights.shape or not np.all(np.isfinite(mu)):
            status = (
                solution.status if not solution.success else f"bad feature expectations (shape {mu.shape})"
            )
            result = partial(f"inner solver failed at iteration {iteration}: {status}")
            raise ApprenticeshipError(
                f"apprenticeship: the inner solver failed at iteration {iteration}: {status}",
                iteration=iteration,
                status=status,
                weights=weights,
                result=result,
            )
        return dataclasses.replace(solution, feature_expectations=mu)

    def fit(self, expert_feature_expectations: Any, *, initial_weights: Any = None) -> ApprenticeshipResult:
        """Run the loop against ``mu_E [K]``; ``initial_weights`` replace the random ``w_0``."""
        cfg = self.config
        mu_E = np.asarray(expert_feature_expectations, dtype=np.float64)
        if mu_E.ndim != 1 or not np.all(np.isfinite(mu_E)):
            raise ValueError(
                f"expert_feature_expectations: expected a finite [K] vector, got shape {mu_E.shape}"
            )
        K = mu_E.shape[0]
        if initial_weights is None:
            w0 = np.random.default_rng(cfg.seed).standard_normal(K)
        else:
            w0 = np.asarray(initial_weights, dtype=np.float64)
            if w0.shape != (K,) or not np.all(np.isfinite(w0)) or not np.any(w0):
                raise ValueError(
                    f"initial_weights: expected {K} finite numbers, not all zero, got {initial_weights!r}"
                )
        w0 = w0 / np.linalg.norm(w0)
        policies, mus, weights, margins, statuses, infos = [], [], [w0], [np.nan], [], []
        distances, proj_distances = [], []
        clipped = 0

        def closest(M: np.ndarray) -> tuple[np.ndarray, float]:
            return closest_mixture(M, mu_E, nonnegative_part=cfg.nonnegative_weights)

        def partial(status: str) -> ApprenticeshipResult:
            M = np.array(mus).reshape(len(mus), K)
            lam, dist = closest(M) if len(mus) else (np.zeros(0), float("nan"))
            best = int(np.argmin(np.linalg.norm(M - mu_E, axis=1))) if len(mus) else -1
            return ApprenticeshipResult(
                method=cfg.method,
                expert_feature_expectations=mu_E,
                policies=list(policies),
                feature_expectations=M,
                weights=np.array(weights[: len(mus)]).reshape(-1, K),
                margins=np.array(margins[: len(mus)]),
                distances=np.array(distances),
                projection_distances=np.array(proj_distances),
                mixture_weights=lam,
                mixture_distance=dist,
                best_index=best,
                converged=bool(dist <= cfg.epsilon),
                status=status,
                inner_statuses=list(statuses),
                inner_info=list(infos),
                clipped_steps=clipped,
            )

        def add(solution: InnerSolution) -> None:
            policies.append(solution.policy)
            mus.append(solution.feature_expectations)
            statuses.append(solution.status)
            infos.append(dict(solution.info))
            distances.append(closest(np.array(mus))[1])

        add(self._solve(w0, 0, partial))
        mu_bar = mus[0].copy()
        proj_distances.append(float(np.linalg.norm(mu_E - mu_bar)))
        for i in range(1, cfg.max_iterations + 2):
            # Step 2: the weights and margin from the policies so far.
            if cfg.method == "projection":
                if i > 1:
                    step = mus[-1] - mu_bar
                    denom = float(step @ step)
                    alpha = float(step @ (mu_E - mu_bar)) / denom if denom > 0 else 0.0
                    if not 0.0 <= alpha <= 1.0:
                        clipped += 1
                        alpha = min(max(alpha, 0.0), 1.0)
                    mu_bar = mu_bar + alpha * step
                    proj_distances.append(float(np.linalg.norm(mu_E - mu_bar)))
                w = mu_E - mu_bar
                t = float(np.linalg.norm(w))
            else:
                w, t = max_margin_weights(np.array(mus), mu_E, nonnegative=cfg.nonnegative_weights)
            # Step 3: stop, or the next policy. The mixture of the mu_j so far is what is returned.
            d = distances[-1]
            if t <= cfg.epsilon or d <= cfg.epsilon or i > cfg.max_iterations:
                done = f"after {len(mus) - 1} iterations (margin t={t:.4g})"
                if d <= cfg.epsilon:
                    status = f"converged: mixture distance {d:.4g} <= epsilon={cfg.epsilon:g} {done}"
                elif t <= cfg.epsilon:
                    status = (
                        f"not converged: margin t={t:.4g} <= epsilon={cfg.epsilon:g} but the mixture's "
                        f"distance {d:.4g} > epsilon {done}"
                    )
                else:
                    status = (
                        f"not converged: mixture distance {d:.4g} > epsilon={cfg.epsilon:g} "
                        f"{done}, max_iterations={cfg.max_iterations}"
                    )
                return dataclasses.replace(partial(status), final_margin=t)
            norm = float(np.linalg.norm(w))
            w_unit = w / norm if norm > 0 else w
            weights.append(w_unit)
            margins.append(t)
            add(self._solve(w_unit, i, partial))
