"""Sample-based maximum-entropy IRL for continuous states and actions: :class:`SampledMaxEntIRL`.

The partition function of ``P(tau | theta) ∝ exp(theta' f_tau)`` is estimated by importance sampling
over trajectories ``tau_i ~ q`` of a sampling policy (Boularias, Kober & Peters 2011, AISTATS,
"Relative Entropy Inverse Reinforcement Learning", Eq. 7-8; Finn, Levine & Abbeel 2016, ICML,
"Guided Cost Learning", Eq. 3-4; the dynamics cancel in the ratio):

    Z(theta) ≈ 1/N sum_i exp(theta' f_i) u(tau_i) / q(tau_i),
    grad L(theta) = mu_E - sum_i w_i f_i,   w = softmax(theta' f_i + log u_i - log q_i),

with ``q(tau) = prod_t pi_q(a_t|s_t)`` and ``u`` a reference policy's density (Boularias: uniform;
Finn: Lebesgue on the actions, ``log u = 0``, the default). See :mod:`imitation.maxent_irl` for the
objective and its ``l2`` term.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from scipy.special import logsumexp, softmax

from imitation.demonstrations import Demonstrations, expert_name, record_episodes
from imitation.maxent_fit import MaxEntIRLConfig, OptimizationTrace, _episodes, _maximize, _theta
from mbpg.interfaces import StochasticPolicy

__all__ = [
    "SampledMaxEntIRL",
    "SampledMaxEntIRLResult",
    "mixture_log_probs",
    "sample_trajectories",
    "trajectory_log_probs",
]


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
    * ``trace``: :class:`OptimizationTrace`; ``converged``.
    """

    theta: np.ndarray
    expert_feature_expectations: np.ndarray
    feature_expectations: np.ndarray
    weights: np.ndarray
    effective_sample_size: float
    trace: OptimizationTrace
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
        theta, trace, converged = _maximize(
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
