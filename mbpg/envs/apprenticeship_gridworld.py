"""Abbeel & Ng's gridworld for apprenticeship learning, with its exact tabular model.

Abbeel & Ng 2004, "Apprenticeship Learning via Inverse Reinforcement Learning", ICML, Sec. 5.1:
a 128x128 grid divided into 64 macrocells of 16x16 cells; four compass actions, each of which
fails with probability 0.3 and then moves in a uniformly random direction (so the intended move
happens with probability 0.7 + 0.3/4); the features ``phi(s)`` are the 64 macrocell indicators and
the hidden true reward is ``R*(s) = w*' phi(s)``; discount 0.99.

Sparsity rule for ``w*`` (the paper says the weights "were generated randomly so as to give sparse
rewards"; its footnote, as we read it, draws each component as 0 with probability 0.9 and otherwise
uniformly from [0, 1], then normalises ``||w*||_1 = 1``): that is what :func:`sparse_true_weights`
does with ``sparsity=0.9``, redrawing the (rare) all-zero vector. The draw is seeded by
``reward_seed``, so an environment's reward is fixed at construction, not by ``reset(seed=)``.

Smaller worlds for fast tests: ``size=16, macrocell=4`` (16 macrocells of 4x4).

Cells are numbered ``s = row * size + col`` (row 0 at the top); actions ``Discrete(4)``: 0 N, 1 E,
2 S, 3 W; a move off the grid stays put. The observation is the cell index (``Discrete(S)``). The
reward of a step is the reward of the state it leaves, ``r_t = w*' phi(s_t)``, so a discounted
return equals ``w*' sum_t gamma^t phi(s_t)``, the quantity apprenticeship learning matches.
Episodes start in a cell drawn from ``start_distribution`` (uniform over all cells; the paper does
not say) and are truncated after ``horizon`` steps (``gamma^1000 = 4e-5`` by default): the
discounted problem is infinite-horizon, the truncation only bounds a rollout.

The tabular model, for exact dynamic programming (``S = size**2`` states, ``A = 4``, ``K``
macrocells):

* ``transitions``: ``scipy.sparse.csr_matrix [S * A, S]``, row ``s * A + a`` the distribution of
  the next state after action ``a`` in ``s`` (at most 5 non-zeros a row);
* ``features [S, K]`` (0/1, float64), ``true_weights [K]``, ``reward_table = features @ true_weights``
  ``[S]``, ``start_distribution [S]``, ``discount``, ``num_states``, ``num_actions``.

Render modes: ``"rgb_array"`` (a ``[size * c, size * c, 3]`` uint8 picture, ``c = max(1, 256 // size)``
pixels a cell, each cell shaded from white to green by its true reward, the agent a red disc),
``"ansi"`` (``size`` lines of ``size`` characters: ``A`` the agent, a blank for no reward and
``.:*#`` for a reward up to a quarter, a half, three quarters or all of the largest) and
``"human"`` (that text printed at every ``reset`` and ``step``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
import scipy.sparse
from gymnasium import spaces

from mbpg.envs import _render
from mbpg.spaces import check_action, reject_unknown

NORTH, EAST, SOUTH, WEST = 0, 1, 2, 3
MOVES = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]])  # (d_row, d_col) of each action


def _int(value: Any, *, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
        raise ValueError(f"{name}: expected an integer >= {low}, got {value!r}")
    return int(value)


def sparse_true_weights(num_features: int, *, sparsity: float, rng: np.random.Generator) -> np.ndarray:
    """``[K]`` weights: each 0 with probability ``sparsity``, else uniform on [0, 1]; ``||w||_1 = 1``.

    An all-zero draw is redrawn (it would make every policy optimal).
    """
    if not 0.0 <= sparsity < 1.0:
        raise ValueError(f"sparsity: expected a probability in [0, 1), got {sparsity!r}")
    while True:
        w = np.where(rng.random(num_features) < sparsity, 0.0, rng.random(num_features))
        if w.sum() > 0.0:
            return w / w.sum()


def gridworld_transitions(size: int, failure_probability: float) -> scipy.sparse.csr_matrix:
    """``[S * A, S]`` transition matrix of the slippery ``size x size`` grid (row ``s * 4 + a``)."""
    S, A = size * size, 4
    rows, cols = np.divmod(np.arange(S), size)
    # Where each of the four moves leads from every cell: [S, 4].
    dest = np.empty((S, A), dtype=np.int64)
    for d, (dr, dc) in enumerate(MOVES):
        r, c = rows + dr, cols + dc
        inside = (r >= 0) & (r < size) & (c >= 0) & (c < size)
        dest[:, d] = np.where(inside, r * size + c, np.arange(S))
    # Row (s, a) puts (1 - p) on the intended move and p / 4 on each of the four moves; duplicate
    # entries (a wall sends several moves back to s) are summed by the COO -> CSR conversion.
    prob = np.full((S, A, A), failure_probability / A)
    prob[:, np.arange(A), np.arange(A)] += 1.0 - failure_probability
    row_index = np.broadcast_to((np.arange(S)[:, None] * A + np.arange(A))[:, :, None], (S, A, A))
    col_index = np.broadcast_to(dest[:, None, :], (S, A, A))
    P = scipy.sparse.coo_matrix((prob.ravel(), (row_index.ravel(), col_index.ravel())), shape=(S * A, S))
    return P.tocsr()


class ApprenticeshipGridworldEnv(gym.Env):
    """Abbeel & Ng's macrocell gridworld (see the module docstring).

    Args:
        size: cells per side (128 in the paper).
        macrocell: cells per side of a macrocell (16 in the paper); must divide ``size``.
        failure_probability: probability that an action is replaced by a uniformly random one (0.3).
        discount: gamma (0.99).
        horizon: truncation after this many steps (1000).
        sparsity: probability that a component of ``w*`` is zero (0.9).
        reward_seed: seed of the draw of ``w*`` (0).
        true_weights: ``[K]`` weights to use instead of a random draw.
        render_mode: ``None``, ``"rgb_array"``, ``"ansi"`` or ``"human"`` (see the module docstring).

    ``info["features"]`` is ``phi(s)`` of the observed cell.
    """

    metadata = {"render_modes": ["human", "rgb_array", "ansi"], "render_fps": 10}

    def __init__(
        self,
        *,
        size: int = 128,
        macrocell: int = 16,
        failure_probability: float = 0.3,
        discount: float = 0.99,
        horizon: int = 1000,
        sparsity: float = 0.9,
        reward_seed: int = 0,
        true_weights: Any = None,
        render_mode: str | None = None,
    ) -> None:
        self.render_mode = _render.check_render_mode(
            render_mode, self.metadata, where="ApprenticeshipGridworldEnv"
        )
        self.size = _int(size, name="size", low=1)
        self.macrocell = _int(macrocell, name="macrocell", low=1)
        if self.size % self.macrocell:
            raise ValueError(f"macrocell: expected a divisor of size={self.size}, got {self.macrocell}")
        if not 0.0 <= float(failure_probability) <= 1.0:
            raise ValueError(
                f"failure_probability: expected a probability in [0, 1], got {failure_probability!r}"
            )
        if not 0.0 < float(discount) < 1.0:
            raise ValueError(f"discount: expected a number in (0, 1), got {discount!r}")
        self.horizon = _int(horizon, name="horizon", low=1)
        self.failure_probability = float(failure_probability)
        self.discount = float(discount)
        self.num_states, self.num_actions = self.size**2, 4
        per_side = self.size // self.macrocell
        self.num_features = per_side**2
        rows, cols = np.divmod(np.arange(self.num_states), self.size)
        self.macrocell_index = (rows // self.macrocell) * per_side + cols // self.macrocell
        self.features = np.zeros((self.num_states, self.num_features))
        self.features[np.arange(self.num_states), self.macrocell_index] = 1.0
        if true_weights is None:
            rng = np.random.default_rng(_int(reward_seed, name="reward_seed", low=0))
            self.true_weights = sparse_true_weights(self.num_features, sparsity=float(sparsity), rng=rng)
        else:
            w = np.asarray(true_weights, dtype=np.float64)
            if w.shape != (self.num_features,) or not np.all(np.isfinite(w)):
                raise ValueError(
                    f"true_weights: expected {self.num_features} finite numbers, got {true_weights!r}"
                )
            self.true_weights = w.copy()
        self.reward_table = self.features @ self.true_weights
        self.transitions = gridworld_transitions(self.size, self.failure_probability)
        self.start_distribution = np.full(self.num_states, 1.0 / self.num_states)
        self.observation_space = spaces.Discrete(self.num_states)
        self.action_space = spaces.Discrete(self.num_actions)
        self._state = 0
        self._t = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        reject_unknown(options or {}, (), where="ApprenticeshipGridworldEnv.reset options")
        self._state = int(self.np_random.choice(self.num_states, p=self.start_distribution))
        self._t = 0
        if self.render_mode == "human":
            print(self._text())
        return np.int64(self._state), {"features": self.features[self._state].copy()}

    def step(self, action: Any):
        a = int(check_action(self.action_space, action))
        s = self._state
        reward = float(self.reward_table[s])
        if self.np_random.random() < self.failure_probability:
            a = int(self.np_random.integers(self.num_actions))
        r, c = divmod(s, self.size)
        dr, dc = MOVES[a]
        if 0 <= r + dr < self.size and 0 <= c + dc < self.size:
            s = (r + dr) * self.size + c + dc
        self._state = s
        self._t += 1
        truncated = self._t >= self.horizon
        if self.render_mode == "human":
            print(self._text())
        return np.int64(s), reward, False, truncated, {"features": self.features[s].copy()}

    def _reward_levels(self) -> np.ndarray:
        """``[size, size]`` true rewards as fractions of the largest |reward| (0 where all are 0)."""
        peak = float(np.max(np.abs(self.reward_table)))
        table = self.reward_table / peak if peak > 0 else np.zeros_like(self.reward_table)
        return table.reshape(self.size, self.size)

    def render(self) -> np.ndarray | str | None:
        """The frame of the current cell for ``"rgb_array"``, its text for ``"ansi"``; ``None`` for
        ``"human"`` (printed by ``reset`` and ``step``). See the module docstring."""
        if self.render_mode is None:
            _render.warn_no_render_mode("ApprenticeshipGridworldEnv")
            return None
        if self.render_mode == "ansi":
            return self._text()
        if self.render_mode == "human":
            return None
        cell = max(1, 256 // self.size)
        level = np.clip(np.abs(self._reward_levels()), 0.0, 1.0)[:, :, None]
        white, green = np.array(_render.WHITE, float), np.array(_render.GREEN, float)
        picture = np.rint(white + level * (green - white)).astype(np.uint8)
        frame = np.repeat(np.repeat(picture, cell, axis=0), cell, axis=1)
        row, col = divmod(self._state, self.size)
        _render.fill_rect(frame, row * cell, col * cell, (row + 1) * cell, (col + 1) * cell, _render.RED)
        # A disc around the agent's cell keeps it visible when a cell is a pixel or two wide.
        _render.fill_disc(frame, (row + 0.5) * cell, (col + 0.5) * cell, max(cell / 2, 4.0), _render.RED)
        return frame

    def _text(self) -> str:
        """``size`` lines of ``size`` characters (see the module docstring)."""
        glyphs = np.array(list(" .:*#"))
        level = np.abs(self._reward_levels())
        index = np.where(level > 0, np.ceil(np.clip(level, 0.0, 1.0) * 4), 0).astype(int)
        rows = glyphs[index]
        row, col = divmod(self._state, self.size)
        rows[row, col] = "A"
        return "\n".join("".join(r) for r in rows)
