"""The core commands, ``mbpg envs`` and ``mbpg compare ...``; the installed ``mbpg`` script
(:mod:`pipelines.cli`) adds the pipelines and the demo beside them."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def key_values(pairs: Sequence[str], flag: str) -> dict[str, Any]:
    """``KEY=VALUE`` pairs as a dict, values as JSON where they parse (numbers, lists, true/false),
    else strings; a pair without ``=`` raises ``ValueError`` naming ``flag``."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"{flag}: expected KEY=VALUE, got {pair!r}")
        try:
            out[key] = json.loads(value)
        except json.JSONDecodeError:
            out[key] = value
    return out


def _env_kwargs(pairs: Sequence[str]) -> dict[str, Any]:
    try:
        return key_values(pairs, "--env-kwarg")
    except ValueError as exc:
        raise SystemExit(str(exc)) from None


def _print_table(rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    cols = list(rows[0])
    cells = [[f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)))
    for row in cells:
        print("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)))


def cmd_envs(args: argparse.Namespace) -> int:
    from mbpg import envs

    for env_id in envs.registered_ids():
        print(f"{env_id:32s} {envs.describe(env_id)}")
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from mbpg import zoo
    from mbpg.experiment import compare

    entries = {name: zoo.get(name) for name in args.entries}
    out = Path(args.out) if args.out else Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-compare"
    comparison = compare(
        entries,
        args.env,
        seeds=args.seeds,
        budget=args.budget,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        env_kwargs=_env_kwargs(args.env_kwarg),
        runner=args.runner,
        workers=args.workers,
        out_dir=out,
        progress=not args.quiet,
        checkpoint_every=args.checkpoint_every,
        resume=args.resume,
        ray_address=args.ray_address,
    )
    _print_table(comparison.summary())
    print(f"wrote {out / 'curves.csv'} and {out / 'curves.png'}")
    return 0


def add_run_options(p: argparse.ArgumentParser) -> None:
    """``--checkpoint-every``, ``--resume`` and ``--ray-address``: runs that lose nothing and scale."""
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=None,
        help="learner iterations between checkpoints (part of the run's definition: see mbpg.compare)",
    )
    p.add_argument("--resume", action="store_true", help="skip finished jobs in --out and resume the others")
    p.add_argument("--ray-address", default=None, help="with --runner ray: the cluster to connect to")


def add_core_commands(sub: argparse._SubParsersAction) -> None:
    """Add ``envs`` and ``compare`` to a subcommand table (the pipelines add theirs beside them)."""
    from mbpg.experiment import RUNNERS

    p = sub.add_parser("envs", help="list the registered mbpg/ environments")
    p.set_defaults(fn=cmd_envs)

    p = sub.add_parser("compare", help="run a comparison and write CSV, JSON and PNG")
    p.add_argument("--env", required=True, help="gymnasium id, e.g. mbpg/LinearQuadratic-v0")
    p.add_argument("--entries", nargs="+", required=True, help="entry names (see mbpg.zoo.ENTRIES)")
    p.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    p.add_argument("--budget", type=int, required=True, help="environment steps per learner")
    p.add_argument("--eval-every", type=int, default=None)
    p.add_argument("--eval-episodes", type=int, default=10)
    p.add_argument("--env-kwarg", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--runner", choices=RUNNERS, default="serial")
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--out", default=None, help="run folder (default runs/<time>-compare)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_run_options(p)
    p.set_defaults(fn=cmd_compare)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="mbpg", description=__doc__)
    add_core_commands(parser.add_subparsers(dest="command", required=True))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.fn(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
