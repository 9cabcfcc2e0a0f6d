"""Gradient-based nonlinear MPC: multiple shooting in casadi, solved by SQP, real-time iterations or ipopt.

At each step the planner solves, from the current state ``x0``,

    min_{x_0..x_H, u_0..u_{H-1}}  sum_{k<H} l(x_k, u_k) + V_f(x_H)
    s.t.  x_0 = x0,   x_{k+1} = f(x_k, u_k),   x_low <= x_k <= x_high,   u_low <= u_k <= u_high

(multiple shooting: states and actions are both decision variables, the dynamics are equality
constraints; Bock & Plitt 1984, Diehl et al. 2006 "Fast direct multiple shooting algorithms").
``l`` is quadratic about a reference, ``(x - x_r)' Q (x - x_r) + (u - u_r)' R (u - u_r)``, or any
casadi function; ``V_f`` is by default the LQR value ``(x - x_r)' P (x - x_r)`` of the model's
linearisation at the reference (Chen & Allgöwer 1998: with the exact linear model and inactive
constraints the horizon-H problem then equals the infinite-horizon one and ``u_0 = -K x0``).

The NLP is built once in the vector ``w = [vec(X); vec(U)]`` with ``x0`` as its parameter and the
box bounds as bounds on ``w``, and handed to casadi's ``nlpsol``; each step calls that Function
directly, warm-started from the previous solution and its multipliers shifted by one step (the last
knot repeated; a casadi Function does the shift, so nothing leaves casadi between steps). Three
solvers, ``MPCConfig(solver=...)``:

* ``"sqp"`` (default) — sequential quadratic programming (Nocedal & Wright 2006, *Numerical
  Optimization*, ch. 18: the local SQP method, Algorithm 18.1, with a line search on a merit
  function as in Algorithm 18.3) by casadi's
  ``sqpmethod``: the exact Hessian of the Lagrangian, whose diagonal blocks (one per stage
  ``(x_k, u_k)``, multiple shooting makes it block diagonal) have their eigenvalues clipped to be
  positive, and each QP solved by casadi's active-set ``qrqp``. Iterates to ``tolerance`` like ipopt, so
  it finds the same local solution; from a warm start close to it one or two QPs suffice. Where
  the line search stalls (casadi's ``Search_Direction_Becomes_Too_Small``), full SQP steps go on
  from the stalled iterate and their convergence test decides.
* ``"rti"`` — the real-time iteration (Diehl, Bock & Schlöder 2005, "A real-time iteration scheme
  for nonlinear optimization in optimal feedback control", SIAM J. Control Optim. 43(5)):
  ``rti_iterations`` full-step SQP iterations per step (one QP each) from the shifted solution,
  with the measured state entering the QP linearly through the constraint ``x_0 = x0`` (their
  initial value embedding). It does not iterate to convergence, so the plan's dynamics defects are
  of second order in the step rather than zero; the first step of a trajectory, and the step after
  any failure, solve with ``"sqp"`` to ``tolerance`` instead. A step counts as failed when the SQP method
  reports anything but convergence or its iteration limit, or when the QP step violates the
  linearised constraints or the bounds by more than :data:`RTI_FEASIBILITY_TOL` (the SQP method
  does not report a failed QP as such after one iteration).
* ``"ipopt"`` — the interior-point method of Wächter & Biegler 2006 (Math. Program. 106(1)); with
  ``compiled=False`` through casadi ``Opti`` and ``opti.solve()`` (the bounds as constraints).
  Shifted multipliers are passed too, which ipopt uses with ``warm_start_init_point="yes"``.

Failure is never silent. When the solver does not report success (or ``x0`` is not finite) the plan
has ``success=False``, the solver's ``return_status``, and a fallback, in this order:

1. ``"shifted_plan"`` — the last successful plan shifted by the number of steps since it was made
   (its last action repeated to fill the horizon), while it still has planned actions left;
2. ``"lqr"`` — ``u = u_r - K (x0 - x_r)`` clipped to the action bounds, where an LQR gain exists;
3. ``"zero"`` — the zero action (projected into the action bounds).

The failed iterate is never applied. Each fallback is counted in :attr:`MPC.fallback_count`;
``MPCConfig(strict=True)`` raises :class:`PlanningError` instead.
"""

from __future__ import annotations

import math
import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import casadi
import numpy as np
from gymnasium import spaces

from mbpg import lq
from mbpg.results import PlanResult
from mbpg.validation import check_symmetric
from planners._config import Configured, check_choice, check_integers, check_number
from planners._rows import first_actions_by_row, observation_state
from planners.casadi_models import ensemble_to_casadi, torch_mlp_to_casadi

__all__ = [
    "MPC",
    "MPCConfig",
    "PlanningError",
    "ensemble_to_casadi",
    "pendulum_swing_up_mpc",
    "torch_mlp_to_casadi",
]

