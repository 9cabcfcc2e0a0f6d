"""An outside client: Stable-Baselines3 trains on the registered envs without any adapter."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

import mbpg.envs  # noqa: F401  (registers the ids)

sb3 = pytest.importorskip("stable_baselines3")
torch = pytest.importorskip("torch")


@pytest.fixture(autouse=True)
def _one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def test_ppo_trains_on_linear_quadratic_through_gymnasium_make():
    env = gym.make("mbpg/LinearQuadratic-v0")
    model = sb3.PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=256)
    assert model.num_timesteps >= 256
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == env.action_space.shape and np.isfinite(action).all()
    obs, reward, *_ = env.step(action)
    assert np.isfinite(reward)


def test_ppo_trains_on_the_discrete_two_state_mdp():
    env = gym.make("mbpg/TwoState-v0")
    model = sb3.PPO("MlpPolicy", env, n_steps=64, batch_size=64, n_epochs=2, seed=0, device="cpu", verbose=0)
    model.learn(total_timesteps=128)
    action, _ = model.predict(env.reset(seed=0)[0], deterministic=True)
    assert env.action_space.contains(int(action))
