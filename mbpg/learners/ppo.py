"""Proximal Policy Optimisation with the clipped surrogate. Schulman et al. 2017, arXiv:1707.06347.

Per update, on ``n_steps`` steps from each of ``num_envs`` environments:

* advantages by GAE(lambda) (Schulman et al. 2016, Eq. 16), bootstrapping through time limits;
* ``n_epochs`` passes over shuffled minibatches of the loss (Eq. 9 of the PPO paper)

      L = -E[min(rho A, clip(rho, 1 - eps, 1 + eps) A)] + c_v E[(V - R)^2] / 2 - c_e E[H],
      rho = pi(a|s) / pi_old(a|s),

  with advantages normalised per minibatch, optional value clipping, gradient-norm clipping.

The figures CleanRL logs are reported: ``approx_kl`` (the ``(rho - 1) - log rho`` estimator),
``clip_fraction``, entropy, the losses and the critic's explained variance. A non-finite loss or
gradient refuses the whole update: policy, critic and optimiser are restored to their state before it.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mbpg.interfaces import StochasticPolicy
from mbpg.learners.base import (
    BatchLearner,
    NonFiniteUpdateError,
    check_positive,
    check_unit_interval,
    require_stochastic,
)
from mbpg.learners.critics import ValueNetwork, gae_from_critic
from mbpg.normalization import ReturnScaler, attach_observation_normalizer
from mbpg.rollout import Batch


def _fast_adam_options() -> dict[str, bool]:
    # Adam in one fused kernel (torch >= 2.4 on CPU): ~0.34 ms against 0.51 ms (foreach) a step for
    # the 64-64 networks here; older builds fall back to the multi-tensor form.
    try:
        torch.optim.Adam([torch.zeros(1, requires_grad=True)], fused=True)
        return {"fused": True}
    except (RuntimeError, TypeError, ValueError):
        return {"foreach": True}


_FAST_ADAM = _fast_adam_options()


@dataclass(frozen=True)
class PPOConfig:
    """Configuration of :class:`PPO` (defaults are Stable-Baselines3's and the paper's)."""

    learning_rate: float = 3e-4
    """Adam step size (annealed linearly to 0 with ``anneal_lr``)."""
    n_steps: int = 2048
    """Steps per environment per update."""
    num_envs: int = 1
    """Parallel environments (a batch is ``n_steps * num_envs`` steps)."""
    batch_size: int = 64
    """Minibatch size."""
    n_epochs: int = 10
    """Passes over the batch per update."""
    discount: float = 0.99
    """Discount ``gamma``."""
    gae_lambda: float = 0.95
    """GAE's ``lambda``."""
    clip_range: float | None = 0.2
    """``eps`` of the clipped surrogate; None for the unclipped surrogate (the ablation)."""
    clip_range_vf: float | None = None
    """Clip the value update around the old values (None: no value clipping)."""
    ent_coef: float = 0.0
    """Weight of the entropy bonus."""
    vf_coef: float = 0.5
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Clip the global gradient norm to this."""
    normalize_advantage: bool = True
    """Normalise advantages within each minibatch."""
    anneal_lr: bool = False
    """Anneal the learning rate linearly to 0 over the ``total_steps`` of ``learn``."""
    target_kl: float | None = None
    """Stop the epochs of an update early once ``approx_kl`` exceeds ``1.5 * target_kl``."""
    value_hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layers of the critic ``V(s)``."""
    normalize_observation: bool = False
    """Running observation normalisation, kept in the policy (:mod:`mbpg.normalization`)."""
    normalize_reward: bool = False
    """Scale rewards by the running std of the discounted return (the batch only, not the env)."""
    seed: int = 0
    """Seeds environments, action noise and minibatch shuffling."""

    def __post_init__(self) -> None:
        check_positive(self, "learning_rate", "vf_coef", "max_grad_norm")
        check_positive(self, "n_steps", "num_envs", "batch_size", "n_epochs", integer=True)
        check_unit_interval(self, "discount", "gae_lambda")
        for name in ("clip_range", "clip_range_vf", "target_kl"):
            if getattr(self, name) is not None:
                check_positive(self, name)
        if self.ent_coef < 0:
            raise ValueError(f"PPOConfig.ent_coef: expected a value >= 0, got {self.ent_coef!r}")

    @property
    def batch_steps(self) -> int:
        return self.n_steps * self.num_envs


