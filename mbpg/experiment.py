"""Comparisons: every entry on every seed, one evaluation curve per job, saved as CSV and a plot.

``compare({name: factory}, env_id, seeds=..., budget=...)`` runs independent ``(entry, seed)`` jobs.
A factory is called as ``factory(env, seed)`` with a fresh ``gymnasium.make(env_id, **env_kwargs)``
and returns a :class:`~mbpg.interfaces.Learner` (trained for ``budget`` environment steps and
evaluated on the way) or any other :class:`~mbpg.interfaces.Policy` (a planner or a fixed
controller, evaluated once and drawn as a flat line), so learners and planners land on one plot.

Runners (:func:`run_jobs`, which pipelines use for job functions of their own): ``"serial"`` (in
this process), ``"process"`` (a local pool of spawned processes, the default) and ``"ray"`` (the
optional ``ray`` extra: tasks on a Ray cluster, ``ray.init(address=ray_address)``: ``None`` joins the
cluster named by ``RAY_ADDRESS`` or the one started on this machine by ``ray start``, else starts a
local one). Factories must be importable where the job runs, and picklable for the process runner
(module-level functions or ``functools.partial`` of them; Ray pickles lambdas by value). Each job
pins torch to one thread and derives every random number from its seed, so every runner gives
identical curves.
Every evaluation of a job uses the same evaluation seed (common random numbers), so the
differences along a curve come from the policy, not from the start states drawn.

Runs that lose nothing: with ``out_dir`` each finished job writes its result atomically to
``out_dir/jobs/<entry>__seed<k>.json``; with ``checkpoint_every=k`` each learner checkpoints every
``k`` iterations into ``out_dir/checkpoints/<entry>__seed<k>/`` (its evaluation curve so far
included). ``resume=True`` skips the finished jobs and continues the others from their
checkpoints, ending with exactly the curves of an uninterrupted run. The cadence is part of a
run's definition (see :meth:`mbpg.learners.base.BatchLearner.learn`): the same ``checkpoint_every``
gives the same curves with or without ``out_dir``. With the ray runner on several machines,
``out_dir`` must be on a file system they share.

Run folders that are never silently wrong: a job's key (:meth:`JobSpec.key`) holds everything
that changes its result (the factory described to its module, name and partial arguments, the
environment, seed, budget and evaluation protocol), and a resume compares it with every job file,
with every checkpoint and with ``out_dir/run.json`` (the run's manifest: what was asked and every
job's key), refusing a difference with a ``ValueError`` that names the field and both values. A
job file carries a SHA-256 of its content and is checked field by field when read back. Without
``resume`` a folder holding another run's results is refused (``overwrite=True`` starts it clean);
the folder is checked writable before any job starts and locked (``run.lock``) for the run, so a
second run into it is refused; a run whose every job failed writes no results.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import dataclasses
import enum
import errno
import functools
import hashlib
import json
import math
import multiprocessing
import os
import pickle
import re
import shutil
import socket
import sys
import tempfile
import time
import traceback
import types
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path, PurePath
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mbpg.checkpoint import atomic_write
from mbpg.interfaces import Learner, Policy
from mbpg.results import CURVE_COLUMNS, Curve, UpdateMetrics
from mbpg.rollout import evaluate

Factory = Callable[[gym.Env, int], Any]
RUNNERS = ("serial", "process", "ray")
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


def _check_compare_content(content: Mapping[str, Any]) -> None:
    curve = content.get("curve", _ABSENT)
    if curve is _ABSENT:
        raise ValueError("curve: missing")
    if not isinstance(curve, dict):
        raise ValueError(f"curve: expected an object, got {_shown(curve)}")
    try:
        Curve.from_dict(curve)
    except ValueError as exc:
        raise ValueError(f"curve.{exc}") from None
    where = content.get("where", _ABSENT)
    if where is _ABSENT:
        raise ValueError("where: missing")
    if not isinstance(where, dict):
        raise ValueError(f"where: expected an object, got {_shown(where)}")
    for name, kind, what in (
        ("node", str, "a string"),
        ("host", str, "a string"),
        ("pid", int, "an integer"),
    ):
        value = where.get(name, _ABSENT)
        if value is _ABSENT:
            raise ValueError(f"where.{name}: missing")
        if not isinstance(value, kind) or isinstance(value, bool):
            raise ValueError(f"where.{name}: expected {what}, got {_shown(value)}")


def _check_saved_content(content: Mapping[str, Any]) -> None:
    if "result" not in content:
        raise ValueError("result: missing")


# -- run folders: writable, locked, one run's results ---------------------------------------------

RUN_FILE = "run.json"
LOCK_FILE = "run.lock"
RUN_FORMAT = "mbpg-run-v1"
RESULT_FILES = ("curves.csv", "curves.png", "summary.json")

try:
    import fcntl as _fcntl
except ImportError:  # pragma: no cover - not on Windows: an exclusive lock file instead
    _fcntl = None


class RunFolderError(ValueError):
    """An out folder that cannot take this run: not writable, in use by another run, holding
    another run's results, or resumed with another configuration (one line, naming the folder)."""


