"""``ModelEnv``: a dynamics model, a reward and a start distribution as a ``gymnasium.Env``.

So that every learner can train inside a model (Sutton 1991, "Dyna"; the model-based policy
gradients of Deisenroth & Rasmussen 2011 roll out policies in a model of the system).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mbpg.spaces import check_action, reject_unknown
from mbpg.validation import check_covariance, check_mean

DIVERGENCE_MODES = ("raise", "truncate")


def gaussian_sampler(mean: np.ndarray, cov: np.ndarray) -> Callable[[np.random.Generator], Any]:
    """``rng -> mean + L z`` with ``L L' = cov`` (``cov`` may be singular), ``z ~ N(0, I)``."""
    root = covariance_root(cov)

    def sample(rng: np.random.Generator) -> np.ndarray:
        return mean + root @ rng.standard_normal(mean.shape[0])

    return sample


def covariance_root(cov: np.ndarray) -> np.ndarray:
    """A matrix ``L`` with ``L L' = cov`` for a symmetric PSD ``cov`` (eigen-decomposition, so
    singular covariances such as a noise-free coordinate are fine)."""
    values, vectors = np.linalg.eigh(cov)
    return vectors * np.sqrt(np.clip(values, 0.0, None))


class ModelEnv(gym.Env):
    """Steps a :class:`mbpg.DynamicsModel` as an environment.

    Args:
        model: has ``state_dim``, ``action_dim``, ``step(state, action)``; optionally ``reward``
            and ``observe``.
        reward_fn: ``(state [n], action [m], next_state [n]) -> float``; default ``model.reward``
            (a model without one needs ``reward_fn``).
        start_fn: ``(rng: numpy.random.Generator) -> state [n]``; or give ``init_mean`` and
            ``init_cov`` for a Gaussian start (default: zero mean, identity covariance).
        observation_space: default ``Box(-inf, inf)`` of the shape of ``model.observe(state)``
            (the state itself when the model has no ``observe``), float64.
        action_space: default ``Box(-inf, inf, (action_dim,), float64)``.
        horizon: episodes are truncated after this many steps.
        termination_fn: ``(state, action, next_state) -> bool``; default never terminates.
        noise_cov: ``[n, n]`` Gaussian process noise added after ``model.step``; default none.
            Pass ``model.noise_cov`` to reproduce a noisy linear system.

        on_divergence: what a diverging step does — a non-finite next state or reward, or a next
            state with a coordinate beyond ``state_bound`` in absolute value:
            ``"raise"`` (default) raises ``FloatingPointError`` naming the step, state and action;
            ``"truncate"`` ends the episode instead. The transition returned then is the last
            valid one held in place: the observation of the current (last valid) state, the
            reward ``reward_fn(state, action, state)`` of staying there, ``terminated=False``,
            ``truncated=True``, and ``info["diverged"] = True`` (``info["diverged"]`` is False on
            every other step). The state does not change, so a learner bootstrapping from the
            returned observation sees a finite one. Either way a diverging model never produces
            NaN observations.
        state_bound: a positive bound on ``|next_state|`` (per coordinate) beyond which a step
            counts as diverged; default None (only non-finite values diverge).

    Reset with ``reset(seed=...)`` for reproducible episodes.
    """

    metadata = {"render_modes": []}

    def __init__(
        self,
        model: Any,
        *,
        reward_fn: Callable[[Any, Any, Any], float] | None = None,
        start_fn: Callable[[np.random.Generator], Any] | None = None,
        init_mean: Any = None,
        init_cov: Any = None,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
        horizon: int = 200,
        termination_fn: Callable[[Any, Any, Any], bool] | None = None,
        noise_cov: Any = None,
        on_divergence: str = "raise",
        state_bound: float | None = None,
        **options: Any,
    ) -> None:
        reject_unknown(options, (), where="ModelEnv")
        if on_divergence not in DIVERGENCE_MODES:
            raise ValueError(f"on_divergence: expected one of {DIVERGENCE_MODES}, got {on_divergence!r}")
        if state_bound is not None and not (
            isinstance(state_bound, (int, float, np.floating, np.integer))
            and not isinstance(state_bound, bool)
            and np.isfinite(state_bound)
            and state_bound > 0
        ):
            raise ValueError(f"state_bound: expected None or a positive finite number, got {state_bound!r}")
        self.on_divergence = on_divergence
        self.state_bound = None if state_bound is None else float(state_bound)
        for attribute in ("state_dim", "action_dim", "step"):
            if not hasattr(model, attribute):
                raise TypeError(f"model: expected a DynamicsModel with `{attribute}`, got {model!r}")
        self.model = model
        n, m = int(model.state_dim), int(model.action_dim)
        if reward_fn is None:
            reward_fn = getattr(model, "reward", None)
            if not callable(reward_fn):
                raise ValueError(f"reward_fn: the model {model!r} has no reward; pass reward_fn")
        self.reward_fn = reward_fn
        if start_fn is not None and (init_mean is not None or init_cov is not None):
            raise ValueError("start_fn: expected either start_fn or init_mean/init_cov, got both")
        if start_fn is None:
            mean = check_mean(init_mean, n, name="init_mean")
            cov = np.eye(n) if init_cov is None else check_covariance(init_cov, n, name="init_cov")
            start_fn = gaussian_sampler(mean, cov)
        self.start_fn = start_fn
        if int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon: expected a positive integer, got {horizon!r}")
        self.horizon = int(horizon)
        self.termination_fn = termination_fn
        self._noise_root = (
            None if noise_cov is None else covariance_root(check_covariance(noise_cov, n, name="noise_cov"))
        )
        self._observe = getattr(model, "observe", None)
        if action_space is None:
            action_space = spaces.Box(-np.inf, np.inf, (m,), np.float64)
        self.action_space = action_space
        if observation_space is None:
            probe = self._obs(np.zeros(n))
            observation_space = spaces.Box(-np.inf, np.inf, probe.shape, np.float64)
        self.observation_space = observation_space
        self._state = np.zeros(n)
        self._t = 0

    def _obs(self, state: np.ndarray) -> np.ndarray:
        obs = state if self._observe is None else self._observe(state)
        space = getattr(self, "observation_space", None)
        dtype = space.dtype if isinstance(space, spaces.Box) else np.float64
        return np.array(obs, dtype=dtype)

    @property
    def state(self) -> np.ndarray:
        """A copy of the current model state ``[n]``."""
        return self._state.copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        reject_unknown(options or {}, (), where="ModelEnv.reset options")
        state = np.asarray(self.start_fn(self.np_random), dtype=np.float64)
        if state.shape != (self.model.state_dim,) or not np.all(np.isfinite(state)):
            raise ValueError(
                f"start_fn: expected a finite state of shape ({self.model.state_dim},), got {state!r}"
            )
        self._state, self._t = state, 0
        return self._obs(state), {"state": state.copy()}

    def step(self, action: Any):
        action = check_action(self.action_space, action)
        u = np.asarray(action, dtype=np.float64).reshape(self.model.action_dim)
        state = self._state
        next_state = np.asarray(self.model.step(state, u), dtype=np.float64)
        if self._noise_root is not None:
            next_state = next_state + self._noise_root @ self.np_random.standard_normal(state.shape)
        finite = bool(np.all(np.isfinite(next_state)))
        with np.errstate(invalid="ignore", over="ignore"):
            reward = float(self.reward_fn(state, u, next_state)) if finite else float("nan")
        bounded = self.state_bound is None or bool(np.all(np.abs(next_state) <= self.state_bound))
        if not (finite and bounded and np.isfinite(reward)):
            if self.on_divergence == "raise":
                bound = "" if self.state_bound is None else f" (state_bound {self.state_bound})"
                raise FloatingPointError(
                    f"ModelEnv: the model diverged at step {self._t}: from state {state!r} with action "
                    f"{u!r} it gave next_state {next_state!r} and reward {reward!r}{bound}"
                )
            return self._diverged_step(state, u)
        terminated = False if self.termination_fn is None else bool(self.termination_fn(state, u, next_state))
        self._state = next_state
        self._t += 1
        truncated = self._t >= self.horizon and not terminated
        info = {"state": next_state.copy()}
        if self.on_divergence == "truncate":
            info["diverged"] = False
        return self._obs(next_state), reward, terminated, truncated, info

    def _diverged_step(self, state: np.ndarray, u: np.ndarray):
        """The truncating transition of a diverged step: stay at the last valid state."""
        reward = float(self.reward_fn(state, u, state))
        if not np.isfinite(reward):
            raise FloatingPointError(
                f"ModelEnv: the model diverged at step {self._t} and reward_fn gives the non-finite "
                f"{reward!r} for staying at the last valid state {state!r} with action {u!r}"
            )
        self._t += 1
        return self._obs(state), reward, False, True, {"state": state.copy(), "diverged": True}
