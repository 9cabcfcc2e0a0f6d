"""Advantage actor-critic, batched and synchronous (A2C). Mnih et al. 2016, "Asynchronous methods for
deep reinforcement learning", ICML, Algorithm S3, in its synchronous form.

Every ``n_steps`` steps of ``num_envs`` environments, one gradient step on

    L = -E[log pi(a|s) A] + c_v E[(V(s) - R)^2] - c_e E[H[pi(.|s)]],

with ``A`` by GAE(lambda) (``gae_lambda=1`` gives the paper's n-step returns
``R_t = r_t + gamma r_{t+1} + ... + gamma^k V(s_{t+k})``, bootstrapped at the batch end and at time
limits, cut at terminal states).

The settings mean what Stable-Baselines3's do, so its and RL Baselines3 Zoo's hyperparameters carry
over unchanged: ``c_v = vf_coef`` weighs the plain mean squared error (SB3's ``vf_coef *
F.mse_loss``; CleanRL's ``0.5 * MSE`` with the same ``vf_coef`` is half this weight), and the
defaults are SB3's (lr 7e-4, n_steps 5, gamma 0.99, gae_lambda 1, vf_coef 0.5, max_grad_norm 0.5 on
the joint gradient of actor and critic, no advantage normalization, no entropy bonus, torch's
RMSprop with alpha 0.99 and eps 1e-5 (not the TF-style variant the zoo asks for on Atari only),
Adam with eps 1e-5). With the zoo's MLP policies (64-64 tanh, orthogonal init with gains sqrt(2),
0.01 on the logits) and this module's separate 64-64 tanh critic (output gain 1) the networks are
SB3's ``MlpPolicy`` too. Loss terms (:mod:`mbpg.learners.loss_terms`,
``A2C(policy, config, loss_terms=(...))``) are added to ``L``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from mbpg import estimators as est
from mbpg.interfaces import StochasticPolicy
from mbpg.learners.base import (
    BatchLearner,
    NonFiniteUpdateError,
    check_positive,
    check_unit_interval,
    require_stochastic,
)
from mbpg.learners.critics import ValueNetwork
from mbpg.learners.loss_terms import STOCHASTIC_FIELDS, LossTerm
from mbpg.rollout import Batch

OPTIMIZERS = ("rmsprop", "adam")


@dataclass(frozen=True)
class A2CConfig:
    """Configuration of :class:`A2C`."""

    learning_rate: float = 7e-4
    """Step size of the optimiser."""
    n_steps: int = 5
    """Steps per environment per update."""
    num_envs: int = 1
    """Parallel environments."""
    discount: float = 0.99
    """Discount ``gamma``."""
    gae_lambda: float = 1.0
    """GAE's ``lambda`` (1: n-step returns)."""
    ent_coef: float = 0.0
    """Weight of the entropy bonus."""
    vf_coef: float = 0.5
    """Weight ``c_v`` of the value loss, the plain mean squared error ``E[(V - R)^2]`` (SB3's convention:
    the same ``vf_coef`` gives the critic the same weight as in Stable-Baselines3)."""
    max_grad_norm: float = 0.5
    """Clip the global gradient norm to this."""
    normalize_advantage: bool = False
    """Normalise the advantages of each batch."""
    optimizer: Literal["rmsprop", "adam"] = "rmsprop"
    """``"rmsprop"`` (torch's, alpha 0.99, eps 1e-5, as SB3) or ``"adam"`` (eps 1e-5, as SB3 with
    ``use_rms_prop=False``)."""
    value_hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layers of the critic."""
    seed: int = 0
    """Seeds environments and action noise."""

    def __post_init__(self) -> None:
        check_positive(self, "learning_rate", "vf_coef", "max_grad_norm")
        check_positive(self, "n_steps", "num_envs", integer=True)
        check_unit_interval(self, "discount", "gae_lambda")
        if self.ent_coef < 0:
            raise ValueError(f"A2CConfig.ent_coef: expected a value >= 0, got {self.ent_coef!r}")
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(f"A2CConfig.optimizer: expected one of {OPTIMIZERS}, got {self.optimizer!r}")

    @property
    def batch_steps(self) -> int:
        return self.n_steps * self.num_envs


class A2C(BatchLearner):
    """Synchronous advantage actor-critic on any :class:`StochasticPolicy`, with its own critic.

    ``loss_terms`` (:class:`~mbpg.learners.loss_terms.LossTerm`, bound here) are added to the loss;
    their context holds the policy's distribution on the batch's observations.
    """

    name = "A2C"
    config_class = A2CConfig
    loss_context_fields = STOCHASTIC_FIELDS

    def __init__(
        self,
        policy: StochasticPolicy,
        config: A2CConfig | None = None,
        *,
        loss_terms: Sequence[LossTerm] = (),
    ) -> None:
        config = self.checked_config(config)
        require_stochastic(policy, self.name)
        super().__init__(policy, config, loss_terms=loss_terms)
        dtype = next(policy.parameters()).dtype
        self.critic = ValueNetwork(
            policy.observation_space, hidden_sizes=config.value_hidden_sizes, dtype=dtype
        )
        params = list(policy.parameters()) + list(self.critic.parameters())
        if config.optimizer == "rmsprop":
            self.optimizer = torch.optim.RMSprop(
                params, lr=config.learning_rate, alpha=0.99, eps=1e-5, foreach=True
            )
        else:
            self.optimizer = torch.optim.Adam(params, lr=config.learning_rate, eps=1e-5, foreach=True)
        self._params = params

    def collect(self, sampler: Any) -> Batch:
        return sampler.sample(self._policy, steps=self.config.batch_steps)

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        T, N = batch.rewards.shape
        v = batch.valid
        # One critic pass over the observations and the true next observations: the detached values
        # give the GAE targets (as gae_from_critic computes them), the first half the value loss.
        shape = (T * N, *batch.obs.shape[2:])
        both = np.concatenate([batch.obs.reshape(shape), batch.next_obs.reshape(shape)])
        values_all = self.critic(torch.as_tensor(both))
        v_np = values_all.detach().double().numpy()
        values, next_values = v_np[: T * N].reshape(T, N), v_np[T * N :].reshape(T, N)
        adv, ret = est.gae(
            batch.rewards,
            values,
            next_values,
            batch.terminated,
            batch.truncated,
            discount=cfg.discount,
            gae_lambda=cfg.gae_lambda,
        )
        a = adv[v]
        if cfg.normalize_advantage and len(a) > 1:
            a = (a - a.mean()) / (a.std(ddof=1) + 1e-8)  # torch's std: the unbiased estimate
        # The finiteness check comes before optimizer.step(): a refused update leaves the parameters
        # untouched.
        pg_loss, vf_loss, entropy = self._gradient(batch, values_all[: T * N], v, a, ret[v])
        self.optimizer.step()
        ret_v, val_v = ret[v], values[v]
        explained = 1.0 - float(np.var(ret_v - val_v) / (np.var(ret_v) + 1e-12))
        return self.finish_loss_terms() | {
            "policy_loss": pg_loss,
            "value_loss": vf_loss,
            "entropy": entropy,
            "explained_variance": explained,
        }

    def _gradient(
        self, batch: Batch, value_all: torch.Tensor, v: np.ndarray, adv: np.ndarray, ret: np.ndarray
    ) -> tuple[float, float, float]:
        """The loss's gradient, checked and clipped, into the parameters' ``.grad``."""
        cfg = self.config
        obs = torch.as_tensor(batch.obs[v])
        actions = torch.as_tensor(batch.actions[v])
        fast_eval = getattr(self._policy, "log_prob_and_entropy", None)
        if fast_eval is not None:  # one pass, fewer tensor operations than a distribution object
            logp, entropies = fast_eval(obs, actions)
        else:
            dist = self._policy.distribution(obs)
            logp, entropies = dist.log_prob(actions), dist.entropy()
        a = torch.as_tensor(adv, dtype=logp.dtype)
        value = value_all[torch.as_tensor(v.reshape(-1))]
        pg_loss = -(logp * a).mean()
        # SB3's convention: vf_coef weighs the plain MSE (no 1/2), so its settings mean the same here.
        vf_loss = (value - torch.as_tensor(ret, dtype=value.dtype)).square().mean()
        entropy = entropies.mean()
        loss = self.add_loss_terms(pg_loss + cfg.vf_coef * vf_loss - cfg.ent_coef * entropy, obs)
        for p in self._params:  # zero_grad(set_to_none=True), without its per-call overhead
            p.grad = None
        loss.backward()
        total = torch.nn.utils.clip_grad_norm_(self._params, cfg.max_grad_norm, foreach=True)
        self._check_finite(bool(torch.isfinite(torch.stack([loss.detach(), total.to(loss.dtype)])).all()))
        figures = torch.stack([pg_loss.detach(), vf_loss.detach(), entropy.detach()]).tolist()
        return figures[0], figures[1], figures[2]

    def _check_finite(self, finite: bool) -> None:
        if not finite:
            raise NonFiniteUpdateError(
                f"{self.name}: non-finite loss or gradient at iteration {self.iteration}; the update was "
                "refused and the parameters are unchanged"
            )

    def extra_state(self) -> dict[str, Any]:
        return {"critic": self.critic.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.critic.load_state_dict(state["critic"])
        self.optimizer.load_state_dict(state["optimizer"])
