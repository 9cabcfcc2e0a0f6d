"""PETS on Pendulum-v1: real steps to reach -300 within 10 episodes (2,000 real steps).

One random episode (200 steps), then a refit of the ensemble after every episode and CEM with
trajectory sampling on it. "Steps to -300" is the number of real steps at the end of the first
episode whose return (the planner acting in the real environment, as PETS reports) is -300 or
better; a final evaluation of the planner over a few fresh episodes confirms it. Wall time per
real step counts everything (planning, fitting, the environment).

Two rows per seed: the known reward (``pendulum_observation_reward``, as in the paper) and the
learned one (``reward_fn=None``: the ensemble predicts ``[x' - x, r]`` as one Gaussian, MBPO-style,
and each particle's reward comes from the member that moves it); ``reward mse`` is the learned
reward's holdout ``1 - R^2`` at the last refit.

    .venv/bin/python bench/pets_pendulum.py                     # 3 seeds, 2,000 real steps each
    .venv/bin/python bench/pets_pendulum.py --quick             # 1 seed, 1,000 real steps
    .venv/bin/python bench/pets_pendulum.py --rewards learned   # the learned reward only
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import gymnasium as gym
import numpy as np
import torch

from mbpg.learners.pets import PETS, PETSConfig, pendulum_observation_reward
from mbpg.rollout import evaluate
from planners import CEM

TARGET = -300.0


def run(seed: int, config: PETSConfig, total_steps: int, eval_episodes: int, reward: str) -> dict[str, float]:
    env = gym.make("Pendulum-v1")
    learner = PETS(
        env.observation_space,
        env.action_space,
        reward_fn=pendulum_observation_reward if reward == "known" else None,
        planner=CEM,
        config=dataclasses.replace(config, seed=seed),
    )
    start = time.perf_counter()
    result = learner.learn(env, total_steps=total_steps, progress=False)
    wall = time.perf_counter() - start
    reached = next((u.steps for u in result.updates if u.episode_return_mean >= TARGET), None)
    returns = [round(u.episode_return_mean) for u in result.updates]
    ev = evaluate(learner.policy, "Pendulum-v1", episodes=eval_episodes, seed=20_000 + 101 * seed, num_envs=1)
    last = result.updates[-1].values
    return {
        "reward": reward,
        "seed": seed,
        "steps_to_target": reached,
        "episode_returns": returns,
        "eval_mean": ev.mean,
        "eval_std": ev.std,
        "real_steps": result.total_steps,
        "ms_per_step": 1000 * wall / result.total_steps,
        "plan_ms_per_step": 1000 * last["plan_time_per_step"],
        "holdout_mse": last["model_holdout_mse"],
        "reward_mse": last.get("model_reward_holdout_mse", float("nan")),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="1 seed, 1,000 real steps, 2 evaluation episodes"
    )
    parser.add_argument("--seeds", type=int, default=None, help="number of seeds (default 3, quick 1)")
    parser.add_argument(
        "--rewards",
        nargs="+",
        choices=("known", "learned"),
        default=("known", "learned"),
        help="the reward given to PETS: the known function, the learned head, or both (default)",
    )
    parser.add_argument(
        "--steps", type=int, default=None, help="real steps per run (default 2,000, quick 1,000)"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    # A smaller network and planner than the paper's (2 x 200 hidden, H=30, N=400, 5 iterations,
    # 20 particles) keep a real step near 40 ms on 2 cores and reached -300 on 3 of 3 seeds.
    config = PETSConfig(
        hidden_sizes=(64, 64), horizon=20, num_samples=100, num_elites=10, iterations=3, particles=5
    )
    total, seeds, eval_episodes = (1000, 1, 2) if args.quick else (2000, 3, 3)
    seeds = args.seeds or seeds
    total = args.steps or total
    print(
        f"PETS on Pendulum-v1: {total} real steps, ensemble {config.ensemble_size} x {config.hidden_sizes}, "
        f"CEM H={config.horizon} N={config.num_samples} elites={config.num_elites} "
        f"iters={config.iterations} particles={config.particles}"
    )
    rows = [run(s, config, total, eval_episodes, reward) for reward in args.rewards for s in range(seeds)]
    header = (
        f"{'reward':>7} {'seed':>4} {'steps to -300':>13} {'eval':>14} {'ms/step':>8} {'plan ms':>8} "
        f"{'mse':>6} {'reward mse':>10}  episodes"
    )
    print(header)
    for r in rows:
        reached = "not reached" if r["steps_to_target"] is None else str(r["steps_to_target"])
        print(
            f"{r['reward']:>7} {r['seed']:>4} {reached:>13} {r['eval_mean']:>8.1f}+-{r['eval_std']:<5.1f} "
            f"{r['ms_per_step']:>8.1f} {r['plan_ms_per_step']:>8.1f} {r['holdout_mse']:>6.3f} "
            f"{r['reward_mse']:>10.4f}  {r['episode_returns']}"
        )
    for reward in args.rewards:
        mine = [r for r in rows if r["reward"] == reward]
        hit = [r["steps_to_target"] for r in mine if r["steps_to_target"] is not None]
        print(
            f"{reward} reward: reached {TARGET:g} on {len(hit)} of {len(mine)} seeds"
            + (f", median {int(np.median(hit))} real steps" if hit else "")
            + f"; mean eval {np.mean([r['eval_mean'] for r in mine]):.1f}"
            + f"; mean wall time {np.mean([r['ms_per_step'] for r in mine]):.1f} ms per real step"
        )


if __name__ == "__main__":
    main()
