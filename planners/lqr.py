"""Linear-quadratic regulators as planners: LQR, finite-horizon LQR and iterative LQR.

* :class:`LQR` — the infinite-horizon regulator ``u = u_ref - K (x - x_ref)`` of
  ``min sum_t gamma^t (dx' Q dx + du' R du)`` (discrete time, ``control.dlqr`` through
  :func:`mbpg.lq.dlqr`; discounting is the undiscounted Riccati equation of
  ``(sqrt(gamma) A, sqrt(gamma) B)``, Bertsekas, *Dynamic Programming and Optimal Control* I,
  Sec. 4.1) or of ``min int (dx' Q dx + du' R du) dt`` (continuous time, ``control.lqr``), with
  ``dx = x - x_ref``, ``du = u - u_ref``. Built from matrices, from any model with
  ``linearize(state, action)`` at an operating point, or from an environment that exposes a model.
* :class:`FiniteHorizonLQR` — time-varying gains by the backward Riccati recursion
  (Anderson & Moore, *Optimal Control: Linear Quadratic Methods*, Sec. 2.4)::

      P_H = Q_f,
      K_t = gamma (R_t + gamma B_t' P_{t+1} B_t)^{-1} B_t' P_{t+1} A_t,
      P_t = Q_t + K_t' R_t K_t + gamma (A_t - B_t K_t)' P_{t+1} (A_t - B_t K_t).

* :class:`ILQR` — iterative LQR for nonlinear models (Li & Todorov 2004; with the regularisation and
  line search of Tassa, Erez & Todorov 2012, "Synthesis and stabilization of complex behaviors
  through online trajectory optimization", IROS, Sec. II.F, eqs. 10-12, and the clamped-control
  feedback of Tassa, Mansard & Todorov 2014, "Control-limited differential dynamic programming",
  ICRA, Sec. III), used as a receding-horizon planner warm-started by shifting.

Problems are validated *before* python-control sees them (it accepts, for instance, a
negative-definite ``Q``): shapes, finiteness, symmetry and definiteness through
:func:`mbpg.lq.check_system`, and the existence of a stabilising Riccati solution through the
Popov-Belevitch-Hautus tests (:func:`check_stabilizable`).

Every planner is a :class:`~mbpg.interfaces.Planner`: ``act(obs)`` on one observation ``[obs_dim]``
or a batch ``[B, obs_dim]``, ``plan(obs) -> PlanResult`` for one observation. Shapes: ``A [n, n]``,
``B [n, m]``, ``Q [n, n]``, ``R [m, m]``, ``K [m, n]``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Protocol

import control
import numpy as np
import scipy.linalg
from gymnasium import spaces

from mbpg import lq
from mbpg.results import PlanResult
from mbpg.spaces import check_observation
from mbpg.validation import check_discount, check_matrix, check_symmetric

# Relative tolerance of the PBH rank tests and of "on the stability boundary".
_PBH_TOL = 1e-9


@dataclass(frozen=True)
class LQRResult:
    """The solution of an LQR problem.

    Stationary (:class:`LQR`): ``K [m, n]``, ``P [n, n]``, ``closed_loop_poles [n]`` (complex: the
    eigenvalues of ``A - B K``; for a discounted problem the *undiscounted* closed loop, which
    need only satisfy ``sqrt(gamma) |pole| < 1``). Finite horizon (:class:`FiniteHorizonLQR`):
    ``K [H, m, n]``, ``P [H + 1, n, n]`` (``P[H] = Q_f``), ``closed_loop_poles [H, n]`` (the
    eigenvalues of each ``A_t - B_t K_t``).

    ``discount`` is the ``gamma`` of the objective, ``continuous`` whether it is continuous time.
    """

    K: np.ndarray
    P: np.ndarray
    closed_loop_poles: np.ndarray
    discount: float = 1.0
    continuous: bool = False

    @property
    def time_varying(self) -> bool:
        return self.P.ndim == 3

    def cost_to_go(self, dx: Any, *, time: int = 0) -> Any:
        """Optimal cost ``dx' P dx`` (``P[time]`` when time-varying) of a deviation ``dx [n]`` or
        ``[B, n]`` from the set point: a float or ``[B]``.

        It is ``sum_t gamma^t (dx_t' Q dx_t + du_t' R du_t)`` from ``dx_0 = dx`` (the integral in
        continuous time; up to the horizon plus the terminal cost when time-varying).
        """
        P = self.P
        if self.time_varying:
            if not 0 <= time < P.shape[0]:
                raise ValueError(f"time: expected an integer in [0, {P.shape[0] - 1}], got {time}")
            P = P[time]
        elif time != 0:
            raise ValueError(f"time: a stationary LQR has one P; expected time=0, got {time}")
        x = np.asarray(dx, dtype=np.float64)
        n = P.shape[-1]
        if x.ndim not in (1, 2) or x.shape[-1] != n:
            raise ValueError(f"dx: expected shape [{n}] or [batch, {n}], got shape {x.shape}")
        values = np.einsum("...i,ij,...j->...", x, P, x)
        return float(values) if x.ndim == 1 else values

    def to_dict(self) -> dict[str, Any]:
        return {
            "K": self.K.tolist(),
            "P": self.P.tolist(),
            "closed_loop_poles_real": self.closed_loop_poles.real.tolist(),
            "closed_loop_poles_imag": self.closed_loop_poles.imag.tolist(),
            "discount": self.discount,
            "continuous": self.continuous,
        }


# -- validation ---------------------------------------------------------------------------------


def check_stabilizable(
    A: np.ndarray, B: np.ndarray, Q: np.ndarray, *, continuous: bool = False, discount: float = 1.0
) -> None:
    """Raise ``ValueError`` unless the Riccati equation has a stabilising solution.

    For ``R > 0`` that holds exactly when (Lancaster & Rodman, *Algebraic Riccati Equations*,
    Thm. 12.7.5 and 16.3.3) every mode of ``A`` (of ``sqrt(gamma) A`` in the discounted discrete
    case) that is not strictly stable is controllable, PBH: ``rank [A - l I, B] = n`` for
    ``|l| >= 1`` (``Re l >= 0`` in continuous time); and no mode on the stability boundary is
    unobservable through ``Q``, PBH: ``rank [A - l I; Q] = n`` for ``|l| = 1`` (``Re l = 0``).
    """
    n = A.shape[0]
    scaled = np.sqrt(discount) * A
    scale = max(1.0, float(np.linalg.norm(np.hstack([scaled, B]), 2)))
    tol = _PBH_TOL * scale
    what = "A" if discount == 1.0 else "sqrt(discount) * A"
    for eig in np.linalg.eigvals(scaled):
        margin = eig.real if continuous else abs(eig) - 1.0  # >= 0: not strictly stable
        if margin < -tol:
            continue
        shifted = scaled - eig * np.eye(n)
        if np.linalg.svd(np.hstack([shifted, B]), compute_uv=False)[-1] <= tol:
            kind = "unstable" if margin > tol else "marginally stable"
            raise ValueError(
                f"(A, B): not stabilisable: the {kind} mode of {what} with eigenvalue {eig:.6g} is not "
                f"controllable (PBH test: rank [A - l I, B] < {n}), so no stabilising LQR gain exists"
            )
        if abs(margin) <= tol and np.linalg.svd(np.vstack([shifted, Q]), compute_uv=False)[-1] <= tol:
            raise ValueError(
                f"Q: the mode of {what} with eigenvalue {eig:.6g} lies on the stability boundary and "
                f"is not penalised by Q (PBH test: rank [A - l I; Q] < {n}), so the Riccati equation "
                f"has no stabilising solution; put weight on that mode in Q"
            )


def _vector(value: Any, dim: int, *, name: str) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64).reshape(-1) if value is not None else np.zeros(dim)
    if arr.shape != (dim,):
        raise ValueError(f"{name}: expected {dim} numbers, got shape {np.shape(value)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got {arr!r}")
    return arr


def _psd(value: Any, n: int, *, name: str) -> np.ndarray:
    return check_symmetric(value, name=name, shape=(n, n), definite=False)


def _check_horizon(horizon: Any, *, name: str = "horizon") -> int:
    if isinstance(horizon, bool) or not isinstance(horizon, (int, np.integer)) or horizon < 1:
        raise ValueError(f"{name}: expected a positive integer, got {horizon!r}")
    return int(horizon)


def _set_point(
    A: np.ndarray, B: np.ndarray, x_ref: Any, u_ref: Any, *, continuous: bool, tol: float
) -> tuple[np.ndarray, np.ndarray]:
    """``(x_ref, u_ref)``, checked to be an equilibrium; ``u_ref`` solved for when not given.

    Discrete ``x_ref = A x_ref + B u_ref``, continuous ``0 = A x_ref + B u_ref``. Only at an
    equilibrium does ``u = u_ref - K (x - x_ref)`` bring the state to ``x_ref``.
    """
    n, m = B.shape
    x_ref = _vector(x_ref, n, name="x_ref")
    drift = A @ x_ref - (0.0 if continuous else x_ref)  # what u_ref must cancel: B u_ref = -drift
    if u_ref is None:
        u_ref = np.linalg.lstsq(B, -drift, rcond=None)[0]
        given = False
    else:
        u_ref = _vector(u_ref, m, name="u_ref")
        given = True
    residual = float(np.max(np.abs(drift + B @ u_ref), initial=0.0))
    if residual > tol * max(1.0, float(np.max(np.abs(x_ref), initial=0.0))):
        how = "with the given u_ref" if given else "for any u_ref"
        equation = "A x_ref + B u_ref = 0" if continuous else "x_ref = A x_ref + B u_ref"
        raise ValueError(
            f"x_ref: {x_ref!r} is not an equilibrium {how} ({equation} fails by {residual:.3g}), so "
            f"u = u_ref - K (x - x_ref) would not hold the state there"
        )
    return x_ref, u_ref


# -- shared policy plumbing ---------------------------------------------------------------------


def _box(dim: int, space: spaces.Space | None, *, name: str) -> spaces.Box:
    if space is None:
        return spaces.Box(-np.inf, np.inf, (dim,), np.float64)
    if not isinstance(space, spaces.Box) or int(np.prod(space.shape)) != dim:
        raise ValueError(f"{name}: expected a gymnasium.spaces.Box with {dim} elements, got {space!r}")
    return space


class _StateFeedback:
    """Observations -> states -> actions, for the LQR-family policies (needs ``self._states``)."""

    observation_space: spaces.Box
    action_space: spaces.Box
    clip: bool

    def _init_io(
        self,
        n: int,
        m: int,
        *,
        model: Any,
        observation_space: spaces.Space | None,
        action_space: spaces.Space | None,
        clip: bool,
    ) -> None:
        self.state_dim, self.action_dim = n, m
        self._state_from_obs = getattr(model, "state_from_obs", None) if model is not None else None
        if observation_space is None and callable(getattr(model, "observe", None)):
            obs_dim = int(np.asarray(model.observe(np.zeros(n))).size)
            observation_space = spaces.Box(-np.inf, np.inf, (obs_dim,), np.float64)
        if not isinstance(observation_space, (spaces.Box, type(None))):
            raise ValueError(f"observation_space: expected a gymnasium.spaces.Box, got {observation_space!r}")
        self.observation_space = (
            observation_space if observation_space is not None else _box(n, None, name="observation_space")
        )
        obs_dim = int(np.prod(self.observation_space.shape))
        if self._state_from_obs is None and obs_dim != n:
            raise ValueError(
                f"observation_space: has {obs_dim} elements but the state has {n}, and the model has no "
                f"state_from_obs to convert one into the other"
            )
        self.action_space = _box(m, action_space, name="action_space")
        self.clip = bool(clip)

    def _states(self, obs: Any) -> tuple[np.ndarray, bool]:
        """Observations (one or a batch) as float64 states ``[B, n]`` and whether batched."""
        arr, batched = check_observation(self.observation_space, obs)
        arr = np.asarray(arr, dtype=np.float64).reshape(-1, int(np.prod(self.observation_space.shape)))
        if self._state_from_obs is not None:
            arr = np.asarray(self._state_from_obs(arr), dtype=np.float64).reshape(-1, self.state_dim)
        return arr, batched

    def _output(self, u: np.ndarray, batched: bool) -> np.ndarray:
        if self.clip:
            u = np.clip(u, self.action_space.low.reshape(-1), self.action_space.high.reshape(-1))
        out = u.astype(self.action_space.dtype, copy=False).reshape((-1, *self.action_space.shape))
        return out if batched else out[0]

    def _single_state(self, obs: Any) -> np.ndarray:
        x, batched = self._states(obs)
        if batched:
            raise ValueError(
                f"obs: plan() takes one observation of shape {self.observation_space.shape}, got a batch "
                f"of {x.shape[0]}"
            )
        return x[0]


# -- infinite-horizon LQR -----------------------------------------------------------------------


class LQR(_StateFeedback):
    """Infinite-horizon LQR as a policy: ``u = u_ref - K (x - x_ref)``.

    Args:
        A, B, Q, R: the system and the costs (scalars are ``[1, 1]``).
        discount: ``gamma`` in ``(0, 1]`` (discrete time only).
        continuous: continuous-time LQR (``control.lqr``) instead of discrete (``control.dlqr``).
        x_ref: the set point ``[n]`` (zeros when None).
        u_ref: the input that holds ``x_ref`` ``[m]``; solved for when None. ``(x_ref, u_ref)``
            must be an equilibrium of ``(A, B)`` (checked, ``ValueError`` otherwise).
        observation_space, action_space: Boxes; unbounded ones of dimension ``n`` and ``m`` when
            None. Observations are states unless the model (see :meth:`from_model`) converts them.
        clip: clip actions to ``action_space`` (rollouts of :mod:`mbpg.rollout` clip what they send
            to a bounded env anyway; this also clips the predictions of :meth:`plan`).
        horizon: number of steps ``H`` that :meth:`plan` predicts.
        timestep: continuous time only: the sampling interval of :meth:`plan`'s predictions (the
            zero-order-hold discretisation of ``(A, B)``, i.e. the sampled-data closed loop).
        model: the model ``(A, B)`` linearise (set by :meth:`from_model`): :meth:`plan` then
            predicts with ``model.step``, observations go through ``model.state_from_obs`` where it
            exists, and ``(x_ref, u_ref)`` is the operating point, taken as given (``from_model``
            checks it against the model; the equilibrium check against ``(A, B)`` is skipped).

    Attributes: ``result`` (:class:`LQRResult`), ``K``, ``P``, ``x_ref``, ``u_ref``, and ``model``
    (the model the system was linearised from, or None).
    """

    def __init__(
        self,
        A: Any,
        B: Any,
        Q: Any,
        R: Any,
        *,
        discount: float = 1.0,
        continuous: bool = False,
        x_ref: Any = None,
        u_ref: Any = None,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
        clip: bool = False,
        horizon: int = 20,
        timestep: float | None = None,
        model: Any = None,
    ) -> None:
        A, B, Q, R = lq.check_system(A, B, Q, R)
        discount = check_discount(discount)
        self.continuous = bool(continuous)
        if self.continuous and discount != 1.0:
            raise ValueError(
                f"discount: only discrete-time LQR is discounted; got discount={discount} with "
                f"continuous=True (discount a continuous problem by shifting A by -rate/2 I)"
            )
        self.horizon = _check_horizon(horizon)
        if timestep is not None:
            timestep = float(timestep)
            if not np.isfinite(timestep) or timestep <= 0:
                raise ValueError(f"timestep: expected a positive number, got {timestep}")
            if not self.continuous:
                raise ValueError("timestep: only for continuous=True (discrete time steps with A, B)")
        self.timestep = timestep
        check_stabilizable(A, B, Q, continuous=self.continuous, discount=discount)
        if self.continuous:
            try:
                K, P, _ = control.lqr(A, B, Q, R)
            except (ValueError, np.linalg.LinAlgError) as error:
                raise ValueError(f"control.lqr: no stabilising solution: {error}") from error
            K, P = np.asarray(K, dtype=np.float64), np.asarray(P, dtype=np.float64)
            P = 0.5 * (P + P.T)
        else:
            K, P = lq.dlqr(A, B, Q, R, discount=discount)
        self.A, self.B, self.Q, self.R = A, B, Q, R
        self.discount = discount
        self.result = LQRResult(
            K=K,
            P=P,
            closed_loop_poles=np.linalg.eigvals(A - B @ K),
            discount=discount,
            continuous=self.continuous,
        )
        self.model = model
        n, m = B.shape
        if model is None:
            self.x_ref, self.u_ref = _set_point(A, B, x_ref, u_ref, continuous=self.continuous, tol=1e-8)
        else:
            if (int(model.state_dim), int(model.action_dim)) != (n, m):
                raise ValueError(
                    f"model: expected state_dim {n} and action_dim {m} like (A, B), got "
                    f"{model.state_dim} and {model.action_dim}"
                )
            # The operating point of a linearisation; from_model checks it against the model.
            self.x_ref, self.u_ref = _vector(x_ref, n, name="x_ref"), _vector(u_ref, m, name="u_ref")
        self._init_io(
            n, m, model=model, observation_space=observation_space, action_space=action_space, clip=clip
        )

    @property
    def K(self) -> np.ndarray:
        return self.result.K

    @property
    def P(self) -> np.ndarray:
        return self.result.P

    def __repr__(self) -> str:
        kind = "continuous" if self.continuous else f"discrete, discount={self.discount}"
        return f"LQR(state_dim={self.state_dim}, action_dim={self.action_dim}, {kind})"

    @classmethod
    def from_model(
        cls,
        model: Any,
        x_eq: Any,
        u_eq: Any,
        Q: Any,
        R: Any,
        *,
        discount: float = 1.0,
        equilibrium_tol: float | None = 1e-8,
        **kwargs: Any,
    ) -> LQR:
        """LQR of ``model``'s linearisation ``(A, B) = model.linearize(x_eq, u_eq)``.

        ``(x_eq [n], u_eq [m])`` must be a fixed point of the model's (discrete) step,
        ``|model.step(x_eq, u_eq) - x_eq| <= equilibrium_tol * max(1, |x_eq|)`` (``None`` skips the
        check; the closed loop then settles off ``x_eq``). :meth:`plan` predicts with
        ``model.step``, and observations go through ``model.state_from_obs`` where the model has
        it. ``kwargs`` are those of :class:`LQR` (``observation_space``, ``action_space``, ...).
        """
        if not callable(getattr(model, "linearize", None)):
            raise TypeError(f"model: expected a model with linearize(state, action), got {model!r}")
        for key in ("x_ref", "u_ref", "continuous", "timestep"):
            if key in kwargs:
                raise ValueError(
                    f"{key}: not an option of LQR.from_model (a model's step is discrete time and its "
                    f"operating point is x_eq, u_eq)"
                )
        n, m = int(model.state_dim), int(model.action_dim)
        x_eq, u_eq = _vector(x_eq, n, name="x_eq"), _vector(u_eq, m, name="u_eq")
        if equilibrium_tol is not None:
            drift = np.asarray(model.step(x_eq, u_eq), dtype=np.float64) - x_eq
            gap = float(np.max(np.abs(drift)))
            if not gap <= equilibrium_tol * max(1.0, float(np.max(np.abs(x_eq)))):
                raise ValueError(
                    f"x_eq, u_eq: not a fixed point of the model (step(x_eq, u_eq) - x_eq = {drift!r}, "
                    f"largest {gap:.3g} > equilibrium_tol={equilibrium_tol}); pass the model's "
                    f"equilibrium, or equilibrium_tol=None to linearise there anyway"
                )
        A, B = model.linearize(x_eq, u_eq)
        return cls(A, B, Q, R, discount=discount, x_ref=x_eq, u_ref=u_eq, model=model, **kwargs)

    @classmethod
    def from_env(
        cls,
        env: Any,
        Q: Any = None,
        R: Any = None,
        *,
        model: Any = None,
        x_eq: Any = None,
        u_eq: Any = None,
        discount: float | None = None,
        **kwargs: Any,
    ) -> LQR:
        """LQR for ``env`` from the model it exposes, with the env's spaces.

        ``model``: given, or ``env.unwrapped.model`` when that has ``linearize`` (the
        ``mbpg/LinearQuadratic-v0`` env's :class:`~mbpg.models.LinearModel`), or for a gymnasium
        MuJoCo env :meth:`mbpg.models.MujocoModel.from_env` (for an RK4 model pass
        ``model=MujocoModel.from_env(env, linearize_integrator="euler")``). ``Q``, ``R`` default to
        the model's ``Q``, ``R`` where it has them, ``discount`` to ``env.unwrapped.discount`` where
        the env has one (else 1), ``x_eq``, ``u_eq`` to zeros.
        """
        base = env.unwrapped
        if model is None:
            model = getattr(base, "model", None)
            if not callable(getattr(model, "linearize", None)):
                import mujoco

                if not isinstance(model, mujoco.MjModel):
                    raise TypeError(
                        f"env: {type(base).__name__} exposes no model with linearize(state, action) "
                        f"(env.unwrapped.model is {type(model).__name__}); pass model="
                    )
                from mbpg.models.mujoco_model import MujocoModel

                model = MujocoModel.from_env(env)
        Q = getattr(model, "Q", None) if Q is None else Q
        R = getattr(model, "R", None) if R is None else R
        if Q is None or R is None:
            raise ValueError(f"Q, R: {type(model).__name__} has no cost matrices; pass Q and R")
        if discount is None:
            discount = float(getattr(base, "discount", 1.0))
        n, m = int(model.state_dim), int(model.action_dim)
        kwargs.setdefault("observation_space", env.observation_space)
        kwargs.setdefault("action_space", env.action_space)
        return cls.from_model(
            model,
            np.zeros(n) if x_eq is None else x_eq,
            np.zeros(m) if u_eq is None else u_eq,
            Q,
            R,
            discount=discount,
            **kwargs,
        )

    # -- the policy -------------------------------------------------------------------------------

    def control(self, x: np.ndarray) -> np.ndarray:
        """``u_ref - K (x - x_ref)`` for states ``x [B, n]``: ``[B, m]`` (unclipped)."""
        return self.u_ref - (x - self.x_ref) @ self.K.T

    def act(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """The LQR action for one observation or a batch; LQR is deterministic, so
        ``deterministic`` (accepted for the Policy contract) changes nothing."""
        x, batched = self._states(obs)
        return self._output(self.control(x), batched)

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def cost_to_go(self, obs: Any) -> Any:
        """``(x - x_ref)' P (x - x_ref)`` for one observation (a float) or a batch (``[B]``)."""
        x, batched = self._states(obs)
        values = self.result.cost_to_go(x - self.x_ref)
        return values if batched else float(values[0])

    def _predict(self) -> Any:
        if self.model is not None:
            return lambda x, u: np.asarray(self.model.step(x, u), dtype=np.float64)
        if not self.continuous:
            return lambda x, u: self.A @ x + self.B @ u
        if self.timestep is None:
            raise ValueError(
                "timestep: plan() of a continuous-time LQR predicts sampled states; pass timestep="
            )
        n, m = self.B.shape
        # Zero-order hold: expm([[A, B], [0, 0]] dt) = [[Ad, Bd], [0, I]] (Van Loan 1978).
        block = np.zeros((n + m, n + m))
        block[:n, :n], block[:n, n:] = self.A, self.B
        exp = scipy.linalg.expm(block * self.timestep)
        Ad, Bd = exp[:n, :n], exp[:n, n:]
        return lambda x, u: Ad @ x + Bd @ u

    def plan(self, obs: Any) -> PlanResult:
        """The predicted closed loop over ``horizon`` steps from one observation.

        ``actions [H, m]``, ``states [H + 1, n]`` (by ``model.step`` for :meth:`from_model`, else
        by ``(A, B)``), ``cost`` the LQ cost-to-go ``(x - x_ref)' P (x - x_ref)`` (exact for a linear
        system), ``success`` True (the Riccati solution exists: it was checked at construction).
        """
        start = time.perf_counter()
        predict = self._predict()
        x = self._single_state(obs)
        states, actions = [x], []
        for _ in range(self.horizon):
            u = self._output(self.control(x[None]), True)[0].astype(np.float64)
            x = predict(x, u)
            actions.append(u)
            states.append(x)
        return PlanResult(
            actions=np.stack(actions),
            states=np.stack(states),
            cost=self.result.cost_to_go(states[0] - self.x_ref),
            success=True,
            status="riccati solution",
            solve_time=time.perf_counter() - start,
        )


# -- finite-horizon, time-varying LQR -----------------------------------------------------------


def _sequence(value: Any, horizon: int | None, *, name: str) -> tuple[list, int | None]:
    """A constant matrix or a ``[H, ...]`` stack of them, as a list (one or H entries)."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 3:
        if horizon is not None and arr.shape[0] != horizon:
            raise ValueError(f"{name}: expected {horizon} matrices (the horizon), got shape {arr.shape}")
        return list(arr), arr.shape[0]
    if arr.ndim > 3:
        raise ValueError(f"{name}: expected a matrix or a [horizon, ...] stack, got shape {arr.shape}")
    return [arr], horizon


PAST_HORIZON = ("raise", "restart")


class FiniteHorizonLQR(_StateFeedback):
    """Finite-horizon LQR: time-varying gains ``K_t`` by the backward Riccati recursion.

    Minimises ``sum_{t<H} gamma^t (dx_t' Q_t dx_t + du_t' R_t du_t) + gamma^H dx_H' Q_f dx_H``
    subject to ``x_{t+1} = A_t x_t + B_t u_t`` (see the module docstring), with
    ``dx = x - x_ref``, ``du = u - u_ref``.

    Args:
        A, B, Q, R: constant matrices or ``[H, ...]`` stacks (time-varying); the horizon is
            their length, or ``horizon`` when all are constant.
        horizon: ``H``, the number of controlled steps.
        Q_final: terminal cost ``Q_f [n, n]``; zeros when None, which matches an environment
            truncated after ``H`` rewards (the last gain is then zero). Pass the infinite-horizon
            ``P`` to approximate the stationary LQR.
        discount: ``gamma`` in ``(0, 1]``.
        x_ref, u_ref: a constant set point, an equilibrium of every ``(A_t, B_t)`` (checked).
        past_horizon: what :meth:`act` does once ``H`` actions have been taken since
            :meth:`reset`: ``"raise"`` (``RuntimeError``) or ``"restart"`` (the time index wraps to
            0, for back-to-back episodes of length ``H`` from an evaluator that does not call
            ``reset``).
        observation_space, action_space, clip: as for :class:`LQR`.

    The policy has an internal time index ``t`` (:attr:`time`), 0 after :meth:`reset`, advanced
    by one on every :meth:`act` call; a batch of observations is taken to be at the same ``t``.
    """

    def __init__(
        self,
        A: Any,
        B: Any,
        Q: Any,
        R: Any,
        *,
        horizon: int | None = None,
        Q_final: Any = None,
        discount: float = 1.0,
        x_ref: Any = None,
        u_ref: Any = None,
        past_horizon: str = "raise",
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
        clip: bool = False,
    ) -> None:
        if horizon is not None:
            horizon = _check_horizon(horizon)
        As, horizon = _sequence(A, horizon, name="A")
        Bs, horizon = _sequence(B, horizon, name="B")
        Qs, horizon = _sequence(Q, horizon, name="Q")
        Rs, horizon = _sequence(R, horizon, name="R")
        if horizon is None:
            raise ValueError("horizon: expected a positive integer when A, B, Q and R are all constant")
        if past_horizon not in PAST_HORIZON:
            raise ValueError(f"past_horizon: expected one of {list(PAST_HORIZON)}, got {past_horizon!r}")
        self.past_horizon = past_horizon
        self.horizon = horizon
        self.discount = gamma = check_discount(discount)
        checked = []
        for t in range(horizon):
            at_t = [seq[t] if len(seq) > 1 else seq[0] for seq in (As, Bs, Qs, Rs)]
            try:
                checked.append(lq.check_system(*at_t))
            except ValueError as error:
                raise ValueError(f"at time step {t}: {error}") from error
        self.A = np.stack([c[0] for c in checked])
        self.B = np.stack([c[1] for c in checked])
        self.Q = np.stack([c[2] for c in checked])
        self.R = np.stack([c[3] for c in checked])
        n, m = self.B.shape[1:]
        if Q_final is None:
            Q_final = np.zeros((n, n))
        self.Q_final = _psd(Q_final, n, name="Q_final")
        self.x_ref, self.u_ref = _vector(x_ref, n, name="x_ref"), None
        for t in range(horizon):
            try:
                _, u_t = _set_point(self.A[t], self.B[t], self.x_ref, u_ref, continuous=False, tol=1e-8)
            except ValueError as error:
                raise ValueError(f"at time step {t}: {error}") from error
            if self.u_ref is not None and not np.allclose(u_t, self.u_ref, rtol=0, atol=1e-8):
                raise ValueError(
                    f"u_ref: x_ref needs a different u_ref at time step {t} ({u_t!r}) than before "
                    f"({self.u_ref!r}); a constant set point must be held by a constant input"
                )
            self.u_ref = u_t if u_ref is None else _vector(u_ref, m, name="u_ref")
        self.result = self._recursion(gamma)
        self.time = 0
        self._init_io(
            n, m, model=None, observation_space=observation_space, action_space=action_space, clip=clip
        )

    def _recursion(self, gamma: float) -> LQRResult:
        H, n, m = self.horizon, self.A.shape[1], self.B.shape[2]
        K = np.zeros((H, m, n))
        P = np.zeros((H + 1, n, n))
        P[H] = self.Q_final
        for t in reversed(range(H)):
            A, B, Q, R, P_next = self.A[t], self.B[t], self.Q[t], self.R[t], P[t + 1]
            K[t] = np.linalg.solve(R + gamma * B.T @ P_next @ B, gamma * B.T @ P_next @ A)
            closed = A - B @ K[t]
            # Joseph-like form: a sum of symmetric PSD terms, symmetric and PSD in floating point.
            P_t = Q + K[t].T @ R @ K[t] + gamma * closed.T @ P_next @ closed
            P[t] = 0.5 * (P_t + P_t.T)
        poles = np.stack([np.linalg.eigvals(self.A[t] - self.B[t] @ K[t]) for t in range(H)])
        return LQRResult(K=K, P=P, closed_loop_poles=poles, discount=gamma, continuous=False)

    @property
    def K(self) -> np.ndarray:
        return self.result.K

    @property
    def P(self) -> np.ndarray:
        return self.result.P

    def __repr__(self) -> str:
        return (
            f"FiniteHorizonLQR(state_dim={self.state_dim}, action_dim={self.action_dim}, "
            f"horizon={self.horizon}, time={self.time})"
        )

    def reset(self) -> None:
        """Back to the first time step."""
        self.time = 0

    def _current_time(self) -> int:
        if self.time < self.horizon:
            return self.time
        if self.past_horizon == "restart":
            self.time = 0
            return 0
        raise RuntimeError(
            f"FiniteHorizonLQR: all {self.horizon} steps of the horizon have been taken; call reset() "
            f"(or construct with past_horizon='restart')"
        )

    def act(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """``u_ref - K_t (x - x_ref)`` at the current time ``t``, which then advances by one.

        Deterministic; ``deterministic`` is accepted for the Policy contract.
        """
        x, batched = self._states(obs)
        t = self._current_time()
        u = self.u_ref - (x - self.x_ref) @ self.K[t].T
        self.time = t + 1
        return self._output(u, batched)

    def plan(self, obs: Any) -> PlanResult:
        """The rest of the horizon from the current time ``t`` (not advanced):
        ``actions [H - t, m]``, ``states [H - t + 1, n]`` by ``(A_s, B_s)``, ``cost`` the optimal
        cost-to-go ``dx' P_t dx`` (including the terminal cost)."""
        start = time.perf_counter()
        x = self._single_state(obs)
        t0 = self._current_time()
        states, actions = [x], []
        for t in range(t0, self.horizon):
            u = self._output(self.u_ref - self.K[t] @ (x - self.x_ref), True)[0].astype(np.float64)
            x = self.A[t] @ x + self.B[t] @ u
            actions.append(u)
            states.append(x)
        return PlanResult(
            actions=np.stack(actions),
            states=np.stack(states),
            cost=self.result.cost_to_go(states[0] - self.x_ref, time=t0),
            success=True,
            status="riccati recursion",
            solve_time=time.perf_counter() - start,
        )


# -- iterative LQR ------------------------------------------------------------------------------


class Cost(Protocol):
    """A trajectory cost ``sum_{t<H} stage(x_t, u_t) + final(x_H)`` with its derivatives.

    Shapes: ``x [T, n]``, ``u [T, m]``; ``stage -> [T]``; ``stage_derivatives -> (l_x [T, n],
    l_u [T, m], l_xx [T, n, n], l_uu [T, m, m], l_ux [T, m, n])``; ``final(x [n]) -> float``;
    ``final_derivatives(x [n]) -> (V_x [n], V_xx [n, n])``.
    """

    def stage(self, x: np.ndarray, u: np.ndarray) -> np.ndarray: ...

    def stage_derivatives(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]: ...

    def final(self, x: np.ndarray) -> float: ...

    def final_derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]: ...


