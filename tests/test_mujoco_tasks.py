"""mbpg.models.mujoco_tasks against the real gymnasium MuJoCo envs.

Every task is stepped with random actions from its resets, each reset moved to a random state
nearby and stepped once (seeded), and the functions are compared with the env's reward, ``terminated``,
observation and the ``(qpos, qvel)`` before and after each step.
"""

from __future__ import annotations

import functools
import pickle

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.envs.mujoco.hopper_v5 import HopperEnv

from mbpg.models import SUPPORTED_TASKS, TaskFunctions, task_functions

N_STEPS = 300
EXACT = dict(rtol=1e-10, atol=1e-10)


@functools.cache
def _transitions(env_id: str, seed: int = 0, **kwargs):
    """``(task functions, data)`` of ``N_STEPS`` random transitions of ``gymnasium.make(env_id, **kwargs)``.

    data: ``S, A, S2`` (state before, action, state after), ``O, O2`` (observations), ``R``
    (rewards), ``T`` (terminated).
    """
    env = gym.make(env_id, **kwargs)
    u = env.unwrapped
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)

    def reset():
        """Reset, move to a random state nearby and take one step there: its observation."""
        while True:
            env.reset(seed=int(rng.integers(1 << 30)))
            qpos = u.data.qpos + rng.uniform(-0.05, 0.05, u.model.nq)
            qvel = u.data.qvel + rng.normal(0.0, 0.5, u.model.nv)
            if env_id.startswith("Reacher"):
                qvel[2:] = 0.0  # the target is at rest (the env's reset sets it so)
            u.set_state(qpos, qvel)
            obs, _, terminated, _, _ = env.step(env.action_space.sample())
            if not terminated:
                return obs

    obs = reset()
    data = {k: [] for k in "S A S2 O O2 R T".split()}
    for t in range(N_STEPS):
        state = np.concatenate([u.data.qpos, u.data.qvel])
        action = env.action_space.sample()
        next_obs, reward, terminated, truncated, _ = env.step(action)
        for key, value in zip(
            "S A S2 O O2 R T".split(),
            (state, action, np.concatenate([u.data.qpos, u.data.qvel]), obs, next_obs, reward, terminated),
            strict=True,
        ):
            data[key].append(value)
        obs = next_obs
        if terminated or truncated or t % 50 == 49:
            obs = reset()
    tf = task_functions(env)
    env.close()
    return tf, {k: np.array(v) for k, v in data.items()}


def _mae_corr(approx: np.ndarray, exact: np.ndarray) -> tuple[float, float]:
    return float(np.mean(np.abs(approx - exact))), float(np.corrcoef(approx, exact)[0, 1])


# Per task: which observation columns ``observe`` cannot reproduce exactly, and how close it is.
# InvertedDoublePendulum's last column is the constraint force (written as 0); Reacher's
# fingertip - target pair is of the last RK4 stage in the env; Ant's contact forces are written as 0.
_OBSERVE_INEXACT = {
    "InvertedDoublePendulum-v5": (slice(8, 9), None),
    "Reacher-v5": (slice(8, 10), 5e-3),
    "Ant-v5": (slice(27, None), None),
}


