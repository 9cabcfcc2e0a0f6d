"""Callbacks for :meth:`~mbpg.learners.base.BatchLearner.learn`: :class:`EvalCallback` evaluates
the policy on a separate environment every so many steps."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from mbpg.results import Curve, UpdateMetrics
from mbpg.rollout import evaluate


class EvalCallback:
    """A :meth:`BatchLearner.learn` callback that evaluates the policy every ``every`` steps.

    ``learner.learn(env, total_steps=50_000, callback=(ev := EvalCallback(eval_env, every=5000)))``
    runs :func:`~mbpg.rollout.evaluate` (``episodes`` episodes, the same ``seed`` each time, so
    evaluations differ by the policy only; ``deterministic`` as there) after the first update at
    or past each multiple of ``every`` steps of the learner's count, and after the update that
    ends the learn() call; ``ev.curve`` is then the :class:`~mbpg.results.Curve` of those
    evaluations (``steps``, ``episodes`` and ``wall_time`` of the learner when each was taken).

    ``eval_env``: an environment id or a ``gymnasium.Env`` other than the one trained on (an
    evaluation resets it). ``stop_at``: stop training (return ``False``) once an evaluation's mean
    return reaches it. Its state is checkpointed and restored with the learner (``state_dict``).
    """

    def __init__(
        self,
        eval_env: gym.Env | str,
        *,
        every: int,
        episodes: int = 10,
        seed: int = 0,
        deterministic: bool = True,
        stop_at: float | None = None,
        label: str = "",
    ) -> None:
        for name, value, low in (("every", every, 1), ("episodes", episodes, 1), ("seed", seed, 0)):
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"EvalCallback.{name}: expected an integer >= {low}, got {value!r}")
        if not isinstance(eval_env, (str, gym.Env)):
            raise TypeError(
                f"EvalCallback.eval_env: expected an environment id or a gymnasium.Env, got "
                f"{type(eval_env).__name__}"
            )
        self.eval_env = eval_env
        self.every, self.episodes, self.seed = int(every), int(episodes), int(seed)
        self.deterministic = bool(deterministic)
        self.stop_at = None if stop_at is None else float(stop_at)
        self.label = label
        self.points: list[dict[str, float]] = []
        self.next_eval: int | None = None  # steps at which the next evaluation is due

    def __call__(self, learner: Any, metrics: UpdateMetrics) -> bool:
        if isinstance(self.eval_env, gym.Env) and self.eval_env is learner._sampler_env:
            raise ValueError(
                "EvalCallback.eval_env: expected an environment other than the one being trained on "
                "(an evaluation resets it and would cut the learner's running episodes)"
            )
        if self.next_eval is None:
            self.next_eval = self.every
        last = metrics.steps >= learner.target_steps
        if metrics.steps < self.next_eval and not last:
            return True
        ev = evaluate(
            learner.policy,
            self.eval_env,
            episodes=self.episodes,
            seed=self.seed,
            deterministic=self.deterministic,
        )
        self.points.append(
            {
                "steps": metrics.steps,
                "episodes": metrics.episodes,
                "wall_time": metrics.wall_time,
                "return_mean": ev.mean,
                "return_std": ev.std,
            }
        )
        self.next_eval = (metrics.steps // self.every + 1) * self.every
        return not (self.stop_at is not None and ev.mean >= self.stop_at)

    @property
    def curve(self) -> Curve:
        """The evaluations so far: ``[P]`` arrays of steps, episodes, wall time, mean and std return."""
        return Curve.from_points(self.points, label=self.label)

    def state_dict(self) -> dict[str, Any]:
        return {"points": [dict(p) for p in self.points], "next_eval": self.next_eval}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.points = [dict(p) for p in state["points"]]
        self.next_eval = None if state["next_eval"] is None else int(state["next_eval"])