def _wrap(angle: np.ndarray) -> np.ndarray:
    return ((angle + np.pi) % (2 * np.pi)) - np.pi


class QuadraticCost:
    """``dx' Q dx + du' R du`` per stage and ``dx_H' Q_final dx_H`` at the end.

    ``dx = x - x_ref`` with the components in ``periodic`` (angles) wrapped to ``[-pi, pi)`` as
    gymnasium's ``angle_normalize`` does, ``du = u - u_ref``. The derivatives are exact (almost
    everywhere for wrapped components: the wrap is a shift by a multiple of ``2 pi``).

    Args:
        Q: ``[n, n]`` PSD. R: ``[m, m]`` PD. Q_final: ``[n, n]`` PSD (``Q`` when None).
        x_ref: ``[n]`` (zeros). u_ref: ``[m]`` (zeros). periodic: indices of angle components.
    """

    def __init__(
        self,
        Q: Any,
        R: Any,
        *,
        Q_final: Any = None,
        x_ref: Any = None,
        u_ref: Any = None,
        periodic: tuple[int, ...] = (),
    ) -> None:
        Q = check_matrix(Q, name="Q")
        R = check_matrix(R, name="R")
        n, m = Q.shape[0], R.shape[0]
        _, _, self.Q, self.R = lq.check_system(np.zeros((n, n)), np.zeros((n, m)), Q, R)
        Q_final = self.Q if Q_final is None else Q_final
        self.Q_final = _psd(Q_final, n, name="Q_final")
        self.x_ref, self.u_ref = _vector(x_ref, n, name="x_ref"), _vector(u_ref, m, name="u_ref")
        self.periodic = tuple(int(i) for i in periodic)
        if any(not 0 <= i < n for i in self.periodic):
            raise ValueError(f"periodic: expected state indices in [0, {n}), got {periodic!r}")
        self.state_dim, self.action_dim = n, m

    def _dx(self, x: np.ndarray) -> np.ndarray:
        dx = np.asarray(x, dtype=np.float64) - self.x_ref
        if self.periodic:
            dx[..., list(self.periodic)] = _wrap(dx[..., list(self.periodic)])
        return dx

    def stage(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        dx, du = self._dx(x), np.asarray(u, dtype=np.float64) - self.u_ref
        return np.einsum("ti,ij,tj->t", dx, self.Q, dx) + np.einsum("ti,ij,tj->t", du, self.R, du)

    def stage_derivatives(self, x: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, ...]:
        T = x.shape[0]
        dx, du = self._dx(x), np.asarray(u, dtype=np.float64) - self.u_ref
        return (
            2.0 * dx @ self.Q,
            2.0 * du @ self.R,
            np.broadcast_to(2.0 * self.Q, (T, *self.Q.shape)),
            np.broadcast_to(2.0 * self.R, (T, *self.R.shape)),
            np.zeros((T, self.action_dim, self.state_dim)),
        )

    def final(self, x: np.ndarray) -> float:
        dx = self._dx(x)
        return float(dx @ self.Q_final @ dx)

    def final_derivatives(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return 2.0 * self.Q_final @ self._dx(x), 2.0 * self.Q_final


def pendulum_swing_up_cost(*, final_weight: float = 1.0) -> QuadraticCost:
    """The cost of gymnasium's Pendulum-v1, ``angle_normalize(theta)^2 + 0.1 theta_dot^2 +
    0.001 u^2`` (its negative reward), on the state ``(theta, theta_dot)``; the terminal cost is
    ``final_weight`` times the state part."""
    Q = np.diag([1.0, 0.1])
    return QuadraticCost(Q, [[0.001]], Q_final=float(final_weight) * Q, periodic=(0,))


# Tassa et al.'s step sizes: 1 down to 1e-3 in 11 log-spaced steps.
LINE_SEARCH = tuple(float(a) for a in 10.0 ** np.linspace(0.0, -3.0, 11))


@dataclass(frozen=True)
class ILQRSolution:
    """An iLQR solve: ``states [H + 1, n]``, ``actions [H, m]``, feedback ``gains [H, m, n]``
    (``u = u_t + K_t (x - x_t)`` near the trajectory), ``cost``, ``iterations``, final
    regularisation ``mu``, ``success``, ``status``."""

    states: np.ndarray
    actions: np.ndarray
    gains: np.ndarray
    cost: float
    iterations: int
    mu: float
    success: bool
    status: str


class ILQR(_StateFeedback):
    """Iterative LQR (Li & Todorov 2004; Tassa et al. 2012) as a receding-horizon planner.

    Each :meth:`plan` optimises the open-loop actions over ``horizon`` steps from the current
    state: linearise the model along the trajectory (``model.linearize``), a backward pass
    computes the feedforward ``k_t`` and feedback ``K_t`` of the local quadratic problem with the
    regularised Hessians (Tassa et al. 2012, eq. 10: ``V_xx + mu I`` inside ``Q_uu``, ``Q_ux``),
    and a forward pass rolls ``u_t + alpha k_t + K_t (x - x_t)`` through the *true* model, backtracking
    ``alpha`` until the cost falls by at least ``acceptance`` times the predicted decrease.
    ``mu`` follows the Levenberg-Marquardt schedule of Tassa et al. 2012 (Sec. II.F): raised by a
    growing factor when ``Q_uu`` is not positive definite or no step is accepted, lowered after
    an accepted step. Controls are clamped to ``[action_low, action_high]``; a control at its bound
    that the step pushes outward gets no feedforward or feedback (Tassa et al. 2014, Sec. III).

    The line search rolls all ``alpha`` at once as one batch through ``model.step``.

    Args:
        model: a model with batched ``step`` and ``linearize``; observations go through its
            ``state_from_obs`` when it has one.
        cost: a :class:`Cost` (e.g. :class:`QuadraticCost`, :func:`pendulum_swing_up_cost`).
        horizon: planning horizon ``H``.
        action_low, action_high: control bounds ``[m]``; default the model's ``action_low`` /
            ``action_high`` where it has them, else the bounds of ``action_space``, else none.
        max_iterations: iterations per :meth:`plan`.
        tolerance: converged when an accepted step lowers the cost by less than
            ``tolerance * (1 + |J|)``, or the predicted decrease is that small.
        mu_init, mu_min, mu_max, mu_factor: the regularisation schedule (``Delta_0 = mu_factor``);
            reaching ``mu_max`` ends the solve unsuccessfully.
        line_search: the step sizes ``alpha`` tried, largest first.
        acceptance: the ratio of actual to predicted decrease a step needs (Tassa's ``z``).
        initial_actions: ``[H, m]`` first guess (zeros when None).
        observation_space, action_space: Boxes (see :class:`LQR`).

    Warm start: after a plan the solution is shifted by one step (the last action repeated) and
    used as the first guess of the next plan, per row of a batch of observations of the same
    size; :meth:`reset` forgets it. :attr:`last_results` holds the :class:`ILQRSolution` of each
    row of the last :meth:`act`, and ``stats`` counts plans and unsuccessful plans.
    """

    def __init__(
        self,
        model: Any,
        cost: Cost,
        *,
        horizon: int,
        action_low: Any = None,
        action_high: Any = None,
        max_iterations: int = 50,
        tolerance: float = 1e-6,
        mu_init: float = 1.0,
        mu_min: float = 1e-6,
        mu_max: float = 1e10,
        mu_factor: float = 2.0,
        line_search: Any = LINE_SEARCH,
        acceptance: float = 1e-4,
        initial_actions: Any = None,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
    ) -> None:
        for capability in ("step", "linearize"):
            if not callable(getattr(model, capability, None)):
                raise TypeError(f"model: expected a model with {capability}(state, action), got {model!r}")
        for capability in ("stage", "stage_derivatives", "final", "final_derivatives"):
            if not callable(getattr(cost, capability, None)):
                raise TypeError(f"cost: expected a Cost with {capability}(...), got {cost!r}")
        self.model, self.cost = model, cost
        n, m = int(model.state_dim), int(model.action_dim)
        self.horizon = _check_horizon(horizon)
        self.max_iterations = _check_horizon(max_iterations, name="max_iterations")
        for name, value in (("tolerance", tolerance), ("mu_min", mu_min), ("mu_max", mu_max)):
            if not (np.isfinite(value) and value > 0):
                raise ValueError(f"{name}: expected a positive number, got {value}")
        if not (np.isfinite(mu_init) and mu_init >= 0):
            raise ValueError(f"mu_init: expected a non-negative number, got {mu_init}")
        if not (np.isfinite(mu_factor) and mu_factor > 1):
            raise ValueError(f"mu_factor: expected a number > 1, got {mu_factor}")
        if not 0 <= acceptance < 1:
            raise ValueError(f"acceptance: expected a number in [0, 1), got {acceptance}")
        alphas = np.asarray(line_search, dtype=np.float64).reshape(-1)
        if alphas.size == 0 or np.any(~np.isfinite(alphas)) or np.any(alphas <= 0) or np.any(alphas > 1):
            raise ValueError(f"line_search: expected step sizes in (0, 1], got {line_search!r}")
        self.line_search = np.sort(alphas)[::-1]
        self.tolerance, self.acceptance = float(tolerance), float(acceptance)
        self.mu_init, self.mu_min, self.mu_max, self.mu_factor = (
            float(mu_init),
            float(mu_min),
            float(mu_max),
            float(mu_factor),
        )
        self._init_io(
            n, m, model=model, observation_space=observation_space, action_space=action_space, clip=False
        )
        space_low, space_high = self.action_space.low.reshape(-1), self.action_space.high.reshape(-1)
        low = getattr(model, "action_low", space_low) if action_low is None else action_low
        high = getattr(model, "action_high", space_high) if action_high is None else action_high
        self.action_low = np.broadcast_to(np.asarray(low, dtype=np.float64), (m,)).copy()
        self.action_high = np.broadcast_to(np.asarray(high, dtype=np.float64), (m,)).copy()
        if np.any(np.isnan(self.action_low)) or np.any(self.action_low >= self.action_high):
            raise ValueError(
                f"action_low, action_high: expected low < high, got {self.action_low!r} and "
                f"{self.action_high!r}"
            )
        if initial_actions is None:
            self.initial_actions = np.zeros((self.horizon, m))
        else:
            self.initial_actions = np.asarray(initial_actions, dtype=np.float64)
            if self.initial_actions.shape != (self.horizon, m) or not np.all(
                np.isfinite(self.initial_actions)
            ):
                raise ValueError(
                    f"initial_actions: expected finite values of shape ({self.horizon}, {m}), got "
                    f"{np.shape(initial_actions)}"
                )
        self._warm: np.ndarray | None = None  # [B, H, m]
        self.last_results: tuple[ILQRSolution, ...] = ()
        self.stats = {"plans": 0, "unsuccessful": 0}

    def __repr__(self) -> str:
        return f"ILQR(model={self.model!r}, horizon={self.horizon}, max_iterations={self.max_iterations})"

    def reset(self) -> None:
        """Forget the warm start."""
        self._warm = None

    # -- the algorithm ----------------------------------------------------------------------------

    def _rollouts(self, x0: np.ndarray, nominal: tuple | None, us: np.ndarray, k=None, K=None):
        """Roll ``u_t + alpha k_t + K_t (x - x_t)`` for every alpha (or ``us`` open loop) at once.

        Returns ``states [A, H + 1, n]``, ``actions [A, H, m]``, ``costs [A]`` (inf where a rollout
        left the finite numbers).
        """
        alphas = self.line_search if nominal is not None else np.ones(1)
        count, H = alphas.size, self.horizon
        X = np.empty((count, H + 1, self.state_dim))
        U = np.empty((count, H, self.action_dim))
        X[:, 0] = x0
        with np.errstate(all="ignore"):
            for t in range(H):
                u = np.broadcast_to(us[t], (count, self.action_dim)).copy()
                if nominal is not None:
                    u = u + alphas[:, None] * k[t] + (X[:, t] - nominal[0][t]) @ K[t].T
                U[:, t] = np.clip(u, self.action_low, self.action_high)
                X[:, t + 1] = self.model.step(X[:, t], U[:, t])
            costs = self.cost.stage(X[:, :-1].reshape(-1, self.state_dim), U.reshape(-1, self.action_dim))
            costs = costs.reshape(count, H).sum(axis=1)
            costs = costs + np.array([self.cost.final(X[i, -1]) for i in range(count)])
        finite = np.isfinite(costs) & np.all(np.isfinite(X), axis=(1, 2))
        return X, U, np.where(finite, costs, np.inf)

    def _backward(self, xs, us, derivatives, mu):
        """Gains ``k [H, m]``, ``K [H, m, n]`` and the predicted decrease terms, or None when a
        regularised ``Q_uu`` is not positive definite."""
        fx, fu, lx, lu, lxx, luu, lux = derivatives
        H, n, m = self.horizon, self.state_dim, self.action_dim
        Vx, Vxx = self.cost.final_derivatives(xs[-1])
        k, K = np.zeros((H, m)), np.zeros((H, m, n))
        dV0 = dV1 = 0.0
        at_low, at_high = us <= self.action_low, us >= self.action_high
        maybe_clamped = np.any(at_low | at_high, axis=1)
        for t in reversed(range(H)):
            A, B = fx[t], fu[t]
            At, Bt = A.T, B.T
            VA, VB = Vxx @ A, Vxx @ B
            Qx = lx[t] + At @ Vx
            Qu = lu[t] + Bt @ Vx
            Qxx = lxx[t] + At @ VA
            Quu = luu[t] + Bt @ VB
            Qux = lux[t] + Bt @ VA
            # Tassa et al. 2012, eq. 10: regularise the state-cost Hessian, V_xx + mu I, which keeps
            # the new trajectory close to the old one in state (not control) space.
            Quu_reg = Quu + mu * (Bt @ B)
            Qux_reg = Qux + mu * (Bt @ A) if mu else Qux
            Quu_reg = 0.5 * (Quu_reg + Quu_reg.T)
            try:
                np.linalg.cholesky(Quu_reg)  # the positive-definiteness test of the step
            except np.linalg.LinAlgError:
                return None
            solved = -np.linalg.solve(Quu_reg, np.column_stack([Qu, Qux_reg]))
            k_t, K_t = solved[:, 0], solved[:, 1:]
            if maybe_clamped[t]:
                # Controls at a bound that the step pushes further out are clamped: no feedforward
                # and no feedback through them (Tassa et al. 2014, Sec. III.B); re-solve the rest.
                clamped = (at_low[t] & (k_t < 0)) | (at_high[t] & (k_t > 0))
                if clamped.any():
                    free = ~clamped
                    k_t, K_t = np.zeros(m), np.zeros((m, n))
                    if free.any():
                        sub = Quu_reg[np.ix_(free, free)]
                        k_t[free] = -np.linalg.solve(sub, Qu[free])
                        K_t[free] = -np.linalg.solve(sub, Qux_reg[free])
            k[t], K[t] = k_t, K_t
            Quu_k = Quu @ k_t
            dV0 += float(k_t @ Qu)
            dV1 += 0.5 * float(k_t @ Quu_k)
            # Tassa et al. 2012, eq. 11: the value update with the unregularised Q terms.
            KtQux = K_t.T @ Qux
            Vx = Qx + K_t.T @ (Quu_k + Qu) + Qux.T @ k_t
            Vxx = Qxx + K_t.T @ Quu @ K_t + KtQux + KtQux.T
            Vxx = 0.5 * (Vxx + Vxx.T)
        return k, K, np.array([dV0, dV1])

    def _jacobians(self, xs: np.ndarray, us: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``model.linearize`` along the trajectory as ``[H, n, n]``, ``[H, n, m]``; a model whose
        Jacobians are the same everywhere (:class:`~mbpg.models.LinearModel`) returns one pair."""
        H, n, m = self.horizon, self.state_dim, self.action_dim
        fx, fu = (np.asarray(a, dtype=np.float64) for a in self.model.linearize(xs, us))
        if fx.shape == (n, n) and fu.shape == (n, m):
            return np.broadcast_to(fx, (H, n, n)), np.broadcast_to(fu, (H, n, m))
        if fx.shape != (H, n, n) or fu.shape != (H, n, m):
            raise ValueError(
                f"model.linearize: expected Jacobians of shape ({H}, {n}, {n}) and ({H}, {n}, {m}) for a "
                f"batch of {H}, got {fx.shape} and {fu.shape}"
            )
        return fx, fu

    def _raise_mu(self, mu: float, delta: float) -> tuple[float, float]:
        delta = max(self.mu_factor, delta * self.mu_factor)
        return max(self.mu_min, mu * delta), delta

    def _lower_mu(self, mu: float, delta: float) -> tuple[float, float]:
        delta = min(1.0 / self.mu_factor, delta / self.mu_factor)
        mu = mu * delta
        return (mu if mu > self.mu_min else 0.0), delta

    def optimize(self, x0: Any, initial_actions: Any = None) -> ILQRSolution:
        """Run iLQR from state ``x0 [n]`` (a first guess ``[H, m]``; else :attr:`initial_actions`)."""
        x0 = _vector(x0, self.state_dim, name="x0")
        us = (
            self.initial_actions if initial_actions is None else np.asarray(initial_actions, dtype=np.float64)
        )
        if us.shape != (self.horizon, self.action_dim):
            raise ValueError(
                f"initial_actions: expected shape ({self.horizon}, {self.action_dim}), got {us.shape}"
            )
        X, U, J = self._rollouts(x0, None, np.clip(us, self.action_low, self.action_high))
        if not np.isfinite(J[0]) and initial_actions is not None:
            X, U, J = self._rollouts(x0, None, np.zeros_like(us))  # a diverging warm start: start cold
        if not np.isfinite(J[0]):
            raise FloatingPointError(
                f"ILQR: the rollout of the first guess from x0={x0!r} is not finite (the model diverges)"
            )
        xs, us, cost = X[0], U[0], float(J[0])
        mu, delta = self.mu_init, 1.0
        gains = np.zeros((self.horizon, self.action_dim, self.state_dim))
        status, success, iteration = "max_iterations", False, 0
        derivatives = None
        while iteration < self.max_iterations:
            iteration += 1
            if derivatives is None:
                fx, fu = self._jacobians(xs[:-1], us)
                derivatives = (fx, fu, *self.cost.stage_derivatives(xs[:-1], us))
            backward = self._backward(xs, us, derivatives, mu)
            if backward is None:
                mu, delta = self._raise_mu(mu, delta)
                if mu > self.mu_max:
                    status = f"regularization_limit: Q_uu not positive definite at mu > {self.mu_max:g}"
                    break
                continue
            k, K, dV = backward
            expected = -(self.line_search * dV[0] + self.line_search**2 * dV[1])
            if expected[0] <= self.tolerance * (1.0 + abs(cost)):
                if mu > 0.0:
                    # A regularised step may predict little only because of mu: retry without it.
                    mu, delta = 0.0, 1.0
                    continue
                gains, status, success = K, "converged: predicted decrease below tolerance", True
                break
            X, U, J = self._rollouts(xs[0], (xs, us), us, k, K)
            ratio = np.where(expected > 0, (cost - J) / np.where(expected > 0, expected, 1.0), -np.inf)
            accepted = np.flatnonzero((ratio > self.acceptance) & np.isfinite(J))
            if accepted.size == 0:
                mu, delta = self._raise_mu(mu, delta)
                if mu > self.mu_max:
                    status = f"regularization_limit: no step size lowered the cost at mu > {self.mu_max:g}"
                    break
                continue
            best = accepted[0]  # the largest accepted step
            decrease = cost - float(J[best])
            xs, us, cost, gains = X[best], U[best], float(J[best]), K
            derivatives = None
            mu, delta = self._lower_mu(mu, delta)
            # Only an unregularised step's small decrease means convergence; a damped one may
            # be small only because mu held it back (mu reaches 0 below mu_min, Tassa's schedule).
            if decrease < self.tolerance * (1.0 + abs(cost)) and mu == 0.0:
                status, success = "converged: cost decrease below tolerance", True
                break
        return ILQRSolution(
            states=xs,
            actions=us,
            gains=gains,
            cost=cost,
            iterations=iteration,
            mu=mu,
            success=success,
            status=status,
        )

    def _solve_rows(self, x: np.ndarray) -> list[ILQRSolution]:
        warm = self._warm if self._warm is not None and self._warm.shape[0] == x.shape[0] else None
        solutions = [self.optimize(x[i], None if warm is None else warm[i]) for i in range(x.shape[0])]
        # Receding horizon: the next plan starts from this one shifted by a step.
        self._warm = np.stack([np.concatenate([s.actions[1:], s.actions[-1:]]) for s in solutions])
        self.stats["plans"] += len(solutions)
        self.stats["unsuccessful"] += sum(not s.success for s in solutions)
        self.last_results = tuple(solutions)
        return solutions

    def plan(self, obs: Any) -> PlanResult:
        """Optimise from one observation: ``actions [H, m]``, ``states [H + 1, n]``, ``cost``, and
        ``success``/``status`` of the solve. An unsuccessful solve still returns the lowest-cost
        trajectory found (each iterate is a true rollout of the model, whose cost only falls), and
        says so in ``fallback="best_iterate"``."""
        start = time.perf_counter()
        solution = self._solve_rows(self._single_state(obs)[None])[0]
        return PlanResult(
            actions=solution.actions,
            states=solution.states,
            cost=solution.cost,
            success=solution.success,
            status=f"{solution.status} ({solution.iterations} iterations)",
            fallback="" if solution.success else "best_iterate",
            solve_time=time.perf_counter() - start,
        )

    def act(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """The first planned action for one observation or a batch (one plan per row).

        Deterministic; ``deterministic`` is accepted for the Policy contract.
        """
        x, batched = self._states(obs)
        solutions = self._solve_rows(x)
        return self._output(np.stack([s.actions[0] for s in solutions]), batched)