@pytest.mark.parametrize("env_id", SUPPORTED_TASKS)
def test_state_functions_against_the_env(env_id):
    tf, d = _transitions(env_id)
    assert isinstance(tf, TaskFunctions) and tf.env_id == env_id
    assert tf.state_dim == d["S"].shape[1] and tf.obs_dim == d["O"].shape[1]
    reward = tf.state_reward(d["S"], d["A"], d["S2"])
    terminated = tf.state_termination(d["S"], d["A"], d["S2"])
    assert reward.shape == (N_STEPS,) and terminated.dtype == bool
    if tf.state_reward_is_exact:
        np.testing.assert_allclose(reward, d["R"], **EXACT)
        np.testing.assert_array_equal(terminated, d["T"])
    elif env_id in ("InvertedDoublePendulum-v5", "Reacher-v5"):
        # The env reads body/site positions of MuJoCo's last RK4 stage, these the final qpos:
        # measured max abs errors 8e-5 (InvertedDoublePendulum) and 1.3e-3 (Reacher; mean 1.3e-5).
        np.testing.assert_allclose(reward, d["R"], rtol=0, atol=5e-3)
        # the tip's y of the final qpos is nowhere closer than 2.6e-4 to the y <= 1 boundary
        np.testing.assert_array_equal(terminated, d["T"])
    else:  # Ant: the contact cost is left out and the torso's x is that of the final qpos
        mae, corr = _mae_corr(reward, d["R"])
        assert mae < 0.02 and corr > 0.999, (mae, corr)  # measured 0.005 and 0.9999
        np.testing.assert_array_equal(terminated, d["T"])
    if tf.can_terminate:
        assert d["T"].any(), "the test should see terminations"


@pytest.mark.parametrize("env_id", SUPPORTED_TASKS)
def test_observation_functions_against_the_env(env_id):
    tf, d = _transitions(env_id)
    reward = tf.reward(d["O"], d["A"], d["O2"])
    terminated = tf.termination(d["O"], d["A"], d["O2"])
    np.testing.assert_array_equal(terminated, d["T"])
    if tf.reward_is_exact:
        np.testing.assert_allclose(reward, d["R"], **EXACT)
    else:
        mae, corr = _mae_corr(reward, d["R"])
        # The x velocity estimated by the mean observed qvel[0] (locomotion), the RK4 stage offset
        # and the velocity clip (InvertedDoublePendulum). Measured (mean abs error, correlation):
        # InvertedDoublePendulum 1.2e-5, 1.0; Swimmer 0.0036, 0.9997; HalfCheetah 0.14, 0.971;
        # Hopper 0.0017, 0.99997; Walker2d 0.0079, 0.9997; Ant 0.060, 0.9948 (reward std 0.4 to 4).
        max_mae, min_corr = {
            "InvertedDoublePendulum-v5": (1e-4, 0.99999),
            "Swimmer-v5": (0.01, 0.998),
            "HalfCheetah-v5": (0.25, 0.93),
            "Hopper-v5": (0.01, 0.9995),
            "Walker2d-v5": (0.02, 0.999),
            "Ant-v5": (0.15, 0.98),
        }[env_id]
        assert mae < max_mae and corr > min_corr, (mae, corr)


@pytest.mark.parametrize("env_id", SUPPORTED_TASKS)
def test_observe_and_state_from_obs(env_id):
    tf, d = _transitions(env_id)
    obs = tf.observe(d["S2"])
    exact = np.ones(tf.obs_dim, dtype=bool)
    if env_id in _OBSERVE_INEXACT:
        columns, atol = _OBSERVE_INEXACT[env_id]
        exact[columns] = False
        if atol is not None:
            np.testing.assert_allclose(obs[:, columns], d["O2"][:, columns], rtol=0, atol=atol)
    np.testing.assert_allclose(obs[:, exact], d["O2"][:, exact], **EXACT)
    # state_from_obs recovers the state up to what the observation leaves out: hidden positions
    # (0), clipped velocities, angles modulo 2 pi, Reacher's target velocity (0, as in the data).
    state = tf.state_from_obs(d["O2"])
    assert state.shape == d["S2"].shape
    np.testing.assert_allclose(tf.observe(state)[:, exact], d["O2"][:, exact], **EXACT)
    expected = d["S2"].copy()
    nq = tf.nq
    if env_id in ("Swimmer-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5"):
        expected[:, : {"Swimmer-v5": 2, "Ant-v5": 2}.get(env_id, 1)] = 0.0
    if env_id in ("Hopper-v5", "Walker2d-v5", "InvertedDoublePendulum-v5"):
        expected[:, nq:] = np.clip(expected[:, nq:], -10, 10)
    if env_id == "InvertedDoublePendulum-v5":
        expected[:, 1:3] = np.angle(np.exp(1j * expected[:, 1:3]))
    if env_id == "Reacher-v5":
        expected[:, 0] = np.angle(np.exp(1j * expected[:, 0]))
    np.testing.assert_allclose(state, expected, rtol=1e-10, atol=1e-10)


