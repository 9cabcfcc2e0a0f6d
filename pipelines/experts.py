"""Experts for any task: a planner by name, a user's policy, or a file of demonstrations.

The imitate-then-refine pipeline and the model-free against model-based comparison both need "a
planner that knows the model" for the task at hand. :func:`make_expert` builds one by name:

* ``"lqr"``: the Riccati feedback of a linear-quadratic environment (``env.unwrapped.riccati()``), or
  LQR on the MuJoCo simulator linearised with ``mjd_transitionFD`` around a rest point, for a MuJoCo
  task whose observation is its state and whose goal is to stay at that rest point (the balance
  tasks: InvertedPendulum-v5). A task with no linearisable model is refused.
* ``"mpc"``: nonlinear MPC with casadi (SQP or ipopt) on a known model written in casadi: Pendulum-v1's
  swing-up (:func:`planners.pendulum_swing_up_mpc`).
* ``"mppi"``, ``"cem"``: sampling MPC (Williams et al. 2017; Chua et al. 2018) on a known model:
  the MuJoCo simulator itself for every MuJoCo task the library knows the reward of
  (:func:`planners.simulator_mpc`), Pendulum-v1's analytic model, or the model of a linear-quadratic
  environment.

``options`` set fields of the planner's config (:class:`planners.MPCConfig`,
:class:`planners.MPPIConfig`, :class:`planners.CEMConfig`: ``horizon``, ``num_samples``, ...; for
``"mpc"`` also ``energy_weight``): a planner with a short horizon or few samples is a weaker, cheaper
expert, the stand-in for a demonstrator with limited foresight or compute.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

#: The planner names :func:`make_expert` knows.
EXPERT_NAMES = ("lqr", "mpc", "mppi", "cem")

#: The options of ``"mpc"`` that are not :class:`planners.MPCConfig` fields (the swing-up's cost).
MPC_KEYWORDS = ("energy_weight",)

# InvertedPendulum-v5's pole geom leans 1 mm over 0.6 m: the upright rest is at theta = -atan(1/600).
_INVERTED_PENDULUM_UPRIGHT = -math.atan(1.0 / 600.0)

#: LQR rest points and weights of the MuJoCo balance tasks: env id -> (x_eq, Q diagonal, R diagonal).
LQR_TASKS: dict[str, tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]] = {
    "InvertedPendulum-v5": ((0.0, _INVERTED_PENDULUM_UPRIGHT, 0.0, 0.0), (1.0, 1.0, 0.1, 0.1), (0.1,)),
}


def env_name(env: gym.Env) -> str:
    """The registered id of ``env`` (``spec.id``), else its class name."""
    return env.spec.id if env.spec is not None else type(env.unwrapped).__name__


def make_env(env_id: str, env_kwargs: Mapping[str, Any]) -> gym.Env:
    """``gymnasium.make(env_id, **env_kwargs)``; an unknown id or option raises ``ValueError`` naming it."""
    try:
        return gym.make(env_id, **env_kwargs)
    except gym.error.Error as exc:
        raise ValueError(f"env_id: cannot make {env_id!r} with {dict(env_kwargs)}: {exc}") from None
    except TypeError as exc:
        raise ValueError(f"env_kwargs: {env_id!r} does not take {dict(env_kwargs)}: {exc}") from None


def is_mujoco(env: gym.Env) -> bool:
    """Whether ``env`` is a gymnasium MuJoCo environment (its ``unwrapped.model`` an ``MjModel``)."""
    import mujoco

    return isinstance(getattr(env.unwrapped, "model", None), mujoco.MjModel)


def _lqr(env: gym.Env, options: Mapping[str, Any]) -> Any:
    base = env.unwrapped
    name = env_name(env)
    if callable(getattr(base, "riccati", None)):
        from mbpg.policies import LinearFeedbackPolicy

        if options:
            raise ValueError(f"expert_options: the Riccati expert takes no options, got {sorted(options)}")
        K, _ = base.riccati()
        return LinearFeedbackPolicy(env.observation_space, env.action_space, feedback_gain=K)
    if is_mujoco(env) and name in LQR_TASKS:
        from mbpg.models import MujocoModel
        from planners import LQR

        x_eq, q, r = LQR_TASKS[name]
        # mjd_transitionFD refuses RK4 (InvertedPendulum ships with it): A, B are then the Euler
        # step's, a slightly different discretisation than the env's.
        model = MujocoModel.from_env(env, linearize_integrator="euler")
        return LQR.from_env(
            env, np.diag(q), np.diag(r), model=model, x_eq=np.asarray(x_eq), u_eq=np.zeros(len(r)), **options
        )
    raise ValueError(
        f"expert: 'lqr' needs a linear-quadratic environment (mbpg/LinearQuadratic-v0) or a MuJoCo balance "
        f"task ({', '.join(LQR_TASKS)}), got {name!r}; {_what_works(env)}"
    )


def _what_works(env: gym.Env) -> str:
    """The experts that can work on ``env``, for a refusal's message."""
    mine = "your own expert Policy or a .npz of Demonstrations"
    if not isinstance(env.action_space, spaces.Box):
        return f"sampling MPC needs continuous actions ({env.action_space}): pass {mine}"
    if is_mujoco(env):
        return f"use 'mppi' or 'cem' (sampling MPC on the simulator), or {mine}"
    try:
        _known_model(env)
    except ValueError:
        return f"pass {mine}"
    return f"use 'mppi' or 'cem' (sampling MPC on the known model), or {mine}"


