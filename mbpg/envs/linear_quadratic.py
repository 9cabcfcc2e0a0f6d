"""Linear-quadratic regulation as an environment, single and natively batched.

``x_{t+1} = A x_t + B u_t + w_t``, ``w_t ~ N(0, Sigma_w)``, ``x_0 ~ N(mu_0, Sigma_0)``, reward
``r_t = -(x_t' Q x_t + u_t' R u_t)`` of the current state and action, truncated after ``horizon``
steps. The LQR benchmark of Peters & Schaal 2008, "Natural Actor-Critic", Neurocomputing 71,
Sec. 4.1 (and of the policy-search lecture's "Are they useful?" slide, ``u ~ N(k x, sigma)``).

The environment returns undiscounted rewards; ``discount`` is stored for the learners and the
closed forms (:meth:`LinearQuadraticEnv.riccati`, :meth:`LinearQuadraticEnv.policy_cost`, which
wrap :mod:`mbpg.lq`).

A system given by its matrices (``A``, ``B``, ``Q``, ``R`` and no preset) takes the textbook LQR
setting for whatever else is not given: discount 1 (the undiscounted cost
``sum_t x_t' Q x_t + u_t' R u_t`` that ``dlqr`` minimises, as :func:`mbpg.lq.dlqr` does by
default), episodes of :data:`DEFAULT_HORIZON` = 100 steps, no process noise, ``x_0 ~ N(0, I)`` and
an unbounded action. The ``repr`` of the environment shows the horizon and the discount and marks
each one that came from these defaults (``[default]``).

Presets (:func:`linear_quadratic_preset`):

* ``"scalar"`` — ``A = 0.9, B = 1, Q = 1, R = 1``, process-noise std 0.1, ``x_0 ~ N(0, 1)``,
  horizon 50, discount 0.95, action bound 20 (finite so that clients such as Stable-Baselines3
  accept the space; ``action_bound=None`` gives an unbounded Box). Open-loop stable, so the zero
  gain (where many learners start) has a finite cost, yet the optimal gain ``K ~ 0.50`` is far
  from zero; the finite-cost gains form the interval ``|0.9 - K| < 1 / sqrt(0.95)``.
* ``"cartpole"`` — the linearisation of :class:`mbpg.envs.NACCartPoleEnv` at the upright rest
  (Peters & Schaal 2008, Sec. 4.2): point-mass pole ``m = 0.15 kg``, rod ``l = 0.75 m``, cart
  ``m_c = 1 kg``, ``g = 9.81``, 60 Hz, ``Q = diag(1.25, 1, 12, 0.25)``, ``R = 0.01``. Both use
  explicit Euler at ``dt = 1/60``, so ``A = I + dt A_c`` and ``B = dt B_c`` are *exactly* the
  Jacobians of the nonlinear env's discrete step at ``(s, F) = (0, 0)``. No process noise, the
  cart-pole's start ``N(0, diag(0.1, 0.1, 0.05, 0.05)^2)``, horizon 600 (10 s), discount 0.99
  (at 0.95 the optimal closed loop has spectral radius 0.996: the cart barely returns),
  action bound 30 N as in the nonlinear env.

``render_mode="rgb_array"``: ``render()`` returns a ``[200, W, 3]`` uint8 bar chart of the state,
one bar per coordinate (see :func:`state_frame`); the vector environment returns one such frame
per copy, as a tuple (as ``gymnasium.vector.SyncVectorEnv`` does).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from mbpg import lq
from mbpg.envs import _render
from mbpg.models.cartpole import NAC_ACTION_COST, NAC_STATE_COST, CartPoleModel
from mbpg.models.linear import LinearModel
from mbpg.models.model_env import covariance_root
from mbpg.spaces import check_action, reject_unknown
from mbpg.validation import check_covariance, check_discount, check_matrix, check_mean

PRESETS = ("scalar", "cartpole")
#: Horizon and discount of a system given by its matrices without a preset (see the module docstring).
DEFAULT_HORIZON = 100
DEFAULT_DISCOUNT = 1.0
CARTPOLE_START_STD = np.array([0.1, 0.1, 0.05, 0.05])
CARTPOLE_FORCE_BOUND = 30.0
CARTPOLE_HORIZON = 600
# Finite because Stable-Baselines3 (and other clients) refuse unbounded Box actions; wide enough
# that a sensible linear policy (|K x| ~ 1 for x ~ N(0, 1)) never meets it.
SCALAR_ACTION_BOUND = 20.0


def linear_quadratic_preset(name: str) -> dict[str, Any]:
    """The keyword arguments of preset ``name`` (see the module docstring), as fresh arrays."""
    if name == "scalar":
        return dict(
            A=np.array([[0.9]]),
            B=np.array([[1.0]]),
            Q=np.array([[1.0]]),
            R=np.array([[1.0]]),
            noise_cov=np.array([[0.01]]),
            horizon=50,
            discount=0.95,
            init_mean=np.zeros(1),
            init_cov=np.array([[1.0]]),
            action_bound=SCALAR_ACTION_BOUND,
        )
    if name == "cartpole":
        A, B = CartPoleModel().upright_linearization()
        return dict(
            A=A,
            B=B,
            Q=NAC_STATE_COST.copy(),
            R=NAC_ACTION_COST.copy(),
            noise_cov=np.zeros((4, 4)),
            horizon=CARTPOLE_HORIZON,
            discount=0.99,
            init_mean=np.zeros(4),
            init_cov=np.diag(CARTPOLE_START_STD**2),
            action_bound=CARTPOLE_FORCE_BOUND,
        )
    raise ValueError(f"preset: expected one of {list(PRESETS)} or None, got {name!r}")


@dataclass(frozen=True)
class LQProblem:
    """A validated linear-quadratic problem (float64 arrays).

    ``A [n, n]``, ``B [n, m]``, ``Q [n, n]``, ``R [m, m]``, ``noise_cov [n, n]``,
    ``init_mean [n]``, ``init_cov [n, n]``; ``horizon`` steps; ``discount`` in (0, 1];
    ``action_bound`` ``None`` (unbounded) or a positive float (symmetric box). ``preset`` is the
    preset the values started from (``None`` for a system given by its matrices) and ``defaulted``
    names the arguments of such a system that took the module's defaults (e.g.
    ``("noise_cov", "horizon", "discount", "init_mean", "init_cov", "action_bound")``).
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    noise_cov: np.ndarray
    horizon: int
    discount: float
    init_mean: np.ndarray
    init_cov: np.ndarray
    action_bound: float | None
    preset: str | None = None
    defaulted: tuple[str, ...] = ()

    def summary(self) -> str:
        """``preset=..., state_dim=n, action_dim=m, horizon=H, discount=g, ...``; a value that took the
        no-preset default is marked ``[default]``."""

        def mark(name: str, value: Any) -> str:
            return f"{name}={value!r}" + (" [default]" if name in self.defaulted else "")

        noise = "none" if not np.any(self.noise_cov) else f"cov trace {float(np.trace(self.noise_cov)):.3g}"
        return ", ".join(
            [
                f"preset={self.preset!r}",
                f"state_dim={self.state_dim}",
                f"action_dim={self.action_dim}",
                mark("horizon", self.horizon),
                mark("discount", self.discount),
                mark("action_bound", self.action_bound),
                f"noise={noise}" + (" [default]" if "noise_cov" in self.defaulted else ""),
            ]
        )

    @property
    def state_dim(self) -> int:
        return self.A.shape[0]

    @property
    def action_dim(self) -> int:
        return self.B.shape[1]