@pytest.mark.parametrize(
    ("env_id", "kwargs"),
    [
        ("InvertedDoublePendulum-v5", {"healthy_reward": 3.0}),
        ("Reacher-v5", {"reward_dist_weight": 0.5, "reward_control_weight": 3.0}),
        ("Swimmer-v5", {"forward_reward_weight": 2.0, "ctrl_cost_weight": 0.1}),
        ("HalfCheetah-v5", {"forward_reward_weight": 2.0, "ctrl_cost_weight": 0.5, "frame_skip": 3}),
        (
            "Hopper-v5",
            {
                "healthy_reward": 2.5,
                "healthy_z_range": (0.9, float("inf")),
                "healthy_angle_range": (-0.3, 0.3),
                "ctrl_cost_weight": 0.1,
            },
        ),
        ("Walker2d-v5", {"healthy_z_range": (1.0, 2.0), "forward_reward_weight": 0.5}),
        ("Ant-v5", {"healthy_z_range": (0.3, 1.0), "ctrl_cost_weight": 0.1, "healthy_reward": 0.5}),
    ],
)
def test_non_default_kwargs_are_honored(env_id, kwargs):
    tf, d = _transitions(env_id, **kwargs)
    default, _ = _transitions(env_id)
    for name, value in kwargs.items():
        if name in tf.options:
            assert tf.options[name] == value
    if "frame_skip" in kwargs:
        assert tf.dt == pytest.approx(default.dt * kwargs["frame_skip"] / 5)
    reward = tf.state_reward(d["S"], d["A"], d["S2"])
    if tf.state_reward_is_exact:
        np.testing.assert_allclose(reward, d["R"], **EXACT)
    elif env_id == "Ant-v5":
        assert _mae_corr(reward, d["R"])[0] < 0.02  # measured 0.005
    else:
        np.testing.assert_allclose(reward, d["R"], rtol=0, atol=5e-3)
    np.testing.assert_array_equal(tf.state_termination(d["S"], d["A"], d["S2"]), d["T"])
    np.testing.assert_array_equal(tf.termination(d["O"], d["A"], d["O2"]), d["T"])
    if env_id == "Reacher-v5":
        np.testing.assert_allclose(tf.reward(d["O"], d["A"], d["O2"]), d["R"], **EXACT)
    # The default functions give other rewards on the same transitions.
    assert not np.allclose(default.state_reward(d["S"], d["A"], d["S2"]), d["R"], rtol=1e-3, atol=1e-3)


@pytest.mark.parametrize("env_id", ["Swimmer-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5", "Ant-v5"])
def test_observed_positions_make_the_forward_reward_exact(env_id):
    tf, d = _transitions(env_id, exclude_current_positions_from_observation=False)
    assert tf.obs_dim == tf.state_dim + (78 if env_id == "Ant-v5" else 0)
    np.testing.assert_allclose(tf.observe(d["S2"])[:, : tf.state_dim], d["O2"][:, : tf.state_dim], **EXACT)
    reward = tf.reward(d["O"], d["A"], d["O2"])
    if env_id == "Ant-v5":  # the torso's x of the last RK4 stage: measured mean abs error 0.005
        assert not tf.reward_is_exact
        assert _mae_corr(reward, d["R"])[0] < 0.02
    else:
        # Hopper's is not exact in general (its healthy_state_range check on velocities beyond
        # the observation's clip), but is on these transitions.
        assert tf.reward_is_exact == (env_id != "Hopper-v5")
        np.testing.assert_allclose(reward, d["R"], **EXACT)


