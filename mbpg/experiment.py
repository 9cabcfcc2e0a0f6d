"""Comparisons: every entry on every seed, one evaluation curve per job, saved as CSV and a plot.

``compare({name: factory}, env_id, seeds=..., budget=...)`` runs independent ``(entry, seed)`` jobs.
A factory is called as ``factory(env, seed)`` with a fresh ``gymnasium.make(env_id, **env_kwargs)``
and returns a :class:`~mbpg.interfaces.Learner` (trained for ``budget`` environment steps and
evaluated on the way) or any other :class:`~mbpg.interfaces.Policy` (a planner or a fixed
controller, evaluated once and drawn as a flat line), so learners and planners land on one plot.

Runners: ``"serial"`` (in this process) and ``"process"`` (a local pool; factories must then be
picklable: module-level functions or ``functools.partial`` of them). Each job pins torch to one
thread and derives every random number from its seed, so both runners give identical curves.
Every evaluation of a job uses the same evaluation seed (common random numbers), so the
differences along a curve come from the policy, not from the start states drawn.
"""

from __future__ import annotations

import concurrent.futures as cf
import csv
import json
import multiprocessing
import os
import pickle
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
RUNNERS = ("serial", "process")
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


def run_job(spec: JobSpec) -> Curve:
    """Run one ``(entry, seed)`` job and return its evaluation curve (the same on every runner)."""
    torch.set_num_threads(1)  # small networks on few cores: threads cost far more than they give
    torch.manual_seed(spec.seed)  # for factories that initialise networks from the global generator
    env = gym.make(spec.env_id, **spec.env_kwargs)
    eval_env = gym.make(spec.env_id, **spec.env_kwargs)
    try:
        obj = spec.factory(env, spec.seed)
        start = time.perf_counter()
        evaluator = _Evaluator(spec, eval_env, start)
        if isinstance(obj, Learner):
            evaluator.record(obj.policy, 0, 0)
            result = obj.learn(env, total_steps=spec.budget, callback=evaluator, progress=False)
            if evaluator.points[-1]["steps"] != result.total_steps:
                evaluator.record(obj.policy, result.total_steps, result.total_episodes)
        elif isinstance(obj, Policy):
            evaluator.record(obj, 0, 0)
            evaluator.record(obj, spec.budget, 0)
        else:
            raise TypeError(
                f"factory for {spec.entry!r} returned {type(obj).__name__}; expected a Learner or a Policy"
            )
        return Curve.from_points(evaluator.points, label=spec.entry)
    finally:
        env.close()
        eval_env.close()


def _run_job_safe(spec: JobSpec) -> Curve | JobFailure:
    try:
        return run_job(spec)
    except Exception as exc:  # reported with its entry and seed; the other jobs go on
        return JobFailure(spec.entry, spec.seed, type(exc).__name__, str(exc), traceback.format_exc())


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
    runner: str = "serial",
    workers: int | None = None,
    out_dir: str | Path | None = None,
    progress: bool = True,
) -> Comparison:
    """Run every entry on every seed and collect their evaluation curves.

    ``budget`` environment steps per learner; evaluation (``eval_episodes`` episodes) at the start,
    every ``eval_every`` steps (default: a tenth of the budget) and at the end. With ``out_dir``
    the comparison is saved there (CSV, JSON summary, PNG). If a job raises, the others still run,
    and :class:`JobsFailed` is raised at the end with the rest of the comparison attached (and saved).
    """
    if not entries:
        raise ValueError("entries: expected at least one {name: factory}, got none")
    for name, factory in entries.items():
        if not callable(factory):
            raise TypeError(f"entries[{name!r}]: expected a callable factory(env, seed), got {factory!r}")
    if runner not in RUNNERS:
        raise ValueError(f"runner: expected one of {RUNNERS}, got {runner!r}")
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

    specs = [
        JobSpec(
            name, factory, env_id, env_kwargs, seed, budget, eval_every, eval_episodes, eval_deterministic
        )
        for name, factory in entries.items()
        for seed in seeds
    ]
    results = _run(specs, runner=runner, workers=workers, progress=progress)
    curves: dict[str, dict[int, Curve]] = {name: {} for name in entries}
    failures = []
    for spec, res in zip(specs, results, strict=True):
        if isinstance(res, JobFailure):
            failures.append(res)
        else:
            curves[spec.entry][spec.seed] = res
    config = {
        "seeds": seeds,
        "eval_every": eval_every,
        "eval_episodes": eval_episodes,
        "eval_deterministic": eval_deterministic,
        "env_kwargs": env_kwargs,
        "runner": runner,
    }
    comparison = Comparison(env_id, budget, curves, tuple(failures), config)
    if out_dir is not None:
        comparison.save(out_dir)
    if failures:
        raise JobsFailed(failures, comparison)
    return comparison


def _run(specs: list[JobSpec], *, runner: str, workers: int | None, progress: bool) -> list[Any]:
    from tqdm.auto import tqdm

    bar = tqdm(total=len(specs), desc="jobs", disable=not progress, unit="job")
    try:
        if runner == "serial":
            out = []
            for spec in specs:
                bar.set_postfix_str(f"{spec.entry} seed {spec.seed}")
                out.append(_run_job_safe(spec))
                bar.update()
            return out
        for spec in specs:
            try:
                pickle.dumps(spec.factory)
            except Exception as exc:
                raise TypeError(
                    f"entries[{spec.entry!r}]: the process runner needs a picklable factory "
                    f"(a module-level function or functools.partial), got {spec.factory!r}: {exc}"
                ) from exc
        workers = workers or min(len(specs), os.cpu_count() or 1)
        # spawn, not fork: forking a process that has started torch's thread pools can deadlock.
        ctx = multiprocessing.get_context("spawn")
        with cf.ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
            futures = {pool.submit(_run_job_safe, spec): i for i, spec in enumerate(specs)}
            out: list[Any] = [None] * len(specs)
            for fut in cf.as_completed(futures):
                i = futures[fut]
                try:
                    out[i] = fut.result()
                except Exception as exc:  # a worker killed outright (BrokenProcessPool)
                    s = specs[i]
                    out[i] = JobFailure(s.entry, s.seed, type(exc).__name__, str(exc), traceback.format_exc())
                bar.update()
            return out
    finally:
        bar.close()