def check_writable(folder: str | Path, what: str = "out_dir") -> Path:
    """Create ``folder`` if needed and write (and remove) a file in it; :class:`RunFolderError`
    names ``what`` and the path if it is a file or cannot be created or written."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise RunFolderError(f"{what}: {folder} is a file, not a folder")
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise RunFolderError(f"{what}: cannot create the folder {folder}: {exc.strerror or exc}") from None
    try:
        fd, probe = tempfile.mkstemp(dir=folder, prefix=".write-test.", suffix=".tmp")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise RunFolderError(f"{what}: cannot write in {folder}: {exc.strerror or exc}") from None
    return folder


class _FolderLock:
    """An exclusive lock on a folder: ``flock`` on ``run.lock`` (released by the kernel when the
    holder dies, even by SIGKILL), else an exclusive-create ``run.lock.pid`` whose holder is
    checked alive (on the same host) before it is taken as stale."""

    def __init__(self, folder: Path) -> None:
        self.folder = folder
        self._fd: int | None = None
        self._pid_file: Path | None = None

    @staticmethod
    def _me() -> str:
        return f"pid {os.getpid()} on {socket.gethostname()}"

    def _busy(self, holder: str) -> RunFolderError:
        return RunFolderError(
            f"out_dir: {self.folder} is in use by another run ({holder or 'holder unknown'}); wait for "
            "it to end or choose another folder"
        )

    def acquire(self) -> None:
        if _fcntl is not None:
            path = self.folder / LOCK_FILE
            try:
                fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
            except OSError as exc:
                raise RunFolderError(
                    f"out_dir: cannot open the lock file {path}: {exc.strerror or exc}"
                ) from None
            try:
                _fcntl.flock(fd, _fcntl.LOCK_EX | _fcntl.LOCK_NB)
            except OSError as exc:
                held = exc.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES)
                holder = os.pread(fd, 200, 0).decode(errors="replace").strip() if held else ""
                os.close(fd)
                if held:
                    raise self._busy(holder) from None
                # flock is not supported on this file system (some network ones): the pid file below
            else:
                os.ftruncate(fd, 0)
                os.pwrite(fd, (self._me() + "\n").encode(), 0)
                self._fd = fd
                return
        self._acquire_pid_file()

    def _acquire_pid_file(self) -> None:
        path = self.folder / (LOCK_FILE + ".pid")
        for attempt in range(2):
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)
            except FileExistsError:
                try:
                    holder = path.read_text().strip()
                except OSError:
                    holder = ""
                if attempt == 0 and _dead_holder(holder):
                    path.unlink(missing_ok=True)
                    continue
                raise self._busy(f"{holder}; delete {path} if no run is writing there") from None
            with os.fdopen(fd, "w") as fh:
                fh.write(self._me() + "\n")
            self._pid_file = path
            return

    def release(self) -> None:
        if self._fd is not None:
            fd, self._fd = self._fd, None
            if _fcntl is not None:
                _fcntl.flock(fd, _fcntl.LOCK_UN)
            os.close(fd)
        if self._pid_file is not None:
            self._pid_file.unlink(missing_ok=True)
            self._pid_file = None


def _dead_holder(holder: str) -> bool:
    """Whether ``"pid N on HOST"`` names a process of this host that no longer exists."""
    match = re.fullmatch(r"pid (\d+) on (.+)", holder)
    if match is None or match.group(2) != socket.gethostname() or os.name != "posix":
        return False
    try:
        os.kill(int(match.group(1)), 0)
    except ProcessLookupError:
        return True
    except OSError:
        return False
    return False


def earlier_results(folder: str | Path) -> list[str]:
    """The results of a run in ``folder``, as paths relative to it: ``curves.csv``,
    ``curves.png``, ``summary.json``, the files of ``jobs/`` and the folders of ``checkpoints/``."""
    folder = Path(folder)
    found = [name for name in RESULT_FILES if (folder / name).exists()]
    for sub in ("jobs", "checkpoints"):
        if (folder / sub).is_dir():
            found += [f"{sub}/{p.name}" for p in sorted((folder / sub).iterdir()) if p.name[:1] != "."]
    return found


class RunFolder:
    """The out folder of one run, held from :meth:`open` to :meth:`close` (or as a context manager).

    :meth:`open` (before any job) checks that the folder can be written, locks it against a second
    run, and without ``resume`` refuses a folder holding another run's results (``overwrite``
    deletes them first); with ``resume`` it reads the folder's ``run.json``. :meth:`start` compares
    the run's job keys with that manifest (a resume of another configuration is refused, naming the
    job and the field) and writes the new one; :meth:`finish` records how the run ended.
    """

    def __init__(self, path: str | Path, *, resume: bool = False, overwrite: bool = False) -> None:
        if resume and overwrite:
            raise ValueError("resume, overwrite: choose one (resume continues a run, overwrite deletes it)")
        self.path = Path(path)
        self.resume = resume
        self.overwrite = overwrite
        self.saved: dict[str, Any] | None = None
        """The manifest found in the folder on a resume (None: none)."""
        self.manifest: dict[str, Any] = {}
        self._lock = _FolderLock(self.path)

    @property
    def manifest_path(self) -> Path:
        return self.path / RUN_FILE

    def open(self) -> RunFolder:
        check_writable(self.path)
        self._lock.acquire()
        try:
            self._check_contents()
            check_writable(self.path / "jobs")  # where every job writes its result
        except BaseException:
            self._lock.release()
            raise
        return self

    def _check_contents(self) -> None:
        found = earlier_results(self.path)
        if not self.resume:
            if found and not self.overwrite:
                shown = ", ".join(found[:3]) + (", ..." if len(found) > 3 else "")
                raise RunFolderError(
                    f"out_dir: {self.path} holds the results of an earlier run ({shown}); pass resume to "
                    "continue it, or choose an empty folder (overwrite=True deletes them)"
                )
            for name in found:
                target = self.path / name
                if target.is_dir():
                    shutil.rmtree(target)
                else:
                    target.unlink(missing_ok=True)
            self.manifest_path.unlink(missing_ok=True)
            return
        if self.manifest_path.exists():
            self.saved = self._read_manifest()
        elif found:
            raise RunFolderError(
                f"out_dir: {self.path} holds results ({found[0]}, ...) but no {RUN_FILE} to check them "
                "against (an older version's run, or files put there by hand); choose an empty folder"
            )

    def _read_manifest(self) -> dict[str, Any]:
        path = self.manifest_path
        try:
            manifest = json.loads(path.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            raise RunFolderError(f"{path}: not a run manifest ({exc}); choose an empty folder") from None
        if not isinstance(manifest, dict) or manifest.get("format") != RUN_FORMAT:
            found = manifest.get("format") if isinstance(manifest, dict) else type(manifest).__name__
            raise RunFolderError(
                f"{path}: format: expected {RUN_FORMAT!r}, got {found!r}; choose an empty folder"
            )
        jobs = manifest.get("jobs")
        if not isinstance(jobs, dict) or not all(isinstance(k, dict) for k in jobs.values()):
            raise RunFolderError(f"{path}: jobs: expected an object of job keys, got {_shown(jobs)}")
        return manifest

    def start(self, jobs: Mapping[str, Mapping[str, Any]], asked: Mapping[str, Any]) -> None:
        """Compare ``jobs`` (``{name: key}``) with the manifest of a resumed run, then write
        ``run.json`` (format, what was ``asked``, the job keys, ``status: running``)."""
        jobs = json.loads(json.dumps({name: dict(key) for name, key in jobs.items()}))
        if self.saved is not None:
            before = self.saved["jobs"]
            for name, key in jobs.items():
                diff = first_difference(before[name], key) if name in before else None
                if diff is not None:
                    raise RunFolderError(
                        f"{self.manifest_path}: a resume with another configuration: job {name}: "
                        f"{_difference_text(diff)}; resume with the settings of the run there, or choose "
                        "an empty folder"
                    )
            gone, new = sorted(set(before) - set(jobs)), sorted(set(jobs) - set(before))
            if gone or new:
                raise RunFolderError(
                    f"{self.manifest_path}: a resume with other jobs: jobs: {_shown(gone)} there only, "
                    f"{_shown(new)} now only; resume with the entries and seeds of the run there, or "
                    "choose an empty folder"
                )
        self.manifest = {
            "format": RUN_FORMAT,
            "asked": json.loads(json.dumps(describe(dict(asked)))),
            "jobs": jobs,
            "status": "running",
            "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "host": socket.gethostname(),
            "pid": os.getpid(),
            "resumed": self.saved is not None,
        }
        self._write_manifest()

    def finish(self, status: str, **extra: Any) -> None:
        """Record in ``run.json`` how the run ended (``finished``, ``failed``) and ``extra`` fields."""
        if self.manifest:
            self.manifest.update(status=status, ended=time.strftime("%Y-%m-%dT%H:%M:%S%z"), **extra)
            self._write_manifest()

    def _write_manifest(self) -> None:
        _atomic_write_text(self.manifest_path, json.dumps(self.manifest, indent=1) + "\n")

    def close(self) -> None:
        self._lock.release()

    def __enter__(self) -> RunFolder:
        return self.open()

    def __exit__(self, *exc: Any) -> None:
        self.close()


@dataclass(frozen=True)
class JobFailure:
    """A job that raised: its entry, seed, the original exception type and message, the traceback."""

    entry: str
    seed: int
    error_type: str
    message: str
    traceback: str


class JobsFailed(RuntimeError):
    """Raised by :func:`compare` after all jobs ran if some failed; ``comparison`` keeps the rest.

    If every job failed (``every``), the message's first line says how many and shows the first
    failure, and nothing was written to ``out_dir`` but its ``run.json``.
    """

    def __init__(
        self, failures: Sequence[JobFailure], comparison: Comparison, *, every: bool = False
    ) -> None:
        lines = [f"{f.entry} (seed {f.seed}): {f.error_type}: {f.message}" for f in failures]
        if every and failures:
            # Nothing to show: the first line says so, with the first failure's message.
            first = lines[0].splitlines()[0]
            head = f"all {len(failures)} job(s) failed, no results written; the first: {first}"
        else:
            head = f"{len(failures)} job(s) failed:"
        super().__init__(head + "\n  " + "\n  ".join(lines))
        self.failures = tuple(failures)
        self.comparison = comparison
        self.every = every
        """Whether every job failed (then nothing was saved)."""


def _atomic_write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda fh: fh.write(text.encode()))


@dataclass(frozen=True)
class Comparison:
    """Curves of a comparison: ``curves[entry][seed]`` is one job's evaluation :class:`Curve`."""

    env_id: str
    budget: int
    curves: Mapping[str, Mapping[int, Curve]]
    failures: tuple[JobFailure, ...] = ()
    config: Mapping[str, Any] = field(default_factory=dict)
    jobs: Mapping[str, Mapping[int, Mapping[str, Any]]] = field(default_factory=dict)
    """``jobs[entry][seed]``: where the job ran (``node``, ``host``, ``pid``) and whether its
    result was read back from ``out_dir/jobs`` (``from_file``)."""

    @property
    def entries(self) -> list[str]:
        return list(self.curves)

    def final_returns(self, entry: str) -> np.ndarray:
        """The last evaluation return of each seed of ``entry``: ``[S]``."""
        return np.array([c.return_mean[-1] for c in self.curves[entry].values()])

    def summary(self) -> list[dict[str, Any]]:
        """One row per entry: seeds, mean and std over seeds of the final return, mean wall time."""
        rows = []
        for entry, by_seed in self.curves.items():
            final = self.final_returns(entry)
            rows.append(
                {
                    "entry": entry,
                    "seeds": len(by_seed),
                    "final_return_mean": float(final.mean()) if len(final) else float("nan"),
                    "final_return_std": float(final.std()) if len(final) else float("nan"),
                    "wall_time_mean": (
                        float(np.mean([c.wall_time[-1] for c in by_seed.values()]))
                        if by_seed
                        else float("nan")
                    ),
                }
            )
        return rows

    def csv_text(self) -> str:
        """Every evaluation point of every job, one row each (entry, seed and the curve's columns)."""
        lines = [",".join(("entry", "seed", *CURVE_COLUMNS))]
        for entry, by_seed in self.curves.items():
            for seed, curve in by_seed.items():
                for row in curve.rows():
                    lines.append(
                        ",".join([_csv_field(entry), str(seed)] + [repr(row[c]) for c in CURVE_COLUMNS])
                    )
        return "\n".join(lines) + "\n"

    def save(self, out_dir: str | Path, *, plot: bool = True) -> dict[str, Path]:
        """Write ``curves.csv``, ``summary.json`` and (with ``plot``) ``curves.png`` atomically;
        a comparison without a single curve raises ``ValueError`` (no empty plot, no NaN summary)."""
        if not any(self.curves.values()):
            raise ValueError(f"{out_dir}: nothing to save, no job of the comparison has a curve")
        out = Path(out_dir)
        paths = {"csv": out / "curves.csv", "summary": out / "summary.json"}
        _atomic_write_text(paths["csv"], self.csv_text())
        summary = {
            "env_id": self.env_id,
            "budget": self.budget,
            "config": dict(self.config),
            "entries": self.summary(),
            "failures": [f.__dict__ for f in self.failures],
            "jobs": [
                {"entry": e, "seed": seed, **info}
                for e, by_seed in self.jobs.items()
                for seed, info in by_seed.items()
            ],
        }
        _atomic_write_text(paths["summary"], json.dumps(summary, indent=2, default=str) + "\n")
        if plot:
            from mbpg.plotting import plot_comparison

            paths["png"] = out / "curves.png"
            plot_comparison(self, paths["png"])
        return paths

    @classmethod
    def load_csv(cls, path: str | Path, *, env_id: str = "", budget: int = 0) -> Comparison:
        """Read back the curves written by :meth:`save` (wall time included)."""
        points: dict[str, dict[int, list[dict[str, float]]]] = {}
        with open(path, newline="") as fh:
            for row in csv.DictReader(fh):
                pts = points.setdefault(row["entry"], {}).setdefault(int(row["seed"]), [])
                pts.append({c: float(row[c]) for c in CURVE_COLUMNS})
        curves = {
            e: {s: Curve.from_points(p, label=e) for s, p in by_seed.items()} for e, by_seed in points.items()
        }
        return cls(env_id=env_id, budget=budget, curves=curves)


