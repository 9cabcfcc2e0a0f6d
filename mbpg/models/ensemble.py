"""The probabilistic MLP ensemble of PETS and MBPO: :class:`EnsembleModel`.

Chua, Calandra, McAllister & Levine 2018, "Deep RL in a handful of trials using probabilistic
dynamics models", NeurIPS (PETS); Janner, Fu, Zhang & Levine 2019, "When to trust your model:
model-based policy optimization", NeurIPS (MBPO). ``E`` MLPs with Gaussian heads predict the
normalized state difference ``x' - x`` (and optionally the reward), trained on bootstrapped data by
the Gaussian negative log-likelihood (PETS Eq. 1) with holdout early stopping; an optional Bernoulli
classifier predicts the termination.
"""

from __future__ import annotations

import copy
import math
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from mbpg.checkpoint import load_checkpoint, save_checkpoint
from mbpg.models.linear import check_pair, unbatch
from mbpg.models.transitions import (
    _MIN_STD,
    FitMetrics,
    Transitions,
    _calibration,
    _check_kind,
    _normalized_mse,
    _split,
)

__all__ = ["EnsembleLinear", "EnsembleModel"]


class EnsembleLinear(nn.Module):
    """``E`` independent affine layers in one ``baddbmm``: ``[E, B, in] -> [E, B, out]``.

    Weights ``[E, in, out]`` drawn from a normal truncated at 2 std with std ``1 / (2 sqrt(in))``
    (the PETS / mbrl-lib initialisation), biases zero.
    """

    def __init__(
        self,
        ensemble_size: int,
        in_features: int,
        out_features: int,
        *,
        generator: torch.Generator,
        dtype: torch.dtype,
    ) -> None:
        super().__init__()
        std = 1.0 / (2.0 * math.sqrt(in_features))
        weight = torch.empty(ensemble_size, in_features, out_features, dtype=dtype)
        nn.init.trunc_normal_(weight, std=std, a=-2 * std, b=2 * std, generator=generator)
        self.weight = nn.Parameter(weight)
        self.bias = nn.Parameter(torch.zeros(ensemble_size, 1, out_features, dtype=dtype))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleModel(nn.Module):
    """Probabilistic MLP ensemble predicting ``x' - x`` (PETS, Chua et al. 2018; MBPO), and
    optionally the reward and the termination (MBPO, Janner et al. 2019).

    Each member ``e`` maps normalised ``(x, u)`` to a Gaussian over the normalised difference, with
    log-variance softly clamped between learned bounds (PETS App. A.1):
    ``lv = max_lv - softplus(max_lv - raw)``, ``lv = min_lv + softplus(lv - min_lv)``; the bounds
    are trained with the small penalty ``0.01 (sum max_lv - sum min_lv)``.

    With ``predict_reward=True`` the Gaussian is over ``[x' - x, r]`` (``n + 1`` dimensions, diagonal,
    as MBPO's model predicts the reward as one more output): the reward's mean and raw log-variance
    are a second linear map ``reward_head`` of the same hidden features, with its own normaliser
    and log-variance bounds, and the NLL (PETS Eq. 1) is averaged over all ``n + 1`` dimensions.
    ``head`` stays the state part alone. With ``predict_termination=True`` a separate small
    classifier ensemble ``termination_net`` (the same hidden sizes, SiLU, one logit) gives
    ``logit P(terminated | x, u)``, trained in the same fit after the Gaussian part, on the same
    bootstrap rows, by binary cross-entropy with its own holdout early stopping (a separate network,
    so the rare terminal transitions neither wait on nor disturb the dynamics' features).

    Args:
        state_dim: ``n``.
        action_dim: ``m``.
        ensemble_size: members ``E``.
        hidden_sizes: widths of the hidden layers (SiLU, i.e. swish as in PETS).
        learning_rate: Adam's step size.
        weight_decay: Adam's weight decay.
        batch_size: minibatch per member per gradient step.
        patience: epochs without a relative holdout improvement above ``min_improvement`` before
            early stopping; the parameters of the best holdout epoch are restored.
        min_improvement: relative decrease of the holdout score (the normalised MSE of the
            Gaussian outputs; the BCE for the termination classifier) that counts as improvement.
        sample_members: what :meth:`step_members` returns: a draw from member ``e``'s Gaussian
            (``True``, PETS' TS-infinity with aleatoric noise) or its mean (``False``).
        predict_reward: also predict the reward ``r(x, u)`` (needs ``Transitions.rewards`` to fit).
        predict_termination: also predict ``P(terminated | x, u)`` (needs ``Transitions.terminated``).
        dtype: float32 (default, fast) or float64; numpy in/out is float64 either way.
        seed: seeds the ``torch.Generator`` of the initialisation and of ``step_members`` sampling
            (the extra heads are drawn after the state head, so the state part starts the same
            with or without them).
    """

    def __init__(
        self,
        state_dim: int,
        action_dim: int,
        *,
        ensemble_size: int = 5,
        hidden_sizes: tuple[int, ...] = (200, 200),
        learning_rate: float = 1e-3,
        weight_decay: float = 0.0,
        batch_size: int = 256,
        patience: int = 5,
        min_improvement: float = 0.01,
        sample_members: bool = False,
        predict_reward: bool = False,
        predict_termination: bool = False,
        dtype: torch.dtype = torch.float32,
        seed: int = 0,
    ) -> None:
        super().__init__()
        for name, value in (
            ("state_dim", state_dim),
            ("action_dim", action_dim),
            ("ensemble_size", ensemble_size),
            ("batch_size", batch_size),
            ("patience", patience),
        ):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"{name}: expected a positive integer, got {value!r}")
        hidden_sizes = tuple(hidden_sizes)
        if not hidden_sizes or any(
            isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1 for h in hidden_sizes
        ):
            raise ValueError(
                f"hidden_sizes: expected a non-empty tuple of positive integers, got {hidden_sizes!r}"
            )
        for name, value in (("learning_rate", learning_rate), ("min_improvement", min_improvement)):
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a positive finite number, got {value!r}")
        if not (isinstance(weight_decay, (int, float)) and math.isfinite(weight_decay) and weight_decay >= 0):
            raise ValueError(f"weight_decay: expected a non-negative finite number, got {weight_decay!r}")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype: expected torch.float32 or torch.float64, got {dtype}")
        for name, value in (("predict_reward", predict_reward), ("predict_termination", predict_termination)):
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"{name}: expected a bool, got {value!r}")
        self.state_dim, self.action_dim = int(state_dim), int(action_dim)
        self.ensemble_size = int(ensemble_size)
        self.hidden_sizes = tuple(int(h) for h in hidden_sizes)
        self.learning_rate, self.weight_decay = float(learning_rate), float(weight_decay)
        self.batch_size, self.patience = int(batch_size), int(patience)
        self.min_improvement = float(min_improvement)
        self.sample_members = bool(sample_members)
        self.predict_reward, self.predict_termination = bool(predict_reward), bool(predict_termination)
        self.dtype, self.seed = dtype, int(seed)

        gen = torch.Generator().manual_seed(self.seed)
        sizes = (self.state_dim + self.action_dim, *self.hidden_sizes)
        E, n = self.ensemble_size, self.state_dim
        self.hidden = nn.ModuleList(
            EnsembleLinear(E, a, b, generator=gen, dtype=dtype)
            for a, b in zip(sizes[:-1], sizes[1:], strict=True)
        )
        self.head = EnsembleLinear(E, sizes[-1], 2 * n, generator=gen, dtype=dtype)
        # Initial bounds of PETS' code (in normalised units here): max 0.5, min -10.
        self.max_logvar = nn.Parameter(torch.full((1, 1, n), 0.5, dtype=dtype))
        self.min_logvar = nn.Parameter(torch.full((1, 1, n), -10.0, dtype=dtype))
        if self.predict_reward:
            self.reward_head = EnsembleLinear(E, sizes[-1], 2, generator=gen, dtype=dtype)
            self.reward_max_logvar = nn.Parameter(torch.full((1, 1, 1), 0.5, dtype=dtype))
            self.reward_min_logvar = nn.Parameter(torch.full((1, 1, 1), -10.0, dtype=dtype))
        if self.predict_termination:
            self.termination_net = nn.ModuleList(
                EnsembleLinear(E, a, b, generator=gen, dtype=dtype)
                for a, b in zip(sizes, (*sizes[1:], 1), strict=True)
            )
        self.register_buffer("in_mean", torch.zeros(sizes[0], dtype=dtype))
        self.register_buffer("in_std", torch.ones(sizes[0], dtype=dtype))
        self.register_buffer("out_mean", torch.zeros(n, dtype=dtype))
        self.register_buffer("out_std", torch.ones(n, dtype=dtype))
        if self.predict_reward:
            self.register_buffer("reward_mean", torch.zeros(1, dtype=dtype))
            self.register_buffer("reward_std", torch.ones(1, dtype=dtype))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))
        self._sample_generator = torch.Generator().manual_seed(self.seed + 1)

    def __repr__(self) -> str:
        extras = "".join(
            f", {name}=True" for name in ("predict_reward", "predict_termination") if getattr(self, name)
        )
        return (
            f"EnsembleModel(state_dim={self.state_dim}, action_dim={self.action_dim}, "
            f"ensemble_size={self.ensemble_size}, hidden_sizes={self.hidden_sizes}{extras})"
        )

    # -- the network ----------------------------------------------------------------------------------

    @staticmethod
    def _bounded_logvar(
        raw: torch.Tensor, max_logvar: torch.Tensor, min_logvar: torch.Tensor
    ) -> torch.Tensor:
        logvar = max_logvar - F.softplus(max_logvar - raw)
        return min_logvar + F.softplus(logvar - min_logvar)

    def _features(self, z: torch.Tensor) -> torch.Tensor:
        """Normalised inputs ``[E, B, n + m]`` -> the last hidden layer ``[E, B, h]``."""
        h = z
        for layer in self.hidden:
            h = F.silu(layer(h))
        return h

    def _state_gaussian(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.head(h)
        mean, raw = out[..., : self.state_dim], out[..., self.state_dim :]
        return mean, self._bounded_logvar(raw, self.max_logvar, self.min_logvar)

    def _forward_normalized(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised inputs ``[E, B, n + m]`` -> the state's normalised ``(mean, log_var)`` ``[E, B, n]``."""
        return self._state_gaussian(self._features(z))

    def _forward_outputs(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalised inputs ``[E, B, n + m]`` -> the normalised Gaussian ``(mean, log_var)``
        ``[E, B, k]`` of ``[x' - x, r]`` (``k = n + 1`` with the reward head, else ``n``)."""
        h = self._features(z)
        mean, logvar = self._state_gaussian(h)
        if self.predict_reward:
            out = self.reward_head(h)
            r_logvar = self._bounded_logvar(out[..., 1:], self.reward_max_logvar, self.reward_min_logvar)
            mean, logvar = torch.cat([mean, out[..., :1]], -1), torch.cat([logvar, r_logvar], -1)
        return mean, logvar

    def _termination_logit(self, z: torch.Tensor) -> torch.Tensor:
        """Normalised inputs ``[E, B, n + m]`` -> the termination classifier's logits ``[E, B]``."""
        h = z
        for index, layer in enumerate(self.termination_net):
            h = layer(h) if index == len(self.termination_net) - 1 else F.silu(layer(h))
        return h[..., 0]

    def _normalize_inputs(self, x: torch.Tensor, u: torch.Tensor) -> torch.Tensor:
        return (torch.cat([x, u], -1) - self.in_mean) / self.in_std

    def _members_forward(self, x: torch.Tensor, u: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Every member on every row: next-state ``(mean, var)`` ``[E, B, n]`` in state units."""
        z = self._normalize_inputs(x, u).expand(self.ensemble_size, -1, -1)
        mean_n, logvar_n = self._forward_normalized(z)
        return x + mean_n * self.out_std + self.out_mean, torch.exp(logvar_n) * self.out_std**2

    def _require_fitted(self) -> None:
        if not bool(self.fitted):
            raise RuntimeError("EnsembleModel: not fitted; call fit(transitions) first")

    def _require_head(self, option: str, method: str) -> None:
        if not getattr(self, option):
            raise RuntimeError(
                f"EnsembleModel.{method}: expected a model built with {option}=True, got {option}=False"
            )

    def _inputs(self, state: Any, action: Any) -> tuple[torch.Tensor, torch.Tensor, bool, Any]:
        """``(x, u)`` as model-dtype tensors, whether batched, and the dtype to return (None: numpy)."""
        self._require_fitted()
        x, u, batched = check_pair(state, action, self.state_dim, self.action_dim)
        if isinstance(x, torch.Tensor):
            return x.to(self.dtype), u.to(self.dtype), batched, x.dtype
        return torch.as_tensor(x, dtype=self.dtype), torch.as_tensor(u, dtype=self.dtype), batched, None

    @staticmethod
    def _output(value: torch.Tensor, batched: bool, out_dtype: Any) -> Any:
        if out_dtype is None:
            return unbatch(value.detach().cpu().numpy().astype(np.float64), batched)
        return unbatch(value.to(out_dtype), batched)

    # -- prediction -----------------------------------------------------------------------------------

    def predict_members(self, state: Any, action: Any) -> tuple[Any, Any]:
        """Each member's next-state Gaussian: ``(mean [E, B, n], var [E, B, n])`` (numpy or torch)."""
        x, u, batched, out_dtype = self._inputs(state, action)
        with torch.set_grad_enabled(out_dtype is not None and torch.is_grad_enabled()):
            mean, var = self._members_forward(x, u)
        if not batched:
            mean, var = mean[:, 0], var[:, 0]
        return self._output(mean, True, out_dtype), self._output(var, True, out_dtype)

    def predict(self, state: Any, action: Any) -> tuple[Any, Any]:
        """``(mean [B, n], var [B, n])`` of the mixture of the members' Gaussians (equal weights):
        the mean of the means, and total variance = mean aleatoric variance + the variance of the
        members' means (epistemic). numpy in, float64 numpy out; torch in, torch out."""
        x, u, batched, out_dtype = self._inputs(state, action)
        with torch.set_grad_enabled(out_dtype is not None and torch.is_grad_enabled()):
            means, variances = self._members_forward(x, u)
            mean = means.mean(0)
            var = variances.mean(0) + means.var(0, unbiased=False)
        return self._output(mean, batched, out_dtype), self._output(var, batched, out_dtype)

    def step(self, state: Any, action: Any) -> Any:
        """The mean prediction ``[B, n]``; torch in, torch out (differentiable)."""
        x, u, batched, out_dtype = self._inputs(state, action)
        with torch.set_grad_enabled(out_dtype is not None and torch.is_grad_enabled()):
            mean = self._members_forward(x, u)[0].mean(0)
        return self._output(mean, batched, out_dtype)

    def torch_step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Differentiable :meth:`step` on torch tensors (gradients flow to state and action)."""
        if not isinstance(state, torch.Tensor):
            raise TypeError(f"state: expected a torch.Tensor, got {type(state).__name__}")
        return self.step(state, action)

    def linearize(self, state: Any, action: Any) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians of the mean prediction :meth:`step` by autograd, float64 numpy:
        ``A [B, n, n]`` (d next state / d state) and ``B [B, n, m]`` (d next state / d action), or
        ``[n, n]``, ``[n, m]`` for one state. What MPC's LQR terminal cost and iLQR need of a model."""
        x, u, batched, _ = self._inputs(np.asarray(state), np.asarray(action))
        x, u = x.clone().requires_grad_(True), u.clone().requires_grad_(True)
        with torch.enable_grad():
            out = self._members_forward(x, u)[0].mean(0)
            rows_A, rows_B = [], []
            # Rows are independent, so the gradient of output j summed over rows is each row's
            # Jacobian row j: one backward pass per state dimension, for the whole batch.
            for j in range(self.state_dim):
                gx, gu = torch.autograd.grad(out[:, j].sum(), (x, u), retain_graph=j + 1 < self.state_dim)
                rows_A.append(gx)
                rows_B.append(gu)
        A = torch.stack(rows_A, 1).detach().cpu().numpy().astype(np.float64)
        B = torch.stack(rows_B, 1).detach().cpu().numpy().astype(np.float64)
        return unbatch(A, batched), unbatch(B, batched)

    def reward_prediction(self, state: Any, action: Any) -> tuple[Any, Any]:
        """``(mean [B], var [B])`` of the predicted reward, the mixture of the members' Gaussians as
        in :meth:`predict` (``predict_reward=True`` only). numpy in, float64 numpy out; torch in,
        torch out (differentiable)."""
        self._require_head("predict_reward", "reward_prediction")
        x, u, batched, out_dtype = self._inputs(state, action)
        with torch.set_grad_enabled(out_dtype is not None and torch.is_grad_enabled()):
            z = self._normalize_inputs(x, u).expand(self.ensemble_size, -1, -1)
            mean_n, logvar_n = self._forward_outputs(z)
            means = mean_n[..., -1] * self.reward_std + self.reward_mean  # [E, B]
            variances = torch.exp(logvar_n[..., -1]) * self.reward_std**2
            mean = means.mean(0)
            var = variances.mean(0) + means.var(0, unbiased=False)
        return self._output(mean, batched, out_dtype), self._output(var, batched, out_dtype)

    def termination_probability(self, state: Any, action: Any) -> Any:
        """``P(terminated | x, u)`` ``[B]``, the mean of the members' Bernoulli probabilities
        (``predict_termination=True`` only). numpy in, float64 numpy out; torch in, torch out."""
        self._require_head("predict_termination", "termination_probability")
        x, u, batched, out_dtype = self._inputs(state, action)
        with torch.set_grad_enabled(out_dtype is not None and torch.is_grad_enabled()):
            z = self._normalize_inputs(x, u).expand(self.ensemble_size, -1, -1)
            prob = torch.sigmoid(self._termination_logit(z)).mean(0)
        return self._output(prob, batched, out_dtype)

    def step_members(self, state: Any, action: Any, members: Any, *, sample: bool | None = None) -> Any:
        """Row ``i`` propagated by member ``members[i]``: ``[B, n]`` (the ensemble protocol of
        :mod:`planners.sampling_mpc`, trajectory sampling TS-infinity).

        Returns member ``members[i]``'s mean, or a draw from its Gaussian when ``sample`` (default
        :attr:`sample_members`), with the model's seeded generator. Rows are grouped by member into
        a padded ``[E, max count, n + m]`` tensor, so the cost is one pass over the rows, not ``E``.
        """
        return self._rows_by_member(state, action, members, sample, extras=False)[0]

    def transition_members(
        self, state: Any, action: Any, members: Any, *, sample: bool | None = None
    ) -> tuple[Any, Any, Any]:
        """Row ``i`` through member ``members[i]``, every head: ``(next_state [B, n], reward [B] or
        None, termination probability [B] or None)`` (None where the model lacks the head).

        As :meth:`step_members`, the next state and the reward of a row come from the same member;
        with ``sample`` they are one draw of that member's joint Gaussian over ``[x' - x, r]``
        (MBPO's model rollouts), otherwise its mean. The probability is the member's own
        ``sigmoid(logit)``. numpy in, float64 numpy out; torch in, torch out (differentiable)."""
        return self._rows_by_member(state, action, members, sample, extras=True)

    def _interleaved_members(self, rows: int) -> torch.Tensor:
        """``arange(rows) % E`` ``[rows]``, kept for the last few row counts (a planner asks for the
        same one at every step of its horizon)."""
        cache = self.__dict__.setdefault("_interleaved_cache", {})
        members = cache.get(rows)
        if members is None:
            if len(cache) >= 8:
                cache.clear()
            members = cache[rows] = torch.arange(rows) % self.ensemble_size
        return members

    def _rows_by_member(
        self, state: Any, action: Any, members: Any, sample: bool | None, *, extras: bool
    ) -> tuple[Any, Any, Any]:
        x, u, batched, out_dtype = self._inputs(state, action)
        if not batched:
            raise ValueError(f"state: expected a batch [B, {self.state_dim}] for step_members, got one state")
        idx = torch.as_tensor(np.asarray(members) if not isinstance(members, torch.Tensor) else members)
        if idx.shape != (x.shape[0],) or idx.dtype.is_floating_point or idx.dtype == torch.bool:
            raise ValueError(
                f"members: expected integers of shape ({x.shape[0]},), got {idx.dtype} {tuple(idx.shape)}"
            )
        idx = idx.long()
        sample = self.sample_members if sample is None else bool(sample)
        E, B = self.ensemble_size, len(idx)
        # Trajectory sampling assigns row i to member i % E (PETS's particles): the rows grouped by
        # member are then a reshape, the same rows in the same order as the sort below gives.
        interleaved = B > 0 and B % E == 0 and torch.equal(idx, self._interleaved_members(B))
        if not interleaved and B and (idx.min() < 0 or idx.max() >= self.ensemble_size):
            raise ValueError(
                f"members: expected indices in [0, {self.ensemble_size}), got [{idx.min()}, {idx.max()}]"
            )
        if not interleaved:
            counts = torch.bincount(idx, minlength=E)
            starts = torch.cumsum(counts, 0) - counts
            order = torch.argsort(idx, stable=True)
            sorted_members = idx[order]
            position = torch.arange(B) - starts[sorted_members]
        n = self.state_dim
        reward = probability = None
        with torch.set_grad_enabled(out_dtype is not None and torch.is_grad_enabled()):
            z = self._normalize_inputs(x, u)
            if interleaved:
                padded = z.reshape(B // E, E, z.shape[-1]).transpose(0, 1)
            else:
                z = z[order]
                padded = z.new_zeros(E, int(counts.max()) if B else 0, z.shape[-1])
                padded = padded.index_put((sorted_members, position), z)
            if extras:
                mean_n, logvar_n = self._forward_outputs(padded)
            else:
                mean_n, logvar_n = self._forward_normalized(padded)
            logit = self._termination_logit(padded) if extras and self.predict_termination else None
            if interleaved:  # member-major rows, as in the sorted order
                mean_n, logvar_n = mean_n.reshape(B, -1), logvar_n.reshape(B, -1)
            else:
                mean_n, logvar_n = mean_n[sorted_members, position], logvar_n[sorted_members, position]
            if sample:
                noise = torch.randn(mean_n.shape, generator=self._sample_generator, dtype=mean_n.dtype)
                mean_n = mean_n + torch.exp(0.5 * logvar_n) * noise
            if interleaved:
                delta = mean_n.reshape(E, B // E, -1).transpose(0, 1).reshape(B, -1)
            else:
                delta = torch.empty_like(mean_n).index_put((order,), mean_n)
            out = x + delta[:, :n] * self.out_std + self.out_mean
            if extras and self.predict_reward:
                reward = delta[:, n] * self.reward_std + self.reward_mean
            if logit is not None:
                if interleaved:
                    probability = torch.sigmoid(logit).transpose(0, 1).reshape(B)
                else:
                    p_sorted = torch.sigmoid(logit[sorted_members, position])
                    probability = torch.empty_like(p_sorted).index_put((order,), p_sorted)
        out = self._output(out, True, out_dtype)
        if reward is not None:
            reward = self._output(reward, True, out_dtype)
        if probability is not None:
            probability = self._output(probability, True, out_dtype)
        return out, reward, probability

    # -- training -------------------------------------------------------------------------------------

    def _nll(self, mean: torch.Tensor, logvar: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Gaussian NLL per dimension (without log 2 pi / 2), mean over rows and dims: ``[E]``."""
        return (0.5 * ((mean - target) ** 2 * torch.exp(-logvar) + logvar)).mean((-1, -2))

    @staticmethod
    def _bce(logit: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Binary cross-entropy of the termination logits ``[E, B]``, mean over rows: ``[E]``."""
        return F.binary_cross_entropy_with_logits(logit, target, reduction="none").mean(-1)

    def fit(
        self, transitions: Transitions, *, epochs: int = 100, holdout_fraction: float = 0.2, seed: int = 0
    ) -> FitMetrics:
        """Train on ``transitions`` with early stopping on a random holdout; returns the metrics.

        The normalizers are refitted to the training part on every call; the weights continue from
        where they are (a warm start, as MBPO refits on a growing buffer). Each member trains on its
        own bootstrap resample of the training part (drawn once per fit), in shuffled minibatches;
        ``seed`` seeds the split, the bootstrap and the shuffling. The loss per member is the
        Gaussian NLL of ``[x' - x (, r)]``; the termination classifier is trained after it on the
        same split and bootstrap by binary cross-entropy (:meth:`_fit_termination`). The reward and
        termination heads need ``transitions.rewards`` and ``transitions.terminated``.
        """
        self._check_fit_arguments(transitions, epochs)
        train_idx, hold_idx = _split(len(transitions), holdout_fraction, seed, allow_zero=False)
        tr, ho = torch.as_tensor(train_idx), torch.as_tensor(hold_idx)
        before = copy.deepcopy(self.state_dict())
        z, t, done = self._fit_normalizers(transitions, tr)
        gen = torch.Generator().manual_seed(int(seed))
        num = len(tr)
        bootstrap = torch.randint(num, (self.ensemble_size, num), generator=gen)
        train_loss, epoch, stopped_early = self._fit_gaussian(
            z[tr], t[tr], z[ho], t[ho], bootstrap, gen, epochs=int(epochs), before=before
        )
        if self.predict_termination:
            self._fit_termination(
                z[tr], done[tr], z[ho], done[ho], bootstrap, epochs=int(epochs), seed=int(seed), before=before
            )
        return self._holdout_metrics(
            transitions.subset(hold_idx),
            z[ho],
            t[ho],
            train_loss=train_loss,
            epochs=epoch,
            stopped_early=stopped_early,
        )

    def _check_fit_arguments(self, transitions: Any, epochs: Any) -> None:
        if not isinstance(transitions, Transitions):
            raise TypeError(f"transitions: expected Transitions, got {type(transitions).__name__}")
        if (transitions.state_dim, transitions.action_dim) != (self.state_dim, self.action_dim):
            raise ValueError(
                f"transitions: expected state/action dims ({self.state_dim}, {self.action_dim}), got "
                f"({transitions.state_dim}, {transitions.action_dim})"
            )
        for option, field in (("predict_reward", "rewards"), ("predict_termination", "terminated")):
            if getattr(self, option) and getattr(transitions, field) is None:
                raise ValueError(
                    f"transitions: expected {field} [N] (the model has {option}=True), got {field}=None"
                )
        if isinstance(epochs, bool) or not isinstance(epochs, (int, np.integer)) or epochs < 1:
            raise ValueError(f"epochs: expected a positive integer, got {epochs!r}")

    def _fit_normalizers(
        self, transitions: Transitions, tr: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """Set the normalizers to the training rows ``tr``; return the normalized inputs ``z [N, n + m]``,
        targets ``t [N, k]`` (``[x' - x (, r)]``) and the termination flags ``[N]`` (None without
        the termination head), all rows."""

        def as_t(a: Any) -> torch.Tensor:
            return torch.as_tensor(a, dtype=self.dtype)

        def std_or_one(std: torch.Tensor) -> torch.Tensor:
            return torch.where(std < _MIN_STD, torch.ones_like(std), std)

        xs, us, ys = as_t(transitions.states), as_t(transitions.actions), as_t(transitions.next_states)
        inputs, deltas = torch.cat([xs, us], -1), ys - xs
        with torch.no_grad():
            self.in_mean.copy_(inputs[tr].mean(0))
            self.in_std.copy_(std_or_one(inputs[tr].std(0)))
            self.out_mean.copy_(deltas[tr].mean(0))
            self.out_std.copy_(std_or_one(deltas[tr].std(0)))
            if self.predict_reward:
                rewards = as_t(transitions.rewards)[:, None]
                self.reward_mean.copy_(rewards[tr].mean(0))
                self.reward_std.copy_(std_or_one(rewards[tr].std(0)))
            self.fitted.fill_(True)
        z = (inputs - self.in_mean) / self.in_std
        t = (deltas - self.out_mean) / self.out_std
        if self.predict_reward:
            t = torch.cat([t, (rewards - self.reward_mean) / self.reward_std], -1)
        done = as_t(transitions.terminated) if self.predict_termination else None
        return z, t, done

    def _fit_gaussian(
        self,
        z_tr: torch.Tensor,
        t_tr: torch.Tensor,
        z_ho: torch.Tensor,
        t_ho: torch.Tensor,
        bootstrap: torch.Tensor,
        gen: torch.Generator,
        *,
        epochs: int,
        before: dict[str, Any],
    ) -> tuple[float, int, bool]:
        """Train the Gaussian part (every parameter but the termination classifier's) by the NLL,
        member ``e`` on its bootstrap rows ``bootstrap[e]``, restoring the parameters of the best
        holdout epoch. Returns ``(train_loss, epochs run, stopped_early)``."""
        E, num = self.ensemble_size, len(z_tr)
        gaussian = [p for name, p in self.named_parameters() if not name.startswith("termination_net.")]
        optimizer = torch.optim.Adam(gaussian, lr=self.learning_rate, weight_decay=self.weight_decay)

        def holdout_score() -> float:
            with torch.no_grad():
                mean, _ = self._forward_outputs(z_ho.expand(E, -1, -1))
                return float(((mean - t_ho) ** 2).mean())

        best, best_state, since_best = holdout_score(), copy.deepcopy(self.state_dict()), 0
        stopped_early, epoch, train_loss = False, 0, float("nan")
        for epoch in range(1, epochs + 1):
            perm = bootstrap.gather(1, torch.argsort(torch.rand(E, num, generator=gen), dim=1))
            train_loss = self._gaussian_epoch(z_tr, t_tr, perm, optimizer, epoch=epoch, before=before)
            score = holdout_score()
            if score < best * (1.0 - self.min_improvement):
                best, best_state, since_best = score, copy.deepcopy(self.state_dict()), 0
            else:
                since_best += 1
                if since_best >= self.patience:
                    stopped_early = epoch < epochs
                    break
        self.load_state_dict(best_state)
        return train_loss, epoch, stopped_early

    def _gaussian_epoch(
        self,
        z_tr: torch.Tensor,
        t_tr: torch.Tensor,
        perm: torch.Tensor,
        optimizer: torch.optim.Optimizer,
        *,
        epoch: int,
        before: dict[str, Any],
    ) -> float:
        """One pass of minibatch Adam over the rows ``perm [E, N]``; the mean NLL of its minibatches.

        The loss is the members' summed NLL plus ``0.01 (sum max_lv - sum min_lv)`` (PETS App. A.1).
        A non-finite loss is caught before its step and restores ``before`` (the state before fit).
        """
        losses = []
        for start in range(0, perm.shape[1], self.batch_size):
            rows = perm[:, start : start + self.batch_size]  # [E, b]: each member its own rows
            mean, logvar = self._forward_outputs(z_tr[rows])
            nll = self._nll(mean, logvar, t_tr[rows])
            penalty = self.max_logvar.sum() - self.min_logvar.sum()
            if self.predict_reward:
                penalty = penalty + (self.reward_max_logvar.sum() - self.reward_min_logvar.sum())
            loss = nll.sum() + 0.01 * penalty
            if not torch.isfinite(loss):
                self.load_state_dict(before)
                value = float(loss.detach())
                raise FloatingPointError(
                    f"EnsembleModel.fit: non-finite training loss {value} at epoch {epoch}, "
                    f"minibatch starting at {start}; the model is unchanged (try a lower learning_rate)"
                )
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
            losses.append(float(nll.detach().mean()))
        return float(np.mean(losses))

    def _holdout_metrics(
        self,
        hold: Transitions,
        z_ho: torch.Tensor,
        t_ho: torch.Tensor,
        *,
        train_loss: float,
        epochs: int,
        stopped_early: bool,
    ) -> FitMetrics:
        """The :class:`FitMetrics` of the fitted model on the holdout transitions ``hold``."""
        with torch.no_grad():
            mean_n, logvar_n = self._forward_outputs(z_ho.expand(self.ensemble_size, -1, -1))
            holdout_loss = float(self._nll(mean_n, logvar_n, t_ho).mean())
        mean, var = self.predict(hold.states, hold.actions)
        extras: dict[str, float] = {}
        if self.predict_reward:
            reward_mean, _ = self.reward_prediction(hold.states, hold.actions)
            extras["holdout_reward_normalized_mse"] = _normalized_mse(
                reward_mean[:, None], hold.rewards[:, None]
            )
        if self.predict_termination:
            right = (self.termination_probability(hold.states, hold.actions) > 0.5) == hold.terminated
            per_class = [
                float(right[hold.terminated == c].mean())
                for c in (False, True)
                if (hold.terminated == c).any()
            ]
            extras["holdout_termination_accuracy"] = float(right.mean())
            extras["holdout_termination_balanced_accuracy"] = float(np.mean(per_class))
        return FitMetrics(
            train_loss=train_loss,
            holdout_loss=holdout_loss,
            holdout_normalized_mse=_normalized_mse(mean - hold.states, hold.next_states - hold.states),
            epochs=epochs,
            calibration=_calibration(mean, var, hold.next_states),
            stopped_early=stopped_early,
            **extras,
        )

    def _fit_termination(
        self,
        z_tr: torch.Tensor,
        d_tr: torch.Tensor,
        z_ho: torch.Tensor,
        d_ho: torch.Tensor,
        bootstrap: torch.Tensor,
        *,
        epochs: int,
        seed: int,
        before: dict[str, Any],
    ) -> None:
        """Train the termination classifier by binary cross-entropy on the normalised training
        inputs ``z_tr [N, n + m]`` and flags ``d_tr [N]`` (0/1), member ``e`` on its bootstrap rows
        ``bootstrap[e]``, with early stopping on the holdout BCE as in :meth:`fit`."""
        E, num = self.ensemble_size, len(z_tr)
        gen = torch.Generator().manual_seed(seed + 1)
        optimizer = torch.optim.Adam(
            self.termination_net.parameters(), lr=self.learning_rate, weight_decay=self.weight_decay
        )

        def holdout_bce() -> float:
            with torch.no_grad():
                return float(
                    self._bce(self._termination_logit(z_ho.expand(E, -1, -1)), d_ho.expand(E, -1)).mean()
                )

        best, since_best = holdout_bce(), 0
        best_state = copy.deepcopy(self.termination_net.state_dict())
        for epoch in range(1, epochs + 1):
            perm = bootstrap.gather(1, torch.argsort(torch.rand(E, num, generator=gen), dim=1))
            for start in range(0, num, self.batch_size):
                rows = perm[:, start : start + self.batch_size]
                loss = self._bce(self._termination_logit(z_tr[rows]), d_tr[rows]).sum()
                if not torch.isfinite(loss):
                    self.load_state_dict(before)
                    raise FloatingPointError(
                        f"EnsembleModel.fit: non-finite termination loss {float(loss.detach())} at epoch "
                        f"{epoch}, minibatch starting at {start}; the model is unchanged (try a lower "
                        "learning_rate)"
                    )
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
            score = holdout_bce()
            if score < best * (1.0 - self.min_improvement):
                best, since_best = score, 0
                best_state = copy.deepcopy(self.termination_net.state_dict())
            else:
                since_best += 1
                if since_best >= self.patience:
                    break
        self.termination_net.load_state_dict(best_state)

    # -- persistence ----------------------------------------------------------------------------------

    def load_state_dict(self, state_dict: Any, strict: bool = True, assign: bool = False) -> Any:
        """``nn.Module.load_state_dict``, refusing by name a state of a model with other heads."""
        for option, key in (
            ("predict_reward", "reward_head.weight"),
            ("predict_termination", "termination_net.0.weight"),
        ):
            has = key in state_dict
            if strict and has != getattr(self, option):
                raise ValueError(
                    f"state_dict: expected the state of an EnsembleModel with "
                    f"{option}={getattr(self, option)}, got one with {option}={has}"
                )
        return super().load_state_dict(state_dict, strict=strict, assign=assign)

    def _config(self) -> dict[str, Any]:
        return {
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "ensemble_size": self.ensemble_size,
            "hidden_sizes": list(self.hidden_sizes),
            "learning_rate": self.learning_rate,
            "weight_decay": self.weight_decay,
            "batch_size": self.batch_size,
            "patience": self.patience,
            "min_improvement": self.min_improvement,
            "sample_members": self.sample_members,
            "predict_reward": self.predict_reward,
            "predict_termination": self.predict_termination,
            "dtype": "float64" if self.dtype == torch.float64 else "float32",
            "seed": self.seed,
        }

    def save(self, path: str | Path) -> Path:
        """Write configuration, weights and normalisers with :func:`mbpg.checkpoint.save_checkpoint`."""
        return save_checkpoint(
            path, {"kind": "EnsembleModel", "config": self._config(), "state_dict": self.state_dict()}
        )

    @classmethod
    def load(cls, path: str | Path) -> EnsembleModel:
        """A model read by :func:`mbpg.checkpoint.load_checkpoint` (``CheckpointError`` if bad)."""
        state = load_checkpoint(path)
        _check_kind(Path(path), state, "EnsembleModel")
        config = dict(state["config"])
        config["dtype"] = torch.float64 if config["dtype"] == "float64" else torch.float32
        config["hidden_sizes"] = tuple(config["hidden_sizes"])
        state_dim, action_dim = config.pop("state_dim"), config.pop("action_dim")
        model = cls(state_dim, action_dim, **config)
        model.load_state_dict(state["state_dict"])
        return model
