"""Known reward, termination and state <-> observation maps of gymnasium's MuJoCo tasks, batched.

Model-based learners (PETS, Dyna, backpropagation through a model) and sampling planners need a
task's reward as a function of a transition. :func:`task_functions` reads a made gymnasium env
(its id, its constructor arguments from ``env.spec.kwargs`` over the env class's defaults, its
``dt`` and its ``MjModel``) and returns a :class:`TaskFunctions` with

* ``reward(obs [B, n], action [B, m], next_obs [B, n]) -> [B]`` and
  ``termination(obs, action, next_obs) -> bool [B]`` on observations;
* ``state_reward(state, action, next_state) -> [B]`` and ``state_termination(...) -> bool [B]`` on
  MuJoCo states ``state = concat(qpos [nq], qvel [nv])`` (the layout of
  :class:`~mbpg.models.MujocoModel`; gymnasium's MuJoCo tasks have no actuator activations);
* ``observe(state [B, nq + nv]) -> obs [B, n]`` and ``state_from_obs(obs [B, n]) -> state``.

Every function takes numpy arrays or torch tensors (all arguments of one call the same kind), any
number of leading batch axes (``[..., n]``; one row is ``[n]``), and returns the same kind, with
the dtype numpy's or torch's promotion of the inputs gives (float32 in, float32 out). The maths
is written once on a small set of operations (in :mod:`mbpg.models.mujoco_task_formulas`), so
the torch results are differentiable by autograd. Terminations and 0/1 alive bonuses are piecewise
constant: their gradient is zero where it exists. Tasks that never terminate (and tasks made
with ``terminate_when_unhealthy=False``) get an always-False ``termination``;
``TaskFunctions.can_terminate`` says which. All functions are ``functools.partial`` objects over
module-level functions and frozen parameter dataclasses, so they pickle.

The formulas are those of gymnasium's env files (``gymnasium/envs/mujoco/<task>_v5.py``), quoted in
each builder's docstring. What is exact and what is approximate, per task:

* **InvertedPendulum-v5** (``inverted_pendulum_v5.py``): the observation is the state; reward
  ``1`` while ``next_obs`` is finite and ``|next_obs[1]| <= 0.2``, else ``0`` (and terminated).
  Exact everywhere.
* **InvertedDoublePendulum-v5** (``inverted_double_pendulum_v5.py``): the observation is
  ``(x, sin th1, sin th2, cos th1, cos th2, clip(qvel, -10, 10), clip(qfrc_constraint[0], -10, 10))``.
  The env's reward and termination read the pole tip ``site_xpos`` after ``mj_step``; MuJoCo's RK4
  integrator leaves there the kinematics of its last Runge-Kutta stage, not of the final
  ``qpos``. Here the tip is the forward kinematics of the final ``qpos`` (the link lengths read
  from the model), so ``state_reward`` differs from the env's by that stage's offset (third order
  in the timestep for smooth motion, larger where a constraint acts) and ``state_termination``
  only within that offset of the ``y <= 1`` boundary; ``reward`` on observations in addition sees
  the velocity penalty through the clip. ``observe`` writes 0 for the constraint force (non-zero
  only while the cart is at its rail limit; it depends on the control and the solver, not on the
  state alone; :class:`~mbpg.models.MujocoModel` fills it in from MuJoCo's forward dynamics).
  ``state_from_obs``: angles via ``atan2`` (in ``(-pi, pi]``), velocities as clipped.
* **Reacher-v5** (``reacher_v5.py``): the observation is
  ``(cos th, sin th, target xy, qvel[:2], fingertip - target [:2])``; the last pair is, like the
  reward's distance, taken from the body positions that ``mj_step`` leaves (the last RK4 stage).
  ``reward`` reads that pair from ``next_obs`` and is exact; ``state_reward`` and ``observe``
  compute the fingertip from the final ``qpos`` and differ by the stage offset.
  ``state_from_obs``: ``th0`` via ``atan2``, the target's velocity (not observed) as 0, which is
  what the env's reset sets and the dynamics keep (no force acts on the target's joints).
* **Swimmer-v5**, **HalfCheetah-v5** (``swimmer_v5.py``, ``half_cheetah_v5.py``): reward
  ``forward_reward_weight (x' - x) / dt - ctrl_cost_weight |a|^2`` with ``x = qpos[0]``; never
  terminate. ``state_reward`` is exact. The default observation leaves out ``qpos[0]`` (and
  Swimmer's ``qpos[1]``): ``reward`` then estimates ``(x' - x) / dt`` by the mean of the x
  velocity ``qvel[0]`` in ``obs`` and ``next_obs`` (trapezoidal rule), approximate
  (``reward_is_exact=False``); with ``exclude_current_positions_from_observation=False`` it is
  exact. ``state_from_obs`` sets the hidden positions to 0 (the dynamics do not depend on them).
* **Hopper-v5**, **Walker2d-v5** (``hopper_v5.py``, ``walker2d_v5.py``): reward
  ``forward_reward_weight (x' - x) / dt + healthy_reward * healthy - ctrl_cost_weight |a|^2``,
  terminated when ``terminate_when_unhealthy`` and not healthy; healthy is ``z = qpos[1]`` and
  ``angle = qpos[2]`` strictly inside ``healthy_z_range`` and ``healthy_angle_range`` (Hopper also
  every entry of ``(qpos[2:], qvel)`` strictly inside ``healthy_state_range``). ``state_reward``
  and ``state_termination`` are exact. The observation clips ``qvel`` to ``[-10, 10]``: the x
  velocity estimate (as for HalfCheetah) sees the clipped value, Hopper's velocity check cannot
  see a velocity beyond a ``healthy_state_range`` bound that lies outside ``[-10, 10]`` (the
  default ``(-100, 100)``), and ``state_from_obs`` returns the clipped velocities.
* **Ant-v5** (``ant_v5.py``): reward ``forward_reward_weight * x velocity of the torso +
  healthy_reward * healthy - ctrl_cost_weight |a|^2 - contact_cost_weight |clip(cfrc_ext)|^2``,
  healthy is all of ``(qpos, qvel)`` finite and ``healthy_z_range[0] <= qpos[2] <=
  healthy_z_range[1]``. The contact forces ``cfrc_ext`` are not a function of the state: with
  ``include_cfrc_ext_in_observation=True`` (the default) ``reward`` takes the contact cost from
  ``next_obs``; ``state_reward`` leaves the contact cost out (approximate). The torso position
  is that of the free joint ``qpos[0:3]``; the env reads the body position after ``mj_step`` (the
  last RK4 stage, as for Reacher). ``observe`` writes 0 for the contact forces (filled in by
  :class:`~mbpg.models.MujocoModel`, as for InvertedDoublePendulum); ``state_from_obs``
  sets ``x, y`` to 0. Only ``main_body=1`` (the torso) is supported.

Options that change what the functions compute are honoured (weights, ranges,
``terminate_when_unhealthy``, ``frame_skip`` through ``dt``,
``exclude_current_positions_from_observation``, Ant's ``include_cfrc_ext_in_observation``); a
model (``xml_file``) whose joints or link geometry differ from what the formulas assume is refused
with a ``ValueError`` naming it.
"""

