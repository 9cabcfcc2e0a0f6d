"""Forward and backward passes of an MLP actor and critic in numpy, for A2C's and PPO's updates.

A minibatch of these learners is a few dozen rows through two 64-64 networks, where autograd's
per-operation dispatch, not the arithmetic, is most of an update's time. For mbpg's MLP policies
(:class:`~mbpg.policies.CategoricalMLPPolicy`, :class:`~mbpg.policies.GaussianMLPPolicy`) on Box
observations with a :class:`~mbpg.learners.critics.ValueNetwork` critic, :class:`NumpyActorCritic`
computes log-probabilities, entropies and values on views of the weights (:class:`NumpyMLP`) and
back-propagates the learner's per-row loss derivatives into one flat gradient buffer that the
parameters' ``.grad`` are views of, so gradient clipping and the optimiser step are unchanged.

A learner's loss is written through per-row derivatives: ``g_i = dL/dlog pi(a_i|s_i)`` and
``h = dL/dH_i`` (the same for every row), plus ``dL/dV_i`` for the critic. Terms of
:mod:`mbpg.learners.loss_terms` are not written here: a learner with any uses autograd. With the
log-softmax ``l`` of the logits and ``p = exp(l)``:

* categorical: ``dlog pi(a)/dz = onehot(a) - p``, ``dH/dz = -p (l + H)``;
* Gaussian, ``u = (a - mu) / sigma``: ``dlog pi/dmu = u / sigma``, ``dlog pi/dlog sigma = u^2 - 1``,
  ``dH/dlog sigma = 1``.

The gradient is autograd's up to float rounding (``tests/test_actor_critic.py`` runs both paths
side by side over several updates of A2C and PPO).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from mbpg.learners.critics import ValueNetwork
from mbpg.policies import CategoricalMLPPolicy, GaussianMLPPolicy
from mbpg.policies._common import NumpyMLP

_HALF_LOG_2PI = 0.5 * math.log(2 * math.pi)


class NumpyActorCritic:
    """The numpy passes of one policy and its critic; build with :meth:`build`."""

    def __init__(self, policy: Any, critic: ValueNetwork, params: list[torch.nn.Parameter]) -> None:
        self.policy = policy
        self.categorical = type(policy) is CategoricalMLPPolicy
        net = policy.logits_net if self.categorical else policy.mean_net
        self.actor, self.critic = NumpyMLP.of(net), NumpyMLP.of(critic.net)
        self.dtype = params[0].detach().numpy().dtype
        self.flat_grad = np.zeros(sum(p.numel() for p in params), dtype=self.dtype)
        views: dict[int, np.ndarray] = {}
        off = 0
        for p in params:
            views[id(p)] = self.flat_grad[off : off + p.numel()].reshape(p.shape)
            off += p.numel()
        self._params = params
        self._grad_tensors = [torch.from_numpy(views[id(p)]) for p in params]
        self.actor_grads = [views[id(p)] for p in net.parameters()]
        self.critic_grads = [views[id(p)] for p in critic.net.parameters()]
        log_std = None if self.categorical else policy.log_std
        self.log_std = None if log_std is None else log_std.detach().numpy()
        self.log_std_grad = None if log_std is None else views.get(id(log_std))

    @classmethod
    def build(
        cls, policy: Any, critic: ValueNetwork, params: list[torch.nn.Parameter]
    ) -> NumpyActorCritic | None:
        """The numpy passes for this pair, or None where they do not apply (autograd is used then).

        ``params`` are the optimiser's: the policy's then the critic's, all of one dtype on the CPU,
        and nothing else (a parameter the numpy passes would not write a gradient for refuses).
        """
        if type(policy) not in (CategoricalMLPPolicy, GaussianMLPPolicy) or type(critic) is not ValueNetwork:
            return None
        if not isinstance(policy.observation_space, spaces.Box) or critic._box_dim != policy.obs_dim:
            return None
        if critic.normalizer is not policy.obs_normalizer:  # the features are the policy's
            return None
        net = policy.logits_net if type(policy) is CategoricalMLPPolicy else policy.mean_net
        if NumpyMLP.of(net) is None or NumpyMLP.of(critic.net) is None:
            return None
        if len({p.dtype for p in params}) != 1 or any(p.device.type != "cpu" for p in params):
            return None
        covered = {id(p) for p in [*net.parameters(), *critic.net.parameters()]}
        if type(policy) is GaussianMLPPolicy and isinstance(policy.log_std, torch.nn.Parameter):
            covered.add(id(policy.log_std))
        if {id(p) for p in params} != covered or len(params) != len(covered):
            return None
        return cls(policy, critic, params)

    def attach(self) -> None:
        """Make the parameters' ``.grad`` the views of :attr:`flat_grad` (once per update)."""
        for p, g in zip(self._params, self._grad_tensors, strict=True):
            p.grad = g

    def features(self, obs: np.ndarray) -> np.ndarray:
        """Observations ``[B, ...]`` as the networks' inputs ``[B, obs_dim]`` (the policy's
        observation normaliser applied, through torch, where it has one)."""
        x = np.asarray(obs).reshape(len(obs), -1)
        if self.policy.obs_normalizer is None:
            return x.astype(self.dtype, copy=False)
        with torch.no_grad():
            return self.policy.features(torch.as_tensor(x)).numpy()

    def values(self, x: np.ndarray) -> np.ndarray:
        """``V [B]`` of features ``x``, kept for :meth:`value_backward`."""
        return self.critic.forward(x, keep=True)[:, 0]

    def value_backward(self, dv: np.ndarray) -> None:
        """The critic's gradient for ``dL/dV [B]`` of the last :meth:`values`."""
        self.critic.backward(dv[:, None], self.critic_grads)

    def log_prob_entropy(self, x: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(log pi(a|s) [B], H[pi(.|s)] [B])`` for features ``x``, kept for :meth:`policy_backward`."""
        out = self.actor.forward(x, keep=True)
        dt = self.dtype
        if self.categorical:
            z = out - out.max(-1, keepdims=True)
            p = np.exp(z)
            total = p.sum(-1, keepdims=True)
            z -= np.log(total)  # log-softmax
            p /= total
            idx = actions.astype(np.int64)
            logp = z[np.arange(len(z)), idx]
            # Clamped as torch's Categorical.entropy does, so that a -inf logit adds 0, not NaN.
            zc = np.maximum(z, np.finfo(dt).min)
            ent = -(p * zc).sum(-1)
            self._kept = (p, zc, ent, idx)
            return logp, ent
        std = np.exp(self.log_std)
        u = (actions.astype(dt) - out) / std
        logp = (-0.5 * u * u - self.log_std).sum(-1) - dt.type(_HALF_LOG_2PI * out.shape[-1])
        ent = np.full(len(u), (0.5 + _HALF_LOG_2PI + self.log_std).sum(), dtype=dt)
        self._kept = (u, std)
        return logp, ent

    def policy_backward(self, g: np.ndarray, h: float) -> None:
        """The policy's gradient for ``g = dL/dlog pi [B]`` and ``h = dL/dH`` (each row) of the last
        :meth:`log_prob_entropy`."""
        dt = self.dtype
        if self.categorical:
            p, zc, ent, idx = self._kept
            dz = p * -g[:, None]
            dz[np.arange(len(idx)), idx] += g
            if h:
                dz -= dt.type(h) * p * (zc + ent[:, None])
            self.actor.backward(dz, self.actor_grads)
            return
        u, std = self._kept
        self.actor.backward(g[:, None] * u / std, self.actor_grads)
        if self.log_std_grad is not None:
            self.log_std_grad[:] = (g[:, None] * (u * u - 1.0)).sum(0) + dt.type(h * len(u))

    def clip_grad_norm(self, max_norm: float) -> float:
        """Scale :attr:`flat_grad` to norm at most ``max_norm`` (``clip_grad_norm_``'s arithmetic);
        returns the norm before clipping (NaN or inf where the gradient is not finite)."""
        total = float(np.linalg.norm(self.flat_grad))
        if math.isfinite(total):
            self.flat_grad *= min(1.0, max_norm / (total + 1e-6))
        return total
