"""Model-free against model-based on HalfCheetah-v5: real steps to a stated return (default 500).

HalfCheetah-v5 because it never terminates (every episode is 1000 steps, so a real step costs the
same for every learner and the steps-to-return count is not confounded by early falls) and its
reward, forward velocity minus 0.1 |a|^2, is known to the library (:func:`mbpg.zoo.known_reward`),
so PETS can plan with the known reward or learn it. An untrained policy scores about 0 (random
actions about -300); 500 needs a forward gait.

Methods (the zoo's factories with their HalfCheetah-v5 settings, :data:`mbpg.zoo.HYPERPARAMS`):

* PETS (Chua et al. 2018; CEM with trajectory sampling on a probabilistic ensemble) with the known
  reward, and PETS-learned-reward (the ensemble's reward head);
* DynaPG (:func:`mbpg.zoo.dyna`: MBPO-style, SAC 64-64 with 10 updates per real step on real and
  1-step ensemble branches, the known reward and termination; not in the default run: its cost
  per real step grows with the ensemble refits);
* PPO, TD3 and SAC (Stable-Baselines3's defaults).

Model-free learners are evaluated every ``every`` real steps on ``--eval-episodes`` deterministic
episodes with fixed seeds. PETS is judged by the 1000-step episode its planner has just played in
the real environment (evaluating CEM on extra episodes would double its cost), so its steps-to-return
have a resolution of one episode. "Steps to R" is the real-step count at the first score of R or
more; a run stops there (``--full``: runs its whole budget). CPU and wall seconds per real step count
training only (evaluations excluded; torch on 1 thread, one process). "x vs M" (model-based rows)
is model-free M's median steps over the entry's median over the seeds that reached R, i.e. how many
times fewer real steps it needed (a seed of M that never reached R
counts its budget, and the ratio is then a lower bound, ``>``; a model-based entry that reached R on
no seed within its budget gets the upper bound reference / budget, ``<``).

    .venv/bin/python bench/halfcheetah_mf_vs_mb.py --quick   # smoke: 1 seed, 100-step episodes
    .venv/bin/python bench/halfcheetah_mf_vs_mb.py --methods PETS --seeds 0 1 2 --out runs/hc_pets
    .venv/bin/python bench/halfcheetah_mf_vs_mb.py --methods SAC --seeds 0 1 2 --out runs/hc_sac
    .venv/bin/python bench/halfcheetah_mf_vs_mb.py --merge runs/hc_pets runs/hc_sac   # one table
    .venv/bin/python bench/halfcheetah_mf_vs_mb.py --merge runs/hc_pets runs/hc_sac --target 300

``--merge`` with ``--target`` recounts the steps from the folders' ``curves.csv`` (a run that
stopped at a lower target cannot be recounted at a higher one: run with ``--full`` for that).
"""

from __future__ import annotations

import argparse
import csv
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mbpg import zoo
from mbpg.results import write_csv
from mbpg.rollout import evaluate

ENV = "HalfCheetah-v5"
TARGET = 500.0
MODEL_BASED = ("PETS", "PETS-learned-reward", "DynaPG")
#: Scored by their training episodes (a CEM planner: evaluating it on extra episodes costs as much).
PLANNED = ("PETS", "PETS-learned-reward")
#: The model-free references the ratios are taken against, in column order.
REFERENCES = ("PPO", "SAC", "TD3")

# name -> (zoo entry, budget, evaluate every); PETS is scored per 1000-step training episode.
METHODS: dict[str, tuple[str, int, int]] = {
    "PETS": ("pets", 5000, 1000),
    "PETS-learned-reward": ("pets-learned-reward", 5000, 1000),
    "DynaPG": ("dyna", 5000, 1000),
    "PPO": ("ppo", 301_056, 10_240),
    "SAC": ("sac", 20_000, 1000),
    "TD3": ("td3", 20_000, 1000),
}
# --quick: 100-step episodes, tiny budgets and a tiny PETS planner (a smoke run, not a result).
QUICK_EPISODE = 100
_TINY_PETS = {"initial_steps": 100, "steps_per_fit": 100, "horizon": 5, "num_samples": 20}
QUICK: dict[str, tuple[int, int, dict[str, Any]]] = {
    "PETS": (300, 100, _TINY_PETS),
    "PETS-learned-reward": (300, 100, _TINY_PETS),
    "DynaPG": (400, 200, {}),
    "PPO": (1024, 512, {"n_steps": 256}),
    "SAC": (400, 200, {"learning_starts": 100}),
    "TD3": (400, 200, {"learning_starts": 100}),
}


def make_env(episode_steps: int | None = None) -> gym.Env:
    return gym.make(ENV) if episode_steps is None else gym.make(ENV, max_episode_steps=episode_steps)


