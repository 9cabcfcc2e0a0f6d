"""Dynamics models, known and learned, and the ``ModelEnv`` that turns one into an environment.

Known: :class:`LinearModel`, :class:`CartPoleModel` (the NAC cart-pole), :class:`GymCartPoleModel`
(gymnasium's CartPole-v1 exactly), :class:`PendulumModel`
(gymnasium's Pendulum-v1 exactly) and :class:`MujocoModel` (any MuJoCo environment's simulator).
"""

from mbpg.models.cartpole import NAC_ACTION_COST, NAC_STATE_COST, CartPoleModel
from mbpg.models.gym_cartpole import GymCartPoleModel
from mbpg.models.linear import LinearModel
from mbpg.models.model_env import ModelEnv
from mbpg.models.mujoco_model import MujocoModel, UnstableSimulationError
from mbpg.models.pendulum import PendulumModel

__all__ = [
    "NAC_ACTION_COST",
    "NAC_STATE_COST",
    "CartPoleModel",
    "GymCartPoleModel",
    "LinearModel",
    "ModelEnv",
    "MujocoModel",
    "PendulumModel",
    "UnstableSimulationError",
]
