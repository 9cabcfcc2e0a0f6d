"""The loop every batch learner shares: sample, update, count, call back, checkpoint.

An algorithm file subclasses :class:`BatchLearner` once and writes only its maths in ``update``
(and, for step-based methods, how it samples in ``collect``). Everything around it — the sampler,
step and episode counters, the budget, the progress bar, callbacks (:class:`EvalCallback` among
them), the training curve and a bounded log of updates, atomic checkpoints with a checksum and a
check of the config on load, the checks of the seed and of the rewards, the guard that refuses a
non-finite update, and the plumbing of :mod:`~mbpg.learners.loss_terms` (binding, logging, decay,
checkpointing) — lives here, written once. What a checkpoint holds beyond tensors (the config as
plain data, the generators, the update log) is in :mod:`mbpg.learners._persistence`, the callbacks
in :mod:`mbpg.learners.callbacks`, the per-update log in :mod:`mbpg.logger`; the names are
re-exported here.
"""

from __future__ import annotations

import abc
import copy
import time
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch.nn.utils import parameters_to_vector, vector_to_parameters

from mbpg.checkpoint import (
    load_checkpoint,
    load_resumable_checkpoint,
    save_checkpoint,
    save_rotating_checkpoint,
)
from mbpg.interfaces import StochasticPolicy
from mbpg.learners._persistence import (
    config_differences,
    config_state,
    find_generators,
    generator_state,
    metrics_from_plain,
    metrics_to_plain,
    policy_spec_entry,
    restore_config,
    restore_generator,
)
from mbpg.learners.callbacks import EvalCallback
from mbpg.learners.loss_terms import LossContext, LossTerm
from mbpg.logger import Logger
from mbpg.results import Curve, TrainResult, UpdateMetrics
from mbpg.rollout import Batch, Sampler, first_nonfinite_reward
from mbpg.validation import Configured

__all__ = [
    "CONFIG_ON_LOAD",
    "SEED_MAX",
    "BatchLearner",
    "EvalCallback",
    "NonFiniteUpdateError",
    "check_finite",
    "check_positive",
    "check_same_spaces",
    "check_seed",
    "check_unit_interval",
    "config_differences",
    "config_state",
    "find_generators",
    "flat_parameters",
    "require_stochastic",
    "restore_config",
    "set_flat_parameters",
]

SEED_MAX = 2**32 - 1
"""The largest seed a learner takes (numpy's and gymnasium's seeds are 32-bit words)."""

CONFIG_ON_LOAD = ("check", "checkpoint", "current")
"""What :meth:`BatchLearner.load` does with the checkpoint's config (see there)."""


def check_positive(config: Any, *names: str, integer: bool = False) -> None:
    """Raise ``ValueError`` naming the first field of ``config`` among ``names`` that is not > 0."""
    for name in names:
        value = getattr(config, name)
        if integer and (not isinstance(value, (int, np.integer)) or isinstance(value, bool)):
            raise ValueError(f"{type(config).__name__}.{name}: expected a positive integer, got {value!r}")
        if not value > 0:
            raise ValueError(f"{type(config).__name__}.{name}: expected a positive value, got {value!r}")


def check_seed(config: Any) -> None:
    """``ValueError`` naming ``<ConfigClass>.seed`` unless it is an int in [0, 2**32 - 1], not a bool."""
    seed = getattr(config, "seed", None)
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= SEED_MAX:
        raise ValueError(f"{type(config).__name__}.seed: expected an integer in [0, 2**32 - 1], got {seed!r}")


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


