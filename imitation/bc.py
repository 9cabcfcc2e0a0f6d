"""Behaviour cloning: supervised learning of the expert's actions, into any of mbpg's torch policies.

Pomerleau 1991 (ALVINN); in the notation of Ross, Gordon & Bagnell 2011, AISTATS, Sec. 2, the
supervised step ``pi_hat = argmin_pi E_{s ~ d_pi*} [l(s, pi)]`` over the expert's state distribution:

* a :class:`~mbpg.interfaces.StochasticPolicy` (Gaussian or categorical) maximises the likelihood,
  ``l = -log pi(a* | s) - entropy_coef * H(pi(. | s))``; the entropy term keeps a Gaussian's
  ``sigma`` from collapsing on noise-free data, where the likelihood grows without bound as
  ``sigma -> 0``;
* a :class:`~mbpg.interfaces.DeterministicPolicy` minimises the squared error
  ``l = ||mu(s) - a*||^2`` (mean over action dimensions).

Two ways to fit (``BCConfig.method``):

* ``"adam"`` (default): minibatch Adam, a seeded validation split over transitions (10% unless
  ``validation_fraction`` says otherwise), and early stopping on the validation loss with the best
  parameters restored;
* ``"lstsq"``: the closed-form (ridge) least-squares fit of a policy whose mean is linear in its
  features, :class:`~mbpg.policies.LinearGaussianPolicy` (``W``, and ``b`` when it has a bias) and
  :class:`~mbpg.policies.LinearFeedbackPolicy` (``K``, regressing on ``x - x_ref``):
  ``min_{W, b} sum_i ||a*_i - W phi(s_i) - b||^2 + ridge ||W||_F^2`` (the bias is not penalised),
  solved by an orthogonal factorisation of the design matrix (``numpy.linalg.lstsq``), not the
  normal equations, so an ill-conditioned state distribution loses no more digits than it must.
  It has no early stopping, so by default it fits on every transition (an explicit
  ``validation_fraction`` still holds some out and reports their loss).
  This is the maximum-likelihood mean of a linear Gaussian for any fixed ``sigma`` and the squared
  error minimiser of a linear feedback law, in one solve. On the cart-pole LQ problem (3 noise-free
  expert episodes, ``K`` up to 84 in size) it recovers ``K`` to ~1e-14, while Adam at learning rate
  0.05 is still ~59 away after 200 epochs (600 steps): Adam moves each parameter by about one
  learning rate per step, whatever the gradient's size, so a large gain takes many steps (the
  states themselves are not badly conditioned there, ``cond(X) ~ 25``). ``sigma`` is kept as it is
  (on noise-free data its likelihood maximum is 0); :attr:`BCMetrics.residual_rms` gives the residual
  scale to set it from. The method is never chosen behind the user's back: ``"adam"`` stays the
  default for every policy.

The policy is trained in place: the same object then starts any learner (its parameters are the
learner's).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from gymnasium import spaces

from imitation.demonstrations import Demonstrations
from mbpg.interfaces import DeterministicPolicy, StochasticPolicy
from mbpg.learners.base import check_finite, check_positive
from mbpg.policies import LinearFeedbackPolicy, LinearGaussianPolicy

METHODS = ("adam", "lstsq")
#: The validation share of each method when ``BCConfig.validation_fraction`` is None.
DEFAULT_VALIDATION_FRACTION = {"adam": 0.1, "lstsq": 0.0}


@dataclass(frozen=True)
class BCConfig:
    """Settings of :class:`BehaviorCloning`."""

    learning_rate: float = 1e-3
    """Adam step size."""
    batch_size: int = 64
    """Transitions per minibatch (the last one of an epoch may be smaller)."""
    epochs: int = 100
    """Passes over the training transitions (at most; see ``patience``)."""
    validation_fraction: float | None = None
    """Share of transitions held out (seeded) for the validation loss, in [0, 1); 0 trains on all
    of them and disables early stopping. ``None``: the method's default
    (:attr:`held_out_fraction`), 0.1 for ``"adam"`` (for early stopping) and 0 for ``"lstsq"``
    (a closed-form fit with nothing to stop early)."""
    patience: int | None = 10
    """Stop after this many epochs without a new best validation loss, and restore the best
    parameters; None trains for all ``epochs`` (still restoring the best)."""
    entropy_coef: float = 0.0
    """Weight of the entropy bonus for stochastic policies (>= 0); must be 0 for deterministic ones."""
    seed: int = 0
    """Seeds the validation split and the minibatch order."""
    method: Literal["adam", "lstsq"] = "adam"
    """``"adam"`` (gradient steps, any policy) or ``"lstsq"`` (closed-form least squares, for
    LinearGaussianPolicy and LinearFeedbackPolicy only; ``learning_rate``, ``batch_size``,
    ``epochs`` and ``patience`` do not apply to it; it uses every transition unless
    ``validation_fraction`` is given)."""
    ridge: float = 0.0
    """Ridge penalty ``ridge ||W||_F^2`` of ``"lstsq"`` (>= 0; on the sum, not the mean, of the
    squared errors); must be 0 for ``"adam"``. With 0, data that do not determine ``W`` (fewer
    independent states than features) raise instead of returning one of many solutions."""

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"BCConfig.method: expected one of {METHODS}, got {self.method!r}")
        if not (isinstance(self.ridge, (int, float)) and math.isfinite(self.ridge) and self.ridge >= 0.0):
            raise ValueError(f"BCConfig.ridge: expected a finite value >= 0, got {self.ridge!r}")
        if self.method == "adam" and self.ridge != 0.0:
            raise ValueError(
                "BCConfig.ridge: applies to method='lstsq' only, expected 0 with method='adam', "
                f"got {self.ridge!r}"
            )
        if self.method == "lstsq" and self.entropy_coef != 0.0:
            raise ValueError(
                "BCConfig.entropy_coef: method='lstsq' fits the mean only (the entropy depends on sigma "
                f"alone), expected 0, got {self.entropy_coef!r}"
            )
        check_positive(self, "learning_rate")
        check_positive(self, "batch_size", "epochs", integer=True)
        if self.validation_fraction is not None and not (
            isinstance(self.validation_fraction, (int, float))
            and not isinstance(self.validation_fraction, bool)
            and 0.0 <= self.validation_fraction < 1.0
        ):
            raise ValueError(
                "BCConfig.validation_fraction: expected None (the method's default) or a value in "
                f"[0, 1), got {self.validation_fraction!r}"
            )
        if self.patience is not None:
            check_positive(self, "patience", integer=True)
        if not (math.isfinite(self.entropy_coef) and self.entropy_coef >= 0.0):
            raise ValueError(
                f"BCConfig.entropy_coef: expected a finite value >= 0, got {self.entropy_coef!r}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"BCConfig.seed: expected an integer, got {self.seed!r}")

    @property
    def held_out_fraction(self) -> float:
        """The validation share :meth:`BehaviorCloning.fit` uses: ``validation_fraction``, or where
        it is ``None`` 0.1 for ``"adam"`` and 0 for ``"lstsq"``."""
        if self.validation_fraction is not None:
            return float(self.validation_fraction)
        return DEFAULT_VALIDATION_FRACTION[self.method]


@dataclass(frozen=True)
class BCMetrics:
    """What :meth:`BehaviorCloning.fit` did.

    * ``train_loss [epochs run]`` — the optimised objective (with the entropy term), averaged over
      the epoch's minibatches;
    * ``validation_loss [epochs run]`` — the imitation loss (negative log-likelihood or squared
      error, without the entropy term) on the held-out transitions after each epoch; empty when
      nothing is held out (``BCConfig.held_out_fraction == 0``, the default of ``"lstsq"``);
    * ``best_epoch`` — index of the epoch whose parameters the policy holds (the last one without
      validation); ``stopped_early`` — whether ``patience`` ended training before ``epochs``;
    * ``num_train``, ``num_validation`` — transitions in each split;
    * ``optimizer_steps`` — Adam steps taken (0 for ``"lstsq"``), to compare methods at equal
      optimisation effort;
    * ``residual_rms [act_dim]`` — ``"lstsq"`` only (else empty): root-mean-square training residual
      of each action dimension, the maximum-likelihood ``sigma`` of a linear Gaussian.

    With ``"lstsq"`` there is one "epoch": the losses have one entry each and ``best_epoch`` is 0.
    """

    train_loss: tuple[float, ...]
    validation_loss: tuple[float, ...]
    best_epoch: int
    stopped_early: bool
    num_train: int
    num_validation: int
    optimizer_steps: int = 0
    residual_rms: tuple[float, ...] = ()


class BehaviorCloning:
    """Clone demonstrations into ``policy`` (trained in place) with :class:`BCConfig`."""

    name = "BehaviorCloning"

    def __init__(self, policy: Any, config: BCConfig | None = None) -> None:
        self.config = BCConfig() if config is None else config
        if not isinstance(self.config, BCConfig):
            raise TypeError(f"config: expected BCConfig, got {type(self.config).__name__}")
        if isinstance(policy, StochasticPolicy):
            self.stochastic = True
        elif isinstance(policy, DeterministicPolicy):
            if not isinstance(policy.action_space, spaces.Box):
                raise TypeError(
                    f"policy: a DeterministicPolicy over {policy.action_space!r} has no gradient to clone "
                    "with; use a StochasticPolicy (SoftmaxPolicy, CategoricalMLPPolicy) for Discrete actions"
                )
            if self.config.entropy_coef != 0.0:
                raise ValueError(
                    f"BCConfig.entropy_coef: a DeterministicPolicy has no entropy, expected 0, "
                    f"got {self.config.entropy_coef!r}"
                )
            self.stochastic = False
        else:
            raise TypeError(
                "policy: expected an mbpg StochasticPolicy or DeterministicPolicy (a torch policy), "
                f"got {type(policy).__name__}"
            )
        if self.config.method == "lstsq" and not isinstance(
            policy, (LinearGaussianPolicy, LinearFeedbackPolicy)
        ):
            raise TypeError(
                "BCConfig.method='lstsq' fits policies linear in their features (LinearGaussianPolicy, "
                f"LinearFeedbackPolicy), got {type(policy).__name__}; use method='adam'"
            )
        self.params = [p for p in policy.parameters() if p.requires_grad]
        if not self.params:
            raise ValueError(f"policy: {type(policy).__name__} has no trainable parameters")
        self.policy = policy
        self.optimizer = torch.optim.Adam(self.params, lr=self.config.learning_rate)

    def _tensors(self, demos: Demonstrations) -> tuple[torch.Tensor, torch.Tensor]:
        space = self.policy.observation_space
        dtype = self.policy._dtype()
        if isinstance(space, spaces.Discrete):
            # Raw observations (from ``start``), as the environment gave them; obs_to_tensor one-hots.
            obs = torch.as_tensor(demos.observations.astype(np.int64))
        else:
            obs = torch.as_tensor(demos.observations, dtype=dtype)
        if isinstance(self.policy.action_space, spaces.Discrete):
            act = torch.as_tensor(demos.actions.astype(np.int64))
        else:
            act = torch.as_tensor(demos.actions.reshape(len(demos), -1), dtype=dtype)
        return obs, act

    def _loss(self, obs: torch.Tensor, act: torch.Tensor, *, regularize: bool) -> torch.Tensor:
        if self.stochastic:
            dist = self.policy.distribution(obs)
            loss = -dist.log_prob(act).mean()
            if regularize and self.config.entropy_coef:
                loss = loss - self.config.entropy_coef * dist.entropy().mean()
            return loss
        return ((self.policy(obs) - act) ** 2).mean()

    def fit(self, demonstrations: Demonstrations) -> BCMetrics:
        """Train on ``demonstrations`` (checked to fit the policy's spaces); returns :class:`BCMetrics`."""
        if not isinstance(demonstrations, Demonstrations):
            raise TypeError(f"demonstrations: expected Demonstrations, got {type(demonstrations).__name__}")
        demonstrations.check_fits(self.policy)
        cfg = self.config
        obs, act = self._tensors(demonstrations)
        M = len(demonstrations)
        gen = torch.Generator().manual_seed(int(cfg.seed))
        fraction = cfg.held_out_fraction
        n_val = round(fraction * M) if fraction > 0 else 0
        if fraction > 0:
            n_val = max(1, n_val)
            if n_val >= M:
                raise ValueError(
                    f"demonstrations: {M} transitions leave none for training with "
                    f"validation_fraction={fraction}; collect more or lower it"
                )
        perm = torch.randperm(M, generator=gen)
        val_idx, train_idx = perm[:n_val], perm[n_val:]
        if cfg.method == "lstsq":
            return self._fit_lstsq(obs, act, train_idx, val_idx)
        train_losses: list[float] = []
        val_losses: list[float] = []
        best, best_epoch, best_state, since_best = math.inf, 0, None, 0
        stopped_early = False
        steps = 0
        for epoch in range(cfg.epochs):
            order = train_idx[torch.randperm(len(train_idx), generator=gen)]
            total = 0.0
            for start in range(0, len(order), cfg.batch_size):
                idx = order[start : start + cfg.batch_size]
                loss = self._loss(obs[idx], act[idx], regularize=True)
                self.optimizer.zero_grad()
                loss.backward()
                # Before the step, so a NaN (a Tanh-Gaussian given an action on its bound) leaves the
                # parameters as they were.
                grads = [p.grad.reshape(-1) for p in self.params if p.grad is not None]
                check_finite(self.name, epoch, loss=loss, gradient=torch.cat(grads) if grads else loss)
                self.optimizer.step()
                steps += 1
                total += float(loss.detach()) * len(idx)
            train_losses.append(total / len(order))
            if n_val:
                with torch.no_grad():
                    v = float(self._loss(obs[val_idx], act[val_idx], regularize=False))
                val_losses.append(v)
                if v < best:
                    best, best_epoch, since_best = v, epoch, 0
                    best_state = copy.deepcopy(self.policy.state_dict())
                else:
                    since_best += 1
                    if cfg.patience is not None and since_best >= cfg.patience:
                        stopped_early = epoch + 1 < cfg.epochs
                        break
            else:
                best_epoch = epoch
        if best_state is not None:
            self.policy.load_state_dict(best_state)
        return BCMetrics(
            train_loss=tuple(train_losses),
            validation_loss=tuple(val_losses),
            best_epoch=best_epoch,
            stopped_early=stopped_early,
            num_train=len(train_idx),
            num_validation=n_val,
            optimizer_steps=steps,
        )

    def _fit_lstsq(
        self, obs: torch.Tensor, act: torch.Tensor, train_idx: torch.Tensor, val_idx: torch.Tensor
    ) -> BCMetrics:
        policy, ridge = self.policy, float(self.config.ridge)
        with torch.no_grad():
            X = policy.features(obs).to(torch.float64)
            if isinstance(policy, LinearFeedbackPolicy):
                X = X - policy.x_ref.to(torch.float64)
                has_bias = False
            else:
                has_bias = policy.linear.bias is not None
        X, Y = X.numpy(), act.to(torch.float64).numpy()
        Xt, Yt = X[train_idx.numpy()], Y[train_idx.numpy()]
        D = X.shape[1]
        design = np.hstack([Xt, np.ones((len(Xt), 1))]) if has_bias else Xt
        target = Yt
        if ridge > 0.0:
            # Ridge as extra rows sqrt(ridge) [I 0] with target 0: the same minimiser as
            # (X'X + ridge I)^-1 X'Y, without squaring the condition number; the bias row is free.
            penalty = np.zeros((D, design.shape[1]))
            penalty[:, :D] = math.sqrt(ridge) * np.eye(D)
            design = np.vstack([design, penalty])
            target = np.vstack([Yt, np.zeros((D, Yt.shape[1]))])
        coef, _, rank, _ = np.linalg.lstsq(design, target, rcond=None)
        if rank < design.shape[1]:
            raise ValueError(
                f"demonstrations: the {len(Xt)} training states span {rank} of the {design.shape[1]} "
                "directions of the least-squares fit, so the gain is not determined; collect more varied "
                "states or set BCConfig.ridge > 0"
            )
        check_finite(self.name, 0, coefficients=torch.as_tensor(coef))
        W = coef[:D].T
        with torch.no_grad():
            if isinstance(policy, LinearFeedbackPolicy):
                policy.feedback_gain = -W  # u = -K (x - x_ref)
            else:
                policy.gain = W
                if has_bias:
                    policy.linear.bias.copy_(torch.as_tensor(coef[D], dtype=policy.linear.bias.dtype))
        residual = Yt - (design[: len(Xt)] @ coef)
        with torch.no_grad():
            train = float(self._loss(obs[train_idx], act[train_idx], regularize=False))
            val = (float(self._loss(obs[val_idx], act[val_idx], regularize=False)),) if len(val_idx) else ()
        return BCMetrics(
            train_loss=(train,),
            validation_loss=val,
            best_epoch=0,
            stopped_early=False,
            num_train=len(train_idx),
            num_validation=len(val_idx),
            residual_rms=tuple(float(v) for v in np.sqrt((residual**2).mean(axis=0))),
        )
