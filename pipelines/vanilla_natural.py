"""Vanilla against natural policy gradients: Kakade's and Peters & Schaal's comparisons as one pipeline.

Deisenroth, Neumann & Peters (2013), policy-search lecture, "Are they useful?": on the LQR the
vanilla gradient reduces the exploration too quickly, and on Kakade's (2001) two-state MDP the
natural gradient escapes the plateau where the vanilla gradient crawls (Peters & Schaal 2008,
Neurocomputing 71, Fig. 2). Each ``(task, method, seed)`` job trains GPOMDP (optimal baseline,
plain gradient ascent) or NAC for ``iterations`` batches of 1,000 steps and records, after every
batch, the EXACT expected return of the current policy (closed form: no evaluation noise) and its
exploration (the action standard deviation on the LQ problem; the mean policy entropy, in nats, on
the two-state MDP).

* ``lq``: ``mbpg/LinearQuadratic-v0`` scalar preset, ``u ~ N(W x, sigma^2)`` from ``W = 0, sigma = 1``;
  return: the exact expected discounted return of the 50-step episodes; the optimum (Riccati) drawn.
* ``two_state``: ``mbpg/TwoState-v0`` (discounted, 0.95), tabular softmax started in the plateau
  ``p(stay | 0) = 0.95, p(stay | 1) = 0.2``; return: the exact discounted value; the optimum drawn.

Step sizes are fixed per method (those the benchmark ``bench/vanilla_vs_natural.py`` picks from
its grids); that benchmark runs the full grids and the exact-gradient versions.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from mbpg.checkpoint import atomic_write
from mbpg.experiment import JobFailure, JobsFailed, run_saved_jobs
from mbpg.results import write_csv

TASKS = {"lq": "mbpg/LinearQuadratic-v0", "two_state": "mbpg/TwoState-v0"}
METHODS = ("gpomdp", "nac")
STEPS_PER_ITERATION = 1000
# (learning rate, batch spec) per task and method: GPOMDP plain ascent, NAC's natural step.
SETTINGS = {
    ("lq", "gpomdp"): 2e-4,
    ("lq", "nac"): 0.03,
    ("two_state", "gpomdp"): 1.0,
    ("two_state", "nac"): 1.0,
}
COLUMNS = ("task", "method", "seed", "iteration", "steps", "return", "exploration")


@dataclass(frozen=True)
class VNJob:
    """One ``(task, method, seed)`` run; picklable for the process and ray runners."""

    task: str
    method: str
    seed: int
    iterations: int
    out_dir: str | None = None

    @property
    def entry(self) -> str:
        return f"{self.task}/{self.method}"

    @property
    def result_path(self) -> Path | None:
        name = f"{self.task}_{self.method}__seed{self.seed}.json"
        return None if self.out_dir is None else Path(self.out_dir) / "jobs" / name

    def key(self) -> dict[str, Any]:
        """What defines the job's result (a finished job is reused only if it matches)."""
        lr = SETTINGS[(self.task, self.method)]
        return {
            "task": self.task,
            "method": self.method,
            "seed": self.seed,
            "iterations": self.iterations,
            "learning_rate": lr,
        }


def _two_state_start(p_stay0: float = 0.95, p_stay1: float = 0.2) -> np.ndarray:
    """``theta [a, s]`` with the given ``p(stay | s)`` (the switch logits zero)."""
    return np.array([[math.log(p_stay0 / (1 - p_stay0)), math.log(p_stay1 / (1 - p_stay1))], [0.0, 0.0]])


def _table(theta: np.ndarray) -> np.ndarray:
    """``pi [s, a]`` of the tabular softmax with preferences ``theta [a, s]``."""
    z = np.exp(theta.T - theta.T.max(axis=1, keepdims=True))
    return z / z.sum(axis=1, keepdims=True)


