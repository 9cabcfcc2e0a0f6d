"""PendulumModel: gymnasium Pendulum-v1's transitions and rewards, torch and casadi paths, Jacobians."""

from __future__ import annotations

import casadi
import gymnasium as gym
import numpy as np
import pytest
import torch

from mbpg.interfaces import DynamicsModel, capabilities
from mbpg.models.pendulum import PendulumModel, angle_normalize

RNG = np.random.default_rng(0)
# Angles beyond [-pi, pi] (the env never wraps theta), speeds near and past the clip, torques past it.
STATES = np.column_stack([RNG.uniform(-9, 9, 64), RNG.uniform(-8, 8, 64)])
ACTIONS = RNG.uniform(-3, 3, (64, 1))


def test_meets_the_protocol():
    model = PendulumModel()
    assert isinstance(model, DynamicsModel)
    assert capabilities(model) >= {
        "reward",
        "linearize",
        "casadi_step",
        "torch_step",
        "observe",
        "state_from_obs",
    }
    assert (model.state_dim, model.action_dim) == (2, 1)


@pytest.mark.parametrize("g", [10.0, 9.81])
def test_reproduces_gymnasium_transitions_and_rewards(g):
    env = gym.make("Pendulum-v1", g=g)
    model = PendulumModel(gravity=g)
    env.reset(seed=1)
    for state, action in zip(STATES, ACTIONS, strict=True):
        env.unwrapped.state = state.copy()
        obs, reward, *_ = env.step(action.copy())
        nxt = model.step(state, action)
        np.testing.assert_allclose(nxt, env.unwrapped.state, rtol=0, atol=1e-8)
        np.testing.assert_allclose(model.observe(nxt), obs, rtol=0, atol=1e-6)  # obs is float32
        assert model.reward(state, action) == pytest.approx(reward, abs=1e-8)


def test_closed_loop_trajectory_matches_gymnasium():
    # 200 steps of the env from its own reset, driven by a state feedback: no drift between the two.
    env = gym.make("Pendulum-v1")
    model = PendulumModel()
    env.reset(seed=7)
    state = env.unwrapped.state.copy()
    for _ in range(200):
        action = np.array([-3.0 * np.sin(state[0]) - 0.5 * state[1]])
        _, reward, *_ = env.step(action)
        assert model.reward(state, action) == pytest.approx(reward, abs=1e-8)
        state = model.step(state, action)
        np.testing.assert_allclose(state, env.unwrapped.state, rtol=0, atol=1e-8)


def test_known_answers():
    model = PendulumModel()
    # Upright at rest with no torque is an equilibrium with reward 0.
    np.testing.assert_array_equal(model.step(np.zeros(2), np.zeros(1)), [0.0, 0.0])
    assert model.reward(np.zeros(2), np.zeros(1)) == 0.0
    # theta = pi/2, at rest: theta_ddot = 3 g / 2 = 15, so theta_dot' = 0.75 and theta' = pi/2 + 0.0375.
    np.testing.assert_allclose(
        model.step(np.array([np.pi / 2, 0.0]), np.zeros(1)), [np.pi / 2 + 0.0375, 0.75], atol=1e-15
    )
    # Torque 5 is clipped to 2 in the dynamics and the reward.
    assert model.reward(np.zeros(2), np.array([5.0])) == pytest.approx(-0.004)
    # Speed clip.
    assert model.step(np.array([0.0, 7.99]), np.array([2.0]))[1] == 8.0
    assert angle_normalize(3 * np.pi / 2) == pytest.approx(-np.pi / 2)


def test_batched_equals_unbatched():
    model = PendulumModel()
    batched = model.step(STATES, ACTIONS)
    assert batched.shape == (64, 2) and model.reward(STATES, ACTIONS).shape == (64,)
    for i in range(0, 64, 7):
        np.testing.assert_array_equal(batched[i], model.step(STATES[i], ACTIONS[i]))


def test_torch_equals_numpy_and_is_differentiable():
    model = PendulumModel()
    s = torch.tensor(STATES, requires_grad=True)
    a = torch.tensor(ACTIONS)
    nxt = model.torch_step(s, a)
    np.testing.assert_allclose(nxt.detach().numpy(), model.step(STATES, ACTIONS), rtol=0, atol=1e-12)
    np.testing.assert_allclose(
        model.reward(s, a).detach().numpy(), model.reward(STATES, ACTIONS), rtol=0, atol=1e-12
    )
    nxt.sum().backward()
    assert s.grad is not None and torch.isfinite(s.grad).all()
    with pytest.raises(TypeError, match="state"):
        model.torch_step(STATES, ACTIONS)


