"""planners.mpc.ensemble_to_casadi: a fitted EnsembleModel's mean prediction as a casadi Function."""

import copy

import casadi
import gymnasium as gym
import numpy as np
import pytest
import torch

from mbpg.models import EnsembleModel, PendulumModel, Transitions
from planners.mpc import MPC, MPCConfig, ensemble_to_casadi


def _random_pendulum_transitions(num, seed):
    """Real Pendulum-v1 transitions with uniformly random torques, as observations."""
    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(seed)
    obs, _ = env.reset(seed=seed)
    states, actions, nexts = [], [], []
    for t in range(num):
        a = rng.uniform(-2.0, 2.0, size=1).astype(np.float32)
        nxt, _, terminated, truncated, _ = env.step(a)
        states.append(obs)
        actions.append(a)
        nexts.append(nxt)
        obs = nxt
        if terminated or truncated:
            obs, _ = env.reset(seed=seed + t + 1)
    return Transitions(np.array(states), np.array(actions), np.array(nexts))


@pytest.fixture(scope="module")
def pendulum_ensemble():
    data = _random_pendulum_transitions(400, seed=0)
    model = EnsembleModel(3, 1, ensemble_size=3, hidden_sizes=(32, 32), dtype=torch.float64, seed=0)
    model.fit(data, epochs=10, holdout_fraction=0.1, seed=0)
    return model


@pytest.mark.parametrize("member", [0, 2, "mean"])
def test_matches_the_ensembles_mean_prediction(pendulum_ensemble, member):
    model = pendulum_ensemble
    f = ensemble_to_casadi(model, member=member)
    rng = np.random.default_rng(1)
    x = rng.normal(size=(50, 3)) * np.array([1.0, 1.0, 4.0])
    u = rng.uniform(-3, 3, size=(50, 1))
    got = np.array(f(x.T, u.T)).T  # a casadi Function maps over columns
    if member == "mean":
        expected = model.step(x, u)
    else:
        expected = model.predict_members(x, u)[0][member]
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-10)
    # Symbolic use: the Jacobian exists and matches a finite difference of the torch model.
    xs, us = casadi.SX.sym("x", 3), casadi.SX.sym("u", 1)
    jac = casadi.Function("j", [xs, us], [casadi.jacobian(f(xs, us), us)])
    h = 1e-6
    fd = (model.step(x[:1], u[:1] + h) - model.step(x[:1], u[:1] - h)) / (2 * h)
    if member == "mean":
        np.testing.assert_allclose(np.array(jac(x[0], u[0])).ravel(), fd.ravel(), atol=1e-7)


def test_float32_ensemble_agrees_to_float32_rounding():
    data = _random_pendulum_transitions(300, seed=3)
    model = EnsembleModel(3, 1, ensemble_size=2, hidden_sizes=(16,), seed=1)
    model.fit(data, epochs=3, holdout_fraction=0.1, seed=0)
    f = ensemble_to_casadi(model)
    x, u = data.states[:20], data.actions[:20]
    np.testing.assert_allclose(np.array(f(x.T, u.T)).T, model.step(x, u), atol=1e-5)


def test_rejects_bad_arguments(pendulum_ensemble):
    with pytest.raises(ValueError, match="member"):
        ensemble_to_casadi(pendulum_ensemble, member=3)
    with pytest.raises(ValueError, match="member"):
        ensemble_to_casadi(pendulum_ensemble, member="median")
    with pytest.raises(TypeError, match="EnsembleModel"):
        ensemble_to_casadi(PendulumModel())
    with pytest.raises(ValueError, match="not fitted"):
        ensemble_to_casadi(EnsembleModel(3, 1, ensemble_size=1, hidden_sizes=(4,)))


def test_the_conversion_is_a_copy(pendulum_ensemble):
    model = copy.deepcopy(pendulum_ensemble)
    f = ensemble_to_casadi(model)
    x, u = np.array([1.0, 0.0, 0.5]), np.array([0.3])
    before = np.array(f(x, u)).ravel()
    with torch.no_grad():
        model.head.bias.add_(1.0)
    np.testing.assert_array_equal(np.array(f(x, u)).ravel(), before)
    assert not np.allclose(model.step(x, u), before)


