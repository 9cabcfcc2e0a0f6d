"""mbpg: model-based and model-free policy gradients, planners and imitation on one set of interfaces.

``import mbpg`` registers the seed environments (``mbpg/LinearQuadratic-v0``, ...) with gymnasium.
"""

from mbpg import envs  # noqa: F401  (registers the mbpg/ environment ids)
from mbpg.experiment import Comparison, JobFailure, JobsFailed, compare, run_jobs, shared_workers
from mbpg.interfaces import (
    DeterministicPolicy,
    DynamicsModel,
    Learner,
    Planner,
    Policy,
    StochasticPolicy,
    capabilities,
)
from mbpg.logger import Logger
from mbpg.results import Curve, PlanResult, TrainResult, UpdateMetrics
from mbpg.rollout import Batch, Episodes, Evaluation, Sampler, collect, evaluate

__version__ = "0.1.0"

__all__ = [
    "Batch",
    "Comparison",
    "Curve",
    "DeterministicPolicy",
    "DynamicsModel",
    "Episodes",
    "Evaluation",
    "JobFailure",
    "JobsFailed",
    "Learner",
    "Logger",
    "PlanResult",
    "Planner",
    "Policy",
    "Sampler",
    "StochasticPolicy",
    "TrainResult",
    "UpdateMetrics",
    "capabilities",
    "collect",
    "compare",
    "evaluate",
    "run_jobs",
    "shared_workers",
]
