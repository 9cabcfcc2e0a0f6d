"""Episodic Natural Actor-Critic. Peters & Schaal 2008, "Natural Actor-Critic", Neurocomputing 71, Table 2.

The advantage is approximated by the compatible features, ``A(x, u) ~ psi(x, u)' w`` with
``psi = grad log pi`` (Sutton et al. 2000; Kakade 2001), and then ``w = F^-1 grad J`` is the
natural gradient (Peters & Schaal 2008, Sec. 3.2; the lecture's "Compatible Function
Approximation" slides). Summing the Bellman equations ``gamma^t [V(x_t) + psi_t' w] =
gamma^t [r_t + gamma V(x_{t+1})]`` along an episode telescopes the values away except the start
one, a constant ``J`` for one start distribution (Sec. 3.4, Eq. 31):

    (sum_t gamma^t psi_t)' w + J = sum_t gamma^t r_t.

Per episode ``e`` the basis ``phi_e = [sum_t gamma^t psi_et, 1]`` and the return
``R_e = sum_t gamma^t r_et`` (Table 2, step 4); ``[w, J]`` is the least-squares solution
``(Phi' Phi)^-1 Phi' R``, here with a ridge on ``w`` (not on ``J``) so that a singular regression is
solvable: with centred ``phi`` and ``R``,

    w = (C + lambda I)^-1 c,   C = cov(phi),  c = cov(phi, R),   J = mean(R) - mean(phi)' w,
    lambda = ridge * tr(C) / D.

In expectation ``C = sum_t gamma^2t E[psi psi']`` and ``c = sum_t gamma^2t E[psi_t A_t]``, so ``w`` is
``F^-1 grad J`` exactly when the advantage is compatible, and the compatible fit under the weights
``gamma^2t`` otherwise (see :class:`mbpg.lq.PolicyGradientOracle` ``.enac_weights``).

The actor step (Table 2, step 5) ``theta += alpha w``:

* ``step_rule="fixed"`` — ``alpha = learning_rate``, the paper's rule;
* ``step_rule="normalized"`` — ``alpha = learning_rate / |w|``: a step of Euclidean length
  ``learning_rate`` along the natural gradient;
* ``step_rule="kl"`` — ``alpha = sqrt(2 delta / w' F w)`` with ``F`` the discounted score Fisher of
  the batch (:func:`mbpg.learners.natural.score_fisher`): quadratic KL ``max_kl``, as
  :class:`~mbpg.learners.NaturalPG`.

Table 2 keeps accumulating episodes until successive ``w`` agree in angle; here each update uses
one fresh batch of ``batch_episodes`` (on-policy), the usual batch form.
"""

from __future__ import annotations

import math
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
from mbpg.learners.natural import SOLVERS, fisher_operator, natural_gradient, step_weights
from mbpg.learners.scores import episode_scores
from mbpg.rollout import Batch

ENAC_STEP_RULES = ("fixed", "normalized", "kl")
_MIN_RIDGE = 1e-12


@dataclass(frozen=True)
class ENACConfig:
    """Configuration of :class:`ENAC`."""

    step_rule: Literal["fixed", "normalized", "kl"] = "kl"
    """``"fixed"`` (``learning_rate * w``), ``"normalized"`` (``learning_rate * w / |w|``) or ``"kl"``."""
    learning_rate: float = 0.1
    """``alpha`` of the fixed and normalised step rules."""
    max_kl: float = 0.01
    """The quadratic KL ``delta`` of ``step_rule="kl"`` (discounted state distribution)."""
    batch_episodes: int = 20
    """Episodes per regression (at least 2: the constant ``J`` takes one degree of freedom)."""
    discount: float = 0.99
    """Discount of the objective and of the summed scores."""
    ridge: float = 1e-6
    """Ridge on ``w`` relative to the mean eigenvalue of ``cov(phi)``: ``lambda = ridge * tr(C) / D``."""
    damping: float = 1e-4
    """Relative damping of the Fisher in the KL step size (as :class:`NaturalPGConfig.damping`)."""
    solver: Literal["auto", "direct", "cg"] = "auto"
    """Regression solve: ``"direct"``, ``"cg"`` or ``"auto"`` (direct up to ``direct_max_dim``)."""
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
        for field, allowed in (("step_rule", ENAC_STEP_RULES), ("solver", SOLVERS)):
            if getattr(self, field) not in allowed:
                raise ValueError(
                    f"ENACConfig.{field}: expected one of {allowed}, got {getattr(self, field)!r}"
                )
        check_positive(self, "learning_rate", "max_kl", "ridge", "damping", "cg_tolerance")
        check_positive(
            self, "batch_episodes", "num_envs", "direct_max_dim", "cg_max_iterations", integer=True
        )
        if self.batch_episodes < 2:
            raise ValueError(
                f"ENACConfig.batch_episodes: expected at least 2 (the regression fits w and a constant), "
                f"got {self.batch_episodes}"
            )
        check_unit_interval(self, "discount")


