"""Linear policies: linear-Gaussian, softmax over linear features, and linear state feedback.

Scores (the gradients of ``log pi``; Silver, UCL RL lecture 7, "Policy Gradient", slides on the
softmax and Gaussian policies; Sutton & Barto 2018, Sec. 13.7):

* Linear-Gaussian ``a ~ N(W phi(s), diag(sigma^2))``:
  ``grad_W log pi(a|s) = diag(sigma^-2) (a - W phi(s)) phi(s)^T``  (``[act_dim, obs_dim]``).
* Softmax ``pi(a|s) ∝ exp(theta_a^T phi(s))``, rows ``theta_a`` of ``theta [n_actions, F]``:
  ``grad_theta log pi(a|s) = (onehot(a) - pi(.|s)) phi(s)^T``. This is the lecture's
  ``pi(s, a) ∝ exp(phi(s, a)^T theta)`` with ``phi(s, a) = phi(s) ⊗ onehot(a)``, whose score
  ``phi(s, a) - E_pi[phi(s, .)]`` is the same matrix flattened.
* Linear feedback ``u = -K (x - x_ref)`` is the deterministic policy of LQR (``K`` as returned by
  python-control's ``lqr``), learnable so that deterministic policy gradients (Silver et al. 2014)
  can refine it; ``grad_K u_i = -(x - x_ref) e_i^T``.

Linear policies default to float64: they are used for control, where a Riccati gain should not lose
digits on the way in and out.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from mbpg.interfaces import DeterministicPolicy, StochasticPolicy
from mbpg.policies._common import (
    CategoricalHead,
    GaussianHead,
    as_matrix,
    box_bounds,
    constructor_spec,
    initial_log_std,
    require_box_actions,
    require_discrete_actions,
    resolve_dtype,
)
from mbpg.spaces import flat_dim, obs_to_tensor


class LinearGaussianPolicy(GaussianHead, StochasticPolicy):
    """``a ~ N(W phi(s) (+ b), diag(sigma^2))`` with a learnable, state-independent ``log sigma``.

    ``phi(s)`` is the flattened Box observation, or the one-hot of a Discrete one (a tabular
    Gaussian). For LQR, ``W = -K`` (no bias, the default). ``W`` starts at zero unless ``gain``
    is given.

    Args:
        observation_space: Box or Discrete.
        action_space: Box (``act_dim = prod(shape)``).
        gain: initial ``W``, numpy ``[act_dim, obs_dim]``; zeros when None.
        std: initial standard deviation, a positive scalar or ``[act_dim]`` values.
        learn_std: when False ``log sigma`` is a buffer, not a parameter (so it is not in
            ``parameters()`` nor in ``parameters_to_vector``).
        bias: add a learnable bias ``b [act_dim]`` (zero-initialised).
        dtype: ``torch.float64`` (default) or ``torch.float32``.

    Parameters, in ``parameters()`` order (torch lists a module's own parameters before its
    children's): ``log_std`` if ``learn_std``, then ``linear.weight`` (W), then ``linear.bias`` if
    ``bias``. Actions are not clipped to the action space: the stored action
    must be the sampled one for ``log_prob`` to be its density.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        gain: Any = None,
        std: Any = 1.0,
        learn_std: bool = True,
        bias: bool = False,
        dtype: Any = torch.float64,
    ) -> None:
        super().__init__(observation_space, action_space)
        require_box_actions(action_space, policy="LinearGaussianPolicy", instead="SoftmaxPolicy")
        dtype = resolve_dtype(dtype)
        self.act_dim = flat_dim(action_space)
        self.linear = nn.Linear(self.obs_dim, self.act_dim, bias=bias, dtype=dtype)
        nn.init.zeros_(self.linear.weight)
        if bias:
            nn.init.zeros_(self.linear.bias)
        log_std = initial_log_std(std, self.act_dim, dtype=dtype)
        if learn_std:
            self.log_std = nn.Parameter(log_std)
        else:
            self.register_buffer("log_std", log_std)
        if gain is not None:
            self.gain = gain
        # The initial gain is not recorded: the weights travel in the state_dict.
        self._spec = constructor_spec(std=std, learn_std=learn_std, bias=bias, dtype=dtype)

    @property
    def gain(self) -> np.ndarray:
        """``W`` as a numpy float64 array ``[act_dim, obs_dim]`` (a copy)."""
        return self.linear.weight.detach().cpu().numpy().astype(np.float64)

    @gain.setter
    def gain(self, value: Any) -> None:
        arr = as_matrix(value, (self.act_dim, self.obs_dim), name="gain")
        with torch.no_grad():
            self.linear.weight.copy_(torch.as_tensor(arr, dtype=self.linear.weight.dtype))

    def _mean_std(self, obs: Any) -> tuple[torch.Tensor, torch.Tensor]:
        mean = self.linear(self.features(obs))
        return mean, self.log_std.exp().expand_as(mean)


