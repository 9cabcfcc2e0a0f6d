"""Natural policy gradient: the vanilla gradient preconditioned by the Fisher information matrix.

Steepest ascent of ``J`` under a KL bound instead of a Euclidean one (Kakade 2001, "A Natural Policy
Gradient", NIPS 14; Peters & Schaal 2008, Neurocomputing 71, Sec. 3.1; the policy-search lecture's
"Metric in standard gradients" slides): maximise ``g' dtheta`` subject to
``dtheta' F dtheta / 2 <= delta`` gives

    dtheta = sqrt(2 delta / (g' F^-1 g)) F^-1 g.                                    (Kakade 2001, Eq. 3)

* ``g`` is GPOMDP's estimate with the optimal per-step baseline (:class:`~mbpg.learners.GPOMDP`,
  composed, not copied).
* ``F = 1/E sum_e sum_t w_t psi_et psi_et'`` from the per-step scores ``psi = grad log pi``.
  ``fisher="discounted"`` (``w_t = gamma^t``) is the Fisher of the discounted state distribution
  ``d(x) = sum_t gamma^t p(x_t = x)`` that Kakade and Peters & Schaal (Eq. 16) define, for which
  ``F^-1 grad J`` are the weights of the compatible function approximation (the quantity eNAC
  estimates); ``fisher="trajectory"`` (``w_t = 1``) is the Fisher of the distribution of whole
  episodes, ``E[grad log p(tau) grad log p(tau)']`` (cross terms of different steps vanish), so the
  bound ``delta`` is then the KL between trajectory distributions.
* ``F`` is damped, ``(F + lambda I)``, with ``lambda = damping * tr(F) / D`` (relative, so one value
  fits parameters of any scale), and solved directly for small ``D`` or by conjugate gradient on
  Fisher-vector products ``F v = 1/E sum w_t psi (psi' v)`` (``F`` never formed) for large ``D``.
  With the damped system ``g' d = d' (F + lambda I) d``, so the quadratic KL of the step is at
  most ``delta`` (equal up to the damping).

``step_rule="fixed"`` takes ``theta += learning_rate * F^-1 g`` instead (Peters & Schaal 2008,
Table 2, "theta_{t+1} = theta_t + alpha w").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from mbpg.interfaces import StochasticPolicy
from mbpg.learners.base import (
    BatchLearner,
    check_finite,
    check_positive,
    check_unit_interval,
    flat_parameters,
    require_stochastic,
    set_flat_parameters,
)
from mbpg.learners.likelihood_ratio import (
    GPOMDP,
    GPOMDP_BASELINES,
    LikelihoodRatioConfig,
)
from mbpg.learners.linalg import conjugate_gradient, damped_solve
from mbpg.learners.scores import episode_scores
from mbpg.rollout import Batch, Episodes

FISHER_WEIGHTINGS = ("discounted", "trajectory")
SOLVERS = ("auto", "direct", "cg")
STEP_RULES = ("kl", "fixed")
# An all-zero Fisher (no score on the batch) still gets a positive damping.
_MIN_DAMPING = 1e-12


def step_weights(episodes: Episodes, discount: float, fisher: str) -> np.ndarray:
    """Per-step weights ``w_t [E, L]`` of the Fisher: ``gamma^t`` (``"discounted"``) or 1, 0 at padding."""
    if fisher not in FISHER_WEIGHTINGS:
        raise ValueError(f"fisher: expected one of {FISHER_WEIGHTINGS}, got {fisher!r}")
    powers = discount ** np.arange(episodes.mask.shape[1]) if fisher == "discounted" else 1.0
    return np.where(episodes.mask, powers, 0.0)


def score_fisher(scores: torch.Tensor, weights: Any) -> torch.Tensor:
    """``F = 1/E sum_e sum_t w_et psi_et psi_et'``: ``scores [E, L, D]``, ``weights [E, L]`` -> ``[D, D]``."""
    w = torch.as_tensor(np.asarray(weights), dtype=scores.dtype)
    return torch.einsum("eld,el,elk->dk", scores, w, scores) / scores.shape[0]


def fisher_vector_product(scores: torch.Tensor, weights: Any) -> Callable[[torch.Tensor], torch.Tensor]:
    """``v -> F v`` for :func:`score_fisher`'s ``F``, without forming it (``O(E L D)`` per product)."""
    w = torch.as_tensor(np.asarray(weights), dtype=scores.dtype)
    flat, wf = scores.reshape(-1, scores.shape[-1]), w.reshape(-1)
    count = scores.shape[0]
    return lambda v: flat.T @ (wf * (flat @ v)) / count


