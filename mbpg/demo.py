"""The main job: vanilla and natural policy gradients against the Riccati-optimal controller, one plot."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mbpg import zoo
from mbpg.experiment import Comparison, compare

DEMO_ENV = "mbpg/LinearQuadratic-v0"
DEMO_ENTRIES = ("lqr", "gpomdp", "reinforce", "enac", "nac")


def run_demo(
    out_dir: str | Path,
    *,
    budget: int | None = None,
    seeds: Sequence[int] = (0, 1, 2),
    runner: str = "process",
    progress: bool = True,
    env_kwargs: dict | None = None,
) -> Comparison:
    """Compare GPOMDP, REINFORCE, eNAC and NAC with the optimal LQR on the scalar LQ problem.

    Writes ``curves.csv``, ``summary.json`` and ``curves.png`` into ``out_dir``.
    """
    entries = {name: zoo.get(name) for name in DEMO_ENTRIES}
    return compare(
        entries,
        DEMO_ENV,
        seeds=seeds,
        budget=budget or 20_000,
        eval_episodes=20,
        env_kwargs=env_kwargs or {"preset": "scalar"},
        runner=runner,
        out_dir=out_dir,
        progress=progress,
    )
