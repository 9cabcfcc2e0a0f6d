"""Importance sampling pays: episodes to reach return 475 on CartPole-v1, ImportanceSampledPG vs REINFORCE.

Both learners use the same linear SoftmaxPolicy (``pi(a|s) = softmax(theta s)``, 8 parameters, no
bias), the same batch of 10 complete episodes per update, discount 0.99, Adam, and the
minimum-variance baseline (REINFORCE's whole-return one; the importance-sampled learner's
generalised per-step one). REINFORCE is ``mbpg.learners.Reinforce``.

Two criteria, each counted in training episodes:

* ``train``: the mean return of the last 100 training episodes reaches 475 (gymnasium's
  definition of solving CartPole-v1); a run stops there.
* ``eval``: 20 fresh episodes of the stochastic policy (not counted as training) average at
  least 475; checked after every update whose batch averaged 400 or more.

Runs that do not get there within ``--max-episodes`` count as that many (the table says how many
were cut). Hyperparameters: chosen by ``--tune`` (a learning-rate grid, and steps per batch for
the importance-sampled learner) on seeds 100 and 101, disjoint from the reported seeds 0-4.

    .venv/bin/python bench/importance_sampling_cartpole.py            # 5 seeds
    .venv/bin/python bench/importance_sampling_cartpole.py --quick    # 2 seeds
    .venv/bin/python bench/importance_sampling_cartpole.py --tune     # the grid, on seeds 100, 101
"""

from __future__ import annotations

import argparse
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np
import torch

from mbpg.learners import LikelihoodRatioConfig, Reinforce
from mbpg.learners.importance_sampling import ImportanceSampledPG, ImportanceSampledPGConfig
from mbpg.policies import SoftmaxPolicy
from mbpg.rollout import evaluate

ENV = "CartPole-v1"
TARGET = 475.0
BATCH = 10
COMMON = dict(batch_episodes=BATCH, num_envs=BATCH, discount=0.99, optimizer="adam", baseline="optimal")


@dataclass(frozen=True)
class Entry:
    label: str
    kind: str  # "reinforce" or "is"
    options: dict = field(default_factory=dict)


# The best of each learner in the --tune grid (median over seeds 100, 101: REINFORCE lr 0.4 at
# 195 episodes, ImportanceSampledPG lr 0.4 with 3 steps per batch at 200), and one shared step size
# (0.1, IS's best number of steps there) to show what re-using the data buys at an untuned step.
ENTRIES = (
    Entry("REINFORCE", "reinforce", {"learning_rate": 0.4}),
    Entry("ImportanceSampledPG", "is", {"learning_rate": 0.4, "steps_per_batch": 3}),
    Entry("REINFORCE lr=0.1", "reinforce", {"learning_rate": 0.1}),
    Entry("ImportanceSampledPG lr=0.1", "is", {"learning_rate": 0.1, "steps_per_batch": 10}),
)
PAIRS = (("REINFORCE", "ImportanceSampledPG"), ("REINFORCE lr=0.1", "ImportanceSampledPG lr=0.1"))


TUNING_LRS = (0.03, 0.1, 0.2, 0.4, 0.8, 1.6)


def tuning_grid(lrs=TUNING_LRS) -> list[Entry]:
    grid = [Entry(f"REINFORCE lr={lr}", "reinforce", {"learning_rate": lr}) for lr in lrs]
    for lr in lrs:
        for steps in (1, 3, 10):
            grid.append(
                Entry(f"IS lr={lr} steps={steps}", "is", {"learning_rate": lr, "steps_per_batch": steps})
            )
    return grid


def make_learner(entry: Entry, seed: int):
    env = gym.make(ENV)
    policy = SoftmaxPolicy(env.observation_space, env.action_space)
    if entry.kind == "reinforce":
        return Reinforce(policy, LikelihoodRatioConfig(seed=seed, **COMMON, **entry.options))
    options = {"max_batches": 10, "min_ess_fraction": 0.1, **entry.options}
    return ImportanceSampledPG(policy, ImportanceSampledPGConfig(seed=seed, **COMMON, **options))


