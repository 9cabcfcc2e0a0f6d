"""Natural Evolution Strategies: xNES (full covariance) and SNES (separable). Wierstra et al. 2014,
"Natural Evolution Strategies", JMLR 15, Algorithms 5 and 6.

A Gaussian search distribution ``N(mu, Sigma)`` over a policy's parameter vector, improved by the
natural gradient of ``J(mu, Sigma) = E[f(theta)]`` (policy-search lecture, slide "Computing the NG
(episode-based)": for a Gaussian the Fisher matrix is known in closed form). For the mean,
``grad_mu log p(z) = Sigma^-1 (z - mu)`` and ``F_mu = Sigma^-1``, so the natural gradient is
``F_mu^-1 grad_mu J = sum_k u_k (z_k - mu)``. For the covariance xNES writes ``Sigma = A A^T``,
``A = sigma B`` with ``det B = 1``, and moves in local exponential coordinates
``A' = A expm(M / 2)`` around the current distribution, where the Fisher matrix is the identity
(JMLR Sec. 3.4): the natural gradient there is the plain one, in closed form. With ``s_k`` standard
normal and ``z_k = mu + sigma B s_k`` (Algorithm 5):

    G_delta = sum_k u_k s_k,    G_M = sum_k u_k (s_k s_k^T - I),
    G_sigma = tr(G_M) / d,      G_B = G_M - G_sigma I,
    mu <- mu + eta_mu sigma B G_delta,
    sigma <- sigma exp(eta_sigma G_sigma / 2),    B <- B expm(eta_B G_B / 2).

SNES (Algorithm 6) keeps a diagonal ``sigma`` (``O(d)`` per sample instead of ``O(d^2)``), for
larger parameter vectors: ``mu <- mu + eta_mu sigma * sum_k u_k s_k``,
``sigma <- sigma * exp(eta_sigma / 2 sum_k u_k (s_k^2 - 1))``.

Fitness shaping (Sec. 3.1): ranks replace returns, ``u_k = max(0, log(lam/2 + 1) - log k) /
sum_j max(0, log(lam/2 + 1) - log j) - 1/lam`` for the ``k``-th best of ``lam``; without it
``u_k = (f_k - mean f) / lam``, the plain search gradient with the average baseline. Default
sizes and rates (Table 1): ``lam = 4 + floor(3 ln d)``, ``eta_mu = 1``, ``eta_sigma = eta_B =
3 (3 + ln d) / (5 d sqrt d)`` (xNES) and ``eta_sigma = (3 + ln d) / (5 sqrt d)`` (SNES).
:attr:`NES.policy` is the policy at the mean.
"""

from __future__ import annotations

import abc
import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mbpg.learners.base import check_finite, check_positive, check_unit_interval, flat_parameters
from mbpg.learners.population import EpisodeBasedLearner, require_parameter_policy
from mbpg.rollout import Batch

MAX_FULL_COVARIANCE_DIM = 2000


@dataclass(frozen=True)
class NESConfig:
    """Configuration of :class:`NES` and :class:`SeparableNES` (None: the paper's default for ``d``)."""

    population_size: int | None = None
    """``lam``, candidates per iteration; None: ``4 + floor(3 ln d)``."""
    learning_rate: float = 1.0
    """``eta_mu``, the step size of the mean."""
    learning_rate_std: float | None = None
    """``eta_sigma`` (and xNES's ``eta_B``); None: the paper's default for the variant and ``d``."""
    initial_std: float = 1.0
    """``sigma`` at the start (``B = I``)."""
    fitness_shaping: bool = True
    """Rank-based utilities (scale-free) instead of returns minus their mean."""
    episodes_per_candidate: int = 1
    """Episodes averaged into each candidate's fitness."""
    discount: float = 1.0
    """Discount of the episode return."""
    seed: int = 0
    """Seeds the samples and the environments."""

    def __post_init__(self) -> None:
        check_positive(self, "learning_rate", "initial_std")
        check_positive(self, "episodes_per_candidate", integer=True)
        check_unit_interval(self, "discount")
        if self.population_size is not None:
            check_positive(self, "population_size", integer=True)
            if self.population_size < 2:
                raise ValueError(f"population_size: expected at least 2 (ranks), got {self.population_size}")
        if self.learning_rate_std is not None:
            check_positive(self, "learning_rate_std")

    @property
    def num_envs(self) -> int:
        """One environment column per candidate (set once the learner resolved ``population_size``)."""
        if self.population_size is None:
            raise ValueError("population_size: unresolved; the learner sets it from the parameter count")
        return self.population_size

    @property
    def batch_episodes(self) -> int:
        return self.num_envs * self.episodes_per_candidate


def fitness_utilities(fitness: np.ndarray, *, shaping: bool = True) -> torch.Tensor:
    """Utilities ``u [lam]`` of the candidates' fitness ``[lam]`` (JMLR Sec. 3.1); sum to zero."""
    f = torch.as_tensor(np.asarray(fitness, dtype=np.float64))
    lam = len(f)
    if not shaping:
        return (f - f.mean()) / lam
    ranks = torch.empty(lam, dtype=torch.float64)
    ranks[torch.argsort(-f, stable=True)] = torch.arange(1, lam + 1, dtype=torch.float64)  # 1 = best
    w = (math.log(lam / 2 + 1) - torch.log(ranks)).clamp(min=0)
    return w / w.sum() - 1 / lam


