"""Imitate, then refine: an expert demonstrates, behaviour cloning starts a policy, RL improves it.

The AlphaGo recipe (a policy network by behaviour cloning, then policy-gradient self-improvement;
Silver et al. 2016, Nature 529) on any gymnasium task with Box observations:

1. an expert gives ``demo_episodes`` demonstrations per seed (:func:`imitation.collect_demonstrations`):
   a planner by name (:func:`pipelines.experts.make_expert`: LQR, casadi MPC, or sampling MPC on the
   simulator), the user's own :class:`mbpg.Policy`, or a ``.npz`` file of
   :class:`imitation.Demonstrations`;
2. :class:`imitation.BehaviorCloning` fits the refiner's own policy to them (a stochastic policy's
   mean only; its ``sigma`` at the hand-over is a setting, ``handover_std``), or, with
   ``ImitateRefineConfig.imitation="gail"`` or ``"airl"``, :class:`imitation.GAIL` or
   :class:`imitation.AIRL` trains it with a fresh refiner as the generator for ``imitation_steps``
   environment steps (:func:`imitate_policy`; on-policy refiners only);
3. the refiner (any learner of :data:`mbpg.zoo.LOSS_TERM_ENTRIES`, or a factory of the user's) starts
   from the clone and learns on the real environment, held near it at first by a decaying anchor
   added to its loss through the learners' loss-term hook: ``KL(clone || policy)``
   (:class:`mbpg.learners.KLAnchor`) for a stochastic policy, the squared distance to the clone's
   action scaled by ``mean |Q|`` (:class:`mbpg.learners.SquaredDistanceAnchor`, the scale of
   TD3+BC, Fujimoto & Gu 2021) for a deterministic one. An off-policy refiner (one with
   ``add_transitions``: DDPG, TD3, SAC) also gets the demonstrations in its
   replay buffer and, where its config has the fields, acts with the clone from the first step and
   warms its critic up before the actor moves (DDPG from demonstrations, Vecerik et al. 2017,
   without prioritised replay). An actor-critic with a state-value critic (PPO, A2C, TRPO) has
   that critic fitted to the demonstrations' returns first (``pretrain_critic``), and a zoo
   refiner takes the settings of :data:`REFINE_DEFAULTS` in this arm (PPO: ``vf_coef`` 0.25).

Demonstrations are collected with Gaussian noise on the executed actions (:class:`NoisyExpert`,
DART: Laskey et al. 2017), so they visit the states a slightly wrong clone reaches.

:func:`run_imitate_refine` draws, on one figure: RL from scratch, BC alone (flat), BC then RL, and
the expert (flat); and reports per seed the steps each RL arm needs to reach the expert's return and
RL from scratch's final return, and the final returns against the expert's and BC's.

The settings and the noisy expert are in :mod:`pipelines.imitate_refine_config`, the figures in
:mod:`pipelines.imitate_refine_figures`, the critic's pretraining in
:mod:`pipelines.demonstration_critic`; all are re-exported here.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import math
import pickle
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from imitation import AIRL, GAIL, BCConfig, BehaviorCloning, Demonstrations, collect_demonstrations
from mbpg import zoo
from mbpg.checkpoint import atomic_write
from mbpg.experiment import Comparison, compare
from mbpg.interfaces import DeterministicPolicy, StochasticPolicy
from mbpg.learners import KLAnchor, SquaredDistanceAnchor
from mbpg.learners.critics import ValueNetwork
from mbpg.plotting import plot_comparison
from mbpg.rollout import Batch
from pipelines.demonstration_critic import demonstration_returns, fit_critic_to_demonstrations
from pipelines.experts import ExpertSpec, check_expert_fits, env_name, make_env, make_expert
from pipelines.imitate_refine_config import (
    BC_ALONE,
    BC_RL,
    IMITATION_METHODS,
    SCRATCH,
    ImitateRefineConfig,
    NoisyExpert,
)
from pipelines.imitate_refine_figures import ImitateRefineResult, SeedFigures, summarize
from pipelines.tasks import TaskSettings, check_seeds, task_settings

__all__ = [
    "BC_ALONE",
    "BC_RL",
    "IMITATION_METHODS",
    "SCRATCH",
    "ImitateRefineConfig",
    "ImitateRefineResult",
    "NoisyExpert",
    "REFINE_DEFAULTS",
    "Refiner",
    "SeedFigures",
    "clone_policy",
    "demonstration_returns",
    "fit_critic_to_demonstrations",
    "imitate_policy",
    "make_expert",
    "run_imitate_refine",
    "summarize",
]


# -- the refiner and the plan of a run ----------------------------------------------------------

#: Config overrides of a zoo refiner in the BC-then-RL arm only (RL from scratch keeps the zoo's
#: settings). PPO: ``vf_coef`` 0.25, half the zoo's 0.5: PPO's value loss is the plain mean squared
#: error (as in Stable-Baselines3), so this is the critic weight of ``0.5 * (1/2) MSE``; with the
#: critic fitted to the demonstrations first (``pretrain_critic``) its loss need not dominate the
#: clipped gradient of the first updates.
REFINE_DEFAULTS: dict[str, dict[str, Any]] = {"ppo": {"vf_coef": 0.25}}


@dataclass(frozen=True)
class Refiner:
    """The RL learner of both arms: a zoo-style factory
    ``factory(env, seed, *, policy=None, loss_terms=(), **config_overrides) -> Learner`` (every
    entry of :data:`mbpg.zoo.LOSS_TERM_ENTRIES` is one), named ``name`` in tables."""

    name: str
    factory: Callable[..., Any]

    @classmethod
    def parse(cls, refiner: Any) -> Refiner:
        """A zoo name, a :class:`Refiner`, or a factory of the form above."""
        if isinstance(refiner, Refiner):
            return refiner
        if isinstance(refiner, str):
            if refiner not in zoo.LOSS_TERM_ENTRIES:
                known = "" if refiner in zoo.ENTRIES else " (not a zoo entry)"
                raise ValueError(
                    f"refiner: expected one of {list(zoo.LOSS_TERM_ENTRIES)} (learners that start from a "
                    f"given policy and take loss terms) or a factory, got {refiner!r}{known}"
                )
            return cls(refiner, zoo.get(refiner))
        if callable(refiner):
            return cls(getattr(refiner, "__name__", type(refiner).__name__), refiner)
        raise TypeError(f"refiner: expected a zoo name or a factory, got {type(refiner).__name__}")


@dataclass(frozen=True)
class _Plan:
    """Everything a job of the pipeline needs to rebuild its entry (picklable)."""

    refiner: Refiner
    expert: ExpertSpec
    config: ImitateRefineConfig
    policy: Callable[[gym.Env, int], Any] | None
    handover: Mapping[str, Any]
    cache_dir: str | None
    off_policy: bool = False
    """The refiner learns from a replay buffer (:func:`is_off_policy`)."""


def anchor_terms(policy: Any, config: ImitateRefineConfig, *, off_policy: bool = False) -> tuple[Any, ...]:
    """The decaying anchor towards ``policy`` (the clone, frozen by the term): KL for a stochastic
    policy, the ``mean |Q|``-scaled squared distance for a deterministic one; none at weight 0.
    ``off_policy``: the refiner updates after every step (SAC), so the KL's default decay is the
    per-step one of the squared distance, not the per-update one of an on-policy refiner."""
    if isinstance(policy, StochasticPolicy):
        coef = 1.0 if config.anchor_coef is None else config.anchor_coef
        default_decay = 0.9998 if off_policy else 0.7
        decay = default_decay if config.anchor_decay is None else config.anchor_decay
        return (KLAnchor(policy, coef=coef, decay=decay),) if coef > 0 else ()
    if isinstance(policy, DeterministicPolicy):
        coef = 0.4 if config.anchor_coef is None else config.anchor_coef
        decay = 0.9998 if config.anchor_decay is None else config.anchor_decay
        return (SquaredDistanceAnchor(policy, coef=coef, decay=decay),) if coef > 0 else ()
    raise TypeError(
        "policy: the clone must be an mbpg StochasticPolicy or DeterministicPolicy, got "
        f"{type(policy).__name__}"
    )


def is_off_policy(learner: Any) -> bool:
    """Whether ``learner`` learns from a replay buffer that takes given transitions
    (``add_transitions``: DDPG, TD3, SAC)."""
    return callable(getattr(learner, "add_transitions", None))


def pretrain_on_demonstrations(learner: Any, updates: int) -> None:
    """``updates`` calls of ``learner.update`` on a batch of no transitions: each is one round of
    gradient steps on the replay buffer as it is (before the first environment step: the
    demonstrations alone). The learner's steps and iterations are not counted."""
    if updates <= 0:
        return
    space = learner.policy.observation_space
    act_dim = int(np.prod(learner.policy.action_space.shape))
    none = np.zeros((0, 1), dtype=bool)
    empty = Batch(
        obs=np.zeros((0, 1, *space.shape), dtype=np.float32),
        actions=np.zeros((0, 1, act_dim), dtype=np.float32),
        rewards=np.zeros((0, 1)),
        next_obs=np.zeros((0, 1, *space.shape), dtype=np.float32),
        terminated=none,
        truncated=none,
        valid=none,
        log_probs=np.zeros((0, 1)),
        episode_returns=np.zeros(0),
        episode_lengths=np.zeros(0, dtype=np.int64),
        starts_fresh=np.ones(1, dtype=bool),
    )
    for _ in range(updates):
        learner.update(empty)


