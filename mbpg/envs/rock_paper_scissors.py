"""Iterated rock-paper-scissors against a configurable opponent.

David Silver, UCL RL course, Lecture 7 "Policy Gradient", slide "Example: Rock-Paper-Scissors":
a deterministic policy is easily exploited and the uniform policy is the Nash equilibrium.
Against a fixed biased opponent the best response is deterministic; against a reactive
opponent the agent must read the observation.

Moves: 0 rock, 1 paper, 2 scissors; ``a`` beats ``b`` when ``(a - b) % 3 == 1``. Reward +1 win,
0 draw, -1 loss. Observation ``Discrete(4)``: the opponent's previous move, 3 before the first
round. An episode is ``rounds`` rounds; the game then ends (``terminated``, not truncated).

Opponents (``opponent``):

* a probability vector over (rock, paper, scissors) — a fixed mixed strategy;
* ``"uniform"`` — ``(1/3, 1/3, 1/3)``;
* ``"biased"`` — ``(0.5, 0.3, 0.2)``, rock-heavy, best answered by always playing paper
  (expected reward 0.5 - 0.2 = 0.3 per round);
* ``"beats_last"`` — plays the move that beats the agent's previous move (uniform in round 1);
* ``"copycat"`` — repeats the agent's previous move (uniform in round 1).

Render modes: ``"rgb_array"`` (a ``[140, 220, 3]`` uint8 picture: the agent's row of three moves
on top, the opponent's below, the last round's moves filled green for the winner, red for the
loser, gold for a draw, grey before the first round), ``"ansi"`` (one line naming the round and
both moves) and ``"human"`` (that line printed at every ``reset`` and ``step``).
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from mbpg.envs import _render
from mbpg.spaces import check_action, reject_unknown

ROCK, PAPER, SCISSORS, NONE = 0, 1, 2, 3
MOVE_NAMES = ("rock", "paper", "scissors")
FIXED_OPPONENTS = {"uniform": (1 / 3, 1 / 3, 1 / 3), "biased": (0.5, 0.3, 0.2)}
REACTIVE_OPPONENTS = ("beats_last", "copycat")

# PAYOFF[a, b]: the agent's reward for playing a against b.
PAYOFF = np.array([[0.0, -1.0, 1.0], [1.0, 0.0, -1.0], [-1.0, 1.0, 0.0]])


def beats(move: int) -> int:
    """The move that beats ``move``."""
    return (move + 1) % 3


class RockPaperScissorsEnv(gym.Env):
    """Iterated rock-paper-scissors (see the module docstring).

    Args:
        opponent: a probability vector, ``"uniform"``, ``"biased"``, ``"beats_last"`` or
            ``"copycat"``.
        rounds: rounds per episode (default 10).
        render_mode: ``None``, ``"rgb_array"``, ``"ansi"`` or ``"human"`` (see the module docstring).

    ``info`` holds ``"opponent_action"`` and the round's ``"agent_action"``.
    """

    metadata = {"render_modes": ["human", "rgb_array", "ansi"], "render_fps": 2}

    def __init__(
        self, *, opponent: Any = "uniform", rounds: int = 10, render_mode: str | None = None
    ) -> None:
        self.render_mode = _render.check_render_mode(render_mode, self.metadata, where="RockPaperScissorsEnv")
        self.reactive = isinstance(opponent, str) and opponent in REACTIVE_OPPONENTS
        if self.reactive:
            self.strategy = None
        else:
            if isinstance(opponent, str):
                if opponent not in FIXED_OPPONENTS:
                    raise ValueError(
                        f"opponent: expected a probability vector or one of "
                        f"{sorted(FIXED_OPPONENTS) + list(REACTIVE_OPPONENTS)}, got {opponent!r}"
                    )
                opponent_probs = FIXED_OPPONENTS[opponent]
            else:
                opponent_probs = opponent
            probs = np.asarray(opponent_probs, dtype=np.float64)
            if probs.shape != (3,) or np.any(probs < 0) or not np.isclose(probs.sum(), 1.0):
                raise ValueError(
                    f"opponent: expected 3 probabilities (rock, paper, scissors) summing to 1, "
                    f"got {opponent!r}"
                )
            self.strategy = probs / probs.sum()
        self.opponent = opponent
        if isinstance(rounds, bool) or int(rounds) != rounds or rounds < 1:
            raise ValueError(f"rounds: expected a positive integer, got {rounds!r}")
        self.rounds = int(rounds)
        self.observation_space = spaces.Discrete(4)
        self.action_space = spaces.Discrete(3)
        self._last_agent = NONE
        self._last_opponent = NONE
        self._t = 0

    def opponent_probabilities(self, last_agent_action: int = NONE) -> np.ndarray:
        """The opponent's move distribution ``[3]`` given the agent's previous move (3: none)."""
        if not self.reactive:
            return self.strategy.copy()
        if last_agent_action == NONE:
            return np.full(3, 1.0 / 3.0)
        move = beats(last_agent_action) if self.opponent == "beats_last" else last_agent_action
        return np.eye(3)[move]

    def expected_reward(self, policy: Any, last_agent_action: int = NONE) -> float:
        """Exact expected reward of one round for the agent's mixed move ``policy [3]``."""
        q = np.asarray(policy, dtype=np.float64)
        if q.shape != (3,) or np.any(q < 0) or not np.isclose(q.sum(), 1.0):
            raise ValueError(f"policy: expected 3 probabilities summing to 1, got {policy!r}")
        return float(q @ PAYOFF @ self.opponent_probabilities(last_agent_action))

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        reject_unknown(options or {}, (), where="RockPaperScissorsEnv.reset options")
        self._last_agent = self._last_opponent = NONE
        self._t = 0
        if self.render_mode == "human":
            print(self._text())
        return NONE, {}

    def step(self, action: Any):
        a = int(check_action(self.action_space, action))
        b = int(self.np_random.choice(3, p=self.opponent_probabilities(self._last_agent)))
        reward = float(PAYOFF[a, b])
        self._last_agent, self._last_opponent = a, b
        self._t += 1
        if self.render_mode == "human":
            print(self._text())
        return b, reward, self._t >= self.rounds, False, {"opponent_action": b, "agent_action": a}

    def render(self) -> np.ndarray | str | None:
        """The frame of the last round for ``"rgb_array"`` (``[140, 220, 3]`` uint8), its line for
        ``"ansi"``; ``None`` for ``"human"`` (printed by ``reset`` and ``step``)."""
        if self.render_mode is None:
            _render.warn_no_render_mode("RockPaperScissorsEnv")
            return None
        if self.render_mode == "ansi":
            return self._text()
        if self.render_mode == "human":
            return None
        frame = _render.blank(140, 220)
        played = self._last_agent != NONE
        outcome = PAYOFF[self._last_agent, self._last_opponent] if played else 0.0
        colors = {1.0: (_render.GREEN, _render.RED), -1.0: (_render.RED, _render.GREEN)}
        agent_color, opponent_color = colors.get(outcome, (_render.GOLD, _render.GOLD))
        for row, (move, color) in enumerate(
            ((self._last_agent, agent_color), (self._last_opponent, opponent_color))
        ):
            for m in range(3):
                top, left = 10 + 70 * row, 10 + 70 * m
                fill = color if played and m == move else _render.LIGHT_GREY
                _render.fill_rect(frame, top, left, top + 50, left + 60, fill)
        return frame

    def _text(self) -> str:
        """``round t/rounds: agent <move> vs opponent <move> (win|draw|loss)`` (no moves before round 1)."""
        if self._last_agent == NONE:
            return f"round 0/{self.rounds}: no move yet"
        outcome = {1.0: "win", 0.0: "draw", -1.0: "loss"}[
            float(PAYOFF[self._last_agent, self._last_opponent])
        ]
        return (
            f"round {self._t}/{self.rounds}: agent {MOVE_NAMES[self._last_agent]} vs opponent "
            f"{MOVE_NAMES[self._last_opponent]} ({outcome})"
        )
