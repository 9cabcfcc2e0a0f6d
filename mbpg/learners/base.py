"""The loop every batch learner shares: sample, update, count, call back, checkpoint.

An algorithm file subclasses :class:`BatchLearner` once and writes only its maths in ``update``
(and, for step-based methods, how it samples in ``collect``). Everything around it — the sampler,
step and episode counters, the progress bar, callbacks, the training curve, atomic checkpoints
with a checksum, and the guard that refuses a non-finite update — lives here, written once.
"""

from __future__ import annotations

import abc
import dataclasses
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from mbpg.checkpoint import load_checkpoint, save_checkpoint
from mbpg.interfaces import StochasticPolicy
from mbpg.results import Curve, TrainResult, UpdateMetrics
from mbpg.rollout import Batch, Sampler


def check_positive(config: Any, *names: str, integer: bool = False) -> None:
    """Raise ``ValueError`` naming the first field of ``config`` among ``names`` that is not > 0."""
    for name in names:
        value = getattr(config, name)
        if integer and (not isinstance(value, (int, np.integer)) or isinstance(value, bool)):
            raise ValueError(f"{type(config).__name__}.{name}: expected a positive integer, got {value!r}")
        if not value > 0:
            raise ValueError(f"{type(config).__name__}.{name}: expected a positive value, got {value!r}")


def check_unit_interval(config: Any, *names: str) -> None:
    """Raise ``ValueError`` naming the first field among ``names`` outside [0, 1]."""
    for name in names:
        value = getattr(config, name)
        if not 0.0 <= value <= 1.0:
            raise ValueError(f"{type(config).__name__}.{name}: expected a value in [0, 1], got {value!r}")


def flat_parameters(module: torch.nn.Module) -> torch.Tensor:
    """All parameters of ``module`` as one detached vector ``[D]``."""
    return parameters_to_vector(module.parameters()).detach().clone()


def set_flat_parameters(module: torch.nn.Module, vector: torch.Tensor) -> None:
    """Write the vector ``[D]`` back into the parameters of ``module``."""
    with torch.no_grad():
        vector_to_parameters(vector.to(next(module.parameters()).dtype), module.parameters())


class NonFiniteUpdateError(FloatingPointError):
    """An update produced NaN or inf; the parameters were left as they were."""


def check_finite(name: str, iteration: int, **tensors: Any) -> None:
    """Raise :class:`NonFiniteUpdateError` naming the learner, the iteration and the quantity."""
    for what, value in tensors.items():
        arr = value.detach().cpu().numpy() if isinstance(value, torch.Tensor) else np.asarray(value)
        if not np.all(np.isfinite(arr)):
            raise NonFiniteUpdateError(
                f"{name}: non-finite {what} at iteration {iteration}; the update was refused and the "
                "parameters are unchanged"
            )


def require_stochastic(policy: Any, name: str) -> None:
    """Raise ``TypeError`` at construction unless ``policy`` is a StochasticPolicy, naming what fits."""
    if not isinstance(policy, StochasticPolicy):
        raise TypeError(
            f"{name}: needs a StochasticPolicy (LinearGaussianPolicy, SoftmaxPolicy, GaussianMLPPolicy, "
            f"CategoricalMLPPolicy, TanhGaussianPolicy), got {type(policy).__name__}; deterministic "
            "policies fit the episode-based learners (FiniteDifference, PGPE, NES)"
        )


