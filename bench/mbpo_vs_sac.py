"""MBPO (DynaPG with SAC inside) against SAC alone: real environment steps to a stated return.

Janner et al. 2019 (MBPO) trains SAC on short branched rollouts of a learned ensemble with many
gradient steps per real step; the claim worth checking is sample efficiency, real steps to reach a
return. Both sides use the same SAC (:func:`mbpg.learners.dyna.default_inner_learner`: ReLU 64-64
squashed Gaussian and twin critics, Adam 3e-4, batch 128, automatic entropy tuning towards -dim(A),
``learning_starts`` uniformly random steps); MBPO adds the ensemble (5 members of 200-200, refit
every 200 real steps), 400 one-step branches per real step from real states, a real/model ratio
of 0.5 in each minibatch, the task's known reward and termination
(:func:`mbpg.zoo.known_reward`, :func:`mbpg.zoo.known_termination`), and ``--updates`` SAC steps per
real step (SAC alone: one). Every ``--every`` real steps the deterministic policy (the squashed
mean) is evaluated on 5 episodes with fixed seeds; a run stops at the first evaluation whose mean
reaches ``--target``. Prints, per seed and on average, the real steps each needed (or ``>budget``),
with wall and CPU seconds, and the ratio of SAC's real steps to MBPO's.

    .venv/bin/python bench/mbpo_vs_sac.py                                  # InvertedPendulum-v5, 3 seeds
    .venv/bin/python bench/mbpo_vs_sac.py --seeds 1 --mbpo-budget 2000 --sac-budget 8000
    .venv/bin/python bench/mbpo_vs_sac.py --env Pendulum-v1 --target -300 --mbpo-budget 2500 --sac-budget 8000

Measured (2 shared cores, seeds run one at a time with ``--first-seed S --seeds 1``): on Pendulum-v1
to -300, MBPO took 1750, 1750 and 1250 real steps (seeds 0-2; 93-121 CPU s each), SAC alone 6000,
5750 and 5750 (47-64 CPU s): 3.7x fewer real steps on average. On InvertedPendulum-v5 to 900
(seed 0 only), neither reached it: MBPO within 3000 real steps, SAC within 15,000 (a separate run of
the same MBPO evaluated about 60 from 500 to 1500 real steps).
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import torch

from mbpg import zoo
from mbpg.learners import DynaPG, DynaPGConfig, EvalCallback
from mbpg.learners.dyna import default_inner_learner

SAC_OPTIONS = dict(hidden_sizes=(64, 64), batch_size=128, learning_starts=200)


def run(
    kind: str, env_id: str, seed: int, budget: int, args: argparse.Namespace
) -> tuple[int | None, float, float]:
    """Real steps at which the evaluation first reached the target (None: not within ``budget``),
    wall seconds and CPU seconds."""
    env = gym.make(env_id)
    torch.manual_seed(seed)
    updates = args.updates if kind == "MBPO" else 1
    inner = default_inner_learner(
        env.observation_space, env.action_space, seed=seed, gradient_steps=updates, **SAC_OPTIONS
    )
    if kind == "MBPO":
        config = DynaPGConfig(
            real_ratio=0.5, rollout_length=1, rollouts_per_step=400, model_train_freq=200, seed=seed
        )
        learner = DynaPG(
            inner,
            reward_fn=zoo.known_reward(env),
            termination_fn=zoo.known_termination(env),
            config=config,
        )
    else:
        learner = inner
    callback = EvalCallback(
        gym.make(env_id), every=args.every, episodes=5, seed=50_000 + seed, stop_at=args.target
    )
    wall, cpu = time.perf_counter(), time.process_time()
    learner.learn(env, total_steps=budget, progress=False, callback=callback)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    curve = ", ".join(f"{int(p['steps'])}: {p['return_mean']:.0f}" for p in callback.points)
    print(f"  {kind} seed {seed} evaluations (real steps: return): {curve}", flush=True)
    reached = [p["steps"] for p in callback.points if p["return_mean"] >= args.target]
    return (int(reached[0]) if reached else None), wall, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="InvertedPendulum-v5")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument(
        "--first-seed", type=int, default=0, help="seeds first-seed .. first-seed + seeds - 1"
    )
    parser.add_argument("--target", type=float, default=900.0, help="evaluation return to reach")
    parser.add_argument("--every", type=int, default=250, help="real steps between evaluations")
    parser.add_argument("--updates", type=int, default=10, help="MBPO's SAC steps per real step")
    parser.add_argument("--mbpo-budget", type=int, default=3000)
    parser.add_argument("--sac-budget", type=int, default=15_000)
    args = parser.parse_args()
    torch.set_num_threads(1)
    results: dict[str, list[tuple[int | None, float, float]]] = {"MBPO": [], "SAC": []}
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    for seed in seeds:
        for kind, budget in (("MBPO", args.mbpo_budget), ("SAC", args.sac_budget)):
            results[kind].append(run(kind, args.env, seed, budget, args))
            print(f"  {kind} seed {seed}: {results[kind][-1]}", flush=True)

    def shown(steps: int | None, budget: int) -> str:
        return f">{budget}" if steps is None else str(steps)

    print(
        f"{args.env}: real steps to an evaluation return >= {args.target:g} (5 episodes, every {args.every})"
    )
    side = f"{'wall s':>7} {'cpu s':>7}"
    header = f"{'seed':>4} | {'MBPO steps':>10} {side} | {'SAC steps':>9} {side}"
    print(header)
    print("-" * len(header))
    for i, seed in enumerate(seeds):
        (ms, mw, mc), (ss, sw, sc) = results["MBPO"][i], results["SAC"][i]
        print(
            f"{seed:4d} | {shown(ms, args.mbpo_budget):>10} {mw:7.0f} {mc:7.0f} | "
            f"{shown(ss, args.sac_budget):>9} {sw:7.0f} {sc:7.0f}"
        )
    mbpo = [r[0] for r in results["MBPO"]]
    sac = [r[0] for r in results["SAC"]]
    if None not in mbpo and None not in sac:
        m, s = statistics.fmean(mbpo), statistics.fmean(sac)
        print(f"mean | {m:10.0f} {'':7} {'':7} | {s:9.0f}   SAC/MBPO real steps: {s / m:.1f}x")
    else:
        print(
            f"reached: MBPO {sum(x is not None for x in mbpo)}/{args.seeds}, "
            f"SAC {sum(x is not None for x in sac)}/{args.seeds}"
        )


if __name__ == "__main__":
    main()
