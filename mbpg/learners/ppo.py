"""Proximal Policy Optimisation with the clipped surrogate. Schulman et al. 2017, arXiv:1707.06347.

Per update, on ``n_steps`` steps from each of ``num_envs`` environments:

* advantages by GAE(lambda) (Schulman et al. 2016, Eq. 16), bootstrapping through time limits;
* ``n_epochs`` passes over shuffled minibatches of the loss (Eq. 9 of the PPO paper)

      L = -E[min(rho A, clip(rho, 1 - eps, 1 + eps) A)] + c_v E[(V - R)^2] - c_e E[H],
      rho = pi(a|s) / pi_old(a|s),

  with advantages normalised per minibatch, optional value clipping, gradient-norm clipping.
  ``c_v = vf_coef`` weighs the plain mean squared error, as in Stable-Baselines3 (``vf_coef *
  F.mse_loss``), so SB3's and RL Baselines3 Zoo's settings mean the same here (CleanRL's ``0.5 *
  MSE`` with the same ``vf_coef`` is half this weight).

Loss terms (:mod:`mbpg.learners.loss_terms`: ``PPO(policy, config, loss_terms=(...))``) are added to
``L`` on every minibatch, e.g. :class:`~mbpg.learners.loss_terms.KLAnchor` (a decaying
``KL(pi_anchor || pi)`` that keeps a policy cloned by behaviour cloning from collapsing while RL
starts) or :class:`~mbpg.learners.loss_terms.BehaviorCloningTerm` (DAPG's augmented loss); their
``after_update`` runs once per update.

The figures CleanRL logs are reported: ``approx_kl`` (the ``(rho - 1) - log rho`` estimator),
``clip_fraction``, entropy, the losses and the critic's explained variance. A non-finite loss or
gradient refuses the whole update: policy, critic and optimiser are restored to their state before it.
"""

from __future__ import annotations

import copy
import dataclasses
from collections.abc import Sequence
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
from mbpg.learners.loss_terms import STOCHASTIC_FIELDS, LossTerm
from mbpg.normalization import ReturnScaler, attach_observation_normalizer
from mbpg.rollout import Batch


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
    """Weight ``c_v`` of the value loss, the plain mean squared error ``E[(V - R)^2]`` (SB3's convention:
    the same ``vf_coef`` gives the critic the same weight as in Stable-Baselines3)."""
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


def _minibatch_advantages(adv: torch.Tensor, batch_size: int, normalize: bool) -> list[torch.Tensor]:
    """The advantages of an epoch's minibatches (``adv`` already shuffled), each normalised to mean 0
    and std 1 within its minibatch when ``normalize`` (a minibatch of one is left as it is)."""
    chunks = list(adv.split(batch_size))
    if not normalize:
        return chunks
    full = len(adv) // batch_size
    out: list[torch.Tensor] = []
    if full and batch_size > 1:
        # The full minibatches normalised in one [full, batch_size] operation, not one per minibatch.
        rows = adv[: full * batch_size].view(full, batch_size)
        rows = (rows - rows.mean(1, keepdim=True)) / (rows.std(1, keepdim=True) + 1e-8)
        out.extend(rows.unbind(0))
    else:
        out.extend(chunks[:full])
    for a in chunks[full:]:
        out.append((a - a.mean()) / (a.std() + 1e-8) if len(a) > 1 else a)
    return out


def _minibatch_means(x: torch.Tensor, batch_size: int) -> torch.Tensor:
    """Means of the consecutive ``batch_size`` chunks of ``x`` (the last may be shorter): ``[n]``."""
    full = len(x) // batch_size
    parts = [x[: full * batch_size].view(full, batch_size).mean(1)] if full else []
    if len(x) > full * batch_size:
        parts.append(x[full * batch_size :].mean()[None])
    return torch.cat(parts)


