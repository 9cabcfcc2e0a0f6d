"""Jobs and their keys: what an ``(entry, seed)`` job is given, described as JSON two runs can compare.

:class:`JobSpec` is one job of :func:`~mbpg.experiment.compare`; its :meth:`~JobSpec.key` holds
everything that changes its result (the factory described to its module, name and partial
arguments, the environment, seed, budget and evaluation protocol). :func:`describe` turns what a
run was given into JSON and :func:`first_difference` names the first field where two such keys
differ. A job file (:func:`job_file_content`, :func:`read_job_file`, :func:`finished_result`)
carries the job's key, its result and a SHA-256 of its content, and is checked field by field when
read back. :class:`JobFailure` is a job that raised.
"""

from __future__ import annotations

import dataclasses
import enum
import functools
import hashlib
import json
import math
import re
import types
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path, PurePath
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mbpg.checkpoint import atomic_write

Factory = Callable[[gym.Env, int], Any]
EVAL_SEED_OFFSET = 1_000_003


@dataclass(frozen=True)
class JobSpec:
    """Everything one ``(entry, seed)`` job needs; picklable for the process runner."""

    entry: str
    factory: Factory
    env_id: str
    env_kwargs: Mapping[str, Any]
    seed: int
    budget: int
    eval_every: int
    eval_episodes: int
    eval_deterministic: bool
    checkpoint_every: int | None = None
    """Checkpoint (and restart the sampler) every this many learner iterations; None: never."""
    out_dir: str | None = None
    """Where the job writes ``jobs/<name>.json`` and ``checkpoints/<name>/``; None: nowhere."""
    resume: bool = False
    """Continue from the job's checkpoint if there is one (else start it afresh)."""
    frozen_key: Mapping[str, Any] | None = None
    """:meth:`key` as computed before any job ran (a factory whose objects a job changes in place
    keeps the key it started with); None: computed when asked."""

    @property
    def name(self) -> str:
        """``<entry>__seed<k>``, the entry made safe for a file name (a hash keeps it unique)."""
        return f"{_file_name(self.entry)}__seed{self.seed}"

    @property
    def result_path(self) -> Path | None:
        return Path(self.out_dir) / "jobs" / f"{self.name}.json" if self.out_dir is not None else None

    @property
    def checkpoint_dir(self) -> Path | None:
        if self.out_dir is None or self.checkpoint_every is None:
            return None
        return Path(self.out_dir) / "checkpoints" / self.name

    def key(self) -> dict[str, Any]:
        """Every field that changes the job's result, as JSON: a finished job, a checkpoint or a
        run manifest is reused only if its key is this one.

        ``factory`` is :func:`describe` of the factory (its module and name, a ``functools.partial``'s
        arguments and keywords, the fields of dataclass settings); ``eval_seed`` the seed of every
        evaluation (``seed + EVAL_SEED_OFFSET``).
        """
        if self.frozen_key is not None:
            return json.loads(json.dumps(self.frozen_key))
        key = {
            "entry": self.entry,
            "seed": self.seed,
            "factory": describe(self.factory),
            "env_id": self.env_id,
            "env_kwargs": describe(dict(self.env_kwargs)),
            "budget": self.budget,
            "eval_every": self.eval_every,
            "eval_episodes": self.eval_episodes,
            "eval_deterministic": self.eval_deterministic,
            "eval_seed": self.seed + EVAL_SEED_OFFSET,
            "checkpoint_every": self.checkpoint_every,
        }
        return json.loads(json.dumps(key))

    def with_frozen_key(self) -> JobSpec:
        """This spec with :meth:`key` computed now and kept."""
        return dataclasses.replace(self, frozen_key=self.key())


def _file_name(entry: str) -> str:
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", entry)
    if safe != entry:
        safe += "-" + hashlib.sha256(entry.encode()).hexdigest()[:8]
    return safe


# -- keys: what a run was given, as JSON two runs can compare ------------------------------------

_MAX_DEPTH = 24


