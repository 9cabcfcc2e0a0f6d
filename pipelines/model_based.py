"""Model-free against model-based learning on one plot, against real environment steps.

On Pendulum-v1: PPO, TD3 and NAC (model-free) against PETS (Chua et al. 2018), DynaPG (MBPO-style,
Janner et al. 2019), backpropagation through a learned model, and MPC on the known pendulum model
(a planner: a flat line). Model-based learners are given far fewer real steps than
model-free ones (``mb_budget`` against ``mf_budget``); the plot's step axis is symmetric-log so
both fit, and the table reports, per entry, the real steps to a return threshold (first
evaluation at or above it), the ratio against the reference learner (PPO) and the wall time.

Every entry runs as independent ``(entry, seed)`` jobs through :func:`mbpg.compare`, one call per
budget, so the runners (``serial``, ``process``, ``ray``) and the per-job resume of the run folder
apply.

    from pipelines.model_based import run_model_free_vs_model_based
    result = run_model_free_vs_model_based("runs/mf_vs_mb", seeds=(0, 1, 2))
"""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from mbpg import zoo
from mbpg.checkpoint import atomic_write
from mbpg.experiment import Comparison, compare
from mbpg.plotting import plot_comparison

MODEL_BASED = "model-based"
MODEL_FREE = "model-free"
PLANNER = "planner"


def pendulum_mpc(env: gym.Env, seed: int) -> Any:
    """Nonlinear MPC (casadi, ipopt) on the known pendulum model: the swing-up planner."""
    from planners import pendulum_swing_up_mpc

    return pendulum_swing_up_mpc(observation_space=env.observation_space, action_space=env.action_space)


def pendulum_pets(env: gym.Env, seed: int) -> Any:
    """PETS with CEM on a 5-member ensemble; smaller than the paper's so a real step costs ~40 ms."""
    from mbpg.learners.pets import PETS, PETSConfig, pendulum_observation_reward
    from planners import CEM

    config = PETSConfig(
        hidden_sizes=(64, 64),
        horizon=20,
        num_samples=100,
        num_elites=10,
        iterations=3,
        particles=5,
        seed=seed,
    )
    return PETS(
        env.observation_space,
        env.action_space,
        reward_fn=pendulum_observation_reward,
        planner=CEM,
        config=config,
    )


def pendulum_ppo(env: gym.Env, seed: int, *, clip_range: float | None = 0.2) -> Any:
    """PPO with RL-Zoo's Pendulum-v1 settings (4 envs, n_steps 1024, gamma 0.9, lr 1e-3, clip 0.2;
    ``clip_range=None`` for the unclipped surrogate of the PPO paper's ablation)."""
    from mbpg.learners import PPO, PPOConfig
    from mbpg.policies import GaussianMLPPolicy

    config = PPOConfig(
        num_envs=4,
        n_steps=1024,
        batch_size=64,
        n_epochs=10,
        discount=0.9,
        gae_lambda=0.95,
        learning_rate=1e-3,
        clip_range=clip_range,
        seed=seed,
    )
    return PPO(GaussianMLPPolicy(env.observation_space, env.action_space), config)


@dataclass(frozen=True)
class Entry:
    """A named factory and the group (model-based, model-free, planner) it is budgeted and drawn in."""

    factory: Callable[[gym.Env, int], Any]
    group: str


ENTRIES: dict[str, Entry] = {
    "mpc (known model)": Entry(pendulum_mpc, PLANNER),
    "pets": Entry(pendulum_pets, MODEL_BASED),
    "ppo": Entry(pendulum_ppo, MODEL_FREE),
    "td3": Entry(zoo.td3, MODEL_FREE),
    "nac": Entry(zoo.nac, MODEL_FREE),
    "dyna": Entry(zoo.dyna, MODEL_BASED),
    "bptt": Entry(zoo.bptt, MODEL_BASED),
}
DEFAULT_ENTRIES = ("mpc (known model)", "pets", "dyna", "bptt", "ppo", "td3")


@dataclass(frozen=True)
class MFvsMBResult:
    """The merged comparison, one summary row per entry, and the files written."""

    comparison: Comparison
    rows: tuple[dict[str, Any], ...]
    paths: Mapping[str, Path]

    def row(self, entry: str) -> dict[str, Any]:
        for r in self.rows:
            if r["entry"] == entry:
                return r
        raise KeyError(f"entry: expected one of {[r['entry'] for r in self.rows]}, got {entry!r}")


