"""Named entries for comparisons: ``factory(env, seed) -> Learner | Policy`` with sensible defaults.

The command line (``mbpg compare --entries ...``) and the demos pick entries from :data:`ENTRIES` by
name. Every factory is a module-level function, so the process runner can pickle it.
"""

from __future__ import annotations

import dataclasses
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
        raise TypeError(
            f"lqr_optimal: needs a linear-quadratic environment with riccati() (mbpg/LinearQuadratic-v0), "
            f"got {_env_id(env) or type(base).__name__!r}"
        )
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


def _env_id(env: gym.Env) -> str | None:
    return env.spec.id if env.spec is not None else None


#: Per-task settings of the zoo's learners, as RL Baselines3 Zoo keeps them per algorithm and task:
#: ``HYPERPARAMS[entry][env_id]`` are config fields that replace the learner's defaults on that task
#: (a task not listed gets the defaults). Keyword overrides of a factory call come on top.
HYPERPARAMS: dict[str, dict[str, dict[str, Any]]] = {
    # RL Baselines3 Zoo's hyperparams/ppo.yml entry for Pendulum-v1 (SB3's defaults do poorly there).
    "ppo": {
        "Pendulum-v1": {
            "num_envs": 4,
            "n_steps": 1024,
            "batch_size": 64,
            "n_epochs": 10,
            "discount": 0.9,
            "gae_lambda": 0.95,
            "learning_rate": 1e-3,
            "clip_range": 0.2,
        },
    },
    # RL Baselines3 Zoo's hyperparams/a2c.yml entry for CartPole-v1 (its budget: 500,000 steps); the
    # rest are SB3's defaults, which A2CConfig's are, vf_coef meaning the same (bench/a2c_vs_sb3.py).
    "a2c": {
        "CartPole-v1": {"num_envs": 8, "ent_coef": 0.0},
    },
    # PGPE on CartPole-v1 with a linear threshold policy (scale-invariant in its 5 parameters): the
    # settings of bench/episode_based_cartpole.py; the defaults solve 1 of seeds 0-2 within 3000
    # episodes, these all 3 (tests/test_defaults.py).
    "pgpe": {
        "CartPole-v1": {
            "learning_rate": 1.0,
            "learning_rate_std": 0.1,
            "initial_std": 1.0,
            "num_samples": 5,
            "symmetric": True,
            "reward_normalization": "max",
        },
    },
    # RL Baselines3 Zoo's hyperparams/sac.yml entry for Pendulum-v1 (learning_rate 1e-3, the rest
    # SB3's defaults; 20k steps there).
    "sac": {
        "Pendulum-v1": {
            "actor_learning_rate": 1e-3,
            "critic_learning_rate": 1e-3,
            "alpha_learning_rate": 1e-3,
        },
    },
    # A smaller PETS than the paper's, so a real Pendulum step costs tens of milliseconds.
    "pets": {
        "Pendulum-v1": {
            "hidden_sizes": (64, 64),
            "horizon": 20,
            "num_samples": 100,
            "num_elites": 10,
            "iterations": 3,
            "particles": 5,
        },
        # A cheaper CEM than the paper's (about 0.1 CPU-s per real step on one core); one random
        # episode first, then a refit every 250 real steps (bench/halfcheetah_mf_vs_mb.py).
        "HalfCheetah-v5": {
            "initial_steps": 1000,
            "steps_per_fit": 250,
            "horizon": 15,
            "num_samples": 100,
            "num_elites": 10,
            "iterations": 3,
            "particles": 5,
        },
    },
}


