"""The ``mbpg`` command line: the core commands of :mod:`mbpg.cli` plus one subcommand per pipeline.

``mbpg demo`` is the README's main job: the imitate-then-refine pipeline and the model-free against
model-based comparison at a small budget, each into its own folder under ``--out``.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from pathlib import Path

from mbpg.cli import (
    Distinct,
    Parser,
    add_core_commands,
    add_env_kwarg,
    add_resume_options,
    add_run_options,
    add_runner_options,
    add_seeds,
    default_out,
    key_value,
    nonneg_int,
    plain,
    positive_int,
    run_command,
    wrote,
)

#: mbpg.zoo.LOSS_TERM_ENTRIES and MODEL_BASED_ENTRIES, spelled out (tests/test_cli.py checks that
#: they agree).
REFINERS = ("ppo", "a2c", "trpo", "ddpg", "td3", "sac")
#: pipelines.model_based.DEFAULT_LEARNERS, likewise.
DEFAULT_LEARNERS = ("pets", "dyna", "bptt", "ppo", "td3")
MODEL_BASED_NAMES = (
    "pets",
    "pets-learned-reward",
    "dyna",
    "dyna-learned-reward",
    "bptt",
    "bptt-learned-reward",
)


def _out(args: argparse.Namespace, name: str) -> Path:
    return Path(args.out) if args.out else default_out(name)


def _common(p: argparse.ArgumentParser, *, seeds: Sequence[int], runner: str = "process") -> None:
    p.add_argument("--out", default=None, help="run folder (default runs/<time>-<pipeline>)")
    add_seeds(p, seeds)
    add_runner_options(p, runner=runner)
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def _mf_vs_mb(args: argparse.Namespace, out: Path) -> None:
    from pipelines.model_based import format_table, run_model_free_vs_model_based

    result = run_model_free_vs_model_based(
        out,
        env_id=args.env,
        env_kwargs=args.env_kwarg,
        entries=args.entries,
        planner_options=args.planner_option,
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
    if result.note:
        print(f"note: {result.note}")
    print(wrote(out, [result.paths[k] for k in ("csv", "summary", "png") if k in result.paths]))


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
    print(wrote(out, result.paths.values()))
    return 0


def _imitate_refine(args: argparse.Namespace, out: Path, budget: int | None) -> None:
    from pipelines.imitate_refine import ImitateRefineConfig, run_imitate_refine

    result = run_imitate_refine(
        out,
        env_id=args.env,
        env_kwargs=args.env_kwarg,
        expert=args.expert,
        expert_options=args.expert_option or None,
        refiner=args.refiner,
        budget=budget,
        seeds=args.seeds,
        runner=args.runner,
        workers=args.workers,
        eval_episodes=args.ir_eval_episodes,
        config=ImitateRefineConfig(
            demo_episodes=args.demo_episodes,
            imitation=args.imitation,
            imitation_steps=args.imitation_steps,
            demo_updates=args.demo_updates,
        ),
        progress=not args.quiet,
        checkpoint_every=args.checkpoint_every,
        resume=args.resume,
        ray_address=args.ray_address,
    )
    print(result.table())
    print(wrote(out, result.paths.values()))


def cmd_imitate_refine(args: argparse.Namespace) -> int:
    _imitate_refine(args, _out(args, "imitate-refine"), args.budget)
    return 0


def cmd_demo(args: argparse.Namespace) -> int:
    """The main job: both pipelines users come for first, at a budget of a few minutes on 2 cores."""
    from mbpg.experiment import shared_workers

    out = Path(args.out)
    with shared_workers():  # one pool of workers for both pipelines: their imports paid once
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
    print(f"{wrote(out, [out / 'win_rates.csv'])} (each seed's curves, networks and plot in seed<k>/)")
    return 0


def finite_float(text: str) -> float:
    """A finite number (``nan`` and ``inf`` would make every comparison with it false)."""
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def _mf_vs_mb_options(
    p: argparse.ArgumentParser,
    *,
    mb_budget: int | None,
    mf_budget: int | None,
    eval_episodes: int,
    eval_points: int,
) -> None:
    shown = {None: "the task's"}
    p.add_argument(
        "--mb-budget",
        type=positive_int,
        default=mb_budget,
        help=f"real steps of each model-based run (default: {shown.get(mb_budget, mb_budget)})",
    )
    p.add_argument(
        "--mf-budget",
        type=positive_int,
        default=mf_budget,
        help=f"steps of each model-free run (default: {shown.get(mf_budget, mf_budget)})",
    )
    p.add_argument(
        "--threshold",
        type=finite_float,
        default=None,
        help="the return whose real steps are counted (default: the task's, else the reference's final)",
    )
    p.add_argument("--reference", default="ppo", help="the model-free entry the ratios are taken against")
    p.add_argument(
        "--eval-episodes",
        type=positive_int,
        default=eval_episodes,
        help=f"deterministic episodes per evaluation (default {eval_episodes})",
    )
    p.add_argument(
        "--eval-points",
        type=positive_int,
        default=eval_points,
        help=f"evaluations over each budget (default {eval_points})",
    )
    p.add_argument(
        "--planner-option",
        action="append",
        type=key_value,
        default=[],
        metavar="KEY=VALUE",
        help="a keyword of the planners (repeat for more)",
    )


def _mf_vs_mb_entries(p: argparse.ArgumentParser, default: Sequence[str] | None) -> None:
    from mbpg import zoo
    from pipelines.experts import EXPERT_NAMES

    names = list(zoo.ENTRIES) + [n for n in EXPERT_NAMES if n not in zoo.ENTRIES]
    model_free = [n for n in names if n not in MODEL_BASED_NAMES and n not in EXPERT_NAMES]
    shown = "the task's planner, " + ", ".join(DEFAULT_LEARNERS) if default is None else " ".join(default)
    p.add_argument(
        "--entries",
        nargs="+",
        default=None if default is None else list(default),
        choices=names,
        action=Distinct,
        metavar="NAME",
        help=f"learners of the zoo and planners, each once (default {shown}); model-based: "
        + ", ".join(MODEL_BASED_NAMES)
        + "; planners: "
        + ", ".join(EXPERT_NAMES)
        + "; model-free: "
        + ", ".join(model_free),
    )


def _env_options(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument(
        "--env", default=default, help=f"any gymnasium id with Box observations (default {default})"
    )
    add_env_kwarg(p)


def _imitate_refine_options(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--expert",
        default=None,
        help="lqr, mpc, mppi, cem, or PATH.npz of saved demonstrations (default: the task's)",
    )
    p.add_argument(
        "--expert-option",
        action="append",
        type=key_value,
        default=[],
        metavar="KEY=VALUE",
        help="a keyword of the planner (repeat for more)",
    )
    p.add_argument(
        "--refiner",
        default="ppo",
        choices=REFINERS,
        help="the RL learner of both arms (from scratch too): " + ", ".join(REFINERS) + " (default ppo)",
    )
    p.add_argument(
        "--demo-episodes",
        type=positive_int,
        default=None,
        help="expert episodes per seed (default: the task's)",
    )
    p.add_argument(
        "--imitation",
        default="bc",
        choices=("bc", "gail", "airl"),
        help="the imitation step: behaviour cloning, GAIL or AIRL (these two: on-policy refiners only; "
        "default bc)",
    )
    p.add_argument(
        "--imitation-steps",
        type=positive_int,
        default=20_000,
        help="environment steps of the GAIL or AIRL step (default 20000)",
    )
    p.add_argument(
        "--demo-updates",
        type=nonneg_int,
        default=0,
        help="off-policy refiners: updates on the demonstrations alone before the first step, the "
        "actor held (DQfD's pre-training; default 0)",
    )


def _sub(sub: argparse._SubParsersAction, name: str, help_: str) -> argparse.ArgumentParser:
    return sub.add_parser(name, help=help_, description=help_)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="mbpg", description=plain(__doc__))
    sub = parser.add_subparsers(dest="command", required=True)
    add_core_commands(sub)

    p = _sub(sub, "mf-vs-mb", "model-free against model-based learning on one plot, any task")
    _common(p, seeds=(0, 1, 2))
    _env_options(p, "Pendulum-v1")
    _mf_vs_mb_options(p, mb_budget=None, mf_budget=None, eval_episodes=5, eval_points=10)
    _mf_vs_mb_entries(p, None)
    add_run_options(p)
    p.set_defaults(fn=cmd_mf_vs_mb)

    p = _sub(sub, "vanilla-natural", "GPOMDP against NAC on the scalar LQ and two-state MDPs")
    _common(p, seeds=(0, 1, 2))
    p.add_argument("--iterations", type=positive_int, default=30, help="batches of 1,000 steps (default 30)")
    add_resume_options(p)
    p.set_defaults(fn=cmd_vanilla_natural)

    p = _sub(sub, "imitate-refine", "expert demonstrations, behaviour cloning, then RL, any task")
    _common(p, seeds=(0, 1, 2))
    _env_options(p, "InvertedPendulum-v5")
    _imitate_refine_options(p)
    p.add_argument(
        "--budget", type=positive_int, default=None, help="refiner steps per job (default: the task's)"
    )
    p.add_argument(
        "--eval-episodes",
        dest="ir_eval_episodes",
        type=positive_int,
        default=None,
        help="episodes per evaluation (default: the task's)",
    )
    add_run_options(p)
    p.set_defaults(fn=cmd_imitate_refine)

    p = _sub(sub, "demo", "the main job: imitate-then-refine and model-free vs model-based")
    p.add_argument(
        "--out", default="runs/demo", help="run folder, one subfolder per pipeline (default runs/demo)"
    )
    add_seeds(p, (0, 1))
    add_runner_options(p, runner="process")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    _env_options(p, "Pendulum-v1")
    _imitate_refine_options(p)
    p.add_argument(
        "--budget", type=positive_int, default=None, help="RL steps of the imitate-then-refine jobs"
    )
    p.add_argument(
        "--ir-eval-episodes",
        type=positive_int,
        default=None,
        help="episodes per evaluation of imitate-then-refine",
    )
    # PETS plans at every step of its evaluations too, which dominate the demo's time: few, short ones.
    _mf_vs_mb_options(p, mb_budget=600, mf_budget=40_960, eval_episodes=2, eval_points=2)
    _mf_vs_mb_entries(p, ("mpc", "pets", "ppo"))
    add_run_options(p)
    p.set_defaults(fn=cmd_demo)

    p = _sub(sub, "alphago", "Connect Four: SL policy, REINFORCE self-play, value net, PUCT against UCT")
    _common(p, seeds=(0,))
    p.add_argument("--quick", action="store_true", help="a few minutes a seed instead of about twenty")
    add_resume_options(p)
    p.set_defaults(fn=cmd_alphago)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; a mistake is one line, ``mbpg: error: ...`` (:func:`mbpg.cli.run_command`)."""
    return run_command(build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
