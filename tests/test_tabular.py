"""Tabular dynamic programming and Abbeel & Ng's gridworld: hand-solved MDPs, exact vs sampled."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse
from gymnasium.utils.env_checker import check_env

import mbpg.envs  # noqa: F401  (registers the ids)
from mbpg.envs.apprenticeship_gridworld import ApprenticeshipGridworldEnv, sparse_true_weights
from mbpg.interfaces import Planner
from planners.tabular import (
    TabularModel,
    ValueIteration,
    discounted_occupancy,
    feature_expectations,
    policy_evaluation,
    sample_trajectories,
    value_iteration,
)

ENV_ID = "mbpg/ApprenticeshipGridworld-v0"


def two_state_model(discount: float = 0.9) -> TabularModel:
    """States 0, 1; action 0 stays, action 1 switches (deterministic)."""
    P = np.zeros((2, 2, 2))
    P[0, 0, 0] = P[0, 1, 1] = P[1, 0, 1] = P[1, 1, 0] = 1.0
    return TabularModel.create(P, [1.0, 0.0], discount, features=np.eye(2))


def test_value_iteration_hand_solved_two_states():
    # r = (0, 1) per state, gamma 0.9: stay in 1 forever, V(1) = 1 / 0.1 = 10; from 0 switch,
    # V(0) = 0 + 0.9 * 10 = 9; Q(0, stay) = 0.9 * 9 = 8.1, Q(1, switch) = 1 + 0.9 * 9 = 9.1.
    result = value_iteration(two_state_model(), [0.0, 1.0], tolerance=1e-10)
    assert result.converged and "converged" in result.status
    np.testing.assert_allclose(result.values, [9.0, 10.0], atol=1e-9)
    np.testing.assert_allclose(result.q_values, [[8.1, 9.0], [10.0, 9.1]], atol=1e-9)
    np.testing.assert_array_equal(result.policy, [1, 0])


def test_value_iteration_state_action_reward_three_states():
    # A chain 0 -> 1 -> 2 (action 1 advances, action 0 stays; 2 is absorbing for both), a reward
    # of 5 for advancing out of 1 and -1 per step of staying in 0: with gamma 0.5,
    # V(2) = 0, V(1) = max(0 + 0.5 V(1), 5 + 0) = 5, V(0) = max(-1 + 0.5 V(0), 0 + 0.5 * 5) = 2.5.
    P = np.zeros((3, 2, 3))
    P[0, 0, 0] = P[0, 1, 1] = P[1, 0, 1] = P[1, 1, 2] = P[2, :, 2] = 1.0
    model = TabularModel.create(scipy.sparse.csr_matrix(P.reshape(6, 3)), [1, 0, 0], 0.5)
    reward = np.array([[-1.0, 0.0], [0.0, 5.0], [0.0, 0.0]])
    result = value_iteration(model, reward, tolerance=1e-12)
    np.testing.assert_allclose(result.values, [2.5, 5.0, 0.0], atol=1e-10)
    np.testing.assert_array_equal(result.policy[:2], [1, 1])
    # The exact evaluation of the greedy policy is V*, and of "always stay" -2, 0, 0.
    np.testing.assert_allclose(policy_evaluation(model, reward, result.policy), [2.5, 5.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(policy_evaluation(model, reward, np.zeros(3, dtype=int)), [-2.0, 0.0, 0.0])


def test_value_iteration_reports_non_convergence():
    env = ApprenticeshipGridworldEnv(size=8, macrocell=4)
    result = value_iteration(TabularModel.from_env(env), env.reward_table, tolerance=1e-12, max_iterations=3)
    assert not result.converged and result.iterations == 3
    assert "not converged" in result.status and "max_iterations=3" in result.status


def test_exact_feature_expectations_and_occupancy():
    model = two_state_model(0.9)
    # From state 0, "switch then stay": phi(s_0) = e_0, then e_1 forever: mu = (1, 0.9 / 0.1).
    np.testing.assert_allclose(feature_expectations(model, np.array([1, 0])), [1.0, 9.0])
    # Stochastic policy, switch with probability 1/2 everywhere: the chain is i.i.d. uniform after t=0,
    # mu = (1 + 0.5 * 9, 0.5 * 9).
    np.testing.assert_allclose(feature_expectations(model, np.full((2, 2), 0.5)), [5.5, 4.5])
    assert discounted_occupancy(model, np.full((2, 2), 0.5)).sum() == pytest.approx(10.0)


def test_dense_and_sparse_transitions_agree_and_invalid_input_raises():
    env = ApprenticeshipGridworldEnv(size=4, macrocell=2)
    sparse_model = TabularModel.from_env(env)
    dense = env.transitions.toarray().reshape(16, 4, 16)
    dense_model = TabularModel.create(dense, env.start_distribution, env.discount, features=env.features)
    a = value_iteration(sparse_model, env.reward_table)
    b = value_iteration(dense_model, env.reward_table)
    np.testing.assert_allclose(a.values, b.values)
    with pytest.raises(ValueError, match="transitions: row .* sums to 0.5"):
        TabularModel.create(dense * 0.5, env.start_distribution, env.discount)
    with pytest.raises(ValueError, match="discount"):
        TabularModel.create(dense, env.start_distribution, 1.0)
    with pytest.raises(ValueError, match="reward"):
        value_iteration(sparse_model, np.zeros(3))
    with pytest.raises(ValueError, match="policy"):
        feature_expectations(sparse_model, np.full(16, 7))


def test_value_iteration_planner_is_a_greedy_policy():
    env = gym.make(ENV_ID, size=8, macrocell=4)
    planner = ValueIteration(env, env.unwrapped.reward_table)
    assert planner.result.converged and isinstance(planner, Planner)
    assert planner.act(5) == planner.policy[5]
    np.testing.assert_array_equal(planner.act(np.array([0, 5, 63])), planner.policy[[0, 5, 63]])
    plan = planner.plan(5)
    assert plan.success and plan.actions[0] == planner.policy[5]
    assert plan.cost == pytest.approx(-planner.values[5])
    with pytest.raises(ValueError, match="obs"):
        planner.act(64)
    # Optimal beats every one of a few random deterministic policies, state by state.
    model, rng = planner.model, np.random.default_rng(0)
    for _ in range(3):
        other = policy_evaluation(model, env.unwrapped.reward_table, rng.integers(0, 4, 64))
        assert np.all(planner.values >= other - 1e-5)


def test_sampled_trajectories_match_exact_feature_expectations():
    env = ApprenticeshipGridworldEnv(size=8, macrocell=4, discount=0.9)
    model = TabularModel.from_env(env)
    rng = np.random.default_rng(0)
    policy = rng.dirichlet(np.ones(4), size=64)  # stochastic, to exercise action sampling too
    states, actions = sample_trajectories(model, policy, episodes=3000, horizon=120, rng=rng)
    per_episode = np.einsum("t,etk->ek", 0.9 ** np.arange(120), env.features[states])
    se = per_episode.std(axis=0) / np.sqrt(3000)
    exact = feature_expectations(model, policy)
    assert np.all(np.abs(per_episode.mean(axis=0) - exact) <= 4.5 * se + 1e-4)
    # Actions follow the policy: in the start states (uniform), frequencies near the mean row.
    counts = np.bincount(actions[:, 0], minlength=4) / 3000
    assert np.allclose(counts, policy.mean(axis=0), atol=0.04)
    again = sample_trajectories(model, policy, episodes=3000, horizon=120, rng=np.random.default_rng(0))
    np.testing.assert_array_equal(
        again[0],
        sample_trajectories(model, policy, episodes=3000, horizon=120, rng=np.random.default_rng(0))[0],
    )


# -- the environment ------------------------------------------------------------------------------


def test_gridworld_check_env_and_registration():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(gym.make(ENV_ID, size=16, macrocell=4).unwrapped)
        check_env(gym.make(ENV_ID, size=16, macrocell=4))
    env = gym.make(ENV_ID).unwrapped  # the paper's size
    assert (env.num_states, env.num_features, env.discount) == (128 * 128, 64, 0.99)
    assert env.transitions.shape == (4 * 128 * 128, 128 * 128)


def test_gridworld_model_slip_probabilities():
    env = ApprenticeshipGridworldEnv(size=16, macrocell=4)
    P = env.transitions
    s = 5 * 16 + 5  # interior: intended move 0.7 + 0.3 / 4, each other 0.3 / 4
    east = P[s * 4 + 1].toarray().ravel()
    assert east[s + 1] == pytest.approx(0.775)
    for other in (s - 16, s + 16, s - 1):
        assert east[other] == pytest.approx(0.075)
    # The top-left corner: north and west stay put, so "north" stays with 0.775 + 0.075.
    north = P[0 * 4 + 0].toarray().ravel()
    assert north[0] == pytest.approx(0.85) and north[1] == pytest.approx(0.075)


def test_gridworld_steps_follow_the_model():
    env = ApprenticeshipGridworldEnv(size=8, macrocell=4)
    env.reset(seed=3)
    s, counts, n = 3 * 8 + 3, np.zeros(64), 4000
    for _ in range(n):
        env._state = s
        nxt, reward, terminated, truncated, info = env.step(2)  # south
        counts[nxt] += 1
    expected = env.transitions[s * 4 + 2].toarray().ravel()
    se = np.sqrt(expected * (1 - expected) / n)
    assert np.all(np.abs(counts / n - expected) <= 4 * se + 1e-12)
    assert reward == pytest.approx(env.reward_table[s]) and not terminated


def test_gridworld_features_and_sparse_weights():
    env = ApprenticeshipGridworldEnv(size=16, macrocell=4)
    assert env.features.shape == (256, 16) and np.all(env.features.sum(axis=1) == 1.0)
    assert env.features[0, 0] == 1.0 and env.features[4, 1] == 1.0 and env.features[4 * 16, 4] == 1.0
    assert env.true_weights.sum() == pytest.approx(1.0) and np.all(env.true_weights >= 0)
    w = sparse_true_weights(10_000, sparsity=0.9, rng=np.random.default_rng(0))
    assert 0.08 < np.mean(w > 0) < 0.12
    same = ApprenticeshipGridworldEnv(size=16, macrocell=4)
    np.testing.assert_array_equal(env.true_weights, same.true_weights)
    other = ApprenticeshipGridworldEnv(size=16, macrocell=4, reward_seed=1)
    assert not np.array_equal(env.true_weights, other.true_weights)
    with pytest.raises(ValueError, match="macrocell"):
        ApprenticeshipGridworldEnv(size=16, macrocell=5)
    with pytest.raises(ValueError, match="true_weights"):
        ApprenticeshipGridworldEnv(size=16, macrocell=4, true_weights=np.ones(3))