def fresh_policy(env: gym.Env, seed: int, plan: _Plan) -> Any:
    """A newly initialised policy of the refiner's kind: the user's ``policy`` factory, else the
    policy the refiner's factory builds for ``env``."""
    if plan.policy is not None:
        return plan.policy(env, seed)
    return plan.refiner.factory(env, seed).policy


def file_demonstrations(path: Path, config: ImitateRefineConfig) -> Demonstrations:
    """The demonstrations of a ``.npz`` file: its first ``config.demo_episodes`` episodes (all: None)."""
    demos = Demonstrations.load(path)
    return demos if config.demo_episodes is None else demos.slice(range(config.demo_episodes))


def demonstrations_for(env: gym.Env, seed: int, plan: _Plan) -> Demonstrations:
    """The demonstrations of ``seed``: the file's (the first ``demo_episodes``), or ``demo_episodes``
    episodes of the expert (with ``demo_noise``, see :class:`NoisyExpert`) on a fresh copy of ``env``.

    With ``plan.cache_dir`` collected ones are kept in ``demos_seed<seed>.npz`` there and read back
    by the other jobs of the seed (BC alone and BC then RL clone the same episodes; the write is
    atomic, so two jobs writing at once leave one whole file).
    """
    config = plan.config
    if plan.expert.demonstrations is not None:
        demos = file_demonstrations(plan.expert.demonstrations, config)
        demos.check_fits(env)
        return demos
    path = None
    if plan.cache_dir is not None:
        path = Path(plan.cache_dir) / f"demos_seed{seed}.npz"
        if path.is_file():
            demos = Demonstrations.load(path)
            demos.check_fits(env)
            return demos
    demo_env = gym.make(env.spec.id, **env.spec.kwargs) if env.spec is not None else copy.deepcopy(env)
    try:
        teacher = NoisyExpert(plan.expert.build(demo_env, seed), config.demo_noise, seed=seed)
        demos = collect_demonstrations(
            teacher,
            demo_env,
            episodes=config.demo_episodes,
            seed=seed,
            deterministic=config.demo_noise == 0,
            name=plan.expert.label,
        )
    finally:
        demo_env.close()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        demos.save(path, overwrite=True)
    return demos


