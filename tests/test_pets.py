"""PETS: config and construction errors, the Pendulum reward, a tiny run, determinism, checkpoints."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from mbpg.learners.base import flat_parameters
from mbpg.learners.pets import PETS, PETSConfig, pendulum_observation_reward
from mbpg.models.pendulum import PendulumModel
from planners import CEM

TINY = PETSConfig(
    initial_steps=100,
    steps_per_fit=50,
    fit_epochs=3,
    ensemble_size=2,
    hidden_sizes=(16,),
    horizon=5,
    num_samples=20,
    num_elites=4,
    iterations=2,
    particles=2,
)


def make(config: PETSConfig = TINY, **kwargs) -> tuple[PETS, gym.Env]:
    env = gym.make("Pendulum-v1")
    options = dict(reward_fn=pendulum_observation_reward, planner=CEM, config=config)
    options.update(kwargs)
    return PETS(env.observation_space, env.action_space, **options), env


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("horizon", 0, "PETSConfig.horizon"),
        ("initial_steps", 1.5, "PETSConfig.initial_steps"),
        ("particles", -1, "PETSConfig.particles"),
        ("holdout_fraction", 1.0, "PETSConfig.holdout_fraction"),
        ("smoothing", 1.0, "PETSConfig.smoothing"),
        ("num_elites", 500, "PETSConfig.num_elites"),
        ("hidden_sizes", (), "PETSConfig.hidden_sizes"),
        ("model_learning_rate", float("inf"), "PETSConfig.model_learning_rate"),
    ],
)
def test_config_errors_name_the_field(field, value, match):
    with pytest.raises(ValueError, match=match):
        PETSConfig(**{field: value})


def test_construction_errors_name_the_argument():
    env = gym.make("Pendulum-v1")
    obs, act = env.observation_space, env.action_space
    with pytest.raises(TypeError, match="action_space"):
        PETS(obs, spaces.Discrete(3), reward_fn=pendulum_observation_reward, planner=CEM)
    with pytest.raises(TypeError, match="action_space"):
        PETS(obs, spaces.Box(-np.inf, np.inf, (1,)), reward_fn=pendulum_observation_reward, planner=CEM)
    with pytest.raises(TypeError, match="reward_fn"):
        PETS(obs, act, reward_fn=None, planner=CEM)
    with pytest.raises(TypeError, match="planner"):
        PETS(obs, act, reward_fn=pendulum_observation_reward, planner="CEM")
    with pytest.raises(TypeError, match="config"):
        PETS(obs, act, reward_fn=pendulum_observation_reward, planner=CEM, config={"horizon": 5})


def test_pendulum_observation_reward_equals_the_state_reward():
    model = PendulumModel()
    rng = np.random.default_rng(0)
    states = np.column_stack([rng.uniform(-10, 10, 50), rng.uniform(-8, 8, 50)])
    actions = rng.uniform(-3, 3, (50, 1))  # beyond the bounds too: both clip to +-2
    obs = model.observe(states)
    expected = model.reward(states, actions)
    np.testing.assert_allclose(pendulum_observation_reward(obs, actions), expected, rtol=0, atol=1e-12)
    torch_r = pendulum_observation_reward(torch.as_tensor(obs), torch.as_tensor(actions))
    np.testing.assert_allclose(torch_r.numpy(), expected, rtol=0, atol=1e-12)


def test_tiny_run_counts_real_steps_and_acts_inside_the_bounds():
    learner, env = make()
    obs0 = np.asarray([env.observation_space.sample() for _ in range(4)], dtype=np.float32)
    before = learner.policy.act(obs0)  # a Policy before any fit: uniform random actions
    assert before.shape == (4, 1) and np.all(np.abs(before) <= 2.0)
    result = learner.learn(env, total_steps=200, progress=False)
    assert result.total_steps == 200 == learner.total_steps
    assert [u.steps for u in result.updates] == [50, 100, 150, 200]
    assert len(learner.transitions) == 200
    assert result.updates[0].values["plan_time_per_step"] == 0.0  # the random steps plan nothing
    last = result.updates[-1].values
    assert last["plan_time_per_step"] > 0 and np.isfinite(last["model_holdout_mse"])
    assert bool(learner.model.fitted)
    # The real actions after the random phase are the planner's, inside the bounds.
    assert np.all(np.abs(learner.transitions.actions) <= 2.0)
    actions = learner.policy.act(obs0)
    assert actions.shape == (4, 1) and np.all(np.abs(actions) <= 2.0)
    plan = learner.planner.plan(obs0[0])
    assert plan.actions.shape == (TINY.horizon, 1) and np.all(np.abs(plan.actions) <= 2.0)


def test_reward_of_the_wrong_shape_is_refused():
    learner, env = make(reward_fn=lambda obs, action: np.zeros((len(obs), 1)))
    with pytest.raises(ValueError, match="reward_fn"):
        learner.learn(env, total_steps=150, progress=False)


def test_same_seed_same_run():
    config = dataclasses.replace(TINY, initial_steps=50, seed=3)
    runs = []
    for _ in range(2):
        learner, env = make(config)
        result = learner.learn(env, total_steps=100, progress=False)
        runs.append((learner, result))
    (a, ra), (b, rb) = runs
    assert torch.equal(flat_parameters(a.model), flat_parameters(b.model))
    np.testing.assert_array_equal(a.transitions.actions, b.transitions.actions)
    assert [u.values["model_holdout_mse"] for u in ra.updates] == [
        u.values["model_holdout_mse"] for u in rb.updates
    ]
    other, env = make(dataclasses.replace(config, seed=4))
    other.learn(env, total_steps=100, progress=False)
    assert not np.array_equal(other.transitions.actions, a.transitions.actions)


def test_checkpoint_round_trip(tmp_path):
    learner, env = make(dataclasses.replace(TINY, initial_steps=50))
    learner.learn(env, total_steps=100, progress=False)
    path = learner.save(tmp_path / "pets.pt")
    fresh, _ = make(dataclasses.replace(TINY, initial_steps=50))
    fresh.load(path)
    assert (fresh.iteration, fresh.total_steps, fresh.total_episodes) == (
        learner.iteration,
        learner.total_steps,
        learner.total_episodes,
    )
    assert torch.equal(flat_parameters(fresh.model), flat_parameters(learner.model))
    for name in ("states", "actions", "next_states", "rewards"):
        np.testing.assert_array_equal(getattr(fresh.transitions, name), getattr(learner.transitions, name))
    # The planner's and the model's generators come back too: the same next plans.
    learner.planner.reset()
    obs = np.array([1.0, 0.0, 0.5], dtype=np.float32)
    np.testing.assert_array_equal(fresh.policy.act(obs), learner.policy.act(obs))
    # Training continues from the checkpoint.
    result = fresh.learn(env, total_steps=50, progress=False)
    assert result.total_steps == 150 and len(fresh.transitions) == 150