from __future__ import annotations

import functools
import inspect
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

import gymnasium
import mujoco
import numpy as np

from mbpg.models.mujoco_task_formulas import (
    _VEL_CLIP,
    _DoublePendulum,
    _dp_observe,
    _dp_reward,
    _dp_state_from_obs,
    _dp_state_reward,
    _dp_state_termination,
    _dp_state_tip,
    _dp_termination,
    _identity,
    _loco_observe,
    _loco_reward,
    _loco_state_from_obs,
    _loco_state_reward,
    _loco_state_termination,
    _loco_termination,
    _Locomotion,
    _never,
    _NumpyOps,
    _pendulum_reward,
    _pendulum_termination,
    _Reacher,
    _reacher_observe,
    _reacher_reward,
    _reacher_state_from_obs,
    _reacher_state_reward,
    _reacher_vec,
)

__all__ = ["SUPPORTED_TASKS", "TaskFunctions", "task_functions"]

#: gymnasium env modules -> the task id this module implements for them.
_MODULES = {
    "gymnasium.envs.mujoco.inverted_pendulum_v5": "InvertedPendulum-v5",
    "gymnasium.envs.mujoco.inverted_double_pendulum_v5": "InvertedDoublePendulum-v5",
    "gymnasium.envs.mujoco.reacher_v5": "Reacher-v5",
    "gymnasium.envs.mujoco.swimmer_v5": "Swimmer-v5",
    "gymnasium.envs.mujoco.half_cheetah_v5": "HalfCheetah-v5",
    "gymnasium.envs.mujoco.hopper_v5": "Hopper-v5",
    "gymnasium.envs.mujoco.walker2d_v5": "Walker2d-v5",
    "gymnasium.envs.mujoco.ant_v5": "Ant-v5",
}
#: The task ids :func:`task_functions` supports.
SUPPORTED_TASKS = tuple(_MODULES.values())


