"""Imitate, then refine: an expert demonstrates, behaviour cloning starts a policy, PPO improves it.

The AlphaGo recipe of the study guide (a policy network by behaviour cloning, then policy-gradient
self-improvement; Silver et al. 2016, Nature 529, "Supervised learning of policy networks" then
"Reinforcement learning of policy networks") on a control task:

1. an expert — LQR on the MuJoCo model linearised with ``mjd_transitionFD``
   (:class:`planners.LQR` of :class:`mbpg.models.MujocoModel`) for InvertedPendulum-v5, or the
   swing-up MPC on the known pendulum model (:func:`planners.pendulum_swing_up_mpc`) for
   Pendulum-v1 — gives ``demo_episodes`` demonstrations (:func:`imitation.collect_demonstrations`);
2. :class:`imitation.BehaviourCloning` fits the mean of a Gaussian MLP policy to them;
3. :class:`mbpg.learners.PPO` refines that policy on the real environment, held near the clone at
   first by a decaying KL penalty; or, with ``refiner="td3"``, :class:`mbpg.learners.TD3` refines
   a deterministic clone, with the demonstrations in its replay buffer, its critic learning the
   clone's values before the actor moves (the DDPG-from-demonstrations recipe of Vecerik et al.
   2017, without its prioritised replay and n-step returns) and the actor held near the clone by a
   decaying squared-distance penalty (without it the clone collapsed on 3 of 3 InvertedPendulum
   seeds within 2,048 steps; with it, none did).

Users of other libraries report the return collapsing right after the hand-over to RL (imitation
issues #862 and #781, Stable-Baselines3 #543). The switches here, and what they did on
InvertedPendulum-v5 (LQR expert, 3 seeds, 15 PPO updates, ``bench/imitate_refine.py``):

* ``demo_noise``: demonstrations with noisy executed actions (:class:`NoisyExpert`, DART). Without
  it the clone of 2 LQR episodes fell at once on 2 of 3 seeds (return 26 against 1000);
* ``anchor_kl_coef``, ``anchor_kl_decay``: PPO's penalty ``KL(clone || policy)``, decaying. With it
  no setting dipped; without it, ``sigma = 0.3`` with a fitted critic dipped to 37-62% of BC's
  return on 2 of 3 seeds (lr 1e-4 or 3e-4 alike);
* ``handover_std``: BC fits the mean only (a noise-free expert would shrink the likelihood's
  ``sigma`` towards 0); the hand-over sets ``sigma`` (default: the learner's own 1);
* ``pretrain_critic``: fit PPO's critic on the demonstrations' returns first
  (:func:`fit_critic_to_demonstrations`), so the first advantages do not come from a random
  ``V(s)``; it did not help here (with ``sigma = 0.3``, the dips above came with it, and went
  without it), so it is off by default;
* ``refine_learning_rate``: a smaller step at the hand-over (1e-4 did not prevent the dips).

:func:`run_imitate_refine` draws, on one figure (:func:`mbpg.experiment.compare`): RL from scratch,
BC alone (flat), BC then RL, and the expert (flat), and summarises the two claims of the pipeline:
BC then RL reaches the expert's return in fewer environment steps than RL from scratch, and after
the hand-over its return never falls more than 10% below BC's.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from imitation import BCConfig, BehaviourCloning, Demonstrations, collect_demonstrations
from mbpg.checkpoint import atomic_write
from mbpg.experiment import Comparison, compare
from mbpg.learners import PPO, TD3, PPOConfig, TD3Config
from mbpg.learners.critics import ValueNetwork
from mbpg.policies import DeterministicMLPPolicy, GaussianMLPPolicy

#: The expert each supported environment gets by default.
DEFAULT_EXPERTS = {"InvertedPendulum-v5": "lqr", "Pendulum-v1": "mpc"}
#: ``(env_id, expert)`` pairs :func:`make_expert` knows.
EXPERTS = {("InvertedPendulum-v5", "lqr"), ("Pendulum-v1", "mpc")}
#: The RL learners that refine the clone (and learn from scratch).
REFINERS = ("ppo", "td3")
#: The entries of the comparison, in plotting order.
SCRATCH, BC_ALONE, BC_RL, EXPERT = "RL from scratch", "BC alone", "BC then RL", "expert"

# InvertedPendulum-v5's pole geom leans 1 mm over 0.6 m: the upright rest is at theta = -atan(1/600).
_PENDULUM_UPRIGHT = -math.atan(1.0 / 600.0)


def make_expert(env: gym.Env, expert: str) -> Any:
    """The expert policy ``expert`` ("lqr" | "mpc") for ``env`` (a made gymnasium env).

    * ``"lqr"`` on InvertedPendulum-v5: the env ships with RK4, which ``mjd_transitionFD`` refuses,
      so A and B are those of the *Euler* step of the same model (a slightly different
      discretisation than the env's); ``Q = diag(1, 1, 0.1, 0.1)``, ``R = 0.1`` around the upright
      rest ``(0, -atan(1/600), 0, 0)``. It balances for the full 1000 steps.
    * ``"mpc"`` on Pendulum-v1: :func:`planners.pendulum_swing_up_mpc` (horizon 30, about 2-3 ms a
      step on this machine).
    """
    env_id = env.spec.id if env.spec is not None else type(env.unwrapped).__name__
    if (env_id, expert) not in EXPERTS:
        raise ValueError(
            f"expert: {expert!r} is not available for {env_id!r}; known (env_id, expert) pairs: "
            f"{sorted(EXPERTS)}"
        )
    if expert == "lqr":
        from mbpg.models import MujocoModel
        from planners import LQR

        model = MujocoModel.from_env(env, linearize_integrator="euler")
        return LQR.from_env(
            env,
            np.diag([1.0, 1.0, 0.1, 0.1]),
            [[0.1]],
            model=model,
            x_eq=np.array([0.0, _PENDULUM_UPRIGHT, 0.0, 0.0]),
            u_eq=[0.0],
        )
    from planners import pendulum_swing_up_mpc

    return pendulum_swing_up_mpc(observation_space=env.observation_space, action_space=env.action_space)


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
    """Settings of the pipeline. The defaults handed over without a dip on 3 of 3 seeds of
    InvertedPendulum-v5 (the ``naive+kl`` row of bench/imitate_refine.py): the learner's own sigma and
    step size, a fresh critic, and a KL penalty towards the clone that decays by 0.9 an update."""

    demo_episodes: int = 2
    """Expert episodes demonstrated (per seed)."""
    demo_noise: float = 0.1
    """Gaussian noise on the executed (and recorded) expert actions, a fraction of the action
    half-range (:class:`NoisyExpert`); 0 demonstrates the expert as it is (on InvertedPendulum-v5
    the clone of 2 noise-free LQR episodes then falls on 3 of 4 seeds; with 0.1 it balances on 4 of 4)."""
    hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layers of the Gaussian MLP policy (the same for RL from scratch)."""
    bc_epochs: int = 200
    """At most this many BC epochs (early stopping on a 10% validation split)."""
    bc_learning_rate: float = 1e-3
    """Adam step size of behaviour cloning."""
    bc_batch_size: int = 256
    """BC minibatch size."""
    handover_std: float | None = None
    """The policy's ``sigma`` when RL takes over; None: ``scratch_std``, the learner's own default
    (0.3 with a fitted critic dipped on 2 of 3 seeds without the KL penalty, bench/imitate_refine.py)."""
    scratch_std: float = 1.0
    """Initial ``sigma`` of RL from scratch (CleanRL's and Stable-Baselines3's 1)."""
    learning_rate: float = 3e-4
    """PPO step size from scratch (Stable-Baselines3's default)."""
    refine_learning_rate: float = 3e-4
    """PPO step size when refining the clone (1e-4 did not prevent the dips, 3e-4 with the KL penalty
    did not dip)."""
    pretrain_critic: bool = False
    """Fit PPO's critic on the demonstrations' returns before refining (measured: no gain on
    InvertedPendulum-v5, and with sigma 0.3 it came with dips; see the module docstring)."""
    critic_rounds: int = 3
    """Rounds of :func:`fit_critic_to_demonstrations` (each re-bootstraps the truncated ends)."""
    critic_epochs: int = 50
    """Epochs per round of critic fitting."""
    anchor_kl_coef: float = 1.0
    """Weight of PPO's KL penalty towards the cloned policy, ``KL(clone || policy)`` (0: none)."""
    anchor_kl_decay: float = 0.9
    """Factor applied to ``anchor_kl_coef`` after every update (1: no decay; 0.9: 0.2 after 15)."""
    refiner: str = "ppo"
    """The RL learner of both arms: ``"ppo"`` (a Gaussian MLP policy, held near the clone by the KL
    penalty) or ``"td3"`` (a deterministic MLP policy cloned by squared error; the demonstrations go
    into TD3's replay buffer, it acts with the clone from the first step, its critic learns the
    clone's values for ``actor_warmup_updates`` steps before the actor moves, and the actor is held
    near the clone by ``td3_anchor_coef``)."""
    td3_hidden_sizes: tuple[int, ...] = (256, 256)
    """Hidden layers (ReLU) of TD3's actor, cloned and from scratch (TD3's own default)."""
    actor_warmup_updates: int = 1000
    """TD3 refiner: critic steps before the cloned actor's first step (0: at once)."""
    td3_anchor_coef: float = 0.4
    """TD3 refiner: weight of the actor's squared distance to the clone, relative to ``mean|Q|``
    (TD3+BC's ``1 / alpha`` = 0.4; 0: none), the deterministic counterpart of ``anchor_kl_coef``."""
    td3_anchor_decay: float = 0.9998
    """TD3 refiner: factor on ``td3_anchor_coef`` after every actor step (TD3 steps its actor every
    other environment step: 0.9998 halves it in about 7,000 environment steps)."""
    n_steps: int = 2048
    """PPO steps per update (both arms); also the default evaluation interval."""
    discount: float = 0.99
    """PPO's and the critic fit's discount."""
    tolerance: float = 0.05
    """The expert's return counts as reached within ``tolerance * |expert return|``."""
    max_drop: float = 0.10
    """The no-collapse claim: after the hand-over the return stays above ``BC - max_drop * |BC|``."""

    def __post_init__(self) -> None:
        for name in (
            "demo_episodes",
            "bc_epochs",
            "bc_batch_size",
            "critic_rounds",
            "critic_epochs",
            "n_steps",
        ):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"ImitateRefineConfig.{name}: expected a positive integer, got {value!r}")
        for name in ("bc_learning_rate", "scratch_std", "learning_rate", "refine_learning_rate"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"ImitateRefineConfig.{name}: expected a positive number, got {value!r}")
        if self.handover_std is not None and not (math.isfinite(self.handover_std) and self.handover_std > 0):
            raise ValueError(
                "ImitateRefineConfig.handover_std: expected a positive number or None, got "
                f"{self.handover_std!r}"
            )
        if not (math.isfinite(self.demo_noise) and self.demo_noise >= 0):
            raise ValueError(
                f"ImitateRefineConfig.demo_noise: expected a value >= 0, got {self.demo_noise!r}"
            )
        if not (math.isfinite(self.anchor_kl_coef) and self.anchor_kl_coef >= 0):
            raise ValueError(
                f"ImitateRefineConfig.anchor_kl_coef: expected a value >= 0, got {self.anchor_kl_coef!r}"
            )
        if not (math.isfinite(self.td3_anchor_coef) and self.td3_anchor_coef >= 0):
            raise ValueError(
                f"ImitateRefineConfig.td3_anchor_coef: expected a value >= 0, got {self.td3_anchor_coef!r}"
            )
        if not 0.0 <= self.td3_anchor_decay <= 1.0:
            raise ValueError(
                "ImitateRefineConfig.td3_anchor_decay: expected a value in [0, 1], got "
                f"{self.td3_anchor_decay!r}"
            )
        if not 0.0 <= self.anchor_kl_decay <= 1.0:
            raise ValueError(
                "ImitateRefineConfig.anchor_kl_decay: expected a value in [0, 1], got "
                f"{self.anchor_kl_decay!r}"
            )
        if not 0.0 < self.discount <= 1.0:
            raise ValueError(
                f"ImitateRefineConfig.discount: expected a value in (0, 1], got {self.discount!r}"
            )
        if self.refiner not in REFINERS:
            raise ValueError(f"ImitateRefineConfig.refiner: expected one of {REFINERS}, got {self.refiner!r}")
        if isinstance(self.actor_warmup_updates, bool) or self.actor_warmup_updates < 0:
            raise ValueError(
                "ImitateRefineConfig.actor_warmup_updates: expected an integer >= 0, got "
                f"{self.actor_warmup_updates!r}"
            )
        for name in ("tolerance", "max_drop"):
            if not 0.0 <= getattr(self, name) < 1.0:
                raise ValueError(
                    f"ImitateRefineConfig.{name}: expected a value in [0, 1), got {getattr(self, name)!r}"
                )
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
        object.__setattr__(self, "td3_hidden_sizes", tuple(int(h) for h in self.td3_hidden_sizes))


