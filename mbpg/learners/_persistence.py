"""What a learner's checkpoint holds beyond tensors: its config as plain data, its generators, its
update log, its policy's description.

:class:`~mbpg.learners.base.BatchLearner` writes and reads its checkpoints through these
(:meth:`~mbpg.learners.base.BatchLearner.save`, ``load`` and the checkpoints of ``learn``); they
are re-exported from :mod:`mbpg.learners.base` for the code that imported them from there.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import torch

from mbpg.checkpoint import numpy_generator_state, restore_numpy_generator
from mbpg.results import UpdateMetrics


def policy_spec_entry(policy: Any) -> dict[str, Any]:
    """``{"policy_spec": ...}`` (:func:`mbpg.policies.files.policy_spec`) where ``policy`` can be
    described as data, else nothing (a user's policy class, a features callable)."""
    from mbpg.policies.files import PolicyFileError, policy_spec

    try:
        return {"policy_spec": policy_spec(policy)}
    except PolicyFileError:
        return {}


# -- generators, found by scanning -----------------------------------------------------------------

_SCANNED_PACKAGES = ("mbpg", "planners", "imitation", "pipelines")
_SKIPPED = ("_sampler", "_sampler_env")  # rebuilt from (seed, iteration), never restored


def find_generators(learner: Any, *, max_depth: int = 6) -> dict[str, torch.Generator | np.random.Generator]:
    """Every ``torch.Generator`` and ``numpy.random.Generator`` reachable from ``learner``'s attributes.

    Keys are attribute paths (``"generator"``, ``"_policy.noise_gen"``, ``"model.members[0].rng"``).
    The scan follows attributes of objects from this project's packages and ``torch.nn.Module``
    (so the policy, critics and models are covered), dicts, lists and tuples, each object once;
    it skips the sampler, which restarts from ``(seed, iteration)``. Randomness it cannot see:
    the global torch/numpy generators, Python's ``random`` and generators inside third-party
    objects (a gymnasium env's ``np_random`` behind a wrapper).
    """
    found: dict[str, Any] = {}
    seen: set[int] = set()

    def visit(obj: Any, path: str, depth: int) -> None:
        if id(obj) in seen or depth > max_depth:
            return
        if isinstance(obj, (torch.Generator, np.random.Generator)):
            seen.add(id(obj))
            found[path] = obj
            return
        if isinstance(obj, (str, bytes, int, float, bool, torch.Tensor, np.ndarray)) or obj is None:
            return
        seen.add(id(obj))
        if isinstance(obj, dict):
            for k, v in obj.items():
                visit(v, f"{path}[{k!r}]", depth + 1)
        elif isinstance(obj, (list, tuple)):
            for i, v in enumerate(obj):
                visit(v, f"{path}[{i}]", depth + 1)
        elif isinstance(obj, torch.nn.Module) or type(obj).__module__.split(".")[0] in _SCANNED_PACKAGES:
            attrs = getattr(obj, "__dict__", None)
            if attrs is None:
                return
            for k, v in attrs.items():
                if depth == 0 and k in _SKIPPED:
                    continue
                if k in ("_parameters", "_buffers"):
                    continue  # tensors only
                name = k if k != "_modules" else ""
                sub = f"{path}.{name}" if path and name else (path or name)
                visit(v, sub, depth + 1)

    visit(learner, "", 0)
    return found


def generator_state(gen: Any, key: str) -> dict[str, Any]:
    if isinstance(gen, torch.Generator):
        if gen.device.type != "cpu":
            raise ValueError(
                f"generator {key!r}: only CPU torch generators are checkpointed, got {gen.device}"
            )
        return {"kind": "torch", "state": gen.get_state()}
    return {"kind": "numpy", "state": numpy_generator_state(gen)}


def restore_generator(gen: Any, saved: dict[str, Any], key: str) -> None:
    kind = "torch" if isinstance(gen, torch.Generator) else "numpy"
    if saved["kind"] != kind:
        raise ValueError(f"generator {key!r}: the checkpoint holds a {saved['kind']} one, this is {kind}")
    if kind == "torch":
        gen.set_state(saved["state"])
    else:
        restore_numpy_generator(gen, saved["state"])


def metrics_to_plain(m: UpdateMetrics) -> dict[str, Any]:
    return {
        "iteration": m.iteration,
        "steps": m.steps,
        "episodes": m.episodes,
        "wall_time": m.wall_time,
        "episode_return_mean": m.episode_return_mean,
        "values": dict(m.values),
    }


def metrics_from_plain(d: dict[str, Any]) -> UpdateMetrics:
    return UpdateMetrics(
        iteration=int(d["iteration"]),
        steps=int(d["steps"]),
        episodes=int(d["episodes"]),
        wall_time=float(d["wall_time"]),
        episode_return_mean=float(d["episode_return_mean"]),
        values={k: float(v) for k, v in d["values"].items()},
    )


def config_state(config: Any) -> dict[str, Any]:
    """A config dataclass as plain data for a checkpoint: fields holding other objects (a callable,
    a module) as their repr. :func:`restore_config` reads it back."""
    return {k: _plain(v) for k, v in dataclasses.asdict(config).items()}


def _is_plain(value: Any) -> bool:
    """Whether :func:`config_state` stores ``value`` as data (not as its repr)."""
    return isinstance(value, str) or _plain(value) != repr(value)


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


def config_differences(current: Any, saved: dict[str, Any]) -> list[tuple[str, Any, Any]]:
    """``[(field, saved value, current value)]`` for each field of the config dataclass ``current``
    stored as plain data in ``saved`` (:func:`config_state`) with another value; empty if none."""
    out = []
    for f in dataclasses.fields(current):
        now = getattr(current, f.name)
        if f.name not in saved or not _is_plain(now):
            continue
        if not _same(saved[f.name], _plain(now)):
            out.append((f.name, saved[f.name], now))
    return out


def restore_config(current: Any, saved: dict[str, Any]) -> Any:
    """``current`` with the saved values of every field that was stored as plain data.

    Fields holding other objects (a callable, a module) were stored as their repr and keep the
    value of the learner being loaded into.
    """
    updates = {}
    for f in dataclasses.fields(current):
        if f.name not in saved:
            continue
        value, now = saved[f.name], getattr(current, f.name)
        if isinstance(now, tuple) and isinstance(value, list):
            value = tuple(value)
        if _plain(now) == repr(now) and not isinstance(now, str):
            continue  # not plain data: keep the live object
        updates[f.name] = value
    return dataclasses.replace(current, **updates)


def _plain(value: Any) -> Any:
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return repr(value)
