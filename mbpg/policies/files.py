"""Policy files: one call saves a policy, one call loads it back without building it first.

``save_policy(policy, path)`` writes, through :func:`mbpg.checkpoint.save_checkpoint` (atomic, with
a SHA-256 checksum, loaded with ``torch.load(..., weights_only=True)`` only), a dict of plain data:

* ``"format"``: :data:`POLICY_FORMAT`;
* ``"class"``: the policy class's name in :data:`POLICY_CLASSES` (no import paths: only the
  library's own classes are rebuilt);
* ``"observation_space"``, ``"action_space"``: the spaces as plain data (:func:`space_to_data`);
* ``"spec"``: the keyword constructor arguments the policy recorded as ``policy._spec``
  (hidden sizes, activation name, std, dtype name, ...);
* ``"normalizer"``: ``None``, or the arguments of the policy's attached
  :class:`~mbpg.normalization.RunningNormalizer` (``dim``, ``clip``, ``epsilon``, ``dtype``);
* ``"state_dict"``: the policy's ``state_dict()`` (with the normaliser's buffers).

``load_policy(path)`` rebuilds the class from the spaces and the spec, attaches the normaliser and
loads the state_dict strictly. It also reads a learner checkpoint (``Learner.save``) that carries a
``"policy_spec"`` entry (the dict above less ``"format"`` and ``"state_dict"``); one that does not
is refused with a message saying how to get a policy file from it.
"""

from __future__ import annotations

import inspect
from pathlib import Path
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from mbpg.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from mbpg.normalization import RunningNormalizer
from mbpg.policies.linear import (
    LinearFeedbackPolicy,
    LinearGaussianPolicy,
    LinearThresholdPolicy,
    SoftmaxPolicy,
)
from mbpg.policies.mlp import CategoricalMLPPolicy, DeterministicMLPPolicy, GaussianMLPPolicy
from mbpg.policies.tanh import TanhGaussianPolicy

POLICY_FORMAT = "mbpg-policy-v1"

POLICY_CLASSES: dict[str, type] = {
    cls.__name__: cls
    for cls in (
        LinearGaussianPolicy,
        SoftmaxPolicy,
        GaussianMLPPolicy,
        CategoricalMLPPolicy,
        TanhGaussianPolicy,
        DeterministicMLPPolicy,
        LinearFeedbackPolicy,
        LinearThresholdPolicy,
    )
}
"""The classes :func:`load_policy` rebuilds, by the name stored in the file."""

_SPACE_DTYPES = ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "bool")


class PolicyFileError(CheckpointError):
    """A policy file (or a learner checkpoint read as one) that cannot be written or rebuilt."""


def _is_plain(value: Any) -> bool:
    if value is None or isinstance(value, (bool, int, float, str)):
        return True
    if isinstance(value, list):
        return all(_is_plain(v) for v in value)
    return False


def space_to_data(space: spaces.Space) -> dict[str, Any]:
    """A Box (``shape``, ``dtype`` name, ``low``/``high`` as nested lists) or Discrete (``n``,
    ``start``) space as plain data; ``TypeError`` for other spaces."""
    if isinstance(space, spaces.Box):
        return {
            "type": "Box",
            "shape": [int(d) for d in space.shape],
            "dtype": np.dtype(space.dtype).name,
            "low": np.asarray(space.low).tolist(),
            "high": np.asarray(space.high).tolist(),
        }
    if isinstance(space, spaces.Discrete):
        return {"type": "Discrete", "n": int(space.n), "start": int(space.start)}
    raise TypeError(f"space: expected gymnasium.spaces.Box or Discrete, got {space!r}")


def space_from_data(data: Any) -> spaces.Space:
    """The space :func:`space_to_data` described; ``ValueError`` for anything else."""
    if not isinstance(data, dict) or data.get("type") not in ("Box", "Discrete"):
        raise ValueError(f"expected a space as {{'type': 'Box' or 'Discrete', ...}}, got {data!r}")
    try:
        if data["type"] == "Discrete":
            n, start = data["n"], data["start"]
            if not all(isinstance(v, int) and not isinstance(v, bool) for v in (n, start)) or n < 1:
                raise ValueError(f"n and start: expected integers, n >= 1, got {n!r}, {start!r}")
            return spaces.Discrete(n, start=start)
        dtype = data["dtype"]
        if dtype not in _SPACE_DTYPES:
            raise ValueError(f"dtype: expected one of {_SPACE_DTYPES}, got {dtype!r}")
        shape = tuple(data["shape"])
        low = np.asarray(data["low"], dtype=np.float64).reshape(shape)
        high = np.asarray(data["high"], dtype=np.float64).reshape(shape)
        return spaces.Box(low=low.astype(dtype), high=high.astype(dtype), shape=shape, dtype=dtype)
    except (KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"not a valid {data['type']} space description {data!r}: {exc}") from exc