# -- the pieces ---------------------------------------------------------------------------------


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


def demonstrations_for(
    env: gym.Env, seed: int, *, expert: str, episodes: int, noise: float = 0.0, cache_dir: str | None = None
) -> Demonstrations:
    """``episodes`` demonstrations of ``expert`` (with ``noise``, see :class:`NoisyExpert`) on a fresh
    copy of ``env`` seeded with ``seed``.

    With ``cache_dir`` they are kept in ``demos_<expert>_seed<seed>_<episodes>_noise<noise>.npz``
    there and read back by later jobs of the same seed (BC alone and BC then RL clone the same
    episodes; the write is atomic, so two jobs writing at once leave one whole file).
    """
    path = None
    if cache_dir is not None:
        path = Path(cache_dir) / demos_filename(expert, seed, episodes, noise)
        if path.is_file():
            demos = Demonstrations.load(path)
            demos.check_fits(env)
            return demos
    demo_env = gym.make(env.spec.id)
    try:
        teacher = NoisyExpert(make_expert(demo_env, expert), noise, seed=seed)
        demos = collect_demonstrations(
            teacher, demo_env, episodes=episodes, seed=seed, deterministic=noise == 0, name=expert
        )
    finally:
        demo_env.close()
    if path is not None:
        path.parent.mkdir(parents=True, exist_ok=True)
        demos.save(path, overwrite=True)
    return demos


