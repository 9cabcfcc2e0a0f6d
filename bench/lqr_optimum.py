"""eNAC, natural PG and GPOMDP (optimal baseline) against the Riccati optimum on the LQR presets.

For each learner, preset and seed: train a linear-Gaussian policy ``u = W x + sigma z`` on
``mbpg/LinearQuadratic-v0`` and, after every update, measure the *exact* cost of its mean action
``u = W x`` (``sigma -> 0``: the deterministic gain ``K = -W``) with the closed form
:func:`mbpg.lq.linear_policy_cost` over the infinite discounted horizon, with the preset's process
noise and start distribution: the objective whose optimum is the Riccati cost ``env.optimal_cost()``.
Reported: the iterations and environment steps until that cost is at most ``TARGET`` (1.05) times
the optimum, median over the seeds that got there (and how many did), the best ratio reached, and
the final sigma. The learners themselves see only sampled ``horizon``-step episodes with
exploration noise (and actions clipped to the preset's bound), never the closed forms.

Starts: the scalar preset from ``K = 0`` (cost 2.95 x optimal); the cart-pole, open-loop unstable,
from the LQR gain of the *wrong* costs ``Q = I, R = 1`` (stabilising, cost 2.08 x optimal).

    .venv/bin/python bench/lqr_optimum.py            # 3 seeds (--seeds 0 1 2 3 4 for 5)
    .venv/bin/python bench/lqr_optimum.py --quick    # 2 seeds, smaller budgets
"""

from __future__ import annotations

import argparse
import dataclasses
import statistics
import time

import gymnasium as gym
import numpy as np
import torch

import mbpg.envs  # noqa: F401  (registers the ids)
from mbpg import lq
from mbpg.learners.enac import ENAC, ENACConfig
from mbpg.learners.likelihood_ratio import GPOMDP, LikelihoodRatioConfig
from mbpg.learners.natural import NaturalPG, NaturalPGConfig

TARGET = 1.05
ENV_ID = "mbpg/LinearQuadratic-v0"
LEARNERS = {"eNAC": ENAC, "NaturalPG": NaturalPG, "GPOMDP": GPOMDP, "GPOMDP-fixed-sigma": GPOMDP}

# Per preset: initial exploration std, iteration budget, and each learner's configuration (tuned by
# hand on seeds 100 and 101, reported on seeds 0-2). The discount is the preset's.
SETTINGS = {
    "scalar": dict(
        std=1.0,
        iterations=300,
        configs={
            "eNAC": ENACConfig(batch_episodes=20, max_kl=0.05, discount=0.95),
            "NaturalPG": NaturalPGConfig(batch_episodes=20, max_kl=0.05, discount=0.95),
            "GPOMDP": LikelihoodRatioConfig(
                batch_episodes=20, baseline="optimal", optimizer="adam", learning_rate=0.05, discount=0.95
            ),
            "GPOMDP-fixed-sigma": LikelihoodRatioConfig(
                batch_episodes=20, baseline="optimal", optimizer="adam", learning_rate=0.05, discount=0.95
            ),
        },
    ),
    "cartpole": dict(
        std=2.0,
        iterations=300,
        configs={
            "eNAC": ENACConfig(batch_episodes=20, max_kl=0.05, discount=0.99),
            "NaturalPG": NaturalPGConfig(batch_episodes=20, max_kl=0.05, discount=0.99),
            "GPOMDP": LikelihoodRatioConfig(
                batch_episodes=20, baseline="optimal", optimizer="adam", learning_rate=0.5, discount=0.99
            ),
            "GPOMDP-fixed-sigma": LikelihoodRatioConfig(
                batch_episodes=20, baseline="optimal", optimizer="adam", learning_rate=0.5, discount=0.99
            ),
        },
    ),
}


def initial_gain(env) -> np.ndarray:
    p = env.unwrapped.problem
    if p.state_dim == 1:
        return np.zeros((1, 1))
    return lq.dlqr(p.A, p.B, np.eye(p.state_dim), np.eye(p.action_dim), discount=p.discount)[0]


