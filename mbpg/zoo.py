"""Named entries for comparisons: ``factory(env, seed) -> Learner | Policy`` with sensible defaults.

The command line (``mbpg compare --entries ...``) and the demos pick entries from :data:`ENTRIES` by
name. Every factory is a module-level function, so the process runner can pickle it.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces


class RandomPolicy:
    """Uniformly random actions from the action space, drawn from its own seeded generator."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space, *, seed: int) -> None:
        self.observation_space = observation_space
        self.action_space = action_space
        self._seed = seed
        self.reset()

    def reset(self) -> None:
        self.action_space.seed(self._seed)

    def act(self, obs: Any, *, deterministic: bool = False) -> np.ndarray:
        obs = np.asarray(obs)
        single = obs.shape == self.observation_space.shape
        n = 1 if single else obs.shape[0]
        space = self.action_space
        if isinstance(space, spaces.Box) and not np.all(np.isfinite(space.low) & np.isfinite(space.high)):
            raise ValueError(f"action_space: a random policy needs finite bounds, got {space}")
        acts = np.stack([np.asarray(space.sample()) for _ in range(n)])
        return acts[0] if single else acts


def random_policy(env: gym.Env, seed: int) -> RandomPolicy:
    return RandomPolicy(env.observation_space, env.action_space, seed=seed)


def lqr_optimal(env: gym.Env, seed: int) -> Any:
    """The Riccati-optimal state feedback of a linear-quadratic environment (a fixed policy)."""
    from mbpg.policies import LinearFeedbackPolicy

    base = env.unwrapped
    if not hasattr(base, "riccati"):
        raise TypeError(f"lqr_optimal: needs a linear-quadratic environment with riccati(), got {base!r}")
    K, _ = base.riccati()
    return LinearFeedbackPolicy(env.observation_space, env.action_space, feedback_gain=K)


def _linear_stochastic(env: gym.Env) -> Any:
    """Linear-Gaussian for Box actions, softmax over linear features for Discrete ones."""
    from mbpg.policies import LinearGaussianPolicy, SoftmaxPolicy

    if isinstance(env.action_space, spaces.Discrete):
        return SoftmaxPolicy(env.observation_space, env.action_space)
    return LinearGaussianPolicy(env.observation_space, env.action_space, std=1.0)


def _linear_deterministic(env: gym.Env) -> Any:
    """u = -Kx for Box actions, a linear threshold for two discrete actions."""
    from mbpg.policies import LinearFeedbackPolicy, LinearThresholdPolicy

    if isinstance(env.action_space, spaces.Discrete):
        return LinearThresholdPolicy(env.observation_space, env.action_space)
    return LinearFeedbackPolicy(env.observation_space, env.action_space, clip=True)


def _mlp_stochastic(env: gym.Env) -> Any:
    """The 64-64 tanh MLP policies of Stable-Baselines3's defaults."""
    from mbpg.policies import CategoricalMLPPolicy, GaussianMLPPolicy

    if isinstance(env.action_space, spaces.Discrete):
        return CategoricalMLPPolicy(env.observation_space, env.action_space)
    return GaussianMLPPolicy(env.observation_space, env.action_space)


def _discount(env: gym.Env) -> float:
    return float(getattr(env.unwrapped, "discount", 0.99))


def gpomdp(env: gym.Env, seed: int) -> Any:
    """GPOMDP with the optimal baseline and Adam on a linear policy."""
    from mbpg.learners import GPOMDP, LikelihoodRatioConfig

    cfg = LikelihoodRatioConfig(learning_rate=0.05, optimizer="adam", discount=_discount(env), seed=seed)
    return GPOMDP(_linear_stochastic(env), cfg)


def reinforce(env: gym.Env, seed: int) -> Any:
    """REINFORCE with the optimal baseline and Adam on a linear policy."""
    from mbpg.learners import LikelihoodRatioConfig, Reinforce

    cfg = LikelihoodRatioConfig(learning_rate=0.05, optimizer="adam", discount=_discount(env), seed=seed)
    return Reinforce(_linear_stochastic(env), cfg)