def describe(obj: Any) -> Any:
    """A JSON description of ``obj`` that differs wherever two runs were given different things.

    Numbers, strings, booleans and None stand for themselves (a non-finite float as
    ``{"__float__": "nan"}``, so that it equals itself); lists, tuples and mappings element by
    element (mapping keys as strings, sorted); functions and classes as ``{"__callable__":
    "module.qualname"}``; a ``functools.partial`` as its function, ``__args__`` and keywords; a
    dataclass as its type and fields; arrays and tensors as dtype, shape and a SHA-256 of their bytes;
    a ``torch.nn.Module`` as its type and ``state_dict()``; random generators by their state; other
    objects as their type and attributes (a repr with a memory address is left out). A lambda or a
    local function, which its name does not identify, adds a hash of its code and its closure.
    """
    return _describe(obj, 0, frozenset())


def _qualname(obj: Any) -> str:
    module = getattr(obj, "__module__", None) or "?"
    name = getattr(obj, "__qualname__", None) or getattr(obj, "__name__", None) or type(obj).__name__
    return f"{module}.{name}"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _code_digest(code: types.CodeType) -> str:
    consts = [_code_digest(c) if isinstance(c, types.CodeType) else repr(c) for c in code.co_consts]
    return _sha256(code.co_code + repr((consts, code.co_names)).encode())


