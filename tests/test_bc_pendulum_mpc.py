"""Issue 7: behaviour cloning of the Pendulum-v1 swing-up MPC into an MLP policy reaches a return within
10% of the MPC's, on the same start states (common random numbers), judged over 3 seeds.

The clone is a :class:`DeterministicMLPPolicy` (64-64, squared error). 40 demonstrations (8,000 steps)
are needed: from 20, one failed swing-up among the evaluation starts costs the clone 17% on seed 0.
Slow (about 40 s a seed on a quiet machine: the MPC costs 2-3 ms a step).
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from imitation import BCConfig, BehaviorCloning, collect_demonstrations
from mbpg.policies import DeterministicMLPPolicy
from mbpg.rollout import evaluate
from planners import pendulum_swing_up_mpc

DEMO_EPISODES = 40
EVAL_EPISODES = 20


def _clone(env: gym.Env, demos, seed: int) -> DeterministicMLPPolicy:
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        policy = DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(64, 64))
    BehaviorCloning(policy, BCConfig(epochs=300, patience=30, batch_size=256, seed=seed)).fit(demos)
    return policy


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bc_of_pendulum_mpc_reaches_within_ten_percent_of_the_mpc(seed):
    torch.set_num_threads(1)
    env = gym.make("Pendulum-v1")
    mpc = pendulum_swing_up_mpc(observation_space=env.observation_space, action_space=env.action_space)
    demos = collect_demonstrations(mpc, "Pendulum-v1", episodes=DEMO_EPISODES, seed=seed)
    eval_seed = 10_000 + seed  # starts the demonstrations never saw, the same for expert and clones
    expert = evaluate(mpc, "Pendulum-v1", episodes=EVAL_EPISODES, seed=eval_seed).mean
    cloned = evaluate(_clone(env, demos, seed), "Pendulum-v1", episodes=EVAL_EPISODES, seed=eval_seed).mean
    # Returns are negative: within 10% means cloned >= expert - 0.1 |expert|.
    assert np.isfinite(cloned) and cloned >= expert - 0.1 * abs(expert), (seed, cloned, expert)
