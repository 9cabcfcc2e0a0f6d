"""Natural Actor-Critic with LSTD-Q(lambda). Peters & Schaal 2008, "Natural Actor-Critic",
Neurocomputing 71, Table 1.

The critic fits ``Q(s, a) ~ phi(s)' v + psi(s, a)' w`` with the *compatible* features
``psi(s, a) = grad_theta log pi(a|s)`` (Sutton et al. 2000; Kakade 2001). The compatible part is
mean-zero under the policy, so it can only represent the advantage, and the fit gives
``grad J = F(theta) w`` with ``F`` the Fisher matrix of the policy: ``w`` *is* the natural gradient
``F^-1 grad J`` (policy-search lecture after Deisenroth, Neumann & Peters 2013, "Compatible
Function Approximation"; Silver, RL lecture 7, "Natural Actor-Critic"). The value part
``phi(s)' v`` is the baseline that lets the Bellman equation close.

LSTD-Q(lambda) over the collected steps (Table 1, with ``phi_hat_t = [phi(s_t); psi_t]`` and
``phi_tilde_t = [phi(s_{t+1}); 0]``)::

    z_t = gamma lambda z_{t-1} + phi_hat_t
    A  += z_t (phi_hat_t - gamma phi_tilde_t)'        b += z_t r_t
    [v; w] = (A / n + ridge D)^-1 (b / n)              (n: the forgotten count of steps)
    theta += learning_rate * w;   then forget: A, b, z, n, D *= beta

with ``D = diag(mean of phi_hat_t^2)`` (forgotten like ``A``).

Table 1 writes the trace decay as ``lambda``; we use the standard ``gamma lambda`` of LSTD(lambda)
(Boyan 2002), so ``trace_decay = 1`` gives Monte-Carlo-like targets. The paper solves ``A^-1 b``;
the compatible features of a softmax policy are linearly dependent (each state's scores sum to
zero over actions), so ``A`` is singular there and we always add the ridge ``ridge * D`` to the
step-normalised system instead of inverting it raw. The ridge is *relative*: ``D`` holds each
feature's mean square, so the damping is ``ridge`` times each feature's own scale, the same as a
ridge of ``ridge * I`` on standardised features, and the solution does not depend on the units of
the state. (An absolute ``ridge * I`` swamps small features: on the cart-pole preset, whose start
state has standard deviations 0.05-0.1, the quadratic value features are ~1e-3 and ``A``'s entries
in them ~1e-7, so ``1e-6 * I`` biased ``w`` until it pointed the wrong way; with the relative ridge
LSTD-Q(0) gives the exact natural gradient there from one 600-step episode, since every sampled
Bellman equation of a noise-free LQ system is exact.) A feature that was never non-zero gets
``D = 1``: its row and column of ``A`` are zero and its weight comes out 0.

Against Table 1, row by row:

* Input — the policy's scores ``grad_theta log pi`` are taken by autograd over *all* its
  parameters (:func:`mbpg.learners.scores.per_sample_scores`), exploration included; the basis
  ``phi(x)`` of the value is ``value_features`` (default below: quadratic plus a constant, what the
  paper's LQR and cart-pole need).
* Row 1 (``x_0 ~ p(x_0)``; ``A = b = z = 0``) — the sampler's resets draw from the environment's
  start distribution; the statistics start at zero.
* Row 3 (act, observe ``x_{t+1}``, ``r_t``) — one step of the :class:`~mbpg.rollout.Sampler`.
* Row 4.1 (``phi_tilde_t = [phi(x_{t+1}); 0]``, ``phi_hat_t = [phi(x_t); grad log pi]``) — as
  written, plus ``phi_tilde_t = 0`` after a termination (see below).
* Row 4.2 (``z = lambda z + phi_hat``; ``A += z (phi_hat - gamma phi_tilde)'``; ``b += z r``) — the
  same, with the trace decay ``gamma * trace_decay`` (so Table 1's ``lambda`` is ``gamma *
  trace_decay``).
* Row 4.3 (``[v; w] = A^-1 b``) — the damped, step-normalised solve above (``A / n`` has the same
  solution as ``A``; the relative ridge only matters where ``A`` is singular).
* Row 5 (if ``angle(w_{t+1}, w_t) <= epsilon``: ``theta += alpha w``; ``z, A, b *= beta``) —
  ``angle_tolerance`` is ``epsilon``, ``learning_rate`` is ``alpha``, ``forgetting`` is ``beta``
  (``n`` and ``D`` are forgotten with them). The one departure: the test runs once per batch of
  ``batch_steps`` transitions, not after every transition (``batch_steps = num_envs = 1`` gives
  the per-step test, at the cost of a learner iteration per step; with ``beta = 0`` it is
  degenerate: two estimates from statistics one sample apart pass any angle test, and after the
  step the critic restarts from a single sample. On the cart-pole below it diverged at
  ``alpha = 1`` and ``10``; batches of 60 steps did not). Until it holds the statistics
  keep accumulating under the unchanged policy.

The cart-pole of Peters & Schaal's comparison (``mbpg/LinearQuadratic-v0`` with
``preset="cartpole"``; ``u ~ N(W x, sigma^2)``, ``sigma = 0.1 + 1 / (1 + exp(eta))``): with
``alpha = 10`` (picked from 3, 10, 30), ``epsilon = pi / 180`` tested every 60 steps (1 s at 60 Hz),
``beta = 0``, ``trace_decay = 0``, ``discount = 0.99``, one environment, NAC got from the LQR gain of
the wrong costs (relative error 0.69) to within 5% of the Riccati gain in about 7,000 steps on
seeds 0-5, against the paper's 36,000 (10 minutes); the exact vanilla gradient was still at 0.49
after 432,000 (2 hours). ``bench/nac_cartpole.py`` has the table, the vanilla rows and the
ablations (without the angle test the same ``alpha`` diverged on one seed of three).

Step-based: batches of ``batch_steps`` transitions continue the running episodes
(:class:`~mbpg.rollout.Sampler` in ``steps=`` mode) and each env's trace carries over between
batches. A *terminated* step bootstraps with ``V(s') = 0`` (``phi_tilde = 0``); a *truncated* one
bootstraps with ``phi(s')`` of the true final observation (the time limit is not part of the
state); either way the trace restarts with the next episode.

Default value features ``phi(s)`` (``value_features=None``), from the policy's flat features
``x = policy.features(s)`` (the observation, or the one-hot of a Discrete one):

* Box observations: ``[x, x_i x_j (i <= j), 1]`` — quadratic, exact for linear-quadratic problems;
* Discrete observations: the one-hot ``x`` itself (a tabular value function).

A callable ``value_features(x: ndarray [M, obs_dim]) -> ndarray [M, F]`` replaces them.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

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
from mbpg.learners.scores import per_sample_scores
from mbpg.rollout import Batch


@dataclass(frozen=True)
class NACConfig:
    """Configuration of :class:`NAC`."""

    learning_rate: float = 0.1
    """Actor step ``alpha`` in ``theta += alpha * w`` (``w`` the natural gradient)."""
    batch_steps: int = 1000
    """Transitions (summed over the parallel environments) between actor updates."""
    discount: float = 0.99
    """Discount ``gamma`` of the critic's Bellman equation."""
    trace_decay: float = 0.0
    """``lambda`` of LSTD-Q(lambda): the trace decays by ``gamma * lambda`` per step (0: LSTD-Q(0))."""
    forgetting: float = 0.0
    """``beta``: the statistics ``A, b`` and the traces are multiplied by it after each actor
    update (0: each update uses only the steps since the previous one; 1: never forget)."""
    ridge: float = 1e-10
    """Relative damping of the step-normalised LSTD matrix, ``(A / n + ridge D)`` with ``D`` the
    features' mean squares (see the module docstring); never zero."""
    angle_tolerance: float | None = None
    """Update the actor only when the angle (radians) between this batch's ``w`` and the previous
    one is at most this (Table 1's convergence test); None: update after every batch."""
    num_envs: int = 8
    """Parallel environments the steps are drawn from."""
    seed: int = 0
    """Seeds the environments and the action noise."""

    def __post_init__(self) -> None:
        check_positive(self, "learning_rate", "ridge")
        check_positive(self, "batch_steps", "num_envs", integer=True)
        check_unit_interval(self, "discount", "trace_decay", "forgetting")
        if self.angle_tolerance is not None and not 0.0 < self.angle_tolerance <= np.pi:
            raise ValueError(
                f"NACConfig.angle_tolerance: expected None or an angle in (0, pi] radians, "
                f"got {self.angle_tolerance!r}"
            )


