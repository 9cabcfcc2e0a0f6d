"""MCTS on Connect Four (6x7): against a random player, and against UCT with 10x fewer simulations.

Issue 4 asks that MCTS beat a random player in >= 99% of games and a UCT player with 10x fewer
simulations in most games, with the players alternating who moves first. Both matches use UCT
(UCB1, c = sqrt(2), uniformly random rollouts to the end of the game, negamax backup); against UCT
the stronger side has 10x the simulations of the weaker (1000 against 100 by default). Each game
seeds its players from the game index, so a run is reproducible. The table gives win / draw /
loss counts of the first-named player, its win rate with a Wilson 95% interval, and the
simulations per second of each searching player over all its searches (one process).

    .venv/bin/python bench/mcts_connect_four.py           # 200 games vs random, 20 of UCT 1000 vs 100
    .venv/bin/python bench/mcts_connect_four.py --quick   # a short version
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from planners.games import ConnectFour  # noqa: E402
from planners.mcts import MCTS, MCTSConfig  # noqa: E402


class Timed:
    """An MCTS player that keeps count of its simulations and search time."""

    def __init__(self, game: ConnectFour, simulations: int, seed: int) -> None:
        self.mcts = MCTS(game, MCTSConfig(num_simulations=simulations, seed=seed))
        self.simulations = 0
        self.seconds = 0.0

    def move(self, state, rng) -> int:
        res = self.mcts.search(state)
        self.simulations += res.simulations
        self.seconds += res.search_time
        return int(res.best_action)


class Random:
    def move(self, state, rng) -> int:
        legal = GAME.legal_actions(state)
        return legal[int(rng.integers(len(legal)))]


GAME = ConnectFour()


def play(first, second, rng) -> int | None:
    """Winner (0 = ``first``, 1 = ``second``) or None for a draw."""
    state = GAME.initial_state()
    players = (first, second)
    while not GAME.is_terminal(state):
        state = GAME.play(state, players[GAME.to_play(state)].move(state, rng))
    return GAME.winner(state)


def wilson(wins: int, n: int, z: float = 1.96) -> tuple[float, float]:
    p = wins / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return centre - half, centre + half


def match(name: str, make_a, make_b, games: int, seed: int) -> dict:
    """``games`` games of player A against B, A moving first in the even-numbered ones."""
    w = d = l = 0
    a_sims = a_secs = b_sims = b_secs = 0.0
    start = time.perf_counter()
    for g in range(games):
        a, b = make_a(seed + 2 * g), make_b(seed + 2 * g + 1)
        rng = np.random.default_rng(seed + g)
        a_first = g % 2 == 0
        winner = play(a, b, rng) if a_first else play(b, a, rng)
        if winner is None:
            d += 1
        elif (winner == 0) == a_first:
            w += 1
        else:
            l += 1
        for p, acc in ((a, "a"), (b, "b")):
            if isinstance(p, Timed):
                if acc == "a":
                    a_sims, a_secs = a_sims + p.simulations, a_secs + p.seconds
                else:
                    b_sims, b_secs = b_sims + p.simulations, b_secs + p.seconds
    lo, hi = wilson(w, games)
    return {
        "match": name,
        "games": games,
        "wins": w,
        "draws": d,
        "losses": l,
        "win_rate": w / games,
        "ci": (lo, hi),
        "a_sims_per_s": a_sims / a_secs if a_secs else float("nan"),
        "b_sims_per_s": b_sims / b_secs if b_secs else float("nan"),
        "wall": time.perf_counter() - start,
    }


def _rate(value: float) -> str:
    return f"{'-':>9}" if math.isnan(value) else f"{value:>9.0f}"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="fewer games and simulations")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--random-games", type=int, default=None)
    parser.add_argument("--uct-games", type=int, default=None)
    parser.add_argument("--simulations", type=int, default=None, help="of the stronger UCT player")
    parser.add_argument("--random-simulations", type=int, default=200, help="of UCT against random")
    args = parser.parse_args()
    torch.set_num_threads(1)
    sims = args.simulations or (200 if args.quick else 1000)
    random_games = args.random_games or (20 if args.quick else 200)
    uct_games = args.uct_games or (6 if args.quick else 20)
    weak = max(1, sims // 10)

    rows = [
        match(
            f"UCT {args.random_simulations} vs random",
            lambda s: Timed(GAME, args.random_simulations, s),
            lambda s: Random(),
            random_games,
            args.seed,
        ),
        match(
            f"UCT {sims} vs UCT {weak}",
            lambda s: Timed(GAME, sims, s),
            lambda s: Timed(GAME, weak, s),
            uct_games,
            args.seed + 10_000,
        ),
    ]
    print(f"Connect Four 6x7, players alternate who moves first, seed {args.seed}")
    header = (
        f"{'match':<24} {'games':>5} {'W':>4} {'D':>4} {'L':>4} {'win rate':>8} {'95% CI':>15} "
        f"{'sims/s A':>9} {'sims/s B':>9} {'wall s':>7}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        ci = f"[{r['ci'][0]:.3f}, {r['ci'][1]:.3f}]"
        print(
            f"{r['match']:<24} {r['games']:>5} {r['wins']:>4} {r['draws']:>4} {r['losses']:>4} "
            f"{r['win_rate']:>8.3f} {ci:>15} {_rate(r['a_sims_per_s'])} {_rate(r['b_sims_per_s'])} "
            f"{r['wall']:>7.1f}"
        )


if __name__ == "__main__":
    main()
