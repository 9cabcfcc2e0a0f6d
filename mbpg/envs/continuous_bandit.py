"""The continuous bandit of Silver et al. 2014, "Deterministic Policy Gradient Algorithms", ICML, Sec. 5.1.

One-step episodes with a quadratic cost and a constant observation:

    r(a) = -(a - a*)^T C (a - a*),      a* = optimum * [1, ..., 1]^T,      C positive definite.

The paper compares the stochastic and the deterministic actor-critic on it for action dimensions
10, 25 and 50. On ``C`` we read the paper as "positive definite with eigenvalues chosen from
{0.1, 1}" (the issue quotes it as drawn from the interval [0.1, 1]; we could not check the text
here): ``eigenvalues="binary"`` (default) picks each eigenvalue from {0.1, 1} with probability 1/2,
``eigenvalues="uniform"`` draws it uniformly from [0.1, 1]. The eigenvectors are a random rotation
(the Q factor of a Gaussian matrix, signs fixed), both from ``matrix_seed``, so the same seed gives
the same ``C`` on every machine. Either way the condition number is at most 10. ``cost_matrix``
overrides this (``np.eye(dim)`` for the identity).

The paper leaves the actions unbounded; here they lie in the box ``[-action_bound, action_bound]``
(default 10, far outside the optimum at 4) so that the space is a bounded Box that ``check_env``
and the samplers' clipping understand. The observation is the constant ``[1.0]``: a linear policy
``W phi(s)`` then has ``W phi(s) = W[:, 0]``, the paper's ``mu_theta = theta``.

``render_mode="rgb_array"``: ``render()`` returns a ``[200, W, 3]`` uint8 bar chart of the last
action, one bar per component scaled by ``action_bound``, with a black line at the optimum ``a*``
(no bars before the first step); see :func:`action_frame`. The vector environment returns one
frame per copy, as a tuple.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from mbpg.envs import _render
from mbpg.spaces import check_action, reject_unknown

EIGENVALUES = ("binary", "uniform")


def random_cost_matrix(dim: int, *, eigenvalues: str = "binary", seed: int = 0) -> np.ndarray:
    """A random symmetric positive-definite ``[dim, dim]`` matrix with eigenvalues in [0.1, 1]."""
    if eigenvalues not in EIGENVALUES:
        raise ValueError(f"eigenvalues: expected one of {EIGENVALUES}, got {eigenvalues!r}")
    rng = np.random.default_rng(seed)
    q, r = np.linalg.qr(rng.standard_normal((dim, dim)))
    q = q * np.sign(np.diag(r))  # a unique Q (QR is defined up to column signs)
    if eigenvalues == "binary":
        lam = rng.choice([0.1, 1.0], size=dim)
    else:
        lam = rng.uniform(0.1, 1.0, size=dim)
    c = (q * lam) @ q.T
    return (c + c.T) / 2


def action_frame(action: np.ndarray | None, *, dim: int, optimum: float, bound: float) -> np.ndarray:
    """``[200, W, 3]`` uint8 bars of ``action [dim]`` (``None``: no bars) over ``[-bound, bound]``,
    with a black line at ``optimum``."""
    values = np.zeros(dim) if action is None else np.asarray(action, dtype=np.float64)
    frame = _render.value_bars(values, np.full(dim, bound), bar_width=max(4, 400 // dim))
    line = frame.shape[0] / 2.0 - (optimum / bound) * (frame.shape[0] / 2.0 - 4.0)
    _render.fill_rect(frame, line - 1, 0, line + 2, frame.shape[1], _render.BLACK)
    return frame


class ContinuousBanditEnv(gym.Env):
    """Quadratic-cost continuous bandit (see the module docstring).

    Args:
        dim: action dimension ``m``.
        optimum: every component of ``a*``.
        cost_matrix: ``C [dim, dim]``, symmetric positive definite; None: a random one as above.
        eigenvalues: ``"binary"`` or ``"uniform"`` (only when ``cost_matrix`` is None).
        matrix_seed: seed of the random ``C``.
        action_bound: actions lie in ``[-action_bound, action_bound]^dim``.
        render_mode: ``None`` or ``"rgb_array"`` (:meth:`render` returns :func:`action_frame`).

    Every step ends the episode (``terminated=True``) with reward ``-cost(a)``.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(
        self,
        *,
        dim: int = 10,
        optimum: float = 4.0,
        cost_matrix: Any = None,
        eigenvalues: str = "binary",
        matrix_seed: int = 0,
        action_bound: float = 10.0,
        render_mode: str | None = None,
    ) -> None:
        self.render_mode = _render.check_render_mode(render_mode, self.metadata, where="ContinuousBanditEnv")
        if isinstance(dim, bool) or int(dim) != dim or dim < 1:
            raise ValueError(f"dim: expected a positive integer, got {dim!r}")
        dim = int(dim)
        if not np.isfinite(optimum):
            raise ValueError(f"optimum: expected a finite number, got {optimum!r}")
        if not (np.isfinite(action_bound) and action_bound > abs(optimum)):
            raise ValueError(
                f"action_bound: expected a finite number above |optimum| = {abs(optimum)}, "
                f"got {action_bound!r}"
            )
        if cost_matrix is None:
            c = random_cost_matrix(dim, eigenvalues=eigenvalues, seed=matrix_seed)
        else:
            c = np.asarray(cost_matrix, dtype=np.float64)
            if (
                c.shape != (dim, dim)
                or not np.allclose(c, c.T)
                or np.linalg.eigvalsh((c + c.T) / 2).min() <= 0
            ):
                raise ValueError(
                    f"cost_matrix: expected a symmetric positive-definite [{dim}, {dim}] matrix, "
                    f"got shape {c.shape}"
                )
        self.dim = dim
        self.cost_matrix = c
        self.optimal_action = np.full(dim, float(optimum))
        self.observation_space = spaces.Box(0.0, 1.0, (1,), np.float64)
        self.action_space = spaces.Box(-float(action_bound), float(action_bound), (dim,), np.float64)
        self._obs = np.ones(1)
        self._last_action: np.ndarray | None = None

    def cost(self, actions: Any) -> np.ndarray | float:
        """``(a - a*)^T C (a - a*)`` for one action ``[dim]`` (a float) or a batch ``[B, dim]`` (``[B]``)."""
        a = np.asarray(actions, dtype=np.float64)
        if a.shape[-1:] != (self.dim,) or a.ndim > 2:
            raise ValueError(f"actions: expected shape ({self.dim},) or (B, {self.dim}), got {a.shape}")
        d = a - self.optimal_action
        out = np.einsum("...i,ij,...j->...", d, self.cost_matrix, d)
        return float(out) if a.ndim == 1 else out

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        reject_unknown(options or {}, (), where="ContinuousBanditEnv.reset options")
        self._last_action = None
        return self._obs.copy(), {}

    def step(self, action: Any):
        a = check_action(self.action_space, action)
        self._last_action = np.array(a, dtype=np.float64)
        return self._obs.copy(), -self.cost(a), True, False, {}

    def render(self) -> np.ndarray | None:
        """The last action as a ``[200, W, 3]`` uint8 bar chart (:func:`action_frame`)."""
        if self.render_mode is None:
            _render.warn_no_render_mode("ContinuousBanditEnv")
            return None
        return self.frame(self._last_action)

    def frame(self, action: np.ndarray | None) -> np.ndarray:
        """:func:`action_frame` of ``action [dim]`` (``None``: no bars) for this bandit."""
        return action_frame(
            action,
            dim=self.dim,
            optimum=float(self.optimal_action[0]),
            bound=float(self.action_space.high[0]),
        )


