"""Sample-efficiency targets of issue 5, measured over seeds: steps until the evaluation return
reaches a threshold, and the final evaluation return.

* PPO on CartPole-v1: 475 within 100k steps;  TRPO on CartPole-v1: 475 within 150k;
* TD3 and DDPG on Pendulum-v1: -250 within 20k;  PPO on InvertedPendulum-v5: 950 within 150k;
* the clip ablation: PPO on Pendulum-v1 at a fixed budget, clip 0.2 against no clipping.

Every learner uses the zoo's defaults except where a row says otherwise (Pendulum PPO uses the
RL-Zoo's Pendulum settings for both arms of the ablation). Evaluation: 10 deterministic episodes
every ``eval_every`` steps, on seeds the training never sees. Jobs run in a local process pool.

    .venv/bin/python bench/actor_critic_targets.py              # 3 seeds, every row
    .venv/bin/python bench/actor_critic_targets.py --quick      # 1 seed
    .venv/bin/python bench/actor_critic_targets.py --only td3   # rows whose name contains "td3"
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import multiprocessing
import statistics
import time
from dataclasses import dataclass

import gymnasium as gym


@dataclass(frozen=True)
class Task:
    name: str
    learner: str
    env_id: str
    budget: int
    threshold: float
    eval_every: int


def _make(task: Task, env: gym.Env, seed: int):  # noqa: ANN202
    from mbpg import zoo

    if task.learner.startswith("ppo-pendulum"):
        # RL-Zoo's Pendulum-v1 PPO settings; the ablation arm only removes the clip.
        return zoo.ppo(env, seed, clip_range=None if task.learner.endswith("noclip") else 0.2)
    return zoo.get(task.learner)(env, seed)


def run(task: Task, seed: int) -> dict:
    import torch

    import mbpg

    torch.set_num_threads(1)
    torch.manual_seed(seed)
    env = gym.make(task.env_id)
    learner = _make(task, env, seed)
    reached = None
    points = []
    next_eval = [task.eval_every]

    def callback(lr, metrics):  # noqa: ANN001, ANN202
        nonlocal reached
        if metrics.steps >= next_eval[0]:
            while next_eval[0] <= metrics.steps:
                next_eval[0] += task.eval_every
            ret = mbpg.evaluate(lr.policy, task.env_id, episodes=10, seed=10_000 + seed).mean
            points.append((metrics.steps, ret))
            if reached is None and ret >= task.threshold:
                reached = metrics.steps
        return None

    t0 = time.perf_counter()
    result = learner.learn(env, total_steps=task.budget, callback=callback, progress=False)
    wall = time.perf_counter() - t0
    final = mbpg.evaluate(learner.policy, task.env_id, episodes=20, seed=20_000 + seed).mean
    return {
        "task": task.name,
        "seed": seed,
        "reached": reached,
        "final": final,
        "wall": wall,
        "steps": result.total_steps,
        "points": points,
    }


TASKS = [
    Task("ppo cartpole", "ppo", "CartPole-v1", 100_000, 475.0, 4096),
    Task("trpo cartpole", "trpo", "CartPole-v1", 150_000, 475.0, 4096),
    Task("td3 pendulum", "td3", "Pendulum-v1", 20_000, -250.0, 2000),
    Task("ddpg pendulum", "ddpg", "Pendulum-v1", 20_000, -250.0, 2000),
    Task("ppo inverted-pendulum", "ppo", "InvertedPendulum-v5", 150_000, 950.0, 8192),
    Task("ppo-pendulum clip 0.2", "ppo-pendulum", "Pendulum-v1", 100_000, -250.0, 8192),
    Task("ppo-pendulum no clip", "ppo-pendulum-noclip", "Pendulum-v1", 100_000, -250.0, 8192),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--seeds", type=int, default=None)
    parser.add_argument("--only", default="")
    parser.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    seeds = range(args.seeds or (1 if args.quick else 3))
    tasks = [t for t in TASKS if args.only in t.name]
    jobs = [(t, s) for t in tasks for s in seeds]
    ctx = multiprocessing.get_context("spawn")
    results = []
    with cf.ProcessPoolExecutor(max_workers=args.workers, mp_context=ctx) as pool:
        for res in pool.map(run, *zip(*jobs, strict=True)):
            results.append(res)
            head = f"  done: {res['task']} seed {res['seed']}"
            tail = f"reached {res['reached']}, final {res['final']:.1f}, {res['wall']:.0f} s"
            print(f"{head}: {tail}", flush=True)
    print(
        f"\n{'task':24s} {'target':>8s} {'budget':>8s} {'reached':>8s} {'median steps':>13s} "
        f"{'final (median)':>15s} {'finals':>28s} {'s/run':>6s}"
    )
    for t in tasks:
        rows = [r for r in results if r["task"] == t.name]
        hits = [r["reached"] for r in rows if r["reached"] is not None]
        med = statistics.median(hits) if len(hits) * 2 > len(rows) else float("nan")
        finals = [round(r["final"], 1) for r in rows]
        wall = statistics.mean(r["wall"] for r in rows)
        print(
            f"{t.name:24s} {t.threshold:8.0f} {t.budget:8d} {len(hits):>4d}/{len(rows):<3d} {med:13.0f} "
            f"{statistics.median(finals):15.1f} {str(finals):>28s} {wall:6.0f}"
        )


if __name__ == "__main__":
    main()
