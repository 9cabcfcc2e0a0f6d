"""Finite-difference policy gradients: the regression form, and Kohl & Stone's AIBO variant.

**Regression form** (policy-search lecture after Deisenroth, Neumann & Peters 2013, Sec. 2.4.1,
slide "Finite Differences"). Perturb the parameters by the rows ``dtheta_i`` of ``dTheta [n, D]``,
estimate ``J`` at each, and fit the first-order Taylor model ``dJ ≈ dTheta g`` by least squares,

    g = (dTheta^T dTheta)^-1 dTheta^T dJ                 (solved with lstsq, never inverted),

with ``dJ_i = (J(theta + dtheta_i) - J(theta - dtheta_i)) / 2`` (central; exact for a quadratic
``J``) or ``dJ_i = J(theta + dtheta_i) - J_ref``, ``J_ref`` from the unperturbed ``theta``
(one-sided). With fewer perturbations than parameters, lstsq gives the minimum-norm ``g``. The
step is ``theta += learning_rate * g`` (or ``* g / |g|``).

**Kohl & Stone** (2004, "Policy gradient reinforcement learning for fast quadrupedal locomotion",
ICRA, Sec. III and Fig. 3). ``t`` random policies per iteration, dimension ``n`` of each perturbed
by ``+eps_n``, ``0`` or ``-eps_n`` with equal probability; per dimension the average scores
``avg+``, ``avg0``, ``avg-`` of the three groups give ``A_n = 0`` if ``avg0 > avg+`` and
``avg0 > avg-``, else ``A_n = avg+ - avg-``; then ``A <- eta A / |A|`` and ``theta <- theta + A``
(Fig. 3 exactly, the default). With ``scale_step_by_epsilon`` dimension ``n`` moves by
``eta eps_n A_n / |A|`` instead, so parameters perturbed on different scales also step on them.
A dimension in which a group ``+`` or ``-`` was drawn by no policy gets ``A_n = 0`` (no evidence).

Both evaluate all candidates in one vectorised rollout (:mod:`mbpg.learners.population`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from mbpg.learners.base import check_finite, check_positive, check_unit_interval
from mbpg.learners.population import EpisodeBasedLearner
from mbpg.rollout import Batch

FD_VARIANTS = ("central", "one-sided")
PERTURBATIONS = ("sign", "gaussian")


@dataclass(frozen=True)
class FiniteDifferenceConfig:
    """Configuration of :class:`FiniteDifference`."""

    learning_rate: float = 0.1
    """Step size: ``theta += learning_rate * g`` (``* g / |g|`` with ``normalize_step``)."""
    epsilon: float = 0.05
    """Perturbation size: each entry is ``±epsilon`` (``"sign"``) or ``epsilon * N(0, 1)``."""
    num_perturbations: int = 10
    """Rows ``n`` of ``dTheta``; at least the number of parameters for a unique least-squares fit."""
    variant: Literal["central", "one-sided"] = "central"
    """``"central"`` (``2n`` evaluations) or ``"one-sided"`` (``n + 1``, against the unperturbed theta)."""
    perturbation: Literal["sign", "gaussian"] = "sign"
    """``"sign"`` (random ``±epsilon`` entries) or ``"gaussian"``."""
    normalize_step: bool = False
    """Step along ``g / |g|`` (a fixed-length step) instead of ``g``."""
    episodes_per_candidate: int = 1
    """Episodes averaged into each estimate of ``J``."""
    discount: float = 1.0
    """Discount of the episode return ``J = E[sum_t discount^t r_t]``."""
    seed: int = 0
    """Seeds the perturbations and the environments."""

    def __post_init__(self) -> None:
        check_positive(self, "learning_rate", "epsilon")
        check_positive(self, "num_perturbations", "episodes_per_candidate", integer=True)
        check_unit_interval(self, "discount")
        if self.variant not in FD_VARIANTS:
            raise ValueError(f"variant: expected one of {FD_VARIANTS}, got {self.variant!r}")
        if self.perturbation not in PERTURBATIONS:
            raise ValueError(f"perturbation: expected one of {PERTURBATIONS}, got {self.perturbation!r}")

    @property
    def num_envs(self) -> int:
        """One environment column per candidate parameter vector."""
        return 2 * self.num_perturbations if self.variant == "central" else self.num_perturbations + 1

    @property
    def batch_episodes(self) -> int:
        return self.num_envs * self.episodes_per_candidate


class FiniteDifference(EpisodeBasedLearner):
    """Regression finite differences: least-squares fit of ``dJ ≈ dTheta g``."""

    name = "FiniteDifference"
    config_class = FiniteDifferenceConfig

    def __init__(self, policy: Any, config: FiniteDifferenceConfig | None = None) -> None:
        super().__init__(policy, self.checked_config(config))

    def sample_candidates(self) -> torch.Tensor:
        cfg = self.config
        shape = (cfg.num_perturbations, len(self._theta))
        if cfg.perturbation == "sign":
            signs = torch.randint(0, 2, shape, generator=self.generator, dtype=torch.float64) * 2 - 1
            self._delta = cfg.epsilon * signs
        else:
            self._delta = cfg.epsilon * torch.randn(shape, generator=self.generator, dtype=torch.float64)
        if cfg.variant == "central":
            return torch.cat([self._theta + self._delta, self._theta - self._delta])
        return torch.cat([self._theta + self._delta, self._theta[None]])

    def gradient(self, J: np.ndarray) -> torch.Tensor:
        """``g [D]`` from the candidates' returns ``J [N]`` (least squares, lstsq's gelsd driver)."""
        n = self.config.num_perturbations
        J = torch.as_tensor(J, dtype=torch.float64)
        dJ = (J[:n] - J[n:]) / 2 if self.config.variant == "central" else J[:n] - J[n]
        # gelsd (SVD) also handles a rank-deficient dTheta, giving the minimum-norm solution.
        return torch.linalg.lstsq(self._delta, dJ[:, None], driver="gelsd").solution[:, 0]

    def update(self, batch: Batch) -> dict[str, float]:
        J = self.fitness(batch)
        g = self.gradient(J)
        check_finite(self.name, self.iteration, gradient=g)
        norm = float(g.norm())
        direction = g / norm if self.config.normalize_step and norm > 0 else g
        self.set_parameters(self._theta + self.config.learning_rate * direction)
        info = {"grad_norm": norm, "return": float(J.mean())}
        if self.config.variant == "one-sided":
            info["return_reference"] = float(J[-1])
        return info


@dataclass(frozen=True)
class KohlStoneConfig:
    """Configuration of :class:`KohlStone` (defaults ``t = 15`` from the paper)."""

    step_size: float = 0.1
    """``eta``, the length of every step (the paper used 2 on its gait parameters)."""
    epsilon: float | tuple[float, ...] = 0.05
    """Perturbation ``eps_n``: one value for every dimension, or one per parameter."""
    num_policies: int = 15
    """``t``, random policies evaluated per iteration."""
    scale_step_by_epsilon: bool = False
    """Step ``eta eps_n A_n / |A|`` per dimension instead of the paper's ``eta A_n / |A|``."""
    episodes_per_candidate: int = 1
    """Episodes averaged into each policy's score (the paper averaged 3)."""
    discount: float = 1.0
    """Discount of the episode return used as the score."""
    seed: int = 0
    """Seeds the perturbations and the environments."""

    def __post_init__(self) -> None:
        check_positive(self, "step_size")
        check_positive(self, "num_policies", "episodes_per_candidate", integer=True)
        check_unit_interval(self, "discount")
        eps = np.atleast_1d(np.asarray(self.epsilon, dtype=np.float64))
        if eps.ndim != 1 or len(eps) == 0 or not np.all(eps > 0) or not np.all(np.isfinite(eps)):
            raise ValueError(
                f"epsilon: expected a positive value or a sequence of them, got {self.epsilon!r}"
            )

    @property
    def num_envs(self) -> int:
        return self.num_policies

    @property
    def batch_episodes(self) -> int:
        return self.num_policies * self.episodes_per_candidate


