"""Forward and backward passes of an MLP actor and critic in numpy, for A2C's and PPO's updates.

A minibatch of these learners is a few dozen rows through two 64-64 networks, where autograd's
per-operation dispatch, not the arithmetic, is most of an update's time. For mbpg's MLP policies
(:class:`~mbpg.policies.CategoricalMLPPolicy`, :class:`~mbpg.policies.GaussianMLPPolicy`) on Box
observations with a :class:`~mbpg.learners.critics.ValueNetwork` critic, :class:`NumpyActorCritic`
computes log-probabilities, entropies and values on views of the weights (:class:`NumpyMLP`) and
back-propagates the learner's per-row loss derivatives into one flat gradient buffer that the
parameters' ``.grad`` are views of, so gradient clipping and the optimiser step are unchanged.

A learner's loss is written through per-row derivatives: ``g_i = dL/dlog pi(a_i|s_i)``,
``h = dL/dH_i`` and ``k = dL/dKL_i`` (the same for every row; the KL to PPO's anchor policy),
plus ``dL/dV_i`` for the critic. With the log-softmax
``l`` of the logits and ``p = exp(l)``:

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

    def bind_anchor(self, anchor: Any) -> bool:
        """Mirror a frozen anchor policy for :meth:`anchor_kl` (PPO's penalty towards a clone); False
        where that is not possible: another type, or an observation normaliser on either side (the
        anchor sees raw observations, the policy normalised ones)."""
        self._anchor = None
        if type(anchor) is not type(self.policy) or anchor.obs_normalizer is not None:
            return False
        if self.policy.obs_normalizer is not None:
            return False
        net = NumpyMLP.of(anchor.logits_net if self.categorical else anchor.mean_net)
        if net is None or net.layers[0][0].dtype != self.dtype:
            return False
        self._anchor = (net, None if self.categorical else anchor.log_std.detach().numpy())
        return True

    def anchor_kl(self, x: np.ndarray) -> np.ndarray:
        """``KL(pi_anchor(.|s) || pi(.|s))`` per row ``[B]`` for features ``x`` of the last
        :meth:`log_prob_entropy` (closed form, as ``torch.distributions.kl_divergence``), kept for
        :meth:`policy_backward`'s ``k``."""
        net, anchor_log_std = self._anchor
        out = net.forward(x)
        if self.categorical:
            z = out - out.max(-1, keepdims=True)
            za = z - np.log(np.exp(z).sum(-1, keepdims=True))
            pa = np.exp(za)
            self._kept_anchor = pa
            return (pa * (za - self._kept[1])).sum(-1)  # the policy's (clamped) log-softmax
        std = self._kept[1]
        var_a = np.exp(2 * anchor_log_std)
        d2 = (out - self._mean) ** 2
        self._kept_anchor = (out, var_a, d2)
        ratio = (var_a + d2) / (std * std)
        return (self.log_std - anchor_log_std + 0.5 * ratio - 0.5).sum(-1)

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
        self._mean = out
        u = (actions.astype(dt) - out) / std
        logp = (-0.5 * u * u - self.log_std).sum(-1) - dt.type(_HALF_LOG_2PI * out.shape[-1])
        ent = np.full(len(u), (0.5 + _HALF_LOG_2PI + self.log_std).sum(), dtype=dt)
        self._kept = (u, std)
        return logp, ent

    def policy_backward(self, g: np.ndarray, h: float, k: float = 0.0) -> None:
        """The policy's gradient for ``g = dL/dlog pi [B]``, ``h = dL/dH`` and ``k = dL/dKL`` (each
        row; the KL of the last :meth:`anchor_kl`) of the last :meth:`log_prob_entropy`.

        ``dKL/dz = p - p_anchor`` (categorical); ``dKL/dmu = (mu - mu_anchor) / sigma^2``,
        ``dKL/dlog sigma = 1 - (sigma_anchor^2 + (mu - mu_anchor)^2) / sigma^2`` (Gaussian)."""
        dt = self.dtype
        if self.categorical:
            p, zc, ent, idx = self._kept
            dz = p * -g[:, None]
            dz[np.arange(len(idx)), idx] += g
            if h:
                dz -= dt.type(h) * p * (zc + ent[:, None])
            if k:
                dz += dt.type(k) * (p - self._kept_anchor)
            self.actor.backward(dz, self.actor_grads)
            return
        u, std = self._kept
        dmean = g[:, None] * u / std
        dlog_std = (g[:, None] * (u * u - 1.0)).sum(0) + dt.type(h * len(u))
        if k:
            anchor_mean, var_a, d2 = self._kept_anchor
            var = std * std
            dmean += dt.type(k) * (self._mean - anchor_mean) / var
            dlog_std += dt.type(k) * (1.0 - (var_a + d2) / var).sum(0)
        self.actor.backward(dmean, self.actor_grads)
        if self.log_std_grad is not None:
            self.log_std_grad[:] = dlog_std

    def clip_grad_norm(self, max_norm: float) -> float:
        """Scale :attr:`flat_grad` to norm at most ``max_norm`` (``clip_grad_norm_``'s arithmetic);
        returns the norm before clipping (NaN or inf where the gradient is not finite)."""
        total = float(np.linalg.norm(self.flat_grad))
        if math.isfinite(total):
            self.flat_grad *= min(1.0, max_norm / (total + 1e-6))
        return total
