"""Linear-quadratic regulators as planners: infinite-horizon LQR here, finite-horizon LQR in
:mod:`planners.finite_horizon_lqr`, iterative LQR in :mod:`planners.ilqr`.

* :class:`LQR` — the infinite-horizon regulator ``u = u_ref - K (x - x_ref)`` of
  ``min sum_t gamma^t (dx' Q dx + du' R du)`` (discrete time, ``control.dlqr`` through
  :func:`mbpg.lq.dlqr`; discounting is the undiscounted Riccati equation of
  ``(sqrt(gamma) A, sqrt(gamma) B)``, Bertsekas, *Dynamic Programming and Optimal Control* I,
  Sec. 4.1) or of ``min int (dx' Q dx + du' R du) dt`` (continuous time, ``control.lqr``), with
  ``dx = x - x_ref``, ``du = u - u_ref``. Built from matrices, from any model with
  ``linearize(state, action)`` at an operating point, or from an environment that exposes a model.
* :class:`~planners.finite_horizon_lqr.FiniteHorizonLQR` — time-varying gains by the backward
  Riccati recursion (Anderson & Moore 1990, Sec. 2.4).
* :class:`~planners.ilqr.ILQR` — iterative LQR for nonlinear models (Li & Todorov 2004; Tassa et
  al. 2012, 2014), a receding-horizon planner warm-started by shifting.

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
from typing import Any

import control
import numpy as np
import scipy.linalg
from gymnasium import spaces

from mbpg import lq
from mbpg.results import PlanResult
from mbpg.validation import check_discount
from planners._state_feedback import _check_horizon, _StateFeedback, _vector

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


# -- infinite-horizon LQR -----------------------------------------------------------------------


class LQR(_StateFeedback):
    """Infinite-horizon LQR as a policy: ``u = u_ref - K (x - x_ref)``.

    Args:
        A: the system's state matrix ``[n, n]`` (a scalar is ``[1, 1]``).
        B: its input matrix ``[n, m]``.
        Q: the state cost ``[n, n]``.
        R: the action cost ``[m, m]``.
        discount: ``gamma`` in ``(0, 1]`` (discrete time only).
        continuous: continuous-time LQR (``control.lqr``) instead of discrete (``control.dlqr``).
        x_ref: the set point ``[n]`` (zeros when None).
        u_ref: the input that holds ``x_ref`` ``[m]``; solved for when None. ``(x_ref, u_ref)``
            must be an equilibrium of ``(A, B)`` (checked, ``ValueError`` otherwise).
        observation_space: a Box; an unbounded one of dimension ``n`` when None. Observations are
            states unless the model (see :meth:`from_model`) converts them.
        action_space: a Box; an unbounded one of dimension ``m`` when None.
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