class ContinuousBanditVectorEnv(VectorEnv):
    """``num_envs`` copies of :class:`ContinuousBanditEnv` stepped as one numpy batch.

    The ``vector_entry_point`` for ``gymnasium.make_vec``; keyword arguments are those of
    :class:`ContinuousBanditEnv`. Autoreset is ``SAME_STEP``: every step ends every episode, so
    ``info["final_obs"]`` (an object array, with the mask ``info["_final_obs"]``) holds the constant
    observation of each copy, laid out as ``SyncVectorEnv`` does. ``render_mode="rgb_array"``:
    :meth:`render` returns a tuple of ``num_envs`` frames, copy ``i``'s last action as
    :meth:`ContinuousBanditEnv.render` draws it.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 1, "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, *, render_mode: str | None = None, **kwargs: Any) -> None:
        self.render_mode = _render.check_render_mode(
            render_mode, self.metadata, where="ContinuousBanditVectorEnv"
        )
        if isinstance(num_envs, bool) or int(num_envs) != num_envs or num_envs < 1:
            raise ValueError(f"num_envs: expected a positive integer, got {num_envs!r}")
        self.env = ContinuousBanditEnv(**kwargs)
        self.num_envs = int(num_envs)
        self.single_observation_space = self.env.observation_space
        self.single_action_space = self.env.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self._obs = np.ones((self.num_envs, 1))
        self._last_actions: np.ndarray | None = None

    @property
    def cost_matrix(self) -> np.ndarray:
        return self.env.cost_matrix

    def cost(self, actions: Any) -> np.ndarray | float:
        """See :meth:`ContinuousBanditEnv.cost`."""
        return self.env.cost(actions)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        reject_unknown(options or {}, (), where="ContinuousBanditVectorEnv.reset options")
        self._last_actions = None
        return self._obs.copy(), {}

    def step(self, actions: Any):
        a = np.asarray(actions, dtype=np.float64)
        bound = self.single_action_space.high[0]
        if a.shape != (self.num_envs, self.env.dim):
            raise ValueError(f"actions: expected shape {(self.num_envs, self.env.dim)}, got shape {a.shape}")
        if not (np.abs(a) <= bound).all():  # also false for NaN
            raise ValueError(f"actions: expected finite values in [-{bound}, {bound}], got {a!r}")
        self._last_actions = a.copy()
        final = np.empty(self.num_envs, dtype=object)
        final[:] = list(self._obs.copy())
        done = np.ones(self.num_envs, dtype=bool)
        info = {"final_obs": final, "_final_obs": done.copy()}
        return self._obs.copy(), -self.cost(a), done, np.zeros(self.num_envs, dtype=bool), info

    def render(self) -> tuple[np.ndarray, ...] | None:
        """One ``[200, W, 3]`` uint8 frame per copy (its last action, :func:`action_frame`), as a tuple."""
        if self.render_mode is None:
            _render.warn_no_render_mode("ContinuousBanditVectorEnv")
            return None
        if self._last_actions is None:
            return tuple(self.env.frame(None) for _ in range(self.num_envs))
        return tuple(self.env.frame(a) for a in self._last_actions)