def run_model_free_vs_model_based(
    out_dir: str | Path,
    *,
    env_id: str = "Pendulum-v1",
    entries: Sequence[str] = DEFAULT_ENTRIES,
    mb_budget: int = 2_000,
    mf_budget: int = 60_000,
    threshold: float = -300.0,
    reference: str = "ppo",
    seeds: Sequence[int] = (0, 1, 2),
    eval_episodes: int = 5,
    eval_points: int = 10,
    runner: str = "process",
    workers: int | None = None,
    progress: bool = True,
    checkpoint_every: int | None = None,
    resume: bool = False,
    ray_address: str | None = None,
) -> MFvsMBResult:
    """Run the comparison, write ``curves.csv``, ``summary.json`` and ``curves.png`` into ``out_dir``.

    Model-based entries get ``mb_budget`` real steps, model-free ones ``mf_budget`` (a planner is
    evaluated once and drawn across the plot); each group is evaluated ``eval_points`` times over
    its budget with ``eval_episodes`` deterministic episodes. ``reference`` (a model-free entry) is the
    learner the steps-to-threshold ratios are taken against: the median over seeds of the
    reference's steps (a seed that never reached the threshold counts its whole budget, and the
    ratio is then a lower bound, ``ratio_is_lower_bound``) over the entry's median over the seeds
    that reached it. ``checkpoint_every``, ``resume`` and
    ``ray_address`` go to :func:`mbpg.compare` (each budget group is a run folder of its own).
    """
    unknown = [e for e in entries if e not in ENTRIES]
    if unknown or not entries:
        raise ValueError(f"entries: expected names among {list(ENTRIES)}, got {list(entries)}")
    if reference not in entries or ENTRIES[reference].group != MODEL_FREE:
        raise ValueError(f"reference: expected a model-free entry among {list(entries)}, got {reference!r}")
    for name, value in (("mb_budget", mb_budget), ("mf_budget", mf_budget), ("eval_points", eval_points)):
        if not isinstance(value, int) or value < 1:
            raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    out = Path(out_dir)
    groups = {
        "model_based": ([e for e in entries if ENTRIES[e].group == MODEL_BASED], mb_budget),
        # A planner's budget only sets where its flat line ends: across the whole plot.
        "model_free": ([e for e in entries if ENTRIES[e].group != MODEL_BASED], mf_budget),
    }
    curves: dict[str, Any] = {}
    for folder, (names, budget) in groups.items():
        if not names:
            continue
        part = compare(
            {name: ENTRIES[name].factory for name in names},
            env_id,
            seeds=seeds,
            budget=budget,
            eval_every=max(1, budget // eval_points),
            eval_episodes=eval_episodes,
            runner=runner,
            workers=workers,
            out_dir=out / folder,
            progress=progress,
            checkpoint_every=checkpoint_every,
            resume=resume,
            ray_address=ray_address,
        )
        curves.update(part.curves)
    comparison = Comparison(
        env_id,
        mf_budget,
        {name: curves[name] for name in entries},
        config={"mb_budget": mb_budget, "mf_budget": mf_budget, "seeds": list(seeds), "runner": runner},
    )
    rows = tuple(_summary_rows(comparison, threshold, reference, mb_budget, mf_budget))
    paths = comparison.save(out, plot=False)
    summary = {
        "env_id": env_id,
        "threshold": threshold,
        "reference": reference,
        "mb_budget": mb_budget,
        "mf_budget": mf_budget,
        "seeds": list(seeds),
        "entries": list(rows),
    }
    atomic_write(paths["summary"], lambda fh: fh.write((json.dumps(summary, indent=2) + "\n").encode()))
    paths["png"] = plot_comparison(
        comparison,
        out / "curves.png",
        title=f"{env_id}: model-free against model-based (real steps, symlog)",
        xscale="symlog",
        hlines={f"threshold {threshold:g}": threshold},
    )
    return MFvsMBResult(comparison, rows, paths)


def _summary_rows(
    comparison: Comparison, threshold: float, reference: str, mb_budget: int, mf_budget: int
) -> list[dict[str, Any]]:
    def reached(entry: str) -> list[int]:
        steps = (c.steps_to(threshold) for c in comparison.curves[entry].values())
        return [s for s in steps if s is not None]

    # A seed of the reference that never reached the threshold counts with its whole budget, so
    # the ratio is then a lower bound.
    ref_all = [c.steps_to(threshold) for c in comparison.curves[reference].values()]
    ref_steps = float(np.median([mf_budget if s is None else s for s in ref_all]))
    ref_bound = any(s is None for s in ref_all)
    rows = []
    for entry, by_seed in comparison.curves.items():
        group = ENTRIES[entry].group
        hits = reached(entry)
        # A planner is not learning: its "steps to threshold" is 0 if it is good enough; no ratio.
        median = float(np.median(hits)) if hits else None
        ratio = None
        if group == MODEL_BASED and median is not None:
            ratio = ref_steps / max(median, 1.0)
        walls = [c.wall_time[-1] for c in by_seed.values()]
        budget = mb_budget if group == MODEL_BASED else mf_budget
        rows.append(
            {
                "entry": entry,
                "group": group,
                "budget": budget,
                "seeds": len(by_seed),
                "seeds_reached": len(hits),
                "median_steps_to_threshold": median,
                "ratio_vs_reference": ratio,
                "ratio_is_lower_bound": bool(ratio is not None and ref_bound),
                "final_return_mean": float(np.mean(comparison.final_returns(entry))),
                "wall_time_per_run_s": float(np.mean(walls)),
                "wall_ms_per_real_step": None if group == PLANNER else 1000.0 * np.mean(walls) / budget,
            }
        )
    return rows


def format_table(rows: Sequence[Mapping[str, Any]]) -> str:
    """The summary rows as a fixed-width text table."""
    header = f"{'entry':<20} {'group':<12} {'budget':>7} {'reached':>8} {'steps to thr':>12} "
    header += f"{'x fewer':>9} {'final':>8} {'s/run':>7} {'ms/step':>8}"
    lines = [header]
    for r in rows:
        steps = "-" if r["median_steps_to_threshold"] is None else f"{r['median_steps_to_threshold']:.0f}"
        ratio = "-" if r["ratio_vs_reference"] is None else f"{r['ratio_vs_reference']:.1f}"
        if r["ratio_is_lower_bound"]:
            ratio = ">" + ratio
        ms = "-" if r["wall_ms_per_real_step"] is None else f"{r['wall_ms_per_real_step']:.2f}"
        lines.append(
            f"{r['entry']:<20} {r['group']:<12} {r['budget']:>7} {r['seeds_reached']:>4}/{r['seeds']:<3} "
            f"{steps:>12} {ratio:>9} {r['final_return_mean']:>8.1f} {r['wall_time_per_run_s']:>7.1f} {ms:>8}"
        )
    return "\n".join(lines)
