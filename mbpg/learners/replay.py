"""Replay buffers of the off-policy learners: a ring buffer of transitions and a real/model mixture.

* :class:`ReplayBuffer` — the ring buffer of :class:`~mbpg.learners.DDPG` and
  :class:`~mbpg.learners.TD3` (numpy arrays, float32; minibatches come back as torch tensors).
* :class:`MixedReplay` — the inner learner's buffer under :class:`~mbpg.learners.DynaPG`: real
  transitions in one :class:`ReplayBuffer`, model rollouts in another, minibatches drawn from both
  in a fixed ratio.

Both have ``size``, ``add(obs, actions, rewards, next_obs, terminated)``,
``sample(batch_size, rng) -> (obs, actions, rewards, next_obs, terminated)`` and
``state()`` / ``load_state(state)`` for checkpoints.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch


class ReplayBuffer:
    """A ring buffer of transitions (numpy): ``obs, actions, rewards, next_obs, terminated``."""

    def __init__(self, capacity: int, obs_shape: tuple[int, ...], act_dim: int) -> None:
        self.capacity = capacity
        self.obs = np.zeros((capacity, *obs_shape), dtype=np.float32)
        self.next_obs = np.zeros((capacity, *obs_shape), dtype=np.float32)
        self.actions = np.zeros((capacity, act_dim), dtype=np.float32)
        self.rewards = np.zeros(capacity, dtype=np.float32)
        self.terminated = np.zeros(capacity, dtype=np.float32)
        self.size = 0
        self.pos = 0

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        """Append ``M`` transitions (leading axis); past ``capacity`` the oldest are overwritten."""
        count = len(rewards)
        if count == 0:
            return
        if count > self.capacity:  # only the newest rows fit
            obs, actions, rewards, next_obs, terminated = (
                x[-self.capacity :] for x in (obs, actions, rewards, next_obs, terminated)
            )
            self.pos = (self.pos + count - self.capacity) % self.capacity
            count = self.capacity
        idx = (self.pos + np.arange(count)) % self.capacity
        self.obs[idx] = obs
        self.actions[idx] = actions
        self.rewards[idx] = rewards
        self.next_obs[idx] = next_obs
        self.terminated[idx] = terminated
        self.pos = int((self.pos + count) % self.capacity)
        self.size = min(self.size + count, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        """``batch_size`` stored rows drawn uniformly with replacement with ``rng``: ``(obs, actions,
        rewards, next_obs, terminated)`` as float32 tensors (leading axis ``batch_size``)."""
        idx = rng.integers(0, self.size, size=batch_size)
        return tuple(
            torch.as_tensor(x[idx])
            for x in (self.obs, self.actions, self.rewards, self.next_obs, self.terminated)
        )

    def state(self) -> dict[str, Any]:
        """The stored rows (tensors) and the write position, for a checkpoint."""
        n = self.size
        return {
            "obs": torch.as_tensor(self.obs[:n]),
            "actions": torch.as_tensor(self.actions[:n]),
            "rewards": torch.as_tensor(self.rewards[:n]),
            "next_obs": torch.as_tensor(self.next_obs[:n]),
            "terminated": torch.as_tensor(self.terminated[:n]),
            "pos": self.pos,
        }

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state` returned (into a buffer of at least that many rows)."""
        n = len(state["rewards"])
        for name in ("obs", "actions", "rewards", "next_obs", "terminated"):
            getattr(self, name)[:n] = state[name].numpy()
        self.size, self.pos = n, int(state["pos"])


class MixedReplay:
    """The inner learner's replay buffer under DynaPG: real transitions are added to ``real``;
    minibatches are ``round(real_ratio * B)`` real rows and the rest model rows (all real while
    the model buffer is empty). ``size`` is the real size, so the inner learner's warm-up checks
    count real data."""

    def __init__(self, real: ReplayBuffer, model: ReplayBuffer, real_ratio: float) -> None:
        self.real, self.model, self.real_ratio = real, model, float(real_ratio)

    @property
    def size(self) -> int:
        return self.real.size

    def add(self, obs, actions, rewards, next_obs, terminated) -> None:
        self.real.add(obs, actions, rewards, next_obs, terminated)

    def sample(self, batch_size: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        if self.model.size == 0:
            return self.real.sample(batch_size, rng)
        num_real = int(round(self.real_ratio * batch_size))
        if num_real == 0:
            return self.model.sample(batch_size, rng)
        if num_real == batch_size:
            return self.real.sample(batch_size, rng)
        real = self.real.sample(num_real, rng)
        model = self.model.sample(batch_size - num_real, rng)
        return tuple(torch.cat([a, b]) for a, b in zip(real, model, strict=True))

    def state(self) -> dict[str, Any]:
        return {"real": self.real.state(), "model": self.model.state()}

    def load_state(self, state: dict[str, Any]) -> None:
        self.real.load_state(state["real"])
        self.model.load_state(state["model"])
