"""Known dynamics models and ModelEnv: env agreement, Jacobians, torch and casadi paths."""

from __future__ import annotations

import warnings

import casadi
import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import mbpg.envs  # noqa: F401  (registers the ids)
from mbpg.envs import LinearQuadraticEnv, NACCartPoleEnv
from mbpg.interfaces import DynamicsModel, capabilities
from mbpg.models import CartPoleModel, LinearModel, ModelEnv

RNG = np.random.default_rng(0)
STATES = np.column_stack(
    [RNG.uniform(-1, 1, 16), RNG.uniform(-2, 2, 16), RNG.uniform(-0.6, 0.6, 16), RNG.uniform(-3, 3, 16)]
)
ACTIONS = RNG.uniform(-20, 20, (16, 1))


def test_models_meet_the_protocol():
    for model in (CartPoleModel(), LinearModel(np.eye(2), np.ones((2, 1)), Q=np.eye(2), R=[[1.0]])):
        assert isinstance(model, DynamicsModel)
        assert capabilities(model) >= {
            "reward",
            "linearize",
            "casadi_step",
            "torch_step",
            "observe",
            "state_from_obs",
        }
    assert "reward" not in capabilities(LinearModel(np.eye(2), np.ones((2, 1))))


def test_cartpole_model_reproduces_the_env():
    env = gym.make("mbpg/NACCartPole-v0").unwrapped
    model = CartPoleModel()
    obs, _ = env.reset(seed=3)
    rng = np.random.default_rng(3)
    for _ in range(200):
        action = rng.uniform(-5, 5, size=1)
        predicted = model.step(obs, action)
        predicted_reward = model.reward(obs, action)
        obs, reward, terminated, truncated, _ = env.step(action)
        np.testing.assert_allclose(predicted, obs, rtol=0, atol=1e-12)
        if not terminated:
            assert predicted_reward == pytest.approx(reward, abs=1e-12)
        if terminated or truncated:
            obs, _ = env.reset()


def test_cartpole_step_known_answer_away_from_rest():
    # theta = pi/2 (horizontal pole), theta_dot = 0, F = 0: sin = 1, cos ~ 0, so
    # x_ddot = 0 / (m_c + m) = 0 and theta_ddot = g / l.
    model = CartPoleModel()
    nxt = model.step(np.array([0.0, 0.0, np.pi / 2, 0.0]), np.array([0.0]))
    np.testing.assert_allclose(nxt, [0.0, 0.0, np.pi / 2, 9.81 / 0.75 / 60], atol=1e-15)


def test_cartpole_batched_equals_unbatched():
    model = CartPoleModel()
    batched = model.step(STATES, ACTIONS)
    assert batched.shape == (16, 4)
    for i in range(16):
        np.testing.assert_array_equal(batched[i], model.step(STATES[i], ACTIONS[i]))
    assert model.reward(STATES, ACTIONS).shape == (16,)


def test_cartpole_linearize_matches_central_differences():
    model = CartPoleModel()
    A, B = model.linearize(STATES, ACTIONS)
    assert A.shape == (16, 4, 4) and B.shape == (16, 4, 1)
    h = 1e-6
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        fd = (model.step(STATES + e, ACTIONS) - model.step(STATES - e, ACTIONS)) / (2 * h)
        np.testing.assert_allclose(A[:, :, j], fd, rtol=0, atol=1e-7)
    fd = (model.step(STATES, ACTIONS + h) - model.step(STATES, ACTIONS - h)) / (2 * h)
    np.testing.assert_allclose(B[:, :, 0], fd, rtol=0, atol=1e-7)