class PPO(BatchLearner):
    """PPO-clip on any :class:`StochasticPolicy`, with its own MLP critic."""

    name = "PPO"

    def __init__(self, policy: StochasticPolicy, config: PPOConfig | None = None) -> None:
        config = config or PPOConfig()
        require_stochastic(policy, self.name)
        super().__init__(policy, config)
        dtype = next(policy.parameters()).dtype
        normalizer = attach_observation_normalizer(policy) if config.normalize_observation else None
        self.critic = ValueNetwork(
            policy.observation_space,
            hidden_sizes=config.value_hidden_sizes,
            dtype=dtype,
            normalizer=normalizer,
        )
        self.reward_scaler = (
            ReturnScaler(config.num_envs, discount=config.discount) if config.normalize_reward else None
        )
        self.optimizer = torch.optim.Adam(
            list(policy.parameters()) + list(self.critic.parameters()),
            lr=config.learning_rate,
            eps=1e-5,
            **_FAST_ADAM,
        )
        self.generator = torch.Generator().manual_seed(config.seed)

    def collect(self, sampler: Any) -> Batch:
        return sampler.sample(self._policy, steps=self.config.batch_steps)

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        if self._policy.obs_normalizer is not None:
            # Statistics move between batches only: within an update, old and new log-probs (and the
            # values behind the advantages) see the same inputs.
            self._policy.obs_normalizer.update(batch.obs[batch.valid])
        if self.reward_scaler is not None:
            scaled = self.reward_scaler.scale(batch.rewards, batch.dones, batch.valid)
            batch = dataclasses.replace(batch, rewards=scaled)
        adv, ret, values = gae_from_critic(
            self.critic, batch, discount=cfg.discount, gae_lambda=cfg.gae_lambda
        )
        v = batch.valid
        obs = torch.as_tensor(batch.obs[v])
        actions = torch.as_tensor(batch.actions[v])
        logp_old = torch.as_tensor(batch.log_probs[v])
        # Everything in the networks' dtype once, not per minibatch.
        dtype = next(self._policy.parameters()).dtype
        logp_old = logp_old.to(dtype)
        adv_t, ret_t, v_old = (torch.as_tensor(x[v], dtype=dtype) for x in (adv, ret, values))
        if cfg.anneal_lr:
            frac = max(0.0, 1.0 - self.total_steps / self.target_steps)
            for group in self.optimizer.param_groups:
                group["lr"] = cfg.learning_rate * frac

        snapshot = (
            copy.deepcopy(self._policy.state_dict()),
            copy.deepcopy(self.critic.state_dict()),
            copy.deepcopy(self.optimizer.state_dict()),
        )
        params = list(self._policy.parameters()) + list(self.critic.parameters())
        M = len(obs)
        # Figures stay tensors inside the loop (no conversion per minibatch) and are averaged at the end.
        stats: dict[str, list[torch.Tensor]] = {k: [] for k in ("pg", "vf", "ent", "kl", "clip")}
        clip = cfg.clip_range if cfg.clip_range is not None else float("inf")
        first_ratio_dev = first_clip = float("nan")
        try:
            for _ in range(cfg.n_epochs):
                perm = torch.randperm(M, generator=self.generator)
                for start in range(0, M, cfg.batch_size):
                    idx = perm[start : start + cfg.batch_size]
                    dist = self._policy.distribution(obs[idx])
                    logp = dist.log_prob(actions[idx])
                    log_ratio = logp - logp_old[idx]
                    ratio = log_ratio.exp()
                    if np.isnan(first_ratio_dev):  # the first minibatch is on-policy: ratio 1, no clipping
                        first_ratio_dev = float((ratio.detach() - 1).abs().max())
                        first_clip = float(((ratio.detach() - 1).abs() > clip).float().mean())
                    a = adv_t[idx]
                    if cfg.normalize_advantage and len(idx) > 1:
                        a = (a - a.mean()) / (a.std() + 1e-8)
                    if cfg.clip_range is None:
                        pg_loss = -(ratio * a).mean()
                    else:
                        clipped = ratio.clamp(1 - cfg.clip_range, 1 + cfg.clip_range)
                        pg_loss = -torch.min(ratio * a, clipped * a).mean()
                    value = self.critic(obs[idx])
                    target = ret_t[idx]
                    if cfg.clip_range_vf is None:
                        vf_loss = 0.5 * ((value - target) ** 2).mean()
                    else:
                        old = v_old[idx]
                        v_clip = old + (value - old).clamp(-cfg.clip_range_vf, cfg.clip_range_vf)
                        vf_loss = 0.5 * torch.max((value - target) ** 2, (v_clip - target) ** 2).mean()
                    entropy = dist.entropy().mean()
                    loss = pg_loss + cfg.vf_coef * vf_loss
                    if cfg.ent_coef:
                        loss = loss - cfg.ent_coef * entropy
                    if not torch.isfinite(loss):
                        raise NonFiniteUpdateError(
                            f"{self.name}: non-finite loss at iteration {self.iteration}"
                        )
                    self.optimizer.zero_grad()
                    loss.backward()
                    torch.nn.utils.clip_grad_norm_(
                        params, cfg.max_grad_norm, error_if_nonfinite=True, foreach=True
                    )
                    self.optimizer.step()
                    with torch.no_grad():
                        stats["pg"].append(pg_loss.detach())
                        stats["vf"].append(vf_loss.detach())
                        stats["ent"].append(entropy.detach())
                        stats["kl"].append(((ratio - 1) - log_ratio).mean())
                        stats["clip"].append(((ratio - 1).abs() > clip).float().mean())
                if cfg.target_kl is not None and float(stats["kl"][-1]) > 1.5 * cfg.target_kl:
                    break
        except (NonFiniteUpdateError, RuntimeError) as exc:
            if isinstance(exc, RuntimeError) and "non-finite" not in str(exc):
                raise
            self._policy.load_state_dict(snapshot[0])
            self.critic.load_state_dict(snapshot[1])
            self.optimizer.load_state_dict(snapshot[2])
            raise NonFiniteUpdateError(
                f"{self.name}: non-finite loss or gradient at iteration {self.iteration}; the update was "
                "refused and the policy, critic and optimiser are unchanged"
            ) from exc
        explained = 1.0 - float(np.var(ret[v] - values[v]) / (np.var(ret[v]) + 1e-12))
        return {
            "policy_loss": float(torch.stack(stats["pg"]).mean()),
            "value_loss": float(torch.stack(stats["vf"]).mean()),
            "entropy": float(torch.stack(stats["ent"]).mean()),
            "approx_kl": float(torch.stack(stats["kl"]).mean()),
            "clip_fraction": float(torch.stack(stats["clip"]).mean()),
            "first_ratio_deviation": first_ratio_dev,
            "first_clip_fraction": first_clip,
            "explained_variance": explained,
        }

    def extra_state(self) -> dict[str, Any]:
        state = {
            "critic": self.critic.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "generator": self.generator.get_state(),
        }
        if self.reward_scaler is not None:
            state["reward_scaler"] = self.reward_scaler.state()
        return state

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.critic.load_state_dict(state["critic"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.generator.set_state(state["generator"])
        if self.reward_scaler is not None:
            self.reward_scaler.load_state(state["reward_scaler"])
