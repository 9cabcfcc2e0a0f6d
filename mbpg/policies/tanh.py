"""Tanh-squashed Gaussian policy for bounded Box actions.

Haarnoja et al. 2018, "Soft Actor-Critic Algorithms and Applications", Appendix C ("Enforcing
action bounds"): with ``u ~ N(mu(s), diag(sigma(s)^2))`` and ``a = c + r tanh(u)`` (centre
``c = (high + low) / 2``, radius ``r = (high - low) / 2``), the change of variables gives

    log pi(a|s) = log N(u; mu, sigma) - sum_i [ log(1 - tanh(u_i)^2) + log r_i ],

and ``log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))`` is the numerically stable form (the
same as ``torch.distributions.transforms.TanhTransform``), exact where ``1 - tanh(u)^2`` underflows.

The entropy has no closed form. Since the squashing acts per dimension, it splits into 1-d terms,

    H[pi(.|s)] = sum_i ( H[N(mu_i, sigma_i)] + log r_i + E_{u_i}[log(1 - tanh(u_i)^2)] ),

and each expectation is a 1-d Gaussian integral, computed here by Gauss-Hermite quadrature
(deterministic and differentiable, no sampling noise in an entropy bonus).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch.distributions import Distribution, Normal, constraints

from mbpg.interfaces import StochasticPolicy
from mbpg.policies._common import (
    box_bounds,
    check_hidden_sizes,
    constructor_spec,
    initial_log_std,
    mlp,
    require_box_actions,
    resolve_activation,
    resolve_dtype,
    standard_normal,
)
from mbpg.spaces import flat_dim

# Spinning Up's and SB3's SAC bounds on a state-dependent log std: wide enough never to bind in
# normal training, narrow enough to keep exp() and the Gaussian log-density finite.
LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0

# 64 Gauss-Hermite nodes integrate E[log(1 - tanh(u)^2)] to ~1e-10 for sigma <= 1, ~2e-4 at
# sigma = 3 and ~0.3% (relative) at sigma = 10: the integrand bends like 2 log 2 - 2|u| within
# |u| < 1, which the nodes resolve while sigma is of order 1 (checked against scipy's quad in
# tests/test_policies.py).
_GH_NODES, _GH_WEIGHTS = np.polynomial.hermite.hermgauss(64)


def log_one_minus_tanh_sq(u: torch.Tensor) -> torch.Tensor:
    """``log(1 - tanh(u)^2)`` elementwise, stable for large ``|u|``."""
    return 2.0 * (math.log(2.0) - u - torch.nn.functional.softplus(-2.0 * u))


class TanhNormal(Distribution):
    """``a = c + r tanh(u)``, ``u ~ N(mean, diag(std^2))``, over actions ``[B, act_dim]``.

    Args:
        mean: the pre-squash Gaussian's mean, ``[B, act_dim]``.
        std: its standard deviation, ``[B, act_dim]``.
        low: finite lower bounds ``[act_dim]``.
        high: finite upper bounds ``[act_dim]``, ``low < high``.

    ``log_prob(a)`` inverts the squash with ``atanh`` of ``(a - c) / r`` clamped to
    ``[-1 + eps, 1 - eps]`` (``eps`` four ulps of 1 in the dtype), so actions on the bounds have a
    finite log-density; use :meth:`log_prob_pre_tanh` where the pre-squash sample is at hand.
    :attr:`mode` is the componentwise median ``c + r tanh(mean)``; :attr:`mean` and
    :meth:`entropy` are Gauss-Hermite quadratures.
    """

    arg_constraints: dict = {}
    has_rsample = True

    def __init__(
        self,
        mean: torch.Tensor,
        std: torch.Tensor,
        low: torch.Tensor,
        high: torch.Tensor,
        validate_args: bool | None = None,
    ) -> None:
        self.base = Normal(mean, std, validate_args=validate_args)
        self.low, self.high = low, high
        self.centre = (high + low) / 2
        self.radius = (high - low) / 2
        self._eps = 4 * torch.finfo(mean.dtype).eps
        super().__init__(mean.shape[:-1], mean.shape[-1:], validate_args=False)

    @constraints.dependent_property(is_discrete=False, event_dim=1)
    def support(self) -> constraints.Constraint:
        return constraints.independent(constraints.interval(self.low, self.high), 1)

    def squash(self, u: torch.Tensor) -> torch.Tensor:
        """``c + r tanh(u)``, clamped so that rounding never leaves ``[low, high]``."""
        return torch.clamp(self.centre + self.radius * torch.tanh(u), self.low, self.high)

    def rsample(self, sample_shape: torch.Size | tuple = ()) -> torch.Tensor:
        """Reparameterised sample ``[*sample_shape, B, act_dim]`` (torch's global generator)."""
        return self.squash(self.base.rsample(torch.Size(sample_shape)))

    def log_prob_pre_tanh(self, u: torch.Tensor) -> torch.Tensor:
        """``log pi(c + r tanh(u))`` from the pre-squash ``u [..., act_dim]``: ``[...]``."""
        log_det = log_one_minus_tanh_sq(u) + torch.log(self.radius)
        return (self.base.log_prob(u) - log_det).sum(-1)

    def log_prob(self, value: torch.Tensor) -> torch.Tensor:
        """``log pi(a)`` for actions ``a [..., act_dim]`` in the bounded space: ``[...]``."""
        y = (value - self.centre) / self.radius
        u = torch.atanh(torch.clamp(y, -1.0 + self._eps, 1.0 - self._eps))
        return self.log_prob_pre_tanh(u)

    def _gauss_hermite(self, f: Any) -> torch.Tensor:
        """``E_u[f(u)]`` per dimension by Gauss-Hermite quadrature: ``[B, act_dim]``."""
        mean, std = self.base.loc, self.base.scale
        nodes = torch.as_tensor(_GH_NODES, dtype=mean.dtype, device=mean.device)
        weights = torch.as_tensor(_GH_WEIGHTS, dtype=mean.dtype, device=mean.device)
        u = mean.unsqueeze(-1) + math.sqrt(2.0) * std.unsqueeze(-1) * nodes
        return (f(u) * weights).sum(-1) / math.sqrt(math.pi)

    @property
    def mode(self) -> torch.Tensor:
        """The componentwise median ``c + r tanh(mean)`` (tanh is monotone): ``[B, act_dim]``."""
        return self.squash(self.base.loc)

    @property
    def mean(self) -> torch.Tensor:
        """``E[a] = c + r E[tanh(u)]`` by quadrature: ``[B, act_dim]``."""
        return self.centre + self.radius * self._gauss_hermite(torch.tanh)

    def entropy(self) -> torch.Tensor:
        """``H[pi]`` by the 1-d decomposition of the module docstring (quadrature): ``[B]``."""
        expected_log_det = self._gauss_hermite(log_one_minus_tanh_sq)
        return (self.base.entropy() + torch.log(self.radius) + expected_log_det).sum(-1)


class TanhGaussianPolicy(StochasticPolicy):
    """``a = c + r tanh(u)``, ``u ~ N(mu_w(s), diag(sigma^2))``, for Box actions with finite bounds.

    Args:
        observation_space: Box or Discrete (one-hot input).
        action_space: Box with finite ``low < high`` in every dimension.
        hidden_sizes: widths of the hidden layers; ``()`` gives a linear mean.
        activation: ``"tanh"`` (default) or another name / ``nn.Module`` class
            (see :class:`GaussianMLPPolicy`).
        std: initial pre-squash standard deviation, a positive scalar or ``[act_dim]`` values.
        state_dependent_std: False (default): ``log sigma`` is a learnable vector ``[act_dim]``,
            as in the Gaussian MLP. True: the network outputs ``log sigma(s)`` next to
            ``mu(s)`` (as in SAC), clamped to ``[LOG_STD_MIN, LOG_STD_MAX] = [-20, 2]`` and
            initialised to ``log std`` through the output bias; ``std`` must then lie in
            ``[exp(-20), exp(2)]``.
        dtype: ``torch.float32`` (default) or ``torch.float64``.

    ``log_prob(obs, actions)`` takes actions in the bounded space (see :class:`TanhNormal` for
    the clamp at the bounds); ``entropy`` is the quadrature of :meth:`TanhNormal.entropy`;
    ``mode`` (the deterministic action) is ``c + r tanh(mu_w(s))``.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        hidden_sizes: Any = (64, 64),
        activation: Any = "tanh",
        std: Any = 1.0,
        state_dependent_std: bool = False,
        dtype: Any = torch.float32,
    ) -> None:
        super().__init__(observation_space, action_space)
        require_box_actions(action_space, policy="TanhGaussianPolicy", instead="CategoricalMLPPolicy")
        low, high = box_bounds(action_space, dtype=torch.float64)
        if not (torch.isfinite(low).all() and torch.isfinite(high).all() and (low < high).all()):
            raise ValueError(
                "TanhGaussianPolicy needs finite action bounds low < high to squash into, got "
                f"{action_space!r}; use GaussianMLPPolicy for unbounded actions"
            )
        dtype = resolve_dtype(dtype)
        self.act_dim = flat_dim(action_space)
        self.state_dependent_std = bool(state_dependent_std)
        log_std = initial_log_std(std, self.act_dim, dtype=dtype)
        out_dim = 2 * self.act_dim if self.state_dependent_std else self.act_dim
        self.net = mlp(
            self.obs_dim,
            check_hidden_sizes(hidden_sizes),
            out_dim,
            activation=resolve_activation(activation),
            output_gain=0.01,
            dtype=dtype,
        )
        if self.state_dependent_std:
            if log_std.min() < LOG_STD_MIN or log_std.max() > LOG_STD_MAX:
                raise ValueError(
                    f"std: expected values in [exp({LOG_STD_MIN}), exp({LOG_STD_MAX})] with "
                    f"state_dependent_std=True, got {std!r}"
                )
            with torch.no_grad():
                self.net[-1].bias[self.act_dim :] = log_std
        else:
            self.log_std = torch.nn.Parameter(log_std)
        self.register_buffer("low", low.to(dtype))
        self.register_buffer("high", high.to(dtype))
        self._spec = constructor_spec(
            hidden_sizes=hidden_sizes,
            activation=activation,
            std=std,
            state_dependent_std=state_dependent_std,
            dtype=dtype,
        )

    def _mean_std(self, obs: Any) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.net(self.features(obs))
        if self.state_dependent_std:
            mean, log_std = out.split(self.act_dim, dim=-1)
            return mean, torch.clamp(log_std, LOG_STD_MIN, LOG_STD_MAX).exp()
        return out, self.log_std.exp().expand_as(out)

    def distribution(self, obs: Any) -> TanhNormal:
        """The squashed Gaussian over actions ``[B, act_dim]``; ``log_prob -> [B]``."""
        mean, std = self._mean_std(obs)
        # As for the Gaussian policies (policies._common.gaussian): std is positive by construction and
        # torch.distributions' argument check costs more than the arithmetic at rollout batch sizes.
        return TanhNormal(mean, std, self.low, self.high, validate_args=False)

    def mode(self, obs: Any) -> torch.Tensor:
        """``c + r tanh(mu_w(s))``: ``[B, act_dim]``."""
        return self.distribution(obs).mode

    def sample(self, obs: Any, *, generator: torch.Generator | None = None) -> torch.Tensor:
        """Reparameterised squashed sample ``[B, act_dim]`` drawn with ``generator``."""
        return self.sample_and_log_prob(obs, generator=generator)[0]

    def sample_and_log_prob(
        self, obs: Any, *, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(actions [B, act_dim], log_prob [B])``, the log-density from the pre-squash sample.

        Prefer this to ``log_prob(obs, sample(obs))`` where both are needed (SAC's actor loss):
        in float32, ``tanh`` saturates to exactly 1 for ``|u| > ~9`` and the inverse would then
        see a clamped action.
        """
        mean, std = self._mean_std(obs)
        dist = TanhNormal(mean, std, self.low, self.high, validate_args=False)
        u = mean + std * standard_normal(mean, generator)
        return dist.squash(u), dist.log_prob_pre_tanh(u)
