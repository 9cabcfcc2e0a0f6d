"""Model-free against model-based learning on one plot, against real environment steps, on any task.

Entries are names of :data:`mbpg.zoo.ENTRIES` (model-free learners such as PPO and TD3; the
model-based PETS, Chua et al. 2018; DynaPG, MBPO-style, Janner et al. 2019; backpropagation through
a learned model; each with its reward known where the library has it, else learned, and a
``-learned-reward`` variant) and planners on the known model (:data:`pipelines.experts.EXPERT_NAMES`,
drawn flat). Model-based learners get far fewer real steps than model-free ones (``mb_budget``
against ``mf_budget``); the plot's step axis is symmetric-log so both fit, and the table reports, per
entry, the real steps to a return threshold (first evaluation at or above it), the ratio against
the reference learner (PPO) and the wall time per real step. Budgets and thresholds default to the
task's row of :data:`pipelines.tasks.TASKS`; on a task not listed the threshold is the reference's
median final return.

Every entry runs as independent ``(entry, seed)`` jobs through :func:`mbpg.compare`, one call per
budget, so the runners (``serial``, ``process``, ``ray``) and the per-job resume of the run folder
apply.

    from pipelines.model_based import run_model_free_vs_model_based
    result = run_model_free_vs_model_based("runs/mf_vs_mb", env_id="Pendulum-v1", seeds=(0, 1, 2))
"""

from __future__ import annotations

import functools
import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from mbpg import zoo
from mbpg.checkpoint import atomic_write
from mbpg.experiment import Comparison, compare
from mbpg.plotting import plot_comparison
from pipelines.experts import EXPERT_NAMES, make_env, make_expert
from pipelines.tasks import check_seeds, task_settings

MODEL_BASED = "model-based"
MODEL_FREE = "model-free"
PLANNER = "planner"
#: The names an entry may have: the zoo's, and the planners on the known model.
ENTRY_NAMES = tuple(zoo.ENTRIES) + tuple(n for n in EXPERT_NAMES if n not in zoo.ENTRIES)
#: The model-free and model-based learners drawn by default (the task's planner comes first).
DEFAULT_LEARNERS = ("pets", "dyna", "bptt", "ppo", "td3")


def group_of(entry: str) -> str:
    """``"planner"``, ``"model-based"`` or ``"model-free"``."""
    if entry in EXPERT_NAMES:
        return PLANNER
    return MODEL_BASED if entry in zoo.MODEL_BASED_ENTRIES else MODEL_FREE


def label_of(entry: str) -> str:
    """How an entry is named in curves and tables (a planner says that it knows the model)."""
    return f"{entry} (known model)" if group_of(entry) == PLANNER else entry


def planner_factory(env: gym.Env, seed: int, *, name: str, options: Mapping[str, Any]) -> Any:
    """The planner ``name`` on ``env``'s known model (:func:`pipelines.experts.make_expert`)."""
    return make_expert(env, name, seed=seed, options=options)


def entry_factory(entry: str, options: Mapping[str, Any] | None = None) -> Any:
    """The factory of ``entry``: a planner with ``options`` as its keywords, a zoo learner with
    ``options`` as config fields over the zoo's settings."""
    if group_of(entry) == PLANNER:
        return functools.partial(planner_factory, name=entry, options=dict(options or {}))
    return functools.partial(zoo.get(entry), **dict(options or {})) if options else zoo.get(entry)


@dataclass(frozen=True)
class MFvsMBResult:
    """The merged comparison, one summary row per entry, the threshold used and the files written."""

    comparison: Comparison
    rows: tuple[dict[str, Any], ...]
    paths: Mapping[str, Path]
    threshold: float
    note: str | None = None
    """Set where the threshold says nothing: learners whose untrained policy already reaches it."""

    def row(self, entry: str) -> dict[str, Any]:
        for r in self.rows:
            if r["entry"] in (entry, label_of(entry)):
                return r
        raise KeyError(f"entry: expected one of {[r['entry'] for r in self.rows]}, got {entry!r}")


