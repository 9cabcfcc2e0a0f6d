"""Kakade's two-state MDP, where the vanilla policy gradient crawls along a plateau.

Kakade 2001, "A Natural Policy Gradient", NIPS 14, Sec. 5 (Fig. 1), and Peters & Schaal 2008,
"Natural Actor-Critic", Neurocomputing 71 (the policy-search lecture's "Two-State Problem"
slide). Two states, two actions, deterministic transitions:

    state 0: stay (a=0) -> state 0, reward 1;  switch (a=1) -> state 1, reward 0
    state 1: stay (a=0) -> state 1, reward 2;  switch (a=1) -> state 0, reward 0

The lecture's picture labels the actions by the target state (``u=0``: go to / stay in the
first state); here action 0 always means *stay* and 1 *switch*. Staying in state 1 is optimal.
An agent that starts in state 0 with a policy that mostly stays there rarely sees state 1, so
the gradient of the expected reward is tiny: the plateau of Kakade's Fig. 1. By default every
episode starts in state 0.

The dynamics and rewards of both variants are identical; the variant only sets the objective
that learners and the closed forms use: ``"discounted"`` stores ``discount`` (default 0.95) and
:meth:`TwoStateEnv.objective` is the discounted value from the start distribution;
``"average"`` stores ``discount = 1`` and :meth:`TwoStateEnv.objective` is the long-run average
reward (Kakade's setting). Episodes are truncated after ``horizon`` steps.

Render modes: ``"rgb_array"`` (a ``[120, 240, 3]`` uint8 picture of the two states as discs, the
current one blue, the other grey), ``"ansi"`` (``[0]  1 `` with the current state bracketed) and
``"human"`` (that text printed at every ``reset`` and ``step``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mbpg.envs import _render
from mbpg.spaces import check_action, reject_unknown

STAY, SWITCH = 0, 1
VARIANTS = ("discounted", "average")

# P[s, a, s'] and R[s, a] (the tables above).
TRANSITIONS = np.zeros((2, 2, 2))
TRANSITIONS[0, STAY, 0] = TRANSITIONS[0, SWITCH, 1] = 1.0
TRANSITIONS[1, STAY, 1] = TRANSITIONS[1, SWITCH, 0] = 1.0
REWARDS = np.array([[1.0, 0.0], [2.0, 0.0]])


def _policy_table(policy: Any) -> np.ndarray:
    pi = np.asarray(policy, dtype=np.float64)
    if pi.shape != (2, 2) or np.any(pi < 0) or not np.allclose(pi.sum(axis=1), 1.0):
        raise ValueError(
            f"policy: expected a [2, 2] table pi[s, a] of probabilities with rows summing to 1, "
            f"got {policy!r}"
        )
    return pi


class TwoStateEnv(gym.Env):
    """Kakade's two-state MDP (see the module docstring).

    Args:
        horizon: truncation after this many steps (default 100).
        discount: the stored discount of the ``"discounted"`` variant (default 0.95); must be
            ``None`` or 1 for ``"average"``.
        variant: ``"discounted"`` or ``"average"``.
        start_state: 0 or 1; or give ``start_distribution`` (2 probabilities) instead.
            Default: state 0.
        render_mode: ``None``, ``"rgb_array"``, ``"ansi"`` or ``"human"`` (see the module docstring).

    Observation ``Discrete(2)`` (the state), action ``Discrete(2)`` (0 stay, 1 switch).
    ``P[s, a, s']`` and ``R[s, a]`` hold the exact tables.
    """

    metadata = {"render_modes": ["human", "rgb_array", "ansi"], "render_fps": 4}

    def __init__(
        self,
        *,
        horizon: int = 100,
        discount: float | None = None,
        variant: str = "discounted",
        start_state: int | None = None,
        start_distribution: Any = None,
        render_mode: str | None = None,
    ) -> None:
        self.render_mode = _render.check_render_mode(render_mode, self.metadata, where="TwoStateEnv")
        if variant not in VARIANTS:
            raise ValueError(f"variant: expected one of {list(VARIANTS)}, got {variant!r}")
        if variant == "average":
            if discount not in (None, 1, 1.0):
                raise ValueError(
                    f"discount: the 'average' variant is undiscounted; expected None, got {discount}"
                )
            discount = 1.0
        else:
            discount = 0.95 if discount is None else float(discount)
            if not 0.0 < discount < 1.0:
                raise ValueError(f"discount: expected a number in (0, 1), got {discount}")
        if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon: expected a positive integer, got {horizon!r}")
        if start_state is not None and start_distribution is not None:
            raise ValueError("start_state: expected start_state or start_distribution, got both")
        if start_distribution is None:
            start_state = 0 if start_state is None else start_state
            if start_state not in (0, 1):
                raise ValueError(f"start_state: expected 0 or 1, got {start_state!r}")
            start_distribution = np.eye(2)[int(start_state)]
        start = np.asarray(start_distribution, dtype=np.float64)
        if start.shape != (2,) or np.any(start < 0) or not np.isclose(start.sum(), 1.0):
            raise ValueError(
                f"start_distribution: expected 2 probabilities summing to 1, got {start_distribution!r}"
            )
        self.horizon, self.discount, self.variant = int(horizon), discount, variant
        self.start_distribution = start / start.sum()
        self.P, self.R = TRANSITIONS.copy(), REWARDS.copy()
        self.observation_space = spaces.Discrete(2)
        self.action_space = spaces.Discrete(2)
        self._state = 0
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        reject_unknown(options or {}, (), where="TwoStateEnv.reset options")
        self._state = int(self.np_random.choice(2, p=self.start_distribution))
        self._t = 0
        if self.render_mode == "human":
            print(self._text())
        return self._state, {}

    def step(self, action: Any):
        a = int(check_action(self.action_space, action))
        s = self._state
        reward = float(self.R[s, a])
        self._state = int(np.argmax(self.P[s, a]))  # transitions are deterministic
        self._t += 1
        if self.render_mode == "human":
            print(self._text())
        return self._state, reward, False, self._t >= self.horizon, {}

    def render(self) -> np.ndarray | str | None:
        """The frame of the current state for ``"rgb_array"`` (``[120, 240, 3]`` uint8), its text for
        ``"ansi"``; ``None`` for ``"human"`` (printed by ``reset`` and ``step``)."""
        if self.render_mode is None:
            _render.warn_no_render_mode("TwoStateEnv")
            return None
        if self.render_mode == "ansi":
            return self._text()
        if self.render_mode == "human":
            return None
        frame = _render.blank(120, 240)
        _render.draw_segment(frame, 60, 60, 60, 180, 4, _render.BLACK)
        for s in (0, 1):
            color = _render.BLUE if s == self._state else _render.GREY
            _render.fill_disc(frame, 60, 60 + 120 * s, 35, color)
        return frame

    def _text(self) -> str:
        """``[0]  1 `` or `` 0  [1]``: the current state bracketed."""
        return "  ".join(f"[{s}]" if s == self._state else f" {s} " for s in (0, 1))

    # Exact values of a stationary policy pi[s, a] (for tests and plateau plots).

    def discounted_value(self, policy: Any, *, discount: float | None = None) -> np.ndarray:
        """``V [2] = (I - gamma P_pi)^{-1} r_pi`` (infinite horizon), ``gamma`` the stored one."""
        pi = _policy_table(policy)
        gamma = self.discount if discount is None else float(discount)
        if not 0.0 < gamma < 1.0:
            raise ValueError(f"discount: expected a number in (0, 1), got {gamma}")
        P_pi = np.einsum("sa,sat->st", pi, self.P)
        r_pi = np.sum(pi * self.R, axis=1)
        return np.linalg.solve(np.eye(2) - gamma * P_pi, r_pi)

    def average_reward(self, policy: Any) -> np.ndarray:
        """Long-run average reward ``g [2]`` from each start state, ``g = P_pi^* r_pi``.

        ``P_pi^*`` is the Cesaro limit of ``P_pi^t``: with switching probabilities
        ``p = pi[0, 1]`` and ``q = pi[1, 1]``, every row is ``(q, p) / (p + q)`` when
        ``p + q > 0`` (including the periodic ``p = q = 1``), and ``I`` when neither switches.
        """
        pi = _policy_table(policy)
        p, q = pi[0, SWITCH], pi[1, SWITCH]
        r_pi = np.sum(pi * self.R, axis=1)
        if p + q == 0.0:
            return r_pi.copy()
        stationary = np.array([q, p]) / (p + q)
        return np.full(2, stationary @ r_pi)

    def objective(self, policy: Any) -> float:
        """The variant's objective from the start distribution: discounted value or average
        reward."""
        if self.variant == "average":
            return float(self.start_distribution @ self.average_reward(policy))
        return float(self.start_distribution @ self.discounted_value(policy))