class BatchLearner(Configured, abc.ABC):
    """A learner that alternates collecting a batch and updating from it.

    Subclasses set ``name``, keep their configuration in ``self.config`` (a frozen dataclass with a
    ``seed``, ``num_envs`` and either ``batch_episodes`` or ``batch_steps``), and implement
    :meth:`update`. Extra state to checkpoint (optimisers, upper-level distributions, buffers)
    goes through :meth:`extra_state` and :meth:`load_extra_state`.

    Loss terms (:class:`~mbpg.learners.loss_terms.LossTerm`): a learner that takes them sets
    :attr:`loss_context_fields` (what it puts into the :class:`~mbpg.learners.loss_terms.LossContext`
    beyond ``policy``, ``obs`` and ``update``) and passes ``loss_terms`` to this constructor, which
    stores them in :attr:`loss_terms` and binds them; its ``update`` adds them where it forms the
    policy loss (:meth:`add_loss_terms`) and ends with :meth:`finish_loss_terms` (or calls
    :meth:`loss_terms_after_update` after each policy step and returns :meth:`loss_term_metrics`).
    Their states are checkpointed with the learner.

    ``config.seed`` is checked here for every learner (:func:`check_seed`). A subclass names its
    config dataclass in :attr:`config_class`; ``config=None`` then means :meth:`default_config`,
    and a config of another class is refused (:meth:`checked_config`, which a constructor that
    reads its config before this one's calls first).
    """

    name = "learner"
    loss_context_fields: tuple[str, ...] = ()
    """What this learner's loss context holds beyond policy, obs and update (empty: no loss terms)."""
    max_update_records: int = 10_000
    """How many of the latest updates' :class:`~mbpg.results.UpdateMetrics` :meth:`learn` keeps (in
    ``TrainResult.updates`` and in its checkpoints): an online learner updates at every step, and a
    record per step would grow without bound. The counters and the curve stay whole."""
    config_class: type | None = None
    """The learner's config dataclass: what :meth:`default_config` builds and what a config given to
    the constructor must be an instance of (``None``: an abstract base, which checks nothing)."""

    def __init__(self, policy: Any, config: Any = None, *, loss_terms: Sequence[LossTerm] = ()) -> None:
        config = self.checked_config(config)
        check_seed(config)
        self._policy = policy
        self.config = config
        self.iteration = 0
        self.total_steps = 0
        self.total_episodes = 0
        self.target_steps = 0  # where the current learn() call stops (for schedules)
        self._sampler: Sampler | None = None
        self._sampler_env: Any = None
        self.loss_terms: tuple[LossTerm, ...] = self._checked_loss_terms(loss_terms)
        """The terms added to the policy loss, in the order given."""
        self._loss_term_log: tuple[int, dict[str, tuple[list[torch.Tensor], dict[str, float]]]] = (-1, {})
        for term in self.loss_terms:
            term.bind(self)

    def _checked_loss_terms(self, loss_terms: Any) -> tuple[LossTerm, ...]:
        if isinstance(loss_terms, LossTerm) or not isinstance(loss_terms, Sequence):
            raise TypeError(
                f"{self.name}: loss_terms expected a sequence of LossTerm (e.g. (KLAnchor(...),)), "
                f"got {loss_terms!r}"
            )
        terms = tuple(loss_terms)
        for i, term in enumerate(terms):
            if not isinstance(term, LossTerm):
                raise TypeError(
                    f"{self.name}: loss_terms[{i}] expected a LossTerm (mbpg.learners.loss_terms), "
                    f"got {type(term).__name__}"
                )
        names = [term.name for term in terms]
        repeated = sorted({n for n in names if names.count(n) > 1})
        if repeated:
            raise ValueError(
                f"{self.name}: loss_terms expected distinct names (they key the logs and the checkpoint), "
                f"got {repeated} more than once; pass name=... to tell them apart"
            )
        if terms and not self.loss_context_fields:
            raise TypeError(f"{self.name}: takes no loss terms, got {list(names)}")
        return terms

    # -- loss terms --------------------------------------------------------------------------------

    def add_loss_terms(
        self,
        loss: torch.Tensor,
        obs: torch.Tensor,
        *,
        actions: torch.Tensor | None = None,
        q_values: torch.Tensor | None = None,
        record: bool = True,
    ) -> torch.Tensor:
        """``loss`` plus the value of every term on the minibatch ``obs`` (``loss`` itself, the same
        tensor, without terms).

        The context's ``distribution`` is ``policy.distribution(obs)``, computed here (a pass of its
        own, so that the learner's loss is formed as without terms) where the learner's
        :attr:`loss_context_fields` has it; ``actions`` and ``q_values`` are the DPG learners'.
        ``record``: log the values (off for re-evaluations, e.g. TRPO's line search).
        """
        if not self.loss_terms:
            return loss
        fields = self.loss_context_fields
        ctx = LossContext(
            policy=self._policy,
            obs=obs,
            distribution=self._policy.distribution(obs) if "distribution" in fields else None,
            actions=actions,
            q_values=q_values,
            update=self.iteration,
        )
        iteration, log = self._loss_term_log
        if record and iteration != self.iteration:  # figures of a refused update are dropped
            log = {}
            self._loss_term_log = (self.iteration, log)
        for term in self.loss_terms:
            value = term(ctx)
            if not isinstance(value, torch.Tensor) or value.ndim != 0:
                got = (
                    f"shape {list(value.shape)}" if isinstance(value, torch.Tensor) else type(value).__name__
                )
                raise TypeError(
                    f"{self.name}: loss term {term.name!r} ({type(term).__name__}) expected to return a "
                    f"scalar (0-dim) torch.Tensor, got {got}"
                )
            if record:
                values, _ = log.get(term.name, ([], {}))
                values.append(value.detach())
                log[term.name] = (values, term.metrics())
            loss = loss + value
        return loss

    def loss_terms_after_update(self) -> None:
        """Call every term's ``after_update`` (after each update of the policy they took part in)."""
        for term in self.loss_terms:
            term.after_update()

    def loss_term_metrics(self) -> dict[str, float]:
        """The figures of the terms recorded in this update: ``loss_term/<name>`` (the mean of the
        term's values over the update's minibatches) and ``loss_term/<name>/<key>`` (its
        ``metrics()`` when last evaluated); empty where no term was evaluated."""
        iteration, log = self._loss_term_log
        self._loss_term_log = (-1, {})
        if iteration != self.iteration:
            return {}
        out: dict[str, float] = {}
        for name, (values, figures) in log.items():
            out[f"loss_term/{name}"] = float(torch.stack(values).double().mean())
            out.update({f"loss_term/{name}/{k}": float(v) for k, v in figures.items()})
        return out

    def finish_loss_terms(self) -> dict[str, float]:
        """End of an update of the policy: :meth:`loss_term_metrics` (read first, so that they show
        the weights the update used), then :meth:`loss_terms_after_update`."""
        figures = self.loss_term_metrics()
        self.loss_terms_after_update()
        return figures

    def loss_terms_state(self) -> list[dict[str, Any]]:
        """The terms' states for a checkpoint: ``[{"name", "type", "state"}]`` in order."""
        return [{"name": t.name, "type": type(t).__name__, "state": t.state_dict()} for t in self.loss_terms]

    def load_loss_terms_state(self, saved: list[dict[str, Any]] | None, where: Any) -> None:
        """Restore :meth:`loss_terms_state`; a checkpoint whose terms (names and types, in order)
        differ from this learner's is refused before any is loaded, naming both lists."""
        saved = list(saved or [])
        theirs = [(s["name"], s["type"]) for s in saved]
        mine = [(t.name, type(t).__name__) for t in self.loss_terms]
        if theirs != mine:

            def show(terms: list[tuple[str, str]]) -> str:
                return "[" + ", ".join(f"{n!r} ({k})" for n, k in terms) + "]" if terms else "none"

            raise ValueError(
                f"{where}: the checkpoint's loss terms are {show(theirs)}, this {self.name} learner's are "
                f"{show(mine)}; construct it with the loss_terms of the run that saved it"
            )
        for term, s in zip(self.loss_terms, saved, strict=True):
            term.load_state_dict(s["state"])

    def loss_terms_snapshot(self) -> list[dict[str, Any]]:
        """Copies of the terms' states, for :meth:`restore_loss_terms` (re-evaluating them as they
        were, e.g. at every trial of a line search)."""
        return [copy.deepcopy(t.state_dict()) for t in self.loss_terms]

    def restore_loss_terms(self, snapshot: list[dict[str, Any]]) -> None:
        """Put the terms back to a :meth:`loss_terms_snapshot`."""
        for term, state in zip(self.loss_terms, snapshot, strict=True):
            term.load_state_dict(state)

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

    def _restart_sampler(self, env: gym.Env | str) -> Sampler:
        """A new sampler seeded by ``(seed, iteration)``: running episodes end here, cut like a time limit.

        This is exactly the sampler a learner loaded from a checkpoint at this iteration builds, so
        a checkpoint cadence that restarts here makes a resumed run continue bitwise as the
        uninterrupted one. Subclasses that keep per-episode state (eligibility traces) reset it in
        their ``_sampler_for`` override, which this goes through.
        """
        old = self._sampler
        if old is not None and _owns_env(env, self.config.num_envs):
            old.close()  # made from an id (or copies of an env): ours to close
        self._sampler = None
        return self._sampler_for(env)

    def _check_rewards(self, batch: Any) -> None:
        """Refuse a batch whose valid steps hold a NaN or inf reward, before any update."""
        if not isinstance(batch, Batch):
            return
        where = first_nonfinite_reward(batch)
        if where is not None:
            t, n, _, _ = where
            raise NonFiniteUpdateError(
                f"{self.name}: non-finite reward from the environment at iteration {self.iteration}: "
                f"{batch.rewards[t, n]} at vector step {t} of the batch (env {n}); the update was refused "
                "and the parameters are unchanged"
            )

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
        checkpoint_every: int | None = None,
        resume: bool = False,
        logger: Logger | None = None,
    ) -> TrainResult:
        """Train for ``total_steps`` more environment steps.

        The budget: a learner that samples ``steps=`` batches (actor-critics, PPO, TRPO, DDPG, the
        model-based learners) cuts its last batch to what is left, so it stops at ``total_steps``
        (rounded up to whole vector steps: at most ``num_envs - 1`` more). A learner that samples
        whole episodes (REINFORCE, eNAC, the episode-based learners) cannot cut an episode: its last
        batch runs its episodes to their end, which can take up to a batch more. Either way
        ``TrainResult.total_steps`` and the last update's ``steps`` are the steps really taken.

        ``TrainResult.updates`` holds the latest :attr:`max_update_records` updates' metrics (all of
        them in short runs); the curve and the counters cover the whole run.

        ``callback(learner, metrics)`` runs after each update; returning ``False`` stops training.
        A callback with ``state_dict()`` and ``load_state_dict(state)`` (an evaluator keeping its
        curve) has that state checkpointed and restored with the learner. :class:`EvalCallback`
        evaluates the policy on a separate environment every so many steps.

        ``logger`` (a :class:`mbpg.logger.Logger`) writes one row per update (``every`` as it says):
        the counters, wall and CPU time, the return of the training episodes and the update's own
        figures, into a CSV file and TensorBoard; rows past the learner's count when this call
        starts (those a resumed run redoes) are dropped first.

        A batch with a NaN or inf reward is refused before the update with
        :class:`NonFiniteUpdateError` naming the reward, where it came and the iteration.

        Checkpoints (``latest.pt``, the one before it kept as ``previous.pt``, both written
        atomically with a SHA-256 checksum) hold the policy, optimisers, buffers, normalisers, every
        torch/numpy generator reachable from the learner and its policy, the counters, the curve and
        update log of this call and the callback's state:

        * ``checkpoint_every=k``: every ``k`` iterations, on an episode boundary: the sampler is
          restarted from a generator seeded by ``(seed, iteration)``, so running episodes are cut
          there as time-limit truncations (which every learner bootstraps). The restarts happen
          with or without ``checkpoint_dir``: the cadence is part of the run's definition, and
          runs with the same seed and cadence give bitwise the same parameters and curve.
          ``resume=True`` then continues from the newest good checkpoint in ``checkpoint_dir``
          (a truncated or corrupted ``latest.pt`` is reported in a warning and ``previous.pt`` is
          used) and ends exactly as the uninterrupted run would; with no checkpoint there yet it
          starts from the beginning, so one command both starts and resumes a run.
        * ``checkpoint_dir`` alone: a snapshot after every update without restarts (episodes run
          on across batches as without checkpoints); :meth:`load` continues from one on new
          episodes, not bitwise as the uninterrupted run.
        """
        _check_learn_args(total_steps, checkpoint_dir, checkpoint_every, resume)
        from tqdm.auto import tqdm

        ck_dir = Path(checkpoint_dir) if checkpoint_dir is not None else None
        run = self._resumed_run(ck_dir if resume else None, total_steps, checkpoint_every, callback)
        start_steps, points, updates, stopped, elapsed, cpu_elapsed = run
        target = self.target_steps = start_steps + total_steps
        sampler = self._sampler_for(env)
        start, cpu_start = time.perf_counter() - elapsed, time.process_time() - cpu_elapsed
        if logger is not None:
            _check_logger(logger)
            logger.start(self.iteration, self.total_steps)
        bar = tqdm(total=total_steps, desc=self.name, unit="step", disable=not progress, leave=False)
        bar.update(self.total_steps - start_steps)
        try:
            while self.total_steps < target and not stopped:
                sampler.step_limit = target - self.total_steps  # the last steps= batch stops at the budget
                batch = self.collect(sampler)
                self._check_rewards(batch)
                metrics = self._count_update(batch, self.update(batch), start)
                updates.append(metrics)
                if len(batch.episode_returns):
                    points.append(_curve_point(metrics, batch.episode_returns))
                if logger is not None:
                    cpu = time.process_time() - cpu_start
                    logger.record_update(metrics, batch.episode_returns, batch.episode_lengths, cpu_time=cpu)
                bar.update(batch.num_steps)
                bar.set_postfix(ret=f"{metrics.episode_return_mean:.3g}")
                # The callback runs before the checkpoint so that its state (an evaluation curve)
                # is saved with the update it has seen.
                if callback is not None and callback(self, metrics) is False:
                    stopped = True
                if checkpoint_every is not None and self.iteration % checkpoint_every == 0:
                    sampler = self._restart_sampler(env)
                    if ck_dir is not None:
                        run_state = {
                            "start_steps": start_steps,
                            "total_steps": total_steps,
                            "checkpoint_every": checkpoint_every,
                            **_run_progress(points, updates, stopped, start, cpu_start, callback),
                        }
                        save_rotating_checkpoint(ck_dir, self._state(run=run_state))
                elif ck_dir is not None and checkpoint_every is None:
                    save_rotating_checkpoint(ck_dir, self._state())
        finally:
            bar.close()
            if self._sampler is not None:
                self._sampler.step_limit = None
            if logger is not None:
                logger.finish()
        return TrainResult(
            curve=Curve.from_points(points, label=self.name),
            updates=tuple(updates),
            total_steps=self.total_steps,
            total_episodes=self.total_episodes,
            wall_time=time.perf_counter() - start,
            stopped_early=stopped,
        )

    def _resumed_run(
        self,
        ck_dir: Path | None,
        total_steps: int,
        checkpoint_every: int | None,
        callback: Any,
    ) -> tuple[int, list[dict[str, float]], deque[UpdateMetrics], bool, float, float]:
        """What :meth:`learn` starts from: ``(start_steps, points, updates, stopped, elapsed wall
        time, elapsed CPU time)``, this
        learner's counters and an empty run, or (``ck_dir`` given: a resume) the run of the newest
        good checkpoint there, loaded into the learner and the callback."""
        start_steps = self.total_steps
        points: list[dict[str, float]] = []
        updates: deque[UpdateMetrics] = deque(maxlen=self.max_update_records)
        saved = load_resumable_checkpoint(ck_dir) if ck_dir is not None else None
        if saved is None:
            return start_steps, points, updates, False, 0.0, 0.0
        state, path = saved
        run = state.get("run")
        if run is None:
            raise ValueError(f"{path}: a snapshot without run state (written without checkpoint_every)")
        if run["total_steps"] != total_steps or run["checkpoint_every"] != checkpoint_every:
            raise ValueError(
                f"{path}: written by learn(total_steps={run['total_steps']}, checkpoint_every="
                f"{run['checkpoint_every']}), resumed with learn(total_steps={total_steps}, "
                f"checkpoint_every={checkpoint_every}); resume with the same arguments"
            )
        self._load_state(state, path)
        start_steps = int(run["start_steps"])
        points = [dict(p) for p in run["points"]]
        updates = deque((metrics_from_plain(u) for u in run["updates"]), maxlen=self.max_update_records)
        if run["callback"] is not None:
            if not hasattr(callback, "load_state_dict"):
                raise TypeError(
                    f"{path}: holds the state of a callback; resume with a callback that has "
                    f"load_state_dict(state), got {callback!r}"
                )
            callback.load_state_dict(run["callback"])
        cpu = float(run.get("cpu_time", 0.0))  # checkpoints written before CPU time was kept lack it
        return start_steps, points, updates, bool(run["stopped"]), float(run["wall_time"]), cpu

    def _count_update(self, batch: Batch, values: dict[str, Any], start: float) -> UpdateMetrics:
        """Count the update of ``batch`` (iteration, steps, episodes) and return its metrics."""
        self.iteration += 1
        self.total_steps += batch.num_steps
        self.total_episodes += batch.num_episodes
        ret = batch.episode_returns
        return UpdateMetrics(
            iteration=self.iteration,
            steps=self.total_steps,
            episodes=self.total_episodes,
            wall_time=time.perf_counter() - start,
            episode_return_mean=float(ret.mean()) if len(ret) else float("nan"),
            values={k: float(v) for k, v in values.items()},
        )

    # -- persistence -----------------------------------------------------------------------------

    def extra_state(self) -> dict[str, Any]:
        """Algorithm state beyond the policy (optimisers, search distributions); override to add."""
        return {}

    def load_extra_state(self, state: dict[str, Any]) -> None:  # noqa: B027 (a hook; default: nothing)
        """Restore what :meth:`extra_state` returned (a config kept there goes through
        :meth:`restored_config`)."""

    def restored_config(self, current: Any, saved: dict[str, Any], *, name: str) -> Any:
        """A further config kept in the extra state (DynaPG's inner learner's, called ``name``), from
        its checkpointed form ``saved`` (:func:`config_state`) as :meth:`load`'s ``config`` says:
        ``current`` itself for ``"current"``, the checkpoint's values otherwise; with ``"check"``
        its differing fields are refused with the learner's own, as ``<name>.<field>``."""
        mode = getattr(self, "_config_on_load", "checkpoint")
        if mode == "current":
            return current
        if mode == "check":
            differing = config_differences(current, saved)
            self._config_differing.extend((f"{name}.{k}", a, b) for k, a, b in differing)
        return restore_config(current, saved)

    def _state(self, **more: Any) -> dict[str, Any]:
        extra = self.extra_state()
        # The loss terms' states, unless the learner keeps them in its extra state (DDPG does, so
        # that a learner wrapping it, DynaPG, carries them with the rest of its state).
        terms = {} if "loss_terms" in extra else {"loss_terms": self.loss_terms_state()}
        return {
            "learner": self.name,
            "config": config_state(self.config),
            "policy": self._policy.state_dict(),
            **policy_spec_entry(self._policy),
            "counters": [self.iteration, self.total_steps, self.total_episodes],
            "extra": extra,
            **terms,
            "generators": {k: generator_state(g, k) for k, g in find_generators(self).items()},
            **more,
        }

    def save(self, path: str | Path) -> Path:
        """Write the policy, counters, config, generators and extra state atomically, with a checksum;
        where the policy is one of the library's, also what rebuilds it, so that
        :func:`mbpg.policies.load_policy` reads the file without a learner."""
        return save_checkpoint(path, self._state())

    def load(self, path: str | Path, *, config: str = "check") -> None:
        """Restore a checkpoint of this learner (same algorithm, same policy shapes).

        ``config`` says what happens to the configuration the checkpoint was written with:

        * ``"check"`` (the default): it must equal this learner's (every field held as plain
          data: numbers, strings, tuples); otherwise ``ValueError`` names each differing field
          with both values, and nothing is loaded;
        * ``"checkpoint"``: this learner takes the checkpoint's values (seed, learning rates, ...),
          to continue a run exactly as it was configured;
        * ``"current"``: this learner keeps its own config and loads the rest (policy, optimisers,
          counters, generators), e.g. to go on with a new learning rate.

        Fields holding other objects (a callable, a module) are stored as their repr: they keep
        this learner's value and are not compared.
        """
        if config not in CONFIG_ON_LOAD:
            raise ValueError(f"config: expected one of {CONFIG_ON_LOAD}, got {config!r}")
        self._load_state(load_checkpoint(path), path, config=config)

    def _load_state(self, state: dict[str, Any], path: str | Path, *, config: str = "check") -> None:
        if state.get("learner") != self.name:
            raise ValueError(f"{path}: a checkpoint of {state.get('learner')!r}, not of {self.name!r}")
        # A checkpoint refused part-way (mismatched loss terms, generator, shape or config) would
        # leave the learner half loaded: it is put back as it was before the error is raised.
        before = copy.deepcopy(self._state())
        try:
            self._apply_state(state, path, config=config)
        except Exception:
            self._apply_state(before, path)
            raise
        finally:
            self._config_on_load, self._config_differing = "checkpoint", []
        self._sampler = None
        self._loss_term_log = (-1, {})

    def _apply_state(self, state: dict[str, Any], path: str | Path, *, config: str = "checkpoint") -> None:
        # The config is compared with the live one before it is replaced, and refused at the end,
        # so that a structural mismatch (loss terms, shapes, generators) is what gets reported.
        differing = config_differences(self.config, state["config"]) if config == "check" else []
        self._config_on_load, self._config_differing = config, differing
        if "loss_terms" not in state["extra"]:  # checkpoints without terms hold none
            self.load_loss_terms_state(state.get("loss_terms"), path)
        self._policy.load_state_dict(state["policy"])
        if config != "current":
            self.config = restore_config(self.config, state["config"])
        self.iteration, self.total_steps, self.total_episodes = (int(c) for c in state["counters"])
        self.load_extra_state(state["extra"])
        if "generators" in state:  # checkpoints written before generators were captured lack them
            live = find_generators(self)
            for key, saved in state["generators"].items():
                if key not in live:
                    raise ValueError(
                        f"{path}: holds the generator {key!r}, which this {self.name} learner does not have"
                    )
                restore_generator(live[key], saved, key)
        if differing:
            shown = "; ".join(f"{k}: checkpoint {a!r}, this learner {b!r}" for k, a, b in differing)
            raise ValueError(
                f"{path}: written with another {type(self.config).__name__} ({shown}); construct the "
                "learner with the checkpoint's config, or pass load(..., config='checkpoint') to take "
                "the checkpoint's values or config='current' to keep this learner's"
            )


