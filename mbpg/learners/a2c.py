"""Advantage actor-critic, batched and synchronous (A2C). Mnih et al. 2016, "Asynchronous methods for
deep reinforcement learning", ICML, Algorithm S3, in its synchronous form.

Every ``n_steps`` steps of ``num_envs`` environments, one gradient step on

    L = -E[log pi(a|s) A] + c_v E[(V(s) - R)^2] / 2 - c_e E[H[pi(.|s)]],

with ``A`` by GAE(lambda) (``gae_lambda=1`` gives the paper's n-step returns
``R_t = r_t + gamma r_{t+1} + ... + gamma^k V(s_{t+k})``, bootstrapped at the batch end and at time
limits, cut at terminal states). Defaults are Stable-Baselines3's (RMSprop, lr 7e-4, n_steps 5);
RMSprop is stepped on one flat vector (:class:`FlatRMSprop`, bitwise torch's arithmetic). For
mbpg's MLP policies and critic the loss and its gradient are computed in numpy
(:mod:`mbpg.learners._numpy_ac`): an A2C batch is a few dozen rows, where autograd's
per-operation overhead is most of the update's time. Loss terms
(:mod:`mbpg.learners.loss_terms`, ``A2C(policy, config, loss_terms=(...))``) are added to ``L``; with
any term the gradient is autograd's.
The study-guide seed (002) derives it as the online actor-critic with a critic baseline.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from mbpg import estimators as est
from mbpg.interfaces import StochasticPolicy
from mbpg.learners._numpy_ac import NumpyActorCritic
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


class FlatRMSprop(torch.optim.RMSprop):
    """``torch.optim.RMSprop`` (no momentum, centring or weight decay) stepping one flat vector.

    On CPU every multi-tensor operation of RMSprop loops over the parameter tensors, and an A2C
    step on two 64-64 networks (12 tensors, 6 operations) costs more than its backward pass. Here the
    gradients are concatenated once, the running average of squares is one vector (the per-parameter
    ``square_avg`` of the state are views into it, so ``state_dict`` is RMSprop's), the update is a
    handful of operations on one vector and one multi-tensor add. The arithmetic per element is
    RMSprop's: ``v = alpha v + (1 - alpha) g^2``, ``p += (-lr g) / (sqrt(v) + eps)``
    (``tests/test_actor_critic.py`` checks bitwise equality). Anything else falls back to
    ``RMSprop.step``.
    """

    def __init__(self, params: Any, *, lr: float, alpha: float, eps: float) -> None:
        super().__init__(params, lr=lr, alpha=alpha, eps=eps, foreach=True)
        self._flat_square_avg: torch.Tensor | None = None

    @torch.no_grad()
    def step(self, closure: Any = None) -> Any:
        group = self.param_groups[0] if len(self.param_groups) == 1 else None
        params = group["params"] if group is not None else []
        plain = (
            group is not None
            and closure is None
            and group["momentum"] == 0
            and not group["centered"]
            and group["weight_decay"] == 0
            and not group["maximize"]
            and all(p.grad is not None and p in self.state for p in params)
            and len({p.dtype for p in params}) == 1
        )
        if not plain:
            self._flat_square_avg = None
            return super().step(closure)
        states = [self.state[p] for p in params]
        flat = self._flat_square_avg
        if flat is None or any(
            st["square_avg"].data_ptr() != ptr or st["step"].data_ptr() != step_ptr
            for st, ptr, step_ptr in zip(states, self._pointers, self._step_pointers, strict=True)
        ):
            flat = self._flatten(params, states)
        alpha, eps, lr = group["alpha"], group["eps"], group["lr"]
        torch._foreach_add_([st["step"] for st in states], 1)
        g = torch.cat([p.grad.reshape(-1) for p in params])
        flat.mul_(alpha).addcmul_(g, g, value=1 - alpha)
        avg = flat.sqrt().add_(eps)
        delta = g.mul_(-lr).div_(avg)
        torch._foreach_add_(
            params, [d.view_as(p) for d, p in zip(delta.split(self._sizes), params, strict=True)]
        )
        return None

    def _flatten(self, params: list[torch.Tensor], states: list[dict]) -> torch.Tensor:
        # After the first step (or a load_state_dict, which copies the state) the per-parameter
        # averages and step counts are gathered into one vector each and replaced by views of it.
        self._sizes = [p.numel() for p in params]
        flat = torch.cat([st["square_avg"].reshape(-1) for st in states])
        steps = torch.stack([st["step"] for st in states])
        off = 0
        for i, (st, p, n) in enumerate(zip(states, params, self._sizes, strict=True)):
            st["square_avg"] = flat[off : off + n].view_as(p)
            st["step"] = steps[i]
            off += n
        self._pointers = [st["square_avg"].data_ptr() for st in states]
        self._step_pointers = [st["step"].data_ptr() for st in states]
        self._flat_square_avg, self._flat_steps = flat, steps
        return flat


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
    """Weight of the value loss."""
    max_grad_norm: float = 0.5
    """Clip the global gradient norm to this."""
    normalize_advantage: bool = False
    """Normalise the advantages of each batch."""
    optimizer: str = "rmsprop"
    """``"rmsprop"`` (alpha 0.99, eps 1e-5, as SB3) or ``"adam"``."""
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

    ``numpy_update`` is True where the loss's gradient is computed in numpy
    (:class:`~mbpg.learners._numpy_ac.NumpyActorCritic`: mbpg's MLP policies on Box observations,
    without loss terms); set it False to use autograd, which every other policy uses. With any loss
    term the gradient is autograd's, whatever ``numpy_update`` says.

    ``loss_terms`` (:class:`~mbpg.learners.loss_terms.LossTerm`, bound here) are added to the loss;
    their context holds the policy's distribution on the batch's observations.
    """

    name = "A2C"
    loss_context_fields = STOCHASTIC_FIELDS

    def __init__(
        self,
        policy: StochasticPolicy,
        config: A2CConfig | None = None,
        *,
        loss_terms: Sequence[LossTerm] = (),
    ) -> None:
        config = config or A2CConfig()
        require_stochastic(policy, self.name)
        super().__init__(policy, config, loss_terms=loss_terms)
        dtype = next(policy.parameters()).dtype
        self.critic = ValueNetwork(
            policy.observation_space, hidden_sizes=config.value_hidden_sizes, dtype=dtype
        )
        params = list(policy.parameters()) + list(self.critic.parameters())
        if config.optimizer == "rmsprop":
            self.optimizer = FlatRMSprop(params, lr=config.learning_rate, alpha=0.99, eps=1e-5)
        else:
            self.optimizer = torch.optim.Adam(params, lr=config.learning_rate, foreach=True)
        self._params = params
        self._numpy = NumpyActorCritic.build(policy, self.critic, params)
        self.numpy_update = self._numpy is not None and not self.loss_terms

    def collect(self, sampler: Any) -> Batch:
        return sampler.sample(self._policy, steps=self.config.batch_steps)

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        T, N = batch.rewards.shape
        v = batch.valid
        nac = self._numpy if self.numpy_update and not self.loss_terms else None
        # One critic pass over the observations and the true next observations: the detached values
        # give the GAE targets (as gae_from_critic computes them), the first half the value loss.
        shape = (T * N, *batch.obs.shape[2:])
        both = np.concatenate([batch.obs.reshape(shape), batch.next_obs.reshape(shape)])
        if nac is not None:
            x = nac.features(both)
            values_all = nac.values(x)
            v_np = values_all.astype(np.float64)
        else:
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
        # Both checks come before optimizer.step(): a refused update leaves the parameters untouched.
        if nac is not None:
            pg_loss, vf_loss, entropy = self._numpy_gradient(
                nac, x, values_all, v, batch.actions[v], a, ret[v]
            )
        else:
            pg_loss, vf_loss, entropy = self._autograd_gradient(batch, values_all[: T * N], v, a, ret[v])
        self.optimizer.step()
        ret_v, val_v = ret[v], values[v]
        explained = 1.0 - float(np.var(ret_v - val_v) / (np.var(ret_v) + 1e-12))
        return self.finish_loss_terms() | {
            "policy_loss": pg_loss,
            "value_loss": vf_loss,
            "entropy": entropy,
            "explained_variance": explained,
        }

    def _numpy_gradient(
        self,
        nac: NumpyActorCritic,
        x: np.ndarray,
        values_all: np.ndarray,
        v: np.ndarray,
        actions: np.ndarray,
        adv: np.ndarray,
        ret: np.ndarray,
    ) -> tuple[float, float, float]:
        """The loss's gradient in numpy (features ``x`` of observations then next observations, the
        critic's pass on them kept), checked and clipped, into the parameters' ``.grad``."""
        cfg = self.config
        nac.attach()
        dt, rows = nac.dtype, np.flatnonzero(v)
        n = dt.type(len(rows))
        with np.errstate(all="ignore"):  # non-finite values are caught below, by name
            a = adv.astype(dt)
            logp, ent = nac.log_prob_entropy(x[rows], actions)
            nac.policy_backward(-a / n, -cfg.ent_coef / len(rows))
            err = values_all[rows] - ret.astype(dt)
            dv = np.zeros(len(x), dtype=dt)
            dv[rows] = dt.type(cfg.vf_coef) * err / n
            nac.value_backward(dv)
            pg_loss, vf_loss, entropy = (
                float(-(logp * a).mean()),
                float(0.5 * (err * err).mean()),
                float(ent.mean()),
            )
            total = nac.clip_grad_norm(cfg.max_grad_norm)
        loss = pg_loss + cfg.vf_coef * vf_loss - cfg.ent_coef * entropy
        self._check_finite(math.isfinite(loss) and math.isfinite(total))
        return pg_loss, vf_loss, entropy

    def _autograd_gradient(
        self, batch: Batch, value_all: torch.Tensor, v: np.ndarray, adv: np.ndarray, ret: np.ndarray
    ) -> tuple[float, float, float]:
        """The loss's gradient by autograd, checked and clipped, into the parameters' ``.grad``."""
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
        vf_loss = 0.5 * (value - torch.as_tensor(ret, dtype=value.dtype)).square().mean()
        entropy = entropies.mean()
        loss = self.add_loss_terms(pg_loss + cfg.vf_coef * vf_loss - cfg.ent_coef * entropy, obs)
        for p in self._params:  # zero_grad(set_to_none=True), without its per-call overhead
            p.grad = None
        loss.backward()
        grads = [p.grad for p in self._params if p.grad is not None]
        total = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
        self._check_finite(bool(torch.isfinite(torch.stack([loss.detach(), total.to(loss.dtype)])).all()))
        # clip_grad_norm_'s arithmetic, on the norm already computed for the check.
        torch._foreach_mul_(grads, (cfg.max_grad_norm / (total + 1e-6)).clamp(max=1.0))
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