def importance_sampled(env: gym.Env, seed: int) -> Any:
    """Importance-sampled GPOMDP reusing past batches (the CartPole benchmark's tuned settings)."""
    from mbpg.learners import ImportanceSampledPG, ImportanceSampledPGConfig

    cfg = ImportanceSampledPGConfig(
        learning_rate=0.4, optimizer="adam", steps_per_batch=3, discount=_discount(env), seed=seed
    )
    return ImportanceSampledPG(_linear_stochastic(env), cfg)


def natural_pg(env: gym.Env, seed: int) -> Any:
    """The natural policy gradient with a KL-bounded step on a linear policy."""
    from mbpg.learners import NaturalPG, NaturalPGConfig

    return NaturalPG(_linear_stochastic(env), NaturalPGConfig(discount=_discount(env), seed=seed))


def enac(env: gym.Env, seed: int) -> Any:
    """Episodic natural actor-critic on a linear policy."""
    from mbpg.learners import ENAC, ENACConfig

    return ENAC(_linear_stochastic(env), ENACConfig(discount=_discount(env), seed=seed))


def nac(env: gym.Env, seed: int) -> Any:
    """Step-based natural actor-critic (LSTD-Q(lambda) compatible critic) on a linear policy."""
    from mbpg.learners import NAC, NACConfig

    return NAC(_linear_stochastic(env), NACConfig(discount=_discount(env), learning_rate=0.05, seed=seed))


def finite_difference(env: gym.Env, seed: int) -> Any:
    from mbpg.learners import FiniteDifference, FiniteDifferenceConfig

    return FiniteDifference(_linear_deterministic(env), FiniteDifferenceConfig(seed=seed))


def kohl_stone(env: gym.Env, seed: int) -> Any:
    from mbpg.learners import KohlStone, KohlStoneConfig

    return KohlStone(_linear_deterministic(env), KohlStoneConfig(seed=seed))


def pgpe(env: gym.Env, seed: int) -> Any:
    from mbpg.learners import PGPE, PGPEConfig

    return PGPE(_linear_deterministic(env), PGPEConfig(seed=seed))


def nes(env: gym.Env, seed: int) -> Any:
    from mbpg.learners import NES, NESConfig

    return NES(_linear_deterministic(env), NESConfig(seed=seed))


def separable_nes(env: gym.Env, seed: int) -> Any:
    from mbpg.learners import NESConfig, SeparableNES

    return SeparableNES(_linear_deterministic(env), NESConfig(seed=seed))


def qac(env: gym.Env, seed: int) -> Any:
    """Action-value actor-critic with a linear compatible critic on a linear policy."""
    from mbpg.learners import QAC, QACConfig

    # Small steps: with linear critic features [s, 1] the config's defaults diverged on the LQ problem.
    cfg = QACConfig(actor_learning_rate=3e-4, critic_learning_rate=3e-3, discount=_discount(env), seed=seed)
    return QAC(_linear_stochastic(env), cfg)


def td_actor_critic(env: gym.Env, seed: int) -> Any:
    """TD(lambda) actor-critic with eligibility traces on a linear policy."""
    from mbpg.learners import TDActorCritic, TDActorCriticConfig

    cfg = TDActorCriticConfig(
        actor_learning_rate=1e-3, critic_learning_rate=1e-2, discount=_discount(env), seed=seed
    )
    return TDActorCritic(_linear_stochastic(env), cfg)


def copdac_q(env: gym.Env, seed: int) -> Any:
    """Compatible off-policy deterministic actor-critic on u = -Kx (Box actions)."""
    from mbpg.learners import COPDACQ, COPDACQConfig
    from mbpg.policies import LinearFeedbackPolicy

    policy = LinearFeedbackPolicy(env.observation_space, env.action_space, clip=True)
    return COPDACQ(policy, COPDACQConfig(discount=_discount(env), seed=seed))


def ppo(env: gym.Env, seed: int) -> Any:
    """PPO with Stable-Baselines3's defaults on a 64-64 MLP policy."""
    from mbpg.learners import PPO, PPOConfig

    return PPO(_mlp_stochastic(env), PPOConfig(seed=seed))


def a2c(env: gym.Env, seed: int) -> Any:
    from mbpg.learners import A2C, A2CConfig

    return A2C(_mlp_stochastic(env), A2CConfig(seed=seed))


