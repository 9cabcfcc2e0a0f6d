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
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import json
import multiprocessing
import os
import pickle
import re
import shutil
import socket
import sys
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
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
        """The fields that define the job's result (a finished job is reused only if they match)."""
        return {
            "entry": self.entry,
            "seed": self.seed,
            "env_id": self.env_id,
            "env_kwargs": json.loads(json.dumps(dict(self.env_kwargs), default=repr)),
            "budget": self.budget,
            "eval_every": self.eval_every,
            "eval_episodes": self.eval_episodes,
            "eval_deterministic": self.eval_deterministic,
            "checkpoint_every": self.checkpoint_every,
        }


def _file_name(entry: str) -> str:
    safe = re.sub(r"[^A-Za-z0-9_.-]", "_", entry)
    if safe != entry:
        import hashlib

        safe += "-" + hashlib.sha256(entry.encode()).hexdigest()[:8]
    return safe


@dataclass(frozen=True)
class JobFailure:
    """A job that raised: its entry, seed, the original exception type and message, the traceback."""

    entry: str
    seed: int
    error_type: str
    message: str
    traceback: str


class JobsFailed(RuntimeError):
    """Raised by :func:`compare` after all jobs ran if some failed; ``comparison`` keeps the rest."""

    def __init__(self, failures: Sequence[JobFailure], comparison: Comparison) -> None:
        lines = [f"{f.entry} (seed {f.seed}): {f.error_type}: {f.message}" for f in failures]
        super().__init__(f"{len(failures)} job(s) failed:\n  " + "\n  ".join(lines))
        self.failures = tuple(failures)
        self.comparison = comparison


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
                    "wall_time_mean": float(np.mean([c.wall_time[-1] for c in by_seed.values()])),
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
        """Write ``curves.csv``, ``summary.json`` and (with ``plot``) ``curves.png`` atomically."""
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
    def state_dict(self) -> dict[str, Any]:
        return {
            "points": [dict(p) for p in self.points],
            "next_eval": self.next_eval,
            "elapsed": time.perf_counter() - self.start,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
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

    Returns ``{"key": spec.key(), "curve": curve.to_dict(), "where": {...}}``, the JSON written.
    """
    curve = run_job(spec)
    result = {"key": spec.key(), "curve": curve.to_dict(), "where": _where()}
    path = spec.result_path
    if path is not None:
        # json writes floats with repr: read back, the curve is bitwise the one computed.
        _atomic_write_text(path, json.dumps(result, indent=1) + "\n")
    return result


def finished_result(spec: Any) -> dict[str, Any] | None:
    """The result a previous run wrote for ``spec``, or None; an unreadable or foreign file raises.

    ``spec`` has ``result_path`` (a ``Path`` or None) and ``key()`` (the fields that define it).
    """
    path = spec.result_path
    if path is None or not path.is_file():
        return None
    try:
        result = json.loads(path.read_text())
    except json.JSONDecodeError as exc:  # written atomically: only an outside hand truncates it
        raise ValueError(f"{path}: not a job result ({exc}); delete it to rerun the job") from exc
    key = spec.key()
    saved = result.get("key", {})
    diff = sorted(k for k in key if saved.get(k) != key[k])
    if diff:
        shown = ", ".join(f"{k}: {saved.get(k)!r} there, {key[k]!r} now" for k in diff)
        raise ValueError(f"{path}: a job of another comparison ({shown}); use another out_dir")
    return result


def _curve_from_dict(d: Mapping[str, Any]) -> Curve:
    return Curve(**{c: d[c] for c in CURVE_COLUMNS}, label=d.get("label", ""))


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
) -> list[Any]:
    """``[job_fn(spec) for spec in specs]`` on a runner; a job that fails gives a :class:`JobFailure`.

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

    bar = tqdm(total=len(specs), desc="jobs", disable=not progress, unit="job")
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
    text = json.dumps({"key": spec.key(), "result": result}, indent=1) + "\n"
    _atomic_write_text(spec.result_path, text)  # json writes floats with repr: read back bitwise
    return result


def run_saved_jobs(
    job_fn: Callable[[Any], Any], specs: Sequence[Any], *, resume: bool = False, **runner: Any
) -> list[Any]:
    """:func:`run_jobs` for jobs whose results survive the run: each job writes its (JSON) result
    atomically to ``spec.result_path`` as it finishes; with ``resume=True`` a job whose file holds
    the same ``spec.key()`` is read back instead of run again (a file of another run raises).

    ``runner`` holds :func:`run_jobs`' keywords; failures come back as :class:`JobFailure`.
    """
    import functools

    specs = list(specs)
    out: list[Any] = [None] * len(specs)
    todo = []
    for i, spec in enumerate(specs):
        saved = finished_result(spec) if resume else None
        if saved is None:
            todo.append(i)
        else:
            out[i] = saved["result"]
    results = run_jobs(functools.partial(_saved_job, job_fn), [specs[i] for i in todo], **runner)
    for i, result in zip(todo, results, strict=True):
        out[i] = result
    return out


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
) -> Comparison:
    """Run every entry on every seed and collect their evaluation curves.

    ``budget`` environment steps per learner; evaluation (``eval_episodes`` episodes) at the start,
    every ``eval_every`` steps (default: a tenth of the budget) and at the end. With ``out_dir``
    the comparison is saved there (CSV, JSON summary, PNG) and each job's result as it finishes
    (``jobs/``); ``checkpoint_every`` learner iterations the learners checkpoint (``checkpoints/``),
    and ``resume=True`` reuses finished jobs and continues the others from their checkpoints
    (see the module docstring). If a job raises or its worker dies, the others still run, and
    :class:`JobsFailed` is raised at the end with the rest of the comparison attached (and saved).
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
        )
        for name, factory in entries.items()
        for seed in seeds
    ]
    done = {i: r for i, spec in enumerate(specs) if resume and (r := finished_result(spec)) is not None}
    todo = [i for i in range(len(specs)) if i not in done]
    ran = run_jobs(
        compare_job,
        [specs[i] for i in todo],
        runner=runner,
        workers=workers,
        ray_address=ray_address,
        progress=progress,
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
    config = {
        "seeds": seeds,
        "eval_every": eval_every,
        "eval_episodes": eval_episodes,
        "eval_deterministic": eval_deterministic,
        "env_kwargs": env_kwargs,
        "runner": runner,
        "checkpoint_every": checkpoint_every,
    }
    comparison = Comparison(env_id, budget, curves, tuple(failures), config, jobs)
    if out_dir is not None:
        comparison.save(out_dir)
    if failures:
        raise JobsFailed(failures, comparison)
    return comparison