def clone_policy(
    policy: Any, demonstrations: Demonstrations, config: ImitateRefineConfig, *, seed: int
) -> Any:
    """Fit ``policy`` (in place) to ``demonstrations`` by behaviour cloning and return it.

    A Gaussian policy's ``log_std`` is held fixed during the fit (on a noise-free expert the
    likelihood would shrink ``sigma`` towards 0 and leave RL nothing to explore with) and set to
    ``config.handover_std`` afterwards where that is given.
    """
    log_std = getattr(policy, "log_std", None)
    trainable_std = isinstance(log_std, torch.nn.Parameter) and log_std.requires_grad
    if trainable_std:
        log_std.requires_grad_(False)
    bc = BehaviorCloning(
        policy,
        BCConfig(
            learning_rate=config.bc_learning_rate,
            batch_size=config.bc_batch_size,
            epochs=config.bc_epochs,
            patience=20,
            seed=seed,
        ),
    )
    bc.fit(demonstrations)
    if isinstance(log_std, torch.Tensor) and config.handover_std is not None:
        with torch.no_grad():
            log_std.fill_(math.log(config.handover_std))
    if trainable_std:
        log_std.requires_grad_(True)
    return policy


def imitate_policy(policy: Any, demonstrations: Demonstrations, env: gym.Env, seed: int, plan: _Plan) -> Any:
    """The imitation step of ``plan.config.imitation`` on ``policy`` (in place), returned.

    ``"bc"``: :func:`clone_policy`. ``"gail"``, ``"airl"``: a fresh refiner on ``policy``
    (``plan.refiner.factory(env, seed, policy=policy)``) is the generator of :class:`imitation.GAIL`
    or :class:`imitation.AIRL` (default settings, seeded ``seed``), trained for
    ``imitation_steps`` steps on a fresh copy of ``env``; then ``sigma`` is set to
    ``handover_std`` where that is given.
    """
    config = plan.config
    if config.imitation == "bc":
        path = _clone_cache_path(policy, demonstrations, seed, plan)
        if path is not None and path.is_file():
            policy.load_state_dict(torch.load(path, weights_only=True))
            return policy
        clone_policy(policy, demonstrations, config, seed=seed)
        if path is not None:
            path.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(path, lambda fh: torch.save(policy.state_dict(), fh))
        return policy
    learner = plan.refiner.factory(env, seed, policy=policy)
    adversarial = (GAIL if config.imitation == "gail" else AIRL)(learner, demonstrations)
    train_env = gym.make(env.spec.id, **env.spec.kwargs) if env.spec is not None else copy.deepcopy(env)
    try:
        adversarial.learn(train_env, total_steps=config.imitation_steps, progress=False)
    finally:
        train_env.close()
    log_std = getattr(policy, "log_std", None)
    if isinstance(log_std, torch.Tensor) and config.handover_std is not None:
        with torch.no_grad():
            log_std.fill_(math.log(config.handover_std))
    return policy