def _learner(job: VNJob, env: gym.Env) -> tuple[Any, Any]:
    from mbpg.learners import GPOMDP, NAC, LikelihoodRatioConfig, NACConfig
    from mbpg.policies import LinearGaussianPolicy, SoftmaxPolicy

    base = env.unwrapped
    discount = base.problem.discount if job.task == "lq" else base.discount
    if job.task == "lq":
        policy = LinearGaussianPolicy(env.observation_space, env.action_space, std=1.0)
    else:
        policy = SoftmaxPolicy(env.observation_space, env.action_space)
        policy.theta = _two_state_start()
    lr = SETTINGS[(job.task, job.method)]
    num_envs = 20 if job.task == "lq" else 10
    if job.method == "gpomdp":
        config = LikelihoodRatioConfig(
            learning_rate=lr,
            batch_episodes=STEPS_PER_ITERATION // base.horizon,
            discount=discount,
            baseline="optimal",
            optimizer="sgd",
            num_envs=num_envs,
            seed=job.seed,
        )
        return GPOMDP(policy, config), policy
    config = NACConfig(
        learning_rate=lr, batch_steps=STEPS_PER_ITERATION, num_envs=num_envs, discount=discount, seed=job.seed
    )
    return NAC(policy, config), policy


def _exact(task: str, env: gym.Env, policy: Any) -> tuple[float, float]:
    """(exact expected return, exploration) of the current policy."""
    base = env.unwrapped
    if task == "lq":
        gain, std = -np.asarray(policy.gain, dtype=np.float64), float(np.asarray(policy.std).ravel()[0])
        return -float(base.policy_cost(gain, action_std=std, horizon=base.horizon)), std
    pi = _table(np.asarray(policy.theta, dtype=np.float64))
    entropy = -np.sum(pi * np.log(np.clip(pi, 1e-300, None)), axis=1)
    return float(base.objective(pi)), float(entropy.mean())


def vanilla_natural_job(job: VNJob) -> list[dict[str, Any]]:
    """Train one job; one row per iteration (and iteration 0, the start)."""
    env = gym.make(TASKS[job.task], **({"preset": "scalar"} if job.task == "lq" else {}))
    learner, policy = _learner(job, env)
    rows = []
    for it in range(job.iterations + 1):
        if it:
            learner.learn(env, total_steps=STEPS_PER_ITERATION, progress=False)
        ret, exploration = _exact(job.task, env, policy)
        rows.append(
            {
                "task": job.task,
                "method": job.method,
                "seed": job.seed,
                "iteration": it,
                "steps": learner.total_steps,
                "return": ret,
                "exploration": exploration,
            }
        )
    return rows


def optima() -> dict[str, float]:
    """The optimal expected return of each task (Riccati; the two-state MDP's best policy)."""
    lq = gym.make(TASKS["lq"], preset="scalar").unwrapped
    K, _ = lq.riccati()
    two = gym.make(TASKS["two_state"]).unwrapped
    best = max(
        two.objective(np.array([[a0, 1 - a0], [a1, 1 - a1]], dtype=np.float64))
        for a0 in (0.0, 1.0)
        for a1 in (0.0, 1.0)
    )
    return {"lq": -float(lq.policy_cost(K, horizon=lq.horizon)), "two_state": float(best)}


@dataclass(frozen=True)
class VanillaNaturalResult:
    rows: tuple[dict[str, Any], ...]
    summary: dict[str, Any]
    paths: dict[str, Path]