@dataclass(frozen=True)
class TaskFunctions:
    """The known functions of one gymnasium MuJoCo task, with the env's options (see the module).

    Attributes:
        env_id: the task, one of :data:`SUPPORTED_TASKS`.
        reward: ``reward(obs [B, n], action [B, m], next_obs [B, n]) -> [B]``.
        termination: ``termination(obs, action, next_obs) -> bool [B]`` (always False where
            ``can_terminate`` is False).
        state_reward: ``state_reward(state [B, nq + nv], action [B, m], next_state) -> [B]``.
        state_termination: ``state_termination(state, action, next_state) -> bool [B]``.
        observe: ``observe(state [B, nq + nv]) -> obs [B, n]``.
        state_from_obs: ``state_from_obs(obs [B, n]) -> state [B, nq + nv]``.
        reward_is_exact: ``reward`` equals the env's reward (to rounding) on every transition (and
            ``termination`` its ``terminated``).
        state_reward_is_exact: ``state_reward`` equals the env's reward on every transition (and
            ``state_termination`` its ``terminated``).
        can_terminate: whether the env can terminate with these options.
        obs_dim, action_dim, nq, nv: ``n``, ``m`` and the state layout (``state_dim = nq + nv``).
        dt: the env's ``dt`` (``timestep * frame_skip``).
        options: the constructor arguments the functions depend on, as the env was made (a
            dict; ``reset_noise_scale`` and the rendering options change none of the functions).
        note: what is approximate and what ``state_from_obs`` cannot recover.
    """

    env_id: str
    reward: Callable[[Any, Any, Any], Any]
    termination: Callable[[Any, Any, Any], Any]
    state_reward: Callable[[Any, Any, Any], Any]
    state_termination: Callable[[Any, Any, Any], Any]
    observe: Callable[[Any], Any]
    state_from_obs: Callable[[Any], Any]
    reward_is_exact: bool
    state_reward_is_exact: bool
    can_terminate: bool
    obs_dim: int
    action_dim: int
    nq: int
    nv: int
    dt: float
    options: Mapping[str, Any]
    note: str

    @property
    def state_dim(self) -> int:
        """``nq + nv``."""
        return self.nq + self.nv


# ----------------------------------------------------------------------------------------------
# Reading the env.


def _options(env: Any) -> dict[str, Any]:
    """The env's constructor arguments: its class's defaults updated with ``env.spec.kwargs``."""
    spec = env.spec
    if spec is None:
        raise ValueError(
            f"env: expected an env made with gymnasium.make (its spec holds the constructor "
            f"arguments), got a {type(env).__name__} with spec None; pass the env id and kwargs instead"
        )
    params = inspect.signature(type(env).__init__).parameters.values()
    options = {p.name: p.default for p in params if p.default is not inspect.Parameter.empty}
    options.update(spec.kwargs)
    return options


def _refuse_model(env_id: str, options: Mapping[str, Any], what: str) -> ValueError:
    return ValueError(
        f"{env_id}: the model (xml_file={options.get('xml_file')!r}) differs from the one the "
        f"functions assume: {what}"
    )


def _check_joint(model: mujoco.MjModel, index: int, kind: str, axis: tuple[float, ...], env_id: str, options):
    types = {"slide": mujoco.mjtJoint.mjJNT_SLIDE, "hinge": mujoco.mjtJoint.mjJNT_HINGE}
    kinds = {"free": mujoco.mjtJoint.mjJNT_FREE, **types}
    ok = model.njnt > index and int(model.jnt_type[index]) == int(kinds[kind])
    ok = ok and (kind == "free" or np.allclose(model.jnt_axis[index], axis))
    if not ok:
        raise _refuse_model(env_id, options, f"expected joint {index} to be a {kind} joint along {axis}")


