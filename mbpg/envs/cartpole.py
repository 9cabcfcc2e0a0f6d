"""The nonlinear cart-pole of Peters & Schaal's Natural Actor-Critic benchmark.

Peters & Schaal 2008, "Natural Actor-Critic", Neurocomputing 71, Sec. 4.2; equations and
parameters in :mod:`mbpg.models.cartpole` (point-mass pole ``m = 0.15 kg`` on a massless rod
``l = 0.75 m``, cart ``m_c = 1 kg``, 60 Hz explicit Euler). The env steps with
:class:`mbpg.models.CartPoleModel`, so the model reproduces it exactly and the ``"cartpole"``
preset of :class:`mbpg.envs.LinearQuadraticEnv` is exactly its linearisation at the upright rest.

* State / observation ``[x, x_dot, theta, theta_dot]`` (float64), ``theta = 0`` upright.
* Action: the force ``[F]`` in ``[-30, 30]`` N by default. The optimal discounted LQR gain
  (discount 0.99) asks for about 4.5 N (one standard deviation) over the start distribution and
  under 15 N at three standard deviations, so the bound leaves the linear optimum essentially
  unsaturated while keeping forces physical for a 1.15 kg system.
* Reward ``-(s' Q s + F R F)`` of the current state and action, ``Q = diag(1.25, 1, 12, 0.25)``,
  ``R = 0.01`` (the LQ preset's cost).
* Start ``s_0 ~ N(0, diag(0.1, 0.1, 0.05, 0.05)^2)`` (near upright; not clipped — a start
  beyond the limits, probability about 1e-25 for the angle, ends the first step).
* Terminated when ``|theta| > pi / 6`` or ``|x| > 1.5`` m; truncated after ``horizon`` = 600
  steps (10 s). Because the reward is a cost, an early fall would otherwise be *cheaper* than
  balancing; on termination the step's reward therefore also carries ``failure_cost`` times the
  number of steps left to the horizon (default ``failure_cost=None``: the state cost
  ``s' Q s`` of the state reached, i.e. the cost of staying there until the horizon; ``0``
  turns it off). ``info["failure_penalty"]`` reports it.
* ``render_mode="rgb_array"``: :meth:`NACCartPoleEnv.render` returns a ``[400, 600, 3]`` uint8
  picture of the track (its ends at the position limit), the cart and the pole.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mbpg.envs import _render
from mbpg.envs.linear_quadratic import CARTPOLE_FORCE_BOUND, CARTPOLE_HORIZON, CARTPOLE_START_STD
from mbpg.models.cartpole import CartPoleModel
from mbpg.spaces import check_action, reject_unknown

ANGLE_LIMIT = np.pi / 6.0
POSITION_LIMIT = 1.5


class NACCartPoleEnv(gym.Env):
    """Cart-pole balancing with a continuous force (see the module docstring).

    Args:
        force_bound: ``f_max`` [N]; the action space is ``Box(-f_max, f_max, (1,))``.
        horizon: truncation after this many steps.
        start_std: ``[4]`` standard deviations of the Gaussian start around the upright rest.
        failure_cost: per-remaining-step cost charged on termination (``None``: ``s' Q s`` of
            the terminal state).
        model_options: keyword arguments of :class:`mbpg.models.CartPoleModel` (``pole_length``,
            ``pole_mass``, ``cart_mass``, ``gravity``, ``timestep``, ``Q``, ``R``).
        render_mode: ``None`` or ``"rgb_array"`` (frames from :meth:`render`).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(
        self,
        *,
        force_bound: float = CARTPOLE_FORCE_BOUND,
        horizon: int = CARTPOLE_HORIZON,
        start_std: Any = CARTPOLE_START_STD,
        failure_cost: float | None = None,
        render_mode: str | None = None,
        **model_options: Any,
    ) -> None:
        self.render_mode = _render.check_render_mode(render_mode, self.metadata, where="NACCartPoleEnv")
        reject_unknown(
            model_options,
            ("pole_length", "pole_mass", "cart_mass", "gravity", "timestep", "Q", "R"),
            where="NACCartPoleEnv",
        )
        self.model = CartPoleModel(**model_options)
        force_bound = float(force_bound)
        if not np.isfinite(force_bound) or force_bound <= 0:
            raise ValueError(f"force_bound: expected a positive finite number, got {force_bound}")
        if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon: expected a positive integer, got {horizon!r}")
        start_std = np.asarray(start_std, dtype=np.float64)
        if start_std.shape != (4,) or not np.all(np.isfinite(start_std)) or np.any(start_std < 0):
            raise ValueError(f"start_std: expected 4 non-negative numbers, got {start_std!r}")
        if failure_cost is not None:
            failure_cost = float(failure_cost)
            if not np.isfinite(failure_cost) or failure_cost < 0:
                raise ValueError(f"failure_cost: expected a non-negative number or None, got {failure_cost}")
        self.force_bound, self.horizon = force_bound, int(horizon)
        self.start_std, self.failure_cost = start_std, failure_cost
        self.observation_space = spaces.Box(-np.inf, np.inf, (4,), np.float64)
        self.action_space = spaces.Box(-force_bound, force_bound, (1,), np.float64)
        self._state = np.zeros(4)
        self._t = 0

    @property
    def state(self) -> np.ndarray:
        """A copy of the current state ``[4]``."""
        return self._state.copy()

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        reject_unknown(options or {}, (), where="NACCartPoleEnv.reset options")
        self._state = self.start_std * self.np_random.standard_normal(4)
        self._t = 0
        return self._state.copy(), {}

    def step(self, action: Any):
        u = check_action(self.action_space, action).astype(np.float64)
        s = self._state
        reward = float(self.model.reward(s, u))
        next_state = self.model.step(s, u)
        self._state = next_state
        self._t += 1
        terminated = bool(abs(next_state[2]) > ANGLE_LIMIT or abs(next_state[0]) > POSITION_LIMIT)
        info: dict[str, Any] = {}
        if terminated:
            per_step = (
                float(next_state @ self.model.Q @ next_state)
                if self.failure_cost is None
                else self.failure_cost
            )
            penalty = per_step * max(self.horizon - self._t, 0)
            reward -= penalty
            info["failure_penalty"] = penalty
        truncated = self._t >= self.horizon and not terminated
        return next_state.copy(), reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        """A ``[400, 600, 3]`` uint8 frame of the current state (``render_mode="rgb_array"``).

        The track spans ``|x| <= 2`` m at 150 px/m (ticks at the position limit ``|x| = 1.5``);
        the pole, drawn to scale, points up at ``theta = 0`` and leans towards ``+x`` for
        ``theta > 0`` (its mass at ``x + l sin(theta)``, ``l cos(theta)`` above the pivot).
        """
        if self.render_mode is None:
            _render.warn_no_render_mode("NACCartPoleEnv")
            return None
        height, width, scale = 400, 600, 150.0
        frame = _render.blank(height, width)
        track_y = 300.0
        x, theta = float(self._state[0]), float(self._state[2])
        _render.fill_rect(frame, track_y, 0, track_y + 2, width, _render.BLACK)
        for limit in (-POSITION_LIMIT, POSITION_LIMIT):
            tick = width / 2 + limit * scale
            _render.fill_rect(frame, track_y - 10, tick - 1, track_y + 12, tick + 1, _render.RED)
        cart_x = width / 2 + x * scale
        cart_w, cart_h = 60.0, 30.0
        _render.fill_rect(
            frame, track_y - cart_h, cart_x - cart_w / 2, track_y, cart_x + cart_w / 2, _render.DARK_GREY
        )
        pivot_y = track_y - cart_h
        length = self.model.pole_length * scale
        tip_x, tip_y = cart_x + length * np.sin(theta), pivot_y - length * np.cos(theta)
        _render.draw_segment(frame, pivot_y, cart_x, tip_y, tip_x, 8.0, _render.BROWN)
        _render.fill_disc(frame, tip_y, tip_x, 9.0, _render.BLUE)
        _render.fill_disc(frame, pivot_y, cart_x, 5.0, _render.BLACK)
        return frame