class KohlStone(EpisodeBasedLearner):
    """Kohl & Stone's finite differences: ``±eps / 0`` perturbations, per-dimension group averages."""

    name = "KohlStone"
    config_class = KohlStoneConfig

    def __init__(self, policy: Any, config: KohlStoneConfig | None = None) -> None:
        config = self.checked_config(config)
        super().__init__(policy, config)
        eps = torch.as_tensor(np.atleast_1d(np.asarray(config.epsilon, dtype=np.float64)))
        D = len(self._theta)
        if len(eps) not in (1, D):
            raise ValueError(f"epsilon: expected one value or {D} (one per parameter), got {len(eps)}")
        self.epsilon = eps.expand(D).clone()

    def sample_candidates(self) -> torch.Tensor:
        shape = (self.config.num_policies, len(self._theta))
        self._signs = (
            torch.randint(0, 3, shape, generator=self.generator, dtype=torch.float64) - 1
        )  # -1, 0, +1
        return self._theta + self._signs * self.epsilon

    def adjustment(self, J: np.ndarray) -> torch.Tensor:
        """``A [D]`` from the policies' scores ``J [t]`` (Fig. 3's per-dimension rule)."""
        J = torch.as_tensor(J, dtype=torch.float64)[:, None]
        avg = {}
        for s in (-1, 0, 1):
            member = (self._signs == s).double()  # [t, D]
            count = member.sum(0)
            avg[s] = torch.where(count > 0, (member * J).sum(0) / count.clamp(min=1), torch.nan)
        A = avg[1] - avg[-1]
        A = torch.where(torch.isnan(A), 0.0, A)  # a +eps or -eps group nobody drew: no evidence
        zero_best = (avg[0] > avg[1]) & (avg[0] > avg[-1])  # comparisons with NaN are False
        return torch.where(zero_best, 0.0, A)

    def update(self, batch: Batch) -> dict[str, float]:
        J = self.fitness(batch)
        A = self.adjustment(J)
        check_finite(self.name, self.iteration, adjustment=A)
        norm = float(A.norm())
        step = torch.zeros_like(A)
        if norm > 0:
            step = self.config.step_size * A / norm
            if self.config.scale_step_by_epsilon:
                step = step * self.epsilon
        self.set_parameters(self._theta + step)
        return {"adjustment_norm": norm, "return": float(J.mean()), "return_max": float(J.max())}
