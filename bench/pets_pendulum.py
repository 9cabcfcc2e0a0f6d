"""PETS on Pendulum-v1: real steps to reach -300 within 10 episodes (2,000 real steps).

One random episode (200 steps), then a refit of the ensemble after every episode and CEM with
trajectory sampling on it. "Steps to -300" is the number of real steps at the end of the first
episode whose return (the planner acting in the real environment, as PETS reports) is -300 or
better; a final evaluation of the planner over a few fresh episodes confirms it. Wall time per
real step counts everything (planning, fitting, the environment).

    .venv/bin/python bench/pets_pendulum.py            # 3 seeds, 2,000 real steps each
    .venv/bin/python bench/pets_pendulum.py --quick    # 1 seed, 1,000 real steps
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


def run(seed: int, config: PETSConfig, total_steps: int, eval_episodes: int) -> dict[str, float]:
    env = gym.make("Pendulum-v1")
    learner = PETS(
        env.observation_space,
        env.action_space,
        reward_fn=pendulum_observation_reward,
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
        "seed": seed,
        "steps_to_target": reached,
        "episode_returns": returns,
        "eval_mean": ev.mean,
        "eval_std": ev.std,
        "real_steps": result.total_steps,
        "ms_per_step": 1000 * wall / result.total_steps,
        "plan_ms_per_step": 1000 * last["plan_time_per_step"],
        "holdout_mse": last["model_holdout_mse"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--quick", action="store_true", help="1 seed, 1,000 real steps, 2 evaluation episodes"
    )
    parser.add_argument("--seeds", type=int, default=None, help="number of seeds (default 3, quick 1)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    # A smaller network and planner than the paper's (2 x 200 hidden, H=30, N=400, 5 iterations,
    # 20 particles) keep a real step near 40 ms on 2 cores and reached -300 on 3 of 3 seeds.
    config = PETSConfig(
        hidden_sizes=(64, 64), horizon=20, num_samples=100, num_elites=10, iterations=3, particles=5
    )
    total, seeds, eval_episodes = (1000, 1, 2) if args.quick else (2000, 3, 3)
    seeds = args.seeds or seeds
    print(
        f"PETS on Pendulum-v1: {total} real steps, ensemble {config.ensemble_size} x {config.hidden_sizes}, "
        f"CEM H={config.horizon} N={config.num_samples} elites={config.num_elites} "
        f"iters={config.iterations} particles={config.particles}"
    )
    rows = [run(s, config, total, eval_episodes) for s in range(seeds)]
    header = (
        f"{'seed':>4} {'steps to -300':>13} {'eval':>14} {'ms/step':>8} {'plan ms':>8} {'mse':>6}  episodes"
    )
    print(header)
    for r in rows:
        reached = "not reached" if r["steps_to_target"] is None else str(r["steps_to_target"])
        print(
            f"{r['seed']:>4} {reached:>13} {r['eval_mean']:>8.1f}+-{r['eval_std']:<5.1f} "
            f"{r['ms_per_step']:>8.1f} {r['plan_ms_per_step']:>8.1f} {r['holdout_mse']:>6.3f}  "
            f"{r['episode_returns']}"
        )
    hit = [r["steps_to_target"] for r in rows if r["steps_to_target"] is not None]
    print(
        f"reached {TARGET:g} on {len(hit)} of {len(rows)} seeds"
        + (f", median {int(np.median(hit))} real steps" if hit else "")
        + f"; mean wall time {np.mean([r['ms_per_step'] for r in rows]):.1f} ms per real step"
    )


if __name__ == "__main__":
    main()
