"""Sampling MPC (CEM, MPPI): LQR closeness, warm start, ensembles, divergence, seeding."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

from mbpg import lq
from mbpg.interfaces import Planner
from mbpg.models import LinearModel
from mbpg.models.pendulum import PendulumModel
from planners.sampling_mpc import CEM, MPPI, CEMConfig, MPPIConfig, SamplingMPCConfig, simulator_mpc

A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005], [0.1]])
Q = np.diag([1.0, 0.5])
R = np.array([[0.1]])
K, P = lq.dlqr(A, B, Q, R)
MODEL = LinearModel(A, B, Q=Q, R=R)


def terminal(state):  # the LQR value: with it the horizon does not truncate the problem
    return -np.einsum("bi,ij,bj->b", state, P, state)


def build(cls, model, **kwargs):
    """``cls(model, config, **problem)``: the ``kwargs`` that are fields of ``cls``'s config go into it."""
    names = {f.name for f in dataclasses.fields(cls.config_class)}
    config = cls.config_class(**{k: v for k, v in kwargs.items() if k in names})
    return cls(model, config, **{k: v for k, v in kwargs.items() if k not in names})


def sim(env, method="mppi", **kwargs):
    """:func:`simulator_mpc` with the ``kwargs`` that are config fields in the method's config."""
    cls = CEMConfig if method == "cem" else MPPIConfig
    names = {f.name for f in dataclasses.fields(cls)}
    config = cls(**{k: v for k, v in kwargs.items() if k in names})
    return simulator_mpc(env, method, config, **{k: v for k, v in kwargs.items() if k not in names})