# -- the entries of the comparison (module level, so the process runner can pickle them) ---------


def scratch_factory(env: gym.Env, seed: int, *, plan: _Plan) -> Any:
    """The refiner from a freshly initialised policy."""
    if plan.policy is not None:
        return plan.refiner.factory(env, seed, policy=plan.policy(env, seed))
    return plan.refiner.factory(env, seed)


def bc_factory(env: gym.Env, seed: int, *, plan: _Plan) -> Any:
    """The imitation step's policy itself (a Policy: drawn flat)."""
    demos = demonstrations_for(env, seed, plan)
    return imitate_policy(fresh_policy(env, seed, plan), demos, env, seed, plan)


def refine_factory(env: gym.Env, seed: int, *, plan: _Plan) -> Any:
    """The refiner started from the clone, anchored to it, with the hand-over settings of ``plan``."""
    demos = demonstrations_for(env, seed, plan)
    policy = imitate_policy(fresh_policy(env, seed, plan), demos, env, seed, plan)
    terms = anchor_terms(policy, plan.config, off_policy=plan.off_policy)
    learner = plan.refiner.factory(env, seed, policy=policy, loss_terms=terms, **plan.handover)
    if plan.off_policy:
        learner.add_transitions(*demos.transitions())
        if "actor_warmup_updates" in plan.handover:
            pretrain_on_demonstrations(learner, plan.config.demo_updates)
    if plan.config.pretrain_critic:
        c = plan.config
        fit_critic_to_demonstrations(
            learner.critic,
            demos,
            discount=float(learner.config.discount),
            rounds=c.critic_rounds,
            epochs=c.critic_epochs,
            seed=seed,
        )
    return learner