class BatchLearner(abc.ABC):
    """A learner that alternates collecting a batch and updating from it.

    Subclasses set ``name``, keep their configuration in ``self.config`` (a frozen dataclass with a
    ``seed``, ``num_envs`` and either ``batch_episodes`` or ``batch_steps``), and implement
    :meth:`update`. Extra state to checkpoint (optimisers, upper-level distributions, buffers)
    goes through :meth:`extra_state` and :meth:`load_extra_state`.
    """

    name = "learner"

    def __init__(self, policy: Any, config: Any) -> None:
        self._policy = policy
        self.config = config
        self.iteration = 0
        self.total_steps = 0
        self.total_episodes = 0
        self.target_steps = 0  # where the current learn() call stops (for schedules)
        self._sampler: Sampler | None = None
        self._sampler_env: Any = None

    @property
    def policy(self) -> Any:
        """The current policy (evaluate it at any time)."""
        return self._policy

    @abc.abstractmethod
    def update(self, batch: Batch) -> dict[str, float]:
        """Improve the policy from ``batch``; return the figures worth logging."""

    def collect(self, sampler: Sampler) -> Batch:
        """One batch: ``batch_episodes`` complete episodes, or ``batch_steps`` steps if configured so."""
        episodes = getattr(self.config, "batch_episodes", None)
        if episodes:
            return sampler.sample(self._policy, episodes=episodes)
        return sampler.sample(self._policy, steps=self.config.batch_steps)

    def _sampler_for(self, env: gym.Env | str) -> Sampler:
        # Keep running episodes (and the generators) when learn() is called again on the same env.
        if self._sampler is None or self._sampler_env is not env:
            seed = self.config.seed + 7919 * self.iteration  # a resumed learner draws new noise
            self._sampler = Sampler(env, num_envs=self.config.num_envs, seed=seed)
            self._sampler_env = env
            self._check_spaces(self._sampler)
        return self._sampler

    def _check_spaces(self, sampler: Sampler) -> None:
        pol = self._policy
        for what in ("observation_space", "action_space"):
            mine, theirs = getattr(pol, what, None), getattr(sampler, what)
            if mine is not None and mine != theirs:
                raise ValueError(
                    f"{self.name}: the policy's {what} {mine} does not match the environment's {theirs}"
                )

    def learn(
        self,
        env: gym.Env | str,
        *,
        total_steps: int,
        callback: Callable[[Any, UpdateMetrics], bool | None] | None = None,
        progress: bool = True,
        checkpoint_dir: str | Path | None = None,
    ) -> TrainResult:
        """Train for ``total_steps`` more environment steps (whole batches: the last may overshoot).

        ``callback(learner, metrics)`` runs after each update; returning ``False`` stops training.
        With ``checkpoint_dir``, ``latest.pt`` there is rewritten atomically after every update.
        """
        if total_steps < 1:
            raise ValueError(f"total_steps: expected a positive integer, got {total_steps}")
        from tqdm.auto import tqdm

        sampler = self._sampler_for(env)
        target = self.target_steps = self.total_steps + total_steps
        start = time.perf_counter()
        points: list[dict[str, float]] = []
        updates: list[UpdateMetrics] = []
        stopped = False
        bar = tqdm(total=total_steps, desc=self.name, unit="step", disable=not progress, leave=False)
        try:
            while self.total_steps < target:
                batch = self.collect(sampler)
                values = self.update(batch)
                self.iteration += 1
                self.total_steps += batch.num_steps
                self.total_episodes += batch.num_episodes
                ret = batch.episode_returns
                metrics = UpdateMetrics(
                    iteration=self.iteration,
                    steps=self.total_steps,
                    episodes=self.total_episodes,
                    wall_time=time.perf_counter() - start,
                    episode_return_mean=float(ret.mean()) if len(ret) else float("nan"),
                    values={k: float(v) for k, v in values.items()},
                )
                updates.append(metrics)
                if len(ret):
                    points.append(
                        {
                            "steps": metrics.steps,
                            "episodes": metrics.episodes,
                            "wall_time": metrics.wall_time,
                            "return_mean": float(ret.mean()),
                            "return_std": float(ret.std()),
                        }
                    )
                bar.update(batch.num_steps)
                bar.set_postfix(ret=f"{metrics.episode_return_mean:.3g}")
                if checkpoint_dir is not None:
                    self.save(Path(checkpoint_dir) / "latest.pt")
                if callback is not None and callback(self, metrics) is False:
                    stopped = True
                    break
        finally:
            bar.close()
        return TrainResult(
            curve=Curve.from_points(points, label=self.name),
            updates=tuple(updates),
            total_steps=self.total_steps,
            total_episodes=self.total_episodes,
            wall_time=time.perf_counter() - start,
            stopped_early=stopped,
        )

    # -- persistence -----------------------------------------------------------------------------

    def extra_state(self) -> dict[str, Any]:
        """Algorithm state beyond the policy (optimisers, search distributions); override to add."""
        return {}

    def load_extra_state(self, state: dict[str, Any]) -> None:  # noqa: B027 (a hook; default: nothing)
        """Restore what :meth:`extra_state` returned."""

    def save(self, path: str | Path) -> Path:
        """Write the policy, counters, configuration and extra state atomically, with a checksum."""
        return save_checkpoint(
            path,
            {
                "learner": self.name,
                "config": {k: _plain(v) for k, v in dataclasses.asdict(self.config).items()},
                "policy": self._policy.state_dict(),
                "counters": [self.iteration, self.total_steps, self.total_episodes],
                "extra": self.extra_state(),
            },
        )

    def load(self, path: str | Path) -> None:
        """Restore a checkpoint of this learner (same algorithm, same policy shapes)."""
        state = load_checkpoint(path)
        if state.get("learner") != self.name:
            raise ValueError(f"{path}: a checkpoint of {state.get('learner')!r}, not of {self.name!r}")
        self._policy.load_state_dict(state["policy"])
        self.config = _restore_config(self.config, state["config"])
        self.iteration, self.total_steps, self.total_episodes = (int(c) for c in state["counters"])
        self.load_extra_state(state["extra"])
        self._sampler = None


def _restore_config(current: Any, saved: dict[str, Any]) -> Any:
    """``current`` with the saved values of every field that was stored as plain data.

    Fields holding other objects (a callable, a module) were stored as their repr and keep the
    value of the learner being loaded into.
    """
    updates = {}
    for f in dataclasses.fields(current):
        if f.name not in saved:
            continue
        value, now = saved[f.name], getattr(current, f.name)
        if isinstance(now, tuple) and isinstance(value, list):
            value = tuple(value)
        if _plain(now) == repr(now) and not isinstance(now, str):
            continue  # not plain data: keep the live object
        updates[f.name] = value
    return dataclasses.replace(current, **updates)


def _plain(value: Any) -> Any:
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    if isinstance(value, (tuple, list)):
        return [_plain(v) for v in value]
    return repr(value)