class ENAC(BatchLearner):
    """Episodic Natural Actor-Critic; see the module docstring."""

    name = "eNAC"
    config_class = ENACConfig

    def __init__(self, policy: StochasticPolicy, config: ENACConfig | None = None) -> None:
        config = self.checked_config(config)
        require_stochastic(policy, self.name)
        super().__init__(policy, config)

    def regression(self, batch: Batch) -> tuple[torch.Tensor, dict[str, Any]]:
        """``(w [D], figures)``: the natural gradient as the regression weights (Table 2, step 4)."""
        cfg = self.config
        episodes = batch.episodes()
        E = len(episodes)
        if E < 2:
            raise ValueError(
                f"{self.name}: the regression needs at least 2 complete episodes, the batch has {E}"
            )
        scores = episode_scores(self._policy, episodes).double()  # [E, L, D]
        powers = torch.as_tensor(cfg.discount ** np.arange(scores.shape[1]))
        phi = (scores * powers[None, :, None]).sum(dim=1)  # [E, D]: sum_t gamma^t psi_t
        R = torch.as_tensor(episodes.returns(cfg.discount))  # [E]: sum_t gamma^t r_t
        phi_c, R_c = phi - phi.mean(dim=0), R - R.mean()
        c = phi_c.T @ R_c / E
        lam = max(cfg.ridge * float((phi_c**2).sum()) / E / phi.shape[1], _MIN_RIDGE)
        D = phi.shape[1]
        if cfg.solver == "direct" or (cfg.solver == "auto" and D <= cfg.direct_max_dim):
            w = natural_gradient(c, damping=lam, fisher=phi_c.T @ phi_c / E)
        else:
            w = natural_gradient(
                c,
                damping=lam,
                fisher_product=lambda v: phi_c.T @ (phi_c @ v) / E,
                cg_max_iterations=cfg.cg_max_iterations,
                cg_tolerance=cfg.cg_tolerance,
            )
        J = float(R.mean() - phi.mean(dim=0) @ w)
        return w, {
            "scores": scores,
            "episodes": episodes,
            "value": J,
            "return": float(R.mean()),
            "ridge": lam,
        }

    def _step_size(self, w: torch.Tensor, info: dict[str, Any]) -> tuple[float, float]:
        """``(alpha, quadratic KL of the step)`` for the configured step rule."""
        cfg = self.config
        weights = step_weights(info["episodes"], cfg.discount, "discounted")
        _, fvp, lam = fisher_operator(
            info["scores"], weights, damping=cfg.damping, solver=cfg.solver, direct_max_dim=cfg.direct_max_dim
        )
        curvature = float(torch.dot(w, fvp(w)))
        if cfg.step_rule == "fixed":
            alpha = cfg.learning_rate
        elif cfg.step_rule == "normalized":
            norm = float(w.norm())
            alpha = cfg.learning_rate / norm if norm > 0 else 0.0
        else:
            damped = curvature + lam * float(torch.dot(w, w))
            alpha = math.sqrt(2.0 * cfg.max_kl / damped) if damped > 0 else 0.0
        return alpha, 0.5 * alpha**2 * curvature

    def update(self, batch: Batch) -> dict[str, float]:
        w, info = self.regression(batch)
        check_finite(self.name, self.iteration, natural_gradient=w)
        alpha, kl = self._step_size(w, info)
        theta = flat_parameters(self._policy)
        new = theta + alpha * w.to(theta.dtype)
        check_finite(self.name, self.iteration, parameters=new)
        set_flat_parameters(self._policy, new)
        return {
            "natural_norm": float(w.norm()),
            "step_size": alpha,
            "kl_quadratic": kl,
            "value": info["value"],
            "return": info["return"],
            "ridge": info["ridge"],
        }
