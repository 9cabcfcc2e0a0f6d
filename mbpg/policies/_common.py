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


def constructor_spec(**kwargs: Any) -> dict[str, Any]:
    """A policy's keyword constructor arguments as plain data, kept as ``policy._spec``.

    ``dtype`` becomes its name (``"float32"``), an activation class of :data:`ACTIVATIONS` its
    name, tuples and numpy arrays lists; anything else (a callable, a custom module class) is kept
    as it is, and :func:`mbpg.policies.save_policy` refuses to write it. The spaces are not in it.
    """
    names = {cls: name for name, cls in ACTIVATIONS.items()}
    out: dict[str, Any] = {}
    for key, value in kwargs.items():
        if isinstance(value, torch.dtype):
            value = str(value).removeprefix("torch.")
        elif isinstance(value, type) and value in names:
            value = names[value]
        elif isinstance(value, torch.Tensor):
            value = value.detach().cpu().numpy().tolist()
        elif isinstance(value, (tuple, list, np.ndarray, np.generic)):
            value = np.asarray(value).tolist()
        out[key] = value
    return out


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


_DIRECT_LAYERS = {nn.Linear: None, nn.Tanh: torch.tanh, nn.ReLU: torch.relu}


def run_mlp(net: nn.Sequential, x: torch.Tensor) -> torch.Tensor:
    """``net(x)`` for an :func:`mlp`, calling its Linear/Tanh/ReLU layers' functions directly.

    The same arithmetic as ``net(x)`` (``Linear.forward`` is ``F.linear``) without the per-module
    ``__call__`` machinery, which costs more than the layer itself on the minibatches of PPO; module
    hooks on the layers are therefore not run. Other layers are called as modules.
    """
    for m in net:
        kind = type(m)
        if kind is nn.Linear:
            x = torch.nn.functional.linear(x, m.weight, m.bias)
        elif kind in _DIRECT_LAYERS:
            x = _DIRECT_LAYERS[kind](x)
        else:
            x = m(x)
    return x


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

    def log_prob_and_entropy(self, obs: Any, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(log pi(a|s) [B], H[pi(.|s)] [B])`` from one forward pass, differentiable, in fewer
        tensor operations than through ``distribution`` (what a learner's minibatch step needs)."""
        mean, std = self._mean_std(obs)
        log_std = std.log()
        z = (actions.to(mean.dtype) - mean) / std
        half_log_2pi = 0.5 * math.log(2 * math.pi)
        logp = (-0.5 * z.square() - log_std).sum(-1) - half_log_2pi * mean.shape[-1]
        entropy = (0.5 + half_log_2pi + log_std).sum(-1)
        return logp, entropy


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

    def log_prob_and_entropy(self, obs: Any, actions: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """``(log pi(a|s) [B], H[pi(.|s)] [B])`` from one forward pass, differentiable, in fewer
        tensor operations than through ``distribution`` (what a learner's minibatch step needs)."""
        log_pi = torch.log_softmax(self.logits(obs), dim=-1)
        logp = log_pi.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
        # Clamped as torch's Categorical.entropy does, so that a -inf logit adds 0, not NaN.
        return logp, -(log_pi.exp() * log_pi.clamp(min=torch.finfo(log_pi.dtype).min)).sum(-1)


# -- rollout actors ------------------------------------------------------------------------------
#
# A rollout step acts on a handful of observations under no_grad. Through nn.Module calls and
# torch.distributions that costs ~15 small torch ops of ~5 us dispatch each, several times the
# arithmetic of a 64-64 network; the same forward pass in numpy on views of the weights costs a
# fraction. ``rollout_actor(generator)`` of the MLP policies returns such an actor (None where a
# policy's forward pass is not a plain MLP); :class:`mbpg.rollout.Sampler` uses it and falls back to
# ``sample_and_log_prob`` otherwise. The noise still comes from the sampler's torch generator, drawn
# in blocks, so seeded rollouts stay reproducible. Sampled actions follow the same distribution as
# ``sample``; stored log-probabilities agree with ``log_prob`` to float rounding (~1e-7).

# Activations a numpy pass mirrors (in place).
_NUMPY_ACTIVATIONS = {
    nn.Tanh: lambda x: np.tanh(x, out=x),
    nn.ReLU: lambda x: np.maximum(x, 0.0, out=x),
}
# Rows of noise drawn from the generator at a time: the first block small (an A2C batch is a few
# steps), doubling up to the last size for long batches.
_NOISE_BLOCKS = (8, 16, 32, 64, 128, 256)


class NumpyMLP:
    """The forward pass of an :func:`mlp` (Linear layers with Tanh or ReLU between) in numpy, on
    views of its weights: an optimiser step or ``load_state_dict`` writes into the same memory, so
    the views stay current while the parameters are not replaced.

    Used by the rollout actors, where a handful of rows go through a small network under no_grad and
    torch's per-operation dispatch costs more than the arithmetic. Its output equals ``net(x)`` up
    to float rounding (``tests/test_policies.py``). Gradients always come from autograd.
    """

    def __init__(self, layers: list[tuple[np.ndarray, np.ndarray, Any]]) -> None:
        self.layers = layers  # [(W [out, in], b [out], activation or None)]

    @classmethod
    def of(cls, net: nn.Sequential) -> NumpyMLP | None:
        """The numpy mirror of ``net``, or None where it is not a CPU :func:`mlp` of those layers."""
        layers: list[tuple[np.ndarray, np.ndarray, Any]] = []
        modules = list(net)
        # Linear layers, each followed by one of the activations except the last.
        for i in range(0, len(modules), 2):
            m, act = modules[i], modules[i + 1] if i + 1 < len(modules) else None
            if type(m) is not nn.Linear or m.bias is None or m.weight.device.type != "cpu":
                return None
            if act is not None and type(act) not in _NUMPY_ACTIVATIONS:
                return None
            function = None if act is None else _NUMPY_ACTIVATIONS[type(act)]
            layers.append((m.weight.detach().numpy(), m.bias.detach().numpy(), function))
        if not layers or layers[-1][2] is not None:  # an mlp ends with a Linear layer
            return None
        return cls(layers)

    @property
    def params(self) -> list[np.ndarray]:
        """The views ``[W_1, b_1, W_2, ...]`` in the order of ``net.parameters()``."""
        return [a for w, b, _ in self.layers for a in (w, b)]

    def forward(self, x: np.ndarray) -> np.ndarray:
        """``net(x)`` for ``x [B, in]``."""
        for w, b, act in self.layers:
            x = x @ w.T
            x += b
            if act is not None:
                x = act(x)
        return x


def _numpy_normalizer(normalizer: Any, dtype: np.dtype) -> Any:
    """``x -> clip((x - mean) / sqrt(var + eps))`` in numpy for a RunningNormalizer (identity for
    None); False where the module is of another kind (the caller then falls back to torch)."""
    if normalizer is None:
        return None
    from mbpg.normalization import RunningNormalizer

    if type(normalizer) is not RunningNormalizer:
        return False
    # Same arithmetic as RunningNormalizer.forward: statistics cast to the input dtype first.
    mean = normalizer.mean.detach().to(_TORCH_OF_NUMPY[dtype]).numpy()
    var = normalizer.var.detach().to(_TORCH_OF_NUMPY[dtype]).numpy()
    scale = np.sqrt(var + np.asarray(normalizer.epsilon, dtype=dtype))
    clip = normalizer.clip
    return lambda x: np.clip((x - mean) / scale, -clip, clip)


class _MLPActor:
    """Shared part of the numpy rollout actors: features and the MLP forward pass."""

    def __init__(self, net: NumpyMLP, normalize: Any, obs_dim: int, dtype: np.dtype, generator: Any) -> None:
        self.net = net
        self.normalize = normalize
        self.obs_dim = obs_dim
        self.dtype = dtype
        self.generator = generator
        self._noise: np.ndarray | None = None
        self._used = 0
        self._blocks = 0

    def forward(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs).reshape(-1, self.obs_dim).astype(self.dtype)
        if self.normalize is not None:
            x = self.normalize(x)
        return self.net.forward(x)

    def noise(self, shape: tuple[int, ...], draw: Any) -> np.ndarray:
        """One row of noise of ``shape``, from a block drawn with ``draw(block_shape)``."""
        if self._noise is None or self._used == len(self._noise) or self._noise.shape[1:] != shape:
            rows = _NOISE_BLOCKS[min(self._blocks, len(_NOISE_BLOCKS) - 1)]
            self._noise = draw((rows, *shape)).numpy()
            self._used = 0
            self._blocks += 1
        row = self._noise[self._used]
        self._used += 1
        return row


class CategoricalMLPActor(_MLPActor):
    """``actor(obs [N, ...], deterministic) -> (indices [N] int64 from 0, log-probs [N] float64)``."""

    def __call__(self, obs: np.ndarray, deterministic: bool = False) -> tuple[np.ndarray, np.ndarray]:
        z = self.forward(obs)
        z = z - z.max(-1, keepdims=True)
        p = np.exp(z)
        total = p.sum(-1, keepdims=True)
        logp = z - np.log(total)
        rows = np.arange(len(z))
        if deterministic:
            a = z.argmax(-1)
        else:
            u = self.noise((len(z),), self._draw_uniform)
            cdf = np.cumsum(p, -1) / total
            # Inverse CDF as in categorical_sample; rounding can leave cdf[-1] just below 1.
            a = np.minimum((cdf < u[:, None]).sum(-1), z.shape[-1] - 1)
        return a.astype(np.int64), logp[rows, a].astype(np.float64)

    def _draw_uniform(self, shape: tuple[int, ...]) -> torch.Tensor:
        return torch.rand(shape, generator=self.generator, dtype=_TORCH_OF_NUMPY[self.dtype])


class GaussianMLPActor(_MLPActor):
    """``actor(obs [N, ...], deterministic) -> (actions [N, act_dim], log-densities [N] float64)``."""

    def __init__(self, *args: Any, log_std: np.ndarray) -> None:
        super().__init__(*args)
        self.log_std = log_std

    def __call__(self, obs: np.ndarray, deterministic: bool = False) -> tuple[np.ndarray, np.ndarray]:
        mean = self.forward(obs)
        if deterministic:
            eps = np.zeros_like(mean)
        else:
            eps = self.noise(mean.shape, self._draw_normal)
        std = np.exp(self.log_std)
        actions = mean + std * eps
        # log N(a; mean, std) with a - mean = std * eps, summed over action dimensions.
        logp = (-0.5 * eps.astype(np.float64) ** 2 - self.log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        return actions, logp

    def _draw_normal(self, shape: tuple[int, ...]) -> torch.Tensor:
        return torch.randn(shape, generator=self.generator, dtype=_TORCH_OF_NUMPY[self.dtype])


_TORCH_OF_NUMPY = {np.dtype(np.float32): torch.float32, np.dtype(np.float64): torch.float64}


def make_rollout_actor(policy: Any, net: nn.Sequential, cls: type, generator: Any, **kwargs: Any) -> Any:
    """A numpy actor of class ``cls`` for ``policy`` whose forward pass is ``net(features(obs))``,
    or None where that cannot be mirrored (non-Box observations, other layers or normalisers)."""
    if not isinstance(policy.observation_space, spaces.Box):
        return None
    numpy_net = NumpyMLP.of(net)
    if numpy_net is None:
        return None
    dtype = np.dtype(np.float32) if policy._dtype() == torch.float32 else np.dtype(np.float64)
    normalize = _numpy_normalizer(policy.obs_normalizer, dtype)
    if normalize is False:
        return None
    return cls(numpy_net, normalize, policy.obs_dim, dtype, generator, **kwargs)