_UNSET = object()
_ARGUMENTS = (
    "preset",
    "A",
    "B",
    "Q",
    "R",
    "noise_cov",
    "noise_std",
    "horizon",
    "discount",
    "init_mean",
    "init_cov",
    "action_bound",
)


def make_problem(**kwargs: Any) -> LQProblem:
    """Build an :class:`LQProblem` from the environment's keyword arguments.

    ``preset=None`` with no ``A`` means ``"scalar"``; ``preset=None`` with ``A`` means no preset
    (then ``B``, ``Q``, ``R`` are required and the rest defaults to the textbook LQR setting: no
    noise, ``x_0 ~ N(0, I)``, horizon :data:`DEFAULT_HORIZON` = 100, discount
    :data:`DEFAULT_DISCOUNT` = 1, unbounded action; :attr:`LQProblem.defaulted` names those taken).
    With a preset, the other arguments override its values. ``noise_std`` (isotropic standard
    deviation) and ``noise_cov`` are alternatives.
    """
    reject_unknown(kwargs, _ARGUMENTS, where="LinearQuadraticEnv")
    # None means "not given" except for action_bound, where None is a value (unbounded).
    given = {k: v for k, v in kwargs.items() if v is not _UNSET and (v is not None or k == "action_bound")}
    preset = given.pop("preset", None)
    if preset is None and "A" not in given:
        preset = "scalar"
    defaulted: tuple[str, ...] = ()
    if preset is not None:
        values = linear_quadratic_preset(preset)
    else:
        missing = [k for k in ("B", "Q", "R") if k not in given]
        if missing:
            raise ValueError(
                f"{missing[0]}: expected a matrix when A is given without a preset "
                f"(or preset= one of {list(PRESETS)})"
            )
        n = check_matrix(given["A"], name="A").shape[0]
        values = dict(
            noise_cov=np.zeros((n, n)),
            horizon=DEFAULT_HORIZON,
            discount=DEFAULT_DISCOUNT,
            init_mean=np.zeros(n),
            init_cov=np.eye(n),
            action_bound=None,
        )
        unset = set(values) - set(given) - ({"noise_cov"} if "noise_std" in given else set())
        defaulted = tuple(k for k in values if k in unset)
    noise_std = given.pop("noise_std", None)
    if noise_std is not None:
        if given.get("noise_cov") is not None:
            raise ValueError("noise_std: expected either noise_std or noise_cov, got both")
        noise_std = float(noise_std)
        if not np.isfinite(noise_std) or noise_std < 0:
            raise ValueError(f"noise_std: expected a non-negative number, got {noise_std}")
    values.update(given)
    A, B, Q, R = lq.check_system(values["A"], values["B"], values["Q"], values["R"])
    n = A.shape[0]
    if noise_std is not None:
        values["noise_cov"] = noise_std**2 * np.eye(n)
    noise_cov = check_covariance(values["noise_cov"], n, name="noise_cov")
    horizon = values["horizon"]
    if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
        raise ValueError(f"horizon: expected a positive integer, got {horizon!r}")
    discount = check_discount(values["discount"])
    init_mean = check_mean(values["init_mean"], n, name="init_mean")
    init_cov = check_covariance(values["init_cov"], n, name="init_cov")
    bound = values["action_bound"]
    if bound is not None:
        bound = float(bound)
        if not np.isfinite(bound) or bound <= 0:
            raise ValueError(f"action_bound: expected a positive finite number or None, got {bound}")
    return LQProblem(
        A, B, Q, R, noise_cov, int(horizon), discount, init_mean, init_cov, bound, preset, defaulted
    )