def _mpc(env: gym.Env, options: Mapping[str, Any]) -> Any:
    if env_name(env) != "Pendulum-v1":
        raise ValueError(
            f"expert: 'mpc' (casadi) needs a model written in casadi: Pendulum-v1, got "
            f"{env_name(env)!r}; {_what_works(env)}"
        )
    from planners import MPCConfig, pendulum_swing_up_mpc

    config, rest = _config_and_rest(MPCConfig, options, MPC_KEYWORDS)
    return pendulum_swing_up_mpc(
        config=config, observation_space=env.observation_space, action_space=env.action_space, **rest
    )


def _sampling(env: gym.Env, method: str, options: Mapping[str, Any], seed: int) -> Any:
    from planners import CEM, MPPI, CEMConfig, MPPIConfig

    if not isinstance(env.action_space, spaces.Box):
        raise ValueError(
            f"expert: {method!r} samples continuous action sequences; {env_name(env)!r} has "
            f"{env.action_space}"
        )
    config_cls = CEMConfig if method == "cem" else MPPIConfig
    if is_mujoco(env):
        from planners import simulator_mpc
        from planners.sampling_mpc import SIMULATOR_DEFAULTS

        config, _ = _config_and_rest(config_cls, {**SIMULATOR_DEFAULTS, "seed": seed, **options}, ())
        return simulator_mpc(env, method, config)
    model = _known_model(env)
    defaults: dict[str, Any] = {"horizon": 20, "num_samples": 200, "iterations": 3 if method == "cem" else 1}
    config, _ = _config_and_rest(config_cls, {**defaults, "seed": seed, **options}, ())
    cls = CEM if method == "cem" else MPPI
    return cls(model, config, observation_space=env.observation_space, action_space=env.action_space)


def _config_and_rest(
    config_cls: Any, options: Mapping[str, Any], keywords: tuple[str, ...]
) -> tuple[Any, dict[str, Any]]:
    """``options`` split into ``config_cls(**fields)`` and the planner's other ``keywords``; any other
    name raises ``ValueError`` listing what the planner takes."""
    from dataclasses import fields

    names = {f.name for f in fields(config_cls)}
    unknown = sorted(set(options) - names - set(keywords))
    if unknown:
        raise ValueError(
            f"expert_options: {unknown} are not options of this planner; expected fields of "
            f"{config_cls.__name__} ({', '.join(sorted(names))})"
            + (f" or {', '.join(keywords)}" if keywords else "")
        )
    config = config_cls(**{k: v for k, v in options.items() if k in names})
    return config, {k: v for k, v in options.items() if k not in names}


def _known_model(env: gym.Env) -> Any:
    """A model with ``step``, ``reward`` and ``state_from_obs`` for the non-MuJoCo tasks the library knows."""
    name = env_name(env)
    if name == "Pendulum-v1":
        from mbpg.models import PendulumModel

        return PendulumModel(gravity=float(getattr(env.unwrapped, "g", 10.0)))
    problem = getattr(env.unwrapped, "problem", None)
    if problem is not None and hasattr(problem, "Q"):
        from mbpg.models import LinearModel

        return LinearModel(problem.A, problem.B, Q=problem.Q, R=problem.R)
    raise ValueError(
        f"expert: sampling MPC needs a known model of {name!r}: the library has the MuJoCo simulator, "
        "Pendulum-v1's and the linear-quadratic environments'; pass your own expert policy instead"
    )


