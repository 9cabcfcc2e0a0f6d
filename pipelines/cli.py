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

from mbpg.cli import add_core_commands, add_run_options, key_values
from mbpg.experiment import RUNNERS

#: mbpg.zoo.LOSS_TERM_ENTRIES and MODEL_BASED_ENTRIES, spelled out: importing the zoo here would load
#: torch for --help (tests/test_cli.py checks that they agree).
REFINERS = ("ppo", "a2c", "trpo", "ddpg", "td3")
MODEL_BASED_NAMES = (
    "pets",
    "pets-learned-reward",
    "dyna",
    "dyna-learned-reward",
    "bptt",
    "bptt-learned-reward",
)


def _out(args: argparse.Namespace, name: str) -> Path:
    return Path(args.out) if args.out else Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{name}"


def _common(p: argparse.ArgumentParser, *, seeds: Sequence[int], runner: str = "process") -> None:
    p.add_argument("--out", default=None, help="run folder (default runs/<time>-<pipeline>)")
    p.add_argument("--seeds", nargs="+", type=int, default=list(seeds))
    p.add_argument("--runner", choices=RUNNERS, default=runner)
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _mf_vs_mb(args: argparse.Namespace, out: Path) -> None:
    from pipelines.model_based import format_table, run_model_free_vs_model_based

    result = run_model_free_vs_model_based(
        out,
        env_id=args.env,
        env_kwargs=key_values(args.env_kwarg, "--env-kwarg"),
        entries=args.entries,
        planner_options=key_values(args.planner_option, "--planner-option"),
        mb_budget=args.mb_budget,
        mf_budget=args.mf_budget,
        threshold=args.threshold,
        reference=args.reference,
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
    print(f"threshold {result.threshold:g}")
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


def _imitate_refine(args: argparse.Namespace, out: Path, budget: int | None) -> None:
    from pipelines.imitate_refine import ImitateRefineConfig, run_imitate_refine

    expert_options = key_values(args.expert_option, "--expert-option")
    result = run_imitate_refine(
        out,
        env_id=args.env,
        env_kwargs=key_values(args.env_kwarg, "--env-kwarg"),
        expert=args.expert,
        expert_options=expert_options or None,
        refiner=args.refiner,
        budget=budget,
        seeds=args.seeds,
        runner=args.runner,
        workers=args.workers,
        eval_episodes=args.ir_eval_episodes,
        config=ImitateRefineConfig(demo_episodes=args.demo_episodes),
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
    print(f"== imitate then refine: {args.env}, a weak planner's demonstrations, BC, {args.refiner} ==")
    _imitate_refine(args, out / "imitate_refine", args.budget)
    print(f"== model-free against model-based: {args.env} ==")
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
    p: argparse.ArgumentParser,
    *,
    mb_budget: int | None,
    mf_budget: int | None,
    eval_episodes: int,
    eval_points: int,
) -> None:
    p.add_argument(
        "--mb-budget",
        type=int,
        default=mb_budget,
        help="real steps of each model-based run (default: the task's)",
    )
    p.add_argument(
        "--mf-budget", type=int, default=mf_budget, help="steps of each model-free run (default: the task's)"
    )
    p.add_argument(
        "--threshold",
        type=float,
        default=None,
        help="the return whose real steps are counted (default: the task's, else the reference's final)",
    )
    p.add_argument("--reference", default="ppo", help="the model-free entry the ratios are taken against")
    p.add_argument("--eval-episodes", type=int, default=eval_episodes)
    p.add_argument("--eval-points", type=int, default=eval_points, help="evaluations over each budget")
    p.add_argument(
        "--planner-option", action="append", default=[], metavar="KEY=VALUE", help="a keyword of the planners"
    )


def _env_options(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument(
        "--env", default=default, help=f"any gymnasium id with Box observations (default {default})"
    )
    p.add_argument(
        "--env-kwarg", action="append", default=[], metavar="KEY=VALUE", help="an option of the env"
    )


def _imitate_refine_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--expert",
        default=None,
        help="lqr, mpc, mppi, cem, or PATH.npz of saved Demonstrations (default: the task's)",
    )
    p.add_argument(
        "--expert-option", action="append", default=[], metavar="KEY=VALUE", help="a keyword of the planner"
    )
    # mbpg.zoo.LOSS_TERM_ENTRIES, spelled out: importing it here would load torch for --help.
    p.add_argument(
        "--refiner", default="ppo", choices=REFINERS, help="the RL learner of both arms (from scratch too)"
    )
    p.add_argument(
        "--demo-episodes", type=int, default=None, help="expert episodes per seed (default: the task's)"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mbpg", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True)
    add_core_commands(sub)

    p = sub.add_parser("mf-vs-mb", help="model-free against model-based learning on one plot, any task")
    _common(p, seeds=(0, 1, 2))
    _env_options(p, "Pendulum-v1")
    _mf_vs_mb_options(p, mb_budget=None, mf_budget=None, eval_episodes=5, eval_points=10)
    p.add_argument(
        "--entries",
        nargs="+",
        default=None,
        metavar="NAME",
        help="learners of the zoo and planners (default: the task's planner, pets, dyna, bptt, ppo, td3); "
        "model-based: " + ", ".join(MODEL_BASED_NAMES) + "; planners: lqr, mpc, mppi, cem; "
        "model-free: any other name of `mbpg compare`",
    )
    add_run_options(p)
    p.set_defaults(fn=cmd_mf_vs_mb)

    p = sub.add_parser("vanilla-natural", help="GPOMDP against NAC on the scalar LQ and two-state MDPs")
    _common(p, seeds=(0, 1, 2))
    p.add_argument("--iterations", type=int, default=30, help="batches of 1,000 steps")
    p.add_argument("--resume", action="store_true", help="skip the jobs finished in --out")
    p.add_argument("--ray-address", default=None, help="with --runner ray: the cluster to connect to")
    p.set_defaults(fn=cmd_vanilla_natural)

    p = sub.add_parser("imitate-refine", help="expert demonstrations, behaviour cloning, then RL, any task")
    _common(p, seeds=(0, 1, 2))
    _env_options(p, "InvertedPendulum-v5")
    _imitate_refine_options(p)
    p.add_argument("--budget", type=int, default=None, help="refiner steps per job (default: the task's)")
    p.add_argument("--eval-episodes", dest="ir_eval_episodes", type=int, default=None)
    add_run_options(p)
    p.set_defaults(fn=cmd_imitate_refine)

    p = sub.add_parser("demo", help="the main job: imitate-then-refine and model-free vs model-based")
    p.add_argument("--out", default="runs/demo")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    p.add_argument("--runner", choices=RUNNERS, default="process")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _env_options(p, "Pendulum-v1")
    _imitate_refine_options(p)
    p.add_argument("--budget", type=int, default=None, help="RL steps of the imitate-then-refine jobs")
    p.add_argument(
        "--ir-eval-episodes", type=int, default=None, help="episodes per evaluation of imitate-then-refine"
    )
    # PETS plans at every step of its evaluations too, which dominate the demo's time: few, short ones.
    _mf_vs_mb_options(p, mb_budget=600, mf_budget=40_960, eval_episodes=2, eval_points=2)
    p.set_defaults(entries=["mpc", "pets", "ppo"])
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
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.fn(args)
    except (ValueError, TypeError) as exc:
        # The pipelines check what they are given before any job starts: one line, no traceback.
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        parser.exit(2, f"mbpg: error: {message}\n")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
