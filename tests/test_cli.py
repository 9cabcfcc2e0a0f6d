"""The command line and the demo, smoke-tested with tiny budgets so they cannot rot."""

import csv
import subprocess
import sys

import pytest

from mbpg.cli import main


def test_envs_lists_every_registered_id(capsys):
    assert main(["envs"]) == 0
    out = capsys.readouterr().out
    for env_id in (
        "mbpg/LinearQuadratic-v0",
        "mbpg/TwoState-v0",
        "mbpg/AliasedGridworld-v0",
        "mbpg/RockPaperScissors-v0",
        "mbpg/NACCartPole-v0",
    ):
        assert env_id in out


def test_compare_writes_csv_and_png(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "compare",
            "--env",
            "mbpg/LinearQuadratic-v0",
            "--entries",
            "gpomdp",
            "lqr",
            "--seeds",
            "0",
            "--budget",
            "400",
            "--eval-episodes",
            "2",
            "--env-kwarg",
            "preset=scalar",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    rows = list(csv.DictReader(open(out / "curves.csv")))
    assert {r["entry"] for r in rows} == {"gpomdp", "lqr"}
    assert (out / "curves.png").stat().st_size > 1000
    printed = capsys.readouterr().out
    assert "final_return_mean" in printed
    # The "wrote" line names every file at the top of the run folder and its folders, except the
    # lock a run holds while it writes (not a result).
    (wrote,) = [line for line in printed.splitlines() if line.startswith("wrote ")]
    for path in out.iterdir():
        listed = (f"{path}/" if path.is_dir() else str(path)) in wrote
        assert listed == (path.name != "run.lock"), (path, wrote)
    assert str(out / "summary.json") in wrote


def test_unknown_entry_and_bad_env_kwarg_are_refused(capsys):
    with pytest.raises(SystemExit) as exc:
        main(
            ["compare", "--env", "mbpg/LinearQuadratic-v0", "--entries", "nope", "--budget", "10", "--quiet"]
        )
    assert exc.value.code == 2
    assert "mbpg: error: argument --entries: invalid choice: 'nope'" in capsys.readouterr().err
    with pytest.raises(SystemExit) as exc:
        main(
            [
                "compare",
                "--env",
                "mbpg/LinearQuadratic-v0",
                "--entries",
                "lqr",
                "--budget",
                "10",
                "--env-kwarg",
                "preset",
                "--quiet",
            ]
        )
    assert exc.value.code == 2
    assert "mbpg: error: argument --env-kwarg: expected KEY=VALUE, got 'preset'" in capsys.readouterr().err


@pytest.mark.slow
def test_demo_runs_end_to_end_as_a_console_script(tmp_path):
    # The README's main job (make demo) at a tiny budget: both pipelines, each into its folder.
    out = tmp_path / "demo"
    args = ["demo", "--out", str(out), "--budget", "2048", "--mb-budget", "200", "--mf-budget", "4096"]
    proc = subprocess.run(
        [sys.executable, "-m", "pipelines.cli", *args, "--seeds", "0", "--runner", "serial", "--quiet"],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    for part in ("imitate_refine", "mf_vs_mb"):
        for name in ("curves.csv", "curves.png", "summary.json"):
            assert (out / part / name).is_file(), (part, name)
    assert "faster to the expert's return" in proc.stdout and "steps to thr" in proc.stdout


@pytest.mark.parametrize(
    "argv, message",
    [
        (
            ["imitate-refine", "--env", "NoSuchEnv-v0", "--expert", "mppi"],
            "--env: cannot make 'NoSuchEnv-v0'",
        ),
        (["imitate-refine", "--env", "Pendulum-v1", "--expert", "lqr"], "'lqr' needs a linear-quadratic"),
        (["imitate-refine", "--expert", "nosuch.npz"], "is not a file of demonstrations"),
        (["imitate-refine", "--env-kwarg", "bogus"], "--env-kwarg: expected KEY=VALUE"),
        (["imitate-refine", "--budget", "-3"], "budget: expected a positive integer"),
        (["mf-vs-mb", "--entries", "ppo", "nope"], "argument --entries: invalid choice: 'nope'"),
        (["mf-vs-mb", "--seeds", "0", "0"], "argument --seeds: expected each value once"),
        (
            ["imitate-refine", "--seeds", "-1"],
            "argument --seeds: expected a seed, an integer in [0, 2**32 - 1]",
        ),
        (["mf-vs-mb", "--env", "HalfCheetah-v5", "--entries", "mpc", "ppo"], "cannot run on HalfCheetah-v5"),
    ],
)
def test_pipeline_mistakes_are_one_line_before_any_job(tmp_path, capsys, argv, message):
    from pipelines.cli import main as mbpg_main

    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        mbpg_main([*argv, "--out", str(out), "--runner", "serial", "--quiet"])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mbpg: error: ") and message in err and "\n" not in err, err
    assert not out.exists()


def test_cli_choices_agree_with_the_zoo():
    from mbpg import zoo
    from pipelines.cli import MODEL_BASED_NAMES, REFINERS

    assert REFINERS == zoo.LOSS_TERM_ENTRIES and MODEL_BASED_NAMES == zoo.MODEL_BASED_ENTRIES


def test_cli_constants_agree_with_the_library():
    from mbpg import cli, experiment
    from pipelines import cli as pipelines_cli
    from pipelines import model_based

    assert cli.RUNNERS == experiment.RUNNERS
    assert pipelines_cli.DEFAULT_LEARNERS == model_based.DEFAULT_LEARNERS
