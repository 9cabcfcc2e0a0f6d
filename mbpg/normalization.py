"""Running normalisation of observations and rewards, kept where it cannot get lost.

Observation statistics live inside the policy (:meth:`attach_observation_normalizer`), as buffers of
a module: they are saved and loaded with the policy's ``state_dict``, and every user of the policy —
evaluation, imitation, a planner's comparison plot — sees the same inputs as training did. (An
environment wrapper such as Stable-Baselines3's ``VecNormalize`` keeps them apart from the policy,
and a policy evaluated or reloaded without them silently sees other inputs.)

Reward scaling divides rewards by the running standard deviation of the discounted return, as
``gymnasium.wrappers.NormalizeReward`` and SB3 do (Engstrom et al. 2020, "Implementation matters in
deep policy gradients", Sec. 3); it is applied by the learner to the batch it learns from, so the
environment and every evaluation keep the true rewards.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn


class RunningNormalizer(nn.Module):
    """``clip((x - mean) / sqrt(var + eps), -clip, +clip)`` with running mean and variance.

    Statistics combine batches exactly (Chan, Golub & LeVeque 1979, the parallel form of
    Welford's update): ``update(x [B, dim])``. The buffers ``mean``, ``var``, ``count`` are part of
    the ``state_dict``.
    """

    def __init__(
        self, dim: int, *, clip: float = 10.0, epsilon: float = 1e-8, dtype: Any = torch.float64
    ) -> None:
        super().__init__()
        if not clip > 0:
            raise ValueError(f"clip: expected a positive number, got {clip}")
        self.clip = float(clip)
        self.epsilon = float(epsilon)
        self.register_buffer("mean", torch.zeros(dim, dtype=dtype))
        self.register_buffer("var", torch.ones(dim, dtype=dtype))
        self.register_buffer("count", torch.zeros((), dtype=dtype))

    @torch.no_grad()
    def update(self, x: Any) -> None:
        """Fold the rows of ``x [B, dim]`` into the statistics."""
        x = torch.as_tensor(np.asarray(x), dtype=self.mean.dtype).reshape(-1, self.mean.shape[0])
        n = x.shape[0]
        if n == 0:
            return
        if not torch.isfinite(x).all():
            raise ValueError("x: expected finite observations to normalise, got NaN or inf")
        batch_mean = x.mean(0)
        batch_var = x.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean += delta * n / total
        self.var.copy_((self.var * self.count + batch_var * n + delta**2 * self.count * n / total) / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = (x - self.mean.to(x.dtype)) / torch.sqrt(self.var.to(x.dtype) + self.epsilon)
        return y.clamp(-self.clip, self.clip)


def attach_observation_normalizer(policy: nn.Module, *, clip: float = 10.0) -> RunningNormalizer:
    """Give ``policy`` (a torch policy with a Box observation space) a :class:`RunningNormalizer`
    applied in its ``features``; returns it (the existing one if the policy has one already)."""
    existing = getattr(policy, "obs_normalizer", None)
    if existing is not None:
        return existing
    if not isinstance(policy.observation_space, spaces.Box):
        raise TypeError(
            f"observation normalisation needs a Box observation space, got {policy.observation_space!r}"
        )
    policy.obs_normalizer = RunningNormalizer(policy.obs_dim, clip=clip)
    return policy.obs_normalizer


class ReturnScaler:
    """Scales rewards by the running std of each environment's discounted return.

    ``scale(rewards [T, N], dones [T, N], valid [T, N]) -> rewards / sqrt(var(G) + eps)`` where
    ``G_t = discount * G_{t-1} (1 - done_{t-1}) + r_t`` runs on across batches.
    """

    def __init__(self, num_envs: int, *, discount: float, epsilon: float = 1e-8) -> None:
        self.discount = discount
        self.epsilon = epsilon
        self.returns = np.zeros(num_envs)
        self.stats = RunningNormalizer(1, clip=np.inf)

    def scale(self, rewards: np.ndarray, dones: np.ndarray, valid: np.ndarray) -> np.ndarray:
        seen = []
        for t in range(len(rewards)):
            self.returns = np.where(valid[t], self.discount * self.returns + rewards[t], self.returns)
            seen.append(self.returns[valid[t]])
            self.returns = np.where(dones[t] & valid[t], 0.0, self.returns)
        self.stats.update(np.concatenate(seen)[:, None])
        return rewards / np.sqrt(float(self.stats.var[0]) + self.epsilon)

    def state(self) -> dict[str, Any]:
        return {"returns": torch.as_tensor(self.returns), "stats": self.stats.state_dict()}

    def load_state(self, state: dict[str, Any]) -> None:
        self.returns = state["returns"].numpy().copy()
        self.stats.load_state_dict(state["stats"])