class SoftmaxPolicy(CategoricalHead, StochasticPolicy):
    """``pi(a|s) = softmax_a(theta_a^T f(phi(s)) (+ b_a))`` over Discrete actions.

    ``phi(s)`` is the flattened Box observation or the one-hot of a Discrete one; with a Discrete
    observation space and no ``features`` this is the tabular softmax, ``theta[a, s]`` being the
    preference of action ``a`` in state ``s``. ``theta`` starts at zero (the uniform policy).

    Args:
        observation_space: Box or Discrete.
        action_space: Discrete (``n_actions = n``; distribution indices are ``0..n-1``, ``act``
            adds ``action_space.start``).
        features: optional callable mapping the tensor ``phi(s) [B, obs_dim]`` to features
            ``[B, F]`` with torch ops. A plain function is a fixed feature map; an ``nn.Module``
            becomes a submodule, so its parameters are learned with ``theta`` (and come first in
            ``parameters()``). ``F`` is read once at construction by calling it on one valid
            observation. Default: the identity, ``F = obs_dim``.
        bias: add a learnable per-action bias ``b [n_actions]``.
        dtype: ``torch.float64`` (default) or ``torch.float32``.

    ``theta`` is ``linear.weight [n_actions, F]``, also as numpy through :attr:`theta`.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        features: Callable[[torch.Tensor], torch.Tensor] | None = None,
        bias: bool = False,
        dtype: Any = torch.float64,
    ) -> None:
        super().__init__(observation_space, action_space)
        require_discrete_actions(
            action_space,
            policy="SoftmaxPolicy",
            instead="LinearGaussianPolicy (or GaussianMLPPolicy, TanhGaussianPolicy)",
        )
        dtype = resolve_dtype(dtype)
        if features is not None and not callable(features):
            raise ValueError(
                f"features: expected a callable [B, obs_dim] -> [B, F] or None, got {features!r}"
            )
        self.feature_fn = features
        self.n_actions = int(action_space.n)
        self.num_features = self.obs_dim if features is None else self._probe_num_features(dtype)
        self.linear = nn.Linear(self.num_features, self.n_actions, bias=bias, dtype=dtype)
        nn.init.zeros_(self.linear.weight)
        if bias:
            nn.init.zeros_(self.linear.bias)
        self._spec = constructor_spec(features=features, bias=bias, dtype=dtype)

    def _probe_num_features(self, dtype: torch.dtype) -> int:
        space = self.observation_space
        if isinstance(space, spaces.Discrete):
            example: Any = space.start
        else:
            example = np.clip(np.zeros(space.shape), space.low, space.high)
        x, _ = obs_to_tensor(space, example, dtype=dtype)
        out = self.feature_fn(x)
        if not isinstance(out, torch.Tensor) or out.ndim != 2 or out.shape[0] != 1:
            shape = tuple(out.shape) if isinstance(out, torch.Tensor) else type(out).__name__
            raise ValueError(
                f"features: expected a tensor [B, F] for input [B, {self.obs_dim}], got {shape} for B = 1"
            )
        return int(out.shape[1])

    @property
    def theta(self) -> np.ndarray:
        """``theta`` as a numpy float64 array ``[n_actions, F]`` (a copy)."""
        return self.linear.weight.detach().cpu().numpy().astype(np.float64)

    @theta.setter
    def theta(self, value: Any) -> None:
        arr = as_matrix(value, (self.n_actions, self.num_features), name="theta")
        with torch.no_grad():
            self.linear.weight.copy_(torch.as_tensor(arr, dtype=self.linear.weight.dtype))

    def feature_vector(self, obs: Any) -> torch.Tensor:
        """``f(phi(s))``: ``[B, F]``."""
        x = self.features(obs)
        if self.feature_fn is None:
            return x
        out = self.feature_fn(x)
        if out.shape != (x.shape[0], self.num_features):
            raise ValueError(
                f"features: expected output shape {(x.shape[0], self.num_features)}, got {tuple(out.shape)}"
            )
        return out.to(x.dtype)

    def logits(self, obs: Any) -> torch.Tensor:
        """Action preferences ``theta f(phi(s))``: ``[B, n_actions]``."""
        return self.linear(self.feature_vector(obs))


class LinearFeedbackPolicy(DeterministicPolicy):
    """``u = -K (x - x_ref)``, optionally clipped to the action bounds.

    Args:
        observation_space: Box (the state vector ``x``, flattened to ``[obs_dim]``).
        action_space: Box (``act_dim = prod(shape)``).
        feedback_gain: ``K``, numpy ``[act_dim, obs_dim]`` (python-control's ``lqr`` returns it);
            zeros when None. A learnable float64 parameter (``K``).
        x_ref: the set point, ``[obs_dim]``; zeros when None. A buffer, not learned.
        clip: clamp ``u`` to ``[action_space.low, action_space.high]`` (infinite bounds are no
            clamp). The gradient is then zero in the clipped components, which is what the
            environment sees but can stall deterministic policy gradients at the bounds; off by
            default, so the policy is exactly the linear law.
        dtype: ``torch.float64`` (default) or ``torch.float32``.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        feedback_gain: Any = None,
        x_ref: Any = None,
        clip: bool = False,
        dtype: Any = torch.float64,
    ) -> None:
        super().__init__(observation_space, action_space)
        require_box_actions(action_space, policy="LinearFeedbackPolicy", instead="SoftmaxPolicy")
        if not isinstance(observation_space, spaces.Box):
            raise TypeError(
                "LinearFeedbackPolicy needs a gymnasium.spaces.Box observation space (the state "
                f"vector x), got {observation_space!r}"
            )
        dtype = resolve_dtype(dtype)
        self.act_dim = flat_dim(action_space)
        shape = (self.act_dim, self.obs_dim)
        K = np.zeros(shape)
        if feedback_gain is not None:
            K = as_matrix(feedback_gain, shape, name="feedback_gain")
        ref = np.zeros(self.obs_dim)
        if x_ref is not None:
            ref = np.asarray(x_ref, dtype=np.float64)
            # An x_ref shaped like one observation is accepted and flattened like the features.
            if ref.shape == observation_space.shape:
                ref = ref.reshape(-1)
            ref = as_matrix(ref, (self.obs_dim,), name="x_ref")
        self.K = nn.Parameter(torch.as_tensor(K, dtype=dtype))
        self.register_buffer("x_ref", torch.as_tensor(ref, dtype=dtype))
        self.clip = bool(clip)
        low, high = box_bounds(action_space, dtype=dtype)
        self.register_buffer("low", low)
        self.register_buffer("high", high)
        # K and x_ref are not recorded: they travel in the state_dict.
        self._spec = constructor_spec(clip=clip, dtype=dtype)

    @property
    def feedback_gain(self) -> np.ndarray:
        """``K`` as a numpy float64 array ``[act_dim, obs_dim]`` (a copy)."""
        return self.K.detach().cpu().numpy().astype(np.float64)

    @feedback_gain.setter
    def feedback_gain(self, value: Any) -> None:
        arr = as_matrix(value, (self.act_dim, self.obs_dim), name="feedback_gain")
        with torch.no_grad():
            self.K.copy_(torch.as_tensor(arr, dtype=self.K.dtype))

    def forward(self, obs: Any) -> torch.Tensor:
        """``-K (x - x_ref)`` for ``obs [B, obs_dim]`` (or one observation): ``[B, act_dim]``."""
        u = -(self.features(obs) - self.x_ref) @ self.K.T
        if self.clip:
            u = torch.clamp(u, self.low, self.high)
        return u


