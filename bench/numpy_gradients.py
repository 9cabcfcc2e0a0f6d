"""A2C and PPO with their numpy gradients against the same learners on autograd, one run.

``NumpyActorCritic`` (mbpg/learners/_numpy_ac.py) computes the minibatch gradients of mbpg's MLP
policies and critic in numpy; ``learner.numpy_update = False`` gives the autograd path on the same
learner. Both paths run from the same initialisation and seed, alternating, torch pinned to one
thread; the table gives environment steps per second of each and the ratio. A learner with loss
terms (``mbpg.learners.loss_terms``, e.g. the imitate-then-refine ``KLAnchor``) always uses
autograd, so it has no row here.

    .venv/bin/python bench/numpy_gradients.py            # 3 repeats
    .venv/bin/python bench/numpy_gradients.py --quick    # 1 repeat, shorter runs
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import torch

from mbpg.learners import A2C, PPO, A2CConfig, PPOConfig
from mbpg.policies import CategoricalMLPPolicy, GaussianMLPPolicy


def build(case: str):  # noqa: ANN201
    env_id = "CartPole-v1" if case.endswith("cartpole") else "InvertedPendulum-v5"
    env = gym.make(env_id)
    torch.manual_seed(0)
    if env_id == "CartPole-v1":
        policy = CategoricalMLPPolicy(env.observation_space, env.action_space)
    else:
        policy = GaussianMLPPolicy(env.observation_space, env.action_space)
    if case.startswith("A2C"):
        return env_id, A2C(policy, A2CConfig(num_envs=4, seed=0))
    return env_id, PPO(policy, PPOConfig(seed=0))


CASES = (
    "A2C, 4 envs, cartpole",
    "PPO, cartpole",
    "PPO, inverted pendulum",
)


def rate(case: str, numpy_update: bool, steps: int) -> float:
    env_id, learner = build(case)
    assert learner.numpy_update, f"{case}: expected the numpy path to apply"
    learner.numpy_update = numpy_update
    t0 = time.perf_counter()
    result = learner.learn(env_id, total_steps=steps, progress=False)
    return result.total_steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    repeats, steps = (1, 10_240) if args.quick else (3, 20_480)
    print(f"{steps} steps per run, {repeats} repeat(s), torch threads {torch.get_num_threads()}")
    print(f"{'run':34s} {'numpy steps/s':>14s} {'autograd steps/s':>17s} {'ratio':>6s}")
    for case in CASES:
        ours, theirs = [], []
        for _ in range(repeats):  # alternating, so a change of machine load falls on both alike
            ours.append(rate(case, True, steps))
            theirs.append(rate(case, False, steps))
        a, b = statistics.median(ours), statistics.median(theirs)
        print(f"{case:34s} {a:14.0f} {b:17.0f} {a / b:6.2f}")


if __name__ == "__main__":
    main()