def state_scales(problem: LQProblem) -> np.ndarray:
    """``[n]`` half-ranges of the rendered bars: ``|mu_0| + 3 sqrt(diag Sigma_0)`` (1 where that is 0)."""
    scales = np.abs(problem.init_mean) + 3.0 * np.sqrt(np.diag(problem.init_cov))
    return np.where(scales > 0.0, scales, 1.0)


def state_frame(problem: LQProblem, state: np.ndarray) -> np.ndarray:
    """A ``[200, 20 + 60 n, 3]`` uint8 bar chart of ``state [n]``: bar ``i`` rises (falls) from the
    middle line by ``x_i / scale_i`` of the half height (:func:`state_scales`), red when clipped."""
    return _render.value_bars(state, state_scales(problem))


def _spaces(problem: LQProblem) -> tuple[spaces.Box, spaces.Box]:
    n, m = problem.state_dim, problem.action_dim
    observation_space = spaces.Box(-np.inf, np.inf, (n,), np.float64)
    bound = np.inf if problem.action_bound is None else problem.action_bound
    action_space = spaces.Box(-bound, bound, (m,), np.float64)
    return observation_space, action_space


class _LQClosedForms:
    """Closed forms shared by the single and the vector environment (need ``self.problem``)."""

    problem: LQProblem

    @property
    def discount(self) -> float:
        """The discount the closed forms use (the environment's rewards are undiscounted)."""
        return self.problem.discount

    def __repr__(self) -> str:
        head = type(self).__name__ + (f"<{self.spec.id}>" if getattr(self, "spec", None) else "")
        copies = f"num_envs={self.num_envs}, " if isinstance(self, VectorEnv) else ""
        return f"{head}({copies}{self.problem.summary()})"

    def __str__(self) -> str:  # how gymnasium's wrappers show the environment: <Wrapper<env>>
        return f"<{self!r}>"

    @property
    def horizon(self) -> int:
        return self.problem.horizon

    @property
    def model(self) -> LinearModel:
        """The system as a :class:`mbpg.models.LinearModel` with the costs ``Q``, ``R``."""
        p = self.problem
        return LinearModel(p.A, p.B, Q=p.Q, R=p.R, noise_cov=p.noise_cov)

    def riccati(self) -> tuple[np.ndarray, np.ndarray]:
        """``(K [m, n], P [n, n])`` of the discounted infinite-horizon LQR (:func:`lq.dlqr`)."""
        p = self.problem
        return lq.dlqr(p.A, p.B, p.Q, p.R, discount=p.discount)

    def optimal_gain(self) -> np.ndarray:
        """The optimal gain ``K [m, n]`` (``u = -K x``), ignoring ``action_bound``."""
        return self.riccati()[0]

    def optimal_cost(self, x0: Any = None) -> float:
        """Expected discounted cost of the optimal controller over an infinite horizon.

        ``x0' P x0 + gamma / (1 - gamma) tr(P Sigma_w)`` from a fixed ``x0 [n]``; with
        ``x0=None`` the expectation over the start distribution, ``tr(P (Sigma_0 + mu_0 mu_0'))``
        plus the same noise term. The environment's return is the negative of a cost.
        """
        p = self.problem
        _, P = self.riccati()
        if x0 is None:
            return lq.optimal_cost(
                P,
                noise_cov=p.noise_cov,
                discount=p.discount,
                init_mean=p.init_mean,
                init_cov=p.init_cov,
            )
        return lq.optimal_cost(P, noise_cov=p.noise_cov, discount=p.discount, init_mean=x0)

    def policy_cost(self, gain: Any, *, action_std: Any = 0.0, horizon: int | None = None) -> float:
        """Exact expected discounted cost of ``u = -gain x + N(0, action_std^2)`` from the start
        distribution (:func:`mbpg.lq.linear_policy_cost`); ``horizon=None`` is infinite, pass
        ``env.horizon`` for the truncated episodes the environment runs."""
        p = self.problem
        return lq.linear_policy_cost(
            p.A,
            p.B,
            p.Q,
            p.R,
            gain,
            sigma=action_std,
            noise_cov=p.noise_cov,
            discount=p.discount,
            init_mean=p.init_mean,
            init_cov=p.init_cov,
            horizon=horizon,
        )