def demos_filename(expert: str, seed: int, episodes: int, noise: float) -> str:
    """The cache file name of :func:`demonstrations_for`."""
    return f"demos_{expert}_seed{seed}_{episodes}_noise{noise:g}.npz"


def clone_policy(
    env: gym.Env, demonstrations: Demonstrations, config: ImitateRefineConfig, *, seed: int
) -> Any:
    """The policy of ``config.refiner`` cloned from ``demonstrations``: for PPO a
    :class:`GaussianMLPPolicy` whose mean is cloned and whose ``sigma`` is ``config.handover_std``
    (``scratch_std`` when None); for TD3 a :class:`DeterministicMLPPolicy` fitted by squared error.

    Only the Gaussian's mean is fitted: on a noise-free expert the likelihood's ``sigma`` would
    shrink towards 0 and leave RL nothing to explore with; ``sigma`` is a hand-over setting, not
    something the expert shows. The network is initialised from a generator forked off ``seed`` (no
    global seeding).
    """
    policy = _fresh_policy(env, config, seed=seed, std=config.handover_std)
    gaussian = isinstance(policy, GaussianMLPPolicy)
    if gaussian:
        policy.log_std.requires_grad_(False)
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
    if gaussian:
        policy.log_std.requires_grad_(True)
    return policy


