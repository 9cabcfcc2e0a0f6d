"""Imitation: demonstrations from any policy, behaviour cloning, DAgger, apprenticeship learning
(Abbeel & Ng 2004: projection and max-margin), maximum-entropy inverse RL (tabular and sampled) and
adversarial imitation (GAIL, Ho & Ermon 2016; AIRL, Fu, Luo & Levine 2018).

Experts are any :class:`mbpg.Policy` (a planner, a trained learner); the policies trained here are
the same torch policies the learners use, so a cloned policy can start any learner.
"""

from imitation.adversarial import (
    AdversarialConfig,
    AdversarialImitation,
    RewardFunctionWrapper,
    discriminator_loss,
)
from imitation.airl import AIRL, AIRLConfig, RecoveredReward, recovered_reward_env
from imitation.apprenticeship import (
    Apprenticeship,
    ApprenticeshipConfig,
    ApprenticeshipError,
    ApprenticeshipResult,
    FeatureRewardWrapper,
    InnerSolution,
    InnerSolver,
    LearnerSolver,
    LQRSolver,
    TabularSolver,
    lq_feature_expectations,
    monte_carlo_feature_expectations,
)
from imitation.bc import BCConfig, BCMetrics, BehaviorCloning
from imitation.dagger import DAgger, DAggerConfig, DAggerResult, DAggerRound, MixturePolicy
from imitation.demonstrations import Demonstrations, SpaceSpec, collect_demonstrations
from imitation.gail import GAIL, GAILConfig, gail_reward
from imitation.maxent_irl import (
    MaxEntIRL,
    MaxEntIRLConfig,
    MaxEntIRLDivergenceError,
    MaxEntIRLResult,
    SampledMaxEntIRL,
    SampledMaxEntIRLResult,
    TabularMDP,
    expected_visitation,
    soft_value_iteration,
)

__all__ = [
    "AIRL",
    "AIRLConfig",
    "AdversarialConfig",
    "AdversarialImitation",
    "GAIL",
    "GAILConfig",
    "RecoveredReward",
    "RewardFunctionWrapper",
    "discriminator_loss",
    "gail_reward",
    "recovered_reward_env",
    "Apprenticeship",
    "ApprenticeshipConfig",
    "ApprenticeshipError",
    "ApprenticeshipResult",
    "FeatureRewardWrapper",
    "InnerSolution",
    "InnerSolver",
    "LQRSolver",
    "LearnerSolver",
    "MaxEntIRL",
    "MaxEntIRLDivergenceError",
    "MaxEntIRLConfig",
    "MaxEntIRLResult",
    "SampledMaxEntIRL",
    "SampledMaxEntIRLResult",
    "TabularMDP",
    "TabularSolver",
    "expected_visitation",
    "lq_feature_expectations",
    "monte_carlo_feature_expectations",
    "soft_value_iteration",
    "BCConfig",
    "BCMetrics",
    "BehaviorCloning",
    "DAgger",
    "DAggerConfig",
    "DAggerResult",
    "DAggerRound",
    "Demonstrations",
    "MixturePolicy",
    "SpaceSpec",
    "collect_demonstrations",
]
