"""Closed-form least-squares behaviour cloning of linear experts (BCConfig(method="lstsq"))."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

import mbpg.envs  # noqa: F401  (registers the ids)
from imitation.bc import BCConfig, BehaviorCloning
from imitation.demonstrations import collect_demonstrations
from mbpg.policies import GaussianMLPPolicy, LinearFeedbackPolicy, LinearGaussianPolicy

LQ = "mbpg/LinearQuadratic-v0"
LSTSQ = BCConfig(method="lstsq")  # every transition: the default of the closed form


def expert_demos(preset: str, episodes: int, seed: int = 0):
    env = gym.make(LQ, preset=preset)
    K, _ = env.unwrapped.riccati()
    expert = LinearFeedbackPolicy(env.observation_space, env.action_space, feedback_gain=K)
    return env, K, collect_demonstrations(expert, env, episodes=episodes, seed=seed)


@pytest.mark.parametrize("preset", ["scalar", "cartpole"])
@pytest.mark.parametrize("kind", ["gaussian", "feedback"])
def test_lstsq_recovers_the_lqr_gain(preset, kind):
    env, K, demos = expert_demos(preset, episodes=3)
    if kind == "gaussian":
        policy = LinearGaussianPolicy(env.observation_space, env.action_space, std=0.3)
    else:
        policy = LinearFeedbackPolicy(env.observation_space, env.action_space)
    metrics = BehaviorCloning(policy, LSTSQ).fit(demos)
    W = policy.gain if kind == "gaussian" else -policy.feedback_gain
    np.testing.assert_allclose(W, -K, rtol=0, atol=1e-3)
    assert max(metrics.residual_rms) < 1e-8 and metrics.best_epoch == 0 and len(metrics.train_loss) == 1
    if kind == "gaussian":  # sigma is left as it was
        np.testing.assert_allclose(policy.log_std.exp().detach().numpy(), 0.3)


def test_lstsq_fits_on_every_transition_by_default_and_adam_holds_out_ten_percent():
    env, K, demos = expert_demos("scalar", episodes=2)
    policy = LinearFeedbackPolicy(env.observation_space, env.action_space)
    metrics = BehaviorCloning(policy, BCConfig(method="lstsq")).fit(demos)
    assert (metrics.num_train, metrics.num_validation, metrics.validation_loss) == (len(demos), 0, ())
    assert BCConfig(method="lstsq").held_out_fraction == 0.0 and BCConfig().held_out_fraction == 0.1
    adam = BehaviorCloning(policy, BCConfig(epochs=1)).fit(demos)
    assert adam.num_validation == round(0.1 * len(demos)) and len(adam.validation_loss) == 1
    held = BehaviorCloning(policy, BCConfig(method="lstsq", validation_fraction=0.2)).fit(demos)
    assert held.num_validation == round(0.2 * len(demos)) and len(held.validation_loss) == 1
    with pytest.raises(ValueError, match=r"BCConfig.validation_fraction: expected None .* got 1.0"):
        BCConfig(method="lstsq", validation_fraction=1.0)


def test_adam_does_not_recover_the_cartpole_gain_but_lstsq_does():
    """The reason for the closed form: Adam moves ~one learning rate per step and K is ~84 in size."""
    env, K, demos = expert_demos("cartpole", episodes=3)
    adam = LinearFeedbackPolicy(env.observation_space, env.action_space)
    BehaviorCloning(
        adam, BCConfig(learning_rate=0.05, epochs=20, batch_size=256, validation_fraction=0.0)
    ).fit(demos)
    exact = LinearFeedbackPolicy(env.observation_space, env.action_space)
    BehaviorCloning(exact, LSTSQ).fit(demos)
    assert np.abs(adam.feedback_gain - K).max() > 1.0
    assert np.abs(exact.feedback_gain - K).max() < 1e-6


def test_lstsq_with_bias_and_noise_matches_the_normal_equations():
    rng = np.random.default_rng(0)
    env, K, demos = expert_demos("cartpole", episodes=2)
    W_true, b_true = rng.normal(size=(1, 4)), np.array([0.7])
    # A noisy affine expert labelling the same states.
    noisy = demos.observations @ W_true.T + b_true + 0.01 * rng.normal(size=demos.actions.shape)
    data = dataclasses.replace(demos, actions=noisy)
    policy = LinearGaussianPolicy(env.observation_space, env.action_space, bias=True)
    ridge = 0.5
    metrics = BehaviorCloning(policy, BCConfig(method="lstsq", ridge=ridge, validation_fraction=0.2)).fit(
        data
    )
    # Reference: ridge normal equations on the training split (bias unpenalised), via the same split.
    perm = torch.randperm(len(data), generator=torch.Generator().manual_seed(0))
    train = perm[metrics.num_validation :].numpy()
    X = np.hstack([data.observations[train], np.ones((len(train), 1))])
    reg = ridge * np.diag([1, 1, 1, 1, 0.0])
    coef = np.linalg.solve(X.T @ X + reg, X.T @ noisy[train])
    np.testing.assert_allclose(policy.gain, coef[:4].T, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(policy.linear.bias.detach().numpy(), coef[4], rtol=1e-8, atol=1e-10)
    assert len(metrics.validation_loss) == 1 and 0.005 < metrics.residual_rms[0] < 0.02


def test_lstsq_refuses_what_it_cannot_fit():
    env, _, demos = expert_demos("cartpole", episodes=1)
    with pytest.raises(TypeError, match="lstsq.*GaussianMLPPolicy"):
        BehaviorCloning(GaussianMLPPolicy(env.observation_space, env.action_space), LSTSQ)
    with pytest.raises(ValueError, match="BCConfig.method"):
        BCConfig(method="sgd")
    with pytest.raises(ValueError, match="BCConfig.ridge"):
        BCConfig(ridge=0.1)  # adam has no ridge
    with pytest.raises(ValueError, match="BCConfig.ridge"):
        BCConfig(method="lstsq", ridge=-1.0)
    with pytest.raises(ValueError, match="BCConfig.entropy_coef"):
        BCConfig(method="lstsq", entropy_coef=0.1)
    one_state = demos.slice([0])
    one_state = dataclasses.replace(
        one_state,
        observations=one_state.observations[:3],
        actions=one_state.actions[:3],
        rewards=one_state.rewards[:3],
        episode_lengths=np.array([3]),
    )
    policy = LinearFeedbackPolicy(env.observation_space, env.action_space)
    with pytest.raises(ValueError, match="span 3 of the 4 directions"):
        BehaviorCloning(policy, LSTSQ).fit(one_state)
    np.testing.assert_array_equal(policy.feedback_gain, 0.0)  # untouched
    BehaviorCloning(policy, BCConfig(method="lstsq", ridge=1e-6)).fit(one_state)
    assert np.all(np.isfinite(policy.feedback_gain))
