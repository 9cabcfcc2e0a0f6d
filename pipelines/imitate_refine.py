"""Imitate, then refine: an expert demonstrates, behaviour cloning starts a policy, RL improves it.

The AlphaGo recipe (a policy network by behaviour cloning, then policy-gradient self-improvement;
Silver et al. 2016, Nature 529) on any gymnasium task with Box observations:

1. an expert gives ``demo_episodes`` demonstrations per seed (:func:`imitation.collect_demonstrations`):
   a planner by name (:func:`pipelines.experts.make_expert`: LQR, casadi MPC, or sampling MPC on the
   simulator), the user's own :class:`mbpg.Policy`, or a ``.npz`` file of
   :class:`imitation.Demonstrations`;
2. :class:`imitation.BehaviourCloning` fits the refiner's own policy to them (a stochastic policy's
   mean only; its ``sigma`` at the hand-over is a setting, ``handover_std``);
3. the refiner (any learner of :data:`mbpg.zoo.LOSS_TERM_ENTRIES`, or a factory of the user's) starts
   from the clone and learns on the real environment, held near it at first by a decaying anchor
   added to its loss through the learners' loss-term hook: ``KL(clone || policy)``
   (:class:`mbpg.learners.KLAnchor`) for a stochastic policy, the squared distance to the clone's
   action scaled by ``mean |Q|`` (:class:`mbpg.learners.SquaredDistanceAnchor`, the scale of
   TD3+BC, Fujimoto & Gu 2021) for a deterministic one. An off-policy refiner (one with
   ``add_transitions``) also gets the demonstrations in its replay buffer and, where its config has
   the fields, acts with the clone from the first step and warms its critic up before the actor
   moves (DDPG from demonstrations, Vecerik et al. 2017, without prioritised replay).

Demonstrations are collected with Gaussian noise on the executed actions (:class:`NoisyExpert`,
DART: Laskey et al. 2017), so they visit the states a slightly wrong clone reaches.

:func:`run_imitate_refine` draws, on one figure: RL from scratch, BC alone (flat), BC then RL, and
the expert (flat); and reports per seed the steps each RL arm needs to reach the expert's return and
RL from scratch's final return, and the final returns against the expert's and BC's.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import json
import math
import pickle
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from imitation import BCConfig, BehaviourCloning, Demonstrations, collect_demonstrations
from mbpg import zoo
from mbpg.checkpoint import atomic_write
from mbpg.experiment import Comparison, compare
from mbpg.interfaces import DeterministicPolicy, StochasticPolicy
from mbpg.learners import KLAnchor, SquaredDistanceAnchor
from mbpg.learners.critics import ValueNetwork
from mbpg.plotting import plot_comparison
from pipelines.experts import ExpertSpec, check_expert_fits, env_name, make_env, make_expert
from pipelines.tasks import check_seeds, task_settings

#: The entries of the comparison, in plotting order.
SCRATCH, BC_ALONE, BC_RL = "RL from scratch", "BC alone", "BC then RL"

__all__ = [
    "BC_ALONE",
    "BC_RL",
    "SCRATCH",
    "ImitateRefineConfig",
    "ImitateRefineResult",
    "NoisyExpert",
    "Refiner",
    "SeedFigures",
    "clone_policy",
    "demonstration_returns",
    "fit_critic_to_demonstrations",
    "make_expert",
    "run_imitate_refine",
    "summarise",
]


class NoisyExpert:
    """``expert``'s action plus Gaussian noise ``noise_std`` (a fraction of the action half-range)
    when asked for a non-deterministic action, the mode otherwise.

    Demonstrations collected with ``deterministic=False`` then visit the states around the expert's
    path that a slightly wrong clone will reach, and every label is the expert's action plus
    zero-mean noise, so the regression's target is still the expert's action (Laskey et al. 2017,
    DART, CoRL). Without it an LQR that holds the pole upright shows only states within about 0.01
    of the rest, and the cloned gain is ill-determined (clones of 2 such episodes fell on 3 of 4 seeds).
    """

    def __init__(self, expert: Any, noise_std: float, *, seed: int) -> None:
        if not (math.isfinite(noise_std) and noise_std >= 0):
            raise ValueError(f"noise_std: expected a value >= 0, got {noise_std!r}")
        self.expert = expert
        self.noise_std = float(noise_std)
        self.observation_space = expert.observation_space
        self.action_space = expert.action_space
        self.name = getattr(expert, "name", type(expert).__name__)
        low = np.asarray(self.action_space.low, dtype=np.float64)
        high = np.asarray(self.action_space.high, dtype=np.float64)
        self._scale = self.noise_std * (high - low) / 2
        self._rng = np.random.default_rng(seed)

    def act(self, obs: Any, *, deterministic: bool = False) -> np.ndarray:
        action = np.asarray(self.expert.act(obs, deterministic=True))
        if deterministic or self.noise_std == 0:
            return action
        noisy = action + self._scale * self._rng.standard_normal(action.shape)
        return noisy.astype(action.dtype)

    def reset(self) -> None:
        self.expert.reset()


@dataclass(frozen=True)
class ImitateRefineConfig:
    """Settings of the hand-over from the expert to the refiner. None fields take the task's
    setting (:data:`pipelines.tasks.TASKS`) or the anchor kind's default."""

    demo_episodes: int | None = None
    """Expert episodes demonstrated per seed (None: the task's; for a file: all of its episodes)."""
    demo_noise: float = 0.1
    """Gaussian noise on the executed (and recorded) expert actions, a fraction of the action
    half-range (:class:`NoisyExpert`); 0 demonstrates the expert as it is."""
    bc_epochs: int = 200
    """At most this many BC epochs (early stopping on a 10% validation split)."""
    bc_learning_rate: float = 1e-3
    """Adam step size of behaviour cloning."""
    bc_batch_size: int = 256
    """BC minibatch size."""
    handover_std: float | None = None
    """A Gaussian clone's ``sigma`` when RL takes over; None: the refiner's own initial ``sigma``."""
    anchor_coef: float | None = None
    """Weight of the anchor towards the clone (0: none). None: 1.0 for the KL anchor of a stochastic
    policy, 0.4 (TD3+BC's ``1 / alpha``) for the squared-distance anchor of a deterministic one."""
    anchor_decay: float | None = None
    """Factor on the anchor's weight after every update (1: constant). None: 0.9 per update for the
    KL anchor (an on-policy update is thousands of steps), 0.9998 per actor step for the squared
    distance (it halves in about 3,500 actor steps)."""
    pretrain_critic: bool = False
    """Fit an actor-critic refiner's state-value critic on the demonstrations' returns first
    (:func:`fit_critic_to_demonstrations`), so the first advantages do not come from a random V(s)."""
    critic_rounds: int = 3
    """Rounds of :func:`fit_critic_to_demonstrations` (each re-bootstraps the truncated ends)."""
    critic_epochs: int = 50
    """Epochs per round of critic fitting."""
    actor_warmup_updates: int = 1000
    """Off-policy refiners whose config has the field: critic steps before the clone's actor moves."""
    tolerance: float = 0.05
    """A return counts as reached within ``tolerance * |return|``."""
    max_drop: float = 0.10
    """The no-collapse claim: after the hand-over the return stays above ``BC - max_drop * |BC|``."""
    margin: float = 0.10
    """The refinement claim: BC then RL ends at least ``margin * |x|`` above the expert and BC."""

    def __post_init__(self) -> None:
        for name in ("bc_epochs", "bc_batch_size", "critic_rounds", "critic_epochs"):
            _check_int(name, getattr(self, name), low=1)
        if self.demo_episodes is not None:
            _check_int("demo_episodes", self.demo_episodes, low=1)
        _check_int("actor_warmup_updates", self.actor_warmup_updates, low=0)
        _check_number("bc_learning_rate", self.bc_learning_rate, low=0.0, strict=True)
        _check_number("demo_noise", self.demo_noise, low=0.0)
        if self.handover_std is not None:
            _check_number("handover_std", self.handover_std, low=0.0, strict=True)
        if self.anchor_coef is not None:
            _check_number("anchor_coef", self.anchor_coef, low=0.0)
        if self.anchor_decay is not None:
            _check_number("anchor_decay", self.anchor_decay, low=0.0, high=1.0)
        for name in ("tolerance", "max_drop", "margin"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and 0.0 <= value < 1.0):
                raise ValueError(f"ImitateRefineConfig.{name}: expected a value in [0, 1), got {value!r}")