def _positive(name: str, value: Any) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return value


def run_model_free_vs_model_based(
    out_dir: str | Path,
    *,
    env_id: str = "Pendulum-v1",
    env_kwargs: Mapping[str, Any] | None = None,
    entries: Sequence[str] | None = None,
    planner_options: Mapping[str, Any] | None = None,
    entry_config: Mapping[str, Mapping[str, Any]] | None = None,
    mb_budget: int | None = None,
    mf_budget: int | None = None,
    threshold: float | None = None,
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
    """Run the comparison on ``env_id``; write ``curves.csv``, ``summary.json`` and ``curves.png``.

    ``entries``: names of :data:`ENTRY_NAMES` (None: the task's planner, then
    :data:`DEFAULT_LEARNERS`); ``planner_options`` are the planners' keywords, ``entry_config`` maps
    a learner's name to config fields over the zoo's settings (``{"pets": {"horizon": 10}}``).
    Model-based entries get ``mb_budget`` real steps, model-free ones ``mf_budget`` (a planner is
    evaluated once and drawn across the plot); None takes the task's (:data:`pipelines.tasks.TASKS`).
    Each group is evaluated ``eval_points`` times over its budget with ``eval_episodes``
    deterministic episodes.
    ``reference`` (a model-free entry) is the learner the steps-to-threshold ratios are taken
    against: the median over seeds of the reference's steps (a seed that never reached the
    threshold counts its whole budget, and the ratio is then a lower bound,
    ``ratio_is_lower_bound``) over the entry's median over the seeds that reached it. ``threshold``
    None: the task's, else the reference's median final return. Every entry is built once before
    any job starts, so one that cannot work on the task (a planner without a model of it) is refused
    at once. ``checkpoint_every``, ``resume`` and ``ray_address`` go to :func:`mbpg.compare` (each
    budget group is a run folder of its own).
    """
    settings = task_settings(env_id)
    seeds = check_seeds(seeds)
    entries = _entry_names(entries, settings.planner, reference)
    mb_budget = _positive("mb_budget", settings.mb_budget if mb_budget is None else mb_budget)
    mf_budget = _positive("mf_budget", settings.mf_budget if mf_budget is None else mf_budget)
    _positive("eval_points", eval_points)
    threshold = settings.threshold if threshold is None else float(threshold)
    env_kwargs = dict(env_kwargs or {})
    entry_config = dict(entry_config or {})
    stray = sorted(set(entry_config) - set(entries))
    if stray:
        raise ValueError(f"entry_config: names {stray} are not among the entries {entries}")
    factories = {
        label_of(e): entry_factory(e, planner_options if group_of(e) == PLANNER else entry_config.get(e))
        for e in entries
    }
    _check_entries(env_id, env_kwargs, factories, seeds)
    out = Path(out_dir)
    groups = {
        "model_based": ([e for e in entries if group_of(e) == MODEL_BASED], mb_budget),
        # A planner's budget only sets where its flat line ends: across the whole plot.
        "model_free": ([e for e in entries if group_of(e) != MODEL_BASED], mf_budget),
    }
    curves: dict[str, Any] = {}
    for folder, (names, budget) in groups.items():
        if names:
            part = compare(
                {label_of(name): factories[label_of(name)] for name in names},
                env_id,
                seeds=seeds,
                budget=budget,
                eval_every=max(1, budget // eval_points),
                eval_episodes=eval_episodes,
                env_kwargs=env_kwargs,
                runner=runner,
                workers=workers,
                out_dir=out / folder,
                progress=progress,
                progress_label=folder.replace("_", "-"),
                checkpoint_every=checkpoint_every,
                resume=resume,
                ray_address=ray_address,
            )
            curves.update(part.curves)
    comparison = Comparison(
        env_id,
        mf_budget,
        {label_of(name): curves[label_of(name)] for name in entries},
        config={"mb_budget": mb_budget, "mf_budget": mf_budget, "seeds": list(seeds), "runner": runner},
    )
    if threshold is None:
        threshold = float(np.median(comparison.final_returns(reference)))
    rows = tuple(_summary_rows(comparison, threshold, reference, mb_budget, mf_budget))
    note = _threshold_note(rows, threshold)
    summary = {
        "env_id": env_id,
        "env_kwargs": env_kwargs,
        "threshold": threshold,
        "threshold_note": note,
        "reference": reference,
        "mb_budget": mb_budget,
        "mf_budget": mf_budget,
        "seeds": list(seeds),
        "entries": list(rows),
    }
    paths = _write_outputs(comparison, out, summary)
    return MFvsMBResult(comparison, rows, paths, threshold, note)


def _entry_names(entries: Sequence[str] | None, planner: str | None, reference: str) -> list[str]:
    """The entries to run (None: the task's ``planner``, then :data:`DEFAULT_LEARNERS`), checked:
    known names, each once, with the model-free ``reference`` among them."""
    if entries is None:
        entries = ((planner,) if planner else ()) + DEFAULT_LEARNERS
    entries = list(entries)
    unknown = [e for e in entries if e not in ENTRY_NAMES]
    if unknown or not entries:
        raise ValueError(f"entries: expected names among {list(ENTRY_NAMES)}, got {entries}")
    if len(set(entries)) != len(entries):
        raise ValueError(f"entries: each name once, got {entries}")
    if reference not in entries or group_of(reference) != MODEL_FREE:
        raise ValueError(f"reference: expected a model-free entry among {entries}, got {reference!r}")
    return entries


def _threshold_note(rows: Sequence[Mapping[str, Any]], threshold: float) -> str | None:
    """A warning where learners reach the threshold untrained (at step 0), else None."""
    untrained = [r["entry"] for r in rows if r["group"] != PLANNER and r["median_steps_to_threshold"] == 0]
    if not untrained:
        return None
    return (
        f"the untrained policies of {', '.join(untrained)} already reach the threshold {threshold:g}, so "
        "steps to it say nothing about learning (no ratio for them); set a threshold above the "
        "untrained return (threshold=, --threshold)"
    )


def _write_outputs(comparison: Comparison, out: Path, summary: Mapping[str, Any]) -> dict[str, Path]:
    """``curves.csv``, ``summary.json`` (``summary``) and ``curves.png`` (symmetric-log steps, the
    threshold as a line) in ``out``; their paths."""
    paths = comparison.save(out, plot=False)
    atomic_write(paths["summary"], lambda fh: fh.write((json.dumps(summary, indent=2) + "\n").encode()))
    threshold = summary["threshold"]
    paths["png"] = plot_comparison(
        comparison,
        out / "curves.png",
        title=f"{comparison.env_id}: model-free against model-based (real steps, symlog)",
        xscale="symlog",
        hlines={f"threshold {threshold:g}": threshold},
    )
    return paths


def _check_entries(
    env_id: str, env_kwargs: Mapping[str, Any], factories: Mapping[str, Any], seeds: Sequence[int]
) -> None:
    """Build every entry once on the task, so what cannot work is refused before any job starts."""
    env = make_env(env_id, env_kwargs)
    try:
        for label, factory in factories.items():
            try:
                factory(env, int(seeds[0]) if seeds else 0)
            except (ValueError, TypeError) as exc:
                raise ValueError(f"entries: {label!r} cannot run on {env_id}: {exc}") from None
    finally:
        env.close()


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
        group = group_of(entry.removesuffix(" (known model)"))
        hits = reached(entry)
        # A planner is not learning: its "steps to threshold" is 0 if it is good enough; no ratio.
        median = float(np.median(hits)) if hits else None
        ratio = None
        # Reached at step 0 (before learning) or by a reference reaching it at step 0: no ratio.
        if group == MODEL_BASED and median is not None and median > 0 and ref_steps > 0:
            ratio = ref_steps / median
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
