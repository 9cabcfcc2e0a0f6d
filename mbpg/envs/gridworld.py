"""Silver's aliased gridworld: a stochastic policy beats every deterministic one.

David Silver, UCL RL course, Lecture 7 "Policy Gradient", slides "Example: Aliased Gridworld"
(1)-(3). The layout, with cells numbered as ``info["true_state"]``::

    +---+---+---+---+---+
    | 0 | 1 | 2 | 3 | 4 |      1 and 3 are the grey, aliased cells (walls N and S)
    +---+---+---+---+---+
    | 5 |   | 6 |   | 7 |      5, 7: skulls; 6: money (all terminal)
    +---+   +---+   +---+

The agent sees only the walls around it, ``[N, E, S, W]`` in ``{0, 1}`` (a ``Box(0, 1, (4,))``
of float32), so cells 1 and 3 look identical; the slide's features
``phi(s, a) = 1(wall to N, a = move E)`` are products of this observation with a one-hot action.
Actions ``Discrete(4)``: 0 N, 1 E, 2 S, 3 W; moving into a wall stays put.

Rewards: +1 on entering the money, -1 on entering a skull (both end the episode), 0 otherwise.
Episodes start uniformly in one of the four non-middle top cells {0, 1, 3, 4} (from the middle
cell the money is one step away, which teaches nothing) and are truncated after ``horizon`` = 100
steps. A deterministic policy must act alike in cells 1 and 3 and so cycles forever from one
side; the optimal observation policy moves E or W with probability 1/2 in the grey cells.

``transitions[s, a, s']``, ``rewards[s, a]``, ``features[s]`` and ``start_distribution`` are the
exact tables; :meth:`AliasedGridworldEnv.expected_return` evaluates a policy exactly.

Render modes: ``"rgb_array"`` (a ``[120, 300, 3]`` uint8 picture: grey aliased cells, red
skulls, gold money, the agent a blue disc), ``"ansi"`` (the two rows as text, ``A`` the agent,
``g`` a grey cell, ``X`` a skull, ``$`` the money, ``#`` rock) and ``"human"`` (that text
printed at every ``reset`` and ``step``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mbpg.envs import _render
from mbpg.spaces import check_action, reject_unknown

NORTH, EAST, SOUTH, WEST = 0, 1, 2, 3
N_STATES = 8
TERMINAL = np.array([False] * 5 + [True] * 3)
START_CELLS = (0, 1, 3, 4)
PITS = {0: 5, 2: 6, 4: 7}  # top cell -> the cell below it
PIT_REWARD = {5: -1.0, 6: 1.0, 7: -1.0}
GREY_CELLS = (1, 3)
# (row, column) of each cell in the 2 x 5 layout.
CELL_POSITIONS = [(0, 0), (0, 1), (0, 2), (0, 3), (0, 4), (1, 0), (1, 2), (1, 4)]


def _tables() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    P = np.zeros((N_STATES, 4, N_STATES))
    R = np.zeros((N_STATES, 4))
    walls = np.zeros((N_STATES, 4), dtype=np.float32)
    for s in range(N_STATES):
        if TERMINAL[s]:
            walls[s] = (0, 1, 1, 1)  # a pit is open only to the north
            P[s, :, s] = 1.0  # absorbing (never stepped: the episode has ended)
            continue
        targets = {
            NORTH: s,
            EAST: s + 1 if s < 4 else s,
            SOUTH: PITS.get(s, s),
            WEST: s - 1 if s > 0 else s,
        }
        for a, target in targets.items():
            P[s, a, target] = 1.0
            R[s, a] = PIT_REWARD.get(target, 0.0)
            walls[s, a] = float(target == s)
    return P, R, walls


TRANSITIONS, REWARDS, FEATURES = _tables()


class AliasedGridworldEnv(gym.Env):
    """Silver's aliased gridworld (see the module docstring).

    Args:
        horizon: truncation after this many steps (default 100).
        render_mode: ``None``, ``"rgb_array"``, ``"ansi"`` or ``"human"`` (see the module docstring).

    ``info["true_state"]`` is the cell (0-7) behind the observation.
    """

    metadata = {"render_modes": ["human", "rgb_array", "ansi"], "render_fps": 4}

    def __init__(self, *, horizon: int = 100, render_mode: str | None = None) -> None:
        self.render_mode = _render.check_render_mode(render_mode, self.metadata, where="AliasedGridworldEnv")
        if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon: expected a positive integer, got {horizon!r}")
        self.horizon = int(horizon)
        self.transitions, self.rewards = TRANSITIONS.copy(), REWARDS.copy()
        self.features, self.terminal = FEATURES.copy(), TERMINAL.copy()
        self.start_distribution = np.zeros(N_STATES)
        self.start_distribution[list(START_CELLS)] = 1.0 / len(START_CELLS)
        self.observation_space = spaces.Box(0.0, 1.0, (4,), np.float32)
        self.action_space = spaces.Discrete(4)
        self._state = 0
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        reject_unknown(options or {}, (), where="AliasedGridworldEnv.reset options")
        self._state = int(self.np_random.choice(N_STATES, p=self.start_distribution))
        self._t = 0
        if self.render_mode == "human":
            print(self._text())
        return self.features[self._state].copy(), {"true_state": self._state}

    def step(self, action: Any):
        a = int(check_action(self.action_space, action))
        s = self._state
        reward = float(self.rewards[s, a])
        self._state = int(np.argmax(self.transitions[s, a]))  # deterministic moves
        self._t += 1
        terminated = bool(self.terminal[self._state])
        truncated = self._t >= self.horizon and not terminated
        if self.render_mode == "human":
            print(self._text())
        return self.features[self._state].copy(), reward, terminated, truncated, {"true_state": self._state}

    def render(self) -> np.ndarray | str | None:
        """The frame of the current cell for ``"rgb_array"`` (``[120, 300, 3]`` uint8), its text for
        ``"ansi"``; ``None`` for ``"human"`` (printed by ``reset`` and ``step``)."""
        if self.render_mode is None:
            _render.warn_no_render_mode("AliasedGridworldEnv")
            return None
        if self.render_mode == "ansi":
            return self._text()
        if self.render_mode == "human":
            return None
        cell = 60
        frame = _render.blank(2 * cell, 5 * cell, _render.BLACK)
        for s, (row, col) in enumerate(CELL_POSITIONS):
            color = (
                _render.GREY
                if s in GREY_CELLS
                else _render.GOLD
                if PIT_REWARD.get(s, 0.0) > 0
                else _render.RED
                if s in PIT_REWARD
                else _render.WHITE
            )
            _render.fill_rect(
                frame, row * cell + 1, col * cell + 1, (row + 1) * cell - 1, (col + 1) * cell - 1, color
            )
        row, col = CELL_POSITIONS[self._state]
        _render.fill_disc(frame, (row + 0.5) * cell, (col + 0.5) * cell, cell / 3, _render.BLUE)
        return frame

    def _text(self) -> str:
        """Two lines of five characters: ``A`` the agent, ``g`` grey, ``X`` skull, ``$`` money, ``#`` rock."""
        rows = [[" "] * 5, ["#"] * 5]
        for s, (row, col) in enumerate(CELL_POSITIONS):
            rows[row][col] = (
                "g"
                if s in GREY_CELLS
                else "$"
                if PIT_REWARD.get(s, 0.0) > 0
                else "X"
                if s in PIT_REWARD
                else "."
            )
        row, col = CELL_POSITIONS[self._state]
        rows[row][col] = "A"
        return "\n".join("".join(r) for r in rows)

    def expected_return(self, policy: Any, *, discount: float = 1.0, horizon: int | None = None) -> float:
        """Exact ``E[sum_{t<H} gamma^t r_t]`` from the start distribution for ``pi[s, a] [8, 4]``.

        ``H`` defaults to the environment's horizon; terminal cells earn nothing. To evaluate a
        policy over observations, give each cell the row of its observation (cells 1 and 3 share
        one).
        """
        pi = np.asarray(policy, dtype=np.float64)
        if pi.shape != (N_STATES, 4) or np.any(pi < 0) or not np.allclose(pi.sum(axis=1), 1.0):
            raise ValueError(
                f"policy: expected a [{N_STATES}, 4] table of probabilities with rows summing "
                f"to 1, got {policy!r}"
            )
        horizon = self.horizon if horizon is None else int(horizon)
        live = ~self.terminal
        r_pi = np.where(live, np.sum(pi * self.rewards, axis=1), 0.0)
        P_pi = np.einsum("sa,sat->st", pi, self.transitions) * live[:, None]
        value = np.zeros(N_STATES)
        for _ in range(horizon):  # backward recursion V_k = r + gamma P V_{k-1}
            value = r_pi + discount * P_pi @ value
        return float(self.start_distribution @ value)
