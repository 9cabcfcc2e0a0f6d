"""Importance-sampled policy gradient that reuses every past batch.

Tang & Abbeel 2010, "On a Connection between Importance Sampling and the Likelihood Ratio Policy
Gradient", NIPS: the importance-sampled return ``J^(theta) = E_q[p_theta(tau) / q(tau) r(tau)]``
(poster, "Importance Sampling") has, at the sampling policy, the REINFORCE gradient (poster,
"Importance Sampling and PGMs"); away from it, its gradient estimates ``grad J(theta)`` from all
past trajectories. Here per decision (Precup, Sutton & Singh 2000, Eq. 5: reward ``t`` is weighted
by the ratio of its prefix only), with ``q`` the mixture of the stored batches' behaviour policies
``theta_1..theta_B`` weighted by their episode counts ``n_j`` (the balance heuristic of multiple
importance sampling, Veach & Guibas 1995; the poster's ``q_theta^h`` over the history):

    w_it(theta) = pi_theta(a_0..a_t | s_0..s_t) / sum_j (n_j / N) pi_theta_j(a_0..a_t | s_0..s_t)
    J^(theta)   = 1/N sum_i sum_t w_it gamma^t r_it
    g_h         = 1/N sum_i sum_t w_it C_ith (gamma^t r_it - b_th)
    C_it        = sum_{k<=t} grad log pi_theta(a_k | s_k)

The dynamics cancel in every ratio and the mixture does not depend on ``theta``, so
``grad w_it = w_it C_it``. With only the current batch ``w = 1`` and ``g`` is GPOMDP's estimate
(:class:`mbpg.learners.likelihood_ratio.GPOMDP`), with or without the optimal baseline: both keep
a terminated episode in the baseline's averages in its absorbing zero-reward state
(:attr:`mbpg.rollout.Episodes.live`).
Each weight is at most ``N / n_j`` on the episodes of batch ``j`` at ``theta = theta_j``, which
the plain (one-policy) ratios are not.

Generalised minimum-variance baseline (the poster's "A Generalization of Min Variance Baseline",
component-wise and per step as in Peters & Schaal 2008, Neural Networks 21, Eq. 13). Each term
``X = w C_h (rho - b)`` of ``g_h`` (``rho = gamma^t r_t``) keeps its mean for any constant ``b``,
because ``E_mix[w C_h] = E_theta[C_h] = 0``. So ``Var X = E[w^2 C_h^2 (rho - b)^2] - (E X)^2``,
and ``d/db = -2 E[w^2 C_h^2 (rho - b)] = 0`` gives

    b_th = E[w_t^2 C_th^2 rho_t] / E[w_t^2 C_th^2]

(ignoring covariances between steps, as Eq. 13 does). With ``w = 1`` it is GPOMDP's optimal
baseline. It is computed leave-one-out (episode ``i``'s from the other episodes), as GPOMDP's:
exactly unbiased on one batch; across several behaviour policies an O(1/N) bias remains, since only
the sum over all episodes of ``w C`` has zero mean, not each episode's term.

Effective sample size (Kong 1992; Liu 2008, Sec. 2.5, the poster's ref. [5]) of the
whole-episode weights, ``ESS = (sum_i w_i)^2 / sum_i w_i^2``: when ``ESS / N`` falls below
``min_ess_fraction`` at a new batch, the oldest batches are dropped; during the extra steps on one
batch (``steps_per_batch``), the steps stop. Truncation (Ionides 2008, "Truncated Importance
Sampling", JCGS 17(2), Eq. 2.3): ``w <- min(w, c * mean_i w_it)`` per step (``c = sqrt(N)`` is
Ionides' rate); it bounds the variance at the cost of a bias, and is off by default.

Not implemented from the poster: its search with natural finite-difference steps and a line
search started from every past ``theta``; steps here are plain gradient ascent or Adam.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch

from mbpg import estimators as est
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
from mbpg.learners.likelihood_ratio import OPTIMIZERS
from mbpg.learners.scores import episode_scores, log_probs
from mbpg.rollout import Batch, Episodes

IS_BASELINES = ("none", "optimal")
_PADDED = ("obs", "actions", "rewards", "log_probs", "mask")  # the [E, L, ...] fields of Episodes


@dataclass(frozen=True)
class ImportanceSampledPGConfig:
    """Configuration of :class:`ImportanceSampledPG`."""

    learning_rate: float = 0.01
    """Step size: of plain gradient ascent (``optimizer="sgd"``) or of Adam."""
    batch_episodes: int = 10
    """Complete episodes collected per update."""
    discount: float = 0.99
    """Discount of the objective ``E[sum_t discount^t r_t]``."""
    baseline: Literal["none", "optimal"] = "optimal"
    """``"none"`` or ``"optimal"`` (the generalised minimum-variance baseline, per step and component)."""
    optimizer: Literal["sgd", "adam"] = "sgd"
    """``"sgd"`` (theta += learning_rate * g) or ``"adam"``."""
    max_grad_norm: float | None = None
    """Rescale the gradient estimate to at most this norm (None: never)."""
    max_batches: int = 10
    """Memory bound: batches kept (the newest; the oldest is dropped first)."""
    min_ess_fraction: float = 0.1
    """Drop old batches (at a new batch) or stop stepping (within one) when ESS / N falls below this."""
    steps_per_batch: int = 1
    """Gradient steps per collected batch, each re-weighting all stored data at the new theta."""
    truncation: float | None = None
    """``c``: truncate each weight at ``c`` times the mean weight of its step (None: no truncation)."""
    num_envs: int = 8
    """Parallel environments the episodes are drawn from."""
    seed: int = 0
    """Seeds the environments and the action noise."""

    def __post_init__(self) -> None:
        check_positive(self, "learning_rate")
        check_positive(self, "batch_episodes", "max_batches", "steps_per_batch", "num_envs", integer=True)
        check_unit_interval(self, "discount", "min_ess_fraction")
        if self.baseline not in IS_BASELINES:
            raise ValueError(
                f"{type(self).__name__}.baseline: expected one of {IS_BASELINES}, got {self.baseline!r}"
            )
        if self.optimizer not in OPTIMIZERS:
            raise ValueError(
                f"{type(self).__name__}.optimizer: expected one of {OPTIMIZERS}, got {self.optimizer!r}"
            )
        if self.max_grad_norm is not None:
            check_positive(self, "max_grad_norm")
        if self.truncation is not None and not self.truncation >= 1.0:
            # c < 1 would cap every weight below the mean weight: no longer an estimate of anything.
            raise ValueError(
                f"{type(self).__name__}.truncation: expected None or c >= 1, got {self.truncation!r}"
            )


def _pad(arr: np.ndarray, length: int, *, edge: bool = False) -> np.ndarray:
    """``arr [E, L, ...]`` padded to ``[E, length, ...]`` with zeros, or with its last step (``edge``)."""
    widths = [(0, 0), (0, length - arr.shape[1])] + [(0, 0)] * (arr.ndim - 2)
    return np.pad(arr, widths, mode="edge" if edge else "constant")


def _concat(a: Episodes, b: Episodes) -> Episodes:
    """The episodes of ``a`` then ``b``, padded to the longer of the two."""
    length = max(a.mask.shape[1], b.mask.shape[1])
    out = {}
    for f in dataclasses.fields(Episodes):
        x, y = getattr(a, f.name), getattr(b, f.name)
        if f.name in _PADDED:
            x, y = _pad(x, length), _pad(y, length)
        out[f.name] = np.concatenate([x, y])
    return Episodes(**out)


def _select(ep: Episodes, keep: np.ndarray) -> Episodes:
    """Episodes ``keep`` (a boolean ``[E]``), padding trimmed to the longest one kept."""
    length = int(ep.lengths[keep].max())
    return Episodes(
        **{
            f.name: getattr(ep, f.name)[keep][:, :length] if f.name in _PADDED else getattr(ep, f.name)[keep]
            for f in dataclasses.fields(Episodes)
        }
    )


class ImportanceSampledPG(BatchLearner):
    """Per-decision, mixture-weighted importance-sampled GPOMDP over the last ``max_batches`` batches."""

    name = "ImportanceSampledPG"
    config_class = ImportanceSampledPGConfig

    def __init__(self, policy: StochasticPolicy, config: ImportanceSampledPGConfig | None = None) -> None:
        config = self.checked_config(config)
        require_stochastic(policy, self.name)
        super().__init__(policy, config)
        self.optimizer = (
            torch.optim.Adam(policy.parameters(), lr=config.learning_rate)
            if config.optimizer == "adam"
            else None
        )
        self._scratch = copy.deepcopy(policy)  # evaluates log-probs under past behaviour parameters
        self.clear_history()

    def clear_history(self) -> None:
        """Forget every stored batch."""
        self._episodes: Episodes | None = None  # the stored episodes [E, L], all batches
        self._batch_of = np.zeros(0, dtype=np.int64)  # [E]: index of the batch that collected each
        self._logq = torch.zeros(0, 0, 0, dtype=torch.float64)  # [E, L, B] cumulative log pi_theta_j
        self._thetas: list[torch.Tensor] = []  # [B] behaviour parameters, oldest first
        self._counts: list[int] = []  # [B] episodes per batch

    @property
    def num_batches(self) -> int:
        """Batches currently stored."""
        return len(self._counts)

    def _cum_log_probs(self, policy: StochasticPolicy, episodes: Episodes) -> torch.Tensor:
        with torch.no_grad():
            return log_probs(policy, episodes).double().cumsum(dim=1)  # [E, L], constant on padding

    def add_batch(self, batch: Batch) -> None:
        """Store the complete episodes of ``batch``, collected by the current policy."""
        new = batch.episodes()
        if len(new) == 0:
            raise ValueError(f"{self.name}: batch has no complete episode; collect it with episodes=")
        with torch.no_grad():
            step = log_probs(self._policy, new).double().numpy()
        recorded = np.where(new.mask, new.log_probs, 0.0)
        tolerance = 1e4 * torch.finfo(next(self._policy.parameters()).dtype).eps
        if not np.all(np.abs(step - recorded) <= tolerance * (1.0 + np.abs(recorded))):
            raise ValueError(
                f"{self.name}: the batch's log-probs differ from the current policy's (largest gap "
                f"{np.nanmax(np.abs(step - recorded)):.3g}); add_batch needs a batch collected by the "
                "current policy"
            )
        lp_new = torch.as_tensor(step).cumsum(dim=1)
        cols = []
        for theta in self._thetas:
            set_flat_parameters(self._scratch, theta)
            cols.append(self._cum_log_probs(self._scratch, new))
        logq_new = torch.stack([*cols, lp_new], dim=2)  # [E_new, L_new, B + 1]
        if self._episodes is None:
            self._episodes, self._logq = new, logq_new
        else:
            old = self._episodes
            logq_old = torch.cat([self._logq, self._cum_log_probs(self._policy, old)[..., None]], dim=2)
            self._episodes = _concat(old, new)
            length = self._episodes.mask.shape[1]
            # Cumulative log-probs stay constant after an episode ends (no more actions).
            self._logq = torch.cat(
                [torch.as_tensor(_pad(q.numpy(), length, edge=True)) for q in (logq_old, logq_new)]
            )
        self._batch_of = np.concatenate([self._batch_of, np.full(len(new), self.num_batches)])
        self._thetas.append(flat_parameters(self._policy))
        self._counts.append(len(new))
        while self.num_batches > self.config.max_batches:
            self.drop_oldest()

    def drop_oldest(self) -> None:
        """Forget the oldest stored batch."""
        keep = self._batch_of != 0
        self._episodes = _select(self._episodes, keep)
        self._logq = self._logq[torch.as_tensor(keep)][:, : self._episodes.mask.shape[1], 1:]
        self._batch_of = self._batch_of[keep] - 1
        self._thetas.pop(0)
        self._counts.pop(0)

    def _live(self) -> torch.Tensor:
        """``[E, L]``: :attr:`mbpg.rollout.Episodes.live` of the stored episodes."""
        return torch.as_tensor(self._episodes.live)

    def importance_weights(self) -> torch.Tensor:
        """Per-decision mixture weights ``w_it`` at the current theta, zero off :meth:`_live`: ``[E, L]``.

        After a terminal state the weight stays that of the whole episode.
        """
        if self._episodes is None:
            raise ValueError(f"{self.name}: no stored batch; call add_batch or update first")
        lp = self._cum_log_probs(self._policy, self._episodes)
        counts = torch.tensor(self._counts, dtype=torch.float64)
        log_mix = torch.logsumexp(self._logq + torch.log(counts / counts.sum()), dim=2)
        return torch.exp(lp - log_mix) * self._live()

    def effective_sample_size(self, weights: torch.Tensor) -> float:
        """Kish's ``(sum w)^2 / sum w^2`` of the whole-episode weights ``weights[i, T_i - 1]``."""
        lengths = torch.as_tensor(self._episodes.lengths)
        w = weights[torch.arange(len(lengths)), lengths - 1]
        return float(w.sum() ** 2 / (w**2).sum()) if float((w**2).sum()) > 0 else 0.0

    def gradient(self, weights: torch.Tensor | None = None) -> tuple[torch.Tensor, dict[str, float]]:
        """``g [D]``, the estimate of ``grad J`` at the current theta from every stored episode."""
        w = self.importance_weights() if weights is None else weights
        ep = self._episodes
        mask, live = torch.as_tensor(ep.mask), self._live()
        truncated = 0.0
        if self.config.truncation is not None:
            cap = self.config.truncation * w.sum(dim=0) / live.sum(dim=0).clamp(min=1)  # [L]
            truncated = float(((w > cap) & mask).sum() / mask.sum())
            w = torch.minimum(w, cap)
        powers = self.config.discount ** torch.arange(mask.shape[1], dtype=torch.float64)
        rho = torch.as_tensor(ep.rewards).double() * powers * mask  # gamma^t r_t, zero on padding
        cum = episode_scores(self._policy, ep).double().cumsum(dim=1)  # C_it [E, L, D], frozen after the end
        if self.config.baseline == "optimal":
            sq = ((w**2)[..., None] * cum**2).numpy()  # zero where w = 0: padding of unterminated episodes
            # Leave-one-out, as GPOMDP's: episode i's baseline from the others, [E, L, D].
            b = torch.as_tensor(est.leave_one_out_ratio(sq * rho[..., None].numpy(), sq, 0.0))
        else:
            b = torch.zeros(1, 1, cum.shape[2], dtype=torch.float64)
        g = (w[..., None] * cum * (rho[..., None] - b)).sum(dim=(0, 1)) / len(ep)
        return g, {"truncated_fraction": truncated, "estimated_return": float((w * rho).sum() / len(ep))}

    def _step(self, g: torch.Tensor) -> float:
        norm = float(g.norm())
        check_finite(self.name, self.iteration, gradient=g)  # before any parameter changes
        if self.config.max_grad_norm is not None and norm > self.config.max_grad_norm:
            g = g * (self.config.max_grad_norm / norm)
        theta = flat_parameters(self._policy)
        if self.optimizer is None:
            new = theta + self.config.learning_rate * g.to(theta.dtype)
            check_finite(self.name, self.iteration, parameters=new)
            set_flat_parameters(self._policy, new)
            return norm
        offset = 0
        for p in self._policy.parameters():
            p.grad = -g[offset : offset + p.numel()].reshape(p.shape).to(p.dtype)
            offset += p.numel()
        self.optimizer.step()
        if not torch.isfinite(flat_parameters(self._policy)).all():
            set_flat_parameters(self._policy, theta)
            check_finite(self.name, self.iteration, parameters=torch.tensor(float("nan")))
        return norm

    def update(self, batch: Batch) -> dict[str, float]:
        self.add_batch(batch)
        newest = self._batch_of == self.num_batches - 1
        new_return = float(self._episodes.returns(self.config.discount)[newest].mean())
        frac = self.config.min_ess_fraction
        dropped, steps, first_ess, first_n, info, norm = 0, 0, 0.0, 0, {}, 0.0
        for k in range(self.config.steps_per_batch):
            w = self.importance_weights()
            ess = self.effective_sample_size(w)
            if k == 0:
                while ess < frac * len(self._episodes) and self.num_batches > 1:
                    self.drop_oldest()
                    dropped += 1
                    w = self.importance_weights()
                    ess = self.effective_sample_size(w)
                first_ess, first_n = ess, len(self._episodes)
            elif ess < frac * len(self._episodes):
                break  # theta has left the region the stored data covers: stop reusing it
            g, info = self.gradient(w)
            norm = self._step(g)
            steps += 1
        return {
            "return": new_return,
            "grad_norm": norm,
            "ess": first_ess,
            "ess_fraction": first_ess / first_n,
            "ess_fraction_last": ess / len(self._episodes),
            "batches": float(self.num_batches),
            "dropped": float(dropped),
            "inner_steps": float(steps),
            **info,
        }

    # -- persistence: the stored batches travel with the checkpoint, so a loaded learner continues
    # -- exactly as the saved one would.

    def extra_state(self) -> dict[str, Any]:
        state: dict[str, Any] = {
            "optimizer": self.optimizer.state_dict() if self.optimizer is not None else None
        }
        if self._episodes is not None:
            ep = self._episodes
            state["history"] = {
                **{f.name: torch.as_tensor(getattr(ep, f.name)) for f in dataclasses.fields(Episodes)},
                "batch_of": torch.as_tensor(self._batch_of),
                "logq": self._logq.clone(),
                "thetas": torch.stack(self._thetas),
                "counts": torch.tensor(self._counts, dtype=torch.int64),
            }
        return state

    def load_extra_state(self, state: dict[str, Any]) -> None:
        if self.optimizer is not None:
            self.optimizer.load_state_dict(state["optimizer"])
        self._scratch = copy.deepcopy(self._policy)  # buffers as loaded
        hist = state.get("history")
        if hist is None:
            self.clear_history()
            return
        self._episodes = Episodes(**{f.name: hist[f.name].numpy() for f in dataclasses.fields(Episodes)})
        self._batch_of = hist["batch_of"].numpy()
        self._logq = hist["logq"].clone()
        self._thetas = list(hist["thetas"].unbind(0))
        self._counts = [int(c) for c in hist["counts"]]
