"""Planners as policies: LQR, MPC and MCTS.

Every planner implements :class:`mbpg.Planner`: ``plan(obs) -> PlanResult`` and ``act(obs)``, the
first planned action, so it can be evaluated, compared and used as an expert like any policy.
"""

from mbpg.interfaces import Planner
from mbpg.results import PlanResult
from planners.lqr import ILQR, LQR, FiniteHorizonLQR, ILQRSolution, LQRResult, QuadraticCost

__all__ = ["ILQR", "LQR", "FiniteHorizonLQR", "ILQRSolution", "LQRResult", "PlanResult", "Planner", "QuadraticCost"]
