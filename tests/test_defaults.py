"""Defaults that a user meets first are the settings that work (issue "Nothing silently wrong").

Each test runs an entry or a config as a user would, with nothing but its defaults (and the zoo's
per-task settings, :data:`mbpg.zoo.HYPERPARAMS`), and checks the result the defaults promise.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np
import pytest

import mbpg  # noqa: F401  (registers the environments)
from mbpg import zoo
from mbpg.learners import PGPE, PGPEConfig
from mbpg.rollout import evaluate

CARTPOLE_TARGET = 475.0  # bench/episode_based_cartpole.py: mean of 20 evaluation episodes
CARTPOLE_BUDGET = 3000  # training episodes


def test_zoo_pgpe_takes_its_cartpole_settings_and_the_defaults_elsewhere():
    learner = zoo.ENTRIES["pgpe"](gym.make("CartPole-v1"), 3)
    assert isinstance(learner, PGPE)
    cfg = learner.config
    assert (cfg.learning_rate, cfg.num_samples, cfg.reward_normalization, cfg.seed) == (1.0, 5, "max", 3)
    assert zoo.ENTRIES["pgpe"](gym.make("CartPole-v1"), 0, num_samples=7).config.num_samples == 7
    other = zoo.ENTRIES["pgpe"](gym.make("mbpg/LinearQuadratic-v0"), 0).config
    assert other == PGPEConfig(seed=0)


def _episodes_to_solve_cartpole(learner, seed: int) -> int | None:
    solved: list[int] = []

    def check(learner, metrics):
        ev = evaluate(learner.policy, "CartPole-v1", episodes=20, seed=10_000 * seed + metrics.iteration)
        if ev.mean >= CARTPOLE_TARGET:
            solved.append(metrics.episodes)
            return False
        return metrics.episodes < CARTPOLE_BUDGET

    learner.learn("CartPole-v1", total_steps=10**8, callback=check, progress=False)
    return solved[0] if solved else None


@pytest.mark.slow
def test_zoo_pgpe_solves_cartpole_on_three_seeds():
    # Measured: training episodes 240, 80, 130 on seeds 0-2 (10 of seeds 0-9 within 3000); with
    # PGPEConfig's defaults only seed 1 solves (seeds 0 and 2 reach 366 and 283 in 3000 episodes).
    for seed in range(3):
        learner = zoo.ENTRIES["pgpe"](gym.make("CartPole-v1"), seed)
        episodes = _episodes_to_solve_cartpole(learner, seed)
        assert episodes is not None, (
            f"zoo 'pgpe' seed {seed}: CartPole-v1 not solved in {CARTPOLE_BUDGET} episodes"
        )


# -- MaxEnt IRL: a discounted gridworld and a few short demonstrations --------------------------------


def _gridworld_and_few_demonstrations(episodes: int = 3, steps: int = 10):
    """Abbeel & Ng's gridworld at 4x4 (2x2 macrocells, discount 0.9) and ``episodes`` demonstrations
    of ``steps`` steps of its optimal policy: far fewer than pin ``mu_E`` down, so that without
    ``l2`` the MaxEnt objective has no maximiser."""
    from imitation.maxent_irl import TabularMDP
    from planners.tabular import TabularModel, ValueIteration

    env = gym.make("mbpg/ApprenticeshipGridworld-v0", size=4, macrocell=2, discount=0.9).unwrapped
    mdp = TabularMDP(env.transitions, env.features, env.start_distribution, discount=env.discount)
    expert = ValueIteration(TabularModel.from_env(env), env.reward_table).policy
    P = mdp._P2.toarray() if hasattr(mdp._P2, "toarray") else np.asarray(mdp._P2)
    rng = np.random.default_rng(0)
    trajectories = []
    for _ in range(episodes):
        s, states = rng.choice(mdp.num_states, p=mdp.start), []
        for _ in range(steps):
            states.append(s)
            s = rng.choice(mdp.num_states, p=P[s * mdp.num_actions + int(expert[s])])
        trajectories.append(np.array(states))
    return mdp, trajectories


def test_maxent_irl_defaults_converge_on_a_few_short_gridworld_demonstrations():
    # Measured: 23 L-BFGS iterations, max |theta| 452, 0.4 s. With l2 = 0 (the old default) and the
    # old truncated mu_E, an 8x8 gridworld with 5 demonstrations of 20 steps drove |theta| to 1.4e15.
    from imitation.maxent_irl import MaxEntIRL, MaxEntIRLConfig

    mdp, trajectories = _gridworld_and_few_demonstrations()
    start = time.perf_counter()
    result = MaxEntIRL(mdp).fit(trajectories)
    assert time.perf_counter() - start < 60  # seconds when measured; a hang is what this catches
    assert result.converged and np.all(np.isfinite(result.theta))
    assert np.abs(result.theta).max() < MaxEntIRLConfig().max_reward
    # The regularised stationarity condition, mu_E - E_theta[f] = l2 theta.
    np.testing.assert_allclose(
        result.expert_feature_expectations - result.feature_expectations, 1e-3 * result.theta, atol=1e-5
    )


def test_maxent_irl_without_l2_on_the_same_demonstrations_stops_with_a_clear_error():
    from imitation.maxent_irl import MaxEntIRL, MaxEntIRLConfig, MaxEntIRLDivergenceError

    mdp, trajectories = _gridworld_and_few_demonstrations()
    start = time.perf_counter()
    with pytest.raises(
        MaxEntIRLDivergenceError, match=r"diverges .* > max_reward=1e\+06.*set MaxEntIRLConfig.l2 > 0"
    ) as info:
        MaxEntIRL(mdp, MaxEntIRLConfig(l2=0.0)).fit(trajectories)
    assert time.perf_counter() - start < 60
    err = info.value
    assert err.evaluations < 50 and err.log_likelihood > 0  # an objective that must be <= 0 for a policy's mu
    assert np.abs(mdp.features @ err.theta).max() > 1e6
