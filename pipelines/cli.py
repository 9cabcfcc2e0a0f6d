"""The ``mbpg`` command line: the core commands of :mod:`mbpg.cli` plus one subcommand per pipeline.

``mbpg demo`` is the README's main job: the imitate-then-refine pipeline and the model-free against
model-based comparison at a small budget, each into its own folder under ``--out``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path

from mbpg.cli import add_core_commands, add_run_options
from mbpg.experiment import RUNNERS


def _out(args: argparse.Namespace, name: str) -> Path:
    return Path(args.out) if args.out else Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{name}"


def _common(p: argparse.ArgumentParser, *, seeds: Sequence[int], runner: str = "process") -> None:
    p.add_argument("--out", default=None, help="run folder (default runs/<time>-<pipeline>)")
    p.add_argument("--seeds", nargs="+", type=int, default=list(seeds))
    p.add_argument("--runner", choices=RUNNERS, default=runner)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _mf_vs_mb(args: argparse.Namespace, out: Path) -> None:
    from pipelines.model_based import DEFAULT_ENTRIES, format_table, run_model_free_vs_model_based

    result = run_model_free_vs_model_based(
        out,
        entries=args.entries or DEFAULT_ENTRIES,
        mb_budget=args.mb_budget,
        mf_budget=args.mf_budget,
        threshold=args.threshold,
        seeds=args.seeds,
        eval_episodes=args.eval_episodes,
        eval_points=args.eval_points,
        runner=args.runner,
        workers=args.workers,
        progress=not args.quiet,
        checkpoint_every=args.checkpoint_every,
        resume=args.resume,
        ray_address=args.ray_address,
    )
    print(format_table(result.rows))
    print(f"wrote {result.paths['csv']}, {result.paths['summary']} and {result.paths['png']}")


def cmd_mf_vs_mb(args: argparse.Namespace) -> int:
    _mf_vs_mb(args, _out(args, "mf-vs-mb"))
    return 0


def cmd_vanilla_natural(args: argparse.Namespace) -> int:
    from pipelines.vanilla_natural import run_vanilla_vs_natural

    out = _out(args, "vanilla-natural")
    result = run_vanilla_vs_natural(
        out,
        iterations=args.iterations,
        seeds=args.seeds,
        runner=args.runner,
        workers=args.workers,
        progress=not args.quiet,
        resume=args.resume,
        ray_address=args.ray_address,
    )
    for row in result.summary["final"]:
        print(
            f"{row['task']:<10} {row['method']:<7} return/optimum {row['return_fraction_of_optimum']:.3f}  "
            f"exploration {row['exploration']:.3g}  ({row['seeds']} seeds)"
        )
    print(f"wrote {result.paths['csv']}, {result.paths['summary']} and {result.paths['png']}")
    return 0


def _imitate_refine(args: argparse.Namespace, out: Path, budget: int) -> None:
    from pipelines.imitate_refine import ImitateRefineConfig, run_imitate_refine

    # Pendulum's swing-up clones well from 40 MPC episodes; InvertedPendulum's balance from 2.
    config = ImitateRefineConfig(
        demo_episodes=40 if args.env == "Pendulum-v1" else 2, refiner=getattr(args, "refiner", "ppo")
    )
    result = run_imitate_refine(
        out,
        env_id=args.env,
        budget=budget,
        seeds=args.seeds,
        runner=args.runner,
        workers=args.workers,
        config=config,
        progress=not args.quiet,
        checkpoint_every=args.checkpoint_every,
        resume=args.resume,
        ray_address=args.ray_address,
    )
    print(result.table())
    print(f"wrote {', '.join(str(p) for p in result.paths.values())}")


def cmd_imitate_refine(args: argparse.Namespace) -> int:
    _imitate_refine(args, _out(args, "imitate-refine"), args.budget)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: both pipelines users come for first, at a budget of a few minutes on 2 cores."""
    out = Path(args.out)
    print(f"== imitate then refine: {args.env}, LQR expert, BC, PPO ==")
    _imitate_refine(args, out / "imitate_refine", args.budget)
    print("== model-free against model-based: Pendulum-v1 ==")
    _mf_vs_mb(args, out / "mf_vs_mb")
    return 0