def run_vanilla_vs_natural(
    out_dir: str | Path,
    *,
    iterations: int = 30,
    seeds: Sequence[int] = (0, 1, 2),
    tasks: Sequence[str] = tuple(TASKS),
    runner: str = "process",
    workers: int | None = None,
    progress: bool = True,
    resume: bool = False,
    ray_address: str | None = None,
) -> VanillaNaturalResult:
    """Run every ``(task, method, seed)``; write ``curves.csv``, ``summary.json``, ``curves.png``.

    The summary gives, per task and method, the final return as a fraction of the optimum (mean
    over seeds) and the final exploration. Each job writes its rows to ``out_dir/jobs/`` as it
    finishes; ``resume=True`` reads finished jobs back and runs the rest.
    """
    unknown = [t for t in tasks if t not in TASKS]
    if unknown or not tasks:
        raise ValueError(f"tasks: expected names among {list(TASKS)}, got {list(tasks)}")
    if not isinstance(iterations, int) or iterations < 1:
        raise ValueError(f"iterations: expected a positive integer, got {iterations!r}")
    out = Path(out_dir)
    jobs = [VNJob(t, m, int(s), iterations, str(out)) for t in tasks for m in METHODS for s in seeds]
    results = run_saved_jobs(
        vanilla_natural_job,
        jobs,
        resume=resume,
        out_dir=out_dir,
        runner=runner,
        workers=workers,
        progress=progress,
        ray_address=ray_address,
    )
    failures = [res for res in results if isinstance(res, JobFailure)]
    rows = tuple(r for res in results if not isinstance(res, JobFailure) for r in res)
    best = optima()
    summary: dict[str, Any] = {"optimum": {t: best[t] for t in tasks}, "iterations": iterations, "final": []}
    for t in tasks:
        for m in METHODS:
            last = [r for r in rows if r["task"] == t and r["method"] == m and r["iteration"] == iterations]
            if not last:
                continue
            summary["final"].append(
                {
                    "task": t,
                    "method": m,
                    "seeds": len(last),
                    "return_fraction_of_optimum": float(np.mean([best[t] / r["return"] for r in last]))
                    if best[t] < 0
                    else float(np.mean([r["return"] / best[t] for r in last])),
                    "exploration": float(np.mean([r["exploration"] for r in last])),
                }
            )
    paths = {"csv": out / "curves.csv", "summary": out / "summary.json", "png": out / "curves.png"}
    write_csv(paths["csv"], rows, COLUMNS)
    atomic_write(paths["summary"], lambda fh: fh.write((json.dumps(summary, indent=2) + "\n").encode()))
    _plot(rows, best, tasks, paths["png"])
    result = VanillaNaturalResult(rows, summary, paths)
    if failures:  # the finished jobs are written above; the error names the others
        raise JobsFailed(failures, result)
    return result


def _plot(rows: Sequence[dict[str, Any]], best: dict[str, float], tasks: Sequence[str], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = {"lq": ("return (scalar LQ)", "action std"), "two_state": ("value (two-state)", "entropy")}
    fig, axes = plt.subplots(2, len(tasks), figsize=(5.5 * len(tasks), 6.5), dpi=110, squeeze=False)
    for col, t in enumerate(tasks):
        for m in METHODS:
            mine = [r for r in rows if r["task"] == t and r["method"] == m]
            if not mine:
                continue
            its = sorted({r["iteration"] for r in mine})
            for row, key in ((0, "return"), (1, "exploration")):
                ys = np.array([[r[key] for r in mine if r["iteration"] == i] for i in its])
                (line,) = axes[row, col].plot(its, ys.mean(axis=1), label=f"{m} ({ys.shape[1]} seeds)")
                axes[row, col].fill_between(
                    its, ys.min(axis=1), ys.max(axis=1), color=line.get_color(), alpha=0.2, linewidth=0
                )
        axes[0, col].axhline(best[t], color="0.4", linestyle="--", linewidth=1, label="optimum")
        for row in (0, 1):
            axes[row, col].set_ylabel(labels[t][row])
            axes[row, col].grid(alpha=0.3)
            axes[row, col].legend(fontsize=8)
        axes[1, col].set_xlabel(f"iteration ({STEPS_PER_ITERATION} steps each)")
    fig.suptitle("vanilla (GPOMDP) against natural (NAC) policy gradients")
    fig.tight_layout()
    try:
        atomic_write(path, lambda fh: fig.savefig(fh, format="png"))
    finally:
        plt.close(fig)
