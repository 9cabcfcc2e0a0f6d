"""The library's seed environments, registered with gymnasium under the ``mbpg/`` namespace.

Importing this package registers every id (once; re-importing or reloading is harmless)::

    import gymnasium, mbpg.envs
    env = gymnasium.make("mbpg/LinearQuadratic-v0", preset="cartpole")
    vec = gymnasium.make_vec("mbpg/LinearQuadratic-v0", num_envs=64, preset="scalar")

The environments manage their own horizons (truncation), so no ``TimeLimit`` wrapper is added.
"""

from __future__ import annotations

import gymnasium as gym

from mbpg.envs.apprenticeship_gridworld import ApprenticeshipGridworldEnv
from mbpg.envs.cartpole import NACCartPoleEnv
from mbpg.envs.continuous_bandit import ContinuousBanditEnv, ContinuousBanditVectorEnv
from mbpg.envs.gridworld import AliasedGridworldEnv
from mbpg.envs.linear_quadratic import (
    PRESETS,
    LinearQuadraticEnv,
    LinearQuadraticVectorEnv,
    LQProblem,
    linear_quadratic_preset,
)
from mbpg.envs.rock_paper_scissors import RockPaperScissorsEnv
from mbpg.envs.two_state import TwoStateEnv

_ENVS = {
    "mbpg/LinearQuadratic-v0": (
        "mbpg.envs.linear_quadratic:LinearQuadraticEnv",
        "mbpg.envs.linear_quadratic:LinearQuadraticVectorEnv",
        "linear-quadratic regulation, x' = Ax + Bu + w, reward -(x'Qx + u'Ru); presets "
        "'scalar' and 'cartpole' (NAC cart-pole linearisation); batched vector env",
    ),
    "mbpg/TwoState-v0": (
        "mbpg.envs.two_state:TwoStateEnv",
        None,
        "Kakade's two-state MDP (stay/switch, rewards 1 and 2): the vanilla-gradient plateau",
    ),
    "mbpg/AliasedGridworld-v0": (
        "mbpg.envs.gridworld:AliasedGridworldEnv",
        None,
        "Silver's aliased gridworld: wall features only, two grey cells look alike",
    ),
    "mbpg/RockPaperScissors-v0": (
        "mbpg.envs.rock_paper_scissors:RockPaperScissorsEnv",
        None,
        "iterated rock-paper-scissors against a fixed or reactive opponent",
    ),
    "mbpg/NACCartPole-v0": (
        "mbpg.envs.cartpole:NACCartPoleEnv",
        None,
        "Peters & Schaal's nonlinear cart-pole, 60 Hz, continuous force, quadratic cost",
    ),
    "mbpg/ApprenticeshipGridworld-v0": (
        "mbpg.envs.apprenticeship_gridworld:ApprenticeshipGridworldEnv",
        None,
        "Abbeel & Ng's gridworld: 128x128 cells, 64 macrocell features, 30% action noise, sparse reward",
    ),
    "mbpg/ContinuousBandit-v0": (
        "mbpg.envs.continuous_bandit:ContinuousBanditEnv",
        "mbpg.envs.continuous_bandit:ContinuousBanditVectorEnv",
        "Silver et al. 2014's continuous bandit: one step, cost (a - a*)'C(a - a*), a* = 4*1",
    ),
}


def registered_ids() -> list[str]:
    """The ids of the library's environments, in a fixed order."""
    return list(_ENVS)


def describe(env_id: str) -> str:
    """A one-line description of ``env_id`` (one of :func:`registered_ids`)."""
    if env_id not in _ENVS:
        raise ValueError(f"env_id: expected one of {registered_ids()}, got {env_id!r}")
    return _ENVS[env_id][2]


def register_all() -> None:
    """Register every id with gymnasium, skipping those already registered."""
    for env_id, (entry_point, vector_entry_point, _) in _ENVS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, vector_entry_point=vector_entry_point)


register_all()

__all__ = [
    "ApprenticeshipGridworldEnv",
    "ContinuousBanditEnv",
    "ContinuousBanditVectorEnv",
    "PRESETS",
    "AliasedGridworldEnv",
    "LQProblem",
    "LinearQuadraticEnv",
    "LinearQuadraticVectorEnv",
    "NACCartPoleEnv",
    "RockPaperScissorsEnv",
    "TwoStateEnv",
    "describe",
    "linear_quadratic_preset",
    "register_all",
    "registered_ids",
]
