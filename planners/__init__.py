"""Planners as policies: LQR, iLQR, MPC (casadi/ipopt and sampling-based) and MCTS.

Every planner implements :class:`mbpg.Planner`: ``plan(obs) -> PlanResult`` and ``act(obs)``, the
first planned action, so it can be evaluated, compared and used as an expert like any policy.
"""

from mbpg.interfaces import Planner
from mbpg.results import PlanResult
from planners.lqr import ILQR, LQR, FiniteHorizonLQR, ILQRSolution, LQRResult, QuadraticCost
from planners.mpc import MPC, PlanningError, pendulum_swing_up_mpc, torch_mlp_to_casadi
from planners.sampling_mpc import CEM, MPPI

__all__ = [
    "CEM",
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
    "torch_mlp_to_casadi",
]
