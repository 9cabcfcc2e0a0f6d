"""Plumbing shared by the policies: argument checks, the MLP builder, and sampling with a generator.

The maths of each policy stays in its own module; only what would otherwise be copied lives here.

The MLP initialisation is the orthogonal one of CleanRL's ``layer_init`` and Stable-Baselines3's
``ortho_init``: hidden layers with gain sqrt(2), the output layer with a small gain (0.01) so that
the initial policy is close to state-independent (Andrychowicz et al. 2021, "What matters in
on-policy reinforcement learning?", Sec. 3.2, recommend the small last layer).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn
from torch.distributions import Categorical, Independent, Normal

_DTYPES = {
    "float32": torch.float32,
    "float64": torch.float64,
    torch.float32: torch.float32,
    torch.float64: torch.float64,
}

ACTIVATIONS: dict[str, type[nn.Module]] = {
    "tanh": nn.Tanh,
    "relu": nn.ReLU,
    "elu": nn.ELU,
    "gelu": nn.GELU,
    "silu": nn.SiLU,
    "leaky_relu": nn.LeakyReLU,
}


def resolve_dtype(dtype: Any) -> torch.dtype:
    """``torch.float32`` / ``torch.float64`` (or their names) as a torch dtype; else ValueError."""
    try:
        return _DTYPES[dtype]
    except (KeyError, TypeError):
        raise ValueError(
            f"dtype: expected torch.float32 or torch.float64 (or 'float32', 'float64'), got {dtype!r}"
        ) from None


def require_box_actions(space: spaces.Space, *, policy: str, instead: str) -> None:
    """Raise ``TypeError`` unless ``space`` is a Box, suggesting the policy ``instead``."""
    if not isinstance(space, spaces.Box):
        raise TypeError(
            f"{policy} needs a gymnasium.spaces.Box action space (continuous actions), "
            f"got {space!r}; for Discrete actions use {instead}"
        )


def require_discrete_actions(space: spaces.Space, *, policy: str, instead: str) -> None:
    """Raise ``TypeError`` unless ``space`` is Discrete, suggesting the policy ``instead``."""
    if not isinstance(space, spaces.Discrete):
        raise TypeError(
            f"{policy} needs a gymnasium.spaces.Discrete action space, got {space!r}; "
            f"for Box (continuous) actions use {instead}"
        )


def check_hidden_sizes(hidden_sizes: Any) -> tuple[int, ...]:
    """A sequence of positive ints (empty means a linear map) as a tuple; else ValueError."""
    ok = isinstance(hidden_sizes, Sequence) and not isinstance(hidden_sizes, str)
    ok = ok and all(
        isinstance(h, (int, np.integer)) and not isinstance(h, bool) and h > 0 for h in hidden_sizes
    )
    if not ok:
        raise ValueError(
            f"hidden_sizes: expected a sequence of positive integers such as (64, 64), got {hidden_sizes!r}"
        )
    return tuple(int(h) for h in hidden_sizes)


def resolve_activation(activation: Any) -> type[nn.Module]:
    """An activation name (see :data:`ACTIVATIONS`) or an ``nn.Module`` class; else ValueError."""
    if isinstance(activation, str) and activation in ACTIVATIONS:
        return ACTIVATIONS[activation]
    if isinstance(activation, type) and issubclass(activation, nn.Module):
        return activation
    raise ValueError(
        f"activation: expected one of {sorted(ACTIVATIONS)} or an nn.Module class, got {activation!r}"
    )


def initial_log_std(std: Any, act_dim: int, *, dtype: torch.dtype) -> torch.Tensor:
    """``log(std)`` as a tensor ``[act_dim]`` from a positive scalar or ``act_dim`` values."""
    try:
        arr = np.asarray(std, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"std: expected a positive number or {act_dim} of them, got {std!r}") from None
    if arr.shape not in ((), (act_dim,)):
        raise ValueError(
            f"std: expected a positive scalar or an array of shape ({act_dim},), got shape {arr.shape}"
        )
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ValueError(f"std: expected positive finite values, got {std!r}")
    return torch.log(torch.as_tensor(np.broadcast_to(arr, (act_dim,)).copy(), dtype=dtype))


def mlp(
    in_dim: int,
    hidden_sizes: tuple[int, ...],
    out_dim: int,
    *,
    activation: type[nn.Module],
    output_gain: float,
    dtype: torch.dtype,
) -> nn.Sequential:
    """``in_dim -> hidden_sizes -> out_dim`` with orthogonal init (gain sqrt(2), last layer
    ``output_gain``) and zero biases; no activation after the last layer."""
    sizes = (in_dim, *hidden_sizes, out_dim)
    layers: list[nn.Module] = []
    for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
        layer = nn.Linear(n_in, n_out, dtype=dtype)
        last = i == len(sizes) - 2
        nn.init.orthogonal_(layer.weight, gain=output_gain if last else math.sqrt(2.0))
        nn.init.zeros_(layer.bias)
        layers.append(layer)
        if not last:
            layers.append(activation())
    return nn.Sequential(*layers)


def standard_normal(like: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """Standard normal noise shaped like ``like`` drawn with ``generator``.

    ``torch.distributions`` samplers take no generator, so the policies draw the noise themselves;
    ``mean + std * noise`` is also the reparameterised sample (differentiable in mean and std).
    """
    return torch.randn(like.shape, generator=generator, dtype=like.dtype, device=like.device)


def categorical_sample(logits: torch.Tensor, generator: torch.Generator | None) -> torch.Tensor:
    """Indices ``[B]`` drawn from ``softmax(logits [B, n])`` with ``generator``.

    Inverse-CDF sampling with one uniform per row: half the cost of ``torch.multinomial`` for the
    small batches of a rollout step.
    """
    cdf = torch.softmax(logits, dim=-1).cumsum(-1)
    u = torch.rand((*cdf.shape[:-1], 1), generator=generator, dtype=cdf.dtype, device=cdf.device)
    # Rounding can leave cdf[-1] just below 1; clamp so u above it still picks the last index.
    return (cdf < u).sum(-1).clamp_max(cdf.shape[-1] - 1)


# Argument validation in torch.distributions costs more than the arithmetic for the small batches
# of a rollout step; the policies check their inputs themselves, so it is switched off.
def gaussian(mean: torch.Tensor, std: torch.Tensor) -> Independent:
    """``N(mean, diag(std^2))`` over the last axis (``log_prob -> [B]``)."""
    return Independent(Normal(mean, std, validate_args=False), 1, validate_args=False)


def categorical(logits: torch.Tensor) -> Categorical:
    """``Categorical`` over indices of the last axis of ``logits``."""
    return Categorical(logits=logits, validate_args=False)


def gaussian_sample_and_log_prob(
    mean: torch.Tensor, std: torch.Tensor, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """A reparameterised sample ``[B, act_dim]`` and its log-density ``[B]``, one pass."""
    actions = mean + std * standard_normal(mean, generator)
    return actions, gaussian(mean, std).log_prob(actions)


def categorical_sample_and_log_prob(
    logits: torch.Tensor, generator: torch.Generator | None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Indices ``[B]`` drawn from ``softmax(logits)`` and their log-probabilities ``[B]``, one pass."""
    actions = categorical_sample(logits, generator)
    return actions, torch.log_softmax(logits, dim=-1).gather(-1, actions[:, None]).squeeze(-1)