class PPO(BatchLearner):
    """PPO-clip on any :class:`StochasticPolicy`, with its own MLP critic.

    ``loss_terms`` (:class:`~mbpg.learners.loss_terms.LossTerm`, bound here) are added to the loss of
    every minibatch; their context holds the policy's distribution on the minibatch observations.
    """

    name = "PPO"
    config_class = PPOConfig
    loss_context_fields = STOCHASTIC_FIELDS

    def __init__(
        self,
        policy: StochasticPolicy,
        config: PPOConfig | None = None,
        *,
        loss_terms: Sequence[LossTerm] = (),
    ) -> None:
        config = self.checked_config(config)
        require_stochastic(policy, self.name)
        super().__init__(policy, config, loss_terms=loss_terms)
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
            fused=True,  # one kernel for all parameters (public since torch 2.4 on CPU)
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
        # Everything in the networks' dtype once, not per minibatch: the minibatch data are
        # (observations, actions, old log-probs, returns, old values).
        dtype = next(self._policy.parameters()).dtype
        data = (
            torch.as_tensor(batch.obs[v]),
            torch.as_tensor(batch.actions[v]),
            *(torch.as_tensor(x[v], dtype=dtype) for x in (batch.log_probs, ret, values)),
        )
        adv_t = torch.as_tensor(adv[v], dtype=dtype)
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
        M = len(adv_t)
        # Figures per minibatch [pg, vf, ent, loss, grad_norm, kl, clip], rows of one tensor per epoch
        # made at the epoch's end (no tensor operations and no conversion per minibatch for them).
        stats: list[torch.Tensor] = []
        clip = cfg.clip_range if cfg.clip_range is not None else float("inf")
        first_ratio_dev = first_clip = float("nan")
        try:
            for _ in range(cfg.n_epochs):
                perm = torch.randperm(M, generator=self.generator)
                # Gathered once per epoch; each minibatch is then a contiguous slice (a view). The
                # same rows as indexing with perm[start:end] minibatch by minibatch.
                adv_e = _minibatch_advantages(adv_t[perm], cfg.batch_size, cfg.normalize_advantage)
                scalars, log_ratio_all = self._epoch([x[perm] for x in data], adv_e, params)
                with torch.no_grad():
                    d = log_ratio_all.exp() - 1
                    if np.isnan(first_ratio_dev):  # the first minibatch is on-policy: ratio 1, no clipping
                        first = d[: cfg.batch_size].abs()
                        first_ratio_dev, first_clip = float(first.max()), float((first > clip).float().mean())
                    kl = _minibatch_means(d - log_ratio_all, cfg.batch_size)
                    clip_frac = _minibatch_means((d.abs() > clip).to(d.dtype), cfg.batch_size)
                    stats.append(torch.cat([scalars, kl[:, None], clip_frac[:, None]], dim=1))
                # Checked once per epoch rather than per minibatch (each check is a synchronising
                # conversion): a non-finite loss or gradient anywhere refuses the whole update, and
                # the snapshot below puts back what the steps after it changed.
                if not torch.isfinite(scalars[:, 3:]).all():
                    raise NonFiniteUpdateError(f"{self.name}: non-finite loss at iteration {self.iteration}")
                if cfg.target_kl is not None and float(kl[-1]) > 1.5 * cfg.target_kl:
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
        means = torch.cat(stats).mean(0).tolist()
        return self.finish_loss_terms() | {
            "policy_loss": means[0],
            "value_loss": means[1],
            "entropy": means[2],
            "approx_kl": means[5],
            "clip_fraction": means[6],
            "first_ratio_deviation": first_ratio_dev,
            "first_clip_fraction": first_clip,
            "explained_variance": explained,
        }

    def _epoch(
        self, data: list[torch.Tensor], adv_e: list[torch.Tensor], params: list[torch.nn.Parameter]
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """One epoch of minibatch steps on the shuffled ``data``; returns the figures
        ``[n_minibatches, 5]`` (pg, vf, entropy, loss with the loss terms, gradient norm) and the
        log-ratios ``[M]``."""
        cfg = self.config
        obs_e, act_e, logp_old_e, ret_e, v_old_e = data
        # One pass for log-probs and entropies where the policy offers it (the MLP heads), in fewer
        # tensor operations than a torch.distributions object.
        fast_eval = getattr(self._policy, "log_prob_and_entropy", None)
        scalars: list[torch.Tensor] = []
        log_ratios: list[torch.Tensor] = []
        for k, start in enumerate(range(0, len(obs_e), cfg.batch_size)):
            end = start + cfg.batch_size
            obs_mb = obs_e[start:end]
            if fast_eval is not None:
                dist = None
                logp, entropies = fast_eval(obs_mb, act_e[start:end])
            else:
                dist = self._policy.distribution(obs_mb)
                logp, entropies = dist.log_prob(act_e[start:end]), dist.entropy()
            log_ratio = logp - logp_old_e[start:end]
            ratio = log_ratio.exp()
            a = adv_e[k]
            if cfg.clip_range is None:
                pg_loss = -(ratio * a).mean()
            else:
                clipped = ratio.clamp(1 - cfg.clip_range, 1 + cfg.clip_range)
                pg_loss = -torch.min(ratio * a, clipped * a).mean()
            value = self.critic(obs_mb)
            target = ret_e[start:end]
            if cfg.clip_range_vf is None:
                vf_loss = (value - target).square().mean()  # SB3's convention: no 1/2
            else:
                old = v_old_e[start:end]
                v_clip = old + (value - old).clamp(-cfg.clip_range_vf, cfg.clip_range_vf)
                vf_loss = torch.max((value - target) ** 2, (v_clip - target) ** 2).mean()
            entropy = entropies.mean()
            loss = pg_loss + cfg.vf_coef * vf_loss
            if cfg.ent_coef:
                loss = loss - cfg.ent_coef * entropy
            loss = self.add_loss_terms(loss, obs_mb)
            for p in params:  # zero_grad(set_to_none=True), without its per-call overhead
                p.grad = None
            loss.backward()
            # No synchronising non-finite check per minibatch: the caller checks the norms per epoch.
            grad_norm = torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm, foreach=True)
            self.optimizer.step()
            scalars += (pg_loss, vf_loss, entropy, loss, grad_norm.to(loss.dtype))
            log_ratios.append(log_ratio)
        with torch.no_grad():
            return torch.stack(scalars).view(-1, 5), torch.cat(log_ratios)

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