def _check_dims(env: Any, env_id: str, options: Mapping[str, Any], nq: int, nv: int, nu: int, obs_dim: int):
    model = env.model
    if (model.nq, model.nv, model.nu, model.na) != (nq, nv, nu, 0):
        raise _refuse_model(
            env_id,
            options,
            f"expected (nq, nv, nu, na) = {(nq, nv, nu, 0)}, got {(model.nq, model.nv, model.nu, model.na)}",
        )
    shape = env.observation_space.shape
    if shape != (obs_dim,):
        raise _refuse_model(env_id, options, f"expected observations of shape ({obs_dim},), got {shape}")


def _check_kinematics(env: Any, env_id: str, options: Mapping[str, Any], formula, read) -> None:
    """Compare ``formula(state)`` with ``read(data)`` after ``mj_kinematics`` at random configurations
    (hinges anywhere on the circle, slides within 0.25 of 0)."""
    model = env.model
    data = mujoco.MjData(model)
    rng = np.random.default_rng(0)
    hinge = np.zeros(model.nq, dtype=bool)
    for j in range(model.njnt):
        if int(model.jnt_type[j]) == int(mujoco.mjtJoint.mjJNT_HINGE):
            hinge[model.jnt_qposadr[j]] = True
    for _ in range(4):
        data.qpos[:] = np.where(
            hinge, rng.uniform(-np.pi, np.pi, model.nq), rng.uniform(-0.25, 0.25, model.nq)
        )
        mujoco.mj_kinematics(model, data)
        state = np.concatenate([data.qpos, np.zeros(model.nv)])
        error = float(np.max(np.abs(formula(state) - read(data))))
        if not error <= 1e-9:
            raise _refuse_model(
                env_id,
                options,
                f"expected MuJoCo's forward kinematics within 1e-9, got an error of {error:.3g}",
            )


def _build_inverted_pendulum(env: Any, options: dict[str, Any]) -> TaskFunctions:
    """inverted_pendulum_v5.py: ``terminated = not isfinite(obs).all() or |obs[1]| > 0.2``,
    ``reward = int(not terminated)``; ``obs = (qpos, qvel)``."""
    env_id = "InvertedPendulum-v5"
    _check_dims(env, env_id, options, 2, 2, 1, 4)
    _check_joint(env.model, 1, "hinge", (0.0, 1.0, 0.0), env_id, options)
    return TaskFunctions(
        env_id=env_id,
        reward=functools.partial(_pendulum_reward),
        termination=functools.partial(_pendulum_termination),
        state_reward=functools.partial(_pendulum_reward, label="state"),
        state_termination=functools.partial(_pendulum_termination, label="state"),
        observe=functools.partial(_identity, name="state", dim=4),
        state_from_obs=functools.partial(_identity, name="obs", dim=4),
        reward_is_exact=True,
        state_reward_is_exact=True,
        can_terminate=True,
        obs_dim=4,
        action_dim=1,
        nq=2,
        nv=2,
        dt=float(env.dt),
        options={},
        note="InvertedPendulum-v5: the observation is the state; everything exact.",
    )


def _build_inverted_double_pendulum(env: Any, options: dict[str, Any]) -> TaskFunctions:
    """inverted_double_pendulum_v5.py: with ``(x, _, y) = site_xpos[0]`` (the tip),
    ``terminated = y <= 1``, ``reward = healthy_reward * (not terminated) - (0.01 x^2 + (y - 2)^2)
    - (1e-3 qvel[1]^2 + 5e-3 qvel[2]^2)``."""
    env_id = "InvertedDoublePendulum-v5"
    _check_dims(env, env_id, options, 3, 3, 1, 9)
    model = env.model
    _check_joint(model, 0, "slide", (1.0, 0.0, 0.0), env_id, options)
    _check_joint(model, 1, "hinge", (0.0, 1.0, 0.0), env_id, options)
    _check_joint(model, 2, "hinge", (0.0, 1.0, 0.0), env_id, options)
    if model.nsite < 1:
        raise _refuse_model(env_id, options, "expected a tip site")
    pole, pole2 = model.jnt_bodyid[1], model.jnt_bodyid[2]
    pivot = model.body_pos[model.jnt_bodyid[0]] + model.body_pos[pole]
    p = _DoublePendulum(
        x0=float(pivot[0]),
        z0=float(pivot[2]),
        l1=float(model.body_pos[pole2][2]),
        l2=float(model.site_pos[0][2]),
        healthy_reward=float(options["healthy_reward"]),
    )
    _check_kinematics(
        env,
        env_id,
        options,
        lambda s: np.array(_dp_state_tip(p, _NumpyOps, s)),
        lambda d: d.site_xpos[0][[0, 2]],
    )
    note = (
        "InvertedDoublePendulum-v5: the tip is the forward kinematics of the final qpos, the env's "
        "site_xpos is of the last RK4 stage (state_reward and the y <= 1 termination approximate to "
        "that offset); reward on observations also sees qvel clipped to [-10, 10]. observe writes 0 for "
        "the constraint force; state_from_obs gives angles in (-pi, pi] and the clipped velocities."
    )
    return TaskFunctions(
        env_id=env_id,
        reward=functools.partial(_dp_reward, p=p),
        termination=functools.partial(_dp_termination, p=p),
        state_reward=functools.partial(_dp_state_reward, p=p),
        state_termination=functools.partial(_dp_state_termination, p=p),
        observe=functools.partial(_dp_observe),
        state_from_obs=functools.partial(_dp_state_from_obs),
        reward_is_exact=False,
        state_reward_is_exact=False,
        can_terminate=True,
        obs_dim=9,
        action_dim=1,
        nq=3,
        nv=3,
        dt=float(env.dt),
        options={"healthy_reward": p.healthy_reward},
        note=note,
    )