def test_hopper_without_termination():
    tf, d = _transitions("Hopper-v5", terminate_when_unhealthy=False)
    assert not tf.can_terminate and not d["T"].any()
    assert not tf.termination(d["O"], d["A"], d["O2"]).any()
    assert not tf.state_termination(d["S"], d["A"], d["S2"]).any()
    np.testing.assert_allclose(tf.state_reward(d["S"], d["A"], d["S2"]), d["R"], **EXACT)
    # unhealthy steps happen and earn no healthy reward
    assert (d["R"] < 0.5).any()


def test_ant_without_contact_forces_in_the_observation():
    tf = task_functions("Ant-v5", include_cfrc_ext_in_observation=False)
    assert tf.obs_dim == 27 and tf.options["include_cfrc_ext_in_observation"] is False
    _, d = _transitions("Ant-v5", include_cfrc_ext_in_observation=False)
    assert tf.reward(d["O"], d["A"], d["O2"]).shape == (N_STEPS,)
    np.testing.assert_allclose(tf.observe(d["S2"]), d["O2"], **EXACT)


@pytest.mark.parametrize("env_id", SUPPORTED_TASKS)
def test_numpy_and_torch_agree_and_keep_the_dtype(env_id):
    tf, d = _transitions(env_id)
    rows = slice(0, 40)
    action = d["A"][rows].astype(np.float64)  # float32 from the action space: the same sums below
    obs_args = (d["O"][rows], action, d["O2"][rows])
    state_args = (d["S"][rows], action, d["S2"][rows])
    pairs = [
        (tf.reward, obs_args),
        (tf.termination, obs_args),
        (tf.state_reward, state_args),
        (tf.state_termination, state_args),
        (tf.observe, (d["S2"][rows],)),
        (tf.state_from_obs, (d["O2"][rows],)),
    ]
    for fn, args in pairs:
        expected = fn(*args)
        got = fn(*(torch.as_tensor(a) for a in args))
        assert isinstance(got, torch.Tensor)
        np.testing.assert_allclose(got.numpy(), expected, rtol=1e-12, atol=1e-12)
        out32 = fn(*(a.astype(np.float32) for a in args))
        t32 = fn(*(torch.as_tensor(a, dtype=torch.float32) for a in args))
        if expected.dtype == bool:
            assert out32.dtype == bool and t32.dtype == torch.bool
        else:
            assert out32.dtype == np.float32 and t32.dtype == torch.float32
            np.testing.assert_allclose(out32, expected, rtol=1e-3, atol=1e-3)
            np.testing.assert_allclose(t32.numpy(), out32, rtol=1e-5, atol=1e-5)
        # one row and extra leading axes
        one = fn(*(a[0] for a in args))
        assert np.shape(one) == np.shape(expected[0])
        np.testing.assert_allclose(one, expected[0], rtol=1e-12, atol=1e-12)
        many = fn(*(a.reshape(4, 10, -1) for a in args))
        np.testing.assert_allclose(many.reshape(expected.shape), expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("env_id", [t for t in SUPPORTED_TASKS if t != "InvertedPendulum-v5"])
def test_torch_gradients(env_id):
    tf, d = _transitions(env_id)
    rows = slice(0, 3)
    for fn, args in (
        (tf.reward, (d["O"], d["A"], d["O2"])),
        (tf.state_reward, (d["S"], d["A"], d["S2"])),
    ):
        inputs = tuple(torch.tensor(a[rows], dtype=torch.float64, requires_grad=True) for a in args)
        assert torch.autograd.gradcheck(fn, inputs, fast_mode=True)
        fn(*inputs).sum().backward()
        _, action, after = inputs
        assert after.grad is not None and torch.isfinite(after.grad).all() and (after.grad != 0).any()
        if env_id == "InvertedDoublePendulum-v5":  # no control cost
            assert action.grad is None
        else:
            np.testing.assert_allclose(
                action.grad, -2 * tf.options.get("ctrl_cost_weight", 1.0) * action.detach()
            )
    # the observation map is differentiable too
    state = torch.tensor(d["S2"][rows], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(tf.observe, (state,), fast_mode=True)


def test_inverted_pendulum_reward_is_its_alive_indicator():
    tf, d = _transitions("InvertedPendulum-v5")
    np.testing.assert_array_equal(tf.reward(d["O"], d["A"], d["O2"]), 1.0 - d["T"])
    bad = d["O2"][:2].copy()
    bad[0, 2] = np.nan
    assert list(tf.termination(d["O"][:2], d["A"][:2], bad)) == [True, bool(d["T"][1])]


@pytest.mark.parametrize("env_id", SUPPORTED_TASKS)
def test_task_functions_pickle(env_id):
    tf, d = _transitions(env_id)
    again = pickle.loads(pickle.dumps(tf))
    assert again.env_id == tf.env_id and again.note == tf.note
    np.testing.assert_array_equal(again.reward(d["O"], d["A"], d["O2"]), tf.reward(d["O"], d["A"], d["O2"]))
    np.testing.assert_array_equal(again.observe(d["S"]), tf.observe(d["S"]))


def test_lookup_by_id_and_through_wrappers():
    tf = task_functions("HalfCheetah-v5", ctrl_cost_weight=0.25)
    assert tf.env_id == "HalfCheetah-v5" and tf.options["ctrl_cost_weight"] == 0.25
    env = gym.wrappers.ClipAction(gym.make("Hopper-v5", healthy_reward=2.0))
    assert task_functions(env).options["healthy_reward"] == 2.0
    assert set(SUPPORTED_TASKS) >= {
        "InvertedPendulum-v5",
        "InvertedDoublePendulum-v5",
        "Reacher-v5",
        "Swimmer-v5",
        "HalfCheetah-v5",
        "Hopper-v5",
    }


def test_refusals():
    with pytest.raises(
        ValueError, match=r"expected one of .*InvertedPendulum-v5, .*HalfCheetah-v5.*CartPole-v1"
    ):
        task_functions(gym.make("CartPole-v1"))
    with pytest.raises(ValueError, match="HalfCheetah-v4"):
        task_functions("HalfCheetah-v4")
    with pytest.raises(ValueError, match="NoSuchEnv-v0"):
        task_functions("NoSuchEnv-v0")
    with pytest.raises(TypeError, match="kwargs"):
        task_functions(gym.make("Hopper-v5"), ctrl_cost_weight=1.0)
    with pytest.raises(TypeError, match="gymnasium.Env"):
        task_functions(3)
    with pytest.raises(ValueError, match="spec None"):
        task_functions(HopperEnv())  # not made by gymnasium.make: no constructor arguments to read
    with pytest.raises(ValueError, match="xml_file='hopper.xml'"):
        task_functions("HalfCheetah-v5", xml_file="hopper.xml")
    with pytest.raises(ValueError, match="main_body"):
        task_functions("Ant-v5", main_body=2)
    tf = task_functions("Hopper-v5")
    obs, action = np.zeros((5, 11)), np.zeros((5, 3))
    with pytest.raises(ValueError, match=r"next_obs: expected shape \[\.\.\., 11\], got shape \(5, 12\)"):
        tf.reward(obs, action, np.zeros((5, 12)))
    with pytest.raises(ValueError, match=r"action: expected shape \[\.\.\., 3\]"):
        tf.reward(obs, np.zeros((5, 2)), obs)
    with pytest.raises(ValueError, match="leading"):
        tf.reward(obs, np.zeros((4, 3)), obs)
    with pytest.raises(TypeError, match="obs: ndarray.*action: Tensor"):
        tf.reward(obs, torch.zeros(5, 3), obs)
