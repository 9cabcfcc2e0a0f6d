"""Learners: each improves a policy from experience through ``learn(env, total_steps=...)``.

Every learner shares the loop of :class:`~mbpg.learners.base.BatchLearner` and keeps its maths in
one file, citing the paper and equation it implements; its configuration is a frozen dataclass
validated on construction.

=========================  ==============================================  =====================
learner                    what                                            policy
=========================  ==============================================  =====================
FiniteDifference           regression finite differences                   deterministic
KohlStone                  Kohl & Stone 2004 finite differences            deterministic
PGPE                       parameter-exploring policy gradients            deterministic
NES, SeparableNES          natural evolution strategies (xNES, SNES)       deterministic
Reinforce, GPOMDP          likelihood-ratio gradients with baselines       stochastic
ImportanceSampledPG        reuses past batches by importance weights       stochastic
NaturalPG                  natural policy gradient, KL-bounded step        stochastic
ENAC                       episodic natural actor-critic                   stochastic
NAC                        natural actor-critic, LSTD-Q(lambda) critic     stochastic
QAC                        action-value actor-critic, linear TD(0) critic  stochastic
TDActorCritic              TD-error actor-critic, TD(lambda) traces        stochastic
A2C                        synchronous advantage actor-critic              stochastic
TRPO                       trust-region policy optimisation                stochastic
PPO                        proximal policy optimisation (clip)             stochastic
DDPG, TD3                  deterministic policy gradients, replay          deterministic
SAC                        soft actor-critic, automatic entropy tuning     squashed Gaussian
COPDACQ                    compatible off-policy deterministic AC (linear) deterministic
PETS                       CEM planning on a learned ensemble              the planner
DynaPG                     MBPO-style: SAC/TD3 on real + model branches    squashed/determ.
BackpropThroughModel       analytic gradients through a model (SVG/PILCO)  deterministic/rep.
=========================  ==============================================  =====================

Loss terms (:mod:`mbpg.learners.loss_terms`: :class:`KLAnchor`, :class:`SquaredDistanceAnchor`,
:class:`BehaviorCloningTerm`, or any :class:`LossTerm`) are added to the policy loss of PPO, A2C,
TRPO, DDPG, TD3 and SAC through their ``loss_terms=`` keyword.
"""

from mbpg.learners.a2c import A2C, A2CConfig
from mbpg.learners.base import BatchLearner, EvalCallback, NonFiniteUpdateError
from mbpg.learners.bptt import BackpropThroughModel, BackpropThroughModelConfig, imagined_return
from mbpg.learners.copdac import COPDACQ, COPDACQConfig
from mbpg.learners.ddpg import DDPG, TD3, DDPGConfig, TD3Config
from mbpg.learners.dyna import DynaPG, DynaPGConfig, branched_rollouts
from mbpg.learners.enac import ENAC, ENACConfig
from mbpg.learners.finite_difference import (
    FiniteDifference,
    FiniteDifferenceConfig,
    KohlStone,
    KohlStoneConfig,
)
from mbpg.learners.importance_sampling import ImportanceSampledPG, ImportanceSampledPGConfig
from mbpg.learners.likelihood_ratio import GPOMDP, LikelihoodRatioConfig, Reinforce
from mbpg.learners.loss_terms import (
    BehaviorCloningTerm,
    KLAnchor,
    LossContext,
    LossTerm,
    SquaredDistanceAnchor,
)
from mbpg.learners.nac import NAC, NACConfig
from mbpg.learners.natural import NaturalPG, NaturalPGConfig
from mbpg.learners.nes import NES, NESConfig, SeparableNES
from mbpg.learners.pets import PETS, PETSConfig, PETSPolicy, pendulum_observation_reward
from mbpg.learners.pgpe import PGPE, PGPEConfig
from mbpg.learners.ppo import PPO, PPOConfig
from mbpg.learners.qac import QAC, QACConfig
from mbpg.learners.sac import SAC, SACConfig
from mbpg.learners.td_actor_critic import TDActorCritic, TDActorCriticConfig
from mbpg.learners.trpo import TRPO, TRPOConfig

ReinforceConfig = LikelihoodRatioConfig
GPOMDPConfig = LikelihoodRatioConfig
SeparableNESConfig = NESConfig

__all__ = [
    "SAC",
    "SACConfig",
    "EvalCallback",
    "BackpropThroughModel",
    "BackpropThroughModelConfig",
    "DynaPG",
    "DynaPGConfig",
    "branched_rollouts",
    "imagined_return",
    "A2C",
    "COPDACQ",
    "QAC",
    "DDPG",
    "ENAC",
    "NAC",
    "GPOMDP",
    "NES",
    "PETS",
    "PGPE",
    "PPO",
    "TD3",
    "TRPO",
    "A2CConfig",
    "COPDACQConfig",
    "BatchLearner",
    "BehaviorCloningTerm",
    "KLAnchor",
    "LossContext",
    "LossTerm",
    "SquaredDistanceAnchor",
    "DDPGConfig",
    "ENACConfig",
    "FiniteDifference",
    "FiniteDifferenceConfig",
    "GPOMDPConfig",
    "ImportanceSampledPG",
    "ImportanceSampledPGConfig",
    "KohlStone",
    "KohlStoneConfig",
    "LikelihoodRatioConfig",
    "NACConfig",
    "NESConfig",
    "NaturalPG",
    "NaturalPGConfig",
    "NonFiniteUpdateError",
    "PETSConfig",
    "PETSPolicy",
    "PGPEConfig",
    "PPOConfig",
    "QACConfig",
    "Reinforce",
    "ReinforceConfig",
    "SeparableNES",
    "SeparableNESConfig",
    "TD3Config",
    "TDActorCritic",
    "TDActorCriticConfig",
    "pendulum_observation_reward",
    "TRPOConfig",
]
