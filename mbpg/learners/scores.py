"""Score functions ``grad_theta log pi(a|s)`` of torch policies, per sample, for padded episodes.

Likelihood-ratio estimators with optimal baselines, eNAC's regression and Fisher estimates need
one score vector per step, not just their sum; ``torch.func.vmap`` over ``torch.func.grad``
computes them in one batched pass (milliseconds for thousands of steps). The parameter order is
that of ``module.parameters()``, the order of ``torch.nn.utils.parameters_to_vector``.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch.func import functional_call, grad, vmap

from mbpg.interfaces import StochasticPolicy
from mbpg.rollout import Episodes


class _LogProb(torch.nn.Module):
    # functional_call needs a module whose forward is the function to differentiate.
    def __init__(self, policy: StochasticPolicy) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return self.policy.log_prob(obs, actions).sum()


def per_sample_scores(policy: StochasticPolicy, obs: Any, actions: Any) -> torch.Tensor:
    """``grad log pi(a_i | s_i)`` for each sample: ``obs [M, ...]``, ``actions [M, ...]`` -> ``[M, D]``."""
    wrapper = _LogProb(policy)
    params = {f"policy.{n}": p.detach() for n, p in policy.named_parameters()}
    obs_t = torch.as_tensor(np.asarray(obs))
    act_t = torch.as_tensor(np.asarray(actions))

    def logp(p: dict[str, torch.Tensor], o: torch.Tensor, a: torch.Tensor) -> torch.Tensor:
        return functional_call(wrapper, p, (o[None], a[None]))

    grads = vmap(grad(logp), in_dims=(None, 0, 0))(params, obs_t, act_t)
    return torch.cat([grads[k].reshape(len(obs_t), -1) for k in params], dim=1)


def episode_scores(policy: StochasticPolicy, episodes: Episodes) -> torch.Tensor:
    """Per-step scores of padded episodes: ``[E, L, D]``, zero at padded steps."""
    E, L = episodes.mask.shape
    flat = per_sample_scores(policy, episodes.obs[episodes.mask], episodes.actions[episodes.mask])
    out = torch.zeros(E, L, flat.shape[1], dtype=flat.dtype)
    out[torch.as_tensor(episodes.mask)] = flat
    return out


def log_probs(policy: StochasticPolicy, episodes: Episodes) -> torch.Tensor:
    """``log pi(a|s)`` at every step of padded episodes, differentiable: ``[E, L]``, 0 at padding."""
    mask = torch.as_tensor(episodes.mask)
    flat = policy.log_prob(
        torch.as_tensor(episodes.obs[episodes.mask]), torch.as_tensor(episodes.actions[episodes.mask])
    )
    out = torch.zeros(mask.shape, dtype=flat.dtype)
    return out.masked_scatter(mask, flat)
