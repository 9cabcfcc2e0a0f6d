"""MuJoCo as a dynamics model: the env's step reproduced, linearisation, unstable simulations."""

from __future__ import annotations

import copy

import gymnasium as gym
import mujoco
import numpy as np
import pytest
import torch

import mbpg
from mbpg.interfaces import capabilities
from mbpg.models.mujoco_model import MujocoModel, UnstableSimulationError, _private_env_observation


@pytest.fixture(scope="module")
def pendulum_env():
    env = gym.make("InvertedPendulum-v5")
    yield env
    env.close()


@pytest.fixture(scope="module")
def euler_model(pendulum_env):
    """InvertedPendulum-v5's model with the Euler integrator, which mjd_transitionFD supports."""
    raw = copy.copy(pendulum_env.unwrapped.model)
    raw.opt.integrator = mujoco.mjtIntegrator.mjINT_EULER
    return MujocoModel(raw, frame_skip=2)


def central_differences(model, x, u, h=1e-6):
    n, m = x.size, u.size
    A, B = np.zeros((n, n)), np.zeros((n, m))
    for j in range(n):
        e = np.zeros(n)
        e[j] = h
        A[:, j] = (model.step(x + e, u) - model.step(x - e, u)) / (2 * h)
    for j in range(m):
        e = np.zeros(m)
        e[j] = h
        B[:, j] = (model.step(x, u + e) - model.step(x, u - e)) / (2 * h)
    return A, B


def test_from_env_reads_the_env(pendulum_env):
    model = MujocoModel.from_env(pendulum_env)
    assert isinstance(model, mbpg.DynamicsModel)
    assert model.frame_skip == pendulum_env.unwrapped.frame_skip == 2
    assert (model.state_dim, model.action_dim) == (4, 1)
    assert model.integrator == "rk4" and model.linearization_integrator == "rk4"
    # InvertedPendulum-v5 observes (qpos, qvel): the observation determines the state.
    assert {"linearize", "observe", "state_from_obs"} <= capabilities(model)
    with pytest.raises(TypeError, match="MuJoCo environment"):
        MujocoModel.from_env(gym.make("Pendulum-v1"))
    with pytest.raises(ValueError, match="frame_skip: taken from the env"):
        MujocoModel.from_env(pendulum_env, frame_skip=3)


def test_step_reproduces_the_env_exactly(pendulum_env):
    model = MujocoModel.from_env(pendulum_env)
    env = pendulum_env.unwrapped
    rng = np.random.default_rng(0)
    obs, _ = pendulum_env.reset(seed=0)
    for _ in range(30):
        # Arbitrary states, set through the env's own set_state, then one env step.
        qpos, qvel = rng.uniform(-0.15, 0.15, 2), rng.uniform(-1.0, 1.0, 2)
        env.set_state(qpos, qvel)
        action = rng.uniform(-3.0, 3.0, 1).astype(np.float32)
        expected, *_ = pendulum_env.step(action)
        state = np.concatenate([qpos, qvel])
        predicted = model.step(state, action.astype(np.float64))
        np.testing.assert_array_equal(model.observe(predicted), expected)
        np.testing.assert_array_equal(model.state_from_obs(expected), predicted)
    # Batched: rows are independent of each other.
    states = rng.uniform(-0.1, 0.1, (5, 4))
    actions = rng.uniform(-1.0, 1.0, (5, 1))
    batch = model.step(states, actions)
    assert batch.shape == (5, 4)
    np.testing.assert_array_equal(batch[3], model.step(states[3], actions[3]))
    assert model.last_warnings == ("",) * 1  # the last call was a single row


