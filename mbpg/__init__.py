"""mbpg: model-based and model-free policy gradients on one set of interfaces."""

from mbpg.interfaces import (
    DeterministicPolicy,
    DynamicsModel,
    Learner,
    Planner,
    Policy,
    StochasticPolicy,
    capabilities,
)
from mbpg.results import Curve, PlanResult, TrainResult, UpdateMetrics

__version__ = "0.1.0"
