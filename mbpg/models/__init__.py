"""Dynamics models, known and learned, and the ``ModelEnv`` that turns one into an environment.

Known: :class:`LinearModel`, :class:`CartPoleModel` (the NAC cart-pole), :class:`GymCartPoleModel`
(gymnasium's CartPole-v1 exactly), :class:`PendulumModel`
(gymnasium's Pendulum-v1 exactly) and :class:`MujocoModel` (any MuJoCo environment's simulator).
Learned: :class:`LinearRegressionModel` (ridge least squares) and :class:`EnsembleModel`
(probabilistic MLP ensemble, PETS/MBPO style), fitted on :class:`Transitions`.
Known task functions: :func:`task_functions` gives the reward, termination and state <->
observation maps of gymnasium's MuJoCo tasks (:data:`SUPPORTED_TASKS`) as a :class:`TaskFunctions`.
"""

from mbpg.models.cartpole import NAC_ACTION_COST, NAC_STATE_COST, CartPoleModel
from mbpg.models.ensemble import EnsembleModel
from mbpg.models.gym_cartpole import GymCartPoleModel
from mbpg.models.learned import LinearRegressionModel
from mbpg.models.linear import LinearModel
from mbpg.models.model_env import ModelEnv
from mbpg.models.mujoco_model import MujocoModel, UnstableSimulationError
from mbpg.models.mujoco_tasks import SUPPORTED_TASKS, TaskFunctions, task_functions
from mbpg.models.pendulum import PendulumModel, pendulum_reward
from mbpg.models.transitions import FitMetrics, Transitions

__all__ = [
    "NAC_ACTION_COST",
    "NAC_STATE_COST",
    "CartPoleModel",
    "EnsembleModel",
    "FitMetrics",
    "GymCartPoleModel",
    "LinearModel",
    "LinearRegressionModel",
    "ModelEnv",
    "MujocoModel",
    "PendulumModel",
    "pendulum_reward",
    "SUPPORTED_TASKS",
    "TaskFunctions",
    "Transitions",
    "UnstableSimulationError",
    "task_functions",
]
