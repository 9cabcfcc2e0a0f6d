"""Maximum-entropy inverse reinforcement learning with a linear reward ``r = theta' phi``.

Ziebart, Maas, Bagnell & Dey 2008, AAAI, "Maximum Entropy Inverse Reinforcement Learning": the
demonstrated behaviour is modelled as ``P(tau | theta) ∝ exp(theta' f_tau)`` with ``f_tau`` the
(discounted) feature sum of trajectory ``tau``; maximising the likelihood of the demonstrations is the
dual of matching feature expectations with maximum entropy, and its gradient (Sec. 4.1) is

    grad L(theta) = mu_E - E_theta[f_tau] = mu_E - sum_{s,a} D_theta(s, a) phi(s, a),

``mu_E`` the expert's empirical feature expectations and ``D_theta`` the expected (discounted)
state-action visitation of the MaxEnt policy. Two ways to compute ``E_theta[f_tau]``:

* **Tabular** (:class:`MaxEntIRL`, Ziebart 2008 Algorithm 1 in its *causal* form, Ziebart 2010, PhD
  thesis CMU, Sec. 6.2; Bloem & Bambos 2014 for the discounted case): soft value iteration
  ``Q_t(s, a) = r(s, a) + gamma sum_s' P(s'|s, a) V_{t+1}(s')``, ``V_t(s) = log sum_a exp Q_t(s, a)``,
  the stochastic policy ``pi_t(a|s) = exp(Q_t(s, a) - V_t(s))``, then a forward pass for ``D_theta``.
  For deterministic dynamics this is exactly the 2008 model (``V_0(s_0) = log Z(s_0)``, the log of
  the sum of ``exp(theta' f_tau)`` over all trajectories from ``s_0``); for stochastic dynamics the
  causal form avoids the 2008 model's dependence of the policy on future transition outcomes. The
  objective maximised is the dual ``L(theta) = theta' mu_E - sum_s p_0(s) V_0(s)``, the expert's mean
  (discounted) log-likelihood ``sum_t gamma^t log pi_t(a_t|s_t)`` in expectation over the dynamics
  when the expert starts are drawn from ``p_0`` (exactly, with deterministic dynamics).
* **Sampled** (:class:`SampledMaxEntIRL`, continuous states and actions): the partition function is
  estimated by importance sampling over trajectories ``tau_i ~ q`` of a sampling policy, as in
  Boularias, Kober & Peters 2011, AISTATS, "Relative Entropy Inverse Reinforcement Learning", Eq. 7-8,
  and Finn, Levine & Abbeel 2016, ICML, "Guided Cost Learning", Eq. 3-4 (dynamics cancel in the
  ratio):

      Z(theta) ≈ 1/N sum_i exp(theta' f_i) u(tau_i) / q(tau_i),
      grad L(theta) = mu_E - sum_i w_i f_i,   w = softmax(theta' f_i + log u_i - log q_i),

  with ``q(tau) = prod_t pi_q(a_t|s_t)`` and ``u`` a reference policy's density (Boularias: uniform;
  Finn: Lebesgue on the actions, ``log u = 0``, the default).

Both maximise a concave objective minus ``l2/2 ||theta||^2`` (``MaxEntIRLConfig.l2``, default
1e-3) by gradient ascent, Adam or L-BFGS (scipy), recording per iteration the gradient norm, the
feature gap ``||mu_E - E_theta[f]||_inf`` and the log-likelihood. A reward with a constant feature
(or one-hot state features summing to 1 over a fixed horizon) is identified only up to that
direction; ``l2`` picks the smallest such ``theta``.

Without ``l2`` the objective has a maximiser only when ``mu_E`` lies inside the set of feature
expectations that policies from ``p_0`` reach. The ``mu_E`` of a few demonstrations generally lies
outside it (their starts and transitions are a sample, not ``p_0`` and ``P``), and then the objective
rises without bound along a direction that separates ``mu_E`` from that set; a deterministic
expert puts ``mu_E`` on its boundary, with the supremum at infinity. ``l2 > 0`` makes the objective
strongly concave, so it has exactly one maximiser; a fit whose reward ``|theta' phi|`` still passes
``MaxEntIRLConfig.max_reward`` stops with :class:`MaxEntIRLDivergenceError`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np
import scipy.optimize
import scipy.sparse
import scipy.sparse.linalg
import torch
from scipy.special import logsumexp, softmax

from imitation.demonstrations import Demonstrations, expert_name, record_episodes
from mbpg.interfaces import StochasticPolicy
from mbpg.learners.base import check_positive
from planners.tabular import TabularModel, transition_matrix

OPTIMIZERS = ("gradient", "adam", "lbfgs")
_ULPS = 16  # soft value iteration's floor on a sweep's change, in float64 spacings of max |V|


@dataclass(frozen=True)
class MaxEntIRLConfig:
    """Settings of :class:`MaxEntIRL` and :class:`SampledMaxEntIRL`."""

    optimizer: Literal["gradient", "adam", "lbfgs"] = "lbfgs"
    """``"gradient"`` (plain ascent ``theta += learning_rate * grad``, Ziebart 2008), ``"adam"`` or
    ``"lbfgs"`` (scipy's L-BFGS-B on the negated objective)."""
    learning_rate: float = 0.1
    """Step size of ``"gradient"`` and ``"adam"``."""
    iterations: int = 500
    """Most optimiser iterations."""
    tolerance: float = 1e-6
    """Stop once the gradient's Euclidean norm (with the ``l2`` term) is at most this."""
    l2: float = 1e-3
    """Weight of ``-l2/2 ||theta||^2`` in the objective (>= 0). The default keeps the objective
    bounded (see the module docstring) and moves the fit's feature expectations by ``l2 theta``
    (the stationarity condition ``mu_E - E_theta[f] = l2 theta``); 0 is the unregularised MaxEnt
    objective of Ziebart 2008, which has a maximiser only when ``mu_E`` is interior."""
    value_tolerance: float = 1e-12
    """Discounted soft value iteration stops when ``V`` is within this of its fixed point (sup norm,
    by the contraction bound ``gamma / (1 - gamma) max |V_new - V|``), or as close as float64
    resolves ``V`` where that is coarser (see :func:`soft_value_iteration`)."""
    max_value_iterations: int = 100_000
    """Most sweeps of discounted soft value iteration (raises if not converged)."""
    max_reward: float = 1e6
    """Largest ``max |theta' phi|`` (per step; per trajectory for :class:`SampledMaxEntIRL`) an
    iterate may reach; beyond it the fit stops with :class:`MaxEntIRLDivergenceError` (a diverging
    objective, see the module docstring)."""

    def __post_init__(self) -> None:
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(
                f"MaxEntIRLConfig.optimizer: expected one of {OPTIMIZERS}, got {self.optimizer!r}"
            )
        check_positive(self, "learning_rate", "tolerance", "value_tolerance", "max_reward")
        check_positive(self, "iterations", "max_value_iterations", integer=True)
        if not (isinstance(self.l2, (int, float)) and np.isfinite(self.l2) and self.l2 >= 0):
            raise ValueError(f"MaxEntIRLConfig.l2: expected a finite value >= 0, got {self.l2!r}")


@dataclass(frozen=True)
class TabularMDP:
    """A reward-free tabular MDP with features, for :class:`MaxEntIRL`.

    * ``transitions``: ``P(s'|s, a)`` as a dense array ``[S, A, S]`` or a scipy sparse matrix
      ``[S * A, S]`` (row ``s * A + a``);
    * ``features``: ``phi`` of states ``[S, K]`` or of state-action pairs ``[S, A, K]``;
    * ``start``: ``p_0 [S]``;
    * ``horizon``: ``T`` steps (rewards ``r(s_t, a_t)``, ``t < T``), or None for the infinite
      discounted horizon (then ``discount < 1``);
    * ``discount``: ``gamma`` in (0, 1].
    """

    transitions: Any
    features: np.ndarray
    start: np.ndarray
    horizon: int | None = None
    discount: float = 1.0

    def __post_init__(self) -> None:
        P2, S, A = transition_matrix(self.transitions)
        phi = np.asarray(self.features, dtype=np.float64)
        if phi.ndim == 2 and phi.shape[0] == S:
            phi_sa = np.broadcast_to(phi[:, None, :], (S, A, phi.shape[1]))
        elif phi.ndim == 3 and phi.shape[:2] == (S, A):
            phi_sa = phi
        else:
            raise ValueError(
                f"features: expected [S, K] = [{S}, K] or [S, A, K] = [{S}, {A}, K], got {phi.shape}"
            )
        if not np.all(np.isfinite(phi)):
            raise ValueError("features: NaN or inf")
        p0 = np.asarray(self.start, dtype=np.float64)
        if p0.shape != (S,) or p0.min() < 0 or not np.isclose(p0.sum(), 1.0, atol=1e-8):
            raise ValueError(f"start: expected a distribution over the {S} states, got {p0!r}")
        if not (isinstance(self.discount, (int, float)) and 0.0 < self.discount <= 1.0):
            raise ValueError(f"discount: expected a value in (0, 1], got {self.discount!r}")
        if self.horizon is None:
            if self.discount >= 1.0:
                raise ValueError("horizon: None (infinite) needs discount < 1, got discount 1")
        elif (
            isinstance(self.horizon, bool)
            or not isinstance(self.horizon, (int, np.integer))
            or self.horizon < 1
        ):
            raise ValueError(f"horizon: expected a positive integer or None, got {self.horizon!r}")
        object.__setattr__(self, "features", phi)
        object.__setattr__(self, "start", p0)
        object.__setattr__(self, "_P2", P2)
        object.__setattr__(self, "_phi_sa", phi_sa)

    @classmethod
    def from_model(
        cls, model: TabularModel, *, horizon: int | None = None, features: Any = None
    ) -> TabularMDP:
        """The MDP of a :class:`planners.TabularModel` (transitions, start, discount), with its
        features or ``features`` (``[S, K]`` or ``[S, A, K]``) and the infinite discounted horizon
        or ``horizon`` steps."""
        phi = model.features if features is None else features
        if phi is None:
            raise ValueError("features: the model has none; pass features=[S, K] or [S, A, K]")
        return cls(model.transitions, phi, model.start_distribution, horizon=horizon, discount=model.discount)

    @property
    def num_states(self) -> int:
        return self._phi_sa.shape[0]

    @property
    def num_actions(self) -> int:
        return self._phi_sa.shape[1]

    @property
    def num_features(self) -> int:
        return self._phi_sa.shape[2]

    @property
    def state_features(self) -> bool:
        """Whether ``phi`` depends on the state only (``[S, K]``)."""
        return self.features.ndim == 2

    def reward(self, theta: Any) -> np.ndarray:
        """``r(s, a) = theta' phi(s, a)``: ``[S, A]``."""
        theta = _theta(theta, self.num_features)
        return self._phi_sa @ theta

    def expected_next(self, values: np.ndarray) -> np.ndarray:
        """``sum_s' P(s'|s, a) V(s')`` for ``values [S]``: ``[S, A]``."""
        return np.asarray(self._P2 @ values).reshape(self.num_states, self.num_actions)

    def propagate(self, occupancy: np.ndarray) -> np.ndarray:
        """``d'(s') = sum_{s,a} d(s, a) P(s'|s, a)`` for ``occupancy [S, A]``: ``[S]``."""
        return np.asarray(self._P2.T @ occupancy.reshape(-1)).ravel()


@dataclass(frozen=True)
class SoftValues:
    """Soft value iteration's output: finite horizon ``q [T, S, A]``, ``v [T, S]``, ``policy [T, S, A]``
    (time-indexed); discounted ``q [S, A]``, ``v [S]``, ``policy [S, A]``; ``sweeps`` done."""

    q: np.ndarray
    v: np.ndarray
    policy: np.ndarray
    sweeps: int


def soft_value_iteration(
    mdp: TabularMDP,
    reward: Any,
    *,
    tolerance: float = 1e-10,
    max_iterations: int = 100_000,
    initial: np.ndarray | None = None,
) -> SoftValues:
    """Soft (log-sum-exp) Bellman backups of ``reward`` (``[S]`` or ``[S, A]``) on ``mdp``.

    Finite horizon: ``V_T = 0`` and ``T`` backward sweeps. Discounted: sweeps from ``initial``
    (zeros) until the contraction bound ``gamma / (1 - gamma) max |V_new - V|`` on the distance to the
    fixed point is at most ``tolerance``, or the sweep changed ``V`` by at most 16 float64 spacings
    of ``max |V|`` (rounding alone changes it by a few: an absolute tolerance below that spacing is
    never met); ``RuntimeError`` if ``max_iterations`` run out.
    """
    S, A = mdp.num_states, mdp.num_actions
    r = np.asarray(reward, dtype=np.float64)
    if r.shape == (S,):
        r = np.broadcast_to(r[:, None], (S, A))
    if r.shape != (S, A):
        raise ValueError(f"reward: expected [S] = [{S}] or [S, A] = [{S}, {A}], got {r.shape}")
    gamma = mdp.discount
    if mdp.horizon is not None:
        T = int(mdp.horizon)
        q, v = np.empty((T, S, A)), np.empty((T, S))
        nxt = np.zeros(S)
        for t in range(T - 1, -1, -1):
            q[t] = r + gamma * mdp.expected_next(nxt)
            v[t] = logsumexp(q[t], axis=1)
            nxt = v[t]
        return SoftValues(q, v, np.exp(q - v[:, :, None]), T)
    v = np.zeros(S) if initial is None else np.asarray(initial, dtype=np.float64).copy()
    for sweep in range(1, max_iterations + 1):
        q = r + gamma * mdp.expected_next(v)
        top = q.max(axis=1)  # logsumexp over actions (q is finite), without scipy's per-call overhead
        new = top + np.log(np.exp(q - top[:, None]).sum(axis=1))
        delta = np.abs(new - v).max()
        v = new
        # No tighter than float64 resolves V: sweeps change V by rounding alone at a few ulps.
        bound = max(
            tolerance, _ULPS * np.finfo(np.float64).eps * float(np.abs(v).max()) * gamma / (1 - gamma)
        )
        if delta * gamma / (1.0 - gamma) <= bound:
            return SoftValues(q, v, np.exp(q - v[:, None]), sweep)
    raise RuntimeError(
        f"soft_value_iteration: not converged after {max_iterations} sweeps (last change {delta:.3g}, "
        f"needs gamma / (1 - gamma) * change <= {bound:.3g}); raise max_value_iterations or lower the "
        "discount"
    )


def expected_visitation(mdp: TabularMDP, policy: np.ndarray) -> np.ndarray:
    """Expected discounted state-action visitation ``D(s, a) = sum_t gamma^t P(s_t = s, a_t = a)``
    under ``policy`` (``[T, S, A]`` for a finite horizon, ``[S, A]`` for the discounted one): ``[S, A]``.

    Sums to ``sum_{t<T} gamma^t`` (finite) or ``1 / (1 - gamma)`` (discounted). Finite horizon: the
    forward pass of Ziebart 2008 Algorithm 1; discounted: the linear system
    ``(I - gamma P_pi') d = p_0``, ``D(s, a) = d(s) pi(a|s)``.
    """
    S, A, gamma = mdp.num_states, mdp.num_actions, mdp.discount
    pi = np.asarray(policy, dtype=np.float64)
    if mdp.horizon is not None:
        T = int(mdp.horizon)
        if pi.shape != (T, S, A):
            raise ValueError(f"policy: expected [T, S, A] = {(T, S, A)} for a finite horizon, got {pi.shape}")
        d, total = mdp.start.copy(), np.zeros((S, A))
        for t in range(T):
            occ = d[:, None] * pi[t]
            total += gamma**t * occ
            d = mdp.propagate(occ)
        return total
    if pi.shape != (S, A):
        raise ValueError(f"policy: expected [S, A] = {(S, A)} for the discounted horizon, got {pi.shape}")
    P2 = mdp._P2
    if scipy.sparse.issparse(P2):
        Pi = scipy.sparse.csr_matrix(
            (pi.ravel(), (np.repeat(np.arange(S), A), np.arange(S * A))), shape=(S, S * A)
        )
        M = scipy.sparse.identity(S, format="csc") - gamma * (Pi @ P2).T.tocsc()
        d = scipy.sparse.linalg.spsolve(M, mdp.start)
    else:
        P_pi = np.einsum("sa,sat->st", pi, P2.reshape(S, A, S))
        d = np.linalg.solve(np.eye(S) - gamma * P_pi.T, mdp.start)
    return d[:, None] * pi


def _theta(theta: Any, K: int) -> np.ndarray:
    arr = np.asarray(theta, dtype=np.float64)
    if arr.shape != (K,):
        raise ValueError(f"theta: expected shape ({K},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"theta: NaN or inf in {arr}")
    return arr


@dataclass(frozen=True)
class OptimisationTrace:
    """Per evaluated iterate (the first is ``theta0``, the last the returned ``theta``)."""

    gradient_norm: tuple[float, ...]
    """Euclidean norm of the objective's gradient (with the ``l2`` term)."""
    feature_gap: tuple[float, ...]
    """``||mu_E - E_theta[f]||_inf``."""
    log_likelihood: tuple[float, ...]
    """The objective without the ``l2`` term, ``theta' mu_E - sum_s p_0(s) V(s)``: the expert's
    expected log-likelihood (<= 0) when ``mu_E`` is the feature expectation of a policy from ``p_0``;
    the ``mu_E`` of a few demonstrations generally is not, and there it can exceed 0."""


class MaxEntIRLDivergenceError(RuntimeError):
    """The fit diverged: an iterate's reward passed ``MaxEntIRLConfig.max_reward`` or its objective
    was not finite. ``theta [K]`` is that iterate, ``log_likelihood`` the objective (without ``l2``)
    of the last finite iterate, ``evaluations`` how many points were evaluated, ``trace`` the
    :class:`OptimisationTrace` so far."""

    def __init__(
        self, message: str, *, theta: np.ndarray, log_likelihood: float, evaluations: int, trace: Any
    ) -> None:
        super().__init__(message)
        self.theta, self.log_likelihood = theta, log_likelihood
        self.evaluations, self.trace = evaluations, trace


def _maximise(
    evaluate: Callable[[np.ndarray], tuple[float, np.ndarray]],
    theta0: np.ndarray,
    cfg: MaxEntIRLConfig,
    reward_scale: Callable[[np.ndarray], float],
    name: str,
) -> tuple[np.ndarray, OptimisationTrace, bool]:
    """Maximise ``value(theta) - l2/2 ||theta||^2``; ``evaluate`` returns ``(value, mu_E - E_theta[f])``.

    ``reward_scale(theta)`` is the largest ``|theta' phi|``: past ``cfg.max_reward`` (checked before
    ``evaluate``, whose soft values grow with it), or a non-finite objective, raises
    :class:`MaxEntIRLDivergenceError`.
    """
    norms: list[float] = []
    gaps: list[float] = []
    values: list[float] = []
    cache: dict[bytes, tuple[float, np.ndarray]] = {}
    recorded: list[bytes] = []
    evaluations = [0]
    last_value = [float("nan")]

    def diverged(theta: np.ndarray, why: str) -> MaxEntIRLDivergenceError:
        value = last_value[0]
        seen = f"; the last finite iterate's log-likelihood was {value:.3g}" if np.isfinite(value) else ""
        if value > 0:
            seen += " (> 0: the objective is rising without bound)"
        return MaxEntIRLDivergenceError(
            f"{name}: the fit diverges after {evaluations[0]} evaluations: {why}{seen}. With "
            f"l2={cfg.l2:g} the objective has no maximiser for these expert feature expectations (a "
            "few demonstrations, whose mu_E no policy from the start distribution matches, or a "
            "deterministic expert): set MaxEntIRLConfig.l2 > 0 (the default is 1e-3)",
            theta=theta.copy(),
            log_likelihood=value,
            evaluations=evaluations[0],
            trace=trace(),
        )

    def point(theta: np.ndarray) -> tuple[float, np.ndarray]:
        key = theta.tobytes()
        if key not in cache:
            scale = float(reward_scale(theta)) if np.all(np.isfinite(theta)) else float("inf")
            if not scale <= cfg.max_reward:
                raise diverged(theta, f"max |theta' phi| = {scale:.3g} > max_reward={cfg.max_reward:g}")
            if len(cache) > 8:  # only the latest points are looked up again (L-BFGS's callback)
                cache.clear()
            value, gap = evaluate(theta)
            evaluations[0] += 1
            if not (np.isfinite(value) and np.all(np.isfinite(gap))):
                raise diverged(theta, f"the objective or its gradient is not finite (objective {value})")
            last_value[0] = float(value)
            cache[key] = value, gap
        return cache[key]

    def objective(theta: np.ndarray) -> tuple[float, np.ndarray]:
        value, gap = point(theta)
        return value - 0.5 * cfg.l2 * float(theta @ theta), gap - cfg.l2 * theta

    def record(theta: np.ndarray) -> float:
        value, gap = point(theta)
        norms.append(float(np.linalg.norm(gap - cfg.l2 * theta)))
        gaps.append(float(np.abs(gap).max()))
        values.append(float(value))
        recorded.append(theta.tobytes())
        return norms[-1]

    def trace() -> OptimisationTrace:
        return OptimisationTrace(tuple(norms), tuple(gaps), tuple(values))

    theta = np.asarray(theta0, dtype=np.float64).copy()
    if record(theta) <= cfg.tolerance:
        return theta, trace(), True
    if cfg.optimizer == "lbfgs":

        def negated(x: np.ndarray) -> tuple[float, np.ndarray]:
            f, g = objective(np.asarray(x, dtype=np.float64))
            return -f, -g

        res = scipy.optimize.minimize(
            negated,
            theta,
            jac=True,
            method="L-BFGS-B",
            callback=lambda x: record(np.asarray(x, dtype=np.float64)),
            # gtol bounds the largest component; the stopping rule here is on the Euclidean norm.
            options={"maxiter": cfg.iterations, "gtol": cfg.tolerance / np.sqrt(len(theta)), "ftol": 1e-15},
        )
        theta = np.asarray(res.x, dtype=np.float64)
        if recorded[-1] != theta.tobytes():
            record(theta)
        return theta, trace(), norms[-1] <= cfg.tolerance
    m, v = np.zeros_like(theta), np.zeros_like(theta)
    for i in range(cfg.iterations):
        _, grad = objective(theta)
        if cfg.optimizer == "gradient":
            theta = theta + cfg.learning_rate * grad
        else:  # Adam (Kingma & Ba 2015, Algorithm 1), ascending
            m = 0.9 * m + 0.1 * grad
            v = 0.999 * v + 0.001 * grad**2
            mhat, vhat = m / (1 - 0.9 ** (i + 1)), v / (1 - 0.999 ** (i + 1))
            theta = theta + cfg.learning_rate * mhat / (np.sqrt(vhat) + 1e-8)
        if record(theta) <= cfg.tolerance:
            return theta, trace(), True
    return theta, trace(), False


def _episodes(trajectories: Any, what: str) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """``Demonstrations`` or a sequence of state arrays / ``(observations, actions)`` pairs, as pairs."""
    if isinstance(trajectories, Demonstrations):
        out = []
        for start, length in zip(trajectories.episode_starts, trajectories.episode_lengths, strict=True):
            rows = slice(int(start), int(start + length))
            out.append((trajectories.observations[rows], trajectories.actions[rows]))
        return out
    if isinstance(trajectories, (str, bytes)) or not isinstance(trajectories, Sequence) or not trajectories:
        raise TypeError(
            f"{what}: expected Demonstrations or a non-empty sequence of trajectories (state arrays or "
            f"(observations, actions) pairs), got {type(trajectories).__name__}"
        )
    out = []
    for i, tr in enumerate(trajectories):
        if isinstance(tr, tuple):
            if len(tr) != 2:
                raise ValueError(
                    f"{what}[{i}]: expected an (observations, actions) pair, got {len(tr)} items"
                )
            obs, act = np.asarray(tr[0]), np.asarray(tr[1])
            if len(obs) != len(act) or len(obs) == 0:
                raise ValueError(
                    f"{what}[{i}]: expected as many actions as observations (>= 1), got "
                    f"{len(obs)} and {len(act)}"
                )
            out.append((obs, act))
        else:
            obs = np.asarray(tr)
            if len(obs) == 0:
                raise ValueError(f"{what}[{i}]: an empty trajectory")
            out.append((obs, None))
    return out


@dataclass(frozen=True)
class MaxEntIRLResult:
    """What :meth:`MaxEntIRL.fit` found.

    * ``theta [K]``, ``reward [S, A]`` (``theta' phi``);
    * ``policy``: the MaxEnt policy of ``theta`` (``[T, S, A]`` or ``[S, A]``), ``values`` its
      :class:`SoftValues`;
    * ``visitation [S, A]``: its expected discounted state-action visitation;
    * ``feature_expectations [K]`` (``E_theta[f]``) and ``expert_feature_expectations [K]`` (``mu_E``);
    * ``trace``: :class:`OptimisationTrace`; ``converged``: gradient norm <= tolerance at the end.
    """

    theta: np.ndarray
    reward: np.ndarray
    policy: np.ndarray
    values: SoftValues
    visitation: np.ndarray
    feature_expectations: np.ndarray
    expert_feature_expectations: np.ndarray
    trace: OptimisationTrace
    converged: bool

    @property
    def state_visitation(self) -> np.ndarray:
        """``[S]``: the visitation summed over actions."""
        return self.visitation.sum(axis=1)


class MaxEntIRL:
    """Tabular maximum-(causal-)entropy IRL on a :class:`TabularMDP` (see the module docstring)."""

    name = "MaxEntIRL"

    def __init__(self, mdp: TabularMDP | TabularModel, config: MaxEntIRLConfig | None = None) -> None:
        if isinstance(mdp, TabularModel):  # its features, the infinite discounted horizon
            mdp = TabularMDP.from_model(mdp)
        if not isinstance(mdp, TabularMDP):
            raise TypeError(f"mdp: expected TabularMDP or planners.TabularModel, got {type(mdp).__name__}")
        self.mdp = mdp
        self.config = MaxEntIRLConfig() if config is None else config
        if not isinstance(self.config, MaxEntIRLConfig):
            raise TypeError(f"config: expected MaxEntIRLConfig, got {type(self.config).__name__}")
        self._warm: np.ndarray | None = None

    def expert_feature_expectations(self, trajectories: Any) -> np.ndarray:
        """``mu_E = mean_tau sum_t gamma^t phi(s_t, a_t)``: ``[K]``.

        ``trajectories``: :class:`Demonstrations` on a Discrete observation (and action) space, or a
        sequence of state-index arrays (state features only) or ``(states, actions)`` pairs. With a
        finite horizon every trajectory must have ``T`` steps. In the discounted case a trajectory of
        ``L`` steps has its weights ``gamma^t`` scaled by ``(1 / (1 - gamma)) / sum_{t<L} gamma^t``,
        so that it carries the model's discounted mass ``1 / (1 - gamma)`` (its observed steps stand
        for the unobserved tail, a bias of order ``gamma^L`` either way): the plain truncated sum is
        ``gamma^L / (1 - gamma)`` short of every policy's, and for features that sum to a constant
        in every state (one-hot, macrocells) the objective then rises without bound as every
        reward is lowered.
        """
        mdp = self.mdp
        if isinstance(trajectories, Demonstrations):
            for what, spec in (
                ("observation", trajectories.observation_space),
                ("action", trajectories.action_space),
            ):
                if spec.kind != "discrete":
                    raise ValueError(
                        f"trajectories: expected a Discrete {what} space (states), got {spec.kind}"
                    )
            obs_start = trajectories.observation_space.start
            pairs = [(o.astype(np.int64) - obs_start, a) for o, a in _episodes(trajectories, "trajectories")]
        else:
            pairs = _episodes(trajectories, "trajectories")
        total = np.zeros(mdp.num_features)
        for i, (states, actions) in enumerate(pairs):
            s = np.asarray(states)
            if (
                s.ndim != 1
                or not np.issubdtype(s.dtype, np.integer)
                or s.min() < 0
                or s.max() >= mdp.num_states
            ):
                raise ValueError(
                    f"trajectories[{i}]: expected state indices in [0, {mdp.num_states}), got {s!r}"
                )
            if mdp.horizon is not None and len(s) != mdp.horizon:
                raise ValueError(
                    f"trajectories[{i}]: expected {mdp.horizon} steps (the horizon), got {len(s)}"
                )
            w = mdp.discount ** np.arange(len(s))
            if mdp.horizon is None:
                w = w / (w.sum() * (1.0 - mdp.discount))
            if mdp.state_features:
                total += w @ mdp.features[s]
                continue
            if actions is None:
                raise ValueError(
                    f"trajectories[{i}]: state-action features need actions; pass (states, actions) pairs"
                )
            a = np.asarray(actions).astype(np.int64)
            if a.shape != s.shape or a.min() < 0 or a.max() >= mdp.num_actions:
                raise ValueError(
                    f"trajectories[{i}]: expected action indices in [0, {mdp.num_actions}) per state"
                )
            total += w @ mdp.features[s, a]
        return total / len(pairs)

    def evaluate(
        self, theta: Any, expert_features: np.ndarray
    ) -> tuple[float, np.ndarray, SoftValues, np.ndarray]:
        """At ``theta``: ``(log-likelihood, mu_E - E_theta[f], soft values, visitation [S, A])``."""
        mdp, cfg = self.mdp, self.config
        theta = _theta(theta, mdp.num_features)
        values = soft_value_iteration(
            mdp,
            mdp.reward(theta),
            tolerance=cfg.value_tolerance,
            max_iterations=cfg.max_value_iterations,
            initial=self._warm,
        )
        v0 = values.v[0] if mdp.horizon is not None else values.v
        if mdp.horizon is None:
            self._warm = values.v  # the next theta is close: start its sweeps here
        D = expected_visitation(mdp, values.policy)
        mu = np.einsum("sa,sak->k", D, mdp._phi_sa)
        return float(theta @ expert_features - mdp.start @ v0), expert_features - mu, values, D

    def fit(
        self,
        trajectories: Any = None,
        *,
        expert_features: Any = None,
        theta0: Any = None,
    ) -> MaxEntIRLResult:
        """Fit ``theta`` to ``trajectories`` (see :meth:`expert_feature_expectations`) or, instead, to
        given ``expert_features`` ``mu_E [K]``; from ``theta0`` (zeros)."""
        if (trajectories is None) == (expert_features is None):
            raise ValueError("fit: pass exactly one of trajectories and expert_features")
        K = self.mdp.num_features
        if expert_features is None:
            mu_E = self.expert_feature_expectations(trajectories)
        else:
            mu_E = np.asarray(expert_features, dtype=np.float64)
            if mu_E.shape != (K,) or not np.all(np.isfinite(mu_E)):
                raise ValueError(f"expert_features: expected finite values of shape ({K},), got {mu_E!r}")
        theta0 = np.zeros(K) if theta0 is None else _theta(theta0, K)
        self._warm = None
        theta, trace, converged = _maximise(
            lambda th: self.evaluate(th, mu_E)[:2],
            theta0,
            self.config,
            lambda th: float(np.abs(self.mdp._phi_sa @ th).max()),
            self.name,
        )
        _, gap, values, D = self.evaluate(theta, mu_E)
        return MaxEntIRLResult(
            theta=theta,
            reward=self.mdp.reward(theta),
            policy=values.policy,
            values=values,
            visitation=D,
            feature_expectations=mu_E - gap,
            expert_feature_expectations=mu_E,
            trace=trace,
            converged=converged,
        )


# ----------------------------------------------------------------------------------------------
# Sample-based MaxEnt IRL for continuous states and actions


def sample_trajectories(
    policy: StochasticPolicy,
    env: Any,
    *,
    episodes: int,
    seed: int | None,
    num_envs: int = 1,
    **env_kwargs: Any,
) -> tuple[Demonstrations, np.ndarray]:
    """``episodes`` complete episodes of the stochastic ``policy`` (sampled, not its mode) on ``env``
    (an id made with ``env_kwargs``, an ``Env`` or a ``VectorEnv``, as :class:`mbpg.rollout.Sampler`
    takes it), and each episode's ``log q(tau) = sum_t log pi(a_t|s_t)``: ``(Demonstrations, [E])``."""
    if not isinstance(policy, StochasticPolicy):
        raise TypeError(
            f"policy: expected a StochasticPolicy (its log-probabilities are needed), got {policy!r}"
        )
    demos, eps = record_episodes(
        policy,
        env,
        episodes=episodes,
        seed=seed,
        num_envs=num_envs,
        deterministic=False,
        name=expert_name(policy),
        env_kwargs=env_kwargs,
    )
    return demos, np.where(eps.mask, eps.log_probs, 0.0).sum(axis=1)


def trajectory_log_probs(policy: StochasticPolicy, trajectories: Any) -> np.ndarray:
    """``log pi(tau) = sum_t log pi(a_t|s_t)`` of each ``(observations, actions)`` trajectory (or
    :class:`Demonstrations` episode) under the stochastic ``policy``: ``[N]``."""
    if not isinstance(policy, StochasticPolicy):
        raise TypeError(f"policy: expected a StochasticPolicy, got {policy!r}")
    out = []
    for i, (obs, act) in enumerate(_episodes(trajectories, "trajectories")):
        if act is None:
            raise ValueError(f"trajectories[{i}]: expected an (observations, actions) pair, got states only")
        dtype = policy._dtype()
        with torch.no_grad():
            if isinstance(policy.action_space, gym.spaces.Discrete):
                a = torch.as_tensor(np.asarray(act).astype(np.int64))
            else:
                a = torch.as_tensor(np.asarray(act).reshape(len(act), -1), dtype=dtype)
            o = np.asarray(obs)
            o = torch.as_tensor(
                o.astype(np.int64) if isinstance(policy.observation_space, gym.spaces.Discrete) else o
            )
            out.append(float(policy.log_prob(o, a).sum()))
    return np.array(out)


def mixture_log_probs(
    policies: Sequence[StochasticPolicy], counts: Sequence[int], trajectories: Any
) -> np.ndarray:
    """``log q(tau)`` of the mixture ``q = sum_k (n_k / n) pi_k`` for samples of which ``counts[k]``
    were drawn from ``policies[k]`` (the balance heuristic, Veach & Guibas 1995; guided cost learning
    fuses its samples from all past policies this way): ``[N]``. A mixture of broad and narrow
    policies lets the background samples cover the expert, which one sampling policy rarely does."""
    if len(policies) != len(counts) or not policies:
        raise ValueError(
            f"policies, counts: expected as many counts as policies (>= 1), got {len(policies)} and "
            f"{len(counts)}"
        )
    n = np.asarray(counts, dtype=np.float64)
    if np.any(n <= 0):
        raise ValueError(f"counts: expected positive sample counts, got {list(counts)}")
    lp = np.stack([trajectory_log_probs(p, trajectories) for p in policies])  # [K, N]
    return logsumexp(lp + np.log(n / n.sum())[:, None], axis=0)


@dataclass(frozen=True)
class SampledMaxEntIRLResult:
    """What :meth:`SampledMaxEntIRL.fit` found.

    * ``theta [K]``; ``expert_feature_expectations [K]`` (``mu_E``);
    * ``feature_expectations [K]``: ``sum_i w_i f_i``, the importance-sampled ``E_theta[f]``;
    * ``weights [N]``: the normalised importance weights ``w_i`` at ``theta``;
      ``effective_sample_size``: ``1 / sum_i w_i^2`` (Kong 1992), how many samples carry the estimate;
    * ``trace``: :class:`OptimisationTrace`; ``converged``.
    """

    theta: np.ndarray
    expert_feature_expectations: np.ndarray
    feature_expectations: np.ndarray
    weights: np.ndarray
    effective_sample_size: float
    trace: OptimisationTrace
    converged: bool


class SampledMaxEntIRL:
    """Sample-based MaxEnt IRL (relative-entropy IRL / guided cost learning's IS estimate, module docstring).

    ``features(observations [B, ...], actions [B, ...]) -> [B, K]`` (numpy) defines
    ``r(s, a) = theta' phi(s, a)``; trajectory features are ``f = sum_t discount^t phi(s_t, a_t)``.
    """

    name = "SampledMaxEntIRL"

    def __init__(
        self,
        features: Callable[[np.ndarray, np.ndarray], np.ndarray],
        *,
        discount: float = 1.0,
        config: MaxEntIRLConfig | None = None,
    ) -> None:
        if not callable(features):
            raise TypeError(
                f"features: expected a callable (observations, actions) -> [B, K], got {features!r}"
            )
        if not (isinstance(discount, (int, float)) and 0.0 < discount <= 1.0):
            raise ValueError(f"discount: expected a value in (0, 1], got {discount!r}")
        self.features, self.discount = features, float(discount)
        self.config = MaxEntIRLConfig() if config is None else config
        if not isinstance(self.config, MaxEntIRLConfig):
            raise TypeError(f"config: expected MaxEntIRLConfig, got {type(self.config).__name__}")

    def trajectory_features(self, trajectories: Any, *, what: str = "trajectories") -> np.ndarray:
        """``f_tau = sum_t discount^t phi(s_t, a_t)`` of each trajectory: ``[N, K]``."""
        rows = []
        for i, (obs, act) in enumerate(_episodes(trajectories, what)):
            if act is None:
                raise ValueError(f"{what}[{i}]: expected an (observations, actions) pair, got states only")
            phi = np.asarray(self.features(obs, act), dtype=np.float64)
            if phi.ndim != 2 or phi.shape[0] != len(obs):
                raise ValueError(
                    f"features: expected [{len(obs)}, K] for a trajectory of {len(obs)} steps, "
                    f"got {phi.shape}"
                )
            if not np.all(np.isfinite(phi)):
                raise ValueError(f"features: NaN or inf on {what}[{i}]")
            rows.append(self.discount ** np.arange(len(obs)) @ phi)
        K = {len(r) for r in rows}
        if len(K) != 1:
            raise ValueError(f"features: expected the same K on every trajectory, got {sorted(K)}")
        return np.stack(rows)

    def reward(self, theta: Any, observations: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """``theta' phi(s, a)`` per row: ``[B]``."""
        phi = np.asarray(self.features(observations, actions), dtype=np.float64)
        return phi @ _theta(theta, phi.shape[1])

    def fit(
        self,
        expert: Any,
        samples: Any,
        sample_log_probs: Any,
        *,
        reference_log_probs: Any = None,
        theta0: Any = None,
    ) -> SampledMaxEntIRLResult:
        """Fit ``theta`` to ``expert`` trajectories with background ``samples`` drawn from ``q``.

        ``expert``, ``samples``: :class:`Demonstrations` or sequences of ``(observations, actions)``;
        ``sample_log_probs [N]``: ``log q(tau_i)`` of each sample under the policy that drew it (see
        :func:`sample_trajectories`); ``reference_log_probs [N]``: ``log u(tau_i)`` of the reference
        measure (default 0, Lebesgue / counting measure on the actions).
        """
        mu_E = self.trajectory_features(expert, what="expert").mean(axis=0)
        F = self.trajectory_features(samples, what="samples")
        N, K = F.shape
        if len(mu_E) != K:
            raise ValueError(f"features: expert and samples give K = {len(mu_E)} and {K}")
        log_q = np.asarray(sample_log_probs, dtype=np.float64)
        if log_q.shape != (N,) or not np.all(np.isfinite(log_q)):
            raise ValueError(
                f"sample_log_probs: expected {N} finite values (one per sample), got shape {log_q.shape}"
            )
        log_u = (
            np.zeros(N) if reference_log_probs is None else np.asarray(reference_log_probs, dtype=np.float64)
        )
        if log_u.shape != (N,) or not np.all(np.isfinite(log_u)):
            raise ValueError(f"reference_log_probs: expected {N} finite values, got shape {log_u.shape}")
        offset = log_u - log_q

        def evaluate(theta: np.ndarray) -> tuple[float, np.ndarray]:
            logits = F @ theta + offset
            w = softmax(logits)
            return float(theta @ mu_E - (logsumexp(logits) - np.log(N))), mu_E - w @ F

        theta0 = np.zeros(K) if theta0 is None else _theta(theta0, K)
        theta, trace, converged = _maximise(
            evaluate, theta0, self.config, lambda th: float(np.abs(F @ th).max()), self.name
        )
        w = softmax(F @ theta + offset)
        return SampledMaxEntIRLResult(
            theta=theta,
            expert_feature_expectations=mu_E,
            feature_expectations=w @ F,
            weights=w,
            effective_sample_size=float(1.0 / np.sum(w**2)),
            trace=trace,
            converged=converged,
        )
