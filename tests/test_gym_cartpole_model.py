"""GymCartPoleModel: gymnasium CartPole-v1's transitions, termination and reward; torch, casadi, Jacobians."""

from __future__ import annotations

import math

import casadi
import gymnasium as gym
import numpy as np
import pytest
import torch

from mbpg.interfaces import DynamicsModel, capabilities
from mbpg.models.gym_cartpole import GymCartPoleModel

RNG = np.random.default_rng(0)
# Inside and outside the termination bounds (|x| <= 2.4, |theta| <= 12 deg), angles up to past horizontal.
STATES = np.column_stack(
    [RNG.uniform(-3, 3, 64), RNG.uniform(-3, 3, 64), RNG.uniform(-2, 2, 64), RNG.uniform(-4, 4, 64)]
)
DISCRETE = RNG.integers(0, 2, (64, 1)).astype(np.float64)
FORCES = RNG.uniform(-15, 15, (64, 1))


def test_meets_the_protocol():
    for model in (GymCartPoleModel(), GymCartPoleModel(continuous=True)):
        assert isinstance(model, DynamicsModel)
        assert capabilities(model) >= {
            "reward",
            "linearize",
            "casadi_step",
            "torch_step",
            "observe",
            "state_from_obs",
        }
        assert (model.state_dim, model.action_dim) == (4, 1)


@pytest.mark.parametrize("integrator", ["euler", "semi-implicit euler"])
def test_reproduces_gymnasium_transitions_termination_and_reward(integrator):
    env = gym.make("CartPole-v1", disable_env_checker=True)
    base = env.unwrapped
    base.kinematics_integrator = integrator
    model = GymCartPoleModel(integrator=integrator)
    env.reset(seed=0)
    terminations = 0
    for state in STATES:
        for action in (0, 1):
            base.state = state.copy()
            base.steps_beyond_terminated = None
            obs, reward, terminated, truncated, _ = env.step(action)
            predicted = model.step(state, np.array([action]))
            np.testing.assert_allclose(predicted, base.state, rtol=0, atol=1e-10)
            np.testing.assert_array_equal(obs, predicted.astype(np.float32))
            assert model.terminated(predicted) == terminated
            terminations += terminated
            # The env's reward counts from its history; from a live state it is 1, terminating or not.
            if not model.terminated(state):
                assert model.reward(state, np.array([action]), predicted) == reward == 1.0
    assert 0 < terminations < 128  # both outcomes were exercised
    env.close()


def test_rewards_batched_and_sutton_barto():
    model = GymCartPoleModel()
    nxt = model.step(STATES, DISCRETE)
    live = ~model.terminated(STATES)
    np.testing.assert_array_equal(model.reward(STATES, DISCRETE, nxt), live.astype(float))
    sb = GymCartPoleModel(sutton_barto_reward=True)
    expected = -model.terminated(nxt).astype(float) + 0.0
    np.testing.assert_array_equal(sb.reward(STATES, DISCRETE, nxt), expected)
    np.testing.assert_array_equal(sb.reward(STATES, DISCRETE), expected)  # next state computed
    env = gym.make("CartPole-v1", sutton_barto_reward=True, disable_env_checker=True)
    env.reset(seed=0)
    for state, action in zip(STATES[:16], DISCRETE[:16, 0].astype(int), strict=True):
        env.unwrapped.state = state.copy()
        env.unwrapped.steps_beyond_terminated = None
        _, reward, *_ = env.step(action)
        assert sb.reward(state, np.array([action])) == reward
    env.close()


def test_termination_thresholds_known_answers():
    model = GymCartPoleModel()
    edge = 12 * 2 * math.pi / 360
    states = np.array(
        [
            [2.4, 0, edge, 0],  # on the bounds: still alive (the env tests strict inequalities)
            [-2.4000001, 0, 0, 0],
            [0, 0, -edge - 1e-9, 0],
            [np.nan, 0, 0, 0],  # non-finite counts as terminated (documented deviation)
        ]
    )
    np.testing.assert_array_equal(model.terminated(states), [False, True, True, True])
    assert model.terminated(states[0]) is False
    assert model.reward(states[1], np.array([1.0])) == 0.0


def test_step_known_answer_at_rest():
    # Upright, at rest, pushed right: temp = F / M, theta_ddot = -temp / (l (4/3 - m_p / M)),
    # x_ddot = temp - m_p l theta_ddot / M; Euler leaves positions unchanged for one step.
    model = GymCartPoleModel()
    M, F, l, mp = 1.1, 10.0, 0.5, 0.1
    temp = F / M
    thetaacc = -temp / (l * (4 / 3 - mp / M))
    xacc = temp - mp * l * thetaacc / M
    nxt = model.step(np.zeros(4), np.array([1.0]))
    np.testing.assert_allclose(nxt, [0, 0.02 * xacc, 0, 0.02 * thetaacc], rtol=1e-15, atol=0)
    np.testing.assert_array_equal(model.step(np.zeros(4), np.array([0.0])), -nxt)