def quadratic_features(x: np.ndarray) -> np.ndarray:
    """``[x, x_i x_j for i <= j, 1]`` for ``x [M, n]``: ``[M, n + n(n+1)/2 + 1]``."""
    x = np.asarray(x, dtype=np.float64)
    i, j = np.triu_indices(x.shape[1])
    return np.concatenate([x, x[:, i] * x[:, j], np.ones((len(x), 1))], axis=1)


class NAC(BatchLearner):
    """Step-based Natural Actor-Critic: LSTD-Q(lambda) critic with compatible features, ``theta += alpha w``.

    Args:
        policy: a :class:`~mbpg.interfaces.StochasticPolicy` (its scores are the critic's features).
        config: :class:`NACConfig`.
        value_features: ``x [M, obs_dim] -> [M, F]`` on the policy's flat features (numpy float64);
            None: quadratic for Box observations, one-hot for Discrete (see the module docstring).

    After each update, :attr:`natural_gradient` holds ``w [D]`` and :attr:`value_weights` ``v [F]``.
    """

    name = "NAC"
    config_class = NACConfig

    def __init__(
        self,
        policy: StochasticPolicy,
        config: NACConfig | None = None,
        *,
        value_features: Callable[[np.ndarray], np.ndarray] | None = None,
    ) -> None:
        config = self.checked_config(config)
        require_stochastic(policy, self.name)
        if value_features is not None and not callable(value_features):
            raise TypeError(
                f"NAC: value_features expected a callable [M, obs_dim] -> [M, F], got {value_features!r}"
            )
        super().__init__(policy, config)
        self._value_fn = value_features
        self.num_params = int(flat_parameters(policy).numel())
        probe = policy.features(_example_observation(policy.observation_space)).detach().double().numpy()
        self.num_value_features = int(self.value_features(probe).shape[1])
        dim = self.num_value_features + self.num_params
        self._A = np.zeros((dim, dim))
        self._b = np.zeros(dim)
        self._count = 0.0
        self._squares = np.zeros(dim)
        self._traces = np.zeros((config.num_envs, dim))
        self._previous_w: np.ndarray | None = None
        self.natural_gradient = np.zeros(self.num_params)
        self.value_weights = np.zeros(self.num_value_features)

    def value_features(self, x: np.ndarray) -> np.ndarray:
        """``phi`` of the policy's flat features ``x [M, obs_dim]``: ``[M, F]`` (float64)."""
        if self._value_fn is not None:
            out = np.asarray(self._value_fn(x), dtype=np.float64)
            if out.ndim != 2 or out.shape[0] != len(x):
                raise ValueError(f"value_features: expected an array [{len(x)}, F], got shape {out.shape}")
            return out
        if isinstance(self._policy.observation_space, spaces.Discrete):
            return np.asarray(x, dtype=np.float64)
        return quadratic_features(x)

    def _phi(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            x = self._policy.features(torch.as_tensor(obs)).double().numpy()
        return self.value_features(x)

    def statistics(self, batch: Batch) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
        """LSTD-Q(lambda) sums of ``batch`` added to the forgotten ones:
        ``(A [F+D, F+D], b [F+D], n, traces [N, F+D], squares [F+D])``, ``squares`` the summed
        ``phi_hat_t^2`` (the ridge's scale).

        Pure: the learner's own statistics are not changed (see :meth:`update`).
        """
        cfg = self.config
        T, N = batch.rewards.shape
        valid = batch.valid
        F, D = self.num_value_features, self.num_params
        phi_hat = np.zeros((T, N, F + D))
        phi_tilde = np.zeros((T, N, F + D))
        if valid.any():
            obs, act = batch.obs[valid], batch.actions[valid]
            psi = per_sample_scores(self._policy, obs, act).double().numpy()  # [M, D]
            phi_hat[valid] = np.concatenate([self._phi(obs), psi], axis=1)
            # V(s') = 0 after a terminal state; a truncated step bootstraps from the true last obs.
            keep = ~batch.terminated[valid]
            phi_tilde[valid, :F] = self._phi(batch.next_obs[valid]) * keep[:, None]
        traces = self._traces.copy()
        if traces.shape[0] != N:
            traces = np.zeros((N, F + D))
        traces[batch.starts_fresh] = 0.0  # a fresh sampler or a new episode: no trace to carry
        decay = cfg.discount * cfg.trace_decay
        if decay == 0.0:
            z = phi_hat  # LSTD-Q(0): the trace is the current feature; nothing carries over
        else:
            z = np.zeros_like(phi_hat)
            for t in range(T):
                # invalid (reset) steps leave the trace as it was; episode ends clear it afterwards
                v = valid[t]
                traces[v] = decay * traces[v] + phi_hat[t, v]
                z[t, v] = traces[v]
                traces[v & batch.dones[t]] = 0.0
        diff = phi_hat - cfg.discount * phi_tilde
        A = self._A + np.einsum("tni,tnj->ij", z, diff)
        b = self._b + np.einsum("tni,tn->i", z, np.where(valid, batch.rewards, 0.0))
        squares = self._squares + np.einsum("tni,tni->i", phi_hat, phi_hat)
        return A, b, self._count + float(valid.sum()), traces, squares

    def solve(
        self, A: np.ndarray, b: np.ndarray, count: float, squares: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Critic weights ``(v [F], w [D])`` of ``(A / n + ridge D) [v; w] = b / n``,
        ``D = diag(squares / n)`` (1 where a feature's squares are zero)."""
        n = max(count, 1.0)
        scale = squares / n
        scale = np.where(scale > 0.0, scale, 1.0)
        sol = np.linalg.solve(A / n + self.config.ridge * np.diag(scale), b / n)
        return sol[: self.num_value_features], sol[self.num_value_features :]

    def update(self, batch: Batch) -> dict[str, float]:
        cfg = self.config
        A, b, count, traces, squares = self.statistics(batch)
        check_finite(self.name, self.iteration, lstd_statistics=np.concatenate([A.ravel(), b, squares]))
        v, w = self.solve(A, b, count, squares)
        check_finite(self.name, self.iteration, natural_gradient=w, value_weights=v)
        theta = flat_parameters(self._policy)
        new = theta + cfg.learning_rate * torch.as_tensor(w, dtype=theta.dtype)
        check_finite(self.name, self.iteration, parameters=new)
        angle = _angle(w, self._previous_w)
        step = cfg.angle_tolerance is None or angle <= cfg.angle_tolerance
        # Everything is checked: commit the statistics and the step together.
        self._A, self._b, self._count, self._traces, self._squares = A, b, count, traces, squares
        self._previous_w = w.copy()
        self.natural_gradient, self.value_weights = w.copy(), v.copy()
        if step:
            set_flat_parameters(self._policy, new)
            beta = cfg.forgetting
            self._A, self._b, self._count, self._traces = beta * A, beta * b, beta * count, beta * traces
            self._squares = beta * squares
        ret = batch.episode_returns
        return {
            "natural_gradient_norm": float(np.linalg.norm(w)),
            "angle": angle,
            "actor_updated": float(step),
            "critic_steps": count,
            "return": float(ret.mean()) if len(ret) else float("nan"),
        }

    def extra_state(self) -> dict[str, Any]:
        state = {
            "A": torch.as_tensor(self._A),
            "b": torch.as_tensor(self._b),
            "count": torch.tensor(self._count, dtype=torch.float64),
            "squares": torch.as_tensor(self._squares),
            "traces": torch.as_tensor(self._traces),
            "natural_gradient": torch.as_tensor(self.natural_gradient),
            "value_weights": torch.as_tensor(self.value_weights),
        }
        if self._previous_w is not None:
            state["previous_w"] = torch.as_tensor(self._previous_w)
        return state

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self._A = state["A"].numpy().copy()
        self._b = state["b"].numpy().copy()
        self._count = float(state["count"])
        # A checkpoint from before the relative ridge: fall back to unit scales.
        squares = state.get("squares")
        self._squares = squares.numpy().copy() if squares is not None else np.full(len(self._b), self._count)
        # The restored learner gets a fresh sampler (fresh episodes), so no trace carries over.
        self._traces = np.zeros_like(state["traces"].numpy())
        self.natural_gradient = state["natural_gradient"].numpy().copy()
        self.value_weights = state["value_weights"].numpy().copy()
        self._previous_w = state["previous_w"].numpy().copy() if "previous_w" in state else None


def _angle(w: np.ndarray, previous: np.ndarray | None) -> float:
    """Angle in radians between ``w`` and ``previous`` (pi when there is none or either is zero)."""
    if previous is None:
        return float(np.pi)
    denom = np.linalg.norm(w) * np.linalg.norm(previous)
    if denom == 0.0:
        return float(np.pi)
    return float(np.arccos(np.clip(w @ previous / denom, -1.0, 1.0)))


def _example_observation(space: spaces.Space) -> Any:
    if isinstance(space, spaces.Discrete):
        return np.asarray([space.start])
    return np.clip(np.zeros((1, *space.shape)), space.low, space.high)