def make(kind, seed=0):
    problem = dict(action_low=-5.0, action_high=5.0, terminal_reward=terminal)
    if kind == "cem":
        return CEM(
            MODEL, CEMConfig(horizon=8, num_samples=300, num_elites=30, iterations=6, seed=seed), **problem
        )
    config = MPPIConfig(horizon=8, num_samples=500, temperature=0.02, noise_std=0.5, iterations=4, seed=seed)
    return MPPI(MODEL, config, **problem)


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
    planner = build(
        cls,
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
    planner = build(
        CEM,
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
    planner = build(
        CEM,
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

        build(CEM, NoMembers(), horizon=2, num_samples=4, num_elites=2)


def test_torch_model():
    class TorchLinear:
        state_dim, action_dim = 2, 1

        def step(self, state, action):
            assert isinstance(state, torch.Tensor)
            return state @ torch.tensor(A).T + action @ torch.tensor(B).T

        def reward(self, state, action, next_state=None):
            return -((state @ torch.tensor(Q)) * state).sum(-1) - 0.1 * action[:, 0] ** 2

    torch_plan = build(
        CEM,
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
    with pytest.raises(ValueError, match="CEMConfig.num_elites: expected at most num_samples=10, got 20"):
        CEMConfig(horizon=3, num_samples=10, num_elites=20)
    with pytest.raises(ValueError, match="MPPIConfig.horizon: expected a positive integer, got 0"):
        MPPIConfig(horizon=0)
    with pytest.raises(ValueError, match=r"MPPIConfig.temperature: expected a finite number in \(0.0, inf\]"):
        MPPIConfig(temperature=0.0)
    with pytest.raises(ValueError, match="CEMConfig.smoothing: expected a finite number in .*got 1.0"):
        CEMConfig(smoothing=1.0)
    with pytest.raises(ValueError, match="MPPIConfig.noise_std: expected None, a positive finite number"):
        MPPIConfig(noise_std=(0.5, -1.0))
    with pytest.raises(ValueError, match="SamplingMPCConfig.seed: expected None or an integer"):
        SamplingMPCConfig(seed=-1)
    with pytest.raises(ValueError, match="CEMConfig.init_std: expected a value when the action bounds"):
        CEM(MODEL, CEMConfig(horizon=3))  # unbounded actions need an explicit std
    with pytest.raises(ValueError, match="CEMConfig.init_std: expected one value or 1"):
        CEM(MODEL, CEMConfig(init_std=(1.0, 2.0)), action_low=-1, action_high=1)
    with pytest.raises(TypeError, match="CEM: config: expected a CEMConfig .*got a MPPIConfig"):
        CEM(MODEL, MPPIConfig(), action_low=-1, action_high=1)
    with pytest.raises(TypeError, match="reward"):
        CEM(LinearModel(A, B), CEMConfig(horizon=3), action_low=-1, action_high=1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        CEMConfig().horizon = 3
    assert CEMConfig().elites == 40 and CEMConfig(num_samples=16).elites == 1  # num_samples // 10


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
        build(CEM, PendulumModel(), num_elites=20, iterations=4, **kw)
        if kind == "cem"
        else build(MPPI, PendulumModel(), iterations=2, **kw)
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


# -- batched model rollouts, termination, the simulator MPC -----------------------------------------


class RolloutModel:
    """A model with ``rollout`` (by stepping ``inner``) and a count of the calls of each path."""

    def __init__(self, inner):
        self.inner, self.state_dim, self.action_dim = inner, inner.state_dim, inner.action_dim
        self.reward = inner.reward
        self.steps = self.rollouts = 0

    def step(self, state, action):
        self.steps += 1
        return self.inner.step(state, action)

    def rollout(self, states, actions):
        self.rollouts += 1
        out, x = [], states
        for k in range(actions.shape[1]):
            x = self.inner.step(x, actions[:, k])
            out.append(x)
        return np.stack(out, axis=1)


@pytest.mark.parametrize("kind", ["cem", "mppi"])
@pytest.mark.parametrize("inner", ["linear", "exploding"])
def test_a_models_rollout_gives_the_plan_of_its_steps(kind, inner):
    cls = CEM if kind == "cem" else MPPI
    extra = {"num_elites": 10} if kind == "cem" else {"temperature": 0.1}
    if inner == "linear":
        base, x0, kw = (
            MODEL,
            np.array([1.0, -0.5]),
            dict(action_low=-5.0, action_high=5.0, terminal_reward=terminal),
        )
    else:  # rollouts that diverge: cut the same way on both paths
        base, x0, kw = Exploding(), np.array([1.0]), dict(action_low=-3.0, action_high=3.0)
    plans = {}
    for use in (True, False):
        model = RolloutModel(base)
        planner = build(
            cls, model, horizon=6, num_samples=60, iterations=3, seed=4, use_model_rollout=use, **extra, **kw
        )
        assert planner.use_model_rollout is use
        results = [planner.plan(x0) for _ in range(3)]
        plans[use] = results
        # One call per rollout (the 3 iterations and the final mean of each plan) or one per step.
        assert (model.rollouts, model.steps) == ((12, 0) if use else (0, 12 * 6))
    for a, b in zip(plans[True], plans[False], strict=True):
        np.testing.assert_array_equal(a.actions, b.actions)
        np.testing.assert_array_equal(a.states, b.states)
        assert a.cost == b.cost and a.status == b.status
    if inner == "exploding":
        assert "diverged" in plans[True][0].status
    # The capability decides by default; ensembles and torch models always step.
    assert build(cls, RolloutModel(base), horizon=2, num_samples=20, **extra, **kw).use_model_rollout
    assert not build(cls, base, horizon=2, num_samples=20, **extra, **kw).use_model_rollout


def test_use_model_rollout_errors():
    with pytest.raises(TypeError, match="use_model_rollout: the model LinearModel has no rollout"):
        build(
            CEM,
            MODEL,
            horizon=2,
            num_samples=4,
            num_elites=2,
            action_low=-1,
            action_high=1,
            use_model_rollout=True,
        )
    planner = build(
        CEM, TwoMemberEnsemble(), horizon=2, num_samples=4, num_elites=2, action_low=-1, action_high=1
    )
    assert not planner.use_model_rollout

    class BadShape(RolloutModel):
        def rollout(self, states, actions):
            return np.zeros((1, 1))

    planner = build(
        CEM, BadShape(MODEL), horizon=3, num_samples=4, num_elites=2, action_low=-1, action_high=1
    )
    with pytest.raises(ValueError, match=r"model.rollout: expected states of shape \(4, 3, 2\)"):
        planner.plan(np.zeros(2))


class Walk:
    """``x' = x + u``; reward 1 per step; terminated once ``x' >= 2``; explodes once ``x' >= 4``."""

    state_dim, action_dim = 1, 1

    def step(self, state, action):
        nxt = state + action
        return np.where(nxt >= 4.0, np.inf, nxt)

    def reward(self, state, action, next_state):
        return np.ones(state.shape[0])


def test_termination_ends_the_episode_without_diverging():
    def ended(state, action, next_state):
        return next_state[:, 0] >= 2.0

    planner = build(
        CEM,
        Walk(),
        horizon=5,
        num_samples=4,
        num_elites=2,
        action_low=-1,
        action_high=3,
        termination=ended,
        termination_penalty=10.0,
        terminal_reward=lambda s: 100.0 * np.ones(s.shape[0]),
    )
    actions = np.zeros((3, 5, 1))
    actions[1, 1] = 2.0  # ends at step 1: rewards of steps 0 and 1, minus the penalty
    actions[2, 1], actions[2, 2] = 2.0, 3.0  # ends at step 1; would explode at step 2: does not count
    returns, diverged, states = planner.rollout(np.zeros(1), actions)
    np.testing.assert_array_equal(returns, [5.0 + 100.0, 2.0 - 10.0, 2.0 - 10.0])
    assert not diverged.any()
    np.testing.assert_array_equal(states[2, :, 0], [0.0, 0.0, 2.0, 2.0, 2.0, 2.0])  # held where it ended
    with pytest.raises(ValueError, match="termination_penalty"):
        build(
            CEM,
            Walk(),
            horizon=2,
            num_samples=4,
            num_elites=2,
            action_low=-1,
            action_high=1,
            termination_penalty=np.inf,
        )
    with pytest.raises(TypeError, match="termination"):
        build(
            CEM, Walk(), horizon=2, num_samples=4, num_elites=2, action_low=-1, action_high=1, termination=3
        )


@pytest.fixture
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs HalfCheetah's XML deprecation to MUJOCO_LOG.TXT


@pytest.mark.parametrize("kind", ["cem", "mppi"])
def test_simulator_planner_gives_the_plan_of_the_stepped_simulator(kind, in_tmp):
    from mbpg.models import MujocoModel
    from mbpg.models.mujoco_tasks import task_functions

    env = gym.make("InvertedPendulum-v5")
    task = task_functions(env)
    cls = CEM if kind == "cem" else MPPI
    extra = {"num_elites": 4} if kind == "cem" else {}
    plans = []
    for use in (True, False):
        planner = build(
            cls,
            MujocoModel.from_env(env, on_warning="nan"),
            horizon=5,
            num_samples=32,
            iterations=2,
            reward=task.state_reward,
            termination=task.state_termination,
            action_space=env.action_space,
            seed=1,
            use_model_rollout=use,
            **extra,
        )
        obs, _ = env.reset(seed=1)
        plans.append([planner.plan(obs)] + [planner.plan(obs + 0.01 * k) for k in range(2)])
    for a, b in zip(*plans, strict=True):
        np.testing.assert_array_equal(a.actions, b.actions)
        assert a.cost == b.cost


def test_simulator_mpc_builds_and_refuses(in_tmp):
    env = gym.make("InvertedPendulum-v5")
    planner = sim(env, "cem", horizon=4, num_samples=16, iterations=2, seed=0)
    assert isinstance(planner, CEM) and isinstance(planner, Planner)
    assert planner.use_model_rollout and planner.termination is not None and planner.num_elites == 1
    obs, _ = env.reset(seed=0)
    action = planner.act(obs)
    assert action.shape == (1,) and action.dtype == env.action_space.dtype
    assert planner.act(np.stack([obs, obs])).shape == (2, 1)
    with pytest.raises(ValueError, match="method: expected one of"):
        sim(env, "ilqr")
    with pytest.raises(TypeError, match="config: method='mppi' takes a MPPIConfig, got CEMConfig"):
        simulator_mpc(env, "mppi", CEMConfig())
    default = simulator_mpc(env, "cem")  # None: SIMULATOR_DEFAULTS in CEMConfig, elites num_samples // 10
    assert (default.horizon, default.num_samples, default.num_elites) == (30, 200, 20)
    with pytest.raises(ValueError, match="Pusher-v5") as refused:
        sim(gym.make("Pusher-v5"))
    assert "HalfCheetah-v5" in str(refused.value)  # and what is supported
    with pytest.raises((TypeError, ValueError), match="Pendulum"):
        sim(gym.make("Pendulum-v1"))
    with pytest.raises(TypeError, match="state_env: expected a MuJoCo env with nq=2"):
        sim(env, state_env=gym.make("HalfCheetah-v5"))
    reading = sim(env, horizon=4, num_samples=16, seed=0, state_env=env)
    with pytest.raises(ValueError, match="one observation"):
        reading.act(np.stack([obs, obs]))


def test_halfcheetah_planner_maps_obs_or_reads_the_env_state(in_tmp):
    env = gym.make("HalfCheetah-v5")
    obs, _ = env.reset(seed=2)
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    assert env.unwrapped.data.qpos[0] != 0.0  # the x position the observation leaves out
    from_obs = sim(env, horizon=6, num_samples=24, seed=3)
    from_env = sim(env, horizon=6, num_samples=24, seed=3, state_env=env)
    state = from_env.state_of(obs)
    np.testing.assert_array_equal(state, np.concatenate([env.unwrapped.data.qpos, env.unwrapped.data.qvel]))
    np.testing.assert_array_equal(from_obs.state_of(obs)[1:], state[1:])
    assert from_obs.state_of(obs)[0] == 0.0
    # The dynamics and the reward do not depend on x: the same plan, up to rounding.
    np.testing.assert_allclose(from_obs.plan(obs).actions, from_env.plan(obs).actions, atol=1e-6)


def run_episode(planner, env, steps, seed):
    obs, _ = env.reset(seed=seed)
    planner.reset()
    total = 0.0
    for t in range(steps):
        obs, reward, terminated, truncated, _ = env.step(planner.act(obs))
        total += reward
        if terminated or truncated:
            return total, t + 1
    return total, steps


def test_simulator_mppi_balances_the_inverted_pendulum(in_tmp):
    env = gym.make("InvertedPendulum-v5")
    planner = sim(env, "mppi", horizon=15, num_samples=48, iterations=2, seed=0)
    # Zero force lets the pole fall in 20 to 35 steps.
    assert run_episode(planner, env, 60, seed=0) == (60.0, 60)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["cem", "mppi"])
def test_simulator_mpc_keeps_the_pendulum_up_for_hundreds_of_steps(kind, in_tmp):
    env = gym.make("InvertedPendulum-v5")
    planner = sim(env, kind, horizon=20, num_samples=64, iterations=3, seed=0)
    assert run_episode(planner, env, 300, seed=0) == (300.0, 300)


@pytest.mark.slow
def test_simulator_mpc_runs_halfcheetah_forward(in_tmp):
    env = gym.make("HalfCheetah-v5")
    planner = sim(env, "cem", horizon=20, num_samples=64, iterations=3, seed=0)
    total, _ = run_episode(planner, env, 100, seed=0)
    assert total > 200.0  # a random policy: about -30 in 100 steps


@pytest.mark.parametrize(
    "env_id", ["InvertedDoublePendulum-v5", "Reacher-v5", "Swimmer-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5"]
)
def test_simulator_mpc_plans_on_every_supported_task(env_id, in_tmp):
    from mbpg.models.mujoco_tasks import task_functions

    env = gym.make(env_id)
    planner = sim(env, horizon=3, num_samples=8, seed=0)
    assert (planner.termination is not None) == task_functions(env).can_terminate
    obs, _ = env.reset(seed=0)
    action = planner.act(obs)
    assert action.shape == env.action_space.shape and env.action_space.contains(action)
    assert planner.plan(obs).success
    env.close()


def test_simulator_mpc_without_the_task_module_uses_the_models_rewards(in_tmp, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "mbpg.models.mujoco_tasks", None)  # import raises ImportError
    pendulum = sim(gym.make("InvertedPendulum-v5"), horizon=3, num_samples=8, seed=0)
    assert pendulum.reward.__name__ == "_reward" and pendulum.termination is not None
    cheetah = gym.make("HalfCheetah-v5")
    with pytest.raises(ValueError, match="pass state_from_obs= or state_env="):
        sim(cheetah)
    # HalfCheetah observes qpos[1:] and qvel: the hidden x set to 0.
    planner = sim(cheetah, horizon=3, num_samples=8, state_from_obs=lambda obs: np.r_[0.0, obs])
    assert planner.termination is None and planner.act(cheetah.reset(seed=0)[0]).shape == (6,)
    with pytest.raises(AttributeError, match="Swimmer-v5 is not implemented"):
        sim(gym.make("Swimmer-v5"))