def natural_gradient(
    gradient: torch.Tensor,
    *,
    damping: float,
    fisher: torch.Tensor | None = None,
    fisher_product: Callable[[torch.Tensor], torch.Tensor] | None = None,
    cg_max_iterations: int = 20,
    cg_tolerance: float = 1e-10,
) -> torch.Tensor:
    """``(F + damping I)^-1 g``: directly from ``fisher [D, D]``, or by CG on ``fisher_product``.

    Give exactly one of ``fisher`` and ``fisher_product``; ``damping`` is absolute here (> 0).
    """
    if (fisher is None) == (fisher_product is None):
        raise ValueError("natural_gradient: give exactly one of fisher and fisher_product")
    if fisher is not None:
        return damped_solve(fisher, gradient, damping)
    return conjugate_gradient(
        lambda v: fisher_product(v) + damping * v,
        gradient,
        max_iterations=cg_max_iterations,
        tolerance=cg_tolerance,
    )


def kl_step_size(gradient: torch.Tensor, direction: torch.Tensor, max_kl: float) -> float:
    """``sqrt(2 delta / g' d)`` for ``d = (F + lambda I)^-1 g``: the step whose quadratic KL is ``delta``.

    0 when ``g' d <= 0`` (a zero gradient: nothing to step along).
    """
    gd = float(torch.dot(gradient, direction))
    return math.sqrt(2.0 * max_kl / gd) if gd > 0 else 0.0


@dataclass(frozen=True)
class NaturalPGConfig:
    """Configuration of :class:`NaturalPG`."""

    step_rule: Literal["kl", "fixed"] = "kl"
    """``"kl"`` (step of quadratic KL ``max_kl``) or ``"fixed"`` (``learning_rate * F^-1 g``)."""
    max_kl: float = 0.01
    """The KL bound ``delta`` of ``step_rule="kl"`` (per the ``fisher`` weighting)."""
    learning_rate: float = 0.1
    """Step size of ``step_rule="fixed"``."""
    batch_episodes: int = 20
    """Complete episodes per update."""
    discount: float = 0.99
    """Discount of the objective ``E[sum_t discount^t r_t]``."""
    baseline: Literal["none", "average", "time", "optimal"] = "optimal"
    """Baseline of the GPOMDP gradient: ``"none"``, ``"average"``, ``"time"`` or ``"optimal"``."""
    fisher: Literal["discounted", "trajectory"] = "discounted"
    """Step weights of the Fisher: ``"discounted"`` (``gamma^t``) or ``"trajectory"`` (1)."""
    damping: float = 1e-4
    """Tikhonov damping relative to the mean eigenvalue: ``F + damping * tr(F) / D * I``."""
    solver: Literal["auto", "direct", "cg"] = "auto"
    """``"direct"`` (Cholesky), ``"cg"`` (conjugate gradient) or ``"auto"`` (direct up to
    ``direct_max_dim`` parameters)."""
    direct_max_dim: int = 512
    """Largest parameter count solved directly under ``solver="auto"``."""
    cg_max_iterations: int = 20
    """Conjugate-gradient iterations."""
    cg_tolerance: float = 1e-10
    """Conjugate-gradient stop on the squared residual."""
    num_envs: int = 8
    """Parallel environments the episodes are drawn from."""
    seed: int = 0
    """Seeds the environments and the action noise."""

    def __post_init__(self) -> None:
        for field, allowed in (
            ("step_rule", STEP_RULES),
            ("fisher", FISHER_WEIGHTINGS),
            ("solver", SOLVERS),
            ("baseline", GPOMDP_BASELINES),
        ):
            if getattr(self, field) not in allowed:
                raise ValueError(
                    f"NaturalPGConfig.{field}: expected one of {allowed}, got {getattr(self, field)!r}"
                )
        check_positive(self, "max_kl", "learning_rate", "damping", "cg_tolerance")
        check_positive(
            self, "batch_episodes", "num_envs", "direct_max_dim", "cg_max_iterations", integer=True
        )
        check_unit_interval(self, "discount")


