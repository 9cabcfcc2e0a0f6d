"""Critics shared by the actor-critic learners: a state-value network and an action-value network.

Built with the same orthogonal initialisation as the policies (hidden gain sqrt(2); output gain 1
for values, as CleanRL and Stable-Baselines3 do for their critics).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from mbpg import estimators as est
from mbpg.policies._common import ACTIVATIONS, check_hidden_sizes, mlp, resolve_dtype, run_mlp
from mbpg.rollout import Batch
from mbpg.spaces import flat_dim, obs_to_tensor


def _activation(name: str) -> type[nn.Module]:
    if name not in ACTIVATIONS:
        raise ValueError(f"activation: expected one of {sorted(ACTIVATIONS)}, got {name!r}")
    return ACTIVATIONS[name]


class ValueNetwork(nn.Module):
    """``V(s)``: observations (numpy or torch, ``[B, ...]``) -> values ``[B]``.

    ``normalizer`` (a module on ``[B, obs_dim]``, e.g. the policy's ``obs_normalizer``) is applied to
    the inputs; it is shared, not copied, so actor and critic see the same normalised observations.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        *,
        hidden_sizes: Any = (64, 64),
        activation: str = "tanh",
        dtype: Any = torch.float32,
        normalizer: nn.Module | None = None,
    ) -> None:
        super().__init__()
        self.observation_space = observation_space
        self.normalizer = normalizer
        self._box_dim = flat_dim(observation_space) if isinstance(observation_space, spaces.Box) else None
        self.net = mlp(
            flat_dim(observation_space),
            check_hidden_sizes(hidden_sizes),
            1,
            activation=_activation(activation),
            output_gain=1.0,
            dtype=resolve_dtype(dtype),
        )

    def forward(self, obs: Any) -> torch.Tensor:
        dtype = self.net[0].weight.dtype
        if isinstance(obs, torch.Tensor) and self._box_dim is not None:
            # Learner internals (PPO's minibatches): what obs_to_tensor does to a Box batch, minus
            # its space inspection per call.
            x = obs.reshape(-1, self._box_dim).to(dtype)
        else:
            x = obs_to_tensor(self.observation_space, obs, dtype=dtype)[0]
        if self.normalizer is not None:
            x = self.normalizer(x)
        return run_mlp(self.net, x).squeeze(-1)


class QNetwork(nn.Module):
    """``Q(s, a)`` for Box actions: ``obs [B, ...]``, ``actions [B, act_dim]`` -> ``[B]``."""

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Box,
        *,
        hidden_sizes: Any = (256, 256),
        activation: str = "relu",
        dtype: Any = torch.float32,
    ) -> None:
        super().__init__()
        if not isinstance(action_space, spaces.Box):
            raise TypeError(
                f"action_space: a Q-network on (s, a) needs a Box action space, got {action_space!r}"
            )
        self.observation_space = observation_space
        self._box_dim = flat_dim(observation_space) if isinstance(observation_space, spaces.Box) else None
        self.net = mlp(
            flat_dim(observation_space) + flat_dim(action_space),
            check_hidden_sizes(hidden_sizes),
            1,
            activation=_activation(activation),
            output_gain=1.0,
            dtype=resolve_dtype(dtype),
        )

    def forward(self, obs: Any, actions: torch.Tensor) -> torch.Tensor:
        dtype = self.net[0].weight.dtype
        if isinstance(obs, torch.Tensor) and self._box_dim is not None:
            # Replay minibatches (tensors of a Box space): what obs_to_tensor does to them, minus its
            # space inspection on every call (several calls per gradient step).
            x = obs.reshape(-1, self._box_dim).to(dtype)
        else:
            x = obs_to_tensor(self.observation_space, obs, dtype=dtype)[0]
        return self.net(torch.cat([x, actions.to(dtype).reshape(len(x), -1)], dim=-1)).squeeze(-1)


def gae_from_critic(
    critic: ValueNetwork, batch: Batch, *, discount: float, gae_lambda: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(advantages, returns, values)``, each ``[T, N]``, of a step-mode batch under ``critic``.

    The values of observations and of true next observations come from one batched forward pass;
    :func:`mbpg.estimators.gae` then bootstraps through time limits and cuts at terminal states.
    """
    T, N = batch.rewards.shape
    shape = (T * N, *batch.obs.shape[2:])
    with torch.no_grad():
        both = np.concatenate([batch.obs.reshape(shape), batch.next_obs.reshape(shape)])
        v = critic(torch.as_tensor(both)).double().numpy()
    values, next_values = v[: T * N].reshape(T, N), v[T * N :].reshape(T, N)
    adv, ret = est.gae(
        batch.rewards,
        values,
        next_values,
        batch.terminated,
        batch.truncated,
        discount=discount,
        gae_lambda=gae_lambda,
    )
    return adv, ret, values