def test_lq_cartpole_preset_is_the_linearization_at_upright():
    model = CartPoleModel()
    A, B = model.linearize(np.zeros(4), np.zeros(1))
    lq_env = gym.make("mbpg/LinearQuadratic-v0", preset="cartpole").unwrapped
    np.testing.assert_allclose(lq_env.problem.A, A, rtol=0, atol=1e-12)
    np.testing.assert_allclose(lq_env.problem.B, B, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(lq_env.problem.Q, model.Q)
    np.testing.assert_array_equal(lq_env.problem.R, model.R)
    # Near upright the nonlinear step and the linear model agree to second order.
    s, u = np.array([0.01, -0.02, 0.01, 0.02]), np.array([0.1])
    linear = lq_env.model.step(s, u)
    assert np.max(np.abs(model.step(s, u) - linear)) < 1e-5


def test_cartpole_torch_step_equals_numpy_and_is_differentiable():
    model = CartPoleModel()
    x = torch.tensor(STATES, dtype=torch.float64, requires_grad=True)
    u = torch.tensor(ACTIONS, dtype=torch.float64, requires_grad=True)
    out = model.torch_step(x, u)
    assert isinstance(out, torch.Tensor) and out.dtype == torch.float64
    np.testing.assert_allclose(out.detach().numpy(), model.step(STATES, ACTIONS), atol=1e-12)
    # Autograd Jacobian of one sample equals the analytic linearisation.
    jac_x, jac_u = torch.autograd.functional.jacobian(model.torch_step, (x[0].detach(), u[0].detach()))
    A, B = model.linearize(STATES[0], ACTIONS[0])
    np.testing.assert_allclose(jac_x.numpy(), A, atol=1e-12)
    np.testing.assert_allclose(jac_u.numpy(), B, atol=1e-12)
    model.reward(x, u).sum().backward()
    assert x.grad is not None and torch.isfinite(x.grad).all()


@pytest.mark.parametrize("symbol", [casadi.SX, casadi.MX])
def test_cartpole_casadi_step_equals_numpy(symbol):
    model = CartPoleModel()
    x, u = symbol.sym("x", 4), symbol.sym("u", 1)
    f = casadi.Function("f", [x, u], [model.casadi_step(x, u)])
    for i in range(4):
        value = np.asarray(f(STATES[i], ACTIONS[i])).reshape(-1)
        np.testing.assert_allclose(value, model.step(STATES[i], ACTIONS[i]), atol=1e-12)


def test_linear_model_known_answers_all_paths():
    A, B = np.array([[1.0, 0.5], [0.0, 2.0]]), np.array([[0.0], [1.0]])
    model = LinearModel(A, B, Q=np.diag([1.0, 2.0]), R=[[3.0]])
    x, u = np.array([1.0, 2.0]), np.array([-1.0])
    np.testing.assert_array_equal(model.step(x, u), [2.0, 3.0])
    assert model.reward(x, u) == -(1.0 + 8.0 + 3.0)
    np.testing.assert_array_equal(model.step(np.stack([x, x]), np.stack([u, u])), [[2, 3], [2, 3]])
    t = model.torch_step(torch.tensor(x, requires_grad=True), torch.tensor(u))
    np.testing.assert_array_equal(t.detach().numpy(), [2.0, 3.0])
    xs, us = casadi.SX.sym("x", 2), casadi.SX.sym("u", 1)
    f = casadi.Function("f", [xs, us], [model.casadi_step(xs, us)])
    np.testing.assert_allclose(np.asarray(f(x, u)).reshape(-1), [2.0, 3.0])
    A_lin, B_lin = model.linearize(x, u)
    np.testing.assert_array_equal(A_lin, A)
    np.testing.assert_array_equal(B_lin, B)
    assert model.observe(x) is x and model.state_from_obs(x) is x


def test_model_shape_errors_name_the_argument():
    model = CartPoleModel()
    with pytest.raises(ValueError, match="^state"):
        model.step(np.zeros(3), np.zeros(1))
    with pytest.raises(ValueError, match="^action"):
        model.step(np.zeros((2, 4)), np.zeros((3, 1)))
    with pytest.raises(TypeError, match="state, action"):
        model.step(torch.zeros(4), np.zeros(1))
    with pytest.raises(ValueError, match="^pole_length"):
        CartPoleModel(pole_length=-1.0)
    with pytest.raises(ValueError, match="^Q, R"):
        LinearModel(np.eye(2), np.ones((2, 1)), Q=np.eye(2))


def _quiet_check_env(env):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        check_env(env)


def test_model_env_reproduces_the_lq_env():
    kwargs = dict(preset="scalar", noise_std=0.0)
    lq_env = LinearQuadraticEnv(**kwargs)
    model_env = ModelEnv(
        lq_env.model,
        init_mean=lq_env.problem.init_mean,
        init_cov=lq_env.problem.init_cov,
        horizon=lq_env.horizon,
    )
    _quiet_check_env(model_env)
    obs_a, _ = lq_env.reset(seed=4)
    obs_b, info = model_env.reset(seed=4)
    np.testing.assert_allclose(obs_a, obs_b, atol=1e-15)
    for t in range(lq_env.horizon):
        action = np.array([np.sin(t)])
        obs_a, rew_a, _, trunc_a, _ = lq_env.step(action)
        obs_b, rew_b, _, trunc_b, info = model_env.step(action)
        np.testing.assert_allclose(obs_a, obs_b, atol=1e-12)
        assert rew_a == pytest.approx(rew_b, abs=1e-12) and trunc_a == trunc_b
    assert trunc_b and np.array_equal(info["state"], obs_b)


def test_model_env_with_noise_and_termination():
    model = CartPoleModel()
    env = ModelEnv(
        model,
        init_cov=0.01 * np.eye(4),
        horizon=50,
        action_space=gym.spaces.Box(-30.0, 30.0, (1,), np.float64),
        termination_fn=lambda s, a, s2: abs(s2[2]) > np.pi / 6,
        noise_cov=1e-6 * np.eye(4),
    )
    _quiet_check_env(env)
    first = [env.reset(seed=1)[0]] + [env.step(np.array([1.0]))[0] for _ in range(5)]
    second = [env.reset(seed=1)[0]] + [env.step(np.array([1.0]))[0] for _ in range(5)]
    np.testing.assert_array_equal(first, second)
    env.reset(seed=0)
    for _ in range(50):
        _, _, terminated, truncated, _ = env.step(np.array([30.0]))
        if terminated or truncated:
            break
    assert terminated
    with pytest.raises(ValueError, match="^action"):
        env.step(np.array([31.0]))


def test_model_env_rejects_divergence_and_bad_options():
    model = LinearModel([[1e200]], [[1.0]], Q=[[1.0]], R=[[1.0]])
    env = ModelEnv(model, init_mean=[1.0], init_cov=[[0.0]], horizon=10)
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        env.step(np.array([0.0]))  # 1e200: still finite
        with pytest.raises(FloatingPointError, match="diverged"):
            env.step(np.array([0.0]))
    with pytest.raises(ValueError, match="reward_fn"):
        ModelEnv(LinearModel([[1.0]], [[1.0]]))
    with pytest.raises(TypeError, match="bogus"):
        ModelEnv(model, bogus=1)
    with pytest.raises(ValueError, match="start_fn"):
        ModelEnv(model, start_fn=lambda rng: np.zeros(1), init_mean=[0.0])
    custom = ModelEnv(
        LinearModel([[1.0]], [[1.0]]),
        reward_fn=lambda s, a, s2: -abs(float(s2[0])),
        start_fn=lambda rng: np.array([2.0]),
        horizon=2,
    )
    assert custom.reset(seed=0)[0].tolist() == [2.0]
    obs, reward, *_ = custom.step(np.array([-0.5]))
    assert obs.tolist() == [1.5] and reward == -1.5


def test_nac_cartpole_env_exposes_its_model():
    env = gym.make("mbpg/NACCartPole-v0", pole_length=0.5).unwrapped
    assert isinstance(env, NACCartPoleEnv) and env.model.pole_length == 0.5
