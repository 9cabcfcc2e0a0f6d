"""Planners as policies: LQR, iLQR, MPC (casadi and sampling-based), MCTS and value iteration.

Every planner implements :class:`mbpg.Planner`: ``plan(obs) -> PlanResult`` and ``act(obs)``, the
first planned action, so it can be evaluated, compared and used as an expert like any policy.
"""

import gymnasium as _gym

from mbpg.interfaces import Planner
from mbpg.results import PlanResult
from planners.games import ConnectFour, ConnectFourEnv, GameState
from planners.lqr import ILQR, LQR, FiniteHorizonLQR, ILQRSolution, LQRResult, QuadraticCost
from planners.mcts import MCTS, ContinuousModelSearch, DiscreteModelSearch, SearchResult, visit_policy
from planners.mpc import MPC, PlanningError, pendulum_swing_up_mpc, torch_mlp_to_casadi
from planners.sampling_mpc import CEM, MPPI, simulator_mpc
from planners.tabular import (
    TabularModel,
    ValueIteration,
    ValueIterationResult,
    discounted_occupancy,
    feature_expectations,
    policy_evaluation,
    value_iteration,
)

# Registered here, not in mbpg.envs: the layers depend one way (planners on mbpg, never back).
if "planners/ConnectFour-v0" not in _gym.registry:
    _gym.register("planners/ConnectFour-v0", entry_point="planners.games:ConnectFourEnv")

__all__ = [
    "CEM",
    "MCTS",
    "ConnectFour",
    "ConnectFourEnv",
    "ContinuousModelSearch",
    "DiscreteModelSearch",
    "GameState",
    "SearchResult",
    "visit_policy",
    "ILQR",
    "LQR",
    "MPC",
    "MPPI",
    "FiniteHorizonLQR",
    "ILQRSolution",
    "LQRResult",
    "PlanResult",
    "Planner",
    "PlanningError",
    "QuadraticCost",
    "pendulum_swing_up_mpc",
    "simulator_mpc",
    "torch_mlp_to_casadi",
    "TabularModel",
    "ValueIteration",
    "ValueIterationResult",
    "discounted_occupancy",
    "feature_expectations",
    "policy_evaluation",
    "value_iteration",
]
