"""The main job: learners against the Riccati-optimal controller on the cart-pole LQR, on one plot."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from mbpg import zoo
from mbpg.experiment import Comparison, compare

DEMO_ENV = "mbpg/LinearQuadratic-v0"
DEMO_ENTRIES = ("lqr", "gpomdp", "reinforce")


def run_demo(
    out_dir: str | Path,
    *,
    budget: int | None = None,
    seeds: Sequence[int] = (0, 1, 2),
    runner: str = "process",
    progress: bool = True,
    env_kwargs: dict | None = None,
) -> Comparison:
    """Compare policy-gradient learners with the optimal LQR on the scalar LQ problem.

    Writes ``curves.csv``, ``summary.json`` and ``curves.png`` into ``out_dir``.
    """
    entries = {name: zoo.get(name) for name in DEMO_ENTRIES}
    return compare(
        entries,
        DEMO_ENV,
        seeds=seeds,
        budget=budget or 40_000,
        eval_episodes=20,
        env_kwargs=env_kwargs or {"preset": "scalar"},
        runner=runner,
        out_dir=out_dir,
        progress=progress,
    )