def _describe(obj: Any, depth: int, seen: frozenset[int]) -> Any:
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        value = float(obj)
        return value if math.isfinite(value) else {"__float__": repr(value)}
    if isinstance(obj, PurePath):
        return str(obj)
    if isinstance(obj, (bytes, bytearray)):
        return {"__bytes__": _sha256(bytes(obj))}
    if isinstance(obj, types.FunctionType) and "<" in obj.__qualname__:
        # A lambda or local function: its name does not tell two apart, its code and closure do.
        code = obj.__code__
        cells = [c.cell_contents if c.cell_contents is not obj else None for c in obj.__closure__ or ()]
        return {
            "__callable__": _qualname(obj),
            "code": _code_digest(code),
            "closure": _describe(cells, depth + 1, seen | {id(obj)}),
            "defaults": _describe([obj.__defaults__, obj.__kwdefaults__], depth + 1, seen | {id(obj)}),
        }
    if isinstance(obj, (type, types.FunctionType, types.BuiltinFunctionType)):
        return {"__callable__": _qualname(obj)}
    if isinstance(obj, types.ModuleType):
        return {"__module__": obj.__name__}
    name = _qualname(type(obj))
    if depth > _MAX_DEPTH or id(obj) in seen:
        return {"__type__": name}
    seen = seen | {id(obj)}

    def sub(value: Any) -> Any:
        return _describe(value, depth + 1, seen)

    if isinstance(obj, enum.Enum):
        return {"__type__": name, "name": obj.name}
    if isinstance(obj, functools.partial):
        keywords = {str(k): sub(v) for k, v in sorted(obj.keywords.items())}
        return {"__partial__": sub(obj.func), "__args__": [sub(a) for a in obj.args], **keywords}
    if isinstance(obj, types.MethodType):
        return {"__callable__": _qualname(obj.__func__), "__self__": sub(obj.__self__)}
    if isinstance(obj, Mapping):
        items = sorted(
            (((k if isinstance(k, str) else repr(k)), v) for k, v in obj.items()), key=lambda kv: kv[0]
        )
        return {k: sub(v) for k, v in items}
    if isinstance(obj, (list, tuple)):
        return [sub(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return sorted((sub(v) for v in obj), key=lambda v: json.dumps(v, sort_keys=True))
    if isinstance(obj, np.ndarray):
        if obj.dtype == object:
            return {"__array__": "object", "shape": list(obj.shape), "items": [sub(v) for v in obj.ravel()]}
        data = np.ascontiguousarray(obj).tobytes()
        return {"__array__": str(obj.dtype), "shape": list(obj.shape), "sha256": _sha256(data)}
    if isinstance(obj, torch.Tensor):
        t = obj.detach().cpu().contiguous()
        try:
            data = t.reshape(-1).view(torch.uint8).numpy().tobytes()
        except (RuntimeError, TypeError):  # layouts without a flat byte view (sparse tensors)
            data = repr(t).encode()
        return {"__tensor__": str(t.dtype), "shape": list(t.shape), "sha256": _sha256(data)}
    if isinstance(obj, torch.nn.Module):
        return {"__type__": name, "state": sub(obj.state_dict())}
    if isinstance(obj, torch.Generator):
        return {"__type__": name, "state": sub(obj.get_state())}
    if isinstance(obj, np.random.Generator):
        return {"__type__": name, "state": sub(obj.bit_generator.state)}
    if isinstance(obj, gym.spaces.Space):
        return {"__type__": name, "repr": repr(obj)}
    if isinstance(obj, gym.Env):
        spec = obj.spec
        return {"__type__": name, "id": spec.id if spec else None, "kwargs": sub(spec.kwargs if spec else {})}
    if dataclasses.is_dataclass(obj):
        return {
            "__type__": name,
            **{f.name: sub(getattr(obj, f.name, None)) for f in dataclasses.fields(obj)},
        }
    attrs = _attributes(obj)
    if attrs:
        return {"__type__": name, **{k: sub(v) for k, v in sorted(attrs.items())}}
    text = repr(obj)
    return {"__type__": name} if " at 0x" in text else {"__type__": name, "repr": text}


def _attributes(obj: Any) -> dict[str, Any]:
    attrs = dict(vars(obj)) if isinstance(getattr(obj, "__dict__", None), dict) else {}
    for cls in type(obj).__mro__:
        slots = cls.__dict__.get("__slots__", ())
        for slot in (slots,) if isinstance(slots, str) else slots:
            if slot not in ("__dict__", "__weakref__") and hasattr(obj, slot):
                attrs.setdefault(slot, getattr(obj, slot))
    return attrs


_ABSENT = object()


def _same(a: Any, b: Any) -> bool:
    return a == b and isinstance(a, bool) == isinstance(b, bool)


def _join(path: str, key: str) -> str:
    if key.startswith("__") and key.endswith("__") and len(key) > 4:
        key = key.strip("_")  # __partial__ -> partial, __args__ -> args
    return f"{path}.{key}" if path else key


def first_difference(then: Any, now: Any, path: str = "") -> tuple[str, Any, Any] | None:
    """The first field where two keys differ, as ``(field path, value then, value now)``; None if
    they are the same. A path reads ``factory.config.learning_rate`` or ``env_kwargs.preset``."""
    if isinstance(then, dict) and isinstance(now, dict):
        if _kind(then) != _kind(now):  # another type, function or kind of thing: shown whole
            return path or "(the whole key)", then, now
        for k in [*now, *(k for k in then if k not in now)]:
            if k not in then or k not in now:
                return _join(path, k), then.get(k, _ABSENT), now.get(k, _ABSENT)
            diff = first_difference(then[k], now[k], _join(path, k))
            if diff is not None:
                return diff
        return None
    if isinstance(then, list) and isinstance(now, list) and len(then) == len(now):
        for i, (a, b) in enumerate(zip(then, now, strict=True)):
            diff = first_difference(a, b, f"{path}[{i}]")
            if diff is not None:
                return diff
        return None
    return None if _same(then, now) else (path or "(the whole key)", then, now)


_KIND_VALUES = ("__type__", "__callable__", "__array__", "__tensor__", "__module__")


def _kind(d: dict[str, Any]) -> tuple[tuple[str, Any], ...]:
    """The markers of a :func:`describe` dict (with the type or function they name)."""
    return tuple(
        (k, d[k] if k in _KIND_VALUES else None) for k in d if k.startswith("__") and k.endswith("__")
    )


def _readable(value: Any) -> str:
    """A :func:`describe` value as short Python-like text: ``partial(mod.f, kind='a')``."""
    if isinstance(value, list):
        return "[" + ", ".join(_readable(v) for v in value) + "]"
    if not isinstance(value, dict):
        return repr(value)
    if set(value) == {"__callable__"}:
        return value["__callable__"]
    if set(value) == {"__float__"}:
        return value["__float__"]
    plain = ", ".join(f"{k}={_readable(v)}" for k, v in value.items() if not k.startswith("__"))
    if "__partial__" in value:
        args = "".join(f", {_readable(a)}" for a in value.get("__args__", []))
        return f"partial({_readable(value['__partial__'])}{args}{', ' + plain if plain else ''})"
    if "__type__" in value:
        return f"{value['__type__'].rsplit('.', 1)[-1]}({plain})"
    if any(k.startswith("__") for k in value):
        return json.dumps(value, sort_keys=True)
    return "{" + plain + "}"


def _shown(value: Any, limit: int = 100) -> str:
    text = "(absent)" if value is _ABSENT else _readable(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _difference_text(diff: tuple[str, Any, Any]) -> str:
    field_, then, now = diff
    return f"{field_}: {_shown(then)} there, {_shown(now)} now"


# -- job files: a key, a result, a checksum -------------------------------------------------------

JOB_FORMAT = "mbpg-job-v2"


def _content_digest(content: Mapping[str, Any]) -> str:
    rest = {k: v for k, v in content.items() if k != "sha256"}
    return _sha256(json.dumps(rest, sort_keys=True, separators=(",", ":")).encode())


def job_file_content(key: Mapping[str, Any], body: Mapping[str, Any]) -> dict[str, Any]:
    """What a job file holds: ``{"format", "key", **body, "sha256"}``, the SHA-256 over the rest
    (canonical JSON), so that a hand edit anywhere in the file is found when it is read back."""
    content = {"format": JOB_FORMAT, "key": json.loads(json.dumps(dict(key))), **body}
    content["sha256"] = _content_digest(content)
    return content


def _write_job_file(path: Path, content: Mapping[str, Any]) -> None:
    # json writes floats with repr: read back, the numbers are bitwise the ones computed.
    _atomic_write_text(path, json.dumps(content, indent=1) + "\n")


def read_job_file(
    path: Path, key: Mapping[str, Any], check: Callable[[Mapping[str, Any]], None] | None = None
) -> dict[str, Any]:
    """The content of the job file ``path``, checked as a whole against the job ``key``.

    Raises ``ValueError`` naming the file (and the field) for a file that is unreadable, not JSON,
    of another format, missing a field, of wrong types (``check(content)`` raises
    ``ValueError("field: reason")`` for the job's own fields), edited (its SHA-256 does not match)
    or written by a job of another configuration (its key differs).
    """
    advice = "delete it to rerun the job"
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: cannot be read as a job result ({exc}); {advice}") from exc
    try:
        content = json.loads(text)
    except json.JSONDecodeError as exc:  # written atomically: only an outside hand truncates it
        raise ValueError(f"{path}: not a job result ({exc}); {advice}") from exc
    if not isinstance(content, dict):
        raise ValueError(f"{path}: not a job result (a JSON {type(content).__name__}); {advice}")
    if content.get("format") != JOB_FORMAT:
        raise ValueError(
            f"{path}: format: expected {JOB_FORMAT!r}, got {content.get('format')!r} (another version "
            f"of mbpg, or not a job result); {advice}"
        )
    try:
        for name, kind, what in (("key", dict, "an object"), ("sha256", str, "a string")):
            if name not in content:
                raise ValueError(f"{name}: missing")
            if not isinstance(content[name], kind):
                raise ValueError(f"{name}: expected {what}, got {_shown(content[name])}")
        if check is not None:
            check(content)
    except ValueError as exc:
        raise ValueError(f"{path}: {exc}; {advice}") from None
    if _content_digest(content) != content["sha256"]:
        raise ValueError(f"{path}: edited or damaged (its sha256 does not match its content); {advice}")
    diff = first_difference(content["key"], json.loads(json.dumps(dict(key))))
    if diff is not None:
        raise ValueError(
            f"{path}: a job of another configuration ({_difference_text(diff)}); resume with the "
            "settings of the run there, or use another out_dir"
        )
    return content


@dataclass(frozen=True)
class JobFailure:
    """A job that raised: its entry, seed, the original exception type and message, the traceback."""

    entry: str
    seed: int
    error_type: str
    message: str
    traceback: str


def _atomic_write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda fh: fh.write(text.encode()))


def finished_result(
    spec: Any, *, check: Callable[[Mapping[str, Any]], None] | None = None
) -> dict[str, Any] | None:
    """The result a previous run wrote for ``spec``, or None; a file that is not a whole, unedited
    result of this very job raises ``ValueError`` naming the file and the field (:func:`read_job_file`).

    ``spec`` has ``result_path`` (a ``Path`` or None) and ``key()`` (the fields that define it);
    ``check(content)`` validates the job's own fields (``ValueError("field: reason")``).
    """
    path = spec.result_path
    if path is None or not path.is_file():
        return None
    return read_job_file(path, spec.key(), check)