def fisher_operator(
    scores: torch.Tensor, weights: Any, *, damping: float, solver: str, direct_max_dim: int
) -> tuple[torch.Tensor | None, Callable[[torch.Tensor], torch.Tensor], float]:
    """``(F or None, v -> F v, lambda)`` of the score Fisher, with the absolute damping ``lambda``.

    ``damping`` is relative: ``lambda = damping * tr(F) / D``, ``tr(F) = 1/E sum w_t |psi_t|^2``.
    ``F [D, D]`` is formed for the direct solver (``solver="direct"``, or ``"auto"`` with
    ``D <= direct_max_dim``), else None and only products are available.
    """
    D = scores.shape[-1]
    w = torch.as_tensor(np.asarray(weights), dtype=scores.dtype)
    trace = float((w[..., None] * scores**2).sum()) / scores.shape[0]
    lam = max(damping * trace / D, _MIN_DAMPING)
    if solver == "direct" or (solver == "auto" and D <= direct_max_dim):
        F = score_fisher(scores, weights)
        return F, lambda v: F @ v, lam
    return None, fisher_vector_product(scores, weights), lam


def solve_natural(
    scores: torch.Tensor,
    weights: Any,
    gradient: torch.Tensor,
    *,
    damping: float,
    solver: str,
    direct_max_dim: int,
    cg_max_iterations: int,
    cg_tolerance: float,
) -> tuple[torch.Tensor, Callable[[torch.Tensor], torch.Tensor], float]:
    """``(d, v -> F v, lambda)``: the damped natural direction of ``gradient`` under the score Fisher
    (:func:`fisher_operator` for the arguments)."""
    F, fvp, lam = fisher_operator(
        scores, weights, damping=damping, solver=solver, direct_max_dim=direct_max_dim
    )
    if F is not None:
        return natural_gradient(gradient, damping=lam, fisher=F), fvp, lam
    return (
        natural_gradient(
            gradient,
            damping=lam,
            fisher_product=fvp,
            cg_max_iterations=cg_max_iterations,
            cg_tolerance=cg_tolerance,
        ),
        fvp,
        lam,
    )


class NaturalPG(BatchLearner):
    """Natural policy gradient with a KL-bounded (or fixed) step; see the module docstring."""

    name = "NaturalPG"
    config_class = NaturalPGConfig

    def __init__(self, policy: StochasticPolicy, config: NaturalPGConfig | None = None) -> None:
        config = self.checked_config(config)
        require_stochastic(policy, self.name)
        super().__init__(policy, config)
        self._vanilla = GPOMDP(
            policy,
            LikelihoodRatioConfig(
                discount=config.discount,
                baseline=config.baseline,
                batch_episodes=config.batch_episodes,
                num_envs=config.num_envs,
                seed=config.seed,
            ),
        )

    def natural_gradient(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, dict[str, Any]]:
        """``(d [D], g [D], figures)``: the damped natural direction ``F^-1 g`` and GPOMDP's ``g``."""
        cfg = self.config
        episodes = batch.episodes()
        scores = episode_scores(self._policy, episodes).double()  # [E, L, D]
        # GPOMDP's estimator on the scores already computed (one score pass serves g and F).
        g_np, info = self._vanilla.estimate(scores.numpy(), episodes.rewards, episodes.live)
        g = torch.as_tensor(g_np)
        weights = step_weights(episodes, cfg.discount, cfg.fisher)
        d, fvp, lam = solve_natural(
            scores,
            weights,
            g,
            damping=cfg.damping,
            solver=cfg.solver,
            direct_max_dim=cfg.direct_max_dim,
            cg_max_iterations=cfg.cg_max_iterations,
            cg_tolerance=cfg.cg_tolerance,
        )
        return d, g, {"fisher_product": fvp, "damping": lam, **info}

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        d, g, info = self.natural_gradient(batch)
        check_finite(self.name, self.iteration, gradient=g, natural_gradient=d)
        alpha = kl_step_size(g, d, cfg.max_kl) if cfg.step_rule == "kl" else cfg.learning_rate
        step = alpha * d
        theta = flat_parameters(self._policy)
        new = theta + step.to(theta.dtype)
        check_finite(self.name, self.iteration, parameters=new)
        set_flat_parameters(self._policy, new)
        return {
            "grad_norm": float(g.norm()),
            "natural_norm": float(d.norm()),
            "step_size": alpha,
            "kl_quadratic": 0.5 * float(torch.dot(step, info["fisher_product"](step))),
            "damping": info["damping"],
            "return": info["return"],
        }
