"""Apprenticeship learning (Abbeel & Ng 2004) on their gridworld, and on a linear-quadratic task.

Three tables:

1. Convergence: the (1 - gamma)-normalised distance from the expert's feature expectations to the
   convex hull of the learned policies' (the paper's Fig. 3 measure) after i iterations, for the
   projection and the max-margin methods, with exact expert feature expectations; mean over reward
   seeds; and the learned mixture's / the single closest policy's value under the hidden true
   reward, relative to the expert's.
2. Expert trajectories: the same values when ``mu_E`` is the Monte Carlo estimate from ``m``
   expert trajectories (the paper's Fig. 4 axis), m = 1, 2, 5, 10, 30, 100.
3. Linear-quadratic: the NAC cart-pole linearisation (``mbpg/LinearQuadratic-v0`` preset
   "cartpole"), features ``-(x_i^2, u^2)``, expert = LQR of the true cost; the cost of the learned
   mixture and of the closest single controller relative to the expert's, per method.

    .venv/bin/python bench/apprenticeship_gridworld.py --quick   # 32x32 grid, 64 macrocells of 4x4
    .venv/bin/python bench/apprenticeship_gridworld.py           # the paper's 128x128, 16x16 macrocells

Writes nothing unless ``--out DIR`` (a JSON of every number) is given.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch

from imitation.apprenticeship import (
    Apprenticeship,
    ApprenticeshipConfig,
    LQRSolver,
    TabularSolver,
    monte_carlo_feature_expectations,
)
from imitation.demonstrations import Demonstrations, SpaceSpec
from mbpg import lq
from mbpg.envs import linear_quadratic_preset
from mbpg.envs.apprenticeship_gridworld import ApprenticeshipGridworldEnv
from planners.tabular import TabularModel, ValueIteration, feature_expectations, sample_trajectories

torch.set_num_threads(1)


def table(title: str, rows: list[dict]) -> None:
    print(f"\n{title}")
    cols = list(rows[0])
    cells = [[f"{r[c]:.4g}" if isinstance(r[c], float) else str(r[c]) for c in cols] for r in rows]
    widths = [max(len(c), *(len(row[i]) for row in cells)) for i, c in enumerate(cols)]
    print("  ".join(c.rjust(w) for c, w in zip(cols, widths, strict=True)))
    for row in cells:
        print("  ".join(v.rjust(w) for v, w in zip(row, widths, strict=True)))


def world(size: int, macrocell: int, reward_seed: int):
    env = ApprenticeshipGridworldEnv(size=size, macrocell=macrocell, reward_seed=reward_seed)
    model = TabularModel.from_env(env)
    expert = ValueIteration(model, env.reward_table)
    return env, model, expert, feature_expectations(model, expert.policy)


def run(model, mu_E, method: str, iterations: int, seed: int):
    cfg = ApprenticeshipConfig(method=method, epsilon=0.0, max_iterations=iterations, seed=seed)
    start = time.perf_counter()
    result = Apprenticeship(TabularSolver(model, tolerance=1e-4), cfg).fit(mu_E)
    return result, time.perf_counter() - start


def demonstrations(model, env, policy, m: int, rng) -> Demonstrations:
    states, actions = sample_trajectories(model, policy, episodes=m, horizon=env.horizon, rng=rng)
    return Demonstrations(
        observations=states.ravel(),
        actions=actions.ravel(),
        rewards=env.reward_table[states.ravel()],
        episode_lengths=np.full(m, env.horizon),
        terminated=np.zeros(m, dtype=bool),
        observation_space=SpaceSpec.of(env.observation_space),
        action_space=SpaceSpec.of(env.action_space),
        name="value-iteration expert",
    )


def convergence(args, out: dict) -> None:
    checkpoints = [i for i in (0, 1, 2, 3, 5, 10, 15, 20, 30, 40) if i <= args.iterations]
    rows, raw = [], {}
    for method in ("projection", "max_margin"):
        curves, proj, mix, best, times = [], [], [], [], []
        for reward_seed in range(args.seeds):
            env, model, expert, mu_E = world(args.size, args.macrocell, reward_seed)
            result, seconds = run(model, mu_E, method, args.iterations, seed=reward_seed)
            v_E = float(mu_E @ env.true_weights)
            curves.append(result.distances * (1 - env.discount))
            proj.append(result.projection_distances * (1 - env.discount))
            mix.append(result.mixture_value(env.true_weights) / v_E)
            best.append(float(result.feature_expectations[result.best_index] @ env.true_weights) / v_E)
            times.append(seconds)
        curve = np.mean(curves, axis=0)
        row = {"method": method}
        row.update({f"i={i}": float(curve[i]) for i in checkpoints})
        row.update(
            {
                "mix/expert": float(np.mean(mix)),
                "best/expert": float(np.mean(best)),
                "s/run": float(np.mean(times)),
            }
        )
        rows.append(row)
        if method == "projection":
            own = np.mean(proj, axis=0)
            rows.append(
                {
                    "method": "  (projection's own |mu_E - mu_bar|)",
                    **{f"i={i}": float(own[i]) for i in checkpoints},
                    "mix/expert": "",
                    "best/expert": "",
                    "s/run": "",
                }
            )
        raw[method] = {"distances": [c.tolist() for c in curves], "mix": mix, "best": best, "seconds": times}
    out["convergence"] = raw
    table(
        f"1. (1-gamma)*||mu_E - closest mixture|| after i iterations, {args.size}x{args.size} grid, "
        f"{(args.size // args.macrocell) ** 2} macrocells, exact mu_E, mean of {args.seeds} reward seeds",
        rows,
    )


def trajectories(args, out: dict) -> None:
    rows, raw = [], {}
    for m in args.m:
        for method in ("projection", "max_margin"):
            mix, best, err = [], [], []
            for seed in range(args.m_seeds):
                env, model, expert, mu_exact = world(args.size, args.macrocell, seed)
                demos = demonstrations(model, env, expert.policy, m, np.random.default_rng(1000 + seed))
                mu_E = monte_carlo_feature_expectations(demos, env.features, discount=env.discount)
                result, _ = run(model, mu_E, method, args.m_iterations, seed=seed)
                v_E = float(mu_exact @ env.true_weights)
                mix.append(result.mixture_value(env.true_weights) / v_E)
                best.append(float(result.feature_expectations[result.best_index] @ env.true_weights) / v_E)
                err.append(float(np.linalg.norm(mu_E - mu_exact) * (1 - env.discount)))
            rows.append(
                {
                    "m": m,
                    "method": method,
                    "(1-g)|mu_E^ - mu_E|": float(np.mean(err)),
                    "mix/expert": float(np.mean(mix)),
                    "min mix/expert": float(np.min(mix)),
                    "best/expert": float(np.mean(best)),
                }
            )
            raw[f"{m}/{method}"] = {"mix": mix, "best": best, "estimate_error": err}
    out["trajectories"] = raw
    table(
        f"2. true value (uniform start) of the learned policies relative to the expert's, mu_E from m expert "
        f"trajectories of {ApprenticeshipGridworldEnv().horizon} steps, {args.m_iterations} iterations, "
        f"mean of {args.m_seeds} seeds (reward and trajectories)",
        rows,
    )


def linear_quadratic(args, out: dict) -> None:
    d = linear_quadratic_preset("cartpole")
    A, B, Q, R, gamma = d["A"], d["B"], d["Q"], d["R"], d["discount"]
    solver = LQRSolver(A, B, discount=gamma, init_mean=d["init_mean"], init_cov=d["init_cov"])
    c = np.concatenate([np.diag(Q), np.diag(R)])
    expert = solver(c / np.linalg.norm(c))

    def cost(K):
        return lq.linear_policy_cost(A, B, Q, R, K, discount=gamma, init_cov=d["init_cov"])

    J_E = cost(expert.policy.K)
    rows, raw = [], {}
    variants = {
        "max_margin, w >= 0": ApprenticeshipConfig(method="max_margin", nonnegative_weights=True),
        "max_margin": ApprenticeshipConfig(method="max_margin"),
        "projection": ApprenticeshipConfig(method="projection"),
    }
    for name, cfg in variants.items():
        mix, best, iters, seconds = [], [], [], []
        for seed in range(args.lq_seeds):
            cfg_s = dataclasses.replace(cfg, epsilon=1e-6, max_iterations=30, seed=seed)
            start = time.perf_counter()
            result = Apprenticeship(solver, cfg_s).fit(expert.feature_expectations)
            seconds.append(time.perf_counter() - start)
            costs = np.array([cost(p.K) for p in result.policies])
            mix.append(float(result.mixture_weights @ costs / J_E))
            best.append(float(costs[result.best_index] / J_E))
            iters.append(result.iterations)
        rows.append(
            {
                "method": name,
                "mix cost/expert": float(np.mean(mix)),
                "worst mix": float(np.max(mix)),
                "best single/expert": float(np.mean(best)),
                "worst single": float(np.max(best)),
                "iterations": float(np.mean(iters)),
                "s/run": float(np.mean(seconds)),
            }
        )
        raw[name] = {"mix": mix, "best": best, "iterations": iters}
    out["linear_quadratic"] = {"expert_cost": J_E, **raw}
    table(
        f"3. LQ cart-pole (4 states, 1 input, gamma {gamma}), phi = -(x_i^2, u^2), LQR inner solver: cost "
        f"relative to the expert's ({J_E:.4g}), {args.lq_seeds} seeds of w_0, 30 iterations",
        rows,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="32x32 grid, fewer seeds and iterations")
    parser.add_argument("--out", type=Path, default=None, help="folder for a JSON of the results")
    args = parser.parse_args()
    if args.quick:
        args.size, args.macrocell, args.seeds, args.iterations, args.lq_seeds = 32, 4, 3, 20, 3
        args.m_seeds, args.m_iterations = 3, 20
    else:  # the paper's world: a run of 30 iterations takes about a minute
        args.size, args.macrocell, args.seeds, args.iterations, args.lq_seeds = 128, 16, 3, 30, 5
        args.m_seeds, args.m_iterations = 2, 20
    args.m = [1, 2, 5, 10, 30, 100]
    out: dict = {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}}
    start = time.perf_counter()
    convergence(args, out)
    trajectories(args, out)
    linear_quadratic(args, out)
    print(f"\ntotal {time.perf_counter() - start:.0f} s")
    if args.out is not None:
        args.out.mkdir(parents=True, exist_ok=True)
        (args.out / "apprenticeship_gridworld.json").write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
