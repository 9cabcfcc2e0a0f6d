"""Episode-based policy search solves CartPole-v1 with a linear deterministic policy.

Finite differences (regression, central), Kohl & Stone, PGPE (symmetric), xNES and SNES search the
5 parameters of ``LinearThresholdPolicy`` (``a = 1 if w^T s + b > 0``, starting at zero). After
every iteration the learner's policy (the mean of its search distribution, or theta) is evaluated
on 20 fresh episodes (a new evaluation seed each time, so a pass is not a lucky fixed start set);
"solved" is a mean evaluation return >= 475. Reported: the training episodes used until solved
(evaluation episodes not counted), over seeds: median, min, max, and how many seeds solved within
the budget. Every candidate is evaluated on one episode; all candidates of an iteration run in one
vectorised rollout.

    .venv/bin/python bench/episode_based_cartpole.py            # 5 seeds
    .venv/bin/python bench/episode_based_cartpole.py --quick    # 2 seeds
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

import mbpg  # noqa: F401  (registers the environments)
from mbpg.learners.finite_difference import (
    FiniteDifference,
    FiniteDifferenceConfig,
    KohlStone,
    KohlStoneConfig,
)
from mbpg.learners.nes import NES, NESConfig, SeparableNES
from mbpg.learners.pgpe import PGPE, PGPEConfig
from mbpg.policies import LinearThresholdPolicy
from mbpg.rollout import evaluate

ENV = "CartPole-v1"
TARGET = 475.0
EVAL_EPISODES = 20

# Hyperparameters: chosen by hand on seeds 100-102 (not the reported seeds 0-4); the policy is
# invariant to the scale of (w, b), so step sizes only matter relative to the initial spread.
METHODS = {
    "FiniteDifference": (
        FiniteDifference,
        lambda seed: FiniteDifferenceConfig(
            learning_rate=0.5,
            epsilon=0.1,
            num_perturbations=5,
            variant="central",
            normalize_step=True,
            seed=seed,
        ),
    ),
    "KohlStone": (
        KohlStone,
        lambda seed: KohlStoneConfig(step_size=0.5, epsilon=0.1, num_policies=15, seed=seed),
    ),
    "PGPE": (
        PGPE,
        lambda seed: PGPEConfig(
            learning_rate=1.0,
            learning_rate_std=0.1,
            initial_std=1.0,
            num_samples=5,
            symmetric=True,
            reward_normalization="max",
            seed=seed,
        ),
    ),
    "NES": (NES, lambda seed: NESConfig(initial_std=1.0, seed=seed)),
    "SeparableNES": (SeparableNES, lambda seed: NESConfig(initial_std=1.0, seed=seed)),
}


def run(method: str, seed: int, max_episodes: int) -> tuple[int | None, float, float, int]:
    """``(episodes to solve or None, best evaluation mean, wall seconds, iterations)``."""
    cls, make_config = METHODS[method]
    env = gym.make(ENV)
    learner = cls(LinearThresholdPolicy(env.observation_space, env.action_space), make_config(seed))
    state = {"solved_at": None, "best": -np.inf}

    def check(learner, metrics):
        ev = evaluate(learner.policy, ENV, episodes=EVAL_EPISODES, seed=1_000_003 * seed + metrics.iteration)
        state["best"] = max(state["best"], ev.mean)
        if ev.mean >= TARGET:
            state["solved_at"] = metrics.episodes
            return False
        return metrics.episodes < max_episodes

    start = time.perf_counter()
    learner.learn(ENV, total_steps=10**9, callback=check, progress=False)
    return state["solved_at"], state["best"], time.perf_counter() - start, learner.iteration


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 seeds instead of 5")
    parser.add_argument("--seeds", type=int, nargs="*", help="explicit seeds (default 0-4)")
    parser.add_argument("--methods", nargs="*", default=list(METHODS), choices=list(METHODS))
    parser.add_argument("--max-episodes", type=int, default=5000, help="training budget per run")
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = args.seeds if args.seeds else list(range(2 if args.quick else 5))

    columns = f"{'method':<18}{'solved':>8}{'median':>9}{'min':>8}{'max':>8}{'iters':>7}{'s/run':>8}"
    header = columns + "  best eval (unsolved)"
    print(
        f"CartPole-v1, LinearThresholdPolicy (5 parameters), target {TARGET:g} over {EVAL_EPISODES} episodes"
    )
    print(f"training episodes to solve, seeds {seeds}, budget {args.max_episodes} episodes")
    print(header)
    print("-" * len(header))
    for method in args.methods:
        results = [run(method, s, args.max_episodes) for s in seeds]
        solved = [r[0] for r in results if r[0] is not None]
        unsolved = [f"{r[1]:.0f}" for r in results if r[0] is None]
        stats = (
            f"{np.median(solved):>9.0f}{min(solved):>8d}{max(solved):>8d}"
            if solved
            else f"{'-':>9}{'-':>8}{'-':>8}"
        )
        iters = np.median([r[3] for r in results])
        wall = np.mean([r[2] for r in results])
        print(
            f"{method:<18}{len(solved):>5d}/{len(seeds):<2d}{stats}{iters:>7.0f}{wall:>8.1f}  "
            + " ".join(unsolved),
            flush=True,
        )


if __name__ == "__main__":
    main()