def run(
    name: str,
    seed: int,
    *,
    budget: int,
    every: int,
    eval_episodes: int = 2,
    target: float = TARGET,
    full: bool = False,
    episode_steps: int | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> tuple[dict[str, Any], list[dict[str, Any]]]:
    """One ``(method, seed)`` run: its summary row and its curve (one row per score)."""
    if name not in METHODS:
        raise ValueError(f"name: expected one of {list(METHODS)}, got {name!r}")
    torch.manual_seed(seed)
    learner = zoo.get(METHODS[name][0])(make_env(episode_steps), seed, **dict(overrides or {}))
    env = make_env(episode_steps)
    wall, cpu, reached, score, curve = 0.0, 0.0, None, -np.inf, []
    while learner.total_steps < budget:
        w0, c0 = time.perf_counter(), time.process_time()
        result = learner.learn(env, total_steps=min(every, budget - learner.total_steps), progress=False)
        wall += time.perf_counter() - w0
        cpu += time.process_time() - c0
        if name in PLANNED:
            finished = [u.episode_return_mean for u in result.updates if np.isfinite(u.episode_return_mean)]
            if not finished:  # no episode ended in this chunk (the random steps before the first fit)
                continue
            score = float(finished[-1])
        else:
            ev = evaluate(
                learner.policy, make_env(episode_steps), episodes=eval_episodes, seed=10_000 + 97 * seed
            )
            score = float(np.mean(ev.returns))
        curve.append({"method": name, "seed": seed, "steps": learner.total_steps, "return": score})
        if reached is None and score >= target:
            reached = learner.total_steps
            if not full:
                break
    steps = learner.total_steps
    row = {
        "method": name,
        "seed": seed,
        "steps_to_target": reached,
        "final_return": score,
        "best_return": max((c["return"] for c in curve), default=-np.inf),
        "real_steps": steps,
        "budget": budget,
        "target": target,
        "full": full,
        "cpu_s_per_step": cpu / steps,
        "wall_s_per_step": wall / steps,
    }
    return row, curve


def read_runs(folders: Sequence[Path], target: float | None = None) -> list[dict[str, Any]]:
    """The rows of ``runs.csv`` in each folder (runs made separately, e.g. one method each).

    ``target`` (None: each run's own): the steps to it are recounted from the folder's
    ``curves.csv``; a run that stopped at a lower target of its own cannot say, and raises."""
    rows = []
    for folder in folders:
        with open(Path(folder) / "runs.csv") as f:
            runs = list(csv.DictReader(f))
        curves: list[dict[str, str]] = []
        if target is not None:
            with open(Path(folder) / "curves.csv") as f:
                curves = list(csv.DictReader(f))
        for r in runs:
            r.setdefault("target", str(TARGET))  # rows written before these columns were
            r.setdefault("full", "False")
            r["seed"] = int(r["seed"])
            r["steps_to_target"] = int(r["steps_to_target"]) if r["steps_to_target"] else None
            for k in ("final_return", "best_return", "cpu_s_per_step", "wall_s_per_step", "target"):
                r[k] = float(r[k])
            for k in ("real_steps", "budget"):
                r[k] = int(r[k])
            r["full"] = r["full"] == "True"
            if target is not None and target != r["target"]:
                stopped = r["steps_to_target"] is not None and not r["full"]
                if stopped and target > r["target"]:
                    raise ValueError(
                        f"target: {r['method']} seed {r['seed']} in {folder} stopped at its target "
                        f"{r['target']:g}, so it cannot tell the steps to {target:g}"
                    )
                mine = [c for c in curves if c["method"] == r["method"] and int(c["seed"]) == r["seed"]]
                hits = [int(c["steps"]) for c in mine if float(c["return"]) >= target]
                r["steps_to_target"], r["target"] = (min(hits) if hits else None), target
            rows.append(r)
    return rows


def summarise(rows: Sequence[Mapping[str, Any]], target: float = TARGET) -> tuple[list[dict], str]:
    """One summary row per method (the median over the seeds that reached ``target``, the ratio
    against each model-free reference present) and the table as text."""
    methods = list(dict.fromkeys(r["method"] for r in rows))
    summary, refs = [], {}
    for name in methods:
        mine = sorted((r for r in rows if r["method"] == name), key=lambda r: r["seed"])
        hit = [r["steps_to_target"] for r in mine if r["steps_to_target"] is not None]
        if name in REFERENCES:
            # A seed that never reached the target counts its steps: the ratio is then a lower bound.
            counted = [
                r["real_steps"] if r["steps_to_target"] is None else r["steps_to_target"] for r in mine
            ]
            refs[name] = (float(np.median(counted)), len(hit) < len(mine))
        summary.append(
            {
                "method": name,
                "seeds": [r["seed"] for r in mine],
                "steps_per_seed": [r["steps_to_target"] for r in mine],
                "budget": max(r["budget"] for r in mine),
                "reached": f"{len(hit)}/{len(mine)}",
                "median_steps": float(np.median(hit)) if hit else None,
                "final_returns": [r["final_return"] for r in mine],
                "cpu_s_per_step": float(np.mean([r["cpu_s_per_step"] for r in mine])),
                "wall_s_per_step": float(np.mean([r["wall_s_per_step"] for r in mine])),
            }
        )
    cols = [ref for ref in REFERENCES if ref in refs]
    head = f"{'method':<20} {'budget':>7} {'reached':>7} {'steps per seed':>22} {'median':>7} "
    head += "".join(f"{'x vs ' + c:>10}" for c in cols)
    head += f" {'final per seed':>20} {'CPU s/step':>10} {'wall s/step':>11}"
    lines = [f"{ENV}, real steps to a return of {target:g} (torch 1 thread)", head]
    for s in summary:
        per_seed = " ".join("-" if v is None else str(v) for v in s["steps_per_seed"])
        median = "-" if s["median_steps"] is None else f"{s['median_steps']:.0f}"
        ratios = ""
        for c in cols:
            ref, bound = refs[c]
            mb = s["method"] in MODEL_BASED
            ratio = ref / s["median_steps"] if mb and s["median_steps"] else None
            s[f"x_vs_{c}"] = ratio
            s[f"x_vs_{c}_is_lower_bound"] = bool(ratio is not None and bound)
            # Reached on no seed within its budget while the reference did: at most ref / budget.
            upper = ref / s["budget"] if mb and s["median_steps"] is None and not bound else None
            s[f"x_vs_{c}_upper_bound"] = upper
            text = "-" if ratio is None else (">" if bound else "") + f"{ratio:.1f}"
            ratios += f"{text if upper is None else f'<{upper:.1f}':>10}"
        finals = " ".join(f"{v:.0f}" for v in s["final_returns"])
        lines.append(
            f"{s['method']:<20} {s['budget']:>7} {s['reached']:>7} {per_seed:>22} {median:>7} {ratios}"
            f" {finals:>20} {s['cpu_s_per_step']:>10.4f} {s['wall_s_per_step']:>11.4f}"
        )
    return summary, "\n".join(lines)


def _table(rows: list[dict], out: Path, target: float) -> None:
    summary, text = summarise(rows, target)
    print("\n" + text)
    write_csv(out / "summary.csv", summary)
    print(f"CSV: {out}/summary.csv (and runs.csv, curves.csv where run)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="smoke run: 1 seed, 100-step episodes")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="default 0 1 2 (quick: 0)")
    parser.add_argument(
        "--methods", nargs="+", default=None, help=f"subset of {list(METHODS)} (default: all but DynaPG)"
    )
    parser.add_argument(
        "--budget", type=int, default=None, help="real steps of each run (default per method)"
    )
    parser.add_argument("--target", type=float, default=TARGET)
    parser.add_argument("--eval-episodes", type=int, default=2, help="model-free evaluations")
    parser.add_argument("--full", action="store_true", help="run the whole budget past the target")
    parser.add_argument("--out", type=Path, default=None, help="folder for the CSVs (default runs/...)")
    parser.add_argument(
        "--merge", type=Path, nargs="+", default=None, help="only tabulate the runs.csv of these folders"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.merge:
        out = args.out or Path("runs") / "halfcheetah_mf_vs_mb"
        out.mkdir(parents=True, exist_ok=True)
        _table(read_runs(args.merge, args.target), out, args.target)
        return
    names = {m.lower(): m for m in METHODS}
    chosen = []
    for m in args.methods or [m for m in METHODS if m != "DynaPG"]:
        if m.lower() not in names:
            raise SystemExit(f"--methods: expected names among {list(METHODS)}, got {m!r}")
        chosen.append(names[m.lower()])
    seeds = args.seeds if args.seeds is not None else ([0] if args.quick else [0, 1, 2])
    out = args.out or Path("runs") / ("halfcheetah_mf_vs_mb" + ("_quick" if args.quick else ""))
    out.mkdir(parents=True, exist_ok=True)
    rows, curves = [], []
    for name in chosen:
        budget, every = METHODS[name][1:]
        overrides, episode = None, None
        if args.quick:
            budget, every, overrides = QUICK[name]
            episode = QUICK_EPISODE
        budget = args.budget or budget
        for seed in seeds:
            row, curve = run(
                name,
                seed,
                budget=budget,
                every=every,
                eval_episodes=args.eval_episodes,
                target=args.target,
                full=args.full,
                episode_steps=episode,
                overrides=overrides,
            )
            rows.append(row)
            curves.extend(curve)
            print(
                f"  {name} seed {seed}: steps to {args.target:g} {row['steps_to_target']}, final "
                f"{row['final_return']:.0f} after {row['real_steps']}, "
                f"{row['cpu_s_per_step']:.4f} CPU s/step, "
                f"curve {[round(c['return']) for c in curve]}",
                flush=True,
            )
            # After every run, so an interrupted bench keeps its rows.
            write_csv(out / "runs.csv", rows)
            write_csv(out / "curves.csv", curves)
    _table(rows, out, args.target)


if __name__ == "__main__":
    main()
