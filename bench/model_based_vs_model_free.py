"""Model-based against model-free on Pendulum-v1: real steps to reach a mean return of -300.

Methods (each over the same seeds):

* PETS (:mod:`mbpg.learners.pets`, CEM with trajectory sampling on a probabilistic ensemble);
* DynaPG (:mod:`mbpg.learners.dyna`, MBPO-style: TD3 on real and 1-step branched model rollouts);
* BackpropThroughModel (:mod:`mbpg.learners.bptt`, analytic gradients through the ensemble);
* PPO (:mod:`mbpg.learners.ppo`, the Stable-Baselines3 zoo's Pendulum-v1 hyperparameters: 4 envs,
  n_steps 1024, GAE 0.95, gamma 0.9, 10 epochs, lr 1e-3, clip 0.2; gSDE off) with a larger budget.

Every ``eval_every`` real steps the policy is evaluated on ``eval_episodes`` fresh episodes
(deterministic, fixed seeds); "steps to -300" is the real-step count at the first evaluation with
mean return -300 or better, and a run stops there. PETS is judged by the episode its planner has
just played in the real environment (it acts without exploration noise once the ensemble is
fitted, and evaluating CEM on extra episodes would double its cost), as in bench/pets_pendulum.py.
Wall time per real step counts training only (the evaluations are excluded).
"Ratio" is PPO's median steps to -300 divided by the method's.

    .venv/bin/python bench/model_based_vs_model_free.py            # 3 seeds; 2,000 / 100,000 steps
    .venv/bin/python bench/model_based_vs_model_free.py --quick    # 1 seed; 600 / 16,384 steps
    .venv/bin/python bench/model_based_vs_model_free.py --methods dyna ppo --seeds 0 1 2
    .venv/bin/python bench/model_based_vs_model_free.py --merge runs/a runs/b   # one table of both
"""

from __future__ import annotations

import argparse
import csv
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from mbpg import zoo
from mbpg.results import write_csv
from mbpg.rollout import evaluate

TARGET = -300.0
ENV = "Pendulum-v1"


def _from(factory: Callable[[gym.Env, int], Any]) -> Callable[[int], Any]:
    """``seed -> learner`` from a pipeline/zoo factory, with torch seeded for the initialisation."""

    def make(seed: int) -> Any:
        torch.manual_seed(seed)
        return factory(gym.make(ENV), seed)

    return make


# The zoo's factories with its Pendulum-v1 settings (mbpg.zoo.HYPERPARAMS): the figures here are of
# the very learners `mbpg mf-vs-mb` runs. DynaPG: TD3 inner (64-64), 200 random steps, 10 updates per real
# step, real_ratio 0.5, 400 one-step branches per step, refit every 200 steps.
make_pets, make_dyna, make_bptt, make_ppo = (_from(f) for f in (zoo.pets, zoo.dyna, zoo.bptt, zoo.ppo))


# name -> (factory, budget, quick budget, evaluate every)
METHODS: dict[str, tuple[Callable[[int], Any], int, int, int]] = {
    "PETS": (make_pets, 2000, 600, 200),
    "DynaPG": (make_dyna, 2000, 600, 200),
    "BackpropThroughModel": (make_bptt, 2000, 600, 200),
    "PPO": (make_ppo, 100_000, 16_384, 4096),
}


