"""One job of a comparison and the comparison's result.

:func:`run_job` trains a learner (or evaluates a fixed policy) built by a job's factory and returns
its evaluation curve, every evaluation on the job's evaluation seed; :func:`compare_job` writes it
as the job's file. :class:`Comparison` holds the curves of every job (summary, CSV, plot, saving).
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import socket
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mbpg.interfaces import Learner, Policy
from mbpg.jobs import (
    _ABSENT,
    EVAL_SEED_OFFSET,
    JobFailure,
    JobSpec,
    _atomic_write_text,
    _difference_text,
    _shown,
    _write_job_file,
    first_difference,
    job_file_content,
)
from mbpg.results import CURVE_COLUMNS, Curve, UpdateMetrics, csv_text, write_csv
from mbpg.rollout import evaluate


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

    def csv_rows(self) -> list[dict[str, Any]]:
        """Every evaluation point of every job, one row each (entry, seed and the curve's columns)."""
        return [
            {"entry": entry, "seed": seed, **{c: row[c] for c in CURVE_COLUMNS}}
            for entry, by_seed in self.curves.items()
            for seed, curve in by_seed.items()
            for row in curve.rows()
        ]

    def csv_text(self) -> str:
        """:meth:`csv_rows` as the text of ``curves.csv`` (:func:`mbpg.results.csv_text`)."""
        return csv_text(self.csv_rows(), ("entry", "seed", *CURVE_COLUMNS))

    def save(self, out_dir: str | Path, *, plot: bool = True) -> dict[str, Path]:
        """Write ``curves.csv``, ``summary.json`` and (with ``plot``) ``curves.png`` atomically;
        a comparison without a single curve raises ``ValueError`` (no empty plot, no NaN summary)."""
        if not any(self.curves.values()):
            raise ValueError(f"{out_dir}: nothing to save, no job of the comparison has a curve")
        out = Path(out_dir)
        paths = {"csv": out / "curves.csv", "summary": out / "summary.json"}
        write_csv(paths["csv"], self.csv_rows(), ("entry", "seed", *CURVE_COLUMNS))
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
    """The job :func:`~mbpg.experiment.compare` runs: :func:`run_job`, its result written to
    ``spec.result_path``.

    Returns the JSON written (:func:`job_file_content`): ``{"format", "key": spec.key(), "curve":
    curve.to_dict(), "where": {...}, "sha256"}``.
    """
    curve = run_job(spec)
    result = job_file_content(spec.key(), {"curve": curve.to_dict(), "where": _where()})
    path = spec.result_path
    if path is not None:
        _write_job_file(path, result)
    return result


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
