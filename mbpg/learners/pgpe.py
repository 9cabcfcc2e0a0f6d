"""Parameter-exploring policy gradients (PGPE). Sehnke et al. 2010, Neural Networks 23, Sec. 2.

An upper-level Gaussian ``p(theta | mu, sigma) = N(mu, diag(sigma^2))`` over the parameters of a
policy that acts deterministically; every episode runs one ``theta``, so the only noise explored is
in parameter space. The likelihood-ratio gradient (policy-search lecture, slide "Likelihood Policy
Gradients"; Sehnke Eqs. 5-6) has the components

    grad_mu_i log p = (theta_i - mu_i) / sigma_i^2,
    grad_sigma_i log p = ((theta_i - mu_i)^2 - sigma_i^2) / sigma_i^3,

and, with the paper's step sizes ``alpha_i = alpha sigma_i^2`` (Sec. 2.2), for ``eps = theta - mu``:

* **plain sampling** (Eqs. 7-8): ``dmu = alpha_mu mean_n eps_n (r_n - b_mu)`` and
  ``dsigma = alpha_sigma mean_n (eps_n^2 - sigma^2) / sigma (r_n - b_sigma)``;
* **symmetric sampling** (Sec. 2.3, Eqs. 13-14): pairs ``theta = mu ± eps`` with returns
  ``r+, r-``; ``dmu = alpha_mu mean_n eps_n (r+ - r-) / 2`` and
  ``dsigma = alpha_sigma mean_n (eps_n^2 - sigma^2) / sigma ((r+ + r-) / 2 - b)``.

We average over the ``N`` samples where the paper sums, so the step sizes do not scale with ``N``.
Baselines: a moving average of the mean return (the paper's, ``b <- d b + (1 - d) mean r``), or
the optimal component-wise baseline ``b_h = E[(grad log p)_h^2 R] / E[(grad log p)_h^2]`` of the
current batch (policy-search lecture, "Baselines"; Peters & Schaal 2008, Eq. 11), or none.
Reward normalisation (Sec. 2.4, symmetric sampling only): with ``m`` the best return so far, the
mean step uses ``(r+ - r-) / (2m - r+ - r-)`` and the std step ``((r+ + r-)/2 - b) / (m - b)``, so
the step sizes are independent of the scale of the returns.

``sigma`` is kept at least ``min_std`` (an additive step can overshoot zero). :attr:`PGPE.policy`
is the deterministic policy at the mean ``mu``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from mbpg import estimators as est
from mbpg.learners.base import check_finite, check_positive, check_unit_interval, flat_parameters
from mbpg.learners.population import EpisodeBasedLearner
from mbpg.rollout import Batch

PGPE_BASELINES = ("moving_average", "optimal", "none")
REWARD_NORMALIZATIONS = ("none", "max")


@dataclass(frozen=True)
class PGPEConfig:
    """Configuration of :class:`PGPE`.

    The defaults are generic (plain symmetric sampling, no reward normalisation). On CartPole-v1
    with a linear threshold policy they solve 1 of seeds 0-2 within 3000 episodes; the zoo's
    ``pgpe`` entry there uses ``learning_rate=1.0, num_samples=5, reward_normalization="max"``
    (:data:`mbpg.zoo.HYPERPARAMS`), which solves all three.
    """

    learning_rate: float = 0.2
    """``alpha_mu``, the step size of the mean (times ``sigma^2``: see the module docstring)."""
    learning_rate_std: float = 0.1
    """``alpha_sigma``, the step size of the standard deviations."""
    initial_std: float = 1.0
    """``sigma`` of every parameter at the start."""
    min_std: float = 1e-6
    """Floor on ``sigma`` after each step."""
    num_samples: int = 10
    """Samples per iteration: pairs ``mu ± eps`` (``2 N`` evaluations) when symmetric, else ``N``."""
    symmetric: bool = True
    """Symmetric sampling ``theta = mu ± eps`` (Sehnke Sec. 2.3) instead of ``theta = mu + eps``."""
    baseline: Literal["moving_average", "optimal", "none"] = "moving_average"
    """``"moving_average"`` (the paper's), ``"optimal"`` (component-wise, this batch) or ``"none"``."""
    baseline_decay: float = 0.9
    """``d`` in the moving average ``b <- d b + (1 - d) mean r`` (started at the first batch's mean)."""
    reward_normalization: Literal["none", "max"] = "none"
    """``"max"``: divide by the distance to the best return so far (symmetric only), or ``"none"``."""
    episodes_per_candidate: int = 1
    """Episodes averaged into each sample's return."""
    discount: float = 1.0
    """Discount of the episode return."""
    seed: int = 0
    """Seeds the parameter samples and the environments."""

    def __post_init__(self) -> None:
        check_positive(self, "learning_rate", "learning_rate_std", "initial_std", "min_std")
        check_positive(self, "num_samples", "episodes_per_candidate", integer=True)
        check_unit_interval(self, "baseline_decay", "discount")
        if self.baseline not in PGPE_BASELINES:
            raise ValueError(f"baseline: expected one of {PGPE_BASELINES}, got {self.baseline!r}")
        if self.reward_normalization not in REWARD_NORMALIZATIONS:
            raise ValueError(
                f"reward_normalization: expected one of {REWARD_NORMALIZATIONS}, "
                f"got {self.reward_normalization!r}"
            )
        if self.reward_normalization == "max" and not self.symmetric:
            raise ValueError(
                "reward_normalization: 'max' is Sehnke et al.'s normalisation of symmetric sampling; "
                "set symmetric=True or reward_normalization='none'"
            )
        if self.min_std > self.initial_std:
            raise ValueError(f"min_std: expected at most initial_std={self.initial_std}, got {self.min_std}")

    @property
    def num_envs(self) -> int:
        """One environment column per sampled parameter vector."""
        return 2 * self.num_samples if self.symmetric else self.num_samples

    @property
    def batch_episodes(self) -> int:
        return self.num_envs * self.episodes_per_candidate


def _ratio(num: torch.Tensor, den: torch.Tensor) -> torch.Tensor:
    # den = 0 only where every return equals the best so far, which makes num 0 too: no step.
    return torch.where(den > 0, num / torch.where(den > 0, den, 1.0), 0.0)


class PGPE(EpisodeBasedLearner):
    """PGPE: a Gaussian over a deterministic policy's parameters; ``policy`` is the mean."""

    name = "PGPE"
    config_class = PGPEConfig

    def __init__(self, policy: Any, config: PGPEConfig | None = None) -> None:
        config = self.checked_config(config)
        super().__init__(policy, config)
        self.std = torch.full_like(self._theta, config.initial_std)
        self.baseline = float("nan")  # the moving average; NaN until the first batch
        self.max_return = float("-inf")

    @property
    def mean(self) -> torch.Tensor:
        """``mu [D]``: the parameters of :attr:`policy`."""
        return flat_parameters(self._policy).double()

    def sample_candidates(self) -> torch.Tensor:
        shape = (self.config.num_samples, len(self._theta))
        self._eps = self.std * torch.randn(shape, generator=self.generator, dtype=torch.float64)
        if self.config.symmetric:
            return torch.cat([self._theta + self._eps, self._theta - self._eps])
        return self._theta + self._eps

    def _averaged(self, J: torch.Tensor) -> torch.Tensor:
        """What the std step weighs: ``(r+ + r-) / 2`` per pair when symmetric, else ``r``."""
        n = self.config.num_samples
        return (J[:n] + J[n:]) / 2 if self.config.symmetric else J

    def steps(self, J: np.ndarray) -> tuple[torch.Tensor, torch.Tensor]:
        """``(d mu, d sigma)`` before the step sizes, from the samples' returns ``J`` (no state change)."""
        cfg, eps, sigma, n = self.config, self._eps, self.std, self.config.num_samples
        J = torch.as_tensor(J, dtype=torch.float64)
        s_sigma = (eps**2 - sigma**2) / sigma  # [N, D]: sigma^3 grad_sigma log p
        r = self._averaged(J)
        if cfg.baseline == "optimal":
            # Component-wise over [sigma..., mu...]; the factor sigma^2 per component cancels in b_h.
            scores = s_sigma if cfg.symmetric else torch.cat([s_sigma, eps], dim=1)
            b = torch.as_tensor(est.optimal_baseline(scores.numpy(), r.numpy()))
            b_sigma, b_mu = b[: len(sigma)], b[len(sigma) :]
        else:
            moving = self.baseline if not np.isnan(self.baseline) else float(r.mean())
            b_sigma = b_mu = torch.full_like(sigma, moving if cfg.baseline == "moving_average" else 0.0)
        if not cfg.symmetric:
            r_mu, r_sigma = r[:, None] - b_mu, r[:, None] - b_sigma
        elif cfg.reward_normalization == "max":
            m = max(self.max_return, float(J.max()))
            r_mu = _ratio(J[:n] - J[n:], 2 * m - J[:n] - J[n:])[:, None]
            r_sigma = _ratio(r[:, None] - b_sigma, m - b_sigma)
        else:
            r_mu = ((J[:n] - J[n:]) / 2)[:, None]
            r_sigma = r[:, None] - b_sigma
        return (eps * r_mu).mean(0), (s_sigma * r_sigma).mean(0)

    def update(self, batch: Batch) -> dict[str, float]:
        J = self.fitness(batch)
        d_mu, d_sigma = self.steps(J)
        check_finite(self.name, self.iteration, mean_step=d_mu, std_step=d_sigma)
        new_std = self.std + self.config.learning_rate_std * d_sigma
        clamped = int((new_std < self.config.min_std).sum())
        self.set_parameters(self._theta + self.config.learning_rate * d_mu)
        self.std = new_std.clamp(min=self.config.min_std)
        r = float(self._averaged(torch.as_tensor(J)).mean())
        d = self.config.baseline_decay
        self.baseline = r if np.isnan(self.baseline) else d * self.baseline + (1 - d) * r
        self.max_return = max(self.max_return, float(J.max()))
        return {
            "return": float(J.mean()),
            "std_mean": float(self.std.mean()),
            "std_clamped": float(clamped),
            "baseline": self.baseline,
        }

    def extra_state(self) -> dict[str, Any]:
        return {
            **super().extra_state(),
            "std": self.std,
            "baseline": self.baseline,
            "max_return": self.max_return,
        }

    def load_extra_state(self, state: dict[str, Any]) -> None:
        super().load_extra_state(state)
        self.std = state["std"].clone()
        self.baseline = float(state["baseline"])
        self.max_return = float(state["max_return"])
