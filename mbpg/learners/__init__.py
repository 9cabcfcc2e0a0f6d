"""Learners: each improves a policy from experience through ``learn(env, total_steps=...)``.

Every learner shares the loop of :class:`~mbpg.learners.base.BatchLearner` and keeps its maths in
one file, citing the paper and equation it implements.
"""

from mbpg.learners.base import BatchLearner, NonFiniteUpdateError
from mbpg.learners.likelihood_ratio import GPOMDP, LikelihoodRatioConfig, Reinforce

ReinforceConfig = LikelihoodRatioConfig
GPOMDPConfig = LikelihoodRatioConfig

__all__ = [
    "GPOMDP",
    "BatchLearner",
    "GPOMDPConfig",
    "LikelihoodRatioConfig",
    "NonFiniteUpdateError",
    "Reinforce",
    "ReinforceConfig",
]