def expert_factory(env: gym.Env, seed: int, *, plan: _Plan) -> Any:
    """The expert (a Policy: drawn flat)."""
    return plan.expert.build(env, seed)


# -- checks before any job starts ---------------------------------------------------------------


def _prepare(
    env: gym.Env,
    *,
    expert: ExpertSpec,
    refiner: Refiner,
    policy: Callable[[gym.Env, int], Any] | None,
    config: ImitateRefineConfig,
    seed: int,
    runner: str,
    cache_dir: str,
) -> _Plan:
    """The plan of the run, with everything that cannot work refused here, before any job starts."""
    name = env_name(env)
    if not isinstance(env.observation_space, gym.spaces.Box):
        raise ValueError(f"env_id: the pipeline needs Box observations, {name!r} has {env.observation_space}")
    if policy is not None and not callable(policy):
        raise TypeError(f"policy: expected a factory (env, seed) -> Policy, got {type(policy).__name__}")
    if expert.demonstrations is not None:
        demos = Demonstrations.load(expert.demonstrations)
        try:
            demos.check_fits(env)
        except ValueError as exc:
            raise ValueError(f"expert: {expert.demonstrations.name} does not fit {name}: {exc}") from None
        if config.demo_episodes is not None and config.demo_episodes > demos.num_episodes:
            raise ValueError(
                f"ImitateRefineConfig.demo_episodes: {config.demo_episodes} asked, "
                f"{expert.demonstrations.name} holds {demos.num_episodes} episodes"
            )
    else:
        check_expert_fits(expert.build(env, seed), env)
    plan = _Plan(refiner, expert, config, policy, {}, cache_dir)
    probe = refiner.factory(env, seed)
    if not callable(getattr(probe, "learn", None)):
        raise TypeError(
            f"refiner: {refiner.name!r} built a {type(probe).__name__}; expected a Learner (learn, policy)"
        )
    start = fresh_policy(env, seed, plan)
    off_policy = is_off_policy(probe)
    if not off_policy and not isinstance(start, StochasticPolicy):
        raise ValueError(
            f"refiner: {refiner.name!r} learns on-policy and needs a stochastic policy to start from; the "
            f"clone would be a {type(start).__name__}: use an off-policy refiner ('td3', 'ddpg') or a "
            "stochastic policy"
        )
    if config.imitation != "bc" and (off_policy or not isinstance(start, StochasticPolicy)):
        raise ValueError(
            f"ImitateRefineConfig.imitation: {config.imitation!r} trains the policy with the refiner as "
            f"its generator and needs an on-policy refiner ('ppo', 'a2c', 'trpo'), got {refiner.name!r}"
        )
    has_value_critic = isinstance(getattr(probe, "critic", None), ValueNetwork)
    if config.pretrain_critic is None:
        config = dataclasses.replace(config, pretrain_critic=has_value_critic)
    scratch_factory(env, seed, plan=plan)
    handover: dict[str, Any] = {}
    if refiner.name in REFINE_DEFAULTS and refiner.factory is zoo.ENTRIES.get(refiner.name):
        handover.update(REFINE_DEFAULTS[refiner.name])
    if off_policy and dataclasses.is_dataclass(getattr(probe, "config", None)):
        fields = {f.name for f in dataclasses.fields(probe.config)}
        wanted = {
            "learning_starts": 0,
            "warmup_actions": "policy",
            "actor_warmup_updates": config.actor_warmup_updates + config.demo_updates,
        }
        handover.update({k: v for k, v in wanted.items() if k in fields})
    if config.demo_updates and "actor_warmup_updates" not in handover:
        raise ValueError(
            f"ImitateRefineConfig.demo_updates: updates on the demonstrations before the first step need "
            f"an off-policy refiner with an actor warm-up ('ddpg', 'td3', 'sac'), got {refiner.name!r}"
        )
    if config.pretrain_critic and not has_value_critic:
        raise ValueError(
            f"ImitateRefineConfig.pretrain_critic: {refiner.name!r} has no state-value critic to fit "
            "(an actor-critic such as 'ppo', 'a2c' or 'trpo' has)"
        )
    # The anchored learner is built once here, so its loss terms check their fit now, not in the jobs.
    terms = anchor_terms(start, config, off_policy=off_policy)
    refiner.factory(env, seed, policy=start, loss_terms=terms, **handover)
    plan = dataclasses.replace(plan, config=config, handover=handover, off_policy=off_policy)
    if runner != "serial":
        try:
            pickle.dumps(plan)
        except Exception as exc:
            raise ValueError(
                f"expert, refiner, policy: the {runner!r} runner sends them to other processes and one "
                f"cannot be pickled ({exc}); use module-level classes and functions or runner='serial'"
            ) from None
    return plan