class _NaturalES(EpisodeBasedLearner):
    separable = False
    config_class = NESConfig

    def __init__(self, policy: Any, config: NESConfig | None = None) -> None:
        config = self.checked_config(config)
        require_parameter_policy(policy, self.name)  # before counting its parameters
        d = sum(p.numel() for p in policy.parameters())
        default_eta = (
            (3 + math.log(d)) / (5 * math.sqrt(d))
            if self.separable
            else 3 * (3 + math.log(d)) / (5 * d * math.sqrt(d))
        )
        config = dataclasses.replace(
            config,
            population_size=config.population_size or 4 + int(3 * math.log(d)),
            learning_rate_std=config.learning_rate_std or default_eta,
        )
        super().__init__(policy, config)
        self.sigma = torch.full((d,) if self.separable else (), config.initial_std, dtype=torch.float64)

    @property
    def mean(self) -> torch.Tensor:
        """``mu [D]``: the parameters of :attr:`policy`."""
        return flat_parameters(self._policy).double()

    def sample_candidates(self) -> torch.Tensor:
        shape = (self.config.population_size, len(self._theta))
        self._s = torch.randn(shape, generator=self.generator, dtype=torch.float64)
        return self._theta + self._offsets(self._s)

    @abc.abstractmethod
    def _offsets(self, s: torch.Tensor) -> torch.Tensor:
        """``theta_k - mu`` for standard-normal rows ``s [lam, D]``."""

    def extra_state(self) -> dict[str, Any]:
        return {**super().extra_state(), "sigma": self.sigma}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        super().load_extra_state(state)
        self.sigma = state["sigma"].clone()


class NES(_NaturalES):
    """xNES: full-covariance natural evolution strategy; ``policy`` is the mean.

    ``config`` is stored with ``population_size`` and ``learning_rate_std`` resolved for ``d``.
    """

    name = "NES"

    def __init__(self, policy: Any, config: NESConfig | None = None) -> None:
        super().__init__(policy, config)
        d = len(self._theta)
        if d > MAX_FULL_COVARIANCE_DIM:
            # A d x d matrix exponential per iteration and O(d^2) per sample stop paying long before this.
            raise ValueError(
                f"{self.name}: the policy has {d} parameters, more than the {MAX_FULL_COVARIANCE_DIM} a full "
                "covariance is kept for; use SeparableNES (diagonal, O(d) per sample)"
            )
        self.B = torch.eye(d, dtype=torch.float64)

    @property
    def covariance(self) -> torch.Tensor:
        """``Sigma = sigma^2 B B^T [D, D]``."""
        return self.sigma**2 * self.B @ self.B.T

    def _offsets(self, s: torch.Tensor) -> torch.Tensor:
        return self.sigma * s @ self.B.T  # rows sigma B s_k

    def update(self, batch: Batch) -> dict[str, float]:
        cfg, s = self.config, self._s
        J = self.fitness(batch)
        u = fitness_utilities(J, shaping=cfg.fitness_shaping)
        d = s.shape[1]
        G_delta = u @ s
        G_M = s.T @ (u[:, None] * s) - u.sum() * torch.eye(d, dtype=torch.float64)
        G_sigma = torch.trace(G_M) / d
        G_B = G_M - G_sigma * torch.eye(d, dtype=torch.float64)
        check_finite(self.name, self.iteration, mean_gradient=G_delta, shape_gradient=G_M)
        new_B = self.B @ torch.linalg.matrix_exp(cfg.learning_rate_std * G_B / 2)
        new_sigma = self.sigma * torch.exp(cfg.learning_rate_std * G_sigma / 2)
        check_finite(self.name, self.iteration, sigma=new_sigma, B=new_B)
        self.set_parameters(self._theta + cfg.learning_rate * self.sigma * self.B @ G_delta)
        self.sigma, self.B = new_sigma, new_B
        return {"return": float(J.mean()), "sigma": float(self.sigma)}

    def extra_state(self) -> dict[str, Any]:
        return {**super().extra_state(), "B": self.B}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        super().load_extra_state(state)
        self.B = state["B"].clone()


class SeparableNES(_NaturalES):
    """SNES: natural evolution strategy with a diagonal covariance; ``policy`` is the mean."""

    name = "SeparableNES"
    separable = True  # config resolved as in NES, with SNES's default learning_rate_std

    def _offsets(self, s: torch.Tensor) -> torch.Tensor:
        return self.sigma * s

    def update(self, batch: Batch) -> dict[str, float]:
        cfg, s = self.config, self._s
        J = self.fitness(batch)
        u = fitness_utilities(J, shaping=cfg.fitness_shaping)
        g_mu, g_sigma = u @ s, u @ (s**2 - 1)
        check_finite(self.name, self.iteration, mean_gradient=g_mu, std_gradient=g_sigma)
        new_sigma = self.sigma * torch.exp(cfg.learning_rate_std * g_sigma / 2)
        check_finite(self.name, self.iteration, sigma=new_sigma)
        self.set_parameters(self._theta + cfg.learning_rate * self.sigma * g_mu)
        self.sigma = new_sigma
        return {"return": float(J.mean()), "std_mean": float(self.sigma.mean())}

    @property
    def covariance(self) -> torch.Tensor:
        """``diag(sigma^2) [D, D]``."""
        return torch.diag(self.sigma**2)