def trpo(env: gym.Env, seed: int) -> Any:
    from mbpg.learners import TRPO, TRPOConfig

    return TRPO(_mlp_stochastic(env), TRPOConfig(seed=seed))


def _deterministic_mlp(env: gym.Env) -> Any:
    from mbpg.policies import DeterministicMLPPolicy

    return DeterministicMLPPolicy(env.observation_space, env.action_space)


def ddpg(env: gym.Env, seed: int) -> Any:
    from mbpg.learners import DDPG, DDPGConfig

    return DDPG(_deterministic_mlp(env), DDPGConfig(seed=seed))


def td3(env: gym.Env, seed: int) -> Any:
    from mbpg.learners import TD3, TD3Config

    return TD3(_deterministic_mlp(env), TD3Config(seed=seed))


def known_reward(env: gym.Env) -> Callable[[Any, Any], Any]:
    """The environment's reward as a function ``(obs [B, n], action [B, m]) -> [B]`` (numpy or torch),
    for the model-based learners that plan or differentiate through it: Pendulum-v1 and the
    linear-quadratic environments; any other raises naming what fits."""
    from mbpg.learners.pets import pendulum_observation_reward
    from mbpg.models import LinearModel

    if env.spec is not None and env.spec.id == "Pendulum-v1":
        return pendulum_observation_reward
    problem = getattr(env.unwrapped, "problem", None)
    if problem is not None and hasattr(problem, "Q"):
        return LinearModel(problem.A, problem.B, Q=problem.Q, R=problem.R).reward
    raise TypeError(
        "known_reward: the model-based entries need a reward known as a function of (observation, action): "
        f"Pendulum-v1 or mbpg/LinearQuadratic-v0, got {env.spec.id if env.spec else env!r}; build the "
        "learner yourself with your reward_fn"
    )


def dyna(env: gym.Env, seed: int) -> Any:
    """DynaPG (MBPO-style): TD3 on real and 1-step ensemble branches, 10 updates per real step."""
    from mbpg.learners import TD3, DynaPG, DynaPGConfig, TD3Config
    from mbpg.policies import DeterministicMLPPolicy

    td3_config = TD3Config(
        learning_starts=200, gradient_steps=10, batch_size=128, critic_hidden_sizes=(64, 64), seed=seed
    )
    policy = DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(64, 64))
    config = DynaPGConfig(
        real_ratio=0.5, rollout_length=1, rollouts_per_step=400, model_train_freq=200, seed=seed
    )
    return DynaPG(TD3(policy, td3_config), reward_fn=known_reward(env), config=config)


def bptt(env: gym.Env, seed: int) -> Any:
    """Backpropagation through a learned ensemble (horizon 30) into a deterministic 64-64 MLP policy."""
    from mbpg.learners import BackpropThroughModel, BackpropThroughModelConfig
    from mbpg.policies import DeterministicMLPPolicy

    return BackpropThroughModel(
        DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(64, 64)),
        reward_fn=known_reward(env),
        config=BackpropThroughModelConfig(initial_steps=200, seed=seed),
    )


ENTRIES: dict[str, Callable[[gym.Env, int], Any]] = {
    "random": random_policy,
    "lqr": lqr_optimal,
    "gpomdp": gpomdp,
    "reinforce": reinforce,
    "is-pg": importance_sampled,
    "npg": natural_pg,
    "enac": enac,
    "nac": nac,
    "fd": finite_difference,
    "kohl-stone": kohl_stone,
    "pgpe": pgpe,
    "nes": nes,
    "snes": separable_nes,
    "qac": qac,
    "td-ac": td_actor_critic,
    "copdac-q": copdac_q,
    "a2c": a2c,
    "trpo": trpo,
    "ppo": ppo,
    "ddpg": ddpg,
    "td3": td3,
    "dyna": dyna,
    "bptt": bptt,
}


def get(name: str) -> Callable[[gym.Env, int], Any]:
    """The factory called ``name``; an unknown name raises listing the known ones."""
    try:
        return ENTRIES[name]
    except KeyError:
        raise ValueError(f"entry: expected one of {sorted(ENTRIES)}, got {name!r}") from None