def mean_action_ratio(env, policy) -> float:
    """Exact infinite-horizon cost of ``u = W x`` over the Riccati-optimal cost (inf if unstable)."""
    base = env.unwrapped
    try:
        return base.policy_cost(-policy.gain) / base.optimal_cost()
    except ValueError:
        return float("inf")


def run(preset: str, name: str, seed: int, iterations: int) -> dict:
    from mbpg.policies import LinearGaussianPolicy

    setting = SETTINGS[preset]
    env = gym.make(ENV_ID, preset=preset)
    # "-fixed-sigma": log sigma is not a parameter (the vanilla gradient otherwise shrinks it first).
    policy = LinearGaussianPolicy(
        env.observation_space,
        env.action_space,
        gain=-initial_gain(env),
        std=setting["std"],
        learn_std=not name.endswith("-fixed-sigma"),
    )
    config = setting["configs"][name]
    config = dataclasses.replace(config, seed=seed, num_envs=config.batch_episodes)
    learner = LEARNERS[name](policy, config)
    record = {"iterations": None, "steps": None, "best": mean_action_ratio(env, policy)}

    def callback(lrn, metrics) -> bool:
        ratio = mean_action_ratio(env, lrn.policy)
        record["best"] = min(record["best"], ratio)
        if ratio <= TARGET and record["iterations"] is None:
            record["iterations"], record["steps"] = metrics.iteration, metrics.steps
            return False
        return metrics.iteration < iterations

    start = time.perf_counter()
    steps_per_batch = config.batch_episodes * env.unwrapped.horizon
    learner.learn(env, total_steps=iterations * steps_per_batch, callback=callback, progress=False)
    record["std"] = float(policy.std.mean())
    record["seconds"] = time.perf_counter() - start
    return record


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="2 seeds and a third of the budget")
    parser.add_argument("--seeds", type=int, nargs="*", default=None, help="seeds (default 0-2, quick 0-1)")
    parser.add_argument("--presets", nargs="*", default=list(SETTINGS))
    parser.add_argument("--learners", nargs="*", default=list(LEARNERS), choices=list(LEARNERS))
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = args.seeds if args.seeds is not None else ([0, 1] if args.quick else [0, 1, 2])
    header = (
        f"{'preset':9s} {'learner':18s} {'reached':>8s} {'iters (med)':>11s} {'steps (med)':>12s} "
        f"{'best ratio':>10s} {'final sigma':>11s} {'s/run':>6s}"
    )
    print(f"target: exact mean-action cost <= {TARGET} x Riccati optimum; seeds {seeds}")
    print(header)
    print("-" * len(header))
    for preset in args.presets:
        budget = SETTINGS[preset]["iterations"] // (3 if args.quick else 1)
        for name in args.learners:
            rows = [run(preset, name, seed, budget) for seed in seeds]
            hit = [r for r in rows if r["iterations"] is not None]
            iters = f"{statistics.median(r['iterations'] for r in hit):.0f}" if hit else "-"
            steps = f"{statistics.median(r['steps'] for r in hit):.0f}" if hit else "-"
            best = statistics.median(r["best"] for r in rows)
            sigma = statistics.median(r["std"] for r in rows)
            secs = statistics.mean(r["seconds"] for r in rows)
            print(
                f"{preset:9s} {name:18s} {len(hit):>4d}/{len(rows):<3d} {iters:>11s} {steps:>12s} "
                f"{best:>10.4f} {sigma:>11.3g} {secs:>6.1f}",
                flush=True,
            )
    budgets = ", ".join(f"{p} {s['iterations']} iterations" for p, s in SETTINGS.items())
    print(f"budget: {budgets}{' / 3 (quick)' if args.quick else ''}")
    for preset, setting in SETTINGS.items():
        for name, config in setting["configs"].items():
            print(f"{preset} {name}: std0={setting['std']} {config}")


if __name__ == "__main__":
    main()