def _fresh_policy(env: gym.Env, config: ImitateRefineConfig, *, seed: int, std: float | None = None) -> Any:
    """A newly initialised policy of ``config.refiner`` (``std`` None: ``scratch_std``)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        if config.refiner == "td3":
            return DeterministicMLPPolicy(
                env.observation_space, env.action_space, hidden_sizes=config.td3_hidden_sizes
            )
        return GaussianMLPPolicy(
            env.observation_space,
            env.action_space,
            hidden_sizes=config.hidden_sizes,
            std=config.scratch_std if std is None else std,
        )


def _ppo_config(config: ImitateRefineConfig, seed: int, *, learning_rate: float) -> PPOConfig:
    return PPOConfig(learning_rate=learning_rate, n_steps=config.n_steps, discount=config.discount, seed=seed)


# -- the entries of the comparison (module level, so the process runner can pickle them) ---------


def scratch_factory(env: gym.Env, seed: int, *, config: ImitateRefineConfig) -> Any:
    """The refiner from a freshly initialised policy (TD3 with its uniformly random first steps)."""
    policy = _fresh_policy(env, config, seed=seed)
    if config.refiner == "td3":
        return TD3(policy, TD3Config(seed=seed, discount=config.discount))
    return PPO(policy, _ppo_config(config, seed, learning_rate=config.learning_rate))


def bc_factory(
    env: gym.Env, seed: int, *, config: ImitateRefineConfig, expert: str, cache_dir: str | None
) -> Any:
    """The cloned policy itself (a Policy: drawn flat)."""
    demos = demonstrations_for(
        env, seed, expert=expert, episodes=config.demo_episodes, noise=config.demo_noise, cache_dir=cache_dir
    )
    return clone_policy(env, demos, config, seed=seed)


def refine_factory(
    env: gym.Env, seed: int, *, config: ImitateRefineConfig, expert: str, cache_dir: str | None
) -> Any:
    """The refiner started from the cloned policy, with the hand-over settings of ``config``."""
    demos = demonstrations_for(
        env, seed, expert=expert, episodes=config.demo_episodes, noise=config.demo_noise, cache_dir=cache_dir
    )
    policy = clone_policy(env, demos, config, seed=seed)
    if config.refiner == "td3":
        td3_cfg = TD3Config(
            seed=seed,
            discount=config.discount,
            learning_starts=0,
            warmup_actions="policy",
            actor_warmup_updates=config.actor_warmup_updates,
            anchor_coef=config.td3_anchor_coef,
            anchor_decay=config.td3_anchor_decay,
        )
        # TD3 copies and freezes the anchor: the clone as it was at the hand-over.
        anchor = policy if config.td3_anchor_coef > 0 else None
        learner = TD3(policy, td3_cfg, anchor_policy=anchor)
        learner.add_transitions(*demos.transitions())
        return learner
    ppo_cfg = _ppo_config(config, seed, learning_rate=config.refine_learning_rate)
    if config.anchor_kl_coef > 0:
        ppo_cfg = dataclasses.replace(
            ppo_cfg, anchor_kl_coef=config.anchor_kl_coef, anchor_kl_decay=config.anchor_kl_decay
        )
        # PPO deep-copies and freezes the anchor: the clone as it was at the hand-over.
        learner = PPO(policy, ppo_cfg, anchor_policy=policy)
    else:
        learner = PPO(policy, ppo_cfg)
    if config.pretrain_critic:
        fit_critic_to_demonstrations(
            learner.critic,
            demos,
            discount=config.discount,
            rounds=config.critic_rounds,
            epochs=config.critic_epochs,
            seed=seed,
        )
    return learner


def expert_factory(env: gym.Env, seed: int, *, expert: str) -> Any:
    """The expert (a Policy: drawn flat)."""
    return make_expert(env, expert)


# -- the figures --------------------------------------------------------------------------------


@dataclass(frozen=True)
class SeedFigures:
    """One seed's figures. ``steps_*`` are the learner's environment steps to the expert's return
    (None: not within the budget; BC then RL's count excludes the ``demo_steps`` of the
    demonstrations). ``min_ratio``: the lowest evaluation return after the hand-over over BC's,
    as ``(min - bc) / |bc|`` (0: never below BC; -0.1: 10% below)."""

    seed: int
    expert_return: float
    bc_return: float
    scratch_final: float
    refined_final: float
    threshold: float
    steps_scratch: int | None
    steps_refined: int | None
    demo_steps: int
    min_after_handover: float
    min_ratio: float


@dataclass(frozen=True)
class ImitateRefineResult:
    """What :func:`run_imitate_refine` measured; ``paths`` of the CSV, PNG and JSON it wrote.

    ``faster``: BC then RL reached the expert's return in fewer steps than RL from scratch on every
    seed (a seed where scratch never reaches it counts as faster if BC then RL does);
    ``no_collapse``: on every seed the return after the hand-over stayed within ``max_drop`` of BC's.
    """

    env_id: str
    expert: str
    budget: int
    seeds: tuple[SeedFigures, ...]
    faster: bool
    no_collapse: bool
    comparison: Comparison = field(repr=False)
    paths: dict[str, Path] = field(default_factory=dict)
    config: ImitateRefineConfig = field(default_factory=ImitateRefineConfig)

    def to_dict(self) -> dict[str, Any]:
        return {
            "env_id": self.env_id,
            "expert": self.expert,
            "budget": self.budget,
            "faster": self.faster,
            "no_collapse": self.no_collapse,
            "seeds": [dataclasses.asdict(s) for s in self.seeds],
            "config": dataclasses.asdict(self.config),
        }

    def table(self) -> str:
        """A plain-text table, one row per seed."""

        def fmt(steps: int | None) -> str:
            return "never" if steps is None else f"{steps:,}"

        head = (
            f"{'seed':>4} {'expert':>8} {'BC':>8} {'scratch':>8} {'BC+RL':>8} {'steps scratch':>14} "
            f"{'steps BC+RL':>12} {'demo steps':>10} {'min/BC-1':>9}"
        )
        rows = [
            f"{s.seed:>4} {s.expert_return:>8.1f} {s.bc_return:>8.1f} {s.scratch_final:>8.1f} "
            f"{s.refined_final:>8.1f} {fmt(s.steps_scratch):>14} {fmt(s.steps_refined):>12} "
            f"{s.demo_steps:>10,} {s.min_ratio:>+9.1%}"
            for s in self.seeds
        ]
        tail = f"faster on every seed: {self.faster}; no collapse on every seed: {self.no_collapse}"
        return "\n".join([head, *rows, tail])


def summarise(
    comparison: Comparison, config: ImitateRefineConfig, *, expert_entry: str, demo_steps: dict[int, int]
) -> tuple[tuple[SeedFigures, ...], bool, bool]:
    """Per-seed figures from a comparison with the four entries; and the two claims over seeds."""
    figures = []
    for seed, expert_curve in comparison.curves[expert_entry].items():
        expert_return = float(expert_curve.return_mean[0])
        bc_return = float(comparison.curves[BC_ALONE][seed].return_mean[0])
        scratch, refined = comparison.curves[SCRATCH][seed], comparison.curves[BC_RL][seed]
        threshold = expert_return - config.tolerance * abs(expert_return)
        low = float(refined.return_mean.min())
        figures.append(
            SeedFigures(
                seed=seed,
                expert_return=expert_return,
                bc_return=bc_return,
                scratch_final=float(scratch.return_mean[-1]),
                refined_final=float(refined.return_mean[-1]),
                threshold=threshold,
                steps_scratch=scratch.steps_to(threshold),
                steps_refined=refined.steps_to(threshold),
                demo_steps=int(demo_steps.get(seed, 0)),
                min_after_handover=low,
                min_ratio=(low - bc_return) / max(abs(bc_return), 1e-12),
            )
        )
    faster = all(
        f.steps_refined is not None and (f.steps_scratch is None or f.steps_refined < f.steps_scratch)
        for f in figures
    )
    no_collapse = all(f.min_ratio >= -config.max_drop for f in figures)
    return tuple(figures), faster, no_collapse


def run_imitate_refine(
    out_dir: str | Path,
    *,
    env_id: str = "InvertedPendulum-v5",
    expert: str | None = None,
    budget: int = 30_720,
    seeds: Sequence[int] = (0, 1, 2),
    runner: str = "process",
    workers: int | None = None,
    eval_every: int | None = None,
    eval_episodes: int = 2,
    config: ImitateRefineConfig | None = None,
    progress: bool = True,
    checkpoint_every: int | None = None,
    resume: bool = False,
    ray_address: str | None = None,
) -> ImitateRefineResult:
    """Run the four entries on every seed; write ``curves.csv``, ``curves.png``, ``summary.json``
    (and the demonstrations, ``demos_*.npz``) into ``out_dir``.

    ``expert`` defaults to :data:`DEFAULT_EXPERTS` ``[env_id]``; ``budget`` is the refiner's
    environment steps per job (demonstrations come on top, counted in the summary); evaluation
    (``eval_episodes`` deterministic episodes, the same starts for every entry of a seed) at the
    start, every ``eval_every`` steps (default ``config.n_steps``, so after every PPO update, which
    is what catches a collapse) and at the end. ``runner``, ``workers``, ``checkpoint_every``,
    ``resume`` and ``ray_address`` go to :func:`mbpg.compare`.
    """
    config = ImitateRefineConfig() if config is None else config
    if not isinstance(config, ImitateRefineConfig):
        raise TypeError(f"config: expected ImitateRefineConfig, got {type(config).__name__}")
    if expert is None:
        if env_id not in DEFAULT_EXPERTS:
            raise ValueError(
                f"env_id: no default expert for {env_id!r}; supported: {sorted(DEFAULT_EXPERTS)}"
            )
        expert = DEFAULT_EXPERTS[env_id]
    if (env_id, expert) not in EXPERTS:
        raise ValueError(
            f"expert: {expert!r} is not available for {env_id!r}; known (env_id, expert) pairs: "
            f"{sorted(EXPERTS)}"
        )
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    cache = str(out)
    expert_entry = f"{EXPERT} ({expert.upper()})"
    entries = {
        SCRATCH: functools.partial(scratch_factory, config=config),
        BC_ALONE: functools.partial(bc_factory, config=config, expert=expert, cache_dir=cache),
        BC_RL: functools.partial(refine_factory, config=config, expert=expert, cache_dir=cache),
        expert_entry: functools.partial(expert_factory, expert=expert),
    }
    comparison = compare(
        entries,
        env_id,
        seeds=seeds,
        budget=budget,
        eval_every=config.n_steps if eval_every is None else eval_every,
        eval_episodes=eval_episodes,
        runner=runner,
        workers=workers,
        out_dir=out,
        progress=progress,
        checkpoint_every=checkpoint_every,
        resume=resume,
        ray_address=ray_address,
    )
    demo_steps = {}
    for seed in comparison.curves[BC_RL]:
        path = out / demos_filename(expert, seed, config.demo_episodes, config.demo_noise)
        demo_steps[seed] = len(Demonstrations.load(path)) if path.is_file() else 0
    figures, faster, no_collapse = summarise(
        comparison, config, expert_entry=expert_entry, demo_steps=demo_steps
    )
    result = ImitateRefineResult(
        env_id=env_id,
        expert=expert,
        budget=budget,
        seeds=figures,
        faster=faster,
        no_collapse=no_collapse,
        comparison=comparison,
        config=config,
    )
    summary_path = out / "summary.json"
    summary = json.loads(summary_path.read_text())
    summary["imitate_refine"] = result.to_dict()
    atomic_write(
        summary_path, lambda fh: fh.write((json.dumps(summary, indent=2, default=str) + "\n").encode())
    )
    paths = {"csv": out / "curves.csv", "png": out / "curves.png", "summary": summary_path}
    return dataclasses.replace(result, paths=paths)
