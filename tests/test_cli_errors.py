"""Every mistake on the command line, on every subcommand, is one line (``mbpg: error: ...``, exit
status 2), found before any job starts and before the out folder is made; an error inside a running
job is shown as it is. The probes below were run with the real ``mbpg`` script first (each printed a
traceback, or ran, before); the messages asserted are what they print now."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mbpg import cli
from pipelines.cli import main

ROOT = Path(__file__).resolve().parents[1]
LQ = ["--env", "mbpg/LinearQuadratic-v0", "--entries", "lqr", "--budget", "10"]
#: Arguments each subcommand is given before the mistake (the mistake's own options come last and win).
BASE = {
    "compare": LQ,
    "imitate-refine": [],
    "mf-vs-mb": [],
    "demo": [],
    "alphago": [],
    "vanilla-natural": [],
}
RAY = "--runner ray: Ray is not installed; pip install 'mbpg[ray]' (ray>=2.9)"
#: Mistakes every subcommand refuses the same way.
COMMON = [
    (["--seeds", "0", "0"], "argument --seeds: expected each value once, got 0 more than once"),
    (["--seeds", "-1"], "argument --seeds: expected a seed, an integer in [0, 2**32 - 1], got '-1'"),
    (["--seeds", "x"], "argument --seeds: expected a seed, an integer >= 0, got 'x'"),
    (["--workers", "0"], "argument --workers: expected a positive integer, got '0'"),
    (["--workers", "-2"], "argument --workers: expected a positive integer, got '-2'"),
    (["--ray-address", "auto"], "--ray-address: only used with --runner ray, got --runner serial"),
    (["--runner", "nosuch"], "argument --runner: invalid choice: 'nosuch'"),
    (["--bogus"], "unrecognized arguments: --bogus"),
]
#: Mistakes of the options one subcommand has.
SPECIFIC = {
    "compare": [
        (["--entries", "nosuch"], "argument --entries: invalid choice: 'nosuch' (choose from 'a2c', "),
        (["--entries", "lqr", "lqr"], "argument --entries: expected each value once, got lqr more than once"),
        (["--env", "NoSuch-v0"], "--env: cannot make 'NoSuch-v0': Environment `NoSuch` doesn't exist."),
        (
            ["--env-kwarg", "preset=nosuch"],
            "--env-kwarg: mbpg/LinearQuadratic-v0 refuses preset='nosuch': preset: expected one of "
            "['scalar', 'cartpole'] or None, got 'nosuch'",
        ),
        (
            ["--env-kwarg", "bogus=1"],
            "--env-kwarg: mbpg/LinearQuadratic-v0 refuses bogus=1: LinearQuadraticEnv.__init__() got an "
            "unexpected keyword argument 'bogus'",
        ),
        (["--env-kwarg", "preset"], "argument --env-kwarg: expected KEY=VALUE, got 'preset'"),
        (
            ["--env", "Pendulum-v1", "--entries", "lqr"],
            "--entries: lqr cannot run on Pendulum-v1: lqr_optimal: needs a linear-quadratic environment",
        ),
        (["--resume"], "--resume: needs --out, the run folder to resume"),
        (["--budget", "-3"], "argument --budget: expected a positive integer, got '-3'"),
        (["--budget", "0"], "argument --budget: expected a positive integer, got '0'"),
        (["--budget", "1.5"], "argument --budget: expected a positive integer, got '1.5'"),
        (["--eval-every", "0"], "argument --eval-every: expected a positive integer, got '0'"),
        (["--eval-episodes", "0"], "argument --eval-episodes: expected a positive integer, got '0'"),
        (["--checkpoint-every", "0"], "argument --checkpoint-every: expected a positive integer, got '0'"),
    ],
    "imitate-refine": [
        (["--env", "NoSuch-v0"], "--env: cannot make 'NoSuch-v0'"),
        (["--env-kwarg", "bogus=1"], "--env-kwarg: InvertedPendulum-v5 refuses bogus=1: "),
        (["--budget", "-3"], "argument --budget: expected a positive integer, got '-3'"),
        (["--budget", "0"], "argument --budget: expected a positive integer, got '0'"),
        (["--demo-episodes", "0"], "argument --demo-episodes: expected a positive integer, got '0'"),
        (["--demo-updates", "-1"], "argument --demo-updates: expected an integer >= 0, got '-1'"),
        (["--demo-updates", "100"], "ImitateRefineConfig.demo_updates: updates on the demonstrations"),
        (["--eval-episodes", "0"], "argument --eval-episodes: expected a positive integer, got '0'"),
        (["--refiner", "nosuch"], "argument --refiner: invalid choice: 'nosuch'"),
        (["--expert", "nosuch"], "expert: expected one of ('lqr', 'mpc', 'mppi', 'cem'), a path to a .npz"),
        (["--expert-option", "h"], "argument --expert-option: expected KEY=VALUE, got 'h'"),
        (["--checkpoint-every", "0"], "argument --checkpoint-every: expected a positive integer, got '0'"),
        (["--resume"], "--resume: needs --out, the run folder to resume"),
    ],
    "mf-vs-mb": [
        (["--entries", "nosuch"], "argument --entries: invalid choice: 'nosuch' (choose from 'random', "),
        (["--entries", "ppo", "ppo"], "argument --entries: expected each value once, got ppo more than once"),
        (["--env", "NoSuch-v0"], "--env: cannot make 'NoSuch-v0'"),
        (["--env-kwarg", "bogus=1"], "--env-kwarg: Pendulum-v1 refuses bogus=1: "),
        (["--env-kwarg", "g=1", "--env-kwarg", "g=2"], "--env-kwarg: g given twice (1 and 2)"),
        (["--mb-budget", "0"], "argument --mb-budget: expected a positive integer, got '0'"),
        (["--mf-budget", "-3"], "argument --mf-budget: expected a positive integer, got '-3'"),
        (["--eval-points", "0"], "argument --eval-points: expected a positive integer, got '0'"),
        (["--eval-episodes", "0"], "argument --eval-episodes: expected a positive integer, got '0'"),
        (["--threshold", "nan"], "argument --threshold: expected a finite number, got 'nan'"),
        (["--planner-option", "h"], "argument --planner-option: expected KEY=VALUE, got 'h'"),
        (["--reference", "nosuch"], "reference: expected a model-free entry among ['mpc', 'pets', "),
        (["--resume"], "--resume: needs --out, the run folder to resume"),
        (["--checkpoint-every", "0"], "argument --checkpoint-every: expected a positive integer, got '0'"),
    ],
    "demo": [
        (["--entries", "nosuch"], "argument --entries: invalid choice: 'nosuch'"),
        (["--env", "NoSuch-v0"], "--env: cannot make 'NoSuch-v0'"),
        (["--env-kwarg", "bogus=1"], "--env-kwarg: Pendulum-v1 refuses bogus=1: "),
        (["--budget", "-3"], "argument --budget: expected a positive integer, got '-3'"),
        (["--mb-budget", "0"], "argument --mb-budget: expected a positive integer, got '0'"),
        (["--demo-episodes", "0"], "argument --demo-episodes: expected a positive integer, got '0'"),
        (["--ir-eval-episodes", "0"], "argument --ir-eval-episodes: expected a positive integer, got '0'"),
        (["--checkpoint-every", "0"], "argument --checkpoint-every: expected a positive integer, got '0'"),
    ],
    "alphago": [
        (["--checkpoint-every", "1"], "unrecognized arguments: --checkpoint-every 1"),
        (["--resume"], "--resume: needs --out, the run folder to resume"),
    ],
    "vanilla-natural": [
        (["--iterations", "0"], "argument --iterations: expected a positive integer, got '0'"),
        (["--iterations", "x"], "argument --iterations: expected a positive integer, got 'x'"),
        (["--resume"], "--resume: needs --out, the run folder to resume"),
    ],
}
PROBES = [
    pytest.param(command, mistake, message, id=f"{command} {' '.join(mistake)}")
    for command in BASE
    for mistake, message in SPECIFIC[command] + COMMON
]


def refused(capsys, argv, out=None):
    """Run ``mbpg argv``; assert one line ``mbpg: error: ...``, exit status 2, and that ``out`` was
    not made; return the line."""
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    captured = capsys.readouterr()
    err = captured.err
    assert err.startswith("mbpg: error: ") and err.endswith("\n") and err.count("\n") == 1, err
    assert "Traceback" not in err + captured.out
    if out is not None:
        assert not Path(out).exists()
    return err.strip()


@pytest.mark.parametrize("command, mistake, message", PROBES)
def test_every_mistake_is_one_line_before_any_job(tmp_path, capsys, command, mistake, message):
    out = tmp_path / "out"
    argv = [command, *BASE[command], "--runner", "serial", "--quiet", *mistake]
    if "--resume" not in mistake:  # --resume without --out is itself the mistake there
        argv += ["--out", str(out)]
    line = refused(capsys, argv, out)
    assert message in line, line


@pytest.mark.parametrize("command", list(BASE))
def test_runner_ray_without_ray_is_refused(tmp_path, capsys, monkeypatch, command):
    monkeypatch.setattr(cli, "ray_installed", lambda: False)
    out = tmp_path / "out"
    line = refused(capsys, [command, *BASE[command], "--runner", "ray", "--out", str(out)], out)
    assert line == f"mbpg: error: {RAY}"


@pytest.mark.skipif(cli.ray_installed(), reason="Ray is installed here")
def test_ray_is_looked_up_not_imported(tmp_path, capsys):
    refused(capsys, ["compare", *LQ, "--runner", "ray", "--out", str(tmp_path / "out")])
    assert "ray" not in sys.modules


def _read_only_folder(tmp_path: Path) -> Path:
    """A folder nobody here may write in: a mode 555 one, or /sys where the tests run as root."""
    folder = tmp_path / "read-only"
    folder.mkdir()
    folder.chmod(0o555)
    for candidate in (folder, Path("/sys")):
        try:
            (candidate / ".probe").mkdir()
        except OSError:
            return candidate
        (candidate / ".probe").rmdir()
    pytest.skip("no read-only folder here")


@pytest.mark.parametrize("command", list(BASE))
def test_out_folders_that_cannot_be_written_are_refused(tmp_path, capsys, command):
    base = [command, *BASE[command], "--runner", "serial", "--quiet"]
    a_file = tmp_path / "a-file"
    a_file.write_text("not a folder\n")
    line = refused(capsys, [*base, "--out", str(a_file)])
    assert line == f"mbpg: error: --out: {a_file} exists and is not a folder"
    line = refused(capsys, [*base, "--out", str(a_file / "run")])
    assert line == f"mbpg: error: --out: cannot write in {a_file / 'run'}: Not a directory"
    read_only = _read_only_folder(tmp_path)
    try:
        line = refused(capsys, [*base, "--out", str(read_only)])
        assert line.startswith(f"mbpg: error: --out: cannot write in {read_only}: "), line
        line = refused(capsys, [*base, "--out", str(read_only / "run")], read_only / "run")
        assert line.startswith(f"mbpg: error: --out: cannot write in {read_only / 'run'}: "), line
    finally:
        if read_only.is_relative_to(tmp_path):
            read_only.chmod(0o755)


def test_the_write_check_leaves_no_folder_behind(tmp_path):
    out = tmp_path / "a" / "b" / "run"
    cli.check_out_dir(out)
    assert list(tmp_path.iterdir()) == []
    (tmp_path / "kept").mkdir()
    cli.check_out_dir(tmp_path / "kept")
    assert list((tmp_path / "kept").iterdir()) == []


@pytest.mark.parametrize(
    "module, argv, message",
    [
        (
            "pipelines.cli",
            ["compare", *LQ, "--env-kwarg", "preset=nosuch"],
            "mbpg: error: --env-kwarg: mbpg/LinearQuadratic-v0 refuses preset='nosuch'",
        ),
        ("mbpg.cli", ["compare", *LQ, "--seeds", "-1"], "mbpg: error: argument --seeds: expected a seed"),
    ],
)
def test_the_real_scripts_print_one_line(tmp_path, module, argv, message):
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-m", module, *argv, "--out", str(out), "--quiet"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=tmp_path,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.startswith(message) and proc.stderr.count("\n") == 1, proc.stderr
    assert "Traceback" not in proc.stderr and not out.exists()


def test_an_error_inside_a_job_is_shown_as_it_is(tmp_path, monkeypatch):
    from mbpg import zoo
    from mbpg.experiment import JobsFailed

    calls = []

    def failing_entry(env, seed):  # built once before the jobs start, then fails in its job
        calls.append(seed)
        if len(calls) > 1:
            raise ValueError("a mistake inside the job")
        return zoo.lqr_optimal(env, seed)

    monkeypatch.setitem(zoo.ENTRIES, "failing", failing_entry)
    argv = [*LQ, "--entries", "failing", "--seeds", "0", "--runner", "serial", "--quiet"]
    with pytest.raises(JobsFailed, match="a mistake inside the job"):
        main(["compare", *argv, "--out", str(tmp_path / "out")])


def test_a_value_error_after_the_jobs_started_is_not_taken_for_a_mistake(tmp_path, monkeypatch):
    from mbpg import experiment

    def save(self, out_dir, *, plot=True):
        raise ValueError("a bug after the jobs ran")

    monkeypatch.setattr(experiment.Comparison, "save", save)
    argv = ["compare", *LQ, "--env-kwarg", "preset=scalar", "--seeds", "0", "--runner", "serial", "--quiet"]
    with pytest.raises(ValueError, match="a bug after the jobs ran"):
        main([*argv, "--out", str(tmp_path / "out")])
    assert (
        experiment.run_jobs.__name__ == "run_jobs" and experiment.run_jobs.__module__ == experiment.__name__
    )


@pytest.mark.parametrize("command", [None, "envs", *BASE])
def test_help_is_plain_text(capsys, command):
    with pytest.raises(SystemExit) as exc:
        main([command, "--help"] if command else ["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for markup in ("``", ":func:", ":mod:", ":class:", ":data:", ":meth:", "`"):
        assert markup not in text, (markup, text)


@pytest.mark.parametrize("command", ["compare", "mf-vs-mb", "demo"])
def test_entries_help_lists_the_valid_names(capsys, command):
    from mbpg import zoo

    with pytest.raises(SystemExit):
        main([command, "--help"])
    words = set(capsys.readouterr().out.replace(",", " ").replace(";", " ").split())
    missing = [name for name in zoo.ENTRIES if name not in words]
    assert not missing, missing


def test_plain_drops_restructured_text_markup():
    text = "The ``mbpg`` script (:mod:`pipelines.cli`): see :func:`~mbpg.experiment.compare` and `x`."
    assert cli.plain(text) == "The mbpg script (pipelines.cli): see compare and x."


def test_wrote_names_every_file_and_folder(tmp_path):
    for name in ("curves.csv", "summary.json", "curves.png", "run.json"):
        (tmp_path / name).write_text("")
    (tmp_path / "jobs").mkdir()
    line = cli.wrote(tmp_path, [tmp_path / "curves.csv", tmp_path / "summary.json", tmp_path / "curves.png"])
    files = ", ".join(str(tmp_path / n) for n in ("curves.csv", "summary.json", "curves.png"))
    assert line == f"wrote {files} and {tmp_path / 'run.json'}; folder {tmp_path / 'jobs'}/ (empty)"
    for seed in range(3):
        (tmp_path / "jobs" / f"ppo__seed{seed}.json").write_text("")
    assert cli.wrote(tmp_path).endswith(
        f"; folder {tmp_path / 'jobs'}/ (ppo__seed0.json, ppo__seed1.json, ppo__seed2.json)"
    )
    (tmp_path / "model_free").mkdir()
    for seed in range(7):
        (tmp_path / "model_free" / f"ppo__seed{seed}.json").write_text("")
    assert cli.wrote(tmp_path).endswith(
        f"s {tmp_path / 'jobs'}/ (ppo__seed0.json, ppo__seed1.json, ppo__seed2.json) and "
        f"{tmp_path / 'model_free'}/ (7 files)"
    )


def test_the_license_is_an_spdx_expression():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11 on
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert project["project"]["license"] == "MIT"
    assert "setuptools>=77" in project["build-system"]["requires"]
