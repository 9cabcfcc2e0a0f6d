"""Dynamics models: known (linear, cart-pole) and the ``ModelEnv`` that turns one into an env."""

from mbpg.models.cartpole import NAC_ACTION_COST, NAC_STATE_COST, CartPoleModel
from mbpg.models.linear import LinearModel
from mbpg.models.model_env import ModelEnv

__all__ = ["CartPoleModel", "LinearModel", "ModelEnv", "NAC_ACTION_COST", "NAC_STATE_COST"]
