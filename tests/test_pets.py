"""PETS: config and construction errors, the Pendulum reward, a tiny run, determinism, checkpoints,
the learned reward (a tiny run, the member's own reward in planning, checkpoints; slow: Pendulum-v1
solved with a learned reward as with the known one)."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from mbpg.learners.base import flat_parameters
from mbpg.learners.pets import PETS, PETSConfig, _LearnedRewardPlanningModel, pendulum_observation_reward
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
    with pytest.raises(TypeError, match="reward_fn: expected None .*or a function"):
        PETS(obs, act, reward_fn="pendulum", planner=CEM)
    with pytest.raises(
        TypeError, match=r"reward_fn: expected a function reward_fn\(obs.*next_obs.*three.*\(obs, action\)"
    ):
        PETS(obs, act, reward_fn=lambda obs, action: -(obs**2).sum(-1), planner=CEM)
    learned = PETS(obs, act, reward_fn=None, planner=CEM, config=TINY)
    assert learned.learned_reward and learned.model.predict_reward and not learned.model.predict_termination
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
    np.testing.assert_allclose(pendulum_observation_reward(obs, actions, obs), expected, rtol=0, atol=1e-12)
    torch_r = pendulum_observation_reward(
        torch.as_tensor(obs), torch.as_tensor(actions), torch.as_tensor(obs)
    )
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
    learner, env = make(reward_fn=lambda obs, action, next_obs: np.zeros((len(obs), 1)))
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


@pytest.mark.parametrize("reward", ["known", "learned"])
def test_checkpoint_round_trip(reward, tmp_path):
    reward_fn = pendulum_observation_reward if reward == "known" else None
    learner, env = make(dataclasses.replace(TINY, initial_steps=50), reward_fn=reward_fn)
    learner.learn(env, total_steps=100, progress=False)
    path = learner.save(tmp_path / "pets.pt")
    fresh, _ = make(dataclasses.replace(TINY, initial_steps=50), reward_fn=reward_fn)
    fresh.load(path)
    assert (fresh.iteration, fresh.total_steps, fresh.total_episodes) == (
        learner.iteration,
        learner.total_steps,
        learner.total_episodes,
    )
    assert torch.equal(flat_parameters(fresh.model), flat_parameters(learner.model))
    for name in ("states", "actions", "next_states", "rewards", "terminated"):
        np.testing.assert_array_equal(getattr(fresh.transitions, name), getattr(learner.transitions, name))
    # The planner's and the model's generators come back too: the same next plans.
    learner.planner.reset()
    obs = np.array([1.0, 0.0, 0.5], dtype=np.float32)
    np.testing.assert_array_equal(fresh.policy.act(obs), learner.policy.act(obs))
    # Training continues from the checkpoint.
    result = fresh.learn(env, total_steps=50, progress=False)
    assert result.total_steps == 150 and len(fresh.transitions) == 150


def test_the_learned_reward_tiny_run_and_the_members_own_rewards():
    learner, env = make(reward_fn=None)
    result = learner.learn(env, total_steps=300, progress=False)
    assert result.total_steps == 300 and learner.fit_count == 6  # a refit every 50 real steps
    last = result.updates[-1].values
    assert np.isfinite(last["model_reward_holdout_mse"]) and last["plan_time_per_step"] > 0
    assert np.all(np.abs(learner.transitions.actions) <= 2.0)
    # What the planner rolls out: each row's reward is the one its member predicted with its next state.
    planning = learner.planner.model
    assert isinstance(planning, _LearnedRewardPlanningModel)
    rng = np.random.default_rng(0)
    x, u = learner.transitions.states[:6], rng.uniform(-2, 2, (6, 1))
    members = np.array([0, 1, 0, 1, 0, 1])
    state = learner.model._sample_generator.get_state()
    nxt = planning.step_members(x, u, members)
    learner.model._sample_generator.set_state(state)
    expected_next, expected_reward, _ = learner.model.transition_members(x, u, members)
    np.testing.assert_array_equal(nxt, expected_next)
    np.testing.assert_array_equal(planning.reward(x, u, nxt), expected_reward)
    with pytest.raises(RuntimeError, match="PETS: the planner asked for the learned reward"):
        planning.reward(x, u, nxt + 1.0)


def pendulum_pets_run(seed: int, *, learned: bool, total_steps: int) -> list[float]:
    """The episode returns of PETS on Pendulum-v1 with bench/pets_pendulum.py's configuration."""
    config = PETSConfig(
        hidden_sizes=(64, 64),
        horizon=20,
        num_samples=100,
        num_elites=10,
        iterations=3,
        particles=5,
        seed=seed,
    )
    learner, env = make(config, reward_fn=None if learned else pendulum_observation_reward)
    result = learner.learn(env, total_steps=total_steps, progress=False)
    return [u.episode_return_mean for u in result.updates if np.isfinite(u.episode_return_mean)]


@pytest.mark.slow
def test_a_learned_reward_solves_pendulum_as_the_known_one_does():
    torch.set_num_threads(1)
    best = {}
    for learned in (False, True):
        # The best of the last three episodes (after 1,400 real steps), per seed.
        best[learned] = [
            max(pendulum_pets_run(seed, learned=learned, total_steps=1400)[-3:]) for seed in range(3)
        ]
    print("\nPETS Pendulum-v1 best of the last 3 episodes: known", best[False], "learned", best[True])
    assert sum(r >= -300 for r in best[True]) >= 2, best
    assert np.median(best[True]) >= np.median(best[False]) - 100, best
