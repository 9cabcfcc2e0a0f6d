"""Trust-region policy optimisation. Schulman et al. 2015, "Trust Region Policy Optimization", ICML.

Per update, on ``n_steps * num_envs`` steps with GAE(lambda) advantages ``A``:

    maximise  L(theta) = E[pi_theta(a|s) / pi_old(a|s) A]   s.t.  KL_bar(pi_old || pi_theta) <= delta

(Eq. 14). The step direction ``s = F^-1 g`` comes from conjugate gradient on Fisher-vector products
``F v = grad (grad KL_bar . v)`` (App. C: the Hessian of the mean KL at ``theta_old`` is the Fisher
matrix), damped as ``F + lambda I``. The largest step on the quadratic model of the constraint is
``beta = sqrt(2 delta / s' F s)``; a backtracking line search shrinks it until the surrogate improves
and the measured KL is within ``delta`` (App. C), else the update is rejected and ``theta`` stays.
The critic is fitted by ``n_critic_updates`` epochs of Adam on the GAE returns (as Stable-Baselines3
contrib's TRPO does). The natural-gradient machinery is :mod:`mbpg.learners.linalg`'s.

Loss terms (:mod:`mbpg.learners.loss_terms`, ``TRPO(policy, config, loss_terms=(...))``) are
minimised with the policy: the maximised objective is ``L(theta) - sum_j term_j(theta)``. Its
gradient ``g`` gives the step direction ``F^-1 g`` (the Fisher matrix stays the KL's alone), and the
line search accepts the first trial where that whole objective improves and the KL bound holds.
Every trial re-evaluates the terms at the trial's parameters starting from the state they had when
``g`` was computed (:meth:`~mbpg.learners.base.BatchLearner.loss_terms_snapshot`), so a term that
draws a minibatch (:class:`~mbpg.learners.loss_terms.BehaviorCloningTerm`) sees the same rows at
``theta_old`` and at every trial, and draws once per update however many trials run; only the
evaluation at ``theta_old`` is logged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch.distributions import Categorical, Independent, Normal, kl_divergence

from mbpg.interfaces import StochasticPolicy
from mbpg.learners.base import (
    BatchLearner,
    check_finite,
    check_positive,
    check_unit_interval,
    flat_parameters,
    require_stochastic,
    set_flat_parameters,
)
from mbpg.learners.critics import ValueNetwork, gae_from_critic
from mbpg.learners.linalg import conjugate_gradient
from mbpg.learners.loss_terms import STOCHASTIC_FIELDS, LossTerm
from mbpg.rollout import Batch

# Distributions whose KL divergence torch has in closed form (Independent(Normal) for the Gaussians).
CLOSED_FORM_KL = (Categorical, Independent, Normal)


@dataclass(frozen=True)
class TRPOConfig:
    """Configuration of :class:`TRPO` (defaults of SB3-contrib's TRPO)."""

    target_kl: float = 0.01
    """``delta``: the bound on the mean KL divergence of one update."""
    n_steps: int = 2048
    """Steps per environment per update."""
    num_envs: int = 1
    """Parallel environments."""
    discount: float = 0.99
    """Discount ``gamma``."""
    gae_lambda: float = 0.95
    """GAE's ``lambda``."""
    cg_max_iterations: int = 15
    """Conjugate-gradient iterations for ``F^-1 g``."""
    cg_damping: float = 0.1
    """``lambda`` of the damped Fisher ``F + lambda I``."""
    line_search_shrink: float = 0.8
    """Factor by which each line-search trial shortens the step."""
    line_search_max_iterations: int = 10
    """Line-search trials before the update is rejected."""
    critic_learning_rate: float = 1e-3
    """Adam step size of the critic."""
    n_critic_updates: int = 10
    """Epochs of critic regression per update."""
    critic_batch_size: int = 128
    """Minibatch size of the critic regression."""
    normalize_advantage: bool = True
    """Normalise the advantages of each batch."""
    value_hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layers of the critic."""
    seed: int = 0
    """Seeds environments, action noise and critic minibatches."""

    def __post_init__(self) -> None:
        check_positive(self, "target_kl", "cg_damping", "critic_learning_rate")
        check_positive(
            self,
            "n_steps",
            "num_envs",
            "cg_max_iterations",
            "line_search_max_iterations",
            "n_critic_updates",
            "critic_batch_size",
            integer=True,
        )
        check_unit_interval(self, "discount", "gae_lambda")
        if not 0.0 < self.line_search_shrink < 1.0:
            raise ValueError(
                f"TRPOConfig.line_search_shrink: expected a value in (0, 1), got {self.line_search_shrink}"
            )

    @property
    def batch_steps(self) -> int:
        return self.n_steps * self.num_envs


def mean_kl(
    old: torch.distributions.Distribution,
    new: torch.distributions.Distribution,
    actions: torch.Tensor,
    logp_old: torch.Tensor,
) -> torch.Tensor:
    """``mean KL(old || new)``: closed form for the Gaussian and categorical policies, else the
    sample estimate ``E_old[log old(a) - log new(a)]`` over the batch's own actions (drawn from
    ``old``; the tanh-squashed Gaussian has no closed form)."""
    if type(old) is type(new) and isinstance(old, CLOSED_FORM_KL):
        return kl_divergence(old, new).mean()
    return (logp_old - new.log_prob(actions)).mean()


class TRPO(BatchLearner):
    """TRPO on any :class:`StochasticPolicy`, with its own MLP critic.

    ``loss_terms`` (:class:`~mbpg.learners.loss_terms.LossTerm`, bound here) are subtracted from the
    surrogate (see the module docstring for the line search); their context holds the policy's
    distribution on the batch's observations.
    """

    name = "TRPO"
    config_class = TRPOConfig
    loss_context_fields = STOCHASTIC_FIELDS

    def __init__(
        self,
        policy: StochasticPolicy,
        config: TRPOConfig | None = None,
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
        self.critic_optimizer = torch.optim.Adam(self.critic.parameters(), lr=config.critic_learning_rate)
        self.generator = torch.Generator().manual_seed(config.seed)

    def collect(self, sampler: Any) -> Batch:
        return sampler.sample(self._policy, steps=self.config.batch_steps)

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        adv, ret, _ = gae_from_critic(self.critic, batch, discount=cfg.discount, gae_lambda=cfg.gae_lambda)
        v = batch.valid
        obs = torch.as_tensor(batch.obs[v])
        actions = torch.as_tensor(batch.actions[v])
        params = [p for p in self._policy.parameters() if p.requires_grad]
        dtype = params[0].dtype
        a = torch.as_tensor(adv[v], dtype=dtype)
        if cfg.normalize_advantage and len(a) > 1:
            a = (a - a.mean()) / (a.std() + 1e-8)

        with torch.no_grad():
            old = self._policy.distribution(obs)
            logp_old = old.log_prob(actions)

        def surrogate(record: bool = False) -> torch.Tensor:
            """``L(theta)`` minus the loss terms: the objective the step ascends."""
            plain = ((self._policy.log_prob(obs, actions) - logp_old).exp() * a).mean()
            return -self.add_loss_terms(-plain, obs, record=record)

        terms_at_start = self.loss_terms_snapshot()
        loss = surrogate(record=True)
        g = torch.cat([x.reshape(-1) for x in torch.autograd.grad(loss, params)])
        check_finite(self.name, self.iteration, gradient=g)

        kl = mean_kl(old, self._policy.distribution(obs), actions, logp_old)
        kl_grad = torch.cat([x.reshape(-1) for x in torch.autograd.grad(kl, params, create_graph=True)])

        def fisher_vector(vec: torch.Tensor) -> torch.Tensor:
            hv = torch.autograd.grad(kl_grad @ vec, params, retain_graph=True)
            return torch.cat([x.reshape(-1) for x in hv]) + cfg.cg_damping * vec

        direction = conjugate_gradient(fisher_vector, g, max_iterations=cfg.cg_max_iterations)
        shs = float(direction @ fisher_vector(direction))
        check_finite(self.name, self.iteration, step_direction=direction, curvature=shs)
        step = np.sqrt(2 * cfg.target_kl / max(shs, 1e-12))
        theta_old = flat_parameters(self._policy)
        base = float(loss.detach())
        accepted, kl_after, improvement, trials = False, 0.0, 0.0, 0
        with torch.no_grad():
            for _ in range(cfg.line_search_max_iterations):
                trials += 1
                set_flat_parameters(self._policy, theta_old + step * direction)
                self.restore_loss_terms(terms_at_start)
                new = self._policy.distribution(obs)
                kl_after = float(mean_kl(old, new, actions, logp_old))
                improvement = float(surrogate()) - base
                if np.isfinite(kl_after) and kl_after <= cfg.target_kl and improvement > 0:
                    accepted = True
                    break
                step *= cfg.line_search_shrink
            if not accepted:
                set_flat_parameters(self._policy, theta_old)
                kl_after, improvement = 0.0, 0.0

        value_loss = self._fit_critic(obs, torch.as_tensor(ret[v]))
        return self.finish_loss_terms() | {
            "kl": kl_after,
            "surrogate_improvement": improvement,
            "line_search_trials": trials,
            "accepted": float(accepted),
            "step_size": float(step) if accepted else 0.0,
            "value_loss": value_loss,
        }

    def _fit_critic(self, obs: torch.Tensor, returns: torch.Tensor) -> float:
        cfg = self.config
        losses = []
        for _ in range(cfg.n_critic_updates):
            perm = torch.randperm(len(obs), generator=self.generator)
            for start in range(0, len(obs), cfg.critic_batch_size):
                idx = perm[start : start + cfg.critic_batch_size]
                value = self.critic(obs[idx])
                loss = 0.5 * ((value - returns[idx].to(value.dtype)) ** 2).mean()
                check_finite(self.name, self.iteration, value_loss=loss)
                self.critic_optimizer.zero_grad()
                loss.backward()
                self.critic_optimizer.step()
                losses.append(float(loss.detach()))
        return float(np.mean(losses))

    def extra_state(self) -> dict[str, Any]:
        return {
            "critic": self.critic.state_dict(),
            "critic_optimizer": self.critic_optimizer.state_dict(),
            "generator": self.generator.get_state(),
        }

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.critic.load_state_dict(state["critic"])
        self.critic_optimizer.load_state_dict(state["critic_optimizer"])
        self.generator.set_state(state["generator"])
