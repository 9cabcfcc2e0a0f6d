"""Settings of the pipelines per known task, as RL Baselines3 Zoo keeps hyperparameters per task.

A pipeline run on a task listed here takes its defaults (the expert, how many demonstrations, the
budgets, the return threshold of the model-free against model-based table) from :data:`TASKS`; on
any other task it takes :data:`GENERIC`, and every field can be set by argument. The learners' own
per-task settings are in :data:`mbpg.zoo.HYPERPARAMS`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any


@dataclass(frozen=True)
class TaskSettings:
    """What the pipelines default to on one task."""

    expert: str = "mppi"
    """The planner that demonstrates (:data:`pipelines.experts.EXPERT_NAMES`)."""
    expert_options: Mapping[str, Any] = field(default_factory=dict)
    """The planner's keywords (a short horizon or few samples make a weaker expert)."""
    demo_episodes: int = 10
    """Expert episodes demonstrated per seed."""
    refine_budget: int = 30_720
    """Environment steps of each RL job of imitate-then-refine."""
    eval_episodes: int = 5
    """Evaluation episodes per point of imitate-then-refine's curves."""
    planner: str | None = "mppi"
    """The planner on the known model drawn in the model-free against model-based plot (None: none)."""
    mf_budget: int = 100_000
    """Environment steps of each model-free job of the model-free against model-based comparison."""
    mb_budget: int = 5_000
    """Real environment steps of each model-based job."""
    threshold: float | None = None
    """The return whose real steps the comparison's table counts; None: the reference learner's
    median final return (how many real steps each entry needs to do what model-free RL did)."""


#: Any task not in :data:`TASKS`.
GENERIC = TaskSettings()

TASKS: dict[str, TaskSettings] = {
    # LQR on the linearised simulator balances for all 1000 steps, so the clone starts at the
    # maximum; 2 noisy demonstrations suffice.
    "InvertedPendulum-v5": TaskSettings(
        expert="lqr",
        demo_episodes=2,
        refine_budget=30_720,
        eval_episodes=2,
        planner="mppi",
        mf_budget=60_000,
        mb_budget=2_000,
        threshold=950.0,
    ),
    # The default expert is a deliberately flawed planner: the casadi MPC without its terminal
    # energy term swings up from most starts but pushes at full torque forever from some starts
    # near the bottom, so there is something for RL to improve. `expert_options={}` (or
    # `--expert-option energy_weight=0.9`) is the full swing-up MPC.
    "Pendulum-v1": TaskSettings(
        expert="mpc",
        expert_options={"energy_weight": 0.0},
        demo_episodes=40,
        refine_budget=40_960,
        eval_episodes=10,
        planner="mpc",
        mf_budget=60_000,
        mb_budget=2_000,
        threshold=-300.0,
    ),
    # The untrained policies' near-zero actions score about 0 per 1000 steps (random actions about
    # -300), so the reference's final return is no threshold early on: 500 needs a forward gait.
    "HalfCheetah-v5": TaskSettings(
        expert="mppi",
        expert_options={"horizon": 10, "num_samples": 64},
        demo_episodes=5,
        refine_budget=200_000,
        eval_episodes=3,
        mf_budget=200_000,
        mb_budget=10_000,
        threshold=500.0,
    ),
    "Swimmer-v5": TaskSettings(expert="mppi", demo_episodes=5, refine_budget=200_000, eval_episodes=3),
    "Hopper-v5": TaskSettings(expert="mppi", demo_episodes=5, refine_budget=200_000, eval_episodes=3),
    "Reacher-v5": TaskSettings(expert="mppi", demo_episodes=20, refine_budget=100_000, eval_episodes=10),
    "InvertedDoublePendulum-v5": TaskSettings(
        expert="mppi", demo_episodes=5, refine_budget=100_000, eval_episodes=3
    ),
}


def task_settings(env_id: str, **overrides: Any) -> TaskSettings:
    """The settings of ``env_id`` (:data:`GENERIC` for a task not listed), with ``overrides`` (None
    values are left at the task's)."""
    base = TASKS.get(env_id, GENERIC)
    return replace(base, **{k: v for k, v in overrides.items() if v is not None})


def check_seeds(seeds: Any) -> tuple[int, ...]:
    """``seeds`` as a tuple of distinct integers >= 0; anything else raises naming ``seeds``."""
    seeds = tuple(seeds)
    if not seeds:
        raise ValueError("seeds: expected at least one seed, got none")
    bad = [s for s in seeds if isinstance(s, bool) or not isinstance(s, int) or s < 0]
    if bad:
        raise ValueError(f"seeds: expected integers >= 0, got {bad}")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds: expected each seed once, got {list(seeds)}")
    return seeds