def _build_reacher(env: Any, options: dict[str, Any]) -> TaskFunctions:
    """reacher_v5.py: ``reward = -|fingertip - target| * reward_dist_weight
    - |a|^2 * reward_control_weight`` (body positions), never terminates."""
    env_id = "Reacher-v5"
    _check_dims(env, env_id, options, 4, 4, 2, 10)
    model = env.model
    _check_joint(model, 0, "hinge", (0.0, 0.0, 1.0), env_id, options)
    _check_joint(model, 1, "hinge", (0.0, 0.0, 1.0), env_id, options)
    _check_joint(model, 2, "slide", (1.0, 0.0, 0.0), env_id, options)
    _check_joint(model, 3, "slide", (0.0, 1.0, 0.0), env_id, options)
    body0, body1 = model.jnt_bodyid[0], model.jnt_bodyid[1]
    try:
        tip, target = model.body("fingertip").id, model.body("target").id
    except KeyError as error:
        raise _refuse_model(env_id, options, "expected bodies 'fingertip' and 'target'") from error
    p = _Reacher(
        base_x=float(model.body_pos[body0][0]),
        base_y=float(model.body_pos[body0][1]),
        l1=float(model.body_pos[body1][0]),
        l2=float(model.body_pos[tip][0]),
        target_x=float(model.body_pos[target][0] - model.qpos0[2]),
        target_y=float(model.body_pos[target][1] - model.qpos0[3]),
        dz=float(model.body_pos[body0][2] + model.body_pos[body1][2] + model.body_pos[tip][2])
        - float(model.body_pos[target][2]),
        dist_weight=float(options["reward_dist_weight"]),
        ctrl_weight=float(options["reward_control_weight"]),
    )
    _check_kinematics(
        env,
        env_id,
        options,
        lambda s: np.append(_reacher_vec(p, _NumpyOps, s), p.dz),
        lambda d: d.xpos[tip] - d.xpos[target],
    )
    note = (
        "Reacher-v5: reward on observations is exact (the fingertip - target pair of next_obs); "
        "state_reward and observe compute the fingertip from the final qpos, the env from the body "
        "positions of the last RK4 stage (approximate to that offset). state_from_obs: th0 in "
        "(-pi, pi], the target's velocity (not observed) 0."
    )
    return TaskFunctions(
        env_id=env_id,
        reward=functools.partial(_reacher_reward, p=p),
        termination=functools.partial(_never, dim=10, action_dim=2),
        state_reward=functools.partial(_reacher_state_reward, p=p),
        state_termination=functools.partial(_never, dim=8, action_dim=2, label="state"),
        observe=functools.partial(_reacher_observe, p=p),
        state_from_obs=functools.partial(_reacher_state_from_obs),
        reward_is_exact=True,
        state_reward_is_exact=False,
        can_terminate=False,
        obs_dim=10,
        action_dim=2,
        nq=4,
        nv=4,
        dt=float(env.dt),
        options={"reward_dist_weight": p.dist_weight, "reward_control_weight": p.ctrl_weight},
        note=note,
    )


