"""Apprenticeship learning (Abbeel & Ng 2004): hand-computed steps, the QP by duality, convergence."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest

import mbpg.envs  # noqa: F401  (registers the ids)
from imitation.apprenticeship import (
    Apprenticeship,
    ApprenticeshipConfig,
    ApprenticeshipError,
    FeatureRewardWrapper,
    InnerSolution,
    LearnerSolver,
    LQRSolver,
    TabularSolver,
    closest_mixture,
    lq_feature_expectations,
    max_margin_primal,
    max_margin_weights,
    monte_carlo_feature_expectations,
)
from imitation.demonstrations import collect_demonstrations
from mbpg import lq
from mbpg.envs import linear_quadratic_preset
from mbpg.envs.apprenticeship_gridworld import ApprenticeshipGridworldEnv
from planners.tabular import TabularModel, ValueIteration, feature_expectations

ENV_ID = "mbpg/ApprenticeshipGridworld-v0"


class ScriptedSolver:
    """Returns the given feature expectations in turn and records the weights it was asked for."""

    def __init__(self, mus, fail_at=None, raise_at=None):
        self.mus, self.calls, self.fail_at, self.raise_at = (
            [np.asarray(m, float) for m in mus],
            [],
            fail_at,
            raise_at,
        )

    def __call__(self, weights):
        i = len(self.calls)
        self.calls.append(np.array(weights))
        if i == self.raise_at:
            raise RuntimeError("solver exploded")
        if i == self.fail_at:
            return InnerSolution(f"pi{i}", self.mus[i], success=False, status="diverged (NaN)")
        return InnerSolution(f"pi{i}", self.mus[i])


def test_projection_steps_match_hand_computation():
    # mu_E = (1, 1), mu_0 = (0, 0): w_1 = (1, 1)/sqrt 2, t_1 = sqrt 2. mu_1 = (2, 0): alpha = 2/4,
    # mu_bar_1 = (1, 0), w_2 = (0, 1), t_2 = 1. mu_2 = (0, 2): step (-1, 2), alpha = 2/5,
    # mu_bar_2 = (0.6, 0.8), t_3 = |(0.4, 0.2)| = sqrt(0.2).
    solver = ScriptedSolver([(0, 0), (2, 0), (0, 2)])
    cfg = ApprenticeshipConfig(method="projection", epsilon=0.0, max_iterations=2)
    result = Apprenticeship(solver, cfg).fit([1.0, 1.0], initial_weights=[1.0, 0.0])
    np.testing.assert_allclose(solver.calls[0], [1.0, 0.0])
    np.testing.assert_allclose(solver.calls[1], np.array([1.0, 1.0]) / np.sqrt(2))
    np.testing.assert_allclose(solver.calls[2], [0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(result.margins[1:], [np.sqrt(2), 1.0])
    np.testing.assert_allclose(result.projection_distances, [np.sqrt(2), 1.0, np.sqrt(0.2)])
    assert result.final_margin == pytest.approx(np.sqrt(0.2))
    assert result.policies == ["pi0", "pi1", "pi2"] and result.clipped_steps == 0
    # The hull of (0,0), (2,0), (0,2) contains mu_E = (1, 1): the closest mixture reaches it.
    assert result.mixture_distance == pytest.approx(0.0, abs=1e-9)
    np.testing.assert_allclose(result.mixture_weights @ result.feature_expectations, [1.0, 1.0], atol=1e-9)
    assert result.converged == (result.mixture_distance <= 0.0)  # epsilon = 0: only an exact hit


def test_converged_exactly_when_the_returned_mixture_meets_the_tolerance():
    # The hand case above: after pi_2 projection's t = sqrt(0.2), but the mixture reaches mu_E. With
    # epsilon = 0.1 the run stops there, converged, although t > epsilon.
    cfg = ApprenticeshipConfig(method="projection", epsilon=0.1, max_iterations=10)
    solver = ScriptedSolver([(0, 0), (2, 0), (0, 2)])
    result = Apprenticeship(solver, cfg).fit([1.0, 1.0], initial_weights=[1.0, 0.0])
    assert result.iterations == 2 and len(solver.calls) == 3
    assert result.final_margin == pytest.approx(np.sqrt(0.2)) and result.final_margin > cfg.epsilon
    assert result.converged and result.mixture_distance <= cfg.epsilon
    assert result.status.startswith("converged: mixture distance")
    # Out of iterations: not converged, and the mixture indeed misses the tolerance.
    short = dataclasses.replace(cfg, max_iterations=1)
    result = Apprenticeship(ScriptedSolver([(0, 0), (2, 0)]), short).fit([1.0, 1.0], initial_weights=[1, 0])
    assert not result.converged and result.mixture_distance == pytest.approx(1.0)
    assert result.status.startswith("not converged: mixture distance 1 > epsilon=0.1")
    # Both methods, over seeds, on the gridworld: the flag and the returned mixture agree.
    env, model, expert, mu_E = small_world()
    for method in ("projection", "max_margin"):
        for epsilon in (1e-1, 1e-3):
            cfg = ApprenticeshipConfig(method=method, epsilon=epsilon, max_iterations=15, seed=1)
            result = Apprenticeship(TabularSolver(model, tolerance=1e-4), cfg).fit(mu_E)
            mixture = result.mixture_weights @ result.feature_expectations
            assert result.mixture_distance == pytest.approx(np.linalg.norm(mu_E - mixture), abs=1e-9)
            assert result.converged == (result.mixture_distance <= epsilon), (method, epsilon, result.status)


def test_max_margin_hand_case_and_duality_with_the_primal_qp():
    # Hull = the segment (0,0)-(2,0); mu_E = (1, 1): closest point (1, 0), so t = 1, w = (0, 1).
    w, t = max_margin_weights([[0.0, 0.0], [2.0, 0.0]], [1.0, 1.0])
    assert t == pytest.approx(1.0) and np.allclose(w, [0.0, 1.0], atol=1e-9)
    lam, d = closest_mixture([[0.0, 0.0], [2.0, 0.0]], [1.0, 1.0])
    np.testing.assert_allclose(lam, [0.5, 0.5], atol=1e-9)
    assert d == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    for nonnegative in (False, True):
        for _ in range(3):
            mus, target = rng.standard_normal((6, 4)), 3 * rng.standard_normal(4)
            w, t = max_margin_weights(mus, target, nonnegative=nonnegative)
            w_p, t_p, _ = max_margin_primal(mus, target, nonnegative=nonnegative)
            assert t == pytest.approx(t_p, abs=1e-6)
            assert np.min((target - mus) @ w) >= t - 1e-9 and np.linalg.norm(w) <= 1 + 1e-12
            if nonnegative:
                assert np.all(w >= 0)


def test_max_margin_run_on_scripted_solver():
    # mu_0 = (0, 0), mu_E = (1, 1): t_1 = sqrt 2 along (1, 1); after mu_1 = (2, 0) the QP gives
    # t_2 = 1, w_2 = (0, 1); mu_2 = (1, 1.5) puts mu_E in the hull, so t_3 = 0 stops the run.
    solver = ScriptedSolver([(0, 0), (2, 0), (1, 1.5)])
    cfg = ApprenticeshipConfig(method="max_margin", epsilon=1e-9, max_iterations=5)
    result = Apprenticeship(solver, cfg).fit([1.0, 1.0], initial_weights=[0.0, -1.0])
    np.testing.assert_allclose(result.margins[1:], [np.sqrt(2), 1.0])
    np.testing.assert_allclose(solver.calls[2], [0.0, 1.0], atol=1e-8)
    assert result.converged and result.iterations == 2 and result.final_margin == 0.0


def test_inner_solver_failure_stops_with_every_iterate():
    solver = ScriptedSolver([(0, 0), (2, 0), (0, 2)], fail_at=2)
    with pytest.raises(ApprenticeshipError, match="iteration 2: diverged") as info:
        Apprenticeship(solver, ApprenticeshipConfig(epsilon=0.0)).fit([1.0, 1.0], initial_weights=[1, 0])
    err = info.value
    assert err.iteration == 2 and err.status == "diverged (NaN)"
    np.testing.assert_allclose(err.weights, solver.calls[2])
    assert err.result.policies == ["pi0", "pi1"] and err.result.feature_expectations.shape == (2, 2)
    assert "failed at iteration 2" in err.result.status
    solver = ScriptedSolver([(0, 0), (2, 0)], raise_at=1)
    with pytest.raises(ApprenticeshipError, match="raised at iteration 1: RuntimeError") as info:
        Apprenticeship(solver).fit([1.0, 1.0])
    assert isinstance(info.value.__cause__, RuntimeError) and info.value.result.policies == ["pi0"]


def test_config_validation_names_the_field():
    for kwargs, field in (
        ({"method": "svm"}, "method"),
        ({"epsilon": -1.0}, "epsilon"),
        ({"max_iterations": 0}, "max_iterations"),
        ({"nonnegative_weights": True}, "nonnegative_weights"),
        ({"seed": 1.5}, "seed"),
    ):
        with pytest.raises(ValueError, match=field):
            ApprenticeshipConfig(**kwargs)
    with pytest.raises(ValueError, match="expert_feature_expectations"):
        Apprenticeship(ScriptedSolver([(0, 0)])).fit([np.nan, 1.0])


def small_world(**kwargs):
    env = ApprenticeshipGridworldEnv(size=16, macrocell=4, **kwargs)
    model = TabularModel.from_env(env)
    expert = ValueIteration(model, env.reward_table)
    return env, model, expert, feature_expectations(model, expert.policy)


def test_monte_carlo_feature_expectations_match_exact():
    env, model, expert, mu_exact = small_world(discount=0.9, horizon=80)
    demos = collect_demonstrations(expert, env, episodes=150, seed=0)
    mu_mc = monte_carlo_feature_expectations(demos, env.features, discount=0.9)
    # Per-episode discounted feature sums, for the standard error of the mean.
    t = np.arange(len(demos)) - np.repeat(demos.episode_starts, demos.episode_lengths)
    episode = np.repeat(np.arange(demos.num_episodes), demos.episode_lengths)
    per_episode = np.stack(
        [np.bincount(episode, weights=0.9**t * env.features[demos.observations, k]) for k in range(16)],
        axis=1,
    )
    se = per_episode.std(axis=0) / np.sqrt(demos.num_episodes)
    assert np.all(np.abs(mu_mc - mu_exact) <= 4.5 * se + 1e-3)
    assert mu_mc.sum() == pytest.approx((1 - 0.9**80) / 0.1)
    with pytest.raises(ValueError, match="features"):
        monte_carlo_feature_expectations(demos, env.features[:5], discount=0.9)


@pytest.mark.parametrize("method", ["projection", "max_margin"])
def test_small_gridworld_converges_to_the_expert(method):
    env, model, expert, mu_E = small_world()
    cfg = ApprenticeshipConfig(method=method, epsilon=1e-3, max_iterations=30, seed=0)
    result = Apprenticeship(TabularSolver(model, tolerance=1e-4), cfg).fit(mu_E)
    normalised = result.distances * (1 - env.discount)  # mu in [0, 1]^K, as the paper plots
    assert normalised[0] > 0.1 and normalised[-1] < 1e-3
    assert np.all(np.diff(result.distances) <= 1e-9)  # the hull only grows
    v_E = mu_E @ env.true_weights
    assert result.mixture_value(env.true_weights) >= v_E - 0.01 * abs(v_E)
    best = result.feature_expectations[result.best_index] @ env.true_weights
    assert best >= v_E - 0.01 * abs(v_E)
    again = Apprenticeship(TabularSolver(model, tolerance=1e-4), cfg).fit(mu_E)
    np.testing.assert_array_equal(again.feature_expectations, result.feature_expectations)


def test_learner_solver_trains_on_the_feature_reward_and_estimates_mu():
    import torch

    from mbpg.learners import GPOMDP, GPOMDPConfig
    from mbpg.policies import SoftmaxPolicy

    def make_env():
        return ApprenticeshipGridworldEnv(size=4, macrocell=2, discount=0.9, horizon=60)

    env = make_env()
    wrapped = FeatureRewardWrapper(make_env(), env.features, [0.0, 0.0, 0.0, 1.0])
    obs, _ = wrapped.reset(seed=0)
    _, reward, _, _, info = wrapped.step(0)
    assert reward == env.features[obs, 3] and "env_reward" in info
    made = []

    def make_learner():
        policy = SoftmaxPolicy(env.observation_space, env.action_space)
        made.append(policy)
        return GPOMDP(policy, GPOMDPConfig(batch_episodes=4, num_envs=1, discount=0.9, learning_rate=0.05))

    solver = LearnerSolver(make_learner, make_env, env.features, discount=0.9, total_steps=480, episodes=120)
    solution = solver(np.array([0.0, 0.0, 0.0, 1.0]))
    assert solution.success and solution.policy is made[0]
    # The Monte Carlo mu of the trained (stochastic) policy matches its exact mu.
    with torch.no_grad():
        probs = made[0].distribution(torch.arange(16)).probs.numpy().astype(np.float64)
    exact = feature_expectations(TabularModel.from_env(env), probs / probs.sum(axis=1, keepdims=True))
    demos = solver.last_demonstrations
    t = np.arange(len(demos)) - np.repeat(demos.episode_starts, demos.episode_lengths)
    episode = np.repeat(np.arange(demos.num_episodes), demos.episode_lengths)
    per_episode = np.stack(
        [np.bincount(episode, weights=0.9**t * env.features[demos.observations, k]) for k in range(4)], axis=1
    )
    se = per_episode.std(axis=0) / np.sqrt(demos.num_episodes)
    bias = 0.9**60 / 0.1  # the truncated tail, at most
    assert np.all(np.abs(solution.feature_expectations - exact) <= 4.5 * se + bias)
    assert solution.feature_expectations.sum() == pytest.approx((1 - 0.9**60) / 0.1)


def lq_problem():
    d = linear_quadratic_preset("cartpole")
    solver = LQRSolver(
        d["A"], d["B"], discount=d["discount"], init_mean=d["init_mean"], init_cov=d["init_cov"]
    )
    c = np.concatenate([np.diag(d["Q"]), np.diag(d["R"])])

    def cost(K):
        return lq.linear_policy_cost(
            d["A"], d["B"], d["Q"], d["R"], K, discount=d["discount"], init_cov=d["init_cov"]
        )

    return d, solver, c, cost


def test_lq_feature_expectations_give_the_exact_cost():
    d, solver, c, cost = lq_problem()
    K = lq.dlqr(d["A"], d["B"], d["Q"], d["R"], discount=d["discount"])[0]
    mu = lq_feature_expectations(d["A"], d["B"], K, discount=d["discount"], init_cov=d["init_cov"])
    assert -c @ mu == pytest.approx(cost(K), rel=1e-10)  # the true reward is c' phi
    with pytest.raises(ValueError, match="unstable"):
        lq_feature_expectations(
            d["A"], d["B"], np.zeros((1, 4)), discount=d["discount"], init_cov=d["init_cov"]
        )
    failed = solver(-np.ones(5))
    assert not failed.success and "no positive weight" in failed.status


@pytest.mark.parametrize("seed", [0, 1])
def test_lq_apprenticeship_recovers_a_controller_within_5_percent(seed):
    d, solver, c, cost = lq_problem()
    expert = solver(c / np.linalg.norm(c))
    J_E = cost(expert.policy.K)
    cfg = ApprenticeshipConfig(
        method="max_margin", nonnegative_weights=True, epsilon=1e-6, max_iterations=30, seed=seed
    )
    result = Apprenticeship(solver, cfg).fit(expert.feature_expectations)
    costs = np.array([cost(p.K) for p in result.policies])
    assert result.mixture_weights @ costs <= 1.05 * J_E  # the mixture (one policy per episode)
    assert costs[result.best_index] <= 1.05 * J_E  # and the single closest policy
    assert np.isclose(
        result.mixture_weights @ costs, -c @ (result.mixture_weights @ result.feature_expectations)
    )


@pytest.mark.slow
@pytest.mark.parametrize("reward_seed", [0, 1, 2])
def test_paper_gridworld_128(reward_seed):
    env = gym.make(ENV_ID, reward_seed=reward_seed).unwrapped
    model = TabularModel.from_env(env)
    expert = ValueIteration(model, env.reward_table)
    mu_E = feature_expectations(model, expert.policy)
    v_E = mu_E @ env.true_weights
    for method in ("projection", "max_margin"):
        cfg = dataclasses.replace(ApprenticeshipConfig(method=method, max_iterations=30), epsilon=0.0)
        result = Apprenticeship(TabularSolver(model, tolerance=1e-4), cfg).fit(mu_E)
        assert result.distances[-1] * (1 - env.discount) < 0.02
        assert result.mixture_value(env.true_weights) >= v_E - 0.02 * abs(v_E)
