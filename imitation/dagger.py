"""DAgger: dataset aggregation. Ross, Gordon & Bagnell 2011, AISTATS, "A Reduction of Imitation
Learning and Structured Prediction to No-Regret Online Learning", Algorithm 3.1.

    D <- {};  pi_hat_1 <- the policy as given
    for i = 1 .. N:
        pi_i = beta_i pi* + (1 - beta_i) pi_hat_i      (per step: the expert's action w.p. beta_i)
        sample episodes with pi_i; D_i = {(s, pi*(s)) for every visited s}
        D <- D u D_i;  pi_hat_{i+1} <- behaviour cloning on D

Rounds are counted from 0 here (``beta_0 = 1`` makes the first round plain expert demonstrations).
Schedules: ``"exponential"``, ``beta_i = beta0 * beta_decay^i`` (the paper's ``beta_i = p^{i-1}``),
and ``"expert_first"``, ``beta_0 = 1`` then 0 (the paper's simplest choice, Sec. 3). Every visited
state is labelled with ``expert.act(obs, deterministic=True)``, whoever acted there.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import VectorEnv

from imitation.bc import BCConfig, BCMetrics, BehaviorCloning
from imitation.demonstrations import Demonstrations, SpaceSpec, expert_name
from mbpg.interfaces import Policy
from mbpg.learners.base import check_positive, check_unit_interval
from mbpg.rollout import Sampler, evaluate

SCHEDULES = ("exponential", "expert_first")


@dataclass(frozen=True)
class DAggerConfig:
    """Settings of :class:`DAgger`."""

    rounds: int = 5
    """Rounds of roll out, label, aggregate, retrain."""
    episodes_per_round: int = 5
    """Episodes rolled out with the mixture each round."""
    beta_schedule: Literal["exponential", "expert_first"] = "exponential"
    """``"exponential"`` (``beta_i = beta0 * beta_decay^i``) or ``"expert_first"`` (1 then 0)."""
    beta0: float = 1.0
    """``beta`` of round 0 for the exponential schedule, in [0, 1]."""
    beta_decay: float = 0.5
    """Factor per round of the exponential schedule, in [0, 1]."""
    learner_deterministic: bool = True
    """Whether the learner acts with its mode (True) or samples (False) in the rollouts."""
    num_envs: int = 1
    """Parallel environments of the rollouts."""
    eval_episodes: int = 10
    """Episodes of :func:`mbpg.evaluate` (deterministic) after each round."""
    seed: int = 0
    """Seeds the rollouts (round ``i``: ``seed + i * num_envs``), the mixing and the evaluation."""

    def __post_init__(self) -> None:
        check_positive(self, "rounds", "episodes_per_round", "num_envs", "eval_episodes", integer=True)
        if self.beta_schedule not in SCHEDULES:
            raise ValueError(
                f"DAggerConfig.beta_schedule: expected one of {SCHEDULES}, got {self.beta_schedule!r}"
            )
        check_unit_interval(self, "beta0", "beta_decay")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"DAggerConfig.seed: expected an integer, got {self.seed!r}")

    def beta(self, i: int) -> float:
        """``beta_i``: the probability that the expert acts at a step of round ``i``."""
        if self.beta_schedule == "expert_first":
            return 1.0 if i == 0 else 0.0
        return float(self.beta0 * self.beta_decay**i)


@dataclass(frozen=True)
class DAggerRound:
    """One round: ``beta``, transitions labelled this round and so far, the share of steps the
    expert acted, BC's metrics, and the learner's evaluation return (mean, std) after retraining."""

    round: int
    beta: float
    new_labels: int
    total_labels: int
    expert_step_fraction: float
    bc: BCMetrics
    eval_return: float
    eval_return_std: float


@dataclass(frozen=True)
class DAggerResult:
    """``rounds`` in order and the aggregated ``demonstrations`` (every expert label)."""

    rounds: tuple[DAggerRound, ...]
    demonstrations: Demonstrations


class MixturePolicy:
    """Per step, the expert's action with probability ``beta``, else the learner's (numpy generator).

    Acts on a single observation or a batch ``[B, ...]`` (one independent choice per row).
    ``expert_steps`` / ``total_steps`` count the rows the expert / anyone acted on (with several
    environments, rows past an environment's episode quota too).
    """

    def __init__(
        self,
        expert: Policy,
        learner: Policy,
        beta: float,
        rng: np.random.Generator,
        *,
        learner_deterministic: bool,
    ) -> None:
        self.expert, self.learner, self.beta, self.rng = expert, learner, float(beta), rng
        self.learner_deterministic = learner_deterministic
        self.observation_space = learner.observation_space
        self.action_space = learner.action_space
        self.expert_steps = 0
        self.total_steps = 0

    def reset(self) -> None:
        self.expert.reset()
        self.learner.reset()

    def act(self, obs: Any, *, deterministic: bool = False) -> np.ndarray:
        obs = np.asarray(obs)
        single = obs.shape == self.observation_space.shape
        batch = obs[None] if single else obs
        use_expert = self.rng.random(len(batch)) < self.beta
        out: np.ndarray | None = None
        for mask, policy, det in (
            (use_expert, self.expert, True),
            (~use_expert, self.learner, self.learner_deterministic),
        ):
            if mask.any():
                a = np.asarray(policy.act(batch[mask], deterministic=det))
                if out is None:
                    out = np.zeros((len(batch), *a.shape[1:]), dtype=a.dtype)
                out[mask] = a
        self.expert_steps += int(use_expert.sum())
        self.total_steps += len(batch)
        return out[0] if single else out


class DAgger:
    """DAgger from ``expert`` into ``policy`` (trained in place by :class:`BehaviorCloning`) on ``env``.

    ``initial`` demonstrations, if given, start the aggregate (they count as expert labels).
    ``eval_env``, if given, is where the learner is evaluated after each round (default ``env``):
    roll out on a short-horizon copy to spend few labels, evaluate on the full task.
    """

    name = "DAgger"

    def __init__(
        self,
        expert: Policy,
        policy: Any,
        env: Any,
        *,
        config: DAggerConfig | None = None,
        bc_config: BCConfig | None = None,
        initial: Demonstrations | None = None,
        eval_env: Any = None,
    ) -> None:
        self.config = DAggerConfig() if config is None else config
        if not isinstance(self.config, DAggerConfig):
            raise TypeError(f"config: expected DAggerConfig, got {type(self.config).__name__}")
        if not isinstance(expert, Policy):
            raise TypeError(f"expert: expected an mbpg Policy, got {expert!r}")
        self.bc = BehaviorCloning(policy, bc_config)
        self.expert, self.policy, self.env = expert, policy, env
        for what in ("observation_space", "action_space"):
            diff = SpaceSpec.of(getattr(expert, what)).mismatch(SpaceSpec.of(getattr(policy, what)))
            if diff is not None:
                raise ValueError(f"expert and policy: {what} differs (expert vs policy): {diff}")
        if initial is not None:
            initial.check_fits(policy)
        self.initial = initial
        self.eval_env = env if eval_env is None else eval_env

    def _label(self, obs: np.ndarray) -> np.ndarray:
        self.expert.reset()
        labels = np.asarray(self.expert.act(obs, deterministic=True))
        space = self.policy.action_space
        if isinstance(space, spaces.Discrete):
            labels = labels.astype(np.int64) - space.start  # stored as indices from 0, as Batch does
        return labels

    def run(self) -> DAggerResult:
        """All rounds; returns the per-round metrics and the aggregated demonstrations."""
        cfg = self.config
        rng = np.random.default_rng(cfg.seed)
        data = self.initial
        rounds: list[DAggerRound] = []
        name = expert_name(self.expert)
        for i in range(cfg.rounds):
            beta = cfg.beta(i)
            mixture = MixturePolicy(
                self.expert, self.policy, beta, rng, learner_deterministic=cfg.learner_deterministic
            )
            sampler = Sampler(self.env, num_envs=cfg.num_envs, seed=cfg.seed + i * cfg.num_envs)
            try:
                batch = sampler.sample(mixture, episodes=cfg.episodes_per_round, deterministic=True)
            finally:
                if not isinstance(self.env, (gym.Env, VectorEnv)):
                    sampler.close()
            eps = batch.episodes()
            obs = eps.obs[eps.mask]
            new = Demonstrations(
                observations=obs,
                actions=self._label(obs),
                rewards=eps.rewards[eps.mask],  # the mixture's rewards: these episodes are not the expert's
                episode_lengths=eps.lengths,
                terminated=eps.terminated,
                observation_space=SpaceSpec.of(sampler.observation_space, name="env.observation_space"),
                action_space=SpaceSpec.of(sampler.action_space, name="env.action_space"),
                name=name,
            )
            data = new if data is None else data.merge(new)
            bc_metrics = self.bc.fit(data)
            ev = evaluate(self.policy, self.eval_env, episodes=cfg.eval_episodes, seed=cfg.seed + 10_000)
            rounds.append(
                DAggerRound(
                    round=i,
                    beta=beta,
                    new_labels=len(new),
                    total_labels=len(data),
                    expert_step_fraction=mixture.expert_steps / max(mixture.total_steps, 1),
                    bc=bc_metrics,
                    eval_return=ev.mean,
                    eval_return_std=ev.std,
                )
            )
        return DAggerResult(rounds=tuple(rounds), demonstrations=data)
