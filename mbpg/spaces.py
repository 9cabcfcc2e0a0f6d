"""Checks and conversions between gymnasium spaces, numpy arrays and torch tensors.

Every error names the argument, what was expected and what came, so that a wrong shape or a NaN
is caught where it enters the library rather than three calls later.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

SUPPORTED_OBSERVATION_SPACES = (spaces.Box, spaces.Discrete)
SUPPORTED_ACTION_SPACES = (spaces.Box, spaces.Discrete)


def check_space(space: Any, *, name: str, allowed: tuple[type, ...]) -> None:
    """Raise ``TypeError`` unless ``space`` is an instance of one of ``allowed``."""
    if not isinstance(space, allowed):
        expected = " or ".join(f"gymnasium.spaces.{a.__name__}" for a in allowed)
        raise TypeError(f"{name}: expected {expected}, got {space!r}")


def flat_dim(space: spaces.Space) -> int:
    """Length of the feature vector of one element: Box -> prod(shape), Discrete -> n (one-hot)."""
    if isinstance(space, spaces.Box):
        return int(np.prod(space.shape, dtype=np.int64))
    if isinstance(space, spaces.Discrete):
        return int(space.n)
    raise TypeError(f"space: expected gymnasium.spaces.Box or Discrete, got {space!r}")


def check_observation(space: spaces.Space, obs: Any, *, name: str = "obs") -> tuple[np.ndarray, bool]:
    """Validate one observation or a batch of them against ``space``.

    Returns ``(array, batched)``: Box observations as float arrays ``[B, *shape]`` (or ``shape``),
    Discrete observations as int64 ``[B]`` (or ``()``).
    """
    arr = np.asarray(obs)
    if np.iscomplexobj(arr):
        raise ValueError(
            f"{name}: expected real values, got complex dtype {arr.dtype} (the imaginary part would be "
            "dropped); pass the real part, or its real and imaginary parts as separate features"
        )
    if isinstance(space, spaces.Discrete):
        if arr.ndim > 1:
            raise ValueError(f"{name}: expected an integer or a 1-d batch of integers, got shape {arr.shape}")
        if not np.issubdtype(arr.dtype, np.integer):
            if (
                np.issubdtype(arr.dtype, np.floating)
                and np.all(np.isfinite(arr))
                and np.all(arr == np.round(arr))
            ):
                arr = arr.astype(np.int64)
            else:
                raise ValueError(f"{name}: expected integers in [0, {space.n}), got {arr!r}")
        lo, hi = space.start, space.start + space.n
        if np.any(arr < lo) or np.any(arr >= hi):
            raise ValueError(f"{name}: expected integers in [{lo}, {hi}), got {arr!r}")
        return arr.astype(np.int64) - space.start, arr.ndim == 1
    if isinstance(space, spaces.Box):
        shape = space.shape
        if arr.shape == shape:
            batched = False
        elif arr.ndim == len(shape) + 1 and arr.shape[1:] == shape:
            batched = True
        else:
            raise ValueError(f"{name}: expected shape {shape} or [batch, *{shape}], got shape {arr.shape}")
        if not np.issubdtype(arr.dtype, np.number) and arr.dtype != np.bool_:
            raise ValueError(f"{name}: expected a numeric array, got dtype {arr.dtype}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: expected finite values, got NaN or inf in {arr!r}")
        return arr, batched
    raise TypeError(f"{name}: unsupported observation space {space!r} (supported: Box, Discrete)")


def obs_to_tensor(
    space: spaces.Space, obs: Any, *, dtype: torch.dtype = torch.float32
) -> tuple[torch.Tensor, bool]:
    """Observation(s) as a float tensor ``[B, flat_dim]``: Box flattened, Discrete one-hot.

    ``obs`` may be numpy or torch; a torch tensor is trusted to be well-formed (learner internals)
    except that a complex one is refused, numpy input is checked with :func:`check_observation`.
    Returns ``(tensor, batched)``.
    """
    if isinstance(obs, torch.Tensor):
        if obs.is_complex():
            raise ValueError(
                f"obs: expected real values, got complex dtype {obs.dtype} (the imaginary part would be "
                "dropped); pass the real part, or its real and imaginary parts as separate features"
            )
        if isinstance(space, spaces.Discrete):
            batched = obs.ndim == 1
            # Raw observations, as the environment gives them (from ``start``), like the numpy path.
            idx = obs.reshape(-1, 1).long() - int(space.start)
            # A comparison rather than one_hot, which torch.func.vmap (per-sample scores) refuses.
            return (idx == torch.arange(space.n)).to(dtype), batched
        batched = obs.ndim == len(space.shape) + 1
        return obs.reshape(-1, flat_dim(space)).to(dtype), batched
    arr, batched = check_observation(space, obs)
    if isinstance(space, spaces.Discrete):
        idx = torch.as_tensor(arr.reshape(-1))
        return torch.nn.functional.one_hot(idx, space.n).to(dtype), batched
    return torch.as_tensor(arr.reshape(-1, flat_dim(space)), dtype=dtype), batched


def check_action(space: spaces.Space, action: Any, *, name: str = "action") -> np.ndarray:
    """Validate one action against ``space`` (shape, finiteness, bounds) and return it as an array."""
    arr = np.asarray(action)
    if isinstance(space, spaces.Discrete):
        if arr.ndim != 0 or not np.issubdtype(arr.dtype, np.integer):
            raise ValueError(
                f"{name}: expected an integer in [{space.start}, {space.start + space.n}), got {action!r}"
            )
        if not space.contains(np.int64(arr)):
            raise ValueError(
                f"{name}: expected an integer in [{space.start}, {space.start + space.n}), got {int(arr)}"
            )
        return arr.astype(np.int64)
    if isinstance(space, spaces.Box):
        if arr.shape != space.shape:
            raise ValueError(f"{name}: expected shape {space.shape}, got shape {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: expected finite values, got {arr!r}")
        if np.any(arr < space.low) or np.any(arr > space.high):
            raise ValueError(f"{name}: expected values in [{space.low}, {space.high}], got {arr!r}")
        return arr.astype(space.dtype, copy=False)
    raise TypeError(f"{name}: unsupported action space {space!r} (supported: Box, Discrete)")


def positive_number(value: Any, *, name: str) -> float:
    """``float(value)``, or ``ValueError`` naming ``name`` unless it is positive and finite."""
    value = float(value)
    if not np.isfinite(value) or value <= 0.0:
        raise ValueError(f"{name}: expected a positive finite number, got {value}")
    return value


def reject_unknown(options: Mapping[str, Any], allowed: Iterable[str], *, where: str) -> None:
    """Raise ``TypeError`` naming every key of ``options`` that is not in ``allowed``."""
    allowed = set(allowed)
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise TypeError(f"{where}: unknown option(s) {unknown}; expected some of {sorted(allowed)}")