def test_casadi_equals_numpy():
    model = PendulumModel()
    x, u = casadi.SX.sym("x", 2), casadi.SX.sym("u", 1)
    clipped = casadi.Function("f", [x, u], [model.casadi_step(x, u)])
    unclipped = casadi.Function("f", [x, u], [model.casadi_step(x, u, clip=False)])
    cost = casadi.Function("c", [x, u], [model.casadi_cost(x, u)])
    for state, action in zip(STATES, ACTIONS, strict=True):
        np.testing.assert_allclose(
            np.asarray(clipped(state, action)).ravel(), model.step(state, action), rtol=0, atol=1e-12
        )
        inside = np.clip(action, -2, 2)
        raw = np.asarray(unclipped(state, inside)).ravel()
        if abs(raw[1]) <= 8.0:  # where the NLP's constraints hold, the unclipped step is the env's
            np.testing.assert_allclose(raw, model.step(state, inside), rtol=0, atol=1e-12)
        assert float(cost(state, inside)) == pytest.approx(-model.reward(state, inside), abs=1e-12)


def test_linearize_matches_central_differences():
    model = PendulumModel()
    A, B = model.linearize(STATES, ACTIONS)
    assert A.shape == (64, 2, 2) and B.shape == (64, 2, 1)
    h = 1e-6
    # Skip samples within h of a clip kink, where central differences straddle it.
    raw = STATES[:, 1] + (15 * np.sin(STATES[:, 0]) + 3 * np.clip(ACTIONS[:, 0], -2, 2)) * 0.05
    smooth = (np.abs(np.abs(raw) - 8) > 1e-3) & (np.abs(np.abs(ACTIONS[:, 0]) - 2) > 1e-3)
    assert smooth.sum() > 40
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        fd = (model.step(STATES + e, ACTIONS) - model.step(STATES - e, ACTIONS)) / (2 * h)
        np.testing.assert_allclose(A[smooth, :, j], fd[smooth], rtol=0, atol=1e-7)
    fd = (model.step(STATES, ACTIONS + h) - model.step(STATES, ACTIONS - h)) / (2 * h)
    np.testing.assert_allclose(B[smooth, :, 0], fd[smooth], rtol=0, atol=1e-7)
    # Upright: theta_ddot = 15 theta + 3 u.
    A0, B0 = model.upright_linearization()
    np.testing.assert_allclose(A0, [[1 + 0.05 * 0.75, 0.05], [0.75, 1.0]], atol=1e-15)
    np.testing.assert_allclose(B0, [[0.05 * 0.15], [0.15]], atol=1e-15)


def test_observe_and_state_from_obs_round_trip():
    model = PendulumModel()
    obs = model.observe(STATES)
    back = model.state_from_obs(obs)
    np.testing.assert_allclose(back[:, 0], angle_normalize(STATES[:, 0]), atol=1e-12)
    np.testing.assert_allclose(back[:, 1], STATES[:, 1], atol=0)
    t = model.state_from_obs(torch.tensor(obs))
    np.testing.assert_allclose(t.numpy(), back, atol=1e-15)
    env = gym.make("Pendulum-v1")
    o, _ = env.reset(seed=2)
    np.testing.assert_allclose(
        model.state_from_obs(o), [angle_normalize(env.unwrapped.state[0]), env.unwrapped.state[1]], atol=1e-6
    )


def test_energy_is_largest_upright_at_rest():
    model = PendulumModel()
    assert model.energy(np.zeros(2)) == pytest.approx(model.upright_energy) == pytest.approx(5.0)
    assert model.energy(np.array([np.pi, 0.0])) == pytest.approx(-5.0)


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="gravity"):
        PendulumModel(gravity=-1.0)
    model = PendulumModel()
    with pytest.raises(ValueError, match="state"):
        model.step(np.zeros(3), np.zeros(1))
    with pytest.raises(ValueError, match="obs"):
        model.state_from_obs(np.zeros(2))
