"""The settings of :func:`pipelines.imitate_refine.run_imitate_refine`, its entry names, and the noisy
expert that demonstrates (DART, Laskey et al. 2017).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = ["BC_ALONE", "BC_RL", "IMITATION_METHODS", "SCRATCH", "ImitateRefineConfig", "NoisyExpert"]

#: The entries of the comparison, in plotting order. With ``ImitateRefineConfig.imitation`` other
#: than ``"bc"`` the "BC" entries hold that method's policy (the names are kept as keys).
SCRATCH, BC_ALONE, BC_RL = "RL from scratch", "BC alone", "BC then RL"

#: The imitation steps :class:`ImitateRefineConfig` knows: behaviour cloning, GAIL, AIRL.
IMITATION_METHODS = ("bc", "gail", "airl")


class NoisyExpert:
    """``expert``'s action plus Gaussian noise ``noise_std`` (a fraction of the action half-range)
    when asked for a non-deterministic action, the mode otherwise.

    Demonstrations collected with ``deterministic=False`` then visit the states around the expert's
    path that a slightly wrong clone will reach, and every label is the expert's action plus
    zero-mean noise, so the regression's target is still the expert's action (Laskey et al. 2017,
    DART, CoRL). Without it an LQR that holds the pole upright shows only states very near the rest,
    and the cloned gain is ill-determined.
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


# -- the refiner and the plan of a run ----------------------------------------------------------


@dataclass(frozen=True)
class ImitateRefineConfig:
    """Settings of the hand-over from the expert to the refiner. None fields take the task's
    setting (:data:`pipelines.tasks.TASKS`) or the anchor kind's default."""

    imitation: str = "bc"
    """The imitation step: ``"bc"`` (behaviour cloning, :func:`~pipelines.imitate_refine.clone_policy`),
    ``"gail"`` or ``"airl"`` (:class:`imitation.GAIL`, :class:`imitation.AIRL`, with a fresh refiner
    on the policy as the generator, for ``imitation_steps`` environment steps; an on-policy refiner
    only: 'ppo', 'a2c', 'trpo')."""
    imitation_steps: int = 20_000
    """Environment steps of the GAIL or AIRL step (their own, not counted in the RL budget)."""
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
    """Factor on the anchor's weight after every update (1: constant). None: 0.7 per update for the
    KL anchor of an on-policy refiner (an update is thousands of steps: the weight is under a fifth
    after 5 updates, so the anchor guards the first updates and then lets RL leave the clone), 0.9998
    per actor step for an off-policy refiner's anchor, the squared distance or SAC's KL (it halves
    in about 3,500 actor steps)."""
    pretrain_critic: bool | None = None
    """Fit an actor-critic refiner's state-value critic on the demonstrations' returns first
    (:func:`fit_critic_to_demonstrations`), so the first advantages do not come from a random V(s).
    None: on for a refiner with a state-value critic (PPO, A2C, TRPO), off for the others; True for
    a refiner without one is refused."""
    critic_rounds: int = 3
    """Rounds of :func:`fit_critic_to_demonstrations` (each re-bootstraps the truncated ends)."""
    critic_epochs: int = 50
    """Epochs per round of critic fitting."""
    actor_warmup_updates: int = 1000
    """Off-policy refiners whose config has the field: critic steps before the clone's actor moves."""
    demo_updates: int = 0
    """Off-policy refiners whose config has ``actor_warmup_updates`` (DDPG, TD3, SAC): updates of the
    refiner on its replay buffer, which holds the demonstrations alone, before its first environment
    step, the actor held meanwhile (its warm-up is lengthened by as many): the pre-training phase of
    DQfD (Hester et al. 2018) for the critic only. They are not environment steps. A refiner
    without an actor warm-up (PPO, A2C, TRPO) is refused for ``demo_updates > 0``."""
    tolerance: float = 0.05
    """A return counts as reached within ``tolerance * |return|``."""
    max_drop: float = 0.10
    """The no-collapse claim: after the hand-over the return stays above ``BC - max_drop * |BC|``."""
    margin: float = 0.10
    """The refinement claim: BC then RL ends at least ``margin * |x|`` above the expert and BC."""

    def __post_init__(self) -> None:
        if self.imitation not in IMITATION_METHODS:
            raise ValueError(
                f"ImitateRefineConfig.imitation: expected one of {IMITATION_METHODS}, got {self.imitation!r}"
            )
        for name in ("bc_epochs", "bc_batch_size", "critic_rounds", "critic_epochs", "imitation_steps"):
            _check_int(name, getattr(self, name), low=1)
        if self.demo_episodes is not None:
            _check_int("demo_episodes", self.demo_episodes, low=1)
        _check_int("actor_warmup_updates", self.actor_warmup_updates, low=0)
        _check_int("demo_updates", self.demo_updates, low=0)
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