def run(entry: Entry, seed: int, max_episodes: int) -> dict:
    """Episodes to each criterion (None where not reached), with the last ESS figures."""
    torch.set_num_threads(1)
    learner = make_learner(entry, seed)
    batch_means: list[float] = []  # every batch has exactly BATCH episodes: 10 means = 100 episodes
    found: dict = {"train": None, "eval": None, "ess_fraction": [], "inner_steps": []}
    evals = 0
    window = 100 // BATCH

    def callback(lrn, metrics) -> bool:
        nonlocal evals
        batch_means.append(metrics.episode_return_mean)
        if "ess_fraction" in metrics.values:
            found["ess_fraction"].append(metrics.values["ess_fraction"])
            found["inner_steps"].append(metrics.values["inner_steps"])
        if found["eval"] is None and metrics.episode_return_mean >= 400:
            evals += 1
            score = evaluate(lrn.policy, ENV, episodes=20, seed=10_000 * seed + evals, deterministic=False)
            if score.mean >= TARGET:
                found["eval"] = metrics.episodes
        if len(batch_means) >= window and np.mean(batch_means[-window:]) >= TARGET:
            found["train"] = metrics.episodes
            return False
        return metrics.episodes < max_episodes

    start = time.perf_counter()
    learner.learn(ENV, total_steps=10**9, progress=False, callback=callback)
    found["episodes"] = learner.total_episodes
    found["wall"] = time.perf_counter() - start
    return found


def _job(args: tuple) -> tuple:
    entry, seed, max_episodes = args
    return entry.label, seed, run(entry, seed, max_episodes)


def table(entries, seeds, max_episodes, jobs) -> dict:
    work = [(e, s, max_episodes) for e in entries for s in seeds]
    results = []
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        for label, seed, res in pool.map(_job, work):  # progress, in submission order
            print(
                f"  done: {label}, seed {seed}: train {res['train']}, eval {res['eval']}, "
                f"{res['wall']:.0f} s",
                file=sys.stderr,
                flush=True,
            )
            results.append((label, seed, res))
    by_label: dict = {}
    for label, seed, res in results:
        by_label.setdefault(label, {})[seed] = res
    header = (
        f"{'learner':<28} {'median train':>12} {'median eval':>11} {'cut':>4} {'wall s':>7}"
        "  episodes to train-475, per seed"
    )
    print(header)
    print("-" * len(header))
    medians = {}
    for e in entries:
        rows = by_label[e.label]
        train = [rows[s]["train"] or max_episodes for s in seeds]
        ev = [rows[s]["eval"] or max_episodes for s in seeds]
        cut = sum(rows[s]["train"] is None for s in seeds)
        wall = np.mean([rows[s]["wall"] for s in seeds])
        medians[e.label] = (float(np.median(train)), float(np.median(ev)))
        extra = ""
        ess = [x for s in seeds for x in rows[s]["ess_fraction"]]
        if ess:
            steps = [x for s in seeds for x in rows[s]["inner_steps"]]
            extra = (
                f"   (ESS/N mean {np.mean(ess):.2f}, min {np.min(ess):.2f};"
                f" steps/batch mean {np.mean(steps):.2f})"
            )
        train_med, eval_med = medians[e.label]
        print(f"{e.label:<28} {train_med:>12.0f} {eval_med:>11.0f} {cut:>4} {wall:>7.1f}  {train}{extra}")
    return medians


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 seeds instead of 5")
    parser.add_argument("--tune", action="store_true", help="run the hyperparameter grid on seeds 100, 101")
    parser.add_argument(
        "--tune-lrs", type=float, nargs="+", default=TUNING_LRS, help="the grid's learning rates"
    )
    parser.add_argument("--max-episodes", type=int, default=3000)
    parser.add_argument("--jobs", type=int, default=2, help="worker processes")
    args = parser.parse_args()
    if args.tune:
        table(tuning_grid(args.tune_lrs), [100, 101], args.max_episodes, args.jobs)
        return
    seeds = [0, 1] if args.quick else [0, 1, 2, 3, 4]
    print(
        f"{ENV}, linear softmax policy, {BATCH} episodes per batch, seeds {seeds}, "
        f"at most {args.max_episodes} episodes"
    )
    for e in ENTRIES:
        print(f"  {e.label}: {dict(COMMON, **e.options)}")
    medians = table(ENTRIES, seeds, args.max_episodes, args.jobs)
    for ref, mine in PAIRS:
        (r_train, r_eval), (i_train, i_eval) = medians[ref], medians[mine]
        print(
            f"ratio {ref} / {mine} (median episodes): train {r_train / i_train:.2f},"
            f" eval {r_eval / i_eval:.2f}"
        )


if __name__ == "__main__":
    main()