SHIFTED_PLAN, LQR_ACTION, ZERO_ACTION = "shifted_plan", "lqr", "zero"
NON_FINITE_STATE = "Invalid_Initial_State: non-finite state (solver not called)"
SOLVERS = ("ipopt", "sqp", "rti")
DEFAULT_SOLVER = "sqp"
_HESSIAN_MARGIN = 1e-7  # smallest eigenvalue of a convexified Hessian block
STALLED = "Search_Direction_Becomes_Too_Small"  # casadi sqpmethod's status for a stalled line search
#: Statuses of a successful RTI step: it met the tolerance, or (the usual case) it did not yet.
RTI_CONVERGED, RTI_STEP = "RTI_Converged", "RTI_Step_Succeeded"
#: Largest violation of the linearised constraints and bounds at which an RTI step is accepted.
RTI_FEASIBILITY_TOL = 1e-6
_QRQP_QUIET = {"print_iter": False, "print_header": False, "print_info": False, "error_on_fail": False}
_OSQP_QUIET = {"osqp": {"verbose": False}, "error_on_fail": False}


class PlanningError(RuntimeError):
    """A strict planner's solver failed; the message carries the solver's status."""

    def __init__(self, message: str, status: str) -> None:
        super().__init__(message)
        self.status = status


def _bounds(value: Any, default: np.ndarray, dim: int, *, name: str) -> np.ndarray:
    if value is None:
        return default
    arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (dim,)).copy()
    if np.isnan(arr).any():
        raise ValueError(f"{name}: expected numbers or +-inf, got NaN in {arr}")
    return arr


@dataclass
class _Slot:
    """Warm start of one trajectory: the last solution, its multipliers and the plan kept for fallback."""

    w: casadi.DM  # [nw] last solution [vec(X); vec(U)] (or the fallback's trajectory), not yet shifted
    lam_w: casadi.DM  # [nw] multipliers of the bounds on w
    lam_g: casadi.DM  # [n (H + 1)] multipliers of the initial-state and dynamics constraints
    plan: np.ndarray | None = None  # [H, m] last successful plan
    plan_age: int = 0  # steps since it was made
    converged: bool = False  # the last step was a successful solve (the RTI solver may go on from it)


@dataclass(frozen=True)
class MPCConfig:
    """Tuning of :class:`MPC`: the horizon, the solver and its options (the problem, i.e. the model,
    costs, bounds and spaces, is given to :class:`MPC` itself)."""

    horizon: int = 30
    """Number of planned actions ``H``."""
    solver: str = DEFAULT_SOLVER
    """``"sqp"``, ``"rti"`` or ``"ipopt"``, as in the module docstring."""
    rti_iterations: int = 1
    """SQP iterations per step with ``solver="rti"`` (Diehl et al. 2005 take one)."""
    compiled: bool = True
    """With ``solver="ipopt"``: call the ``nlpsol`` Function (True) or go through casadi ``Opti``."""
    max_iterations: int = 100
    """The solver's iteration limit."""
    tolerance: float = 1e-8
    """ipopt's ``tol``; the SQP method's ``tol_pr`` and ``tol_du`` (constraint violation, Lagrangian
    gradient)."""
    expand: bool = True
    """Expand the NLP's expressions to casadi SX (faster function evaluations)."""
    strict: bool = False
    """Raise :class:`PlanningError` on failure instead of falling back."""
    ipopt_options: Mapping[str, Any] = field(default_factory=dict)
    """Further ipopt options by ipopt's own names (``{"mu_init": 1e-3}``); only with ``"ipopt"``."""
    solver_options: Mapping[str, Any] = field(default_factory=dict)
    """Further casadi ``nlpsol`` options (``{"jit": True, "compiler": "shell"}``; ``{"qpsol": "osqp"}``
    for the SQP method's QPs)."""

    def __post_init__(self) -> None:
        check_integers(self, "horizon", "rti_iterations", "max_iterations")
        check_number(self, "tolerance", low=0.0, open_low=True)
        check_choice(self, "solver", SOLVERS)
        for name in ("ipopt_options", "solver_options"):
            if not isinstance(getattr(self, name), Mapping):
                raise ValueError(f"MPCConfig.{name}: expected a dict of options, got {getattr(self, name)!r}")
        if self.ipopt_options and self.solver != "ipopt":
            raise ValueError(
                f"MPCConfig.ipopt_options: only used with solver='ipopt', got {sorted(self.ipopt_options)} "
                f"with solver={self.solver!r}"
            )