def _clone_cache_path(policy: Any, demonstrations: Demonstrations, seed: int, plan: _Plan) -> Path | None:
    """Where the behaviour clone of ``seed`` is kept for the other job of the seed (BC alone and BC
    then RL fit the same clone; the fit uses its own seeded generator, so the kept weights are
    those a second fit would give): ``clone_seed<seed>_<digest>.pt`` in ``plan.cache_dir``, the
    digest over the BC settings, the policy's class and parameter shapes and the demonstrations'
    arrays. None without a cache folder or for a policy without ``state_dict``."""
    if plan.cache_dir is None or not callable(getattr(policy, "state_dict", None)):
        return None
    import hashlib

    c = plan.config
    digest = hashlib.sha256()
    shapes = [(k, tuple(v.shape)) for k, v in policy.state_dict().items()]
    settings = [c.bc_learning_rate, c.bc_batch_size, c.bc_epochs, c.handover_std, seed, shapes]
    digest.update(
        json.dumps([type(policy).__module__, type(policy).__qualname__, settings], default=repr).encode()
    )
    for array in (demonstrations.observations, demonstrations.actions, demonstrations.episode_lengths):
        digest.update(np.ascontiguousarray(array).tobytes())
    return Path(plan.cache_dir) / f"clone_seed{seed}_{digest.hexdigest()[:10]}.pt"


def _demo_digest(expert: ExpertSpec, config: ImitateRefineConfig) -> str:
    key = json.dumps(
        [expert.label, dict(expert.options), config.demo_episodes, config.demo_noise], default=repr
    )
    import hashlib

    return hashlib.sha256(key.encode()).hexdigest()[:10]


