"""Planners as policies: LQR, iLQR, MPC (casadi and sampling-based), MCTS and value iteration.

Every planner implements :class:`mbpg.Planner`: ``plan(obs) -> PlanResult`` and ``act(obs)``, the
first planned action, so it can be evaluated, compared and used as an expert like any policy.
Like the learners, each tunable planner takes its problem (model, costs, spaces) as arguments and its
tuning as a frozen config, ``config=`` (None: the config's defaults): :class:`MPCConfig`,
:class:`CEMConfig`, :class:`MPPIConfig`, :class:`ILQRConfig`, :class:`MCTSConfig`.
"""

import gymnasium as _gym

from mbpg.interfaces import Planner
from mbpg.results import PlanResult
from planners.finite_horizon_lqr import FiniteHorizonLQR
from planners.games import ConnectFour, ConnectFourEnv, GameState
from planners.ilqr import ILQR, ILQRConfig, ILQRSolution, QuadraticCost, pendulum_swing_up_cost
from planners.lqr import LQR, LQRResult
from planners.mcts import MCTS, MCTSConfig, SearchResult, visit_policy
from planners.mpc import MPC, MPCConfig, PlanningError, pendulum_swing_up_mpc, torch_mlp_to_casadi
from planners.sampling_mpc import CEM, MPPI, CEMConfig, MPPIConfig, SamplingMPCConfig, simulator_mpc
from planners.search_models import ContinuousModelSearch, DiscreteModelSearch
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
    "CEMConfig",
    "ILQRConfig",
    "MCTSConfig",
    "MPCConfig",
    "MPPIConfig",
    "SamplingMPCConfig",
    "pendulum_swing_up_cost",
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
