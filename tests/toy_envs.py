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


class BoundedDriftEnv(gym.Env):
    """A point pushed by its action, ended when it leaves the unit strip: a known termination rule.

    Observation ``x [2]``; action ``a`` in Box ``[-1, 1]^2``; ``x' = x + 0.2 a``; reward
    ``-(|x|^2 + 0.1 |a|^2)`` (a fixed quadratic of the state before the step); terminated when
    ``|x'_0| > 1`` (:meth:`terminated`); truncated after ``horizon`` steps. Starts uniform in
    ``[-0.5, 0.5]^2``.
    """

    metadata = {"render_modes": []}
    STEP = 0.2

    def __init__(self, horizon=100):
        self.horizon = int(horizon)
        self.observation_space = spaces.Box(-np.inf, np.inf, (2,), np.float64)
        self.action_space = spaces.Box(-1.0, 1.0, (2,), np.float64)

    @staticmethod
    def reward(obs, action, next_obs=None):
        obs, action = np.asarray(obs, dtype=np.float64), np.asarray(action, dtype=np.float64)
        return -((obs**2).sum(-1) + 0.1 * (action**2).sum(-1))

    @staticmethod
    def terminated(obs, action, next_obs):
        return np.abs(np.asarray(next_obs)[..., 0]) > 1.0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.t = 0
        self.x = self.np_random.uniform(-0.5, 0.5, 2)
        return self.x.copy(), {}

    def step(self, action):
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        nxt = self.x + self.STEP * a
        reward = float(self.reward(self.x, a))
        terminated = bool(self.terminated(self.x, a, nxt))
        self.x, self.t = nxt, self.t + 1
        return nxt.copy(), reward, terminated, self.t >= self.horizon and not terminated, {}


if "test/BoundedDrift-v0" not in gym.registry:
    gym.register("test/BoundedDrift-v0", entry_point=BoundedDriftEnv)
