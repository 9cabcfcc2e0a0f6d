"""The core commands, ``mbpg envs`` and ``mbpg compare ...``; the installed ``mbpg`` script
(:mod:`pipelines.cli`) adds the pipelines and the demo beside them.

Every mistake on the command line is refused before any job starts, in one line
(``mbpg: error: ...``, exit status 2): the options' types (:func:`positive_int`, :func:`seed`,
:class:`Distinct`, :func:`key_value`) are checked by argparse, which names the option, and the checks
across options (:func:`check_args`: the runner, the env and its options, the out folder) run right
after parsing. Inside :func:`run_command` a ``ValueError`` or ``TypeError`` raised by a command
before its first job starts (a pipeline refusing what it was given) is shown the same way; once
jobs have started, any exception is shown as it is, traceback and all.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.util
import json
import os
import re
import sys
import tempfile
import textwrap
import time
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any, NoReturn

#: mbpg.experiment.RUNNERS, spelled out (tests/test_cli.py checks that they agree).
RUNNERS = ("serial", "process", "ray")


# --- plain text for --help ---------------------------------------------------------------------------


def plain(text: str | None) -> str:
    """``text`` (a docstring) without its reStructuredText markup, for ``--help``: an inline literal
    or a role (`` :class:`x` ``) reads as its text, ``x``, and a role's target ``~a.b`` as ``b``."""
    if not text:
        return ""
    text = re.sub(r":[a-z:]+:`~([^`]*)`", lambda m: m.group(1).rsplit(".", 1)[-1], text)
    text = re.sub(r":[a-z:]+:`([^`]*)`", r"\1", text)
    text = re.sub(r"``([^`]+)``", r"\1", text)
    text = re.sub(r"`([^`]+)`_?", r"\1", text)
    return text


class PlainFormatter(argparse.HelpFormatter):
    """argparse's help, with lines broken at spaces only (not inside dyna-learned-reward)."""

    def _split_lines(self, text: str, width: int) -> list[str]:
        return textwrap.wrap(" ".join(text.split()), width, break_on_hyphens=False)

    def _fill_text(self, text: str, width: int, indent: str) -> str:
        return textwrap.fill(
            " ".join(text.split()),
            width,
            initial_indent=indent,
            subsequent_indent=indent,
            break_on_hyphens=False,
        )


class Parser(argparse.ArgumentParser):
    """An ``ArgumentParser`` whose every refusal is one line, ``mbpg: error: ...``, exit status 2
    (argparse's own prints the usage first; ``mbpg <command> --help`` shows it), and whose help
    is :class:`PlainFormatter`'s."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", PlainFormatter)
        super().__init__(*args, **kwargs)

    def error(self, message: str) -> NoReturn:
        message = " ".join(str(message).split())
        self.exit(2, f"mbpg: error: {message}\n")


# --- option types: argparse names the option in its refusal --------------------------------------------


def _int(text: str, what: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None


def positive_int(text: str) -> int:
    """An integer >= 1 (a budget, a number of workers, episodes, iterations)."""
    value = _int(text, "a positive integer")
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer, got {text!r}")
    return value


def nonneg_int(text: str) -> int:
    """An integer >= 0."""
    value = _int(text, "an integer >= 0")
    if value < 0:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}")
    return value


def seed(text: str) -> int:
    """A seed: an integer in [0, 2**32 - 1] (numpy's and the learners' range)."""
    value = _int(text, "a seed, an integer >= 0")
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"expected a seed, an integer in [0, 2**32 - 1], got {text!r}")
    return value


def key_value(text: str) -> tuple[str, Any]:
    """``KEY=VALUE`` as ``(key, value)``, the value as JSON where it parses (numbers, lists,
    true/false), else the string."""
    key, sep, value = text.partition("=")
    if not sep or not key:
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        return key, json.loads(value)
    except json.JSONDecodeError:
        return key, value


class Distinct(argparse.Action):
    """``nargs="+"`` values, each at most once (``--seeds 0 0`` would run one job twice, or once)."""

    def __call__(
        self, parser: argparse.ArgumentParser, namespace: Any, values: Any, option: Any = None
    ) -> None:
        values = list(values)
        repeated = sorted({v for v in values if values.count(v) > 1}, key=values.index)
        if repeated:
            shown = ", ".join(str(v) for v in repeated)
            raise argparse.ArgumentError(self, f"expected each value once, got {shown} more than once")
        setattr(namespace, self.dest, values)


def key_values(pairs: Sequence[str | tuple[str, Any]], flag: str) -> dict[str, Any]:
    """``KEY=VALUE`` pairs (or :func:`key_value`'s tuples) as a dict; a pair without ``=`` or a key
    given twice raises ``ValueError`` naming ``flag``."""
    out: dict[str, Any] = {}
    for pair in pairs:
        if isinstance(pair, str):
            try:
                pair = key_value(pair)
            except argparse.ArgumentTypeError as exc:
                raise ValueError(f"{flag}: {exc}") from None
        key, value = pair
        if key in out:
            raise ValueError(f"{flag}: {key} given twice ({out[key]!r} and {value!r})")
        out[key] = value
    return out


# --- checks across options, right after parse_args ----------------------------------------------------


def check_out_dir(path: str | Path, flag: str = "--out") -> None:
    """Refuse (``ValueError`` naming ``flag``) an out folder that is a file or cannot be written: the
    folder is created, a temporary file made and removed in it, and the folders made for the check
    are removed again (a later mistake leaves nothing behind)."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag}: {path} exists and is not a folder")
    made = [p for p in (path, *path.parents) if not p.exists()]
    try:
        path.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".mbpg-write-check-", dir=path)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ValueError(f"{flag}: cannot write in {path}: {reason}") from None
    finally:
        for p in made:  # deepest first
            with contextlib.suppress(OSError):
                p.rmdir()


