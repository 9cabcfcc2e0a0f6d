"""Tiny environments with hand-computable returns, for the rollout and experiment tests."""

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class CountingEnv(gym.Env):
    """Episode length L drawn at reset from ``lengths``; reward t+1 at step t; return L(L+1)/2.

    Observation ``[t, L]``; the action (Box [-1, 1]) is echoed in ``info["action"]``.
    ``nan_at`` makes the observation NaN at that step, to test error reporting.
    """

    metadata = {"render_modes": []}

    def __init__(self, lengths=(2, 3, 5), nan_at=None):
        self.lengths = tuple(lengths)
        self.nan_at = nan_at
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (1,), np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.L = int(self.np_random.choice(self.lengths))
        return np.array([0.0, self.L]), {}

    def step(self, action):
        assert self.action_space.contains(np.asarray(action)), action
        reward = float(self.t + 1)
        self.t += 1
        obs = np.array([float(self.t), float(self.L)])
        if self.nan_at is not None and self.t == self.nan_at:
            obs[0] = np.nan
        return obs, reward, self.t >= self.L, False, {"action": np.asarray(action)}


if "test/Counting-v0" not in gym.registry:
    gym.register("test/Counting-v0", entry_point=CountingEnv)
