"""What both MaxEnt IRL variants share: the settings, the maximizer of the regularized objective and
its trace, and the reading of trajectories.

:func:`_maximize` ascends ``L(theta) - l2/2 ||theta||^2`` (Ziebart et al. 2008, Sec. 4.1: the
gradient is ``mu_E - E_theta[f]``) by plain gradient ascent, Adam (Kingma & Ba 2015) or scipy's
L-BFGS-B, for :class:`imitation.maxent_irl.MaxEntIRL` and
:class:`imitation.sampled_maxent_irl.SampledMaxEntIRL`.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import scipy.optimize

from imitation.demonstrations import Demonstrations
from mbpg.learners.base import check_positive

__all__ = ["OPTIMIZERS", "MaxEntIRLConfig", "MaxEntIRLDivergenceError", "OptimizationTrace"]

OPTIMIZERS = ("gradient", "adam", "lbfgs")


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


def _theta(theta: Any, K: int) -> np.ndarray:
    arr = np.asarray(theta, dtype=np.float64)
    if arr.shape != (K,):
        raise ValueError(f"theta: expected shape ({K},), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"theta: NaN or inf in {arr}")
    return arr


@dataclass(frozen=True)
class OptimizationTrace:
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
    :class:`OptimizationTrace` so far."""

    def __init__(
        self, message: str, *, theta: np.ndarray, log_likelihood: float, evaluations: int, trace: Any
    ) -> None:
        super().__init__(message)
        self.theta, self.log_likelihood = theta, log_likelihood
        self.evaluations, self.trace = evaluations, trace


def _maximize(
    evaluate: Callable[[np.ndarray], tuple[float, np.ndarray]],
    theta0: np.ndarray,
    cfg: MaxEntIRLConfig,
    reward_scale: Callable[[np.ndarray], float],
    name: str,
) -> tuple[np.ndarray, OptimizationTrace, bool]:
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

    def trace() -> OptimizationTrace:
        return OptimizationTrace(tuple(norms), tuple(gaps), tuple(values))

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