def _csv_field(text: str) -> str:
    return '"' + text.replace('"', '""') + '"' if any(c in text for c in ',"\n') else text


class _Evaluator:
    """Callback that evaluates the learner's policy each time ``eval_every`` more steps have passed."""

    def __init__(self, spec: JobSpec, eval_env: gym.Env, start: float) -> None:
        self.spec = spec
        self.eval_env = eval_env
        self.start = start
        self.points: list[dict[str, float]] = []
        self.next_eval = 0

    def record(self, policy: Policy, steps: int, episodes: int) -> None:
        ev = evaluate(
            policy,
            self.eval_env,
            episodes=self.spec.eval_episodes,
            seed=self.spec.seed + EVAL_SEED_OFFSET,
            deterministic=self.spec.eval_deterministic,
        )
        self.points.append(
            {
                "steps": steps,
                "episodes": episodes,
                "wall_time": time.perf_counter() - self.start,
                "return_mean": ev.mean,
                "return_std": ev.std,
            }
        )
        while self.next_eval <= steps:
            self.next_eval += self.spec.eval_every

    def __call__(self, learner: Learner, metrics: UpdateMetrics) -> None:
        if metrics.steps >= self.next_eval:
            self.record(learner.policy, metrics.steps, metrics.episodes)

    # The curve so far travels in the learner's checkpoints, so a resumed job's curve is whole.
    # The job's key too: a checkpoint of another configuration (another evaluation protocol) is refused.
    def state_dict(self) -> dict[str, Any]:
        return {
            "key": self.spec.key(),
            "points": [dict(p) for p in self.points],
            "next_eval": self.next_eval,
            "elapsed": time.perf_counter() - self.start,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        where = self.spec.checkpoint_dir or "the checkpoint"
        if not isinstance(state.get("key"), dict):
            raise ValueError(
                f"{where}: a checkpoint without its job's key (another version of mbpg); delete it to "
                "rerun the job"
            )
        diff = first_difference(state["key"], self.spec.key())
        if diff is not None:
            raise ValueError(
                f"{where}: a checkpoint of another configuration ({_difference_text(diff)}); resume with "
                "the settings of the run there, or use another out_dir"
            )
        self.points = [dict(p) for p in state["points"]]
        self.next_eval = int(state["next_eval"])
        self.start = time.perf_counter() - float(state["elapsed"])  # wall time runs on from there


def run_job(spec: JobSpec) -> Curve:
    """Run one ``(entry, seed)`` job and return its evaluation curve (the same on every runner).

    With ``spec.checkpoint_every`` the learner restarts its sampler and (with ``spec.out_dir``)
    checkpoints every that many iterations; with ``spec.resume`` it continues from its checkpoint.
    """
    torch.set_num_threads(1)  # small networks on few cores: threads cost far more than they give
    torch.manual_seed(spec.seed)  # for factories that initialise networks from the global generator
    env = gym.make(spec.env_id, **spec.env_kwargs)
    eval_env = gym.make(spec.env_id, **spec.env_kwargs)
    try:
        obj = spec.factory(env, spec.seed)
        start = time.perf_counter()
        evaluator = _Evaluator(spec, eval_env, start)
        if isinstance(obj, Learner):
            evaluator.record(obj.policy, 0, 0)  # replaced by the checkpointed curve on a resume
            ck = spec.checkpoint_dir
            if ck is not None and not spec.resume and ck.exists():
                shutil.rmtree(ck)  # a fresh run: an older run's checkpoints must not be fallen back on
            kwargs: dict[str, Any] = {}
            if spec.checkpoint_every is not None:
                kwargs = {
                    "checkpoint_every": spec.checkpoint_every,
                    "checkpoint_dir": ck,
                    "resume": spec.resume and ck is not None,
                }
            result = obj.learn(env, total_steps=spec.budget, callback=evaluator, progress=False, **kwargs)
            if evaluator.points[-1]["steps"] != result.total_steps:
                evaluator.record(obj.policy, result.total_steps, result.total_episodes)
        elif isinstance(obj, Policy):
            # A fixed policy does not change with steps: evaluated once, drawn flat to the budget.
            evaluator.record(obj, 0, 0)
            evaluator.points.append({**evaluator.points[0], "steps": spec.budget})
        else:
            raise TypeError(
                f"factory for {spec.entry!r} returned {type(obj).__name__}; expected a Learner or a Policy"
            )
        return Curve.from_points(evaluator.points, label=spec.entry)
    finally:
        env.close()
        eval_env.close()


def _where() -> dict[str, Any]:
    """The node (Ray's node id under the ray runner, else the host name), host and process id."""
    node = socket.gethostname()
    ray = sys.modules.get("ray")
    if ray is not None and ray.is_initialized():
        node = ray.get_runtime_context().get_node_id()
    return {"node": node, "host": socket.gethostname(), "pid": os.getpid()}


def compare_job(spec: JobSpec) -> dict[str, Any]:
    """The job :func:`compare` runs: :func:`run_job`, its result written to ``spec.result_path``.

    Returns the JSON written (:func:`job_file_content`): ``{"format", "key": spec.key(), "curve":
    curve.to_dict(), "where": {...}, "sha256"}``.
    """
    curve = run_job(spec)
    result = job_file_content(spec.key(), {"curve": curve.to_dict(), "where": _where()})
    path = spec.result_path
    if path is not None:
        _write_job_file(path, result)
    return result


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


def _curve_from_dict(d: Mapping[str, Any]) -> Curve:
    return Curve.from_dict(d)


def _failure(spec: Any, exc: BaseException, tb: str) -> JobFailure:
    cause = getattr(exc, "cause", None)  # ray wraps the original exception
    original = cause if isinstance(cause, BaseException) else exc
    return JobFailure(
        str(getattr(spec, "entry", spec)),
        int(getattr(spec, "seed", -1)),
        type(original).__name__,
        str(original),
        tb,
    )


def _call_job(job_fn: Callable[[Any], Any], spec: Any) -> Any:
    torch.set_num_threads(1)  # the same arithmetic on every runner
    try:
        return job_fn(spec)
    except Exception as exc:  # reported with its entry and seed; the other jobs go on
        return _failure(spec, exc, traceback.format_exc())


def run_jobs(
    job_fn: Callable[[Any], Any],
    specs: Sequence[Any],
    *,
    runner: str = "process",
    workers: int | None = None,
    ray_address: str | None = None,
    progress: bool = True,
    progress_label: str = "jobs",
) -> list[Any]:
    """``[job_fn(spec) for spec in specs]`` on a runner; a job that fails gives a :class:`JobFailure`.
    ``progress`` shows a bar of the finished jobs, labelled ``progress_label``.

    ``specs`` are any objects with ``entry`` and ``seed`` attributes (named in failures); for the
    process and ray runners ``job_fn`` and the specs must be picklable and importable where the
    jobs run (Ray pickles lambdas by value; the process runner needs module-level functions or
    ``functools.partial`` of them). Torch is pinned to one thread in every job, so the runners give
    identical results.

    * ``"serial"``: in this process, in order.
    * ``"process"``: a pool of ``workers`` spawned processes (default: one per job, at most the
      CPU count); a killed worker fails its job (``BrokenProcessPool``).
    * ``"ray"``: one Ray task per job (one CPU each, no retries, so a killed worker fails its job
      as with the process runner), at most ``workers`` in flight (default: all).
      ``ray.init(address=ray_address)`` if Ray is not initialised yet (and shut down after).
    """
    if runner not in RUNNERS:
        raise ValueError(f"runner: expected one of {RUNNERS}, got {runner!r}")
    if workers is not None and workers < 1:
        raise ValueError(f"workers: expected a positive integer or None, got {workers}")
    if ray_address is not None and runner != "ray":
        raise ValueError(f"ray_address: only used by runner='ray', got runner={runner!r}")
    specs = list(specs)
    from tqdm.auto import tqdm

    bar = tqdm(total=len(specs), desc=progress_label, disable=not progress, unit="job")
    try:
        if runner == "serial":
            out = []
            for spec in specs:
                bar.set_postfix_str(f"{getattr(spec, 'entry', '')} seed {getattr(spec, 'seed', '')}")
                out.append(_call_job(job_fn, spec))
                bar.update()
            return out
        if not specs:
            return []
        if runner == "ray":  # Ray pickles by value where it must (cloudpickle): lambdas go too
            return _run_ray(job_fn, specs, workers=workers, address=ray_address, bar=bar)
        _check_picklable(job_fn, specs)
        check_main_guard()
        workers = workers or min(len(specs), os.cpu_count() or 1)
        # spawn, not fork: forking a process that has started torch's thread pools can deadlock.
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = {pool.submit(_call_job, job_fn, spec): i for i, spec in enumerate(specs)}
            out: list[Any] = [None] * len(specs)
            for fut in cf.as_completed(futures):
                i = futures[fut]
                try:
                    out[i] = fut.result()
                except Exception as exc:  # a worker killed outright (BrokenProcessPool)
                    out[i] = _failure(specs[i], exc, traceback.format_exc())
                bar.update()
            return out
    finally:
        bar.close()


def check_main_guard() -> None:
    """Refuse to start spawned workers from the unguarded top level of a script.

    A spawned worker re-imports the ``__main__`` script before it runs a job; a script that starts
    the process runner outside ``if __name__ == "__main__":`` would start it again in every worker,
    and each worker dies with multiprocessing's bootstrapping error. The call site is found on the
    stack (the main module's frame) and checked against the script's guard blocks; interactive
    sessions, ``python -c`` and ``python -m`` runs have no script to re-import and pass.
    """
    main = sys.modules.get("__main__")
    path = getattr(main, "__file__", None)
    if main is None or path is None or getattr(main, "__spec__", None) is not None:
        return
    import inspect

    frame = inspect.currentframe()
    line = None
    while frame is not None:
        if frame.f_globals is main.__dict__ and frame.f_code.co_name == "<module>":
            line = frame.f_lineno
            break
        frame = frame.f_back
    if line is None:
        return
    try:
        import ast

        tree = ast.parse(Path(path).read_text())
    except (OSError, SyntaxError, ValueError):
        return
    for node in tree.body:
        if (
            isinstance(node, ast.If)
            and "__main__" in ast.unparse(node.test)
            and "__name__" in ast.unparse(node.test)
        ):
            if node.lineno <= line <= (node.end_lineno or node.lineno):
                return
    raise RuntimeError(
        f"runner='process': {path} starts worker processes from its top level, line {line}; spawned "
        'workers re-import the script, so put that call under `if __name__ == "__main__":` (or use '
        "runner='serial')"
    )


def _check_picklable(job_fn: Callable[[Any], Any], specs: list[Any]) -> None:
    try:
        pickle.dumps(job_fn)
    except Exception as exc:
        raise TypeError(f"job_fn: the process runner needs a picklable function, got {job_fn!r}") from exc
    for spec in specs:
        try:
            pickle.dumps(spec)
        except Exception as exc:
            what = getattr(spec, "factory", spec)
            raise TypeError(
                f"entries[{getattr(spec, 'entry', spec)!r}]: the process runner needs a picklable "
                f"factory (a module-level function or functools.partial), got {what!r}: {exc}"
            ) from exc


def _run_ray(
    job_fn: Callable[[Any], Any], specs: list[Any], *, workers: int | None, address: str | None, bar: Any
) -> list[Any]:
    try:
        import ray
    except ImportError as exc:
        raise ImportError("runner='ray' needs Ray: pip install 'mbpg[ray]' (ray>=2.9)") from exc
    started = not ray.is_initialized()
    if started:
        ray.init(address=address, logging_level="WARNING", configure_logging=True)
    try:
        # SPREAD: independent jobs go to every node rather than queueing on the driver's.
        task = ray.remote(num_cpus=1, max_retries=0, scheduling_strategy="SPREAD")(_call_job)
        limit = workers or len(specs)
        out: list[Any] = [None] * len(specs)
        waiting = list(range(len(specs)))
        running: dict[Any, int] = {}
        while waiting or running:
            while waiting and len(running) < limit:
                i = waiting.pop(0)
                running[task.remote(job_fn, specs[i])] = i
            done, _ = ray.wait(list(running), num_returns=1)
            i = running.pop(done[0])
            try:
                out[i] = ray.get(done[0])
            except Exception as exc:  # a worker or node that died (WorkerCrashedError, ...)
                out[i] = _failure(specs[i], exc, traceback.format_exc())
            bar.update()
        return out
    finally:
        if started:
            ray.shutdown()


def _saved_job(job_fn: Callable[[Any], Any], spec: Any) -> Any:
    result = job_fn(spec)
    if spec.result_path is not None:
        _write_job_file(spec.result_path, job_file_content(spec.key(), {"result": result}))
    return result


def run_saved_jobs(
    job_fn: Callable[[Any], Any],
    specs: Sequence[Any],
    *,
    resume: bool = False,
    out_dir: str | Path | None = None,
    overwrite: bool = False,
    **runner: Any,
) -> list[Any]:
    """:func:`run_jobs` for jobs whose results survive the run: each job writes its (JSON) result
    atomically to ``spec.result_path`` as it finishes; with ``resume=True`` a job whose file holds
    the same ``spec.key()`` is read back instead of run again (a file of another run raises).

    ``runner`` holds :func:`run_jobs`' keywords; failures come back as :class:`JobFailure`. The
    folders of the result files are checked writable before any job starts (:func:`check_writable`).
    With ``out_dir`` (the run folder holding the result files) the run also holds it as a
    :class:`RunFolder`: locked, refused if it holds another run's results (unless ``resume`` or
    ``overwrite``), its ``run.json`` listing every job's key (named by its result file).
    """
    specs = list(specs)
    if out_dir is None:
        if overwrite:
            raise ValueError("overwrite=True needs the out_dir of the run, got out_dir=None")
        return _run_saved_jobs(job_fn, specs, resume, None, runner)
    with RunFolder(out_dir, resume=resume, overwrite=overwrite) as folder:
        return _run_saved_jobs(job_fn, specs, resume, folder, runner)


def _run_saved_jobs(
    job_fn: Callable[[Any], Any],
    specs: list[Any],
    resume: bool,
    folder: RunFolder | None,
    runner: dict[str, Any],
) -> list[Any]:
    for parent in sorted({str(spec.result_path.parent) for spec in specs if spec.result_path is not None}):
        check_writable(parent, "result_path")
    out: list[Any] = [None] * len(specs)
    todo = []
    for i, spec in enumerate(specs):
        saved = finished_result(spec, check=_check_saved_content) if resume else None
        if saved is None:
            todo.append(i)
        else:
            out[i] = saved["result"]
    if folder is not None:
        names = {_saved_job_name(spec, i): spec.key() for i, spec in enumerate(specs)}
        folder.start(names, {"jobs": len(specs), "runner": runner.get("runner", "process")})
    results = run_jobs(functools.partial(_saved_job, job_fn), [specs[i] for i in todo], **runner)
    for i, result in zip(todo, results, strict=True):
        out[i] = result
    if folder is not None:
        failed = sum(isinstance(r, JobFailure) for r in results)
        folder.finish("failed" if failed else "finished", failed_jobs=failed)
    return out


def _saved_job_name(spec: Any, i: int) -> str:
    path = spec.result_path
    return path.stem if path is not None else f"job{i}"


def compare(
    entries: Mapping[str, Factory],
    env_id: str,
    *,
    seeds: Sequence[int] = (0, 1, 2),
    budget: int,
    eval_every: int | None = None,
    eval_episodes: int = 10,
    eval_deterministic: bool = True,
    env_kwargs: Mapping[str, Any] | None = None,
    runner: str = "process",
    workers: int | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
    checkpoint_every: int | None = None,
    resume: bool = False,
    ray_address: str | None = None,
    overwrite: bool = False,
    progress_label: str = "jobs",
) -> Comparison:
    """Run every entry on every seed and collect their evaluation curves (``progress``: a bar of the
    finished jobs labelled ``progress_label``).

    ``budget`` environment steps per learner; evaluation (``eval_episodes`` episodes) at the start,
    every ``eval_every`` steps (default: a tenth of the budget) and at the end. With ``out_dir``
    the comparison is saved there (CSV, JSON summary, PNG) and each job's result as it finishes
    (``jobs/``); ``checkpoint_every`` learner iterations the learners checkpoint (``checkpoints/``),
    and ``resume=True`` reuses finished jobs and continues the others from their checkpoints
    (see the module docstring). If a job raises or its worker dies, the others still run, and
    :class:`JobsFailed` is raised at the end with the rest of the comparison attached (and saved;
    if every job failed, nothing is saved).

    ``out_dir`` is checked before any job starts (:class:`RunFolder`): it must be writable, not in
    use by another run, and hold no other run's results unless ``resume`` (then every job's key must
    match the run there) or ``overwrite`` (its results are deleted first); it gets a ``run.json``.
    """
    if not entries:
        raise ValueError("entries: expected at least one {name: factory}, got none")
    for name, factory in entries.items():
        if not callable(factory):
            raise TypeError(f"entries[{name!r}]: expected a callable factory(env, seed), got {factory!r}")
    if runner not in RUNNERS:
        raise ValueError(f"runner: expected one of {RUNNERS}, got {runner!r}")
    if resume and out_dir is None:
        raise ValueError("resume=True needs the out_dir of the run to resume, got out_dir=None")
    if checkpoint_every is not None and (isinstance(checkpoint_every, bool) or checkpoint_every < 1):
        raise ValueError(f"checkpoint_every: expected a positive integer or None, got {checkpoint_every!r}")
    if budget < 1:
        raise ValueError(f"budget: expected a positive number of environment steps, got {budget}")
    if eval_episodes < 1:
        raise ValueError(f"eval_episodes: expected a positive integer, got {eval_episodes}")
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds: expected distinct integers, got {seeds}")
    eval_every = max(1, budget // 10) if eval_every is None else eval_every
    if eval_every < 1:
        raise ValueError(f"eval_every: expected a positive integer, got {eval_every}")
    gym.spec(env_id)  # raises gymnasium's own error, listing close ids, for an unknown one
    env_kwargs = dict(env_kwargs or {})

    if resume and overwrite:
        raise ValueError("resume, overwrite: choose one (resume continues a run, overwrite deletes it)")

    out = str(out_dir) if out_dir is not None else None
    specs = [
        JobSpec(
            name,
            factory,
            env_id,
            env_kwargs,
            seed,
            budget,
            eval_every,
            eval_episodes,
            eval_deterministic,
            checkpoint_every=checkpoint_every,
            out_dir=out,
            resume=resume,
        ).with_frozen_key()  # the key of the factory as given, before any job could change it
        for name, factory in entries.items()
        for seed in seeds
    ]
    config = {
        "seeds": seeds,
        "eval_every": eval_every,
        "eval_episodes": eval_episodes,
        "eval_deterministic": eval_deterministic,
        "env_kwargs": env_kwargs,
        "runner": runner,
        "checkpoint_every": checkpoint_every,
    }
    if runner == "process":  # refused here, before the out folder is touched
        _check_picklable(compare_job, specs)
        check_main_guard()
    run = (runner, workers, ray_address, progress, progress_label)
    if out_dir is None:
        return _compare(specs, entries, env_id, budget, config, None, *run)
    asked = {"entries": list(entries), "env_id": env_id, "budget": budget, **config, "workers": workers}
    with RunFolder(out_dir, resume=resume, overwrite=overwrite) as folder:
        return _compare(specs, entries, env_id, budget, config, (folder, asked), *run)


def _compare(
    specs: list[JobSpec],
    entries: Mapping[str, Factory],
    env_id: str,
    budget: int,
    config: dict[str, Any],
    folder: tuple[RunFolder, dict[str, Any]] | None,
    runner: str,
    workers: int | None,
    ray_address: str | None,
    progress: bool,
    progress_label: str = "jobs",
) -> Comparison:
    """:func:`compare` once its arguments are checked and its out folder (if any) is held."""
    done: dict[int, Any] = {}
    if folder is not None:
        run_folder, asked = folder
        if run_folder.resume:
            for i, spec in enumerate(specs):
                saved = finished_result(spec, check=_check_compare_content)
                if saved is not None:
                    done[i] = saved
        run_folder.start({spec.name: spec.key() for spec in specs}, asked)
    todo = [i for i in range(len(specs)) if i not in done]
    ran = run_jobs(
        compare_job,
        [specs[i] for i in todo],
        runner=runner,
        workers=workers,
        ray_address=ray_address,
        progress=progress,
        progress_label=progress_label,
    )
    results: dict[int, Any] = {**done, **dict(zip(todo, ran, strict=True))}
    curves: dict[str, dict[int, Curve]] = {name: {} for name in entries}
    jobs: dict[str, dict[int, dict[str, Any]]] = {name: {} for name in entries}
    failures = []
    for i, spec in enumerate(specs):
        res = results[i]
        if isinstance(res, JobFailure):
            failures.append(res)
        else:
            curves[spec.entry][spec.seed] = _curve_from_dict(res["curve"])
            jobs[spec.entry][spec.seed] = {**res["where"], "from_file": i in done}
    comparison = Comparison(env_id, budget, curves, tuple(failures), config, jobs)
    every = len(failures) == len(specs)
    if folder is not None:
        run_folder = folder[0]
        if not every:
            comparison.save(run_folder.path)
        run_folder.finish("failed" if failures else "finished", failed_jobs=len(failures))
    if failures:
        raise JobsFailed(failures, comparison, every=every)
    return comparison