def make_expert(env: gym.Env, name: str, *, seed: int = 0, options: Mapping[str, Any] | None = None) -> Any:
    """The planner ``name`` (one of :data:`EXPERT_NAMES`) for ``env`` (a made gymnasium env), a Policy.

    ``options`` are fields of the planner's config (for ``"mppi"``/``"cem"``: ``horizon``,
    ``num_samples``, ``iterations``, ...; ``seed`` defaults to ``seed``). Raises ``ValueError`` naming
    the task and what would work where the planner cannot be built for it, or an unknown option.
    """
    options = dict(options or {})
    if name == "lqr":
        return _lqr(env, options)
    if name == "mpc":
        return _mpc(env, options)
    if name in ("mppi", "cem"):
        return _sampling(env, name, options, seed)
    raise ValueError(f"expert: expected one of {EXPERT_NAMES}, a Policy or a .npz file, got {name!r}")


def check_expert_fits(expert: Any, env: gym.Env) -> None:
    """Refuse an expert policy whose spaces differ from ``env``'s (one line naming both)."""
    if not callable(getattr(expert, "act", None)):
        raise TypeError(
            f"expert: expected a Policy (act(obs) -> action), a planner name {EXPERT_NAMES} or a .npz "
            f"file of Demonstrations, got {type(expert).__name__}"
        )
    for what in ("observation_space", "action_space"):
        theirs, ours = getattr(expert, what, None), getattr(env, what)
        if theirs is None:
            raise TypeError(f"expert: {type(expert).__name__} has no {what}; a Policy needs one")
        if not _same_space(theirs, ours):
            raise ValueError(f"expert: its {what} {theirs} differs from {env_name(env)}'s {ours}")


def _same_space(a: Any, b: Any) -> bool:
    if type(a) is not type(b):
        return False
    if isinstance(a, spaces.Box):
        return a.shape == b.shape and np.allclose(a.low, b.low) and np.allclose(a.high, b.high)
    if isinstance(a, spaces.Discrete):
        return a.n == b.n and a.start == b.start
    return a == b


@dataclass(frozen=True)
class ExpertSpec:
    """What the jobs of a pipeline need to rebuild the expert in their own process: a planner name
    with its options, a picklable policy object, or a file of demonstrations (no policy to run)."""

    name: str | None = None
    """A planner name of :data:`EXPERT_NAMES`, or None."""
    options: Mapping[str, Any] = field(default_factory=dict)
    """The planner's keywords."""
    policy: Any = None
    """A user's expert policy (picklable for the process and ray runners), or None."""
    demonstrations: Path | None = None
    """A ``.npz`` file of :class:`imitation.Demonstrations`, or None."""
    label: str = "expert"
    """How the expert is named in curves and tables."""

    @classmethod
    def parse(cls, expert: Any, *, options: Mapping[str, Any] | None = None) -> ExpertSpec:
        """An expert given as a planner name, a path to a ``.npz`` of demonstrations, or a Policy."""
        options = dict(options or {})
        if isinstance(expert, (str, Path)) and str(expert).endswith(".npz"):
            path = Path(expert)
            if not path.is_file():
                raise ValueError(f"expert: {str(path)!r} is not a file of demonstrations")
            if options:
                raise ValueError(
                    f"expert_options: a file of demonstrations takes none, got {sorted(options)}"
                )
            return cls(demonstrations=path.resolve(), label=f"demonstrations ({path.name})")
        if isinstance(expert, str):
            if expert not in EXPERT_NAMES:
                raise ValueError(
                    f"expert: expected one of {EXPERT_NAMES}, a path to a .npz file of demonstrations or a "
                    f"Policy, got {expert!r}"
                )
            shown = "".join(f", {k}={v}" for k, v in sorted(options.items()))
            return cls(name=expert, options=options, label=f"expert ({expert.upper()}{shown})")
        if options:
            raise ValueError(f"expert_options: only a planner name takes options, got {sorted(options)}")
        if not callable(getattr(expert, "act", None)):
            raise TypeError(
                f"expert: expected a planner name {EXPERT_NAMES}, a .npz path or a Policy, got "
                f"{type(expert).__name__}"
            )
        label = getattr(expert, "name", None) or type(expert).__name__
        return cls(policy=expert, label=f"expert ({label})")

    def build(self, env: gym.Env, seed: int) -> Any:
        """The expert policy for ``env`` (None for a file of demonstrations)."""
        if self.name is not None:
            return make_expert(env, self.name, seed=seed, options=self.options)
        return self.policy