#: Per locomotion task: (nq, nv, nu, hidden positions when excluded, velocity clip, health,
#: root joints (index, kind, axis) the formulas rely on).
_LOCOMOTION = {
    "Swimmer-v5": (5, 5, 2, 2, None, "none", ((0, "slide", (1, 0, 0)), (1, "slide", (0, 1, 0)))),
    "HalfCheetah-v5": (9, 9, 6, 1, None, "none", ((0, "slide", (1, 0, 0)),)),
    "Hopper-v5": (6, 6, 3, 1, _VEL_CLIP, "hopper", ((0, "slide", (1, 0, 0)), (1, "slide", (0, 0, 1)))),
    "Walker2d-v5": (9, 9, 6, 1, _VEL_CLIP, "walker", ((0, "slide", (1, 0, 0)), (1, "slide", (0, 0, 1)))),
    "Ant-v5": (15, 14, 8, 2, None, "ant", ((0, "free", ()),)),
}


def _build_locomotion(env: Any, options: dict[str, Any], env_id: str) -> TaskFunctions:
    """swimmer/half_cheetah/hopper/walker2d/ant_v5.py ``step`` and ``_get_rew`` (see the module)."""
    nq, nv, nu, hidden, vel_clip, health, joints = _LOCOMOTION[env_id]
    exclude = bool(options["exclude_current_positions_from_observation"])
    skip = hidden if exclude else 0
    used: dict[str, Any] = {
        "forward_reward_weight": float(options["forward_reward_weight"]),
        "ctrl_cost_weight": float(options["ctrl_cost_weight"]),
        "exclude_current_positions_from_observation": exclude,
    }
    n_cfrc = 0
    extra: dict[str, Any] = {}
    if health != "none":
        used["healthy_reward"] = float(options["healthy_reward"])
        used["terminate_when_unhealthy"] = bool(options["terminate_when_unhealthy"])
        used["healthy_z_range"] = tuple(float(v) for v in options["healthy_z_range"])
        extra = {
            "healthy_reward": used["healthy_reward"],
            "terminate": used["terminate_when_unhealthy"],
            "z_range": used["healthy_z_range"],
        }
    if health in ("hopper", "walker"):
        used["healthy_angle_range"] = tuple(float(v) for v in options["healthy_angle_range"])
        extra["angle_range"] = used["healthy_angle_range"]
    if health == "hopper":
        used["healthy_state_range"] = tuple(float(v) for v in options["healthy_state_range"])
        extra["state_range"] = used["healthy_state_range"]
    if health == "ant":
        if options["main_body"] not in (1, "torso"):
            raise ValueError(
                f"{env_id}: main_body: expected 1 or 'torso' (the body of the free joint), got "
                f"{options['main_body']!r}"
            )
        used["contact_cost_weight"] = float(options["contact_cost_weight"])
        used["include_cfrc_ext_in_observation"] = bool(options["include_cfrc_ext_in_observation"])
        extra["contact_weight"] = used["contact_cost_weight"]
        if used["include_cfrc_ext_in_observation"]:
            n_cfrc = 6 * (env.model.nbody - 1)
    p = _Locomotion(
        nq=nq,
        nv=nv,
        nu=nu,
        skip=skip,
        vel_clip=vel_clip,
        n_cfrc=n_cfrc,
        dt=float(env.dt),
        forward_weight=used["forward_reward_weight"],
        ctrl_weight=used["ctrl_cost_weight"],
        health=health,
        **extra,
    )
    _check_dims(env, env_id, options, nq, nv, nu, p.obs_dim)
    for index, kind, axis in joints:
        _check_joint(env.model, index, kind, axis, env_id, options)
    can_terminate = health != "none" and used["terminate_when_unhealthy"]
    if health == "hopper":
        lo, hi = used["healthy_state_range"]
        clip_hides = lo < -_VEL_CLIP or hi > _VEL_CLIP  # a clipped velocity may pass a wider range
    else:
        clip_hides = False
    reward_is_exact = skip == 0 and not clip_hides and health != "ant"
    state_exact = health != "ant"
    note = _locomotion_note(env_id, skip, vel_clip, clip_hides, health, n_cfrc)
    return TaskFunctions(
        env_id=env_id,
        reward=functools.partial(_loco_reward, p=p),
        termination=functools.partial(_loco_termination, p=p)
        if can_terminate
        else functools.partial(_never, dim=p.obs_dim, action_dim=nu),
        state_reward=functools.partial(_loco_state_reward, p=p),
        state_termination=functools.partial(_loco_state_termination, p=p)
        if can_terminate
        else functools.partial(_never, dim=nq + nv, action_dim=nu, label="state"),
        observe=functools.partial(_loco_observe, p=p),
        state_from_obs=functools.partial(_loco_state_from_obs, p=p),
        reward_is_exact=reward_is_exact,
        state_reward_is_exact=state_exact,
        can_terminate=can_terminate,
        obs_dim=p.obs_dim,
        action_dim=nu,
        nq=nq,
        nv=nv,
        dt=p.dt,
        options=used,
        note=note,
    )