def test_continuous_force_equals_discrete_at_plus_minus_force_mag():
    discrete, continuous = GymCartPoleModel(), GymCartPoleModel(continuous=True)
    forces = np.where(DISCRETE == 1, 10.0, -10.0)
    np.testing.assert_array_equal(continuous.step(STATES, forces), discrete.step(STATES, DISCRETE))
    batched = continuous.step(STATES, FORCES)
    assert batched.shape == (64, 4)
    np.testing.assert_array_equal(batched[5], continuous.step(STATES[5], FORCES[5]))


@pytest.mark.parametrize("integrator", ["euler", "semi-implicit euler"])
def test_linearize_matches_central_differences(integrator):
    model = GymCartPoleModel(continuous=True, integrator=integrator)
    A, B = model.linearize(STATES, FORCES)
    assert A.shape == (64, 4, 4) and B.shape == (64, 4, 1)
    h = 1e-6
    for j in range(4):
        e = np.zeros(4)
        e[j] = h
        fd = (model.step(STATES + e, FORCES) - model.step(STATES - e, FORCES)) / (2 * h)
        np.testing.assert_allclose(A[:, :, j], fd, rtol=0, atol=1e-8)
    fd = (model.step(STATES, FORCES + h) - model.step(STATES, FORCES - h)) / (2 * h)
    np.testing.assert_allclose(B[:, :, 0], fd, rtol=0, atol=1e-8)
    # The discrete model's B is also d s'/d F, at F = -+force_mag.
    A_d, B_d = GymCartPoleModel(integrator=integrator).linearize(STATES[0], DISCRETE[0])
    A_c, B_c = model.linearize(STATES[0], np.where(DISCRETE[0] == 1, 10.0, -10.0))
    np.testing.assert_array_equal(A_d, A_c)
    np.testing.assert_array_equal(B_d, B_c)


@pytest.mark.parametrize("integrator", ["euler", "semi-implicit euler"])
def test_torch_and_casadi_agree_with_numpy(integrator):
    model = GymCartPoleModel(continuous=True, integrator=integrator)
    s = torch.tensor(STATES, requires_grad=True)
    u = torch.tensor(FORCES, requires_grad=True)
    out = model.torch_step(s, u)
    np.testing.assert_allclose(out.detach().numpy(), model.step(STATES, FORCES), rtol=0, atol=1e-14)
    # Autograd through torch_step gives the analytic Jacobian, row by row.
    A, B = model.linearize(STATES, FORCES)
    for i in range(4):
        gs, gu = torch.autograd.grad(out[:, i].sum(), (s, u), retain_graph=True)
        np.testing.assert_allclose(gs.numpy(), A[:, i, :], atol=1e-12)
        np.testing.assert_allclose(gu.numpy(), B[:, i, :], atol=1e-12)
    x, f = casadi.SX.sym("x", 4), casadi.SX.sym("u", 1)
    fn = casadi.Function("f", [x, f], [model.casadi_step(x, f)])
    for k in range(8):
        np.testing.assert_allclose(
            np.asarray(fn(STATES[k], FORCES[k])).ravel(), model.step(STATES[k], FORCES[k]), atol=1e-14
        )
    # The discrete model's torch path takes {0, 1} and stays differentiable in the state.
    discrete = GymCartPoleModel(integrator=integrator)
    out_d = discrete.torch_step(s, torch.tensor(DISCRETE))
    np.testing.assert_allclose(out_d.detach().numpy(), discrete.step(STATES, DISCRETE), atol=1e-14)
    assert out_d.requires_grad
    np.testing.assert_array_equal(
        discrete.reward(s.detach(), torch.tensor(DISCRETE)).numpy(), discrete.reward(STATES, DISCRETE)
    )


def test_errors_name_the_argument():
    model = GymCartPoleModel()
    with pytest.raises(ValueError, match=r"action: expected the discrete actions 0 .* got \[0.5\]"):
        model.step(np.zeros(4), np.array([0.5]))
    with pytest.raises(ValueError, match="state: expected shape"):
        model.step(np.zeros(3), np.array([1.0]))
    with pytest.raises(ValueError, match="integrator"):
        GymCartPoleModel(integrator="rk4")
    with pytest.raises(ValueError, match="force_mag"):
        GymCartPoleModel(force_mag=-1.0)
    with pytest.raises(TypeError, match="continuous"):
        GymCartPoleModel(continuous=1)
    with pytest.raises(TypeError, match="torch tensor"):
        model.torch_step(np.zeros(4), np.array([1.0]))
    np.testing.assert_array_equal(model.observe(STATES), STATES)
    np.testing.assert_array_equal(model.state_from_obs(STATES), STATES)