def test_step_follows_halfcheetah_with_hidden_positions(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs a deprecation in HalfCheetah's XML to MUJOCO_LOG.TXT
    env = gym.make("HalfCheetah-v5")
    model = MujocoModel.from_env(env)
    # HalfCheetah observes qpos without the x position: no state_from_obs.
    assert "observe" in capabilities(model) and "state_from_obs" not in capabilities(model)
    obs, _ = env.reset(seed=1)
    data = env.unwrapped.data
    rng = np.random.default_rng(1)
    for _ in range(40):
        state = np.concatenate([data.qpos, data.qvel])
        action = rng.uniform(-1.0, 1.0, 6).astype(np.float32)
        obs, *_ = env.step(action)
        # Contacts: the constraint solver's warm start (not in the state) moves the last bits.
        np.testing.assert_allclose(
            model.observe(model.step(state, action.astype(np.float64))), obs, atol=1e-9
        )
    env.close()


@pytest.mark.parametrize("env_id", ["InvertedDoublePendulum-v5", "Ant-v5"])
def test_observed_forces_come_from_public_mujoco_calls_as_the_envs_own_observation(
    env_id, tmp_path, monkeypatch
):
    # The constraint force (InvertedDoublePendulum) and the contact forces (Ant) are not a function
    # of the state; the model fills them in by mj_forward (and mj_rnePostConstraint) at the state,
    # and gets what the env's own observation of that state gives (its fallback, the only private
    # call, is then not used for any supported task).
    monkeypatch.chdir(tmp_path)
    env = gym.make(env_id)
    model = MujocoModel.from_env(env)
    assert model._task_observe is not None and model._obs_env is None
    oracle = gym.make(env_id).unwrapped
    env.reset(seed=3)
    env.action_space.seed(3)
    data = env.unwrapped.data
    states = []
    for _ in range(12):
        env.step(env.action_space.sample())
        states.append(np.concatenate([data.qpos, data.qvel]))
    states = np.array(states)
    if env_id == "InvertedDoublePendulum-v5":  # the constraint force acts at the cart's rail limits
        states[::2, 0] = np.random.default_rng(3).choice([-1.05, 1.05], len(states[::2]))
    expected = np.stack([_private_env_observation(oracle, model, x) for x in states])
    forces = model._task_forces.size
    assert np.abs(expected[:, -forces:]).max() > 0  # forces do act in these states
    np.testing.assert_allclose(model.observe(states), expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(model.observe(states[5]), expected[5], rtol=0, atol=1e-12)
    env.close()
    oracle.close()


def test_linearize_matches_central_differences_of_step(euler_model):
    rng = np.random.default_rng(2)
    for _ in range(3):
        x, u = rng.uniform(-0.2, 0.2, 4), rng.uniform(-1.0, 1.0, 1)
        A, B = euler_model.linearize(x, u)
        A_fd, B_fd = central_differences(euler_model, x, u)
        np.testing.assert_allclose(A, A_fd, atol=1e-7)
        np.testing.assert_allclose(B, B_fd, atol=1e-7)
    xs, us = rng.uniform(-0.2, 0.2, (3, 4)), rng.uniform(-1.0, 1.0, (3, 1))
    A, B = euler_model.linearize(xs, us)
    assert A.shape == (3, 4, 4) and B.shape == (3, 4, 1)
    np.testing.assert_allclose(A[1], euler_model.linearize(xs[1], us[1])[0])


def test_linearize_refuses_rk4_or_says_which_integrator_it_used(pendulum_env, euler_model):
    x, u = np.array([0.05, 0.1, -0.2, 0.3]), np.array([0.4])
    with pytest.raises(ValueError, match="RK4 integrator.*linearize_integrator='euler'"):
        MujocoModel.from_env(pendulum_env).linearize(x, u)
    model = MujocoModel.from_env(pendulum_env, linearize_integrator="euler")
    assert model.integrator == "rk4" and model.linearization_integrator == "euler"
    A, B = model.linearize(x, u)
    # The Jacobians are the Euler step's, not those of the RK4 step the model (and env) takes.
    np.testing.assert_allclose(A, euler_model.linearize(x, u)[0], atol=1e-12)
    A_rk4, _ = central_differences(model, x, u)
    assert np.max(np.abs(A - A_rk4)) > 1e-3
    with pytest.raises(ValueError, match="linearize_integrator"):
        MujocoModel.from_env(pendulum_env, linearize_integrator="rk4")


def test_unstable_simulation_is_reported_never_silent(pendulum_env, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to MUJOCO_LOG.TXT in the working directory
    model = MujocoModel.from_env(pendulum_env)
    huge_velocity = np.array([0.0, 0.0, 1e12, 0.0])
    with pytest.raises(UnstableSimulationError, match="BADQVEL"):
        model.step(huge_velocity, np.zeros(1))
    flagged = MujocoModel.from_env(pendulum_env, on_warning="nan")
    out = flagged.step(np.stack([huge_velocity, np.zeros(4)]), np.zeros((2, 1)))
    assert np.all(np.isnan(out[0])) and np.all(np.isfinite(out[1]))
    assert flagged.last_warnings == ("BADQVEL", "")
    # A huge control on an actuator without ctrlrange: MuJoCo ignores it and warns.
    raw = copy.copy(pendulum_env.unwrapped.model)
    raw.actuator_ctrllimited[:] = 0
    with pytest.raises(UnstableSimulationError, match="BADCTRL"):
        MujocoModel(raw, frame_skip=2).step(np.zeros(4), np.array([1e30]))
    # Non-finite input never reaches MuJoCo.
    with pytest.raises(ValueError, match="expected finite values"):
        model.step(np.zeros(4), np.array([np.nan]))
    nan_in = flagged.step(np.array([[np.nan, 0, 0, 0], [0, 0, 0, 0]]), np.zeros((2, 1)))
    assert np.all(np.isnan(nan_in[0])) and flagged.last_warnings == ("non-finite input", "")


def test_input_errors(pendulum_env):
    model = MujocoModel.from_env(pendulum_env)
    with pytest.raises(TypeError, match="numpy arrays"):
        model.step(torch.zeros(4), torch.zeros(1))
    with pytest.raises(ValueError, match="state: expected shape"):
        model.step(np.zeros(3), np.zeros(1))
    with pytest.raises(ValueError, match="action: expected"):
        model.step(np.zeros((2, 4)), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="on_warning"):
        MujocoModel.from_env(pendulum_env, on_warning="ignore")
    with pytest.raises(TypeError, match="mujoco.MjModel"):
        MujocoModel("model.xml")
    with pytest.raises(ValueError, match="frame_skip"):
        MujocoModel(pendulum_env.unwrapped.model, frame_skip=0)


def test_linearize_refuses_free_joints_and_bare_model_observes_its_state():
    xml = "<mujoco><worldbody><body><freejoint/><geom size='0.1'/></body></worldbody></mujoco>"
    model = MujocoModel(mujoco.MjModel.from_xml_string(xml))
    assert (model.nq, model.nv, model.state_dim, model.action_dim) == (7, 6, 13, 0)
    with pytest.raises(ValueError, match="nq=7 != nv=6"):
        model.linearize(np.r_[0, 0, 0, 1, 0, 0, 0, np.zeros(6)], np.zeros(0))
    state = np.r_[0, 0, 1, 1, 0, 0, 0, np.zeros(6)]
    np.testing.assert_array_equal(model.observe(state), state)
    np.testing.assert_array_equal(model.state_from_obs(state), state)
    falling = model.step(state, np.zeros(0))
    assert falling[9] < 0  # gravity: the z velocity becomes negative


def test_inverted_pendulum_reward_equals_the_envs(pendulum_env):
    model = MujocoModel.from_env(pendulum_env)
    assert "reward" in capabilities(model) and model.reward_env == "InvertedPendulum-v5"
    env = pendulum_env.unwrapped
    rng = np.random.default_rng(4)
    pendulum_env.reset(seed=4)
    rewards, states, actions, nexts = [], [], [], []
    for _ in range(40):
        # Angles on both sides of the 0.2 rad termination bound.
        qpos, qvel = rng.uniform(-0.3, 0.3, 2), rng.uniform(-2.0, 2.0, 2)
        env.set_state(qpos, qvel)
        action = rng.uniform(-3.0, 3.0, 1)
        obs, reward, terminated, *_ = pendulum_env.step(action)
        state = np.concatenate([qpos, qvel])
        assert model.reward(state, action, obs) == reward == float(not terminated)
        assert model.reward(state, action) == reward  # next state computed by step
        rewards.append(reward), states.append(state), actions.append(action), nexts.append(obs)
    assert 0 < sum(rewards) < 40  # both outcomes were exercised
    batched = model.reward(np.stack(states), np.stack(actions), np.stack(nexts))
    np.testing.assert_array_equal(batched, rewards)
    # A non-finite next state (a flagged step) is terminated: reward 0.
    assert model.reward(np.zeros(4), np.zeros(1), np.array([0.0, np.nan, 0.0, 0.0])) == 0.0


def test_halfcheetah_reward_equals_the_envs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs a deprecation in HalfCheetah's XML to MUJOCO_LOG.TXT
    env = gym.make("HalfCheetah-v5", ctrl_cost_weight=0.3, forward_reward_weight=2.0)
    model = MujocoModel.from_env(env)
    assert model.reward_env == "HalfCheetah-v5"
    env.reset(seed=5)
    data = env.unwrapped.data
    rng = np.random.default_rng(5)
    rows = []
    for _ in range(20):
        state = np.concatenate([data.qpos, data.qvel])
        # Past ctrlrange [-1, 1]: the control cost is of the action as given, MuJoCo clamps ctrl.
        action = rng.uniform(-1.5, 1.5, 6)
        _, reward, *_ = env.step(action)
        next_state = np.concatenate([data.qpos, data.qvel])
        assert model.reward(state, action, next_state) == pytest.approx(reward, rel=0, abs=1e-12)
        # From the model's own step: the contact solver's warm start moves the last bits of qpos.
        assert model.reward(state, action) == pytest.approx(reward, rel=0, abs=1e-6)
        rows.append((state, action, next_state, reward))
    states, actions, nexts, rewards = (np.stack(c) for c in zip(*rows, strict=True))
    np.testing.assert_allclose(model.reward(states, actions, nexts), rewards, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="next_state: expected"):
        model.reward(states, actions, nexts[:, :5])
    env.close()


def test_reward_is_absent_with_a_clear_reason_where_unknown(euler_model, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert "reward" not in capabilities(euler_model)
    with pytest.raises(AttributeError, match="bare mujoco.MjModel has no reward"):
        euler_model.reward(np.zeros(4), np.zeros(1), np.zeros(4))
    env = gym.make("InvertedDoublePendulum-v5")
    model = MujocoModel.from_env(env)
    assert "reward" not in capabilities(model) and model.reward_env is None
    with pytest.raises(AttributeError, match=r"InvertedDoublePendulum-v5 is not implemented.*HalfCheetah-v5"):
        model.reward(np.zeros(6), np.zeros(1), np.zeros(6))
    env.close()


# -- batched rollouts (mujoco.rollout) ---------------------------------------------------------------


def chained_steps(model, states, actions):
    out, x = [], states
    for k in range(actions.shape[1]):
        x = model.step(x, actions[:, k])
        out.append(x)
    return np.stack(out, axis=1)


def test_rollout_equals_steps_and_the_env_on_inverted_pendulum(pendulum_env):
    model = MujocoModel.from_env(pendulum_env)
    assert model.fast_rollout
    env = pendulum_env.unwrapped
    rng = np.random.default_rng(10)
    # Near upright, small forces: no joint limit becomes active, so no warm start is used.
    states = np.concatenate([rng.uniform(-0.05, 0.05, (12, 2)), rng.uniform(-0.1, 0.1, (12, 2))], axis=1)
    actions = rng.uniform(-0.5, 0.5, (12, 8, 1)).astype(np.float32).astype(np.float64)
    out = model.rollout(states, actions)
    assert out.shape == (12, 8, 4) and model.last_warnings == ("",) * 12
    np.testing.assert_array_equal(model.last_warning_steps, np.full(12, 8))
    np.testing.assert_array_equal(out, chained_steps(model, states, actions))
    # The env's own transitions from the same states, bit for bit.
    pendulum_env.reset(seed=10)
    for i in (0, 5, 11):
        env.set_state(states[i, :2], states[i, 2:])
        for k in range(8):
            obs, *_ = pendulum_env.step(actions[i, k].astype(np.float32))
            np.testing.assert_array_equal(out[i, k], obs)
    # One state for every row, and the unbatched form.
    np.testing.assert_array_equal(model.rollout(states[3], actions)[3], out[3])
    np.testing.assert_array_equal(model.rollout(states[3], actions[3]), out[3])
    # The C rollout and its Python replay are one simulation.
    np.testing.assert_array_equal(model._rollout_python(states, actions)[0], out)
    threaded = MujocoModel.from_env(pendulum_env, nthread=2)
    np.testing.assert_array_equal(threaded.rollout(states, actions), out)


def test_rollout_follows_halfcheetah_to_the_solver_tolerance(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo logs a deprecation in HalfCheetah's XML to MUJOCO_LOG.TXT
    env = gym.make("HalfCheetah-v5")
    model = MujocoModel.from_env(env)
    env.reset(seed=11)
    data = env.unwrapped.data
    rng = np.random.default_rng(11)
    for _ in range(10):  # onto the ground: contacts active
        env.step(rng.uniform(-1.0, 1.0, 6).astype(np.float32))
    x0 = np.concatenate([data.qpos, data.qvel])
    actions = rng.uniform(-1.0, 1.0, (25, 6)).astype(np.float32)
    expected = []
    for a in actions:
        env.step(a)
        expected.append(np.concatenate([data.qpos, data.qvel]))
    out = model.rollout(x0, actions.astype(np.float64))
    # One simulation, as the env's, but from a zero warm start: equal to the solver's tolerance.
    np.testing.assert_allclose(out, np.stack(expected), rtol=0, atol=1e-9)
    # Chained steps restart the warm start at every step: equal to the solver's tolerance.
    np.testing.assert_allclose(
        out, chained_steps(model, x0[None], actions[None].astype(np.float64))[0], atol=1e-8
    )
    batch = np.stack([x0, x0 + 0.01])
    both = model.rollout(batch, np.stack([actions, actions[::-1]]).astype(np.float64))
    np.testing.assert_array_equal(both[0], out)  # rows are independent
    np.testing.assert_array_equal(
        model._rollout_python(batch, np.stack([actions, actions[::-1]]).astype(np.float64))[0], both
    )
    env.close()


def test_rollout_honors_frame_skip(pendulum_env):
    raw = pendulum_env.unwrapped.model
    coarse, fine = MujocoModel(raw, frame_skip=3), MujocoModel(raw, frame_skip=1)
    rng = np.random.default_rng(12)
    states = np.concatenate([rng.uniform(-0.05, 0.05, (4, 2)), np.zeros((4, 2))], axis=1)
    actions = rng.uniform(-0.5, 0.5, (4, 6, 1))
    out = coarse.rollout(states, actions)
    # Each control held for 3 sub-steps, every third state kept.
    np.testing.assert_array_equal(out, fine.rollout(states, np.repeat(actions, 3, axis=1))[:, 2::3])
    # The same with raw mj_step.
    data = mujoco.MjData(raw)
    data.qpos[:], data.qvel[:] = states[2, :2], states[2, 2:]
    for k in range(6):
        data.ctrl[:] = actions[2, k]
        for _ in range(3):
            mujoco.mj_step(raw, data)
        np.testing.assert_array_equal(out[2, k], np.concatenate([data.qpos, data.qvel]))


def test_rollout_warnings_are_never_silent(pendulum_env, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warnings to MUJOCO_LOG.TXT in the working directory
    raw = copy.copy(pendulum_env.unwrapped.model)
    raw.actuator_ctrllimited[:] = 0  # a huge control is then ignored with a warning (BADCTRL)
    H = 6
    states = np.zeros((6, 4))
    states[1, 2] = 1e12  # BADQVEL in the first step: MuJoCo resets the state
    actions = np.zeros((6, H, 1))
    actions[2, 3] = 1e30  # BADCTRL at step 3
    actions[3, H - 1] = 1e30  # ... in the last step: seen through the extra sub-step
    actions[4, 2] = np.nan  # never reaches MuJoCo
    for frame_skip in (1, 2):
        model = MujocoModel(raw, frame_skip=frame_skip, on_warning="nan")
        out = model.rollout(states, actions)
        assert model.last_warnings == ("", "BADQVEL", "BADCTRL", "BADCTRL", "non-finite input", "")
        np.testing.assert_array_equal(model.last_warning_steps, [H, 0, 3, H - 1, 2, H])
        for row, first in enumerate(model.last_warning_steps):
            assert np.isnan(out[row, first:]).all() and np.isfinite(out[row, :first]).all()
        # A warning in one row does not leak into the others (each rollout clears the counters).
        np.testing.assert_array_equal(out[5], model.rollout(states[5], actions[5]))
        np.testing.assert_array_equal(out[0], out[5])
        strict = MujocoModel(raw, frame_skip=frame_skip)
        with pytest.raises(UnstableSimulationError, match=r"BADCTRL.*at step 3 of the rollout.*row 1"):
            strict.rollout(states[[0, 2]], actions[[0, 2]])
        with pytest.raises(UnstableSimulationError, match=r"BADQVEL.*at step 0.*row 1"):
            strict.rollout(states[:2], actions[:2])
        with pytest.raises(ValueError, match=r"expected finite values.*at step 2 of row 0"):
            strict.rollout(states[4], actions[4])


def test_rollout_input_errors(pendulum_env):
    model = MujocoModel.from_env(pendulum_env)
    with pytest.raises(TypeError, match="numpy arrays"):
        model.rollout(torch.zeros(4), torch.zeros(3, 1))
    with pytest.raises(ValueError, match=r"states: expected shape \[4\]"):
        model.rollout(np.zeros(3), np.zeros((2, 1)))
    with pytest.raises(ValueError, match=r"actions: expected shape \[horizon, 1\]"):
        model.rollout(np.zeros(4), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="horizon >= 1"):
        model.rollout(np.zeros(4), np.zeros((0, 1)))
    with pytest.raises(ValueError, match="batch size of states"):
        model.rollout(np.zeros((2, 4)), np.zeros((3, 5, 1)))
    with pytest.raises(ValueError, match="expected shape \\[batch, horizon, 1\\]"):
        model.rollout(np.zeros((2, 4)), np.zeros((5, 1)))
    with pytest.raises(ValueError, match="nthread"):
        MujocoModel.from_env(pendulum_env, nthread=0)