def ray_installed() -> bool:
    """Whether Ray can be imported (looked up, not imported: importing Ray takes seconds)."""
    return importlib.util.find_spec("ray") is not None


def check_env(env_id: str, env_kwargs: dict[str, Any]) -> None:
    """Make ``env_id`` with ``env_kwargs`` once and close it; an unknown id or option raises
    ``ValueError`` naming ``--env`` or ``--env-kwarg``."""
    import gymnasium as gym

    import mbpg  # noqa: F401  (registers the mbpg/ ids)

    try:
        gym.spec(env_id)
    except gym.error.Error as exc:
        raise ValueError(f"--env: cannot make {env_id!r}: {exc}") from None
    try:
        env = gym.make(env_id, **env_kwargs)
    except (gym.error.Error, TypeError, ValueError, KeyError, ImportError) as exc:
        shown = " ".join(f"{k}={v!r}" for k, v in env_kwargs.items())
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise ValueError(f"--env-kwarg: {env_id} refuses {shown}: {first}") from None
    env.close()


#: The options given as KEY=VALUE pairs, and the attribute their dict goes to.
KEY_VALUE_OPTIONS = {
    "env_kwarg": "--env-kwarg",
    "planner_option": "--planner-option",
    "expert_option": "--expert-option",
}


def check_args(parser: argparse.ArgumentParser, args: argparse.Namespace) -> None:
    """The checks across options, before any job starts; a mistake is ``parser.error``, one line."""
    try:
        _check_args(args)
    except ValueError as exc:
        parser.error(str(exc))


def _check_args(args: argparse.Namespace) -> None:
    for dest, flag in KEY_VALUE_OPTIONS.items():
        if hasattr(args, dest):
            setattr(args, dest, key_values(getattr(args, dest), flag))
    runner = getattr(args, "runner", None)
    if getattr(args, "ray_address", None) is not None and runner != "ray":
        raise ValueError(f"--ray-address: only used with --runner ray, got --runner {runner}")
    if runner == "ray" and not ray_installed():
        raise ValueError("--runner ray: Ray is not installed; pip install 'mbpg[ray]' (ray>=2.9)")
    if getattr(args, "resume", False) and getattr(args, "out", "") is None:
        raise ValueError("--resume: needs --out, the run folder to resume")
    if getattr(args, "env", None) is not None and getattr(args, "check_env", True):
        check_env(args.env, getattr(args, "env_kwarg", {}))
    if hasattr(args, "out"):
        check_out_dir(args.out if args.out is not None else default_out(args.command))