def _owns_env(env: Any, num_envs: int) -> bool:
    """Whether a Sampler built on ``env`` made its environments itself (and may close them)."""
    return isinstance(env, str) or (isinstance(env, gym.Env) and num_envs > 1)


def _run_progress(
    points: list[dict[str, float]],
    updates: deque[UpdateMetrics],
    stopped: bool,
    start: float,
    cpu_start: float,
    callback: Any,
) -> dict[str, Any]:
    """Where a :meth:`BatchLearner.learn` call stands, for its checkpoints' run state: the curve, the
    update log, whether it stopped, its wall and CPU time so far and the callback's state."""
    return {
        "points": points,
        "updates": [metrics_to_plain(u) for u in updates],
        "stopped": stopped,
        "wall_time": time.perf_counter() - start,
        "cpu_time": time.process_time() - cpu_start,
        "callback": callback.state_dict() if hasattr(callback, "state_dict") else None,
    }


def _check_logger(logger: Any) -> None:
    if not isinstance(logger, Logger):
        raise TypeError(f"logger: expected a mbpg.logger.Logger (or None), got {type(logger).__name__}")


def _check_learn_args(
    total_steps: int, checkpoint_dir: str | Path | None, checkpoint_every: int | None, resume: bool
) -> None:
    if total_steps < 1:
        raise ValueError(f"total_steps: expected a positive integer, got {total_steps}")
    if checkpoint_every is not None and (
        not isinstance(checkpoint_every, (int, np.integer))
        or isinstance(checkpoint_every, bool)
        or checkpoint_every < 1
    ):
        raise ValueError(f"checkpoint_every: expected a positive integer, got {checkpoint_every!r}")
    if resume and (checkpoint_dir is None or checkpoint_every is None):
        raise ValueError(
            "resume=True needs checkpoint_dir and checkpoint_every (exact resumption relies on "
            f"checkpoints on episode boundaries), got checkpoint_dir={checkpoint_dir!r}, "
            f"checkpoint_every={checkpoint_every!r}"
        )


def _curve_point(metrics: UpdateMetrics, returns: np.ndarray) -> dict[str, float]:
    """A point of the training curve: the update's counters and its episodes' return."""
    return {
        "steps": metrics.steps,
        "episodes": metrics.episodes,
        "wall_time": metrics.wall_time,
        "return_mean": float(returns.mean()),
        "return_std": float(returns.std()),
    }


def check_same_spaces(learner: str, policy: Any, other: Any, *, what: str) -> None:
    """ValueError naming ``what`` unless ``other`` has the policy's observation and action spaces."""
    for space in ("observation_space", "action_space"):
        mine, theirs = getattr(policy, space), getattr(other, space)
        if mine != theirs:
            raise ValueError(f"{learner}: {what}.{space} {theirs} does not match the policy's {space} {mine}")
