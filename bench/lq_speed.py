"""Speed: GPOMDP with a linear-Gaussian policy on mbpg/LinearQuadratic-v0, environment steps per second.

The target (issue 3): at least 1e5 environment steps per second on one core (torch pinned to one
thread), with batched rollouts. The Sampler, given the id, steps the environment's native numpy
vector implementation; one policy call serves all ``num_envs`` copies per step.

Measured in the same run, on the scalar preset (horizon 50, discount 0.95):

* ``collect`` — ``Sampler.sample(policy, episodes=4 * num_envs)`` alone;
* ``collect+update`` — ``GPOMDP.learn`` (optimal baseline, ``batch_episodes = 4 * num_envs``): sampling,
  per-step scores, the baseline and the parameter step, through the shared learner loop;
* ``plain loop`` — the baseline: one ``gymnasium.make`` environment, ``policy.act`` and
  ``env.step`` once per step in Python (no update at all).

    .venv/bin/python bench/lq_speed.py            # num_envs 1, 64, 128, 256; about 2 s per row
    .venv/bin/python bench/lq_speed.py --quick    # num_envs 64, 256, shorter timing
    .venv/bin/python bench/lq_speed.py --profile  # cProfile of collect+update at 256 envs
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import time

import gymnasium as gym
import torch

import mbpg  # noqa: F401  (registers the environments)
from mbpg.learners import GPOMDP, LikelihoodRatioConfig
from mbpg.policies import LinearGaussianPolicy
from mbpg.rollout import Sampler

ENV = "mbpg/LinearQuadratic-v0"
TARGET = 1e5


def make_policy() -> LinearGaussianPolicy:
    env = gym.make(ENV)
    return LinearGaussianPolicy(env.observation_space, env.action_space, gain=[[-0.3]], std=0.5)


def timed(fn, min_seconds: float) -> float:
    """Steps per second of ``fn() -> steps``, repeated for at least ``min_seconds`` after a warm-up."""
    fn()  # warm-up: first-call costs (torch.func tracing, allocations) are not throughput
    steps, start = 0, time.perf_counter()
    while time.perf_counter() - start < min_seconds:
        steps += fn()
    return steps / (time.perf_counter() - start)


def plain_loop(min_seconds: float) -> float:
    env = gym.make(ENV)
    policy = make_policy()
    generator = torch.Generator().manual_seed(0)
    obs, _ = env.reset(seed=0)

    def episode() -> int:
        nonlocal obs
        n = 0
        while True:
            obs, _, terminated, truncated, _ = env.step(policy.act(obs, generator=generator))
            n += 1
            if terminated or truncated:
                obs, _ = env.reset()
                return n

    return timed(episode, min_seconds)


def collect_rate(num_envs: int, min_seconds: float) -> float:
    sampler = Sampler(ENV, num_envs=num_envs, seed=0)
    policy = make_policy()
    return timed(lambda: sampler.sample(policy, episodes=4 * num_envs).num_steps, min_seconds)


def learner(num_envs: int) -> GPOMDP:
    cfg = LikelihoodRatioConfig(
        batch_episodes=4 * num_envs, num_envs=num_envs, discount=0.95, learning_rate=1e-4, baseline="optimal"
    )
    return GPOMDP(make_policy(), cfg)


def update_rate(num_envs: int, min_seconds: float) -> float:
    lrn = learner(num_envs)

    def one_update() -> int:  # exactly one batch: 4 * num_envs episodes of 50 steps
        before = lrn.total_steps  # TrainResult.total_steps counts the learner's whole life
        lrn.learn(ENV, total_steps=4 * num_envs * 50, progress=False)
        return lrn.total_steps - before

    return timed(one_update, min_seconds)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer rows, shorter timing")
    parser.add_argument("--profile", action="store_true", help="cProfile collect+update at 256 envs")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.profile:
        lrn = learner(256)
        lrn.learn(ENV, total_steps=256 * 200, progress=False)
        profiler = cProfile.Profile()
        profiler.runcall(lrn.learn, ENV, total_steps=256 * 200 * 5, progress=False)
        pstats.Stats(profiler).sort_stats("cumulative").print_stats(25)
        return
    seconds = 0.5 if args.quick else 2.0
    rows = (64, 256) if args.quick else (1, 64, 128, 256)
    base = plain_loop(seconds)
    print(f"{ENV} (scalar), GPOMDP + LinearGaussianPolicy, torch threads 1, target {TARGET:.0e} steps/s")
    print(f"baseline: plain single-env Python loop (policy.act + env.step): {base:,.0f} steps/s\n")
    header = (
        f"{'num_envs':>8} {'collect steps/s':>16} {'x loop':>7} {'collect+update steps/s':>23} {'x loop':>7}"
        f" {'target':>7}"
    )
    print(header)
    print("-" * len(header))
    for n in rows:
        c, u = collect_rate(n, seconds), update_rate(n, seconds)
        verdict = "met" if u >= TARGET else "missed"
        print(f"{n:>8} {c:>16,.0f} {c / base:>7.1f} {u:>23,.0f} {u / base:>7.1f} {verdict:>7}")


if __name__ == "__main__":
    main()