@contextlib.contextmanager
def _jobs_started() -> Iterator[list[bool]]:
    """A flag set once :func:`mbpg.experiment.run_jobs` is entered (every command's jobs go
    through it): from then on a ``ValueError`` is not the input's but the job's, shown as it is."""
    from mbpg import experiment

    started: list[bool] = []
    original = experiment.run_jobs

    def run_jobs(*args: Any, **kwargs: Any) -> Any:
        started.append(True)
        return original(*args, **kwargs)

    experiment.run_jobs = run_jobs
    try:
        yield started
    finally:
        experiment.run_jobs = original


def run_command(parser: argparse.ArgumentParser, argv: Sequence[str] | None = None) -> int:
    """Parse ``argv``, check it (:func:`check_args`) and run the command: an input mistake found
    before the first job starts is one line on stderr and exit status 2; anything raised after is
    raised as it is."""
    args = parser.parse_args(argv)
    check_args(parser, args)
    with _jobs_started() as started:
        try:
            return args.fn(args)
        except (ValueError, TypeError) as exc:
            if started:
                raise
            # The pipelines check what they are given before any job starts: one line, no traceback.
            parser.error(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)


# --- what was written -----------------------------------------------------------------------------------


def wrote(out: str | Path, paths: Iterable[str | Path] = ()) -> str:
    """``wrote A, B and C; folder D/ (x, y/)``: ``paths`` in their order, then every other file at
    the top of ``out``, then its folders with what they hold (a count where more than
    :data:`LISTED`), so that nothing written is left unnamed."""
    out = Path(out)
    named = [Path(p) for p in paths if Path(p).is_file()]
    entries = sorted(out.iterdir()) if out.is_dir() else []
    # run.lock only holds the folder's lock while a run writes it: not a result.
    others = [p for p in entries if p.is_file() and p not in named and p.name != "run.lock"]
    files = named + [p for p in others if not p.name.startswith(".")]
    folders = [p for p in entries if p.is_dir() and p not in named]

    def _and(items: list[str]) -> str:
        return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]

    def _held(folder: Path) -> str:
        inside = sorted(f"{p.name}/" if p.is_dir() else p.name for p in folder.iterdir())
        if not inside:
            return "empty"
        return ", ".join(inside) if len(inside) <= LISTED else f"{len(inside)} files"

    line = "wrote " + (_and([str(p) for p in files]) if files else f"nothing at the top of {out}")
    if folders:
        line += "; folder" + ("s " if len(folders) > 1 else " ")
        line += _and([f"{p}/ ({_held(p)})" for p in folders])
    return line


#: The most names :func:`wrote` lists of a folder's content.
LISTED = 6


# --- the commands ----------------------------------------------------------------------------------------


def _print_table(rows: list[dict[str, Any]]) -> None:
    if not rows:
        return
    cols = list(rows[0])
    cells = [[f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)))
    for row in cells:
        print("  ".join(v.ljust(w) for v, w in zip(row, widths, strict=True)))


def default_out(name: str) -> Path:
    """``runs/<time>-<name>``, the out folder of a command given no ``--out``."""
    return Path("runs") / f"{time.strftime('%Y%m%d-%H%M%S')}-{name}"


def cmd_envs(args: argparse.Namespace) -> int:
    from mbpg import envs

    for env_id in envs.registered_ids():
        print(f"{env_id:32s} {envs.describe(env_id)}")
    return 0


def check_entries(entries: dict[str, Any], env_id: str, env_kwargs: dict[str, Any], seed: int) -> None:
    """Build every entry once on the env, so that one which cannot run there (lqr on Pendulum-v1)
    is refused before any job starts, with ``ValueError`` naming ``--entries``."""
    import gymnasium as gym

    env = gym.make(env_id, **env_kwargs)
    try:
        for name, factory in entries.items():
            try:
                factory(env, seed)
            except (ValueError, TypeError) as exc:
                first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
                raise ValueError(f"--entries: {name} cannot run on {env_id}: {first}") from None
    finally:
        env.close()


