"""Defaults that a user meets first are the settings that work (issue "Nothing silently wrong").

Each test runs an entry or a config as a user would, with nothing but its defaults (and the zoo's
per-task settings, :data:`mbpg.zoo.HYPERPARAMS`), and checks the result the defaults promise.
"""

from __future__ import annotations

import gymnasium as gym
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