class MPC(Configured):
    """Nonlinear MPC on any model with ``casadi_step`` (or given ``dynamics``), as a Planner.

    Args:
        model: a :class:`~mbpg.interfaces.DynamicsModel` with ``state_dim``, ``action_dim`` and
            ``casadi_step(x, u)`` (unless ``dynamics`` is given); ``state_from_obs`` is used where
            present (the planner works on observations), ``linearize`` for the LQR terminal cost
            and fallback, ``angle_dims`` (2 pi-periodic state dimensions) to re-wrap the warm start.
        config: :class:`MPCConfig` (None: its defaults).
        observation_space: the environment's; by default an unbounded Box of the state.
        action_space: the environment's; by default a Box of the action bounds.
        Q: ``[n, n]`` PSD weight of the quadratic stage cost about ``x_ref [n]`` (zero by default).
            ``Q`` and ``R`` are needed for the quadratic stage cost, the ``"lqr"`` terminal cost,
            and the LQR fallback.
        R: ``[m, m]`` PD weight of the stage cost about ``u_ref [m]`` (zero by default).
        stage_cost: a function ``(x [n, 1], u [m, 1]) -> casadi scalar`` replacing the quadratic one.
        terminal_cost: ``"lqr"`` (default where ``Q``, ``R`` and ``model.linearize`` exist; the Riccati
            ``P`` of the linearisation at the reference, by :func:`mbpg.lq.dlqr`), ``None``, a matrix
            ``P [n, n]`` about ``x_ref``, or a function ``x [n, 1] -> casadi scalar``.
        state_low: lower state bounds (a scalar or ``[n]``; ``-inf`` for none); by default the
            model's ``state_low``. The state bounds hold at every knot including the first, so an
            initial state outside them makes the NLP infeasible (a failure, reported as such).
        state_high: upper state bounds, likewise (default the model's ``state_high``).
        action_low: lower action bounds (a scalar or ``[m]``); by default the model's
            ``action_low``, else the action space's.
        action_high: upper action bounds, likewise.
        dynamics: ``(x, u) -> next x`` in casadi, instead of ``model.casadi_step`` (for example
            ``lambda x, u: pendulum.casadi_step(x, u, clip=False)``, or :func:`torch_mlp_to_casadi`).
    """

    config_class = MPCConfig

    def __init__(
        self,
        model: Any,
        config: MPCConfig | None = None,
        *,
        observation_space: spaces.Box | None = None,
        action_space: spaces.Box | None = None,
        Q: Any = None,
        R: Any = None,
        x_ref: Any = None,
        u_ref: Any = None,
        stage_cost: Callable[[Any, Any], Any] | None = None,
        terminal_cost: Any = "lqr",
        state_low: Any = None,
        state_high: Any = None,
        action_low: Any = None,
        action_high: Any = None,
        dynamics: Callable[[Any, Any], Any] | None = None,
    ) -> None:
        config = self.checked_config(config)
        if dynamics is None and not callable(getattr(model, "casadi_step", None)):
            raise TypeError(
                f"model: expected a model with casadi_step(x, u) or a dynamics function, got "
                f"{type(model).__name__} without casadi_step"
            )
        self.config = config
        self.model = model
        self.horizon = config.horizon
        self.n = n = int(model.state_dim)
        self.m = m = int(model.action_dim)
        self.strict = config.strict
        self.solver = config.solver
        self.rti_iterations = config.rti_iterations
        self.ipopt_options = dict(config.ipopt_options)
        self.compiled = config.compiled
        self.dynamics = dynamics if dynamics is not None else model.casadi_step
        self.angle_dims = tuple(int(d) for d in getattr(model, "angle_dims", ()))
        self.x_ref = _bounds(x_ref, np.zeros(n), n, name="x_ref")
        self.u_ref = _bounds(u_ref, np.zeros(m), m, name="u_ref")
        if not (np.isfinite(self.x_ref).all() and np.isfinite(self.u_ref).all()):
            raise ValueError(f"x_ref, u_ref: expected finite values, got {self.x_ref}, {self.u_ref}")
        terminal_cost = self._init_costs(Q, R, stage_cost, terminal_cost)
        self._init_bounds(observation_space, action_space, state_low, state_high, action_low, action_high)
        self._state_from_obs = getattr(model, "state_from_obs", None)
        self._build(stage_cost, terminal_cost)
        self._slots: dict[int, _Slot] = {}
        self.fallback_count = 0
        self.fallbacks: Counter[str] = Counter()
        self.solve_count = 0

    def _init_costs(self, Q: Any, R: Any, stage_cost: Any, terminal_cost: Any) -> Any:
        """Checks ``Q``, ``R``; the LQR gain ``K [m, n]`` and value ``P [n, n]`` of the linearisation at
        the reference where there is one; returns the terminal cost with ``"lqr"`` resolved to ``P``."""
        n, m, model = self.n, self.m, self.model
        if (Q is None) != (R is None):
            raise ValueError("Q, R: expected both weight matrices or neither, got only one")
        self.Q = self.R = None
        if Q is not None:
            self.Q = check_symmetric(Q, name="Q", shape=(n, n), definite=False)
            self.R = check_symmetric(R, name="R", shape=(m, m), definite=True)
        if stage_cost is None and self.Q is None:
            raise ValueError("stage_cost: expected a function (x, u) -> cost, or Q and R, got neither")
        self.lqr_gain: np.ndarray | None = None
        self.lqr_value: np.ndarray | None = None
        if self.Q is not None and callable(getattr(model, "linearize", None)):
            A, B = model.linearize(self.x_ref, self.u_ref)
            try:
                self.lqr_gain, self.lqr_value = lq.dlqr(A, B, self.Q, self.R)
            except ValueError:
                if isinstance(terminal_cost, str) and terminal_cost == "lqr":
                    raise
        if not isinstance(terminal_cost, str):
            return terminal_cost
        if terminal_cost != "lqr":
            raise ValueError(
                f"terminal_cost: expected 'lqr', None, a matrix or a function, got {terminal_cost!r}"
            )
        if self.lqr_value is None:
            raise ValueError(
                "terminal_cost='lqr': needs Q, R and a model with linearize(state, action); pass "
                "terminal_cost=None, a matrix P or a function instead"
            )
        return self.lqr_value

    def _init_bounds(self, observation_space, action_space, state_low, state_high, action_low, action_high):
        """The box bounds ``[n]``/``[m]`` (arguments, else the model's, else the action space's) and
        the spaces."""
        n, m, model = self.n, self.m, self.model
        default_action = (np.full(m, -np.inf), np.full(m, np.inf))
        if action_space is not None:
            if not isinstance(action_space, spaces.Box) or action_space.shape != (m,):
                raise ValueError(f"action_space: expected a Box of shape ({m},), got {action_space}")
            default_action = (action_space.low.astype(np.float64), action_space.high.astype(np.float64))
        low_a = _attr(model, "action_low", default_action[0], m)
        high_a = _attr(model, "action_high", default_action[1], m)
        self.action_low = _bounds(action_low, low_a, m, name="action_low")
        self.action_high = _bounds(action_high, high_a, m, name="action_high")
        low_s = _attr(model, "state_low", np.full(n, -np.inf), n)
        high_s = _attr(model, "state_high", np.full(n, np.inf), n)
        self.state_low = _bounds(state_low, low_s, n, name="state_low")
        self.state_high = _bounds(state_high, high_s, n, name="state_high")
        for low, high, name in (
            (self.action_low, self.action_high, "action"),
            (self.state_low, self.state_high, "state"),
        ):
            if (low > high).any():
                raise ValueError(f"{name}_low, {name}_high: expected low <= high, got {low} and {high}")
        if action_space is None:
            action_space = spaces.Box(self.action_low, self.action_high, (m,), np.float64)
        self.action_space = action_space
        if observation_space is None:
            observation_space = spaces.Box(-np.inf, np.inf, (n,), np.float64)
        self.observation_space = observation_space

    # -- building the NLP once ---------------------------------------------------------------------

    def _build(self, stage_cost, terminal_cost) -> None:
        n, m, H = self.n, self.m, self.horizon
        cfg = self.config
        max_iterations, tolerance, expand = cfg.max_iterations, cfg.tolerance, cfg.expand
        xr = casadi.DM(self.x_ref)
        stage = stage_cost if stage_cost is not None else self._quadratic_stage
        if terminal_cost is None:
            terminal = None
        elif callable(terminal_cost):
            terminal = terminal_cost
        else:
            P = casadi.DM(check_symmetric(terminal_cost, name="terminal_cost", shape=(n, n), definite=False))

            def terminal(x):
                return casadi.bilin(P, x - xr, x - xr)

        # The NLP in the vector w = [vec(X); vec(U)] (column k of X is x_k), bounds as bounds on w.
        X, U, x0 = casadi.MX.sym("X", n, H + 1), casadi.MX.sym("U", m, H), casadi.MX.sym("x0", n)
        J, defects = 0, [X[:, 0] - x0]
        for k in range(H):
            defects.append(X[:, k + 1] - self.dynamics(X[:, k], U[:, k]))
            J = J + stage(X[:, k], U[:, k])
        if terminal is not None:
            J = J + terminal(X[:, H])
        w = casadi.vertcat(casadi.vec(X), casadi.vec(U))
        g = casadi.vertcat(*defects)
        self._nw, self._ng = int(w.shape[0]), int(g.shape[0])
        self._lbw = np.concatenate([np.tile(self.state_low, H + 1), np.tile(self.action_low, H)])
        self._ubw = np.concatenate([np.tile(self.state_high, H + 1), np.tile(self.action_high, H)])
        nlp = {"x": w, "p": x0, "f": J, "g": g}
        self._cost_fn = casadi.Function("mpc_cost", [X, U], [J])
        xs, us = casadi.SX.sym("x", n), casadi.SX.sym("u", m)
        self._step_fn = casadi.Function("mpc_step", [xs, us], [self.dynamics(xs, us)])

        common = dict(cfg.solver_options)
        common.update({"expand": bool(expand), "print_time": False})
        if self.solver == "ipopt":
            options = dict(common)
            options.update({"ipopt." + key: value for key, value in cfg.ipopt_options.items()})
            options.update(
                {
                    "ipopt.print_level": 0,
                    "ipopt.sb": "yes",
                    "ipopt.max_iter": int(max_iterations),
                    "ipopt.tol": float(tolerance),
                }
            )
            if self.compiled:
                self._nlpsol = casadi.nlpsol("mpc_ipopt", "ipopt", nlp, options)
            else:
                self._build_opti(stage, terminal, options)
        else:
            # Exact Hessian of the Lagrangian, its diagonal blocks clipped to positive definite.
            quiet = {"qrqp": _QRQP_QUIET, "osqp": _OSQP_QUIET}.get(common.get("qpsol", "qrqp"), {})
            options = {
                "qpsol": "qrqp",
                "qpsol_options": dict(quiet),
                "convexify_strategy": "eigen-clip",
                "convexify_margin": _HESSIAN_MARGIN,
                "print_header": False,
                "print_iteration": False,
                "print_status": False,
            }
            options.update(common)
            options.update(
                {"max_iter": int(max_iterations), "tol_pr": float(tolerance), "tol_du": float(tolerance)}
            )
            self._nlpsol = casadi.nlpsol("mpc_sqp", "sqpmethod", nlp, options)
            # Full steps from where the line search stalled: the step's QP multipliers are taken whole.
            options["max_iter_ls"] = 0
            self._full_step = casadi.nlpsol("mpc_sqp_full_step", "sqpmethod", nlp, options)
        if self.solver == "rti":
            options.update({"max_iter": 1, "max_iter_ls": 0})
            self._rti_solver = casadi.nlpsol("mpc_rti", "sqpmethod", nlp, options)
        self._build_helpers(nlp, expand)

    def _quadratic_stage(self, x: Any, u: Any) -> Any:
        dx, du = x - casadi.DM(self.x_ref), u - casadi.DM(self.u_ref)
        return casadi.bilin(casadi.DM(self.Q), dx, dx) + casadi.bilin(casadi.DM(self.R), du, du)

    def _build_opti(self, stage, terminal, options) -> None:
        """The same NLP in casadi ``Opti``, for ``solver="ipopt", compiled=False`` (``opti.solve()``)."""
        n, m, H = self.n, self.m, self.horizon
        opti = casadi.Opti()
        X, U, x0 = opti.variable(n, H + 1), opti.variable(m, H), opti.parameter(n)
        opti.subject_to(X[:, 0] == x0)
        J = 0
        for k in range(H):
            opti.subject_to(X[:, k + 1] == self.dynamics(X[:, k], U[:, k]))
            J = J + stage(X[:, k], U[:, k])
        if terminal is not None:
            J = J + terminal(X[:, H])
        for i in range(m):
            _bound_row(opti, U[i, :], self.action_low[i], self.action_high[i])
        for i in range(n):
            _bound_row(opti, X[i, :], self.state_low[i], self.state_high[i])
        opti.minimize(J)
        opti.solver("ipopt", options)
        self._opti, self._X, self._U, self._x0, self._J = opti, X, U, x0, J

    def _build_helpers(self, nlp: dict[str, Any], expand: bool) -> None:
        """casadi Functions around the solver, so warm starts stay casadi ``DM`` between steps.

        ``self._prepare(w [nw], lam_w [nw], lam_g [ng], x0 [n]) -> (w0, lam_w0, lam_g0, x0)``: the last
        solution and its multipliers shifted by one step (the last knot repeated), the angles of the
        states re-wrapped by ``2 pi k`` to the observation's, and ``x_0 = x0`` (initial value
        embedding of Diehl et al. 2005). ``self._linear_residual(w0, w1, x0)`` is the largest
        violation, at ``w1``, of the constraints linearised at ``w0`` and of the bounds: zero up to
        rounding for a solved QP step of the SQP method.
        """
        n, m, H = self.n, self.m, self.horizon
        nx = n * (H + 1)
        w, lam_w, lam_g, x0 = (
            casadi.SX.sym(name, size)
            for name, size in (("w", self._nw), ("lam_w", self._nw), ("lam_g", self._ng), ("x0", n))
        )

        def shift(v: Any, rows: int, cols: int) -> Any:
            M = casadi.reshape(v, rows, cols)
            return casadi.horzcat(M[:, 1:], M[:, cols - 1])

        X = shift(w[:nx], n, H + 1)
        for d in self.angle_dims:
            X[d, :] = X[d, :] + 2 * np.pi * casadi.floor((x0[d] - X[d, 0]) / (2 * np.pi) + 0.5)
        X[:, 0] = x0
        w0 = casadi.vertcat(casadi.vec(X), casadi.vec(shift(w[nx:], m, H)))
        lam_w0 = casadi.vertcat(casadi.vec(shift(lam_w[:nx], n, H + 1)), casadi.vec(shift(lam_w[nx:], m, H)))
        lam_g0 = casadi.vec(shift(lam_g, n, H + 1))
        self._prepare = casadi.Function(
            "mpc_prepare",
            [w, lam_w, lam_g, x0],
            [w0, lam_w0, lam_g0, x0],
            ["w", "lam_w", "lam_g", "x0"],
            ["w0", "lam_w0", "lam_g0", "p"],
        )
        self._lbw_dm, self._ubw_dm = casadi.DM(self._lbw), casadi.DM(self._ubw)
        if self.solver != "rti":
            return
        sym = casadi.SX if expand else casadi.MX
        constraints = casadi.Function("mpc_constraints", [nlp["x"], nlp["p"]], [nlp["g"]])
        if expand:
            constraints = constraints.expand()
        wa, wb, p = sym.sym("w0", self._nw), sym.sym("w1", self._nw), sym.sym("x0", n)
        g0 = constraints(wa, p)
        linear = g0 + casadi.jtimes(g0, wa, wb - wa)
        finite_low, finite_high = np.isfinite(self._lbw), np.isfinite(self._ubw)
        violation = casadi.vertcat(
            casadi.fabs(linear),
            (casadi.DM(self._lbw[finite_low]) - wb[np.flatnonzero(finite_low).tolist()]),
            (wb[np.flatnonzero(finite_high).tolist()] - casadi.DM(self._ubw[finite_high])),
        )
        self._linear_residual = casadi.Function(
            "mpc_linear_residual", [wa, wb, p], [casadi.mmax(casadi.vertcat(violation, 0))]
        )

    # -- the Planner interface ---------------------------------------------------------------------

    def reset(self) -> None:
        """Forget every warm start and kept plan (the counters stay)."""
        self._slots.clear()

    def state_of(self, obs: Any) -> np.ndarray:
        """The model state ``[n]`` of one observation (``model.state_from_obs`` where present)."""
        return observation_state(obs, self.observation_space, self._state_from_obs, self.n)

    def plan(self, obs: Any) -> PlanResult:
        """Solve from one observation; ``actions [H, m]``, ``states [H + 1, n]`` (slot 0's warm start)."""
        return self._plan(self.state_of(obs), slot=0)

    def act(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """The first planned action. A batch ``[B, *obs_shape]`` plans each row on its own.

        Row ``i`` of a batch keeps its own warm start (slot ``i``), as a vector env's ``i``-th
        environment needs; a single observation uses slot 0. ``deterministic`` is accepted for the
        Policy contract: the planner is deterministic.
        """
        return first_actions_by_row(
            self._plan, self.state_of, obs, self.observation_space, self.action_space.dtype
        )

    # -- one solve ---------------------------------------------------------------------------------

    def _fresh_slot(self, x0: np.ndarray) -> _Slot:
        H = self.horizon
        X = np.tile(np.where(np.isfinite(x0), x0, 0.0), H + 1)
        U = np.tile(np.clip(self.u_ref, self.action_low, self.action_high), H)
        zeros = casadi.DM.zeros
        return _Slot(w=casadi.DM(np.concatenate([X, U])), lam_w=zeros(self._nw), lam_g=zeros(self._ng))

    def _plan(self, x0: np.ndarray, *, slot: int) -> PlanResult:
        start = time.perf_counter()
        n, m, H = self.n, self.m, self.horizon
        warm = self._slots.get(slot)
        if warm is None:
            warm = self._slots[slot] = self._fresh_slot(x0)
        if not np.isfinite(x0).all():
            return self._fail(x0, warm, NON_FINITE_STATE, start)
        # x0 comes back as a DM too: converting numpy to casadi once costs more than the call.
        w0, lam_w0, lam_g0, p = self._prepare(warm.w, warm.lam_w, warm.lam_g, x0)
        self.solve_count += 1
        if self.solver == "ipopt" and not self.compiled:
            w, lam_w, lam_g, J, status, ok = self._solve_opti(p, w0)
        elif self.solver == "rti" and warm.converged:
            w, lam_w, lam_g, J, status, ok = self._rti_steps(p, w0, lam_w0, lam_g0)
        else:
            sol = self._nlpsol(
                x0=w0, p=p, lbx=self._lbw_dm, ubx=self._ubw_dm, lbg=0.0, ubg=0.0, lam_x0=lam_w0, lam_g0=lam_g0
            )
            stats = self._nlpsol.stats()
            status, ok = str(stats.get("return_status", "unknown")), bool(stats.get("success", False))
            if status == STALLED and self.solver != "ipopt":
                # The line search scales the multipliers' step too and can stop with the primal
                # converged but not the multipliers; full SQP steps from there finish the solve, and
                # their own convergence test decides.
                sol = self._full_step(
                    x0=sol["x"],
                    p=p,
                    lbx=self._lbw_dm,
                    ubx=self._ubw_dm,
                    lbg=0.0,
                    ubg=0.0,
                    lam_x0=sol["lam_x"],
                    lam_g0=sol["lam_g"],
                )
                stats = self._full_step.stats()
                status, ok = str(stats.get("return_status", "unknown")), bool(stats.get("success", False))
            w, lam_w, lam_g, J = sol["x"], sol["lam_x"], sol["lam_g"], float(sol["f"])
        if not ok:
            return self._fail(x0, warm, status, start)
        values = np.array(w.nonzeros())
        states = values[: n * (H + 1)].reshape(H + 1, n)
        actions = values[n * (H + 1) :].reshape(H, m)
        if not (np.isfinite(values).all() and math.isfinite(J)):
            return self._fail(x0, warm, f"{status} (non-finite solution)", start)
        warm.w, warm.lam_w, warm.lam_g = w, lam_w, lam_g
        warm.plan, warm.plan_age, warm.converged = actions, 0, True
        return PlanResult(
            actions=actions.copy(),
            states=states,
            cost=J,
            success=True,
            status=status,
            solve_time=time.perf_counter() - start,
        )

    def _solve_opti(self, p: casadi.DM, w0: casadi.DM):
        n, m, H = self.n, self.m, self.horizon
        guess = np.array(w0.nonzeros())
        opti = self._opti
        opti.set_value(self._x0, p)
        opti.set_initial(self._X, guess[: n * (H + 1)].reshape(H + 1, n).T)
        opti.set_initial(self._U, guess[n * (H + 1) :].reshape(H, m).T)
        try:
            sol = opti.solve()
            X, U, J = sol.value(self._X), sol.value(self._U), float(sol.value(self._J))
            ok = True
        except RuntimeError:  # ipopt failed; the status is in opti.stats(), the iterate in opti.debug
            return w0, None, None, float("nan"), str(opti.stats().get("return_status", "unknown")), False
        status = str(opti.stats().get("return_status", "unknown"))
        X, U = np.reshape(X, (n, -1)), np.reshape(U, (m, -1))
        w = casadi.DM(np.concatenate([X.T.ravel(), U.T.ravel()]))
        return w, casadi.DM.zeros(self._nw), casadi.DM.zeros(self._ng), J, status, ok

    def _rti_steps(self, p: casadi.DM, w: casadi.DM, lam_w: casadi.DM, lam_g: casadi.DM):
        """``rti_iterations`` full-step SQP iterations from the shifted guess (Diehl et al. 2005).

        Each iteration is one QP at the current iterate, accepted only if its step satisfies the
        linearised constraints and the bounds to :data:`RTI_FEASIBILITY_TOL`; returns
        ``(w, lam_w, lam_g, cost, status, ok)``.
        """
        status, J = "", float("nan")
        for _ in range(self.rti_iterations):
            sol = self._rti_solver(
                x0=w, p=p, lbx=self._lbw_dm, ubx=self._ubw_dm, lbg=0.0, ubg=0.0, lam_x0=lam_w, lam_g0=lam_g
            )
            stats = self._rti_solver.stats()
            status = str(stats.get("return_status", "unknown"))
            if status not in ("Solve_Succeeded", "Maximum_Iterations_Exceeded"):
                return w, lam_w, lam_g, J, f"RTI: {status}", False
            residual = float(self._linear_residual(w, sol["x"], p))
            if not residual <= RTI_FEASIBILITY_TOL:
                return w, lam_w, lam_g, J, f"RTI: QP step infeasible (residual {residual:.3g})", False
            w, lam_w, lam_g, J = sol["x"], sol["lam_x"], sol["lam_g"], float(sol["f"])
            if status == "Solve_Succeeded":
                break
        return w, lam_w, lam_g, J, RTI_CONVERGED if status == "Solve_Succeeded" else RTI_STEP, True

    def _fail(self, x0: np.ndarray, warm: _Slot, status: str, start: float) -> PlanResult:
        if self.strict:
            raise PlanningError(f"MPC: the solve failed with status {status!r} (MPCConfig.strict)", status)
        H = self.horizon
        finite = bool(np.isfinite(x0).all())
        if warm.plan is not None and warm.plan_age + 1 < H:
            warm.plan_age += 1
            shifted = warm.plan[warm.plan_age :]
            actions = np.vstack([shifted, np.repeat(shifted[-1:], warm.plan_age, axis=0)])
            fallback = SHIFTED_PLAN
        elif self.lqr_gain is not None and finite:
            dx = x0 - self.x_ref
            for d in self.angle_dims:
                dx[d] = (dx[d] + np.pi) % (2 * np.pi) - np.pi
            u = np.clip(self.u_ref - self.lqr_gain @ dx, self.action_low, self.action_high)
            actions, fallback = np.tile(u, (H, 1)), LQR_ACTION
        else:
            actions = np.tile(np.clip(np.zeros(self.m), self.action_low, self.action_high), (H, 1))
            fallback = ZERO_ACTION
        states = np.full((H + 1, self.n), np.nan)
        cost = float("nan")
        if finite:
            states[0] = x0
            for k in range(H):
                states[k + 1] = np.asarray(self._step_fn(states[k], actions[k])).ravel()
            if np.isfinite(states).all():
                cost = float(self._cost_fn(states.T, actions.T))
                # The fallback is the best guess left: warm-start the next solve from it.
                warm.w = casadi.DM(np.concatenate([states.ravel(), actions.ravel()]))
        warm.lam_w, warm.lam_g = casadi.DM.zeros(self._nw), casadi.DM.zeros(self._ng)
        warm.converged = False
        self.fallback_count += 1
        self.fallbacks[fallback] += 1
        return PlanResult(
            actions=actions,
            states=states,
            cost=cost,
            success=False,
            status=status,
            fallback=fallback,
            solve_time=time.perf_counter() - start,
        )


def _attr(model: Any, name: str, default: np.ndarray, dim: int) -> np.ndarray:
    value = getattr(model, name, None)
    if value is None:
        return default
    return np.broadcast_to(np.asarray(value, dtype=np.float64), (dim,)).copy()


def _bound_row(opti: casadi.Opti, row: Any, low: float, high: float) -> None:
    if np.isfinite(low) and np.isfinite(high):
        opti.subject_to(opti.bounded(low, row, high))
    elif np.isfinite(low):
        opti.subject_to(row >= low)
    elif np.isfinite(high):
        opti.subject_to(row <= high)


def pendulum_swing_up_mpc(
    model: Any = None,
    config: MPCConfig | None = None,
    *,
    energy_weight: float = 0.9,
    observation_space: spaces.Box | None = None,
    action_space: spaces.Box | None = None,
) -> MPC:
    """MPC for gymnasium's Pendulum-v1 swing-up on :class:`~mbpg.models.pendulum.PendulumModel`.

    Stage cost: the environment's cost ``angle^2 + 0.1 theta_dot^2 + 0.001 u^2`` (the angle wrapped
    by ``atan2``). Terminal cost: the same at zero torque plus ``energy_weight (E - E_up)^2``, ``E``
    the pendulum's mechanical energy (:meth:`PendulumModel.energy`, in J; with m = l = 1 the
    default 0.9 is ``0.1 (e - e_up)^2`` in the per-inertia units ``e = theta_dot^2 / 2 + 15 cos``):
    without it the horizon-30 plan gets stuck at full torque from some starts. Dynamics unclipped
    with ``|u| <= 2`` and ``|theta_dot| <= 8`` as bounds (see the model's docstring). ``Q, R`` are the
    cost's quadratic part at the upright rest, for the LQR fallback. ``config``: :class:`MPCConfig`
    (None: its defaults, horizon 30); with ``solver="ipopt"``, ipopt's ``mu_init`` is 1e-3 unless
    ``ipopt_options`` sets it (the shifted warm start is close to the solution, so the barrier
    parameter can start small).
    """
    from mbpg.models.pendulum import PendulumModel

    model = PendulumModel() if model is None else model
    config = MPCConfig() if config is None else config
    if not (isinstance(energy_weight, (int, float)) and math.isfinite(energy_weight) and energy_weight >= 0):
        raise ValueError(f"energy_weight: expected a non-negative number, got {energy_weight!r}")
    zero = casadi.DM.zeros(1)

    def terminal(x: Any) -> Any:
        return model.casadi_cost(x, zero) + energy_weight * (model.energy(x) - model.upright_energy) ** 2

    if observation_space is None:
        high = np.array([1.0, 1.0, model.max_speed], dtype=np.float32)
        observation_space = spaces.Box(-high, high, dtype=np.float32)
    if action_space is None:
        action_space = spaces.Box(-model.max_torque, model.max_torque, (1,), np.float32)
    if config.solver == "ipopt":
        config = replace(config, ipopt_options={"mu_init": 1e-3, **config.ipopt_options})
    return MPC(
        model,
        config,
        observation_space=observation_space,
        action_space=action_space,
        Q=np.diag([1.0, 0.1]),
        R=np.array([[0.001]]),
        stage_cost=model.casadi_cost,
        terminal_cost=terminal,
        dynamics=lambda x, u: model.casadi_step(x, u, clip=False),
    )
