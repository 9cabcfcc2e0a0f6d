"""The MuJoCo simulator itself as a :class:`~mbpg.interfaces.DynamicsModel`.

Any ``mujoco.MjModel`` (in particular the one inside a gymnasium MuJoCo environment) becomes a
batched one-step model on states

    state = concat(qpos [nq], qvel [nv], act [na])        (state_dim = nq + nv + na)

(``act`` is empty for models without actuator dynamics, e.g. every gymnasium MuJoCo task). One
:meth:`MujocoModel.step` sets an ``MjData`` to the given state, applies the control and calls
``mujoco.mj_step`` ``frame_skip`` times, as gymnasium's ``MujocoEnv.do_simulation`` does; with the
env's ``frame_skip`` it reproduces the env's transition from the same state.

What the state does *not* contain (see MuJoCo's "Simulation state" documentation, ``mjtState``):
``time``, the constraint solver's warm start ``qacc_warmstart``, ``mocap`` poses and plugin state.
Each step starts from ``mj_resetData`` (zero warm start, the clock at a fixed time: see Batched
rollouts), so ``step`` is a function of ``(state, action)`` alone. Models without active
constraints (InvertedPendulum away from its joint limits) do not use the warm start and agree with
the env bit for bit; with contacts (HalfCheetah) the iterative constraint solver starts elsewhere
and agrees only to its tolerance.

Faults are never silent. MuJoCo does not raise on an unstable simulation: it counts a warning in
``data.warning`` (bad ``qpos``/``qvel``/``qacc``, NaN control, full contact buffer, ...) and
*resets the state*, after which the step would return a plausible-looking but wrong state. Every
step checks the warning counters: ``on_warning="raise"`` (default) raises
:class:`UnstableSimulationError`, ``on_warning="nan"`` returns NaN for the affected rows (so
rollouts can cut there) and says which in :attr:`MujocoModel.last_warnings`.

Batched rollouts. :meth:`MujocoModel.rollout` rolls ``B`` open-loop action sequences ``[B, H, nu]``
from ``B`` states through the simulator in one call of MuJoCo's ``mujoco.rollout`` (C, optionally
on ``nthread`` threads with one ``MjData`` each), each control held for ``frame_skip`` sub-steps
and every ``frame_skip``-th state returned: ``[B, H, state_dim]``. A rollout is one simulation, so
the solver's warm start carries over from step to step as in the env (``H`` calls of ``step``
restart it each time); away from active constraints both agree with the env bit for bit.
:meth:`step` is the rollout with ``H = 1``. ``mujoco.rollout`` reports no warnings: it stops a
rollout at the first warning and repeats the last state. The model reads them off the simulation
clock instead: each rollout starts at ``time = 16 timestep`` (MuJoCo's dynamics do not read the
time, user callbacks and plugins aside),
a warning that resets the state sets the clock back to at most one timestep, one that does not
stops it, and one extra sub-step after the last reveals a warning in that one. The rows so flagged
are replayed in Python, up to their first warning, to name it (``on_warning`` then applies as in
:meth:`step`). Models with actuator or sensor delays (``mjSTATE_HISTORY``, whose samples are stamped
with the time) roll out in Python, row by row, as do calls of fewer than 4 (rows x steps), where
that costs less than a ``mujoco.rollout`` call; the Python rollout is the same simulation.

Linearisation uses ``mujoco.mjd_transitionFD`` (centred finite differences of ``mj_step``), chained
over the ``frame_skip`` sub-steps. ``mjd_transitionFD`` refuses the RK4 integrator, which
InvertedPendulum-v5 and InvertedDoublePendulum-v5 ship with. For such a model :meth:`linearize`
raises, naming the integrator, unless ``linearize_integrator=`` names a supported one
(``"euler"``, ``"implicit"``, ``"implicitfast"``): then A and B are the Jacobians of *that*
integrator's step, a different discretisation than the one ``step`` (and the env) uses; the model
records it in :attr:`MujocoModel.linearization_integrator`.

Rewards. Made with :meth:`MujocoModel.from_env` for an environment whose reward is a function of
``(state, action, next_state)`` and is implemented here (:data:`REWARD_ENVS`), the model has
``reward(state, action, next_state) -> [B]``, the env's own formula with the env's weights:

* InvertedPendulum-v5: ``1`` while the next state is finite and ``|qpos[1]| <= 0.2`` (the pole's
  hinge angle), else ``0`` (the env terminates there);
* HalfCheetah-v5: ``forward_reward_weight (qpos'[0] - qpos[0]) / dt - ctrl_cost_weight |u|^2`` with
  ``dt = timestep * frame_skip``; ``qpos[0]`` (the x position the observation leaves out) is in the
  state, and the control cost is of the action as given, before MuJoCo clamps it to ``ctrlrange``,
  as in the env.

For any other environment (or a bare ``MjModel``) the model has no ``reward`` attribute, so
``capabilities(model)`` does not list it, and ``model.reward`` raises an ``AttributeError`` that
names the environment and the supported ones.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from mbpg.models.linear import check_pair, unbatch

_INTEGRATORS = {
    "euler": mujoco.mjtIntegrator.mjINT_EULER,
    "rk4": mujoco.mjtIntegrator.mjINT_RK4,
    "implicit": mujoco.mjtIntegrator.mjINT_IMPLICIT,
    "implicitfast": mujoco.mjtIntegrator.mjINT_IMPLICITFAST,
}
_INTEGRATOR_NAMES = {int(v): k for k, v in _INTEGRATORS.items()}
_WARNING_NAMES = [
    mujoco.mjtWarning(i).name.removeprefix("mjWARN_") for i in range(int(mujoco.mjtWarning.mjNWARNING))
]
ON_WARNING = ("raise", "nan")
_FULLPHYSICS = int(mujoco.mjtState.mjSTATE_FULLPHYSICS)
_HISTORY = int(mujoco.mjtState.mjSTATE_HISTORY)
#: Rollouts start the clock at this many timesteps, so that a warning's reset (the clock back to at
#: most one timestep) is told apart from a step (see the module docstring).
_CLOCK_START_STEPS = 16
#: Rollouts of fewer (rows x steps) than this run in Python, where the call costs less than mujoco.rollout's.
_C_ROLLOUT_MIN_STEPS = 4


def _inverted_pendulum_v5_reward(model: MujocoModel, env: Any) -> Any:
    """inverted_pendulum_v5.py: ``reward = int(not terminated)``, ``terminated`` on the new observation."""

    def reward(state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> np.ndarray:
        alive = np.isfinite(next_state).all(-1) & ~(np.abs(next_state[:, 1]) > 0.2)
        return alive.astype(np.float64)

    return reward


def _half_cheetah_v5_reward(model: MujocoModel, env: Any) -> Any:
    """half_cheetah_v5.py: forward velocity of ``qpos[0]`` over the frame-skipped step, minus control cost."""
    forward_weight = float(env._forward_reward_weight)
    ctrl_weight = float(env._ctrl_cost_weight)
    dt = model.model.opt.timestep * model.frame_skip  # the env's dt property, computed the same way

    def reward(state: np.ndarray, action: np.ndarray, next_state: np.ndarray) -> np.ndarray:
        x_velocity = (next_state[:, 0] - state[:, 0]) / dt
        return forward_weight * x_velocity - ctrl_weight * np.sum(np.square(action), axis=-1)

    return reward


#: gymnasium env modules whose reward :class:`MujocoModel` implements -> (env name, reward builder).
_REWARD_BUILDERS = {
    "gymnasium.envs.mujoco.inverted_pendulum_v5": ("InvertedPendulum-v5", _inverted_pendulum_v5_reward),
    "gymnasium.envs.mujoco.half_cheetah_v5": ("HalfCheetah-v5", _half_cheetah_v5_reward),
}
#: The environments whose reward :meth:`MujocoModel.from_env` attaches to the model.
REWARD_ENVS = tuple(name for name, _ in _REWARD_BUILDERS.values())


@dataclass(frozen=True)
class _ObservedForces:
    """The trailing ``size`` observation entries that are MuJoCo forces, not state: ``"constraint"``
    (InvertedDoublePendulum-v5: ``clip(qfrc_constraint, -10, 10)[:1]``) or ``"contact"`` (Ant-v5:
    ``clip(cfrc_ext, low, high)[1:]`` flattened, ``(low, high)`` the env's ``contact_force_range``)."""

    kind: str
    size: int
    low: float = -10.0
    high: float = 10.0


def _task_observation(env: Any, model: MujocoModel) -> tuple[Any, _ObservedForces | None]:
    """The observation map ``observe(state [B, nq + nv]) -> obs [B, n]`` of ``env`` from
    :func:`mbpg.models.mujoco_tasks.task_functions` (public, batched) and the force entries it writes
    as 0 (:class:`_ObservedForces`, None where there are none); ``(None, None)`` where that module
    does not implement the env (another task, a model whose layout its formulas do not fit, a state
    with actuator activations) or cannot be imported.

    The forces (InvertedDoublePendulum-v5's constraint force, Ant-v5's contact forces with
    ``include_cfrc_ext_in_observation=True``) are not a function of the state; the model fills them
    in with MuJoCo's public ``mj_forward`` and ``mj_rnePostConstraint`` at the state with zero
    control (:meth:`MujocoModel._observed_forces`).
    """
    try:
        from mbpg.models.mujoco_tasks import _options, task_functions
    except ImportError:
        return None, None
    try:
        task = task_functions(env)
    except (TypeError, ValueError):
        return None, None
    if model.na != 0 or (task.nq, task.nv) != (model.nq, model.nv):
        return None, None
    forces = None
    if task.env_id == "InvertedDoublePendulum-v5":
        forces = _ObservedForces("constraint", 1)
    elif task.options.get("include_cfrc_ext_in_observation"):
        low, high = (float(v) for v in _options(env.unwrapped)["contact_force_range"])
        forces = _ObservedForces("contact", 6 * (model.model.nbody - 1), low, high)
    return task.observe, forces


def _private_env_observation(env: Any, model: MujocoModel, state: np.ndarray) -> np.ndarray:
    """The observation ``[obs_dim]`` of one ``state [state_dim]`` by the env's private ``_get_obs()``,
    for the gymnasium MuJoCo envs that :mod:`mbpg.models.mujoco_tasks` does not implement (Humanoid,
    Pusher, the v4 tasks, ...).

    gymnasium's ``MujocoEnv`` has no public way to observe a given state (``set_state`` is public,
    but the observation comes back only from ``reset`` and ``step``), and for these envs the library
    has no observation formula of its own, so this is the one place mbpg calls that private method,
    on ``env``: a private copy made from the spec, never the caller's env. Should a gymnasium release
    drop it, :meth:`MujocoModel.from_env` leaves ``observe`` out for such envs (it checks that
    ``_get_obs`` exists). Every task of :data:`mbpg.models.mujoco_tasks.SUPPORTED_TASKS` is observed
    through public code.
    """
    model._set_state(env.model, env.data, state)
    mujoco.mj_forward(env.model, env.data)
    # What do_simulation computes after mj_step: some observations read cfrc_ext.
    mujoco.mj_rnePostConstraint(env.model, env.data)
    return np.asarray(env._get_obs(), dtype=np.float64)


class UnstableSimulationError(FloatingPointError):
    """MuJoCo flagged the simulation as unstable (and silently reset it) during a model step."""


def integrator_name(model: mujoco.MjModel) -> str:
    """``"euler"``, ``"rk4"``, ``"implicit"``, ``"implicitfast"`` (or MuJoCo's own enum name)."""
    value = int(model.opt.integrator)
    return _INTEGRATOR_NAMES.get(value, mujoco.mjtIntegrator(value).name)


class MujocoModel:
    """A MuJoCo ``MjModel`` as a batched, numpy-only dynamics model (see the module docstring).

    Args:
        model: the ``mujoco.MjModel`` (copied, so later changes to the caller's model do not leak
            in, and the copy is never changed).
        frame_skip: ``mj_step`` calls per model step (gymnasium's ``frame_skip``).
        linearize_integrator: ``None`` linearises with the model's own integrator (an error for
            RK4); a name (``"euler"``, ``"implicit"``, ``"implicitfast"``) linearises a copy of the
            model that uses that integrator, knowingly for a different discretisation.
        on_warning: ``"raise"`` or ``"nan"`` (see the module docstring).
        fd_epsilon: perturbation of ``mjd_transitionFD`` (centred differences).
        nthread: threads (and ``MjData``) of :meth:`rollout`; ``1`` runs on the calling thread.

    ``observe`` and ``state_from_obs``: for a bare ``MjModel`` the observation is the state. Made
    with :meth:`from_env`, ``observe`` is the task's observation map from
    :func:`mbpg.models.mujoco_tasks.task_functions` where that module implements the env (the force
    entries some tasks observe filled in by MuJoCo's forward dynamics, see :func:`_task_observation`),
    else the env's own observation evaluated on a private copy of the env
    (:func:`_private_env_observation`), and ``state_from_obs`` exists only where
    that observation *is* the state (checked at construction, e.g. InvertedPendulum-v5 observes
    ``(qpos, qvel)``); otherwise the model has no ``state_from_obs`` and planners must read the
    state from ``env.unwrapped``.

    Actions are ``ctrl [nu]``; MuJoCo clamps them to ``ctrlrange`` for limited actuators, as in the
    env. Torch tensors are refused: the simulator is not differentiable through autograd.
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        *,
        frame_skip: int = 1,
        linearize_integrator: str | None = None,
        on_warning: str = "raise",
        fd_epsilon: float = 1e-6,
        nthread: int = 1,
    ) -> None:
        if not isinstance(model, mujoco.MjModel):
            raise TypeError(f"model: expected a mujoco.MjModel, got {type(model).__name__}")
        if isinstance(frame_skip, bool) or int(frame_skip) != frame_skip or frame_skip < 1:
            raise ValueError(f"frame_skip: expected a positive integer, got {frame_skip!r}")
        if on_warning not in ON_WARNING:
            raise ValueError(f"on_warning: expected one of {list(ON_WARNING)}, got {on_warning!r}")
        fd_epsilon = float(fd_epsilon)
        if not np.isfinite(fd_epsilon) or fd_epsilon <= 0:
            raise ValueError(f"fd_epsilon: expected a positive number, got {fd_epsilon}")
        if isinstance(nthread, bool) or not isinstance(nthread, (int, np.integer)) or nthread < 1:
            raise ValueError(f"nthread: expected a positive integer, got {nthread!r}")
        self.nthread = int(nthread)
        self.model = copy.copy(model)
        self.data = mujoco.MjData(self.model)
        self.frame_skip = int(frame_skip)
        self.on_warning = on_warning
        self.fd_epsilon = fd_epsilon
        self.nq, self.nv, self.na, self.nu = model.nq, model.nv, model.na, model.nu
        self.state_dim = self.nq + self.nv + self.na
        self.action_dim = self.nu
        self.integrator = integrator_name(self.model)
        if linearize_integrator is None:
            self._lin_model, self._lin_data = self.model, self.data
            self.linearization_integrator = self.integrator
        else:
            if linearize_integrator not in _INTEGRATORS or linearize_integrator == "rk4":
                supported = [k for k in _INTEGRATORS if k != "rk4"]
                raise ValueError(
                    f"linearize_integrator: expected None or one of {supported} (mjd_transitionFD "
                    f"does not support rk4), got {linearize_integrator!r}"
                )
            self._lin_model = copy.copy(model)
            self._lin_model.opt.integrator = _INTEGRATORS[linearize_integrator]
            self._lin_data = mujoco.MjData(self._lin_model)
            self.linearization_integrator = linearize_integrator
        #: Per row of the last :meth:`step` or :meth:`rollout`: ``""`` or the MuJoCo warnings raised
        #: there (``"non-finite input"`` for rows refused before MuJoCo).
        self.last_warnings: tuple[str, ...] = ()
        #: Per row of the last :meth:`step` or :meth:`rollout` ``[B]``: the first step that is not a
        #: prediction (NaN from there on with ``on_warning="nan"``), or the horizon where none.
        self.last_warning_steps = np.zeros(0, dtype=np.int64)
        # The rollout's initial full physics state: time, qpos, qvel, act (in mjtState bit order),
        # then whatever else mjSTATE_FULLPHYSICS holds, as mj_resetData leaves it.
        self._t0 = _CLOCK_START_STEPS * float(self.model.opt.timestep)
        mujoco.mj_resetData(self.model, self.data)
        self.data.time = self._t0
        self._template = np.empty(mujoco.mj_stateSize(self.model, _FULLPHYSICS))
        mujoco.mj_getState(self.model, self.data, self._template, _FULLPHYSICS)
        #: Whether :meth:`rollout` runs in C (``mujoco.rollout``); ``False`` for models with
        #: delay history (see the module docstring), which roll out in Python.
        self.fast_rollout = mujoco.mj_stateSize(self.model, _HISTORY) == 0
        self._pool: Any = None
        self._pool_data: list[mujoco.MjData] = []
        self._obs_env: Any = None
        self._task_observe: Any = None
        self._task_forces: _ObservedForces | None = None
        #: The environment whose reward the model has (see the module docstring), or ``None``.
        self.reward_env: str | None = None
        self._no_reward = "a bare mujoco.MjModel has no reward; build the model with MujocoModel.from_env"
        # Bound per instance (not class methods) so that from_env can leave out what the env's
        # observation does not support and capabilities(model) reports it truthfully.
        self.observe = self._identity
        self.state_from_obs = self._identity

    @classmethod
    def from_env(cls, env: Any, **kwargs: Any) -> MujocoModel:
        """The model of a gymnasium MuJoCo env (``env`` or a wrapper of it), with its ``frame_skip``.

        ``observe`` is the task's observation map, or (for envs that :mod:`mbpg.models.mujoco_tasks`
        does not implement) the env's observation on a private copy made from ``env.spec``; without a
        spec the model has neither ``observe`` nor
        ``state_from_obs``. ``kwargs`` go to the constructor.
        """
        import gymnasium as gym

        base = env.unwrapped
        model = getattr(base, "model", None)
        if not isinstance(model, mujoco.MjModel):
            raise TypeError(
                f"env: expected a gymnasium MuJoCo environment (env.unwrapped.model a mujoco.MjModel), "
                f"got {type(base).__name__} with model {type(model).__name__}"
            )
        if "frame_skip" in kwargs:
            raise ValueError("frame_skip: taken from the env (env.unwrapped.frame_skip); do not pass it")
        self = cls(model, frame_skip=base.frame_skip, **kwargs)
        # The bare-model identities do not describe the env's observation: rebind or leave out.
        del self.observe, self.state_from_obs
        spec = getattr(base, "spec", None) or getattr(env, "spec", None)
        if spec is not None:
            self._task_observe, self._task_forces = _task_observation(env, self)
            if self._task_observe is None and callable(getattr(base, "_get_obs", None)):
                self._obs_env = gym.make(spec).unwrapped
            if self._task_observe is not None or self._obs_env is not None:
                self.observe = self._env_observe
                if self._observation_is_state(np.random.default_rng(0)):
                    self.state_from_obs = self._identity
        module = type(base).__module__
        env_name = getattr(spec, "id", None) or f"{type(base).__name__} ({module})"
        if module in _REWARD_BUILDERS:
            self.reward_env, build = _REWARD_BUILDERS[module]
            self._reward_fn = build(self, base)
            self.reward = self._reward
        else:
            self._no_reward = (
                f"the reward of {env_name} is not implemented in MujocoModel; it is known for "
                f"{list(REWARD_ENVS)}"
            )
        return self

    def __getattr__(self, name: str) -> Any:
        # Only reached for attributes not set: say why there is no reward, as an AttributeError so
        # that getattr(model, "reward", None) (and capabilities) still sees no reward.
        if name == "reward":
            reason = self.__dict__.get("_no_reward", "no reward function")
            raise AttributeError(f"MujocoModel has no reward: {reason}")
        raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")

    def __repr__(self) -> str:
        return (
            f"MujocoModel(nq={self.nq}, nv={self.nv}, na={self.na}, nu={self.nu}, "
            f"frame_skip={self.frame_skip}, integrator={self.integrator!r}, "
            f"linearization_integrator={self.linearization_integrator!r})"
        )

    # -- state <-> MjData -------------------------------------------------------------------------

    def _set_state(
        self, model: mujoco.MjModel, data: mujoco.MjData, state: np.ndarray, time: float = 0.0
    ) -> None:
        # mj_resetData clears time, warm start, controls and the warning counters, so each step is
        # a function of (state, action) alone and the warnings seen are this step's.
        mujoco.mj_resetData(model, data)
        data.time = time
        data.qpos[:] = state[: self.nq]
        data.qvel[:] = state[self.nq : self.nq + self.nv]
        if self.na:
            data.act[:] = state[self.nq + self.nv :]

    def _get_state(self, data: mujoco.MjData) -> np.ndarray:
        return np.concatenate([data.qpos, data.qvel, data.act])

    @staticmethod
    def _warnings(data: mujoco.MjData) -> str:
        return ", ".join(name for i, name in enumerate(_WARNING_NAMES) if data.warning[i].number > 0)

    def _check_inputs(self, state: Any, action: Any) -> tuple[np.ndarray, np.ndarray, bool]:
        if type(state).__module__.startswith("torch") or type(action).__module__.startswith("torch"):
            raise TypeError("state, action: MujocoModel takes numpy arrays, got torch tensors")
        return check_pair(np.asarray(state), np.asarray(action), self.state_dim, self.action_dim)

    # -- the DynamicsModel ------------------------------------------------------------------------

    def step(self, state: Any, action: Any) -> np.ndarray:
        """Next state ``[B, state_dim]`` (or ``[state_dim]``) from ``state`` and ``action [B, nu]``.

        The one-step :meth:`rollout`. Raises :class:`UnstableSimulationError` when MuJoCo warns
        during the step, and ``ValueError`` for a non-finite state or action (``on_warning="nan"``:
        NaN rows instead, reported in :attr:`last_warnings`).
        """
        x, u, batched = self._check_inputs(state, action)
        out = self._simulate(x, u[:, None], single=True)[:, 0]
        return unbatch(out, batched)

    def rollout(self, states: Any, actions: Any) -> np.ndarray:
        """States ``[B, H, state_dim]`` after each of the ``H`` steps of ``actions [B, H, nu]``.

        ``states`` is ``[B, state_dim]``, or ``[state_dim]`` for every row; ``actions [H, nu]``
        with ``states [state_dim]`` gives ``[H, state_dim]``. Row ``b``'s entry ``k`` is the state
        after applying ``actions[b, k]`` for ``frame_skip`` sub-steps, starting from ``states[b]``
        (one simulation per row: see the module docstring). Warnings and non-finite inputs as in
        :meth:`step`: with ``on_warning="nan"`` a row is NaN from its first step that is not a
        prediction on (:attr:`last_warning_steps`), the reason in :attr:`last_warnings`.
        """
        if type(states).__module__.startswith("torch") or type(actions).__module__.startswith("torch"):
            raise TypeError("states, actions: MujocoModel takes numpy arrays, got torch tensors")
        n, m = self.state_dim, self.action_dim
        x, u = np.asarray(states, dtype=np.float64), np.asarray(actions, dtype=np.float64)
        if x.ndim not in (1, 2) or x.shape[-1] != n:
            raise ValueError(f"states: expected shape [{n}] or [batch, {n}], got shape {x.shape}")
        if u.ndim not in (2, 3) or u.shape[-1] != m or u.shape[-2] < 1:
            raise ValueError(
                f"actions: expected shape [horizon, {m}] or [batch, horizon, {m}] (horizon >= 1), got "
                f"shape {u.shape}"
            )
        batched = u.ndim == 3
        if not batched:
            if x.ndim != 1:
                raise ValueError(
                    f"actions: expected shape [batch, horizon, {m}] for states of shape {x.shape}, got "
                    f"shape {u.shape}"
                )
            x, u = x[None], u[None]
        elif x.ndim == 1:
            x = np.broadcast_to(x, (u.shape[0], n))
        elif x.shape[0] != u.shape[0]:
            raise ValueError(
                f"actions: expected the batch size of states ({x.shape[0]}), got shape {u.shape}"
            )
        out = self._simulate(x, u, single=False)
        return out if batched else out[0]

    def _simulate(self, x: np.ndarray, u: np.ndarray, *, single: bool) -> np.ndarray:
        """``[B, H, n]`` from ``x [B, n]`` and ``u [B, H, m]``; sets ``last_warnings`` and
        ``last_warning_steps``; raises as ``on_warning`` says (messages worded for ``step`` when
        ``single``)."""
        B, H = u.shape[:2]
        bad_x = ~np.isfinite(x).all(-1)
        bad_u = ~np.isfinite(u).all(-1)
        # The first step of each row that is not a prediction: a non-finite input never reaches MuJoCo.
        limit = np.where(bad_u.any(1), bad_u.argmax(1), H)
        limit[bad_x] = 0
        if self.on_warning == "raise" and (limit < H).any():
            i = int(np.flatnonzero(limit < H)[0])
            k = int(limit[i])
            where = f"in row {i}" if single else f"at step {k} of row {i}"
            raise ValueError(
                f"{'state, action' if single else 'states, actions'}: expected finite values, got state "
                f"{x[i]!r} and action {u[i, k]!r} {where}"
            )
        reasons = ["non-finite input" if k < H else "" for k in limit]
        out = np.full((B, H, self.state_dim), np.nan)
        rows = np.flatnonzero(limit > 0)
        if rows.size:
            controls = np.where(bad_u[rows, :, None], 0.0, u[rows])
            # The same simulation either way; below a few rows' steps Python's is the quicker call.
            if self.fast_rollout and rows.size * H >= _C_ROLLOUT_MIN_STEPS:
                traj, warned = self._rollout_c(x[rows], controls)
            else:
                traj, warned, _ = self._rollout_python(x[rows], controls)
            out[rows] = traj
            for j in np.flatnonzero(warned < limit[rows]):
                i, k = int(rows[j]), int(warned[j])
                # Name the warning: replay the row in Python up to it (the same simulation).
                _, again, names = self._rollout_python(x[i : i + 1], controls[j : j + 1, : k + 1])
                name = names[0] if again[0] == k else "an unstable simulation (replay did not reproduce it)"
                if self.on_warning == "raise":
                    what = (
                        f"while stepping from state {x[i]!r} with action {u[i, k]!r} (row {i})"
                        if single
                        else f"at step {k} of the rollout from state {x[i]!r} (action {u[i, k]!r}, row {i})"
                    )
                    raise UnstableSimulationError(
                        f"MuJoCo warned ({name}) {what}; it resets the simulation or ignores the faulty "
                        f"input in that case, so the result is not a prediction"
                    )
                limit[i], reasons[i] = k, name
        out[np.arange(H)[None, :] >= limit[:, None]] = np.nan
        self.last_warnings = tuple(reasons)
        self.last_warning_steps = limit
        return out

    def _rollout_pool(self) -> tuple[Any, list[mujoco.MjData]]:
        if self._pool is None:
            from mujoco import rollout as mujoco_rollout

            self._pool_data = [mujoco.MjData(self.model) for _ in range(self.nthread)]
            # nthread=0: mujoco.rollout runs on the calling thread.
            self._pool = mujoco_rollout.Rollout(nthread=self.nthread if self.nthread > 1 else 0)
        return self._pool, self._pool_data

    def _rollout_c(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``mujoco.rollout`` of finite ``x [R, n]``, ``u [R, H, m]``: the states ``[R, H, n]`` and,
        per row, the first step in which MuJoCo warned (``H`` where none), read off the clock."""
        R, H = u.shape[:2]
        fs, n = self.frame_skip, self.state_dim
        initial = np.tile(self._template, (R, 1))
        initial[:, 1 : 1 + n] = x  # time, then qpos, qvel, act
        controls = np.repeat(u, fs, axis=1)
        # One more sub-step: MuJoCo checks the warnings before each, so it reveals one in the last.
        controls = np.concatenate([controls, controls[:, -1:]], axis=1)
        pool, data = self._rollout_pool()
        full, _ = pool.rollout(self.model, data, initial, controls)
        clock = full[:, :, 0]
        before = np.concatenate([np.full((R, 1), self._t0), clock[:, :-1]], axis=1)
        advanced = clock > before
        fine = advanced.all(1)
        first = np.where(fine, 0, advanced.argmin(1))  # the first sub-step that did not advance it
        went_back = clock[np.arange(R), first] < before[np.arange(R), first]
        # Back: the warning (a reset) was in that sub-step; stopped: in the one before.
        sub = np.where(went_back, first, np.maximum(first - 1, 0))
        warned = np.where(fine, H, np.minimum(sub // fs, H))
        return full[:, fs - 1 : H * fs : fs, 1 : 1 + n], warned

    def _rollout_python(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[str]]:
        """The simulation of :meth:`_rollout_c` in Python, sub-step by sub-step: the states
        ``[R, H, n]`` (NaN after a warning), the first step that warned (``H`` where none) and the
        warnings' names there."""
        R, H = u.shape[:2]
        out = np.full((R, H, self.state_dim), np.nan)
        warned = np.full(R, H, dtype=np.int64)
        names = [""] * R
        model, data = self.model, self.data
        for r in range(R):
            self._set_state(model, data, x[r], time=self._t0)
            for k in range(H):
                data.ctrl[:] = u[r, k]
                for _ in range(self.frame_skip):
                    mujoco.mj_step(model, data)
                    if data.warning.number.any():
                        names[r] = self._warnings(data)
                        break
                if names[r]:
                    warned[r] = k
                    break
                out[r, k] = self._get_state(data)
        return out, warned, names

    def __getstate__(self) -> dict[str, Any]:
        # The thread pool is not picklable; it is made again on first use.
        state = self.__dict__.copy()
        state["_pool"], state["_pool_data"] = None, []
        return state

    def linearize(self, state: Any, action: Any) -> tuple[np.ndarray, np.ndarray]:
        """Jacobians of the ``frame_skip``-step map: ``A [B, n, n]``, ``B [B, n, nu]`` (or unbatched).

        Each sub-step's ``(A_k, B_k)`` comes from ``mjd_transitionFD`` along the nominal sub-step
        trajectory, and the chain rule with the control held over the frame gives
        ``A = A_K ... A_1`` and ``B = sum_k A_K ... A_{k+1} B_k``. With ``linearize_integrator``
        set, the Jacobians are those of that integrator's step (see the module docstring).
        Raises ``ValueError`` for RK4 without ``linearize_integrator``, and for models with ball
        or free joints (``nq != nv``), where MuJoCo's Jacobians live in the tangent space rather
        than on ``qpos``.
        """
        if self.linearization_integrator == "rk4":
            raise ValueError(
                "linearize: this model steps with the RK4 integrator, which mujoco.mjd_transitionFD "
                "does not support; pass linearize_integrator='euler' (or 'implicit', 'implicitfast') "
                "to MujocoModel to linearise that integrator's step instead (a different "
                "discretisation than the one step() uses)"
            )
        if self.nq != self.nv:
            raise ValueError(
                f"linearize: the model has ball or free joints (nq={self.nq} != nv={self.nv}); "
                f"mjd_transitionFD's Jacobians are in the tangent space, not on the qpos coordinates "
                f"of this model's state"
            )
        x, u, batched = self._check_inputs(state, action)
        n, m = self.state_dim, self.action_dim
        A_out = np.empty((x.shape[0], n, n))
        B_out = np.empty((x.shape[0], n, m))
        A_k, B_k = np.zeros((n, n)), np.zeros((n, m))
        model, data = self._lin_model, self._lin_data
        for i in range(x.shape[0]):
            if not (np.all(np.isfinite(x[i])) and np.all(np.isfinite(u[i]))):
                raise ValueError(
                    f"state, action: expected finite values, got state {x[i]!r} and action {u[i]!r} "
                    f"in row {i}"
                )
            self._set_state(model, data, x[i])
            data.ctrl[:] = u[i]
            A, B = np.eye(n), np.zeros((n, m))
            for _ in range(self.frame_skip):
                mujoco.mjd_transitionFD(model, data, self.fd_epsilon, True, A_k, B_k, None, None)
                A, B = A_k @ A, A_k @ B + B_k
                mujoco.mj_step(model, data)
                warned = self._warnings(data)
                if warned:
                    raise UnstableSimulationError(
                        f"MuJoCo warned ({warned}) while linearising at state {x[i]!r}, action {u[i]!r}"
                    )
            A_out[i], B_out[i] = A, B
        return unbatch(A_out, batched), unbatch(B_out, batched)

    def _reward(self, state: Any, action: Any, next_state: Any = None) -> Any:
        """The env's reward ``[B]`` (or a float) of ``state``, ``action`` and ``next_state`` (``[B, n]``).

        ``next_state=None`` computes it with :meth:`step` (which raises, or gives NaN rows, on
        MuJoCo warnings as configured).
        """
        x, u, batched = self._check_inputs(state, action)
        if next_state is None:
            nxt = self.step(x, u)
        else:
            nxt = np.asarray(next_state, dtype=np.float64)
            if nxt.shape != np.shape(state):
                raise ValueError(
                    f"next_state: expected the shape of state {tuple(np.shape(state))}, got shape "
                    f"{tuple(np.shape(next_state))}"
                )
            nxt = nxt.reshape(x.shape)
        out = self._reward_fn(x, u, nxt)
        return out if batched else float(out[0])

    def _identity(self, value: Any) -> np.ndarray:
        """The observation is the state (and back): a float64 copy, shape-checked."""
        arr = np.array(value, dtype=np.float64)
        if arr.ndim not in (1, 2) or arr.shape[-1] != self.state_dim:
            raise ValueError(
                f"expected shape [{self.state_dim}] or [batch, {self.state_dim}], got shape {arr.shape}"
            )
        return arr

    def _env_observe(self, state: Any) -> np.ndarray:
        """The env's observation of ``state [B, state_dim]`` (or ``[state_dim]``): ``[B, obs_dim]``."""
        arr = np.asarray(state, dtype=np.float64)
        if arr.ndim not in (1, 2) or arr.shape[-1] != self.state_dim:
            raise ValueError(
                f"state: expected shape [{self.state_dim}] or [batch, {self.state_dim}], got shape "
                f"{arr.shape}"
            )
        if self._task_observe is not None:
            obs = np.array(self._task_observe(arr), dtype=np.float64)
            if self._task_forces is not None:
                rows = obs.reshape(-1, obs.shape[-1])
                for row, x in zip(rows, arr.reshape(-1, self.state_dim), strict=True):
                    row[-self._task_forces.size :] = self._observed_forces(x)
            return obs
        rows = [_private_env_observation(self._obs_env, self, x) for x in arr.reshape(-1, self.state_dim)]
        out = np.stack(rows)
        return out if arr.ndim == 2 else out[0]

    def _observed_forces(self, state: np.ndarray) -> np.ndarray:
        """The force entries of the task's observation at ``state`` with zero control (see
        :class:`_ObservedForces`), by MuJoCo's public forward dynamics on the model's own ``MjData``
        (each step starts from ``mj_resetData``, so this leaves no trace in later steps)."""
        forces, data = self._task_forces, self.data
        self._set_state(self.model, data, state)
        mujoco.mj_forward(self.model, data)
        if forces.kind == "constraint":
            return np.clip(data.qfrc_constraint, forces.low, forces.high)[:1]
        mujoco.mj_rnePostConstraint(self.model, data)
        return np.clip(data.cfrc_ext, forces.low, forces.high)[1:].ravel()

    def _observation_is_state(self, rng: np.random.Generator) -> bool:
        """Whether the env's observation equals the state at a few random states near ``qpos0``."""
        states = np.concatenate(
            [
                self.model.qpos0 + rng.uniform(-0.1, 0.1, (3, self.nq)),
                rng.uniform(-0.5, 0.5, (3, self.nv + self.na)),
            ],
            axis=1,
        )
        obs = self._env_observe(states)
        return obs.shape == states.shape and bool(np.array_equal(obs, states))