def learner_config(
    entry: str,
    config_cls: Any,
    env: gym.Env,
    seed: int,
    *,
    defaults: dict[str, Any] | None = None,
    **overrides: Any,
) -> Any:
    """``config_cls`` from the entry's ``defaults``, replaced by its settings for ``env``'s task
    (:data:`HYPERPARAMS`), replaced by ``overrides``, with ``seed``; an override the config does not
    have raises naming it."""
    fields = {f.name for f in dataclasses.fields(config_cls)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(
            f"{entry}: {config_cls.__name__} has no field(s) {unknown}; its fields are {sorted(fields)}"
        )
    values = {**(defaults or {}), **HYPERPARAMS.get(entry, {}).get(_env_id(env) or "", {}), **overrides}
    return config_cls(**values, seed=seed)


def _policy_or(policy: Any, make: Callable[[], Any]) -> Any:
    return make() if policy is None else policy


def gpomdp(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    """GPOMDP with the optimal baseline and Adam on a linear policy."""
    from mbpg.learners import GPOMDP, LikelihoodRatioConfig

    defaults = {"discount": _discount(env), "learning_rate": 0.05, "optimizer": "adam"}
    cfg = learner_config("gpomdp", LikelihoodRatioConfig, env, seed, defaults=defaults, **overrides)
    return GPOMDP(_policy_or(policy, lambda: _linear_stochastic(env)), cfg)


def reinforce(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    """REINFORCE with the optimal baseline and Adam on a linear policy."""
    from mbpg.learners import LikelihoodRatioConfig, Reinforce

    defaults = {"discount": _discount(env), "learning_rate": 0.05, "optimizer": "adam"}
    cfg = learner_config("reinforce", LikelihoodRatioConfig, env, seed, defaults=defaults, **overrides)
    return Reinforce(_policy_or(policy, lambda: _linear_stochastic(env)), cfg)


def importance_sampled(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    """Importance-sampled GPOMDP reusing past batches (the CartPole benchmark's tuned settings)."""
    from mbpg.learners import ImportanceSampledPG, ImportanceSampledPGConfig

    defaults = {"discount": _discount(env), "learning_rate": 0.4, "optimizer": "adam", "steps_per_batch": 3}
    cfg = learner_config("is-pg", ImportanceSampledPGConfig, env, seed, defaults=defaults, **overrides)
    return ImportanceSampledPG(_policy_or(policy, lambda: _linear_stochastic(env)), cfg)


def natural_pg(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    """The natural policy gradient with a KL-bounded step on a linear policy."""
    from mbpg.learners import NaturalPG, NaturalPGConfig

    cfg = learner_config(
        "npg", NaturalPGConfig, env, seed, defaults={"discount": _discount(env)}, **overrides
    )
    return NaturalPG(_policy_or(policy, lambda: _linear_stochastic(env)), cfg)


def enac(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    """Episodic natural actor-critic on a linear policy."""
    from mbpg.learners import ENAC, ENACConfig

    cfg = learner_config("enac", ENACConfig, env, seed, defaults={"discount": _discount(env)}, **overrides)
    return ENAC(_policy_or(policy, lambda: _linear_stochastic(env)), cfg)


def nac(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    """Step-based natural actor-critic (LSTD-Q(lambda) compatible critic) on a linear policy."""
    from mbpg.learners import NAC, NACConfig

    defaults = {"discount": _discount(env), "learning_rate": 0.05}
    cfg = learner_config("nac", NACConfig, env, seed, defaults=defaults, **overrides)
    return NAC(_policy_or(policy, lambda: _linear_stochastic(env)), cfg)


def finite_difference(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    from mbpg.learners import FiniteDifference, FiniteDifferenceConfig

    cfg = learner_config("fd", FiniteDifferenceConfig, env, seed, **overrides)
    return FiniteDifference(_policy_or(policy, lambda: _linear_deterministic(env)), cfg)


def kohl_stone(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    from mbpg.learners import KohlStone, KohlStoneConfig

    cfg = learner_config("kohl-stone", KohlStoneConfig, env, seed, **overrides)
    return KohlStone(_policy_or(policy, lambda: _linear_deterministic(env)), cfg)


def pgpe(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    """Symmetric PGPE on a linear deterministic policy; on CartPole-v1 with the settings of
    :data:`HYPERPARAMS` (Sehnke et al.'s reward normalisation, Sec. 2.4), elsewhere PGPEConfig's."""
    from mbpg.learners import PGPE, PGPEConfig

    cfg = learner_config("pgpe", PGPEConfig, env, seed, **overrides)
    return PGPE(_policy_or(policy, lambda: _linear_deterministic(env)), cfg)


def nes(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    from mbpg.learners import NES, NESConfig

    cfg = learner_config("nes", NESConfig, env, seed, **overrides)
    return NES(_policy_or(policy, lambda: _linear_deterministic(env)), cfg)


def separable_nes(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    from mbpg.learners import NESConfig, SeparableNES

    cfg = learner_config("snes", NESConfig, env, seed, **overrides)
    return SeparableNES(_policy_or(policy, lambda: _linear_deterministic(env)), cfg)


def qac(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    """Action-value actor-critic with a linear compatible critic on a linear policy."""
    from mbpg.learners import QAC, QACConfig

    # Small steps: with linear critic features [s, 1] the config's defaults diverged on the LQ problem.
    defaults = {"discount": _discount(env), "actor_learning_rate": 3e-4, "critic_learning_rate": 3e-3}
    cfg = learner_config("qac", QACConfig, env, seed, defaults=defaults, **overrides)
    return QAC(_policy_or(policy, lambda: _linear_stochastic(env)), cfg)


def td_actor_critic(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    """TD(lambda) actor-critic with eligibility traces on a linear policy."""
    from mbpg.learners import TDActorCritic, TDActorCriticConfig

    defaults = {"discount": _discount(env), "actor_learning_rate": 1e-3, "critic_learning_rate": 1e-2}
    cfg = learner_config("td-ac", TDActorCriticConfig, env, seed, defaults=defaults, **overrides)
    return TDActorCritic(_policy_or(policy, lambda: _linear_stochastic(env)), cfg)


def copdac_q(env: gym.Env, seed: int, *, policy: Any = None, **overrides: Any) -> Any:
    """Compatible off-policy deterministic actor-critic on u = -Kx (Box actions)."""
    from mbpg.learners import COPDACQ, COPDACQConfig
    from mbpg.policies import LinearFeedbackPolicy

    cfg = learner_config(
        "copdac-q", COPDACQConfig, env, seed, defaults={"discount": _discount(env)}, **overrides
    )
    policy = _policy_or(
        policy, lambda: LinearFeedbackPolicy(env.observation_space, env.action_space, clip=True)
    )
    return COPDACQ(policy, cfg)


def ppo(env: gym.Env, seed: int, *, policy: Any = None, loss_terms: Any = (), **overrides: Any) -> Any:
    """PPO on a 64-64 MLP policy: Stable-Baselines3's defaults, RL Zoo's settings where
    :data:`HYPERPARAMS` has the task."""
    from mbpg.learners import PPO, PPOConfig

    cfg = learner_config("ppo", PPOConfig, env, seed, **overrides)
    return PPO(_policy_or(policy, lambda: _mlp_stochastic(env)), cfg, loss_terms=tuple(loss_terms))


def a2c(env: gym.Env, seed: int, *, policy: Any = None, loss_terms: Any = (), **overrides: Any) -> Any:
    """A2C on a 64-64 MLP policy: Stable-Baselines3's defaults (``vf_coef`` weighs the MSE as there),
    RL Zoo's settings where :data:`HYPERPARAMS` has the task."""
    from mbpg.learners import A2C, A2CConfig

    cfg = learner_config("a2c", A2CConfig, env, seed, **overrides)
    return A2C(_policy_or(policy, lambda: _mlp_stochastic(env)), cfg, loss_terms=tuple(loss_terms))


def trpo(env: gym.Env, seed: int, *, policy: Any = None, loss_terms: Any = (), **overrides: Any) -> Any:
    from mbpg.learners import TRPO, TRPOConfig

    cfg = learner_config("trpo", TRPOConfig, env, seed, **overrides)
    return TRPO(_policy_or(policy, lambda: _mlp_stochastic(env)), cfg, loss_terms=tuple(loss_terms))


def _deterministic_mlp(env: gym.Env, hidden_sizes: tuple[int, ...] | None = None) -> Any:
    from mbpg.policies import DeterministicMLPPolicy

    kwargs = {} if hidden_sizes is None else {"hidden_sizes": hidden_sizes}
    return DeterministicMLPPolicy(env.observation_space, env.action_space, **kwargs)


def ddpg(env: gym.Env, seed: int, *, policy: Any = None, loss_terms: Any = (), **overrides: Any) -> Any:
    from mbpg.learners import DDPG, DDPGConfig

    cfg = learner_config("ddpg", DDPGConfig, env, seed, **overrides)
    return DDPG(_policy_or(policy, lambda: _deterministic_mlp(env)), cfg, loss_terms=tuple(loss_terms))


def td3(env: gym.Env, seed: int, *, policy: Any = None, loss_terms: Any = (), **overrides: Any) -> Any:
    from mbpg.learners import TD3, TD3Config

    cfg = learner_config("td3", TD3Config, env, seed, **overrides)
    return TD3(_policy_or(policy, lambda: _deterministic_mlp(env)), cfg, loss_terms=tuple(loss_terms))


def _tanh_gaussian_mlp(env: gym.Env, hidden_sizes: tuple[int, ...] = (256, 256)) -> Any:
    """SAC's policy (Haarnoja et al. 2018b, SB3's default): ReLU MLP, state-dependent ``log sigma``."""
    from mbpg.policies import TanhGaussianPolicy

    return TanhGaussianPolicy(
        env.observation_space,
        env.action_space,
        hidden_sizes=hidden_sizes,
        activation="relu",
        state_dependent_std=True,
    )


def sac(env: gym.Env, seed: int, *, policy: Any = None, loss_terms: Any = (), **overrides: Any) -> Any:
    from mbpg.learners import SAC, SACConfig

    cfg = learner_config("sac", SACConfig, env, seed, **overrides)
    return SAC(_policy_or(policy, lambda: _tanh_gaussian_mlp(env)), cfg, loss_terms=tuple(loss_terms))


def known_reward(env: gym.Env) -> Callable[[Any, Any, Any], Any] | None:
    """The environment's reward as a function ``(obs [B, n], action [B, m], next_obs [B, n]) -> [B]``
    (numpy or torch), or None where the library does not know it: Pendulum-v1, the linear-quadratic
    environments and the MuJoCo tasks of :data:`mbpg.models.mujoco_tasks.SUPPORTED_TASKS`."""
    return _known_task_function(env, "reward")


def known_termination(env: gym.Env) -> Callable[[Any, Any, Any], Any] | None:
    """The environment's termination ``(obs, action, next_obs) -> bool [B]`` where the library knows
    it (the MuJoCo tasks of :data:`mbpg.models.mujoco_tasks.SUPPORTED_TASKS`), else None (also for a
    task that never terminates)."""
    return _known_task_function(env, "termination")


def _known_task_function(env: gym.Env, what: str) -> Any:
    from mbpg.learners.pets import pendulum_observation_reward
    from mbpg.models import LinearModel
    from mbpg.models.mujoco_tasks import SUPPORTED_TASKS, task_functions

    env_id = _env_id(env)
    if env_id == "Pendulum-v1":
        return pendulum_observation_reward if what == "reward" else None
    problem = getattr(env.unwrapped, "problem", None)
    if problem is not None and hasattr(problem, "Q"):
        return (
            LinearModel(problem.A, problem.B, Q=problem.Q, R=problem.R).reward if what == "reward" else None
        )
    if env_id in SUPPORTED_TASKS:
        return getattr(task_functions(env), what)
    return None


def _model_based_reward(entry: str, env: gym.Env, reward: str) -> Any:
    """The reward a model-based entry plans with: ``"known"`` (refused where unknown), ``"learned"``
    (None: the ensemble learns it) or ``"auto"`` (known where the library has it, else learned)."""
    if reward not in ("auto", "known", "learned"):
        raise ValueError(f"reward: expected 'auto', 'known' or 'learned', got {reward!r}")
    if reward == "learned":
        return None
    fn = known_reward(env)
    if fn is None and reward == "known":
        raise ValueError(
            f"{entry}: no known reward for {_env_id(env)!r} (the library knows Pendulum-v1, the "
            "linear-quadratic environments and the MuJoCo tasks of mbpg.models.mujoco_tasks); use the "
            "learned reward or pass your reward_fn to the learner"
        )
    return fn


def pets(env: gym.Env, seed: int, *, reward: str = "auto", **overrides: Any) -> Any:
    """PETS (Chua et al. 2018) with CEM on a probabilistic ensemble; the reward known where the
    library has it, else learned beside the dynamics (``reward="learned"`` to force it)."""
    from mbpg.learners.pets import PETS, PETSConfig
    from planners import CEM

    cfg = learner_config("pets", PETSConfig, env, seed, **overrides)
    return PETS(
        env.observation_space,
        env.action_space,
        reward_fn=_model_based_reward("pets", env, reward),
        planner=CEM,
        config=cfg,
    )


def pets_learned_reward(env: gym.Env, seed: int, **overrides: Any) -> Any:
    """:func:`pets` with the reward learned by the ensemble even where it is known."""
    return pets(env, seed, reward="learned", **overrides)


def dyna(env: gym.Env, seed: int, *, reward: str = "auto", **overrides: Any) -> Any:
    """DynaPG as MBPO runs it: SAC (64-64, :func:`mbpg.learners.dyna.default_inner_learner`) on real
    and 1-step ensemble branches, 10 updates per real step; the reward (and termination) known where
    the library has them, else learned."""
    from mbpg.learners import DynaPG, DynaPGConfig
    from mbpg.learners.dyna import default_inner_learner

    inner = default_inner_learner(
        env.observation_space,
        env.action_space,
        seed=seed,
        hidden_sizes=(64, 64),
        learning_starts=200,
        gradient_steps=10,
        batch_size=128,
    )
    defaults = {"real_ratio": 0.5, "rollout_length": 1, "rollouts_per_step": 400, "model_train_freq": 200}
    config = learner_config("dyna", DynaPGConfig, env, seed, defaults=defaults, **overrides)
    reward_fn = _model_based_reward("dyna", env, reward)
    # With the reward learned, the termination is learned too (on a task that never ends the
    # classifier learns "never"); with the known reward it is the task's known termination.
    termination_fn = known_termination(env) if reward_fn is not None else None
    return DynaPG(
        inner,
        reward_fn=reward_fn,
        termination_fn=termination_fn,
        learn_termination=reward_fn is None,
        config=config,
    )


def dyna_learned_reward(env: gym.Env, seed: int, **overrides: Any) -> Any:
    """:func:`dyna` with the reward (and termination) learned even where they are known."""
    return dyna(env, seed, reward="learned", **overrides)


def bptt(env: gym.Env, seed: int, *, reward: str = "auto", **overrides: Any) -> Any:
    """Backpropagation through a learned ensemble (horizon 30) into a deterministic 64-64 MLP policy;
    the reward known (differentiable) where the library has it, else learned."""
    from mbpg.learners import BackpropThroughModel, BackpropThroughModelConfig

    config = learner_config(
        "bptt", BackpropThroughModelConfig, env, seed, defaults={"initial_steps": 200}, **overrides
    )
    return BackpropThroughModel(
        _deterministic_mlp(env, (64, 64)), reward_fn=_model_based_reward("bptt", env, reward), config=config
    )


def bptt_learned_reward(env: gym.Env, seed: int, **overrides: Any) -> Any:
    """:func:`bptt` with the reward learned even where it is known."""
    return bptt(env, seed, reward="learned", **overrides)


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
    "sac": sac,
    "pets": pets,
    "pets-learned-reward": pets_learned_reward,
    "dyna": dyna,
    "dyna-learned-reward": dyna_learned_reward,
    "bptt": bptt,
    "bptt-learned-reward": bptt_learned_reward,
}
#: Entries whose learners take ``loss_terms`` (a regulariser added to the policy's loss) and start
#: from a given ``policy``: the refiners of the imitate-then-refine pipeline.
LOSS_TERM_ENTRIES = ("ppo", "a2c", "trpo", "ddpg", "td3", "sac")
#: Entries that learn on-policy from a stochastic policy (a deterministic clone cannot start them).
ON_POLICY_ENTRIES = (
    "gpomdp",
    "reinforce",
    "is-pg",
    "npg",
    "enac",
    "nac",
    "qac",
    "td-ac",
    "a2c",
    "trpo",
    "ppo",
)
#: Entries that learn a model of the environment (drawn and budgeted as model-based).
MODEL_BASED_ENTRIES = (
    "pets",
    "pets-learned-reward",
    "dyna",
    "dyna-learned-reward",
    "bptt",
    "bptt-learned-reward",
)


def get(name: str) -> Callable[[gym.Env, int], Any]:
    """The factory called ``name``; an unknown name raises listing the known ones."""
    try:
        return ENTRIES[name]
    except KeyError:
        raise ValueError(f"entry: expected one of {sorted(ENTRIES)}, got {name!r}") from None