class LinearQuadraticEnv(_LQClosedForms, gym.Env):
    """Linear-quadratic regulation (see the module docstring for the system and presets).

    Keyword arguments (all optional; see :func:`make_problem` for how they combine):
    ``preset`` (``"scalar"`` or ``"cartpole"``), ``A``, ``B``, ``Q``, ``R``, ``noise_cov`` or
    ``noise_std``, ``horizon``, ``discount``, ``init_mean``, ``init_cov``, ``action_bound``
    (``None``: ``Box(-inf, inf)``). A system given by ``A``, ``B``, ``Q``, ``R`` without a preset
    has, unless given, horizon 100 and discount 1 (the undiscounted LQR cost), no noise,
    ``x_0 ~ N(0, I)`` and an unbounded action; the ``repr`` marks such values ``[default]``.

    Observation: the state ``[n]`` (float64). Action: ``[m]`` (float64). ``info`` is empty.
    A state that overflows to inf raises ``FloatingPointError`` rather than returning it.
    ``render_mode``: ``None`` or ``"rgb_array"`` (:meth:`render` returns :func:`state_frame`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30}

    def __init__(
        self,
        *,
        preset: str | None = None,
        A: Any = None,
        B: Any = None,
        Q: Any = None,
        R: Any = None,
        noise_cov: Any = None,
        noise_std: float | None = None,
        horizon: int | None = None,
        discount: float | None = None,
        init_mean: Any = None,
        init_cov: Any = None,
        action_bound: Any = _UNSET,
        render_mode: str | None = None,
    ) -> None:
        self.render_mode = _render.check_render_mode(render_mode, self.metadata, where="LinearQuadraticEnv")
        self.problem = make_problem(
            preset=preset,
            A=A,
            B=B,
            Q=Q,
            R=R,
            noise_cov=noise_cov,
            noise_std=noise_std,
            horizon=horizon,
            discount=discount,
            init_mean=init_mean,
            init_cov=init_cov,
            action_bound=action_bound,
        )
        self.observation_space, self.action_space = _spaces(self.problem)
        self._init_root = covariance_root(self.problem.init_cov)
        self._noise_root = covariance_root(self.problem.noise_cov)
        self._noisy = bool(np.any(self.problem.noise_cov != 0.0))
        self._state = self.problem.init_mean.copy()
        self._t = 0

    @property
    def state(self) -> np.ndarray:
        """A copy of the current state ``[n]``."""
        return self._state.copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        reject_unknown(options or {}, (), where="LinearQuadraticEnv.reset options")
        p = self.problem
        self._state = p.init_mean + self._init_root @ self.np_random.standard_normal(p.state_dim)
        self._t = 0
        return self._state.copy(), {}

    def step(self, action: Any):
        p = self.problem
        u = check_action(self.action_space, action).astype(np.float64)
        x = self._state
        reward = -float(x @ p.Q @ x + u @ p.R @ u)
        with np.errstate(over="ignore", invalid="ignore"):  # overflow is reported just below
            next_state = p.A @ x + p.B @ u
        if self._noisy:
            next_state += self._noise_root @ self.np_random.standard_normal(p.state_dim)
        if not np.all(np.isfinite(next_state)) or not np.isfinite(reward):
            raise FloatingPointError(
                f"LinearQuadraticEnv: the state overflowed at step {self._t}: from {x!r} with "
                f"action {u!r} to {next_state!r}"
            )
        self._state = next_state
        self._t += 1
        return next_state.copy(), reward, False, self._t >= p.horizon, {}

    def render(self) -> np.ndarray | None:
        """The current state as a ``[200, W, 3]`` uint8 bar chart (:func:`state_frame`)."""
        if self.render_mode is None:
            _render.warn_no_render_mode("LinearQuadraticEnv")
            return None
        return state_frame(self.problem, self._state)


class LinearQuadraticVectorEnv(_LQClosedForms, VectorEnv):
    """``num_envs`` copies of :class:`LinearQuadraticEnv` stepped as numpy batches.

    Registered as the ``vector_entry_point`` of ``mbpg/LinearQuadratic-v0``::

        gymnasium.make_vec("mbpg/LinearQuadratic-v0", num_envs=64, preset="scalar")

    Observations ``[num_envs, n]``, actions ``[num_envs, m]``, rewards ``[num_envs]``. Autoreset
    is gymnasium's ``SAME_STEP`` (the only mode supported): when copy ``i`` truncates, ``obs[i]``
    is already its new start state, ``info["final_obs"]`` is an object array holding the last
    observation at ``i`` (``None`` elsewhere) with the mask ``info["_final_obs"]``, and
    ``info["final_info"]`` / ``info["_final_info"]`` follow, laid out as ``SyncVectorEnv`` does.
    The keys are absent on steps where no copy ended. The episodes of all copies start together
    at ``reset`` and have a fixed length, so they stay in step. ``render_mode="rgb_array"``:
    :meth:`render` returns a tuple of ``num_envs`` frames, copy ``i``'s as
    :meth:`LinearQuadraticEnv.render` draws it.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 30, "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(
        self,
        num_envs: int = 1,
        *,
        autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP,
        render_mode: str | None = None,
        **kwargs: Any,
    ) -> None:
        self.render_mode = _render.check_render_mode(
            render_mode, self.metadata, where="LinearQuadraticVectorEnv"
        )
        if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs: expected a positive integer, got {num_envs!r}")
        try:
            mode = AutoresetMode(autoreset_mode)
        except ValueError:
            mode = None
        if mode is not AutoresetMode.SAME_STEP:
            raise ValueError(
                f"autoreset_mode: expected AutoresetMode.SAME_STEP (the only mode supported), "
                f"got {autoreset_mode!r}"
            )
        self.autoreset_mode = mode
        self.problem = make_problem(**kwargs)
        self.num_envs = int(num_envs)
        self.single_observation_space, self.single_action_space = _spaces(self.problem)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        p = self.problem
        # Transposed once so that a step is two [N, n] @ [n, .] products.
        self._A_T, self._B_T = p.A.T.copy(), p.B.T.copy()
        self._init_root_T = covariance_root(p.init_cov).T.copy()
        self._noise_root_T = covariance_root(p.noise_cov).T.copy()
        self._noisy = bool(np.any(p.noise_cov != 0.0))
        self._scalar = p.state_dim == 1 and p.action_dim == 1
        self._bound = p.action_bound
        self._states = np.zeros((self.num_envs, p.state_dim))
        self._t = np.zeros(self.num_envs, dtype=np.int64)

    def _starts(self, count: int) -> np.ndarray:
        p = self.problem
        noise = self.np_random.standard_normal((count, p.state_dim))
        return p.init_mean + noise @ self._init_root_T

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self._np_random, self._np_random_seed = seeding.np_random(seed)
        reject_unknown(options or {}, (), where="LinearQuadraticVectorEnv.reset options")
        self._states = self._starts(self.num_envs)
        self._t[:] = 0
        return self._states.copy(), {}

    def _check_actions(self, actions: Any) -> np.ndarray:
        u = np.asarray(actions, dtype=np.float64)
        shape = (self.num_envs, self.problem.action_dim)
        if u.shape != shape:
            raise ValueError(f"actions: expected shape {shape}, got shape {u.shape}")
        if self._bound is None:
            if not np.isfinite(u).all():
                raise ValueError(f"actions: expected finite values, got {u!r}")
        elif not (np.abs(u) <= self._bound).all():  # also false for NaN
            raise ValueError(f"actions: expected finite values in [-{self._bound}, {self._bound}], got {u!r}")
        return u

    def step(self, actions: Any):
        p = self.problem
        u = self._check_actions(actions)
        x = self._states
        if self._scalar:
            # [N, 1] elementwise products avoid matmul overhead for the 1-d preset.
            rewards = -(p.Q[0, 0] * x[:, 0] ** 2 + p.R[0, 0] * u[:, 0] ** 2)
            next_states = p.A[0, 0] * x + p.B[0, 0] * u
        else:
            rewards = -(np.einsum("bi,ij,bj->b", x, p.Q, x) + np.einsum("bi,ij,bj->b", u, p.R, u))
            next_states = x @ self._A_T + u @ self._B_T
        if self._noisy:
            next_states += self.np_random.standard_normal(x.shape) @ self._noise_root_T
        if not np.isfinite(next_states).all():
            bad = int(np.flatnonzero(~np.isfinite(next_states).all(axis=1))[0])
            raise FloatingPointError(
                f"LinearQuadraticVectorEnv: the state of env {bad} overflowed: from {x[bad]!r} "
                f"with action {u[bad]!r}"
            )
        self._t += 1
        truncations = self._t >= p.horizon
        terminations = np.zeros(self.num_envs, dtype=np.bool_)
        infos: dict[str, Any] = {}
        if truncations.any():
            final_obs = np.full(self.num_envs, None, dtype=object)
            done = np.flatnonzero(truncations)
            for i in done:
                final_obs[i] = next_states[i].copy()
            infos["final_obs"], infos["_final_obs"] = final_obs, truncations.copy()
            infos["final_info"], infos["_final_info"] = {}, truncations.copy()
            next_states[done] = self._starts(len(done))
            self._t[done] = 0
        self._states = next_states
        return next_states.copy(), rewards, terminations, truncations, infos

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One ``[200, W, 3]`` uint8 frame per copy (:func:`state_frame` of its state), as a tuple."""
        if self.render_mode is None:
            _render.warn_no_render_mode("LinearQuadraticVectorEnv")
            return None
        return tuple(state_frame(self.problem, state) for state in self._states)
