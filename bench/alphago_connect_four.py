"""AlphaGo's pipeline on a small Connect Four board (6 columns x 5 rows, connect 4 by default).

SL policy by behaviour cloning of UCT self-play games, RL policy by REINFORCE against a pool of its
earlier versions, a value network on one position per self-play game, then PUCT MCTS with the SL prior
and the value network (lambda = 0.5 mixing with random rollouts) against pure UCT MCTS (random
rollouts) with the SAME number of simulations, and against the lone networks (sampled and greedy).
Colours alternate game by game; the table gives W / D / L, the win rate with its binomial standard
error sqrt(p (1 - p) / N), and the score (draw = 1/2). See :mod:`pipelines.alphago`.

    .venv/bin/python bench/alphago_connect_four.py --quick   # several minutes on 2 loaded cores
    .venv/bin/python bench/alphago_connect_four.py           # the fuller run (about 20 minutes)

Writes win_rates.csv, curves.csv, config.csv, networks.pt and alphago.png into ``--out``
(default runs/alphago_connect_four[_quick]).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipelines.alphago import AlphaGoConfig, run_alphago  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="a short version")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rows", type=int, default=None)
    parser.add_argument("--cols", type=int, default=None)
    parser.add_argument("--simulations", type=int, default=None, help="of both searchers in the matches")
    parser.add_argument("--games", type=int, default=None, help="games of each final match")
    parser.add_argument("--mixing", type=float, default=None, help="AlphaGo's lambda")
    parser.add_argument(
        "--ablation",
        type=float,
        nargs="*",
        default=None,
        help="more PUCT-vs-UCT matches at these lambdas (default 0 and 1 with --quick, none without)",
    )
    parser.add_argument("--out", type=Path, default=None)
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cfg = (AlphaGoConfig.quick if args.quick else AlphaGoConfig)(seed=args.seed)
    if args.quick and args.ablation is None:
        args.ablation = [0.0, 1.0]
    overrides = {
        k: v
        for k, v in (
            ("rows", args.rows),
            ("cols", args.cols),
            ("simulations", args.simulations),
            ("match_games", args.games),
            ("mixing", args.mixing),
            ("ablation_mixings", tuple(args.ablation) if args.ablation is not None else None),
        )
        if v is not None
    }
    cfg = dataclasses.replace(cfg, **overrides)
    out = args.out or Path("runs") / ("alphago_connect_four_quick" if args.quick else "alphago_connect_four")
    start = time.perf_counter()
    r = run_alphago(out, cfg, progress=not args.no_progress)
    wall = time.perf_counter() - start

    print(
        f"AlphaGo pipeline, {cfg.cols} columns x {cfg.rows} rows, connect {cfg.connect}, seed {cfg.seed}; "
        f"expert UCT-{cfg.expert_simulations} x {cfg.expert_games} games ({r.expert_transitions} positions)"
    )
    print(
        f"BC: {len(r.bc_train_loss)} epochs, NLL train {r.bc_train_loss[-1]:.3f} / "
        f"validation {min(r.bc_validation_loss):.3f} (best) / held-out games {r.bc_heldout_nll:.3f} "
        f"(uniform: {math.log(cfg.cols):.3f})"
    )
    curve = ", ".join(f"{i}: {w:.2f}" for i, w in zip(r.rl_iterations, r.rl_win_rate, strict=True))
    print(f"RL vs SL win rate (sampled, {cfg.eval_games} games, SE <= {max(r.rl_win_rate_se):.3f}): {curve}")
    print(
        f"value net: {r.value_positions} positions, validation MSE {min(r.value_validation_loss):.3f} "
        f"(predicting the mean: {r.value_target_variance:.3f})"
    )
    print()
    w = max(len(m.player) for m in r.matches)
    v = max(len(m.opponent) for m in r.matches)
    print(f"{'player':<{w}}  {'opponent':<{v}}  games    W    D    L  win rate   +- SE   score")
    for m in r.matches:
        print(
            f"{m.player:<{w}}  {m.opponent:<{v}}  {m.games:>5} {m.wins:>4} {m.draws:>4} {m.losses:>4}"
            f"  {m.win_rate:>8.3f}  {m.win_rate_se:>6.3f}  {m.score:>6.3f}"
        )
    print(f"\nwall {wall:.0f} s; files in {out}")


if __name__ == "__main__":
    main()