def run_imitate_refine(
    out_dir: str | Path,
    *,
    env_id: str = "InvertedPendulum-v5",
    env_kwargs: Mapping[str, Any] | None = None,
    expert: Any = None,
    expert_options: Mapping[str, Any] | None = None,
    refiner: Any = "ppo",
    policy: Callable[[gym.Env, int], Any] | None = None,
    budget: int | None = None,
    seeds: Sequence[int] = (0, 1, 2),
    runner: str = "process",
    workers: int | None = None,
    eval_every: int | None = None,
    eval_episodes: int | None = None,
    config: ImitateRefineConfig | None = None,
    progress: bool = True,
    checkpoint_every: int | None = None,
    resume: bool = False,
    ray_address: str | None = None,
) -> ImitateRefineResult:
    """Run RL from scratch, BC alone, BC then RL and the expert on every seed of ``env_id``; write
    ``curves.csv``, ``curves.png``, ``summary.json`` (and the demonstrations) into ``out_dir``.

    ``expert``: a planner name (``"lqr"``, ``"mpc"``, ``"mppi"``, ``"cem"``, with ``expert_options``
    for its keywords), a Policy of the task's spaces, or a path to a ``.npz`` of
    :class:`imitation.Demonstrations` (then drawn as a line at their mean return); None: the task's
    default (:data:`pipelines.tasks.TASKS`). ``refiner``: a name of :data:`mbpg.zoo.LOSS_TERM_ENTRIES`
    or a zoo-style factory (:class:`Refiner`); ``policy``: a factory ``(env, seed) -> Policy`` of the
    policy to clone into and learn from scratch with (default: the refiner's own). ``budget``: the
    RL steps per job (None: the task's); evaluation with ``eval_episodes`` deterministic episodes
    (the same starts for every entry of a seed) at the start, every ``eval_every`` steps (default a
    twentieth of the budget) and at the end. ``runner``, ``workers``, ``checkpoint_every``,
    ``resume`` and ``ray_address`` go to :func:`mbpg.compare`. Everything that cannot work (an
    expert of other spaces, an LQR expert on a task with no linearisable model, a deterministic
    clone for an on-policy refiner, an object the runner cannot pickle) raises before any job starts.
    """
    config = ImitateRefineConfig() if config is None else config
    if not isinstance(config, ImitateRefineConfig):
        raise TypeError(f"config: expected ImitateRefineConfig, got {type(config).__name__}")
    settings = task_settings(env_id)
    spec, config = _expert_and_config(settings, expert, expert_options, config)
    budget = settings.refine_budget if budget is None else budget
    eval_episodes = settings.eval_episodes if eval_episodes is None else eval_episodes
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ValueError(f"budget: expected a positive integer, got {budget!r}")
    seeds = check_seeds(seeds)
    refiner_spec = Refiner.parse(refiner)
    out = Path(out_dir)
    env_kwargs = dict(env_kwargs or {})
    plan = _plan_run(env_id, env_kwargs, spec, refiner_spec, policy, config, seeds[0], runner, out)
    config = plan.config  # with the defaults that depend on the refiner filled in
    comparison = compare(
        _entries(plan),
        env_id,
        seeds=seeds,
        budget=budget,
        eval_every=max(1, budget // 20) if eval_every is None else eval_every,
        eval_episodes=eval_episodes,
        env_kwargs=env_kwargs,
        runner=runner,
        workers=workers,
        out_dir=out,
        progress=progress,
        checkpoint_every=checkpoint_every,
        resume=resume,
        ray_address=ray_address,
    )
    expert_returns, demo_steps = _expert_returns_and_demo_steps(comparison, plan)
    figures, claims = summarize(
        comparison, config, expert_returns=expert_returns, demo_steps=demo_steps, budget=budget
    )
    result = ImitateRefineResult(
        env_id=env_id,
        expert=spec.label,
        refiner=refiner_spec.name,
        budget=budget,
        seeds=figures,
        comparison=comparison,
        config=config,
        **claims,
    )
    return dataclasses.replace(result, paths=_write_outputs(result, out, spec, expert_returns))


def _expert_and_config(
    settings: TaskSettings, expert: Any, expert_options: Mapping[str, Any] | None, config: ImitateRefineConfig
) -> tuple[ExpertSpec, ImitateRefineConfig]:
    """The expert (the task's default where None) and the config with the task's ``demo_episodes``
    filled in for an expert that demonstrates (a file brings its own episodes)."""
    if expert is None:
        expert, expert_options = (
            settings.expert,
            settings.expert_options if expert_options is None else expert_options,
        )
    spec = ExpertSpec.parse(expert, options=expert_options)
    if spec.demonstrations is None and config.demo_episodes is None:
        config = dataclasses.replace(config, demo_episodes=settings.demo_episodes)
    return spec, config


def _plan_run(
    env_id: str,
    env_kwargs: dict[str, Any],
    spec: ExpertSpec,
    refiner: Refiner,
    policy: Callable[[gym.Env, int], Any] | None,
    config: ImitateRefineConfig,
    seed: int,
    runner: str,
    out: Path,
) -> _Plan:
    """:func:`_prepare` on a copy of the task made for it (closed after), with the demonstrations
    cached under ``out`` in a folder named by the expert and the demonstration settings."""
    env = make_env(env_id, env_kwargs)
    try:
        return _prepare(
            env,
            expert=spec,
            refiner=refiner,
            policy=policy,
            config=config,
            seed=seed,
            runner=runner,
            cache_dir=str(out / f"demos_{_demo_digest(spec, config)}"),
        )
    finally:
        env.close()


def _entries(plan: _Plan) -> dict[str, Callable[..., Any]]:
    """The comparison's entries: RL from scratch, BC alone, BC then RL and (when it is a policy, not a
    file of demonstrations) the expert."""
    entries = {
        SCRATCH: functools.partial(scratch_factory, plan=plan),
        BC_ALONE: functools.partial(bc_factory, plan=plan),
        BC_RL: functools.partial(refine_factory, plan=plan),
    }
    if plan.expert.demonstrations is None:
        entries[plan.expert.label] = functools.partial(expert_factory, plan=plan)
    return entries


def _expert_returns_and_demo_steps(
    comparison: Comparison, plan: _Plan
) -> tuple[dict[int, float], dict[int, int]]:
    """Per seed, the expert's return (its evaluated curve, or a file's mean episode return) and the
    number of demonstrated steps (0 where the seed's demonstrations are not in the cache)."""
    spec, demo_steps, expert_returns = plan.expert, {}, {}
    for seed in comparison.curves[BC_RL]:
        if spec.demonstrations is not None:  # the same episodes for every seed
            demos = file_demonstrations(spec.demonstrations, plan.config)
            expert_returns[seed] = float(demos.episode_returns().mean())
        else:
            path = Path(plan.cache_dir) / f"demos_seed{seed}.npz"
            demos = Demonstrations.load(path) if path.is_file() else None
            expert_returns[seed] = float(comparison.curves[spec.label][seed].return_mean[0])
        demo_steps[seed] = len(demos) if demos is not None else 0
    return expert_returns, demo_steps


def _write_outputs(
    result: ImitateRefineResult, out: Path, spec: ExpertSpec, expert_returns: Mapping[int, float]
) -> dict[str, Path]:
    """Add the result to ``summary.json`` (written by :func:`mbpg.compare`) and draw ``curves.png``
    (a file expert as a line at its mean return); the paths of the CSV, PNG and JSON."""
    summary_path = out / "summary.json"
    summary = json.loads(summary_path.read_text())
    summary["imitate_refine"] = result.to_dict()
    atomic_write(
        summary_path, lambda fh: fh.write((json.dumps(summary, indent=2, default=str) + "\n").encode())
    )
    hlines = {}
    if spec.demonstrations is not None:
        mean_return = float(np.mean(list(expert_returns.values())))
        hlines[f"{spec.label}: mean return {mean_return:.1f}"] = mean_return
    png = plot_comparison(
        result.comparison,
        out / "curves.png",
        title=f"{result.env_id}: {spec.label} -> BC -> {result.refiner}",
        hlines=hlines,
    )
    return {"csv": out / "curves.csv", "png": png, "summary": summary_path}