def box_bounds(space: spaces.Box, *, dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    """The flattened bounds ``(low [act_dim], high [act_dim])`` of a Box as tensors."""
    low = torch.as_tensor(np.asarray(space.low, dtype=np.float64).reshape(-1), dtype=dtype)
    high = torch.as_tensor(np.asarray(space.high, dtype=np.float64).reshape(-1), dtype=dtype)
    return low, high


def as_matrix(value: Any, shape: tuple[int, ...], *, name: str) -> np.ndarray:
    """``value`` as a finite float64 array of exactly ``shape``; else ValueError naming ``name``."""
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected a numeric array of shape {shape}, got {value!r}") from None
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got {arr!r}")
    return arr


class GaussianHead:
    """``distribution``, ``mode``, ``sample`` and ``sample_and_log_prob`` of a diagonal Gaussian
    policy, from its ``_mean_std(obs) -> (mean [B, act_dim], std [B, act_dim])`` and ``log_std``.

    Mixed into the Gaussian policies ahead of :class:`~mbpg.interfaces.StochasticPolicy`, so the
    distribution code is written once; each policy keeps only how it computes the mean.
    """

    @property
    def std(self) -> np.ndarray:
        """``sigma`` as a numpy array ``[act_dim]``."""
        return self.log_std.detach().exp().cpu().numpy().astype(np.float64)

    def distribution(self, obs: Any) -> Independent:
        """``N(mean(s), diag(sigma^2))`` over actions ``[B, act_dim]``; ``log_prob -> [B]``."""
        return gaussian(*self._mean_std(obs))

    def mode(self, obs: Any) -> torch.Tensor:
        """The mean action: ``[B, act_dim]``."""
        return self._mean_std(obs)[0]

    def sample(self, obs: Any, *, generator: torch.Generator | None = None) -> torch.Tensor:
        """Reparameterised sample ``mean + sigma * eps``, ``eps ~ N(0, I)`` from ``generator``."""
        mean, std = self._mean_std(obs)
        return mean + std * standard_normal(mean, generator)

    def sample_and_log_prob(
        self, obs: Any, *, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(actions [B, act_dim], log_prob [B])`` from one forward pass."""
        return gaussian_sample_and_log_prob(*self._mean_std(obs), generator)


class CategoricalHead:
    """The same four methods for a categorical policy, from its ``logits(obs) -> [B, n]``."""

    def distribution(self, obs: Any) -> Categorical:
        """``Categorical`` over indices ``0..n-1``; ``log_prob(actions [B]) -> [B]``."""
        return categorical(self.logits(obs))

    def mode(self, obs: Any) -> torch.Tensor:
        """The most likely action index: ``[B]`` (ties go to the lowest index)."""
        return self.logits(obs).argmax(dim=-1)

    def sample(self, obs: Any, *, generator: torch.Generator | None = None) -> torch.Tensor:
        """Action indices ``[B]`` drawn with ``generator``."""
        return categorical_sample(self.logits(obs), generator)

    def sample_and_log_prob(
        self, obs: Any, *, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(actions [B], log_prob [B])`` from one forward pass."""
        return categorical_sample_and_log_prob(self.logits(obs), generator)
