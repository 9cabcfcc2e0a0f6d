"""Every Python example of README.md, run as written: as a script in a fresh folder, its output checked."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

README = Path(__file__).resolve().parents[1] / "README.md"


def readme_examples() -> list[str]:
    """The ```python blocks of the README, in order."""
    return re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)


def _run(code: str, folder: Path) -> str:
    script = folder / "example.py"
    script.write_text(code)
    proc = subprocess.run(
        [sys.executable, str(script)], cwd=folder, capture_output=True, text=True, timeout=1200
    )
    assert proc.returncode == 0, f"exit {proc.returncode}\n{proc.stderr[-3000:]}"
    return proc.stdout


def _numbers(line: str) -> list[float]:
    return [float(x) for x in re.findall(r"-?\d+\.\d+(?:e[-+]?\d+)?", line)]


def check_gpomdp(out: str) -> None:
    # GPOMDP's learned gain scores within 5% of the Riccati policy's return on the same starts.
    lines = {line.split()[0]: _numbers(line)[-1] for line in out.splitlines() if line.strip()}
    assert lines["GPOMDP"] == pytest.approx(lines["Riccati"], rel=0.05), out


def check_compare(out: str) -> None:
    finals = {line.split()[0]: float(line.split()[-1]) for line in out.splitlines() if line.strip()}
    assert set(finals) == {"gpomdp", "lqr"}, out
    assert finals["gpomdp"] == pytest.approx(finals["lqr"], rel=0.1), out


def check_imitate_refine(out: str) -> None:
    assert "faster to the expert's return" in out and len(out.splitlines()) >= 3, out


def check_loss_terms(out: str) -> None:
    assert "loss_term/kl_anchor" in out, out


def check_eval_callback(out: str) -> None:
    rows = [line.split() for line in out.splitlines() if line.strip()]
    steps, returns = [int(r[0]) for r in rows], [float(r[1]) for r in rows]
    assert steps == sorted(steps) and len(steps) >= 2, out
    # PPO stops at the first evaluation that reaches 475, else runs the whole budget.
    assert returns[-1] >= 475.0 or steps[-1] == 60_000, out
    assert all(r < 475.0 for r in returns[:-1]), out


def check_logger(out: str) -> None:
    rows = [line.split() for line in out.splitlines() if line.strip()]
    # One row per update (256 steps each): updates 1..4 at 256..1024 steps, a finite return and loss.
    assert [(int(r[0]), int(r[1])) for r in rows] == [(k, 256 * k) for k in range(1, 5)], out
    assert all(float(r[2]) > 0 and abs(float(r[3])) < 10 for r in rows), out


def check_policy_files(out: str) -> None:
    lines = [line.split() for line in out.splitlines() if line.strip()]
    assert [line[0] for line in lines] == ["pendulum_policy.pt", "pendulum_learner.pt"], out
    assert all(line[1:] == ["GaussianMLPPolicy", "True"] for line in lines), out


CHECKS = [
    check_gpomdp,
    check_compare,
    check_imitate_refine,
    check_loss_terms,
    check_eval_callback,
    check_logger,
    check_policy_files,
]


def test_every_example_has_a_check():
    assert len(readme_examples()) == len(CHECKS)


@pytest.mark.slow
@pytest.mark.parametrize("index", range(len(CHECKS)), ids=[c.__name__ for c in CHECKS])
def test_readme_example_runs_as_written(index, tmp_path):
    out = _run(readme_examples()[index], tmp_path)
    assert out.strip(), "the example printed nothing"
    CHECKS[index](out)