def _check_int(name: str, value: Any, *, low: int) -> None:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"ImitateRefineConfig.{name}: expected an integer >= {low}, got {value!r}")


def _check_number(name: str, value: Any, *, low: float, high: float = math.inf, strict: bool = False) -> None:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    ok = ok and (value > low if strict else value >= low) and value <= high
    if not ok:
        bound = f"> {low:g}" if strict else f">= {low:g}"
        bound += f" and <= {high:g}" if math.isfinite(high) else ""
        raise ValueError(f"ImitateRefineConfig.{name}: expected a number {bound}, got {value!r}")


# -- the refiner and the plan of a run ----------------------------------------------------------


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


def anchor_terms(policy: Any, config: ImitateRefineConfig) -> tuple[Any, ...]:
    """The decaying anchor towards ``policy`` (the clone, frozen by the term): KL for a stochastic
    policy, the ``mean |Q|``-scaled squared distance for a deterministic one; none at weight 0."""
    if isinstance(policy, StochasticPolicy):
        coef = 1.0 if config.anchor_coef is None else config.anchor_coef
        decay = 0.9 if config.anchor_decay is None else config.anchor_decay
        return (KLAnchor(policy, coef=coef, decay=decay),) if coef > 0 else ()
    if isinstance(policy, DeterministicPolicy):
        coef = 0.4 if config.anchor_coef is None else config.anchor_coef
        decay = 0.9998 if config.anchor_decay is None else config.anchor_decay
        return (SquaredDistanceAnchor(policy, coef=coef, decay=decay),) if coef > 0 else ()
    raise TypeError(
        "policy: the clone must be an mbpg StochasticPolicy or DeterministicPolicy, got "
        f"{type(policy).__name__}"
    )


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
    bc = BehaviourCloning(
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


# -- the entries of the comparison (module level, so the process runner can pickle them) ---------


def scratch_factory(env: gym.Env, seed: int, *, plan: _Plan) -> Any:
    """The refiner from a freshly initialised policy."""
    if plan.policy is not None:
        return plan.refiner.factory(env, seed, policy=plan.policy(env, seed))
    return plan.refiner.factory(env, seed)


def bc_factory(env: gym.Env, seed: int, *, plan: _Plan) -> Any:
    """The cloned policy itself (a Policy: drawn flat)."""
    demos = demonstrations_for(env, seed, plan)
    return clone_policy(fresh_policy(env, seed, plan), demos, plan.config, seed=seed)


def refine_factory(env: gym.Env, seed: int, *, plan: _Plan) -> Any:
    """The refiner started from the clone, anchored to it, with the hand-over settings of ``plan``."""
    demos = demonstrations_for(env, seed, plan)
    policy = clone_policy(fresh_policy(env, seed, plan), demos, plan.config, seed=seed)
    terms = anchor_terms(policy, plan.config)
    learner = plan.refiner.factory(env, seed, policy=policy, loss_terms=terms, **plan.handover)
    if callable(getattr(learner, "add_transitions", None)):
        learner.add_transitions(*demos.transitions())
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


def demonstration_returns(
    demonstrations: Demonstrations, *, discount: float, bootstrap: np.ndarray | None = None
) -> np.ndarray:
    """Discounted returns-to-go of every transition: ``[M]``.

    ``G_t = r_t + discount G_{t+1}`` backwards through each episode, from 0 after a terminal state
    and from ``bootstrap[e]`` (``[E]``; zeros when None) after the last step of a truncated
    episode ``e``: a time limit is not a terminal state (Pardo et al. 2018).
    """
    if not 0.0 < discount <= 1.0:
        raise ValueError(f"discount: expected a value in (0, 1], got {discount!r}")
    E = demonstrations.num_episodes
    bootstrap = np.zeros(E) if bootstrap is None else np.asarray(bootstrap, dtype=np.float64)
    if bootstrap.shape != (E,):
        raise ValueError(f"bootstrap: expected shape ({E},), one value per episode, got {bootstrap.shape}")
    rewards = demonstrations.rewards
    starts, lengths = demonstrations.episode_starts, demonstrations.episode_lengths
    targets = np.zeros(len(demonstrations))
    for e in range(E):
        g = 0.0 if demonstrations.terminated[e] else float(bootstrap[e])
        for t in range(starts[e] + lengths[e] - 1, starts[e] - 1, -1):
            g = rewards[t] + discount * g
            targets[t] = g
    return targets


def fit_critic_to_demonstrations(
    critic: ValueNetwork,
    demonstrations: Demonstrations,
    *,
    discount: float,
    rounds: int = 3,
    epochs: int = 50,
    learning_rate: float = 1e-3,
    batch_size: int = 256,
    seed: int = 0,
) -> dict[str, float]:
    """Regress ``critic`` (in place) on the demonstrations' discounted returns-to-go.

    The targets are :func:`demonstration_returns`; a truncated episode bootstraps from the
    critic's value of its last observation (the demonstrations keep no final observation, so the
    last one stands in for it), which is why there are ``rounds``: each recomputes the targets
    with the critic fitted so far, then runs ``epochs`` of minibatch Adam on the squared error.
    Returns the final ``mse``, the targets' ``target_mean`` and the ``explained_variance``.
    """
    if not isinstance(demonstrations, Demonstrations):
        raise TypeError(f"demonstrations: expected Demonstrations, got {type(demonstrations).__name__}")
    for name, value in (("rounds", rounds), ("epochs", epochs), ("batch_size", batch_size)):
        if isinstance(value, bool) or not isinstance(value, int) or value < 1:
            raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    dtype = next(critic.parameters()).dtype
    obs = torch.as_tensor(demonstrations.observations, dtype=dtype)
    last = torch.as_tensor(demonstrations.episode_starts + demonstrations.episode_lengths - 1)
    gen = torch.Generator().manual_seed(int(seed))
    optimizer = torch.optim.Adam(critic.parameters(), lr=learning_rate)
    M = len(demonstrations)
    for _ in range(rounds):
        with torch.no_grad():
            v_last = critic(obs[last]).double().numpy()
        targets = demonstration_returns(demonstrations, discount=discount, bootstrap=v_last)
        y = torch.as_tensor(targets, dtype=dtype)
        with torch.no_grad():
            # Returns of hundreds are far from a freshly initialised output (about 0): shift the
            # output bias by the mean error first, so Adam's small steps fit the shape, not the level.
            out_layer = [m for m in critic.net.modules() if isinstance(m, torch.nn.Linear)][-1]
            out_layer.bias += (y - critic(obs)).mean()
        for _ in range(epochs):
            perm = torch.randperm(M, generator=gen)
            for i in range(0, M, batch_size):
                idx = perm[i : i + batch_size]
                loss = ((critic(obs[idx]) - y[idx]) ** 2).mean()
                optimizer.zero_grad()
                loss.backward()
                optimizer.step()
    with torch.no_grad():
        pred = critic(obs).double().numpy()
    mse = float(np.mean((pred - targets) ** 2))
    return {
        "mse": mse,
        "target_mean": float(targets.mean()),
        "explained_variance": 1.0 - mse / (float(np.var(targets)) + 1e-12),
    }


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
    off_policy = callable(getattr(probe, "add_transitions", None))
    if not off_policy and not isinstance(start, StochasticPolicy):
        raise ValueError(
            f"refiner: {refiner.name!r} learns on-policy and needs a stochastic policy to start from; the "
            f"clone would be a {type(start).__name__}: use an off-policy refiner ('td3', 'ddpg') or a "
            "stochastic policy"
        )
    scratch_factory(env, seed, plan=plan)
    handover: dict[str, Any] = {}
    if off_policy and dataclasses.is_dataclass(getattr(probe, "config", None)):
        fields = {f.name for f in dataclasses.fields(probe.config)}
        wanted = {
            "learning_starts": 0,
            "warmup_actions": "policy",
            "actor_warmup_updates": config.actor_warmup_updates,
        }
        handover = {k: v for k, v in wanted.items() if k in fields}
    if config.pretrain_critic and not isinstance(getattr(probe, "critic", None), ValueNetwork):
        raise ValueError(
            f"ImitateRefineConfig.pretrain_critic: {refiner.name!r} has no state-value critic to fit "
            "(an actor-critic such as 'ppo', 'a2c' or 'trpo' has)"
        )
    # The anchored learner is built once here, so its loss terms check their fit now, not in the jobs.
    refiner.factory(env, seed, policy=start, loss_terms=anchor_terms(start, config), **handover)
    plan = dataclasses.replace(plan, handover=handover)
    if runner != "serial":
        try:
            pickle.dumps(plan)
        except Exception as exc:
            raise ValueError(
                f"expert, refiner, policy: the {runner!r} runner sends them to other processes and one "
                f"cannot be pickled ({exc}); use module-level classes and functions or runner='serial'"
            ) from None
    return plan


def _demo_digest(expert: ExpertSpec, config: ImitateRefineConfig) -> str:
    key = json.dumps(
        [expert.label, dict(expert.options), config.demo_episodes, config.demo_noise], default=repr
    )
    import hashlib

    return hashlib.sha256(key.encode()).hexdigest()[:10]


# -- the figures --------------------------------------------------------------------------------


@dataclass(frozen=True)
class SeedFigures:
    """One seed's figures. ``steps_*`` are a learner's environment steps (None: not within the
    budget; BC then RL's exclude the ``demo_steps`` of the demonstrations): ``steps_scratch`` and
    ``steps_refined`` to the expert's return (``threshold``), ``steps_refined_to_scratch_final`` to
    RL from scratch's final return (``scratch_target``). ``gain_over_expert`` and ``gain_over_bc``:
    BC then RL's final return over theirs, as ``(final - x) / |x|``; ``min_ratio``: the lowest
    evaluation after the hand-over over BC's, as ``(min - bc) / |bc|`` (-0.1: 10% below)."""

    seed: int
    expert_return: float
    bc_return: float
    scratch_final: float
    refined_final: float
    threshold: float
    steps_scratch: int | None
    steps_refined: int | None
    scratch_target: float
    steps_refined_to_scratch_final: int | None
    gain_over_expert: float
    gain_over_bc: float
    demo_steps: int
    min_after_handover: float
    min_ratio: float


@dataclass(frozen=True)
class ImitateRefineResult:
    """What :func:`run_imitate_refine` measured; ``paths`` of the CSV, PNG and JSON it wrote.

    Claims over every seed: ``faster``: BC then RL reached the expert's return in fewer steps than RL
    from scratch (a seed where scratch never reaches it counts if BC then RL does); ``no_collapse``:
    after the hand-over the return stayed within ``max_drop`` of BC's; ``beats_expert``: BC then RL
    ended at least ``margin`` above both the expert and BC alone; ``third_of_steps``: BC then RL
    reached RL from scratch's final return within a third of the budget.
    """

    env_id: str
    expert: str
    refiner: str
    budget: int
    seeds: tuple[SeedFigures, ...]
    faster: bool
    no_collapse: bool
    beats_expert: bool
    third_of_steps: bool
    comparison: Comparison = field(repr=False)
    paths: dict[str, Path] = field(default_factory=dict)
    config: ImitateRefineConfig = field(default_factory=ImitateRefineConfig)

    def to_dict(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "expert": self.expert,
            "refiner": self.refiner,
            "budget": self.budget,
            "faster": self.faster,
            "no_collapse": self.no_collapse,
            "beats_expert": self.beats_expert,
            "third_of_steps": self.third_of_steps,
            "seeds": [dataclasses.asdict(s) for s in self.seeds],
            "config": dataclasses.asdict(self.config),
        }

    def table(self) -> str:
        """A plain-text table, one row per seed, and the claims."""

        def fmt(steps: int | None) -> str:
            return "never" if steps is None else f"{steps:,}"

        head = (
            f"{'seed':>4} {'expert':>8} {'BC':>8} {'scratch':>8} {'BC+RL':>8} {'vs expert':>9} "
            f"{'to expert: scratch':>18} {'BC+RL':>7} {'BC+RL to scratch final':>22} {'min/BC-1':>9}"
        )
        rows = [
            f"{s.seed:>4} {s.expert_return:>8.1f} {s.bc_return:>8.1f} {s.scratch_final:>8.1f} "
            f"{s.refined_final:>8.1f} {s.gain_over_expert:>+9.1%} {fmt(s.steps_scratch):>18} "
            f"{fmt(s.steps_refined):>7} {fmt(s.steps_refined_to_scratch_final):>22} {s.min_ratio:>+9.1%}"
            for s in self.seeds
        ]
        tail = (
            f"every seed: faster to the expert's return {self.faster}; no collapse {self.no_collapse}; "
            f"ends {self.config.margin:.0%} above expert and BC {self.beats_expert}; "
            f"scratch's final within a third of the budget {self.third_of_steps}"
        )
        return "\n".join([head, *rows, tail])


def _reach(value: float, tolerance: float) -> float:
    return value - tolerance * abs(value)


def _gain(final: float, reference: float) -> float:
    return (final - reference) / max(abs(reference), 1e-12)


def summarise(
    comparison: Comparison,
    config: ImitateRefineConfig,
    *,
    expert_returns: Mapping[int, float],
    demo_steps: Mapping[int, int],
    budget: int,
) -> tuple[tuple[SeedFigures, ...], dict[str, bool]]:
    """Per-seed figures from a comparison with the three RL/BC entries and the expert's return per
    seed; and the four claims over seeds (see :class:`ImitateRefineResult`)."""
    figures = []
    for seed, refined in comparison.curves[BC_RL].items():
        expert_return = float(expert_returns[seed])
        bc_return = float(comparison.curves[BC_ALONE][seed].return_mean[0])
        scratch = comparison.curves[SCRATCH][seed]
        threshold = _reach(expert_return, config.tolerance)
        scratch_final, refined_final = float(scratch.return_mean[-1]), float(refined.return_mean[-1])
        low = float(refined.return_mean.min())
        figures.append(
            SeedFigures(
                seed=seed,
                expert_return=expert_return,
                bc_return=bc_return,
                scratch_final=scratch_final,
                refined_final=refined_final,
                threshold=threshold,
                steps_scratch=scratch.steps_to(threshold),
                steps_refined=refined.steps_to(threshold),
                scratch_target=_reach(scratch_final, config.tolerance),
                steps_refined_to_scratch_final=refined.steps_to(_reach(scratch_final, config.tolerance)),
                gain_over_expert=_gain(refined_final, expert_return),
                gain_over_bc=_gain(refined_final, bc_return),
                demo_steps=int(demo_steps.get(seed, 0)),
                min_after_handover=low,
                min_ratio=_gain(low, bc_return),
            )
        )
    claims = {
        "faster": all(
            f.steps_refined is not None and (f.steps_scratch is None or f.steps_refined < f.steps_scratch)
            for f in figures
        ),
        "no_collapse": all(f.min_ratio >= -config.max_drop for f in figures),
        "beats_expert": all(
            f.gain_over_expert >= config.margin and f.gain_over_bc >= config.margin for f in figures
        ),
        "third_of_steps": all(
            f.steps_refined_to_scratch_final is not None and f.steps_refined_to_scratch_final <= budget / 3
            for f in figures
        ),
    }
    return tuple(figures), claims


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
    if expert is None:
        expert, expert_options = (
            settings.expert,
            settings.expert_options if expert_options is None else expert_options,
        )
    spec = ExpertSpec.parse(expert, options=expert_options)
    budget = settings.refine_budget if budget is None else budget
    eval_episodes = settings.eval_episodes if eval_episodes is None else eval_episodes
    if isinstance(budget, bool) or not isinstance(budget, int) or budget < 1:
        raise ValueError(f"budget: expected a positive integer, got {budget!r}")
    seeds = check_seeds(seeds)
    if spec.demonstrations is None and config.demo_episodes is None:
        config = dataclasses.replace(config, demo_episodes=settings.demo_episodes)
    refiner_spec = Refiner.parse(refiner)
    out = Path(out_dir)
    env_kwargs = dict(env_kwargs or {})
    env = make_env(env_id, env_kwargs)
    try:
        plan = _prepare(
            env,
            expert=spec,
            refiner=refiner_spec,
            policy=policy,
            config=config,
            seed=seeds[0],
            runner=runner,
            cache_dir=str(out / f"demos_{_demo_digest(spec, config)}"),
        )
    finally:
        env.close()
    entries = {
        SCRATCH: functools.partial(scratch_factory, plan=plan),
        BC_ALONE: functools.partial(bc_factory, plan=plan),
        BC_RL: functools.partial(refine_factory, plan=plan),
    }
    if spec.demonstrations is None:
        entries[spec.label] = functools.partial(expert_factory, plan=plan)
    comparison = compare(
        entries,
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
    demo_steps, expert_returns = {}, {}
    for seed in comparison.curves[BC_RL]:
        if spec.demonstrations is not None:  # the same episodes for every seed
            demos = file_demonstrations(spec.demonstrations, config)
            expert_returns[seed] = float(demos.episode_returns().mean())
        else:
            path = Path(plan.cache_dir) / f"demos_seed{seed}.npz"
            demos = Demonstrations.load(path) if path.is_file() else None
            expert_returns[seed] = float(comparison.curves[spec.label][seed].return_mean[0])
        demo_steps[seed] = len(demos) if demos is not None else 0
    figures, claims = summarise(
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
    summary_path = out / "summary.json"
    summary = json.loads(summary_path.read_text())
    summary["imitate_refine"] = result.to_dict()
    atomic_write(
        summary_path, lambda fh: fh.write((json.dumps(summary, indent=2, default=str) + "\n").encode())
    )
    hlines = {}
    if spec.demonstrations is not None:
        hlines[f"{spec.label}: mean return {np.mean(list(expert_returns.values())):.1f}"] = float(
            np.mean(list(expert_returns.values()))
        )
    png = plot_comparison(
        comparison,
        out / "curves.png",
        title=f"{env_id}: {spec.label} -> BC -> {refiner_spec.name}",
        hlines=hlines,
    )
    paths = {"csv": out / "curves.csv", "png": png, "summary": summary_path}
    return dataclasses.replace(result, paths=paths)