def cmd_alphago(args: argparse.Namespace) -> int:
    from pipelines.alphago import AlphaGoConfig, run_alphago_seeds

    out = _out(args, "alphago")
    config = AlphaGoConfig.quick() if args.quick else AlphaGoConfig()
    rows = run_alphago_seeds(
        out,
        config,
        seeds=args.seeds,
        runner=args.runner,
        workers=args.workers,
        resume=args.resume,
        ray_address=args.ray_address,
        progress=not args.quiet,
    )
    for r in rows:
        print(
            f"seed {r['seed']}: {r['player']} vs {r['opponent']}: {r['win_rate']:.3f} +- "
            f"{r['win_rate_se']:.3f} ({r['games']} games)"
        )
    print(f"wrote {out / 'win_rates.csv'}; each seed's curves, networks and plot in {out}/seed<k>/")
    return 0


def _mf_vs_mb_options(
    p: argparse.ArgumentParser, *, mb_budget: int, mf_budget: int, eval_episodes: int, eval_points: int
) -> None:
    p.add_argument("--mb-budget", type=int, default=mb_budget, help="real steps of each model-based run")
    p.add_argument("--mf-budget", type=int, default=mf_budget, help="steps of each model-free run")
    p.add_argument("--threshold", type=float, default=-300.0, help="the return whose steps are counted")
    p.add_argument("--eval-episodes", type=int, default=eval_episodes)
    p.add_argument("--eval-points", type=int, default=eval_points, help="evaluations over each budget")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mbpg", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    add_core_commands(sub)

    p = sub.add_parser("mf-vs-mb", help="model-free against model-based on Pendulum-v1, one plot")
    _common(p, seeds=(0, 1, 2))
    _mf_vs_mb_options(p, mb_budget=2_000, mf_budget=60_000, eval_episodes=5, eval_points=10)
    p.add_argument("--entries", nargs="+", default=None, help="see pipelines.model_based.ENTRIES")
    add_run_options(p)
    p.set_defaults(fn=cmd_mf_vs_mb)

    p = sub.add_parser("vanilla-natural", help="GPOMDP against NAC on the scalar LQ and two-state MDPs")
    _common(p, seeds=(0, 1, 2))
    p.add_argument("--iterations", type=int, default=30, help="batches of 1,000 steps")
    p.add_argument("--resume", action="store_true", help="skip the jobs finished in --out")
    p.add_argument("--ray-address", default=None, help="with --runner ray: the cluster to connect to")
    p.set_defaults(fn=cmd_vanilla_natural)

    p = sub.add_parser("imitate-refine", help="expert demonstrations, behaviour cloning, then PPO or TD3")
    _common(p, seeds=(0, 1, 2))
    p.add_argument("--env", default="InvertedPendulum-v5", choices=("InvertedPendulum-v5", "Pendulum-v1"))
    # pipelines.imitate_refine.REFINERS, spelled out: importing it here would load torch for --help.
    p.add_argument(
        "--refiner", default="ppo", choices=("ppo", "td3"), help="the RL learner (from scratch too)"
    )
    p.add_argument("--budget", type=int, default=30_720, help="refiner steps per job")
    add_run_options(p)
    p.set_defaults(fn=cmd_imitate_refine)

    p = sub.add_parser("demo", help="the main job: imitate-then-refine and model-free vs model-based")
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    p.add_argument("--runner", choices=RUNNERS, default="process")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--env", default="InvertedPendulum-v5", choices=("InvertedPendulum-v5",))
    p.add_argument("--budget", type=int, default=20_480, help="PPO steps of the imitate-then-refine jobs")
    # PETS's evaluations dominate the demo's time: fewer, shorter ones than mf-vs-mb's.
    _mf_vs_mb_options(p, mb_budget=600, mf_budget=30_000, eval_episodes=2, eval_points=3)
    p.set_defaults(entries=["mpc (known model)", "pets", "ppo"])
    add_run_options(p)
    p.set_defaults(fn=cmd_demo)

    p = sub.add_parser(
        "alphago", help="Connect Four: SL policy, REINFORCE self-play, value net, PUCT against UCT"
    )
    _common(p, seeds=(0,))
    p.add_argument("--quick", action="store_true", help="a few minutes a seed instead of about twenty")
    p.add_argument("--resume", action="store_true", help="skip the seeds finished in --out")
    p.add_argument("--ray-address", default=None, help="with --runner ray: the cluster to connect to")
    p.set_defaults(fn=cmd_alphago)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.fn(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