def _locomotion_note(
    env_id: str, skip: int, vel_clip: float | None, clip_hides: bool, health: str, n_cfrc: int
) -> str:
    """:attr:`TaskFunctions.note` of a locomotion task: what is approximate and what is not recovered."""
    notes = [f"{env_id}:"]
    if skip:
        notes.append(
            f"The observation leaves out qpos[:{skip}]: reward estimates (x' - x) / dt by the mean of "
            "qvel[0] in obs and next_obs (approximate); state_from_obs sets the hidden positions to 0."
        )
    else:
        notes.append("reward reads x from the observations.")
    if vel_clip is not None:
        notes.append(
            f"The observation clips qvel to [-{vel_clip:g}, {vel_clip:g}]: state_from_obs returns the "
            "clipped velocities"
            + (
                "; the healthy check on observations (termination, healthy reward) cannot see a velocity "
                "beyond a healthy_state_range bound outside the clip."
                if clip_hides
                else "."
            )
        )
    if health == "ant":
        notes.append(
            "The torso's x is qpos[0] of the free joint; the env reads the body position of the last "
            "RK4 stage (approximate). Contact forces are not a function of the state: state_reward "
            "leaves out the contact cost, "
            + (
                "reward takes it from next_obs"
                if n_cfrc
                else "and so does reward (no contact forces observed)"
            )
            + ", observe writes them as 0. The finiteness check on observations sees the observed entries."
        )
    if health != "ant":
        notes.append("state_reward and state_termination are exact.")
    return " ".join(n for n in notes if n)


def _unsupported(name: str) -> ValueError:
    return ValueError(f"env: expected one of the supported tasks ({', '.join(SUPPORTED_TASKS)}), got {name}")


def task_functions(env: Any, **kwargs: Any) -> TaskFunctions:
    """The :class:`TaskFunctions` of a made gymnasium MuJoCo env (or of ``gymnasium.make(env, **kwargs)``).

    Args:
        env: a ``gymnasium.Env`` made with ``gymnasium.make`` (wrappers allowed), or an env id;
            its options are read from ``env.spec.kwargs`` over the env class's defaults.
        kwargs: with an id only, the keyword arguments to make it with.

    Raises:
        ValueError: for an env that is not one of :data:`SUPPORTED_TASKS` (naming it and them), or
            a model whose layout the formulas do not fit (naming ``xml_file``).
    """
    if isinstance(env, str):
        try:
            spec = gymnasium.spec(env)
        except gymnasium.error.Error as error:
            raise _unsupported(repr(env)) from error
        module = str(spec.entry_point).split(":")[0] if isinstance(spec.entry_point, str) else ""
        if module not in _MODULES:
            raise _unsupported(repr(env))
        made = gymnasium.make(env, **kwargs)
        try:
            return task_functions(made)
        finally:
            made.close()
    if kwargs:
        raise TypeError(f"kwargs: only with an env id, got an env and kwargs {sorted(kwargs)}")
    if not isinstance(env, gymnasium.Env):
        raise TypeError(f"env: expected a gymnasium.Env or an env id, got {type(env).__name__}")
    inner = env.unwrapped
    module = type(inner).__module__
    if module not in _MODULES:
        name = inner.spec.id if inner.spec is not None else type(inner).__name__
        raise _unsupported(repr(name))
    env_id = _MODULES[module]
    options = _options(inner)
    if env_id == "InvertedPendulum-v5":
        return _build_inverted_pendulum(inner, options)
    if env_id == "InvertedDoublePendulum-v5":
        return _build_inverted_double_pendulum(inner, options)
    if env_id == "Reacher-v5":
        return _build_reacher(inner, options)
    return _build_locomotion(inner, options, env_id)
