"""Speed: one vector step of CartPole-v1 through the library's EnvListVector, gymnasium's SyncVectorEnv
and gymnasium's native vector CartPole, for 1 to 16 environments.

Why :func:`mbpg.rollout.make_vector_env` steps up to four environments of an id whose native vector
env autoresets NEXT_STEP (gymnasium's classic control) in turn (:class:`mbpg.rollout.EnvListVector`)
and more by the native or a ``SyncVectorEnv``. Each row: microseconds per vector step (random
actions, autoreset included), the median of ``--repeats`` timings of ``--steps`` steps.

    .venv/bin/python bench/vector_env_step.py [--steps 3000] [--repeats 5]

A run on a shared 2-core machine (``--steps 1000 --repeats 3``), microseconds per vector step:

    envs  EnvListVector  SyncVectorEnv   native
       1           11.3           27.3     69.0
       2           26.9           39.6     68.4
       4           47.4           61.5     68.7
       8           91.7          191.0     85.7
      16          253.7          187.4     75.9

EnvListVector is fastest up to four environments, the native vector env from eight on. Timings of a
shared machine: compare the columns within one run.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np

from mbpg.rollout import EnvListVector


def time_vector(env: gym.vector.VectorEnv, steps: int, repeats: int) -> float:
    """Median microseconds per ``env.step`` of random actions over ``repeats`` runs of ``steps``."""
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    actions = rng.integers(0, 2, (steps, env.num_envs))
    timings = []
    for _ in range(repeats):
        start = time.perf_counter()
        for a in actions:
            env.step(a)
        timings.append((time.perf_counter() - start) / steps * 1e6)
    env.close()
    return statistics.median(timings)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    print(f"{'envs':>5} {'EnvListVector':>14} {'SyncVectorEnv':>14} {'native':>8}  (us per vector step)")
    steps, repeats = args.steps, args.repeats
    for n in (1, 2, 4, 8, 16):
        listed = time_vector(EnvListVector([gym.make("CartPole-v1") for _ in range(n)]), steps, repeats)
        sync = time_vector(gym.vector.SyncVectorEnv([lambda: gym.make("CartPole-v1")] * n), steps, repeats)
        native = time_vector(
            gym.make_vec("CartPole-v1", num_envs=n, vectorization_mode="vector_entry_point"), steps, repeats
        )
        print(f"{n:>5} {listed:>14.1f} {sync:>14.1f} {native:>8.1f}")


if __name__ == "__main__":
    main()
