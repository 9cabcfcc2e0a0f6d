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
* **Sampled** (:class:`SampledMaxEntIRL`, continuous states and actions, in
  :mod:`imitation.sampled_maxent_irl`, re-exported here): the partition function estimated by
  importance sampling over trajectories of a sampling policy (Boularias et al. 2011, Eq. 7-8; Finn
  et al. 2016, Eq. 3-4).

Both maximise a concave objective minus ``l2/2 ||theta||^2`` (``MaxEntIRLConfig.l2``, default 1e-3)
by gradient ascent, Adam or L-BFGS (scipy; :mod:`imitation.maxent_fit`), recording per iteration the
gradient norm, the feature gap ``||mu_E - E_theta[f]||_inf`` and the log-likelihood. A reward with a
constant feature (or one-hot state features summing to 1 over a fixed horizon) is identified only up
to that direction; ``l2`` picks the smallest such ``theta``.

Without ``l2`` the objective has a maximiser only when ``mu_E`` lies inside the set of feature
expectations that policies from ``p_0`` reach. The ``mu_E`` of a few demonstrations generally lies
outside it (their starts and transitions are a sample, not ``p_0`` and ``P``), and then the objective
rises without bound along a direction that separates ``mu_E`` from that set; a deterministic
expert puts ``mu_E`` on its boundary, with the supremum at infinity. ``l2 > 0`` makes the objective
strongly concave, so it has exactly one maximiser; a fit whose reward ``|theta' phi|`` still passes
``MaxEntIRLConfig.max_reward`` stops with :class:`MaxEntIRLDivergenceError`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse
import scipy.sparse.linalg
from scipy.special import logsumexp

from imitation.demonstrations import Demonstrations
from imitation.maxent_fit import (
    OPTIMIZERS,
    MaxEntIRLConfig,
    MaxEntIRLDivergenceError,
    OptimizationTrace,
    _episodes,
    _maximize,
    _theta,
)
from imitation.sampled_maxent_irl import (
    SampledMaxEntIRL,
    SampledMaxEntIRLResult,
    mixture_log_probs,
    sample_trajectories,
    trajectory_log_probs,
)
from planners.tabular import TabularModel, transition_matrix

__all__ = [
    "OPTIMIZERS",
    "MaxEntIRL",
    "MaxEntIRLConfig",
    "MaxEntIRLDivergenceError",
    "MaxEntIRLResult",
    "OptimizationTrace",
    "SampledMaxEntIRL",
    "SampledMaxEntIRLResult",
    "SoftValues",
    "TabularMDP",
    "expected_visitation",
    "mixture_log_probs",
    "sample_trajectories",
    "soft_value_iteration",
    "trajectory_log_probs",
]

_ULPS = 16  # soft value iteration's floor on a sweep's change, in float64 spacings of max |V|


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


@dataclass(frozen=True)
class MaxEntIRLResult:
    """What :meth:`MaxEntIRL.fit` found.

    * ``theta [K]``, ``reward [S, A]`` (``theta' phi``);
    * ``policy``: the MaxEnt policy of ``theta`` (``[T, S, A]`` or ``[S, A]``), ``values`` its
      :class:`SoftValues`;
    * ``visitation [S, A]``: its expected discounted state-action visitation;
    * ``feature_expectations [K]`` (``E_theta[f]``) and ``expert_feature_expectations [K]`` (``mu_E``);
    * ``trace``: :class:`OptimizationTrace`; ``converged``: gradient norm <= tolerance at the end.
    """

    theta: np.ndarray
    reward: np.ndarray
    policy: np.ndarray
    values: SoftValues
    visitation: np.ndarray
    feature_expectations: np.ndarray
    expert_feature_expectations: np.ndarray
    trace: OptimizationTrace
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
        theta, trace, converged = _maximize(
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
