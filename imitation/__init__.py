"""Imitation: demonstrations from any policy, behaviour cloning, DAgger (apprenticeship learning next).

Experts are any :class:`mbpg.Policy` (a planner, a trained learner); the policies trained here are
the same torch policies the learners use, so a cloned policy can start any learner.
"""

from imitation.bc import BCConfig, BCMetrics, BehaviourCloning
from imitation.dagger import DAgger, DAggerConfig, DAggerResult, DAggerRound, MixturePolicy
from imitation.demonstrations import Demonstrations, SpaceSpec, collect_demonstrations

__all__ = [
    "BCConfig",
    "BCMetrics",
    "BehaviourCloning",
    "DAgger",
    "DAggerConfig",
    "DAggerResult",
    "DAggerRound",
    "Demonstrations",
    "MixturePolicy",
    "SpaceSpec",
    "collect_demonstrations",
]