def run(name: str, seed: int, budget: int, every: int, eval_episodes: int) -> tuple[dict, list[dict]]:
    factory = METHODS[name][0]
    learner = factory(seed)
    env = gym.make(ENV)
    train_time, reached, best, curve = 0.0, None, -np.inf, []
    while learner.total_steps < budget:
        start = time.perf_counter()
        result = learner.learn(env, total_steps=every, progress=False)
        train_time += time.perf_counter() - start
        if name == "PETS":
            finished = [u.episode_return_mean for u in result.updates if np.isfinite(u.episode_return_mean)]
            score = finished[-1] if finished else -np.inf
        else:
            ev = evaluate(learner.policy, gym.make(ENV), episodes=eval_episodes, seed=10_000 + 97 * seed)
            score = float(np.mean(ev.returns))
        best = max(best, score)
        curve.append({"method": name, "seed": seed, "steps": learner.total_steps, "return": score})
        if score >= TARGET:
            reached = learner.total_steps
            break
    row = {
        "method": name,
        "seed": seed,
        "steps_to_target": reached,
        "best_return": best,
        "real_steps": learner.total_steps,
        "ms_per_step": 1000 * train_time / learner.total_steps,
    }
    return row, curve


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 seed and small budgets")
    parser.add_argument("--seeds", type=int, nargs="+", default=None, help="default 0 1 2 (quick: 0)")
    parser.add_argument("--methods", nargs="+", default=None, help=f"subset of {list(METHODS)}")
    parser.add_argument("--eval-episodes", type=int, default=5)
    parser.add_argument("--out", type=Path, default=None, help="folder for the CSVs (default runs/...)")
    parser.add_argument(
        "--merge", type=Path, nargs="+", default=None, help="only tabulate the runs.csv of these folders"
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.merge:
        rows = read_runs(args.merge)
        out = args.out or Path("runs") / "model_based_vs_model_free"
        out.mkdir(parents=True, exist_ok=True)
        summarise(rows, sorted({r["seed"] for r in rows}), out)
        return
    names = {m.lower(): m for m in METHODS}
    chosen = list(METHODS) if args.methods is None else []
    for m in args.methods or []:
        if m.lower() not in names and m.lower() != "dyna":
            raise SystemExit(f"--methods: expected names among {list(METHODS)}, got {m!r}")
        chosen.append(names.get(m.lower(), "DynaPG"))
    seeds = args.seeds if args.seeds is not None else ([0] if args.quick else [0, 1, 2])
    out = args.out or Path("runs") / ("model_based_vs_model_free" + ("_quick" if args.quick else ""))
    out.mkdir(parents=True, exist_ok=True)
    rows, curves = [], []
    for name in chosen:
        _, budget, quick_budget, every = METHODS[name]
        for seed in seeds:
            row, curve = run(name, seed, quick_budget if args.quick else budget, every, args.eval_episodes)
            rows.append(row)
            curves.extend(curve)
            print(
                f"  {name} seed {seed}: steps to {TARGET:.0f} {row['steps_to_target']}, best "
                f"{row['best_return']:.0f}, {row['ms_per_step']:.1f} ms/step",
                flush=True,
            )
            write_csv(out / "runs.csv", rows)  # after every run, so an interrupted bench keeps its rows
    write_csv(out / "runs.csv", rows)
    write_csv(out / "curves.csv", curves)
    summarise(rows, seeds, out)


def read_runs(folders: list[Path]) -> list[dict]:
    """The rows of ``runs.csv`` in each folder (runs made separately, e.g. one method each)."""
    rows = []
    for folder in folders:
        with open(folder / "runs.csv") as f:
            for r in csv.DictReader(f):
                r["seed"] = int(r["seed"])
                r["steps_to_target"] = int(r["steps_to_target"]) if r["steps_to_target"] else None
                for k in ("best_return", "ms_per_step"):
                    r[k] = float(r[k])
                r["real_steps"] = int(r["real_steps"])
                rows.append(r)
    return rows


def summarise(rows: list[dict], seeds: list[int], out: Path) -> None:
    chosen = list(dict.fromkeys(r["method"] for r in rows))
    summary = []
    for name in chosen:
        mine = [r for r in rows if r["method"] == name]
        hit = [r["steps_to_target"] for r in mine if r["steps_to_target"] is not None]
        summary.append(
            {
                "method": name,
                "seeds_reached": f"{len(hit)}/{len(mine)}",
                "median_steps": float(np.median(hit)) if hit else None,
                "best_return": max(r["best_return"] for r in mine),
                "ms_per_step": float(np.mean([r["ms_per_step"] for r in mine])),
                "budget": max(r["real_steps"] for r in mine),
            }
        )
    ppo_row = next((s for s in summary if s["method"] == "PPO"), None)
    # PPO not reaching the target in its budget still bounds the ratio from below.
    ppo = None if ppo_row is None else (ppo_row["median_steps"] or ppo_row["budget"])
    below = ppo_row is not None and ppo_row["median_steps"] is None
    print(f"\nPendulum-v1, real steps to a mean return of {TARGET:.0f} (seeds {seeds}; torch 1 thread)")
    print(f"{'method':<22} {'reached':>8} {'median steps':>13} {'PPO ratio':>10} {'best':>7} {'ms/step':>8}")
    for s in summary:
        steps = s["median_steps"]
        ratio = ppo / steps if ppo is not None and steps else None
        s["ppo_ratio"] = ratio
        s["ppo_ratio_is_lower_bound"] = below and ratio is not None
        print(
            f"{s['method']:<22} {s['seeds_reached']:>8} "
            f"{'-' if steps is None else f'{steps:.0f}':>13} "
            f"{'-' if ratio is None else ('>' if below else '') + f'{ratio:.1f}x':>10} "
            f"{s['best_return']:>7.0f} {s['ms_per_step']:>8.1f}"
        )
    write_csv(out / "summary.csv", summary)
    print(f"CSV: {out}/summary.csv (and runs.csv, curves.csv where run)")


if __name__ == "__main__":
    main()
