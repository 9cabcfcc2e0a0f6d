"""Connect Four and its small relatives (connect-3, tic-tac-toe) for search: rules and a gymnasium env.

:class:`ConnectFour` holds the rules of a ``rows x cols`` board where ``connect`` stones in a row
(vertical, horizontal or diagonal) win. With ``gravity=True`` (Connect Four) an action is a column
and the stone falls to the lowest free cell; with ``gravity=False`` (tic-tac-toe) an action is a
cell ``row * cols + col`` (row 0 at the top). Presets: :meth:`ConnectFour.preset` with
``"connect_four"`` (6x7, 4), ``"connect_three"`` (4x5, 3) and ``"tic_tac_toe"`` (3x3, 3, no gravity).

States are immutable :class:`GameState` values on bitboards (Python ints; the layout of J. Pons,
"Solving Connect 4", 2019): column ``c`` owns bits ``c*(rows+1) .. c*(rows+1)+rows-1`` (bottom row
first) plus one always-empty sentinel bit, so shifting by 1, ``rows+1``, ``rows+2`` and ``rows``
walks vertical, horizontal and the two diagonal lines without wrapping from one column to the next.
A state keeps the stones of the player *to move* (``position``) and all stones (``mask``), so a
move is a few integer operations and a state is copied for free.

The rules object is also an MCTS search model (see :mod:`planners.mcts`): ``legal_actions(state)``,
``step(state, action) -> (next_state, reward, done)`` with the reward to the player who moved
(+1 for a winning move, 0 otherwise), ``to_play(state)``, ``observation(state)`` and
``state_from_obs(obs)``. The canonical observation is ``float32 [2, rows, cols]``: plane 0 the
stones of the player to move, plane 1 the opponent's, row 0 the top row. It determines the state
(whose turn it is follows from the stone counts), so a planner can act from the observation alone.

:class:`ConnectFourEnv` is the gymnasium interface, against an opponent or in self-play.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

PRESETS = {
    "connect_four": {"rows": 6, "cols": 7, "connect": 4, "gravity": True},
    "connect_three": {"rows": 4, "cols": 5, "connect": 3, "gravity": True},
    "tic_tac_toe": {"rows": 3, "cols": 3, "connect": 3, "gravity": False},
}


@dataclass(frozen=True, slots=True)
class GameState:
    """One position: ``position`` the bitboard of the player to move, ``mask`` of all stones,
    ``moves`` stones played (player 0 moves when it is even), ``won`` whether the player who made
    the last move completed a line (the game is then over)."""

    position: int
    mask: int
    moves: int
    won: bool = False


def _count(value: Any, *, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")
    return int(value)


class ConnectFour:
    """The rules of a connect-``connect`` game on a ``rows x cols`` board (see the module docstring).

    Args:
        rows: board height; ``cols * (rows + 1) <= 63`` (the bitboard fits an int64).
        cols: board width.
        connect: stones in a row that win, at most ``max(rows, cols)``.
        gravity: stones fall to the lowest free cell of the chosen column (actions are columns);
            without gravity actions are cells ``row * cols + col``.
    """

    discount = 1.0

    def __init__(self, rows: int = 6, cols: int = 7, connect: int = 4, *, gravity: bool = True) -> None:
        self.rows = _count(rows, name="rows", low=1)
        self.cols = _count(cols, name="cols", low=1)
        self.connect = _count(connect, name="connect", low=2)
        if self.connect > max(self.rows, self.cols):
            raise ValueError(f"connect: expected at most max(rows, cols)={max(rows, cols)}, got {connect}")
        if self.cols * (self.rows + 1) > 63:
            raise ValueError(f"rows, cols: expected cols * (rows + 1) <= 63, got {cols} * ({rows} + 1)")
        self.gravity = bool(gravity)
        H = self.height = self.rows + 1
        self.num_actions = self.cols if self.gravity else self.rows * self.cols
        self.num_cells = self.rows * self.cols
        self._bottom = [1 << (c * H) for c in range(self.cols)]
        self._top = [1 << (c * H + self.rows - 1) for c in range(self.cols)]
        # Bit of displayed cell (i, j), row 0 at the top.
        self._cell_bits = np.array(
            [[j * H + (self.rows - 1 - i) for j in range(self.cols)] for i in range(self.rows)], np.uint64
        )
        self._action_bits = [int(b) for b in self._cell_bits.ravel()]  # no-gravity action -> bit
        self._column = (1 << self.rows) - 1
        self._shifts = (1, H, H + 1, H - 1)
        # Runs of `connect` stones by doubling: pairs (s, 2s) find 4 in a row, (s, s) find 3.
        k = self.connect
        self._pairs = None
        if k <= 4:
            self._pairs = tuple((s, {2: 0, 3: s, 4: 2 * s}[k]) for s in self._shifts)
        # Legal columns depend only on which columns are full: a cache keyed by the top-row bits.
        self._top_all = sum(self._top)
        self._legal_cache: dict[int, list[int]] = {}
        self.observation_space = spaces.Box(0.0, 1.0, (2, self.rows, self.cols), np.float32)
        self.action_space = spaces.Discrete(self.num_actions)

    @classmethod
    def preset(cls, name: str) -> ConnectFour:
        """``"connect_four"`` (6x7, 4), ``"connect_three"`` (4x5, 3) or ``"tic_tac_toe"``."""
        if name not in PRESETS:
            raise ValueError(f"name: expected one of {sorted(PRESETS)}, got {name!r}")
        return cls(**PRESETS[name])

    def __repr__(self) -> str:
        return (
            f"ConnectFour(rows={self.rows}, cols={self.cols}, connect={self.connect}, gravity={self.gravity})"
        )

    # -- rules -------------------------------------------------------------------------------------

    def initial_state(self) -> GameState:
        return GameState(0, 0, 0)

    def _wins(self, stones: int) -> bool:
        if self._pairs is not None:
            for a, b in self._pairs:
                m = stones & (stones >> a)
                if m & (m >> b):
                    return True
            return False
        k = self.connect
        for s in self._shifts:
            m = stones
            for i in range(1, k):
                m &= stones >> (s * i)
                if not m:
                    break
            if m:
                return True
        return False

    def is_terminal(self, state: GameState) -> bool:
        return state.won or state.moves == self.num_cells

    def legal_actions(self, state: GameState) -> list[int]:
        """Legal action indices in increasing order (empty when the game is over)."""
        if state.won or state.moves == self.num_cells:
            return []
        mask = state.mask
        if self.gravity:
            full = mask & self._top_all
            legal = self._legal_cache.get(full)
            if legal is None:
                legal = self._legal_cache[full] = [c for c, top in enumerate(self._top) if not mask & top]
            return list(legal)  # a copy: callers may keep or change it
        return [a for a, bit in enumerate(self._action_bits) if not (mask >> bit) & 1]

    def legal_mask(self, state: GameState) -> np.ndarray:
        """``bool [num_actions]``: which actions are legal."""
        out = np.zeros(self.num_actions, dtype=bool)
        out[self.legal_actions(state)] = True
        return out

    def to_play(self, state: GameState) -> int:
        """The player to move: 0 (who moved first) or 1."""
        return state.moves & 1

    def winner(self, state: GameState) -> int | None:
        """0 or 1 when a player has won, ``None`` for a draw or a game still running."""
        return (state.moves - 1) & 1 if state.won else None

    def _new_stone(self, state: GameState, action: Any) -> int:
        """The bit of the stone ``action`` places; ``ValueError`` naming it when it is illegal."""
        if type(action) is not int:  # the search passes ints: keep its path short
            if isinstance(action, np.ndarray) and action.shape in ((), (1,)):
                action = action.reshape(()).item()
            if isinstance(action, (bool, np.bool_)) or not isinstance(action, (int, np.integer)):
                raise ValueError(f"action: expected an integer in [0, {self.num_actions}), got {action!r}")
        a = int(action)
        if not 0 <= a < self.num_actions or state.won or state.moves == self.num_cells:
            what = "column" if self.gravity else "cell"
            if not 0 <= a < self.num_actions:
                raise ValueError(f"action: expected a {what} in [0, {self.num_actions}), got {a}")
            raise ValueError(f"action: the game is over, no {what} can be played (got {a})")
        mask = state.mask
        if self.gravity:
            if mask & self._top[a]:
                raise ValueError(f"action: column {a} is full")
            # The carry of mask + bottom runs up the column's stones to its lowest empty cell.
            return (mask + self._bottom[a]) & ~mask
        bit = 1 << self._action_bits[a]
        if mask & bit:
            raise ValueError(f"action: cell {a} (row {a // self.cols}, column {a % self.cols}) is taken")
        return bit

    def play(self, state: GameState, action: Any) -> GameState:
        """The state after the player to move plays ``action`` (``ValueError`` if illegal)."""
        return self.step(state, action)[0]

    def step(self, state: GameState, action: Any) -> tuple[GameState, float, bool]:
        """``(next_state, reward, done)``; the reward is +1 to the mover for a winning move, else 0."""
        stone = self._new_stone(state, action)
        mine = state.position | stone
        mask = state.mask | stone
        won = self._wins(mine)
        nxt = GameState(mine ^ mask, mask, state.moves + 1, won)  # the opponent is now to move
        return nxt, (1.0 if won else 0.0), won or nxt.moves == self.num_cells

    # -- observations ------------------------------------------------------------------------------

    def _planes(self, bits: int) -> np.ndarray:
        return ((np.uint64(bits) >> self._cell_bits) & np.uint64(1)).astype(np.float32)

    def observation(self, state: GameState) -> np.ndarray:
        """Canonical ``float32 [2, rows, cols]``: the mover's stones, then the opponent's."""
        return np.stack([self._planes(state.position), self._planes(state.position ^ state.mask)])

    def state_from_obs(self, obs: Any) -> GameState:
        """The state a canonical observation shows (``ValueError`` naming what is inconsistent)."""
        o = np.asarray(obs)
        if o.shape != (2, self.rows, self.cols):
            raise ValueError(f"obs: expected shape (2, {self.rows}, {self.cols}), got {o.shape}")
        if not np.isin(o, (0, 1)).all():
            raise ValueError("obs: expected planes of 0 and 1")
        if (o.sum(0) > 1).any():
            raise ValueError("obs: a cell holds stones of both players")
        mine = int(np.bitwise_or.reduce(np.left_shift(np.uint64(1), self._cell_bits[o[0] == 1]), initial=0))
        theirs = int(np.bitwise_or.reduce(np.left_shift(np.uint64(1), self._cell_bits[o[1] == 1]), initial=0))
        n_mine, n_theirs = int(o[0].sum()), int(o[1].sum())
        # The mover has as many stones as the opponent (mover went first) or one fewer.
        if n_theirs - n_mine not in (0, 1):
            raise ValueError(
                f"obs: the player to move has {n_mine} stones and the opponent {n_theirs}; expected "
                f"equal counts or one more for the opponent"
            )
        mask = mine | theirs
        if self.gravity:
            for c in range(self.cols):
                col = (mask >> (c * self.height)) & self._column
                if col & (col + 1):
                    raise ValueError(f"obs: column {c} has a stone above an empty cell")
        if self._wins(mine):
            raise ValueError("obs: the player to move already has a line (the game ended before)")
        return GameState(mine, mask, n_mine + n_theirs, self._wins(theirs))

    def board(self, state: GameState) -> np.ndarray:
        """``int8 [rows, cols]`` with 1 for player 0's stones, 2 for player 1's, 0 empty; row 0 on top."""
        mover, other = (1, 2) if state.moves % 2 == 0 else (2, 1)
        planes = self.observation(state)
        return (mover * planes[0] + other * planes[1]).astype(np.int8)

    def from_board(self, board: Any) -> GameState:
        """The state of an absolute ``board`` (as :meth:`board` writes it, or rows of ``"X"``,
        ``"O"``, ``"."`` strings: X player 0, O player 1)."""
        if isinstance(board, (list, tuple)) and board and isinstance(board[0], str):
            lookup = {".": 0, "X": 1, "O": 2}
            try:
                board = [[lookup[ch] for ch in row.replace(" ", "")] for row in board]
            except KeyError as err:
                raise ValueError(f"board: expected only 'X', 'O' and '.', got {err.args[0]!r}") from None
        b = np.asarray(board)
        if b.shape != (self.rows, self.cols) or not np.isin(b, (0, 1, 2)).all():
            raise ValueError(f"board: expected {self.rows}x{self.cols} entries of 0, 1, 2, got {b!r}")
        first, second = (b == 1), (b == 2)
        to_move_first = first.sum() == second.sum()
        mover, other = (first, second) if to_move_first else (second, first)
        return self.state_from_obs(np.stack([mover, other]).astype(np.float32))

    def render(self, state: GameState) -> str:
        """The board as text, ``X`` for player 0 and ``O`` for player 1, row 0 on top."""
        chars = np.array([".", "X", "O"])[self.board(state)]
        lines = [" ".join(row) for row in chars]
        if self.gravity:
            lines.append(" ".join(str(c % 10) for c in range(self.cols)))
        return "\n".join(lines)


class ConnectFourEnv(gym.Env):
    """Gymnasium interface to :class:`ConnectFour`.

    Observation: the canonical ``float32 [2, rows, cols]`` of the player to move (see the module
    docstring); action: ``Discrete(cols)`` (``Discrete(rows * cols)`` without gravity). The
    current :class:`GameState` is ``env.unwrapped.state`` and the rules ``env.unwrapped.game``, so
    a planner can search from the exact state (``MCTS.search(env.unwrapped.state)``); the
    observation determines the state too, so ``MCTS.act(obs)`` works as well. ``info`` carries
    ``action_mask`` (bool, legal actions of the player to move), ``to_play`` and ``winner``
    (0, 1 or ``None``).

    Args:
        rows: the board's height (see :class:`ConnectFour`); or ``preset``.
        cols: its width.
        connect: stones in a row that win.
        gravity: whether stones fall to the lowest free cell of the chosen column.
        opponent: ``"random"`` (uniform over legal moves, drawn with the env's seeded generator), a
            :class:`~mbpg.interfaces.Policy` (``act(obs)`` on the opponent's own canonical
            observation, e.g. an ``MCTS`` on the same game), or ``None`` for self-play: every
            ``step`` is one move of whoever is to move and the observation is always the mover's.
        agent_first: with an opponent, whether the agent moves first; ``None`` alternates at random
            (the env's generator) at each reset. With a second-moving agent, reset plays the
            opponent's opening move.
        illegal: ``"raise"`` (default): an illegal action raises ``ValueError`` naming the column
            (or cell), the state unchanged; ``"lose"``: the episode ends, the mover gets -1 and
            ``info["illegal"]`` is True. An opponent's illegal move always raises.
        render_mode: ``None`` or ``"ansi"``.

    Rewards: with an opponent, +1 when the agent wins, -1 when the opponent wins, 0 otherwise
    (draws too). In self-play the reward goes to the player who just moved: +1 for a winning move,
    0 otherwise (-1 for an illegal move with ``illegal="lose"``).
    """

    metadata = {"render_modes": ["ansi"]}

    def __init__(
        self,
        rows: int = 6,
        cols: int = 7,
        connect: int = 4,
        *,
        gravity: bool = True,
        preset: str | None = None,
        opponent: Any = "random",
        agent_first: bool | None = None,
        illegal: str = "raise",
        render_mode: str | None = None,
    ) -> None:
        self.game = (
            ConnectFour.preset(preset)
            if preset is not None
            else ConnectFour(rows, cols, connect, gravity=gravity)
        )
        if not (opponent is None or opponent == "random" or callable(getattr(opponent, "act", None))):
            raise ValueError(f"opponent: expected 'random', None (self-play) or a Policy, got {opponent!r}")
        self.opponent = opponent
        if agent_first is not None and not isinstance(agent_first, bool):
            raise ValueError(f"agent_first: expected True, False or None, got {agent_first!r}")
        self.agent_first = agent_first
        if illegal not in ("raise", "lose"):
            raise ValueError(f"illegal: expected 'raise' or 'lose', got {illegal!r}")
        self.illegal = illegal
        if render_mode not in (None, "ansi"):
            raise ValueError(f"render_mode: expected None or 'ansi', got {render_mode!r}")
        self.render_mode = render_mode
        self.observation_space = self.game.observation_space
        self.action_space = self.game.action_space
        self.state = self.game.initial_state()
        self.agent_player = 0
        self._over = False

    def _info(self, **extra: Any) -> dict[str, Any]:
        return {
            "action_mask": self.game.legal_mask(self.state),
            "to_play": self.game.to_play(self.state),
            "winner": self.game.winner(self.state),
            **extra,
        }

    def _opponent_move(self) -> None:
        legal = self.game.legal_actions(self.state)
        if self.opponent == "random":
            action = legal[int(self.np_random.integers(len(legal)))]
        else:
            action = np.asarray(self.opponent.act(self.game.observation(self.state))).reshape(()).item()
            if action not in legal:
                raise ValueError(f"opponent: played {action!r}, not one of the legal actions {legal}")
        self.state = self.game.play(self.state, action)

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        if options:
            raise ValueError(f"options: ConnectFourEnv takes no reset options, got {options!r}")
        self.state = self.game.initial_state()
        self._over = False
        if self.opponent is not None:
            first = self.agent_first if self.agent_first is not None else bool(self.np_random.integers(2))
            self.agent_player = 0 if first else 1
            if not first:
                self._opponent_move()
        return self.game.observation(self.state), self._info()

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        game = self.game
        if self._over or game.is_terminal(self.state):
            raise ValueError("step: the game is over; call reset()")
        try:
            self.state, reward, done = game.step(self.state, action)
        except ValueError:
            if self.illegal == "raise":
                raise
            self._over = True
            return game.observation(self.state), -1.0, True, False, self._info(illegal=True)
        if self.opponent is not None and not done:
            self._opponent_move()
            done = game.is_terminal(self.state)
            reward = -1.0 if self.state.won else 0.0
        return game.observation(self.state), float(reward), bool(done), False, self._info(illegal=False)

    def render(self) -> str | None:
        if self.render_mode == "ansi":
            return self.game.render(self.state) + "\n"
        return None
