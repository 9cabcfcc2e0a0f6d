"""Comparisons and job runners: every entry on every seed, one evaluation curve per job, saved as
CSV and a plot.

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

This module holds :func:`compare`, the runners (:func:`run_jobs`, :func:`run_saved_jobs`,
:func:`check_main_guard`, and :func:`shared_workers`, which keeps one pool of workers across
comparisons) and :class:`JobsFailed`, and re-exports the names it is built on: job specs, keys and
job files from :mod:`mbpg.jobs`, run folders from :mod:`mbpg.run_folder`, one comparison job and
:class:`Comparison` from :mod:`mbpg.comparison`.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import functools
import multiprocessing
import os
import pickle
import sys
import traceback
from collections.abc import Callable, Iterator, Mapping, Sequence
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path
from typing import Any

import gymnasium as gym
import torch

from mbpg.checkpoint import atomic_write
from mbpg.comparison import Comparison, _check_compare_content, compare_job, run_job
from mbpg.interfaces import Learner, Policy
from mbpg.jobs import (
    EVAL_SEED_OFFSET,
    JOB_FORMAT,
    Factory,
    JobFailure,
    JobSpec,
    _write_job_file,
    describe,
    finished_result,
    first_difference,
    job_file_content,
    read_job_file,
)
from mbpg.results import CURVE_COLUMNS, Curve, UpdateMetrics
from mbpg.rollout import evaluate
from mbpg.run_folder import (
    LOCK_FILE,
    RESULT_FILES,
    RUN_FILE,
    RUN_FORMAT,
    RunFolder,
    RunFolderError,
    check_writable,
    earlier_results,
)

__all__ = [
    "CURVE_COLUMNS",
    "EVAL_SEED_OFFSET",
    "JOB_FORMAT",
    "LOCK_FILE",
    "RESULT_FILES",
    "RUNNERS",
    "RUN_FILE",
    "RUN_FORMAT",
    "Comparison",
    "Curve",
    "Factory",
    "JobFailure",
    "JobSpec",
    "JobsFailed",
    "Learner",
    "Policy",
    "RunFolder",
    "RunFolderError",
    "UpdateMetrics",
    "atomic_write",
    "check_main_guard",
    "check_writable",
    "compare",
    "compare_job",
    "describe",
    "earlier_results",
    "evaluate",
    "finished_result",
    "first_difference",
    "job_file_content",
    "read_job_file",
    "run_job",
    "run_jobs",
    "run_saved_jobs",
    "shared_workers",
]

RUNNERS = ("serial", "process", "ray")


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


def _check_saved_content(content: Mapping[str, Any]) -> None:
    if "result" not in content:
        raise ValueError("result: missing")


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
      CPU count), started for the call, or inside :func:`shared_workers` kept for the next; a
      killed worker fails its job (``BrokenProcessPool``).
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
        with _process_pool(workers) as pool:
            futures = {pool.submit(_call_job, job_fn, spec): i for i, spec in enumerate(specs)}
            out: list[Any] = [None] * len(specs)
            for fut in cf.as_completed(futures):
                i = futures[fut]
                try:
                    out[i] = fut.result()
                except Exception as exc:  # a worker killed outright (BrokenProcessPool)
                    out[i] = _failure(specs[i], exc, traceback.format_exc())
                    if isinstance(exc, BrokenProcessPool):
                        _discard_shared_pool(workers)
                bar.update()
            return out
    finally:
        bar.close()


#: The pools kept open by :func:`shared_workers`, by worker count (None: outside it).
_SHARED_POOLS: dict[int, cf.ProcessPoolExecutor] | None = None


def _new_pool(workers: int) -> cf.ProcessPoolExecutor:
    # spawn, not fork: forking a process that has started torch's thread pools can deadlock.
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))


@contextlib.contextmanager
def _process_pool(workers: int) -> Iterator[cf.ProcessPoolExecutor]:
    """A pool of ``workers`` spawned processes: a fresh one, shut down after the block, or inside
    :func:`shared_workers` the one kept there for that count (a broken one is replaced)."""
    if _SHARED_POOLS is None:
        with _new_pool(workers) as pool:
            yield pool
        return
    pool = _SHARED_POOLS.get(workers)
    if pool is None:
        pool = _SHARED_POOLS[workers] = _new_pool(workers)
    yield pool


def _discard_shared_pool(workers: int) -> None:
    """Drop the shared pool of ``workers`` (a killed worker breaks a whole pool); the next call
    starts a fresh one."""
    if _SHARED_POOLS is not None and workers in _SHARED_POOLS:
        _SHARED_POOLS.pop(workers).shutdown(wait=False, cancel_futures=True)


@contextlib.contextmanager
def shared_workers() -> Iterator[None]:
    """Within the block, every ``runner="process"`` call of :func:`run_jobs` (so every
    :func:`compare` and pipeline) with the same worker count reuses one pool of spawned processes,
    shut down when the block ends.

    A spawned worker imports torch and the library before its first job (seconds of CPU each);
    a script that runs several comparisons one after another pays that once per worker instead of
    once per comparison. Jobs do not depend on the process they run in (each seeds everything
    and pins torch to one thread), so the results are those of separate pools. Nested blocks
    share the outer block's pools.

    >>> with shared_workers():  # doctest: +SKIP
    ...     run_imitate_refine("runs/ir", seeds=(0, 1))
    ...     run_model_free_vs_model_based("runs/mf", seeds=(0, 1))
    """
    global _SHARED_POOLS
    if _SHARED_POOLS is not None:
        yield
        return
    _SHARED_POOLS = {}
    try:
        yield
    finally:
        pools, _SHARED_POOLS = _SHARED_POOLS, None
        for pool in pools.values():
            pool.shutdown(wait=True, cancel_futures=True)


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