def test_mpc_plans_on_the_converted_ensemble(pendulum_ensemble):
    model = pendulum_ensemble
    env = gym.make("Pendulum-v1")
    dynamics = ensemble_to_casadi(model, member="mean")

    def stage(x, u):  # Pendulum-v1's cost on the observation (cos, sin, theta_dot)
        return casadi.atan2(x[1], x[0]) ** 2 + 0.1 * x[2] ** 2 + 0.001 * u[0] ** 2

    mpc = MPC(
        model,
        MPCConfig(horizon=8, max_iterations=50, tolerance=1e-6),
        observation_space=env.observation_space,
        action_space=env.action_space,
        stage_cost=stage,
        terminal_cost=None,
        dynamics=dynamics,
    )
    obs, _ = env.reset(seed=0)
    first = mpc.act(obs)
    assert first.shape == (1,) and first.dtype == np.float32  # the Policy interface
    mpc.reset()
    successes = 0
    for _ in range(4):
        result = mpc.plan(obs)
        successes += result.success
        if result.success:
            # The plan's states follow the ensemble's own mean prediction (ipopt's tolerance aside).
            pred = model.step(result.states[:-1], result.actions)
            np.testing.assert_allclose(result.states[1:], pred, atol=1e-5)
        action = result.actions[0]  # what mpc.act returns (it re-solves; once is enough here)
        assert action.shape == (1,) and np.all(np.abs(action) <= 2.0 + 1e-9)
        obs, *_ = env.step(action.astype(np.float32))
    assert successes >= 3


def test_linearize_matches_finite_differences(pendulum_ensemble):
    model = pendulum_ensemble
    rng = np.random.default_rng(4)
    x, u = rng.normal(size=(6, 3)), rng.uniform(-2, 2, size=(6, 1))
    A, B = model.linearize(x, u)
    assert A.shape == (6, 3, 3) and B.shape == (6, 3, 1) and A.dtype == np.float64
    h = 1e-6
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        np.testing.assert_allclose(
            A[:, :, i], (model.step(x + e, u) - model.step(x - e, u)) / (2 * h), atol=1e-7
        )
    np.testing.assert_allclose(B[:, :, 0], (model.step(x, u + h) - model.step(x, u - h)) / (2 * h), atol=1e-7)
    A1, B1 = model.linearize(x[0], u[0])  # one state: unbatched Jacobians (matmuls of another size)
    np.testing.assert_allclose(A1, A[0], rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(B1, B[0], rtol=1e-12, atol=1e-15)


def test_mpc_takes_the_lqr_terminal_cost_of_an_ensemble_fitted_to_a_linear_system():
    A_true = np.array([[1.0, 0.1], [0.0, 1.0]])
    B_true = np.array([[0.0], [0.1]])
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 2))
    u = rng.normal(size=(2000, 1))
    data = Transitions(x, u, x @ A_true.T + u @ B_true.T)
    model = EnsembleModel(2, 1, ensemble_size=2, hidden_sizes=(32,), dtype=torch.float64, seed=0)
    model.fit(data, epochs=60, holdout_fraction=0.1, seed=0)
    A, B = model.linearize(np.zeros(2), np.zeros(1))
    np.testing.assert_allclose(A, A_true, atol=0.05)
    np.testing.assert_allclose(B, B_true, atol=0.05)
    mpc = MPC(
        model,
        MPCConfig(horizon=5, max_iterations=50),
        Q=np.eye(2),
        R=np.eye(1),
        dynamics=ensemble_to_casadi(model),
    )
    assert mpc.lqr_value is not None  # the Riccati solution of the learned linearisation
    result = mpc.plan(np.array([1.0, 0.0]))
    assert result.success and result.actions[0, 0] < 0  # pushes the position back towards 0


def test_a_reward_predicting_ensemble_converts_its_state_part():
    # The reward head is a separate map of the shared features, so the casadi function of the
    # state part still equals step().
    data = _random_pendulum_transitions(200, seed=3)
    rewards = -(np.arctan2(data.states[:, 1], data.states[:, 0]) ** 2)
    model = EnsembleModel(
        3, 1, ensemble_size=2, hidden_sizes=(16,), dtype=torch.float64, predict_reward=True, seed=0
    )
    model.fit(Transitions(data.states, data.actions, data.next_states, rewards), epochs=3, seed=0)
    f = ensemble_to_casadi(model)
    x, u = data.states[:20], data.actions[:20]
    np.testing.assert_allclose(np.array(f(x.T, u.T)).T, model.step(x, u), rtol=0, atol=1e-10)