def cmd_compare(args: argparse.Namespace) -> int:
    from mbpg import zoo
    from mbpg.experiment import compare

    entries = {name: zoo.get(name) for name in args.entries}
    check_entries(entries, args.env, args.env_kwarg, args.seeds[0])
    out = Path(args.out) if args.out else default_out("compare")
    comparison = compare(
        entries,
        args.env,
        seeds=args.seeds,
        budget=args.budget,
        eval_every=args.eval_every,
        eval_episodes=args.eval_episodes,
        env_kwargs=args.env_kwarg,
        runner=args.runner,
        workers=args.workers,
        out_dir=out,
        progress=not args.quiet,
        checkpoint_every=args.checkpoint_every,
        resume=args.resume,
        ray_address=args.ray_address,
    )
    _print_table(comparison.summary())
    print(wrote(out, [out / "curves.csv", out / "summary.json", out / "curves.png"]))
    return 0


# --- the options shared with the pipelines ----------------------------------------------------------------


def add_seeds(p: argparse.ArgumentParser, default: Sequence[int]) -> None:
    """``--seeds``: distinct seeds, one job per entry and seed."""
    p.add_argument(
        "--seeds",
        nargs="+",
        type=seed,
        action=Distinct,
        default=list(default),
        metavar="SEED",
        help=f"distinct integers >= 0, one job each (default {' '.join(map(str, default))})",
    )


def add_runner_options(p: argparse.ArgumentParser, *, runner: str) -> None:
    """``--runner`` and ``--workers``."""
    p.add_argument("--runner", choices=RUNNERS, default=runner, help=f"where the jobs run (default {runner})")
    p.add_argument(
        "--workers",
        type=positive_int,
        default=None,
        help="jobs at a time (default: one per job, at most the CPU count)",
    )


def add_env_kwarg(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--env-kwarg",
        action="append",
        type=key_value,
        default=[],
        metavar="KEY=VALUE",
        help="an option of the env, VALUE as JSON where it parses (repeat for more)",
    )


def add_resume_options(p: argparse.ArgumentParser) -> None:
    """``--resume`` and ``--ray-address``."""
    p.add_argument(
        "--resume", action="store_true", help="skip the jobs finished in --out and resume the others"
    )
    p.add_argument("--ray-address", default=None, help="with --runner ray: the cluster to connect to")


def add_run_options(p: argparse.ArgumentParser) -> None:
    """``--checkpoint-every``, ``--resume`` and ``--ray-address``: runs that lose nothing and scale."""
    p.add_argument(
        "--checkpoint-every",
        type=positive_int,
        default=None,
        help="learner iterations between checkpoints (part of the run's definition: see mbpg.compare)",
    )
    add_resume_options(p)


def add_core_commands(sub: argparse._SubParsersAction) -> None:
    """Add ``envs`` and ``compare`` to a subcommand table (the pipelines add theirs beside them)."""
    from mbpg import zoo

    help_ = "list the registered mbpg/ environments"
    p = sub.add_parser("envs", help=help_, description=help_)
    p.set_defaults(fn=cmd_envs)

    names = sorted(zoo.ENTRIES)
    help_ = "run a comparison and write CSV, JSON and PNG"
    p = sub.add_parser("compare", help=help_, description=help_)
    p.add_argument("--env", required=True, help="gymnasium id, e.g. mbpg/LinearQuadratic-v0 (see mbpg envs)")
    p.add_argument(
        "--entries",
        nargs="+",
        required=True,
        choices=names,
        action=Distinct,
        metavar="NAME",
        help="entries of the zoo, each once: " + ", ".join(names),
    )
    add_seeds(p, (0, 1, 2))
    p.add_argument("--budget", type=positive_int, required=True, help="environment steps per learner")
    p.add_argument(
        "--eval-every", type=positive_int, default=None, help="steps between evaluations (default a tenth)"
    )
    p.add_argument("--eval-episodes", type=positive_int, default=10, help="episodes per evaluation")
    add_env_kwarg(p)
    add_runner_options(p, runner="serial")
    p.add_argument("--out", default=None, help="run folder (default runs/<time>-compare)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_run_options(p)
    p.set_defaults(fn=cmd_compare)


def build_parser() -> argparse.ArgumentParser:
    parser = Parser(prog="mbpg", description=plain(__doc__).split("\n\n")[0])
    add_core_commands(parser.add_subparsers(dest="command", required=True))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    return run_command(build_parser(), argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