class LinearThresholdPolicy(DeterministicPolicy):
    """``a = 1 if w^T phi(s) + b > 0 else 0`` for a Discrete(2) action space (plus its ``start``).

    The linear deterministic policy of episode-based search on CartPole (two actions). ``w`` starts
    at zero (so action 0 everywhere) unless ``weight`` is given. Parameters, in ``parameters()``
    order: ``weight [obs_dim]``, ``bias [1]`` (when ``bias``). Not differentiable: it is for
    methods that score parameter vectors by their returns.
    """

    def __init__(
        self,
        observation_space: spaces.Space,
        action_space: spaces.Space,
        *,
        weight: Any = None,
        bias: bool = True,
        dtype: Any = torch.float64,
    ) -> None:
        super().__init__(observation_space, action_space)
        if not isinstance(action_space, spaces.Discrete) or action_space.n != 2:
            raise TypeError(
                f"LinearThresholdPolicy needs a Discrete(2) action space, got {action_space!r}; for more "
                "actions use SoftmaxPolicy (acted at its argmax), for Box actions LinearFeedbackPolicy"
            )
        dtype = resolve_dtype(dtype)
        w = torch.zeros(self.obs_dim, dtype=dtype)
        if weight is not None:
            arr = np.asarray(weight, dtype=np.float64)
            if arr.shape != (self.obs_dim,):
                raise ValueError(f"weight: expected shape ({self.obs_dim},), got {arr.shape}")
            w = torch.as_tensor(arr, dtype=dtype)
        self.weight = nn.Parameter(w)
        self.bias = nn.Parameter(torch.zeros(1, dtype=dtype)) if bias else None
        self._spec = constructor_spec(bias=bias, dtype=dtype)

    def forward(self, obs: Any) -> torch.Tensor:
        """Action indices ``[B]`` (0 or 1) for ``obs [B, obs_dim]`` (or one observation)."""
        y = self.features(obs) @ self.weight
        if self.bias is not None:
            y = y + self.bias
        return (y > 0).long()
