"""Sampling MPC (CEM, MPPI): LQR closeness, warm start, ensembles, divergence, seeding."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from mbpg import lq
from mbpg.interfaces import Planner
from mbpg.models import LinearModel
from mbpg.models.pendulum import PendulumModel
from planners.sampling_mpc import CEM, MPPI

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005], [0.1]])
Q = np.diag([1.0, 0.5])
R = np.array([[0.1]])
K, P = lq.dlqr(A, B, Q, R)
MODEL = LinearModel(A, B, Q=Q, R=R)


def terminal(state):  # the LQR value: with it the horizon does not truncate the problem
    return -np.einsum("bi,ij,bj->b", state, P, state)


def make(kind, **kwargs):
    options = dict(horizon=8, action_low=-5.0, action_high=5.0, terminal_reward=terminal, seed=0)
    options.update(kwargs)
    if kind == "cem":
        return CEM(MODEL, num_samples=300, num_elites=30, iterations=6, **options)
    return MPPI(MODEL, num_samples=500, temperature=0.02, noise_std=0.5, iterations=4, **options)


@pytest.mark.parametrize("kind", ["cem", "mppi"])
def test_close_to_the_lqr_action(kind):
    planner = make(kind)
    assert isinstance(planner, Planner)
    x0 = np.array([1.0, -0.5])
    result = planner.plan(x0)
    assert result.success and result.fallback == ""
    assert result.actions.shape == (8, 1) and result.states.shape == (9, 2)
    u_lqr = (-K @ x0)[0]
    assert abs(result.actions[0, 0] - u_lqr) < 0.1 * abs(u_lqr) + 0.05
    # Its predicted cost is near the optimum x0' P x0 (from above, up to sampling).
    assert x0 @ P @ x0 - 1e-9 <= result.cost < 1.05 * (x0 @ P @ x0)


@pytest.mark.parametrize("kind", ["cem", "mppi"])
def test_closed_loop_regulates_and_warm_starts(kind):
    planner = make(kind)
    x = np.array([1.0, 0.5])
    cost = 0.0
    for _ in range(40):
        u = planner.act(x)
        cost += x @ Q @ x + u @ R @ u
        x = A @ x + B @ u.astype(np.float64)
    assert np.linalg.norm(x) < 0.1
    assert cost < 1.1 * (np.array([1.0, 0.5]) @ P @ np.array([1.0, 0.5]))
    assert 0 in planner._means
    planner.reset()
    assert not planner._means


def test_same_seed_same_plan_and_batches_use_slots():
    a, b = make("cem", seed=3), make("cem", seed=3)
    np.testing.assert_array_equal(a.plan(np.array([1.0, 0.0])).actions, b.plan(np.array([1.0, 0.0])).actions)
    out = a.act(np.array([[1.0, 0.0], [-1.0, 0.0]]))
    assert out.shape == (2, 1) and out[0, 0] < 0 < out[1, 0]
    assert set(a._means) == {0, 1}


class Exploding:
    """A model that diverges (to inf, then NaN) when the action is above 1: a broken learned model."""

    state_dim, action_dim = 1, 1

    def step(self, state, action):
        with np.errstate(over="ignore", invalid="ignore"):
            grow = np.where(action > 1.0, 1e200, 1.0)
            nxt = state * grow * grow  # inf for the bad ones ...
            return np.where(np.isinf(nxt), np.nan, nxt)  # ... and NaN

    def reward(self, state, action, next_state=None):
        return -(state[:, 0] ** 2) + action[:, 0]  # a larger action looks better: tempts divergence


@pytest.mark.parametrize("kind", ["cem", "mppi"])
def test_diverging_rollouts_are_cut_and_never_reach_the_mean(kind):
    cls = CEM if kind == "cem" else MPPI
    extra = {"num_elites": 10} if kind == "cem" else {"temperature": 0.1}
    planner = cls(
        Exploding(),
        horizon=5,
        num_samples=100,
        iterations=3,
        action_low=-3.0,
        action_high=3.0,
        seed=0,
        **extra,
    )
    result = planner.plan(np.array([1.0]))
    assert result.success
    assert planner.last_diverged > 0 and "diverged" in result.status
    assert np.isfinite(result.actions).all() and np.isfinite(result.cost)
    assert (result.actions <= 1.0).all()  # the best surviving plans keep the action below the blow-up
    returns, diverged, _ = planner.rollout(np.array([1.0]), np.full((2, 5, 1), 2.0))
    assert diverged.all() and np.isneginf(returns).all()


def test_every_sample_diverging_is_a_failure_with_the_shifted_mean():
    planner = CEM(
        Exploding(),
        horizon=4,
        num_samples=20,
        num_elites=5,
        iterations=2,
        action_low=2.0,
        action_high=3.0,
        seed=0,
    )
    result = planner.plan(np.array([1.0]))
    assert (
        not result.success and result.fallback == "shifted_mean" and "every sample diverged" in result.status
    )
    assert np.isfinite(result.actions).all() and planner.fallback_count == 1
    nan_state = planner.plan(np.array([np.nan]))
    assert not nan_state.success and "non-finite" in nan_state.status


class TwoMemberEnsemble:
    """Member 0 drifts up by 1 per step, member 1 down by 1; records the members it is asked for."""

    state_dim, action_dim, ensemble_size = 1, 1, 2

    def __init__(self):
        self.seen = []

    def step(self, state, action):
        raise AssertionError("an ensemble is stepped through step_members")

    def step_members(self, state, action, members):
        self.seen.append(np.asarray(members).copy())
        drift = np.where(np.asarray(members) == 0, 1.0, -1.0)
        return state + action + drift[:, None]

    def reward(self, state, action, next_state=None):
        return -(next_state[:, 0] ** 2)


def test_ensemble_trajectory_sampling_uses_each_member_per_particle():
    model = TwoMemberEnsemble()
    planner = CEM(
        model,
        horizon=3,
        num_samples=50,
        num_elites=5,
        iterations=3,
        particles=4,
        action_low=-2.0,
        action_high=2.0,
        seed=0,
    )
    returns, _, _ = planner.rollout(np.array([0.0]), np.zeros((1, 3, 1)))
    # Particles 0, 2 see member 0 (+1 per step), 1, 3 member 1 (-1): return -(1 + 4 + 9) each.
    assert returns[0] == pytest.approx(-14.0)
    assert all(np.array_equal(m, [0, 1, 0, 1]) for m in model.seen)  # fixed for the whole horizon
    # The drifts cancel on average: the best plan is zero action.
    result = planner.plan(np.array([0.0]))
    assert np.abs(result.actions).max() < 0.3
    with pytest.raises(TypeError, match="step_members"):

        class NoMembers:
            state_dim, action_dim, ensemble_size = 1, 1, 2
            step = reward = staticmethod(lambda *a: None)

        CEM(NoMembers(), horizon=2, num_samples=4, num_elites=2)


def test_torch_model():
    class TorchLinear:
        state_dim, action_dim = 2, 1

        def step(self, state, action):
            assert isinstance(state, torch.Tensor)
            return state @ torch.tensor(A).T + action @ torch.tensor(B).T

        def reward(self, state, action, next_state=None):
            return -((state @ torch.tensor(Q)) * state).sum(-1) - 0.1 * action[:, 0] ** 2

    torch_plan = CEM(
        TorchLinear(),
        horizon=8,
        num_samples=300,
        num_elites=30,
        iterations=6,
        action_low=-5,
        action_high=5,
        torch_model=True,
        seed=0,
        terminal_reward=lambda s: -np.einsum("bi,ij,bj->b", s, P, s),
    )
    numpy_plan = make("cem")
    x0 = np.array([1.0, -0.5])
    np.testing.assert_allclose(torch_plan.plan(x0).actions, numpy_plan.plan(x0).actions, atol=1e-10)


def test_bad_arguments_are_named():
    with pytest.raises(ValueError, match="num_elites"):
        CEM(MODEL, horizon=3, num_samples=10, num_elites=20, action_low=-1, action_high=1)
    with pytest.raises(ValueError, match="horizon"):
        MPPI(MODEL, horizon=0, action_low=-1, action_high=1)
    with pytest.raises(ValueError, match="temperature"):
        MPPI(MODEL, horizon=3, temperature=0.0, action_low=-1, action_high=1)
    with pytest.raises(ValueError, match="init_std"):
        CEM(MODEL, horizon=3)  # unbounded actions need an explicit std
    with pytest.raises(TypeError, match="reward"):
        CEM(LinearModel(A, B), horizon=3, action_low=-1, action_high=1)
    with pytest.raises(ValueError, match="smoothing"):
        CEM(MODEL, horizon=3, smoothing=1.0, action_low=-1, action_high=1)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["cem", "mppi"])
def test_pendulum_swing_up(kind):
    env = gym.make("Pendulum-v1")
    kw = dict(
        horizon=30,
        num_samples=200,
        observation_space=env.observation_space,
        action_space=env.action_space,
        seed=0,
    )
    planner = (
        CEM(PendulumModel(), num_elites=20, iterations=4, **kw)
        if kind == "cem"
        else MPPI(PendulumModel(), iterations=2, **kw)
    )
    returns = []
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        planner.reset()
        total = 0.0
        for _ in range(200):
            obs, reward, *_ = env.step(planner.act(obs))
            total += reward
        returns.append(total)
    assert np.mean(returns) > -200, returns