def policy_spec(policy: Any) -> dict[str, Any]:
    """What rebuilds ``policy`` without its weights: ``{"class", "observation_space",
    "action_space", "spec", "normalizer"}``, all plain data.

    Raises :class:`PolicyFileError` where that cannot be written as data: a class outside
    :data:`POLICY_CLASSES` (a subclass included), a constructor argument that is code (a features
    callable, a custom activation class), or an observation normaliser other than a plain
    :class:`~mbpg.normalization.RunningNormalizer`.
    """
    cls = type(policy)
    name = cls.__name__
    if POLICY_CLASSES.get(name) is not cls:
        raise PolicyFileError(
            f"save_policy: {cls.__module__}.{cls.__qualname__} is not one of the library's policy classes "
            f"{sorted(POLICY_CLASSES)}; save its state_dict() and rebuild it yourself"
        )
    spec = getattr(policy, "_spec", None)
    if not isinstance(spec, dict):
        raise PolicyFileError(f"save_policy: this {name} recorded no constructor arguments (_spec)")
    for key, value in spec.items():
        if not _is_plain(value):
            raise PolicyFileError(
                f"save_policy: {name}'s argument {key}={value!r} is not plain data (numbers, strings, "
                "lists), so a file cannot rebuild it; save its state_dict() and rebuild the policy yourself"
            )
    normalizer = getattr(policy, "obs_normalizer", None)
    norm_data = None
    if normalizer is not None:
        if type(normalizer) is not RunningNormalizer:
            raise PolicyFileError(
                f"save_policy: this {name}'s observation normaliser is a {type(normalizer).__name__}, "
                "which a file cannot rebuild (only mbpg.normalization.RunningNormalizer); it is not "
                "saved without it"
            )
        norm_data = {
            "dim": int(normalizer.mean.shape[0]),
            "clip": float(normalizer.clip),
            "epsilon": float(normalizer.epsilon),
            "dtype": str(normalizer.mean.dtype).removeprefix("torch."),
        }
    return {
        "class": name,
        "observation_space": space_to_data(policy.observation_space),
        "action_space": space_to_data(policy.action_space),
        "spec": dict(spec),
        "normalizer": norm_data,
    }


def save_policy(policy: Any, path: str | Path) -> Path:
    """Write ``policy`` (one of :data:`POLICY_CLASSES`, with its observation normaliser if any) to
    ``path`` so that :func:`load_policy` rebuilds it; returns the path.

    Atomic and checksummed (:func:`mbpg.checkpoint.save_checkpoint`); see the module docstring for
    what the file holds. Raises :class:`PolicyFileError` if the policy cannot be described as data.
    """
    state = {"format": POLICY_FORMAT, **policy_spec(policy), "state_dict": policy.state_dict()}
    return save_checkpoint(path, state)


def _rebuild(path: Path, described: Any, state_dict: Any) -> Any:
    if not isinstance(described, dict):
        raise PolicyFileError(f"{path}: expected the policy's description as a dict, got {described!r}")
    name = described.get("class")
    cls = POLICY_CLASSES.get(name) if isinstance(name, str) else None
    if cls is None:
        raise PolicyFileError(
            f"{path}: unknown policy class {name!r}; expected one of {sorted(POLICY_CLASSES)}"
        )
    spec = described.get("spec")
    params = inspect.signature(cls.__init__).parameters
    allowed = sorted(k for k, p in params.items() if p.kind is inspect.Parameter.KEYWORD_ONLY)
    if not isinstance(spec, dict) or not all(isinstance(k, str) and k in allowed for k in spec):
        raise PolicyFileError(
            f"{path}: the {name} constructor arguments {spec!r} are not a dict of its keyword "
            f"arguments {allowed}"
        )
    try:
        obs_space = space_from_data(described.get("observation_space"))
        act_space = space_from_data(described.get("action_space"))
        policy = cls(obs_space, act_space, **spec)
        norm = described.get("normalizer")
        if norm is not None:
            if not isinstance(norm, dict) or set(norm) != {"dim", "clip", "epsilon", "dtype"}:
                raise ValueError(f"normalizer: expected {{'dim', 'clip', 'epsilon', 'dtype'}}, got {norm!r}")
            if norm["dtype"] not in ("float32", "float64"):
                raise ValueError(f"normalizer dtype: expected 'float32' or 'float64', got {norm['dtype']!r}")
            policy.obs_normalizer = RunningNormalizer(
                norm["dim"], clip=norm["clip"], epsilon=norm["epsilon"], dtype=getattr(torch, norm["dtype"])
            )
        policy.load_state_dict(state_dict)
    except Exception as exc:
        raise PolicyFileError(f"{path}: cannot rebuild the {name} it describes: {exc}") from exc
    return policy


def load_policy(path: str | Path) -> Any:
    """The policy saved at ``path`` by :func:`save_policy` (or a learner checkpoint carrying a
    ``"policy_spec"``), rebuilt, with its weights and normaliser loaded.

    The file is read with ``weights_only=True`` only; the class comes from :data:`POLICY_CLASSES`.
    Raises :class:`~mbpg.checkpoint.CheckpointError` for a missing, corrupted or foreign file and
    :class:`PolicyFileError` (a subclass) for a file that does not describe a policy this library
    can rebuild, each naming the file and what was expected.
    """
    path = Path(path)
    state = load_checkpoint(path)
    if isinstance(state, dict) and state.get("format") == POLICY_FORMAT:
        return _rebuild(path, state, state.get("state_dict"))
    if isinstance(state, dict) and "learner" in state and "policy" in state:
        if "policy_spec" in state:
            return _rebuild(path, state["policy_spec"], state["policy"])
        raise PolicyFileError(
            f"{path}: a checkpoint of the {state['learner']!r} learner, which holds its policy's weights but "
            "not how to build the policy; construct the learner, learner.load(path), then "
            "save_policy(learner.policy, policy_path) writes a file load_policy reads"
        )
    found = state.get("format") if isinstance(state, dict) else type(state).__name__
    raise PolicyFileError(f"{path}: expected a policy file of format {POLICY_FORMAT!r}, got {found!r}")
