"""MBPO (DynaPG with SAC inside) against SAC alone: real environment steps to a stated return.

Janner et al. 2019 (MBPO) trains SAC on short branched rollouts of a learned ensemble with many
gradient steps per real step; the claim worth checking is sample efficiency, real steps to reach a
return. Both sides use the same SAC (:func:`mbpg.learners.dyna.default_inner_learner`:
ReLU ``--hidden``-``--hidden`` squashed Gaussian and twin critics, Adam 3e-4, gamma 0.99, tau
0.005, minibatch ``--batch``, ``--learning-starts`` uniformly random steps, the temperature fixed
at ``--alpha`` or, with ``--alpha 0``, tuned towards -dim(A)). MBPO adds the ensemble (5 members
of 200-200, refit every ``--train-freq`` real steps), 400 one-step branches per real step from
real states (the newest ``--model-buffer`` model transitions kept), a real share ``--real-ratio``
of each minibatch, the task's known reward and termination (:func:`mbpg.zoo.known_reward`,
:func:`mbpg.zoo.known_termination`), and ``--updates`` SAC steps per real step (SAC alone: one).
The defaults follow mbrl-lib's MBPO configuration for InvertedPendulum (``mbpo_inv_pendulum.yaml``:
alpha 0.3 fixed, batch 256, real ratio 0.05, refit every 250 steps, one epoch of model data,
10 updates per step) except the width: 64 rather than 256 on both sides, so a run stays within
minutes of one CPU core (``--hidden 256`` for mbrl-lib's).

Every ``--every`` real steps the deterministic policy (the squashed mean) is evaluated on 5
episodes with fixed seeds; a run stops at the first evaluation whose mean reaches ``--target``.
Prints each evaluation as it comes, then per seed the real steps each side needed (or
``>budget``), with wall and CPU seconds, and the ratio of SAC's mean real steps to MBPO's.
``--methods`` runs one side only; ``--first-seed S --seeds 1`` runs one seed (partial results
survive a long sweep).

    .venv/bin/python bench/mbpo_vs_sac.py                                  # InvertedPendulum-v5, 3 seeds
    .venv/bin/python bench/mbpo_vs_sac.py --quick                          # smoke test
    .venv/bin/python bench/mbpo_vs_sac.py --first-seed 1 --seeds 1 --methods SAC --hidden 256
    .venv/bin/python bench/mbpo_vs_sac.py --env Pendulum-v1 --target -300 --mbpo-budget 2500 \\
        --sac-budget 8000 --alpha 0 --batch 128 --real-ratio 0.5 --train-freq 200 --model-buffer 200000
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


def sac_options(args: argparse.Namespace, gradient_steps: int) -> dict:
    """The SAC settings both sides share (:class:`mbpg.learners.SACConfig` fields and the hidden sizes)."""
    options = dict(
        hidden_sizes=(args.hidden, args.hidden),
        batch_size=args.batch,
        learning_starts=args.learning_starts,
        gradient_steps=gradient_steps,
    )
    if args.alpha > 0:  # a fixed temperature (mbrl-lib's MBPO: 0.3 on InvertedPendulum)
        options.update(learn_alpha=False, initial_alpha=args.alpha)
    return options


def run(
    kind: str, env_id: str, seed: int, budget: int, args: argparse.Namespace
) -> tuple[int | None, float, float]:
    """Real steps at which the evaluation first reached the target (None: not within ``budget``),
    wall seconds and CPU seconds."""
    env = gym.make(env_id)
    torch.manual_seed(seed)
    updates = args.updates if kind == "MBPO" else 1
    inner = default_inner_learner(
        env.observation_space, env.action_space, seed=seed, **sac_options(args, updates)
    )
    if kind == "MBPO":
        config = DynaPGConfig(
            real_ratio=args.real_ratio,
            rollout_length=1,
            rollouts_per_step=400,
            model_train_freq=args.train_freq,
            model_buffer_size=args.model_buffer,
            seed=seed,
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

    def report(trained, metrics) -> bool:  # prints each evaluation as it comes (long runs)
        seen = len(callback.points)
        keep = callback(trained, metrics)
        if len(callback.points) > seen:
            point = callback.points[-1]
            print(f"    {kind} seed {seed} @ {int(point['steps'])}: {point['return_mean']:.0f}", flush=True)
        return keep

    wall, cpu = time.perf_counter(), time.process_time()
    learner.learn(env, total_steps=budget, progress=False, callback=report)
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
    parser.add_argument("--mbpo-budget", type=int, default=6000)
    parser.add_argument("--sac-budget", type=int, default=25_000)
    parser.add_argument(
        "--alpha", type=float, default=0.3, help="fixed SAC temperature; 0: tuned towards -dim(A)"
    )
    parser.add_argument("--hidden", type=int, default=64, help="width of SAC's two hidden layers")
    parser.add_argument("--batch", type=int, default=256, help="SAC minibatch")
    parser.add_argument("--learning-starts", type=int, default=200, help="uniformly random real steps")
    parser.add_argument("--real-ratio", type=float, default=0.05, help="MBPO's real share of a minibatch")
    parser.add_argument("--train-freq", type=int, default=250, help="real steps between model refits")
    parser.add_argument("--model-buffer", type=int, default=100_000, help="model transitions kept")
    parser.add_argument("--methods", nargs="+", choices=("MBPO", "SAC"), default=["MBPO", "SAC"])
    parser.add_argument("--quick", action="store_true", help="one seed, tiny budgets (a smoke test)")
    args = parser.parse_args()
    if args.quick:
        args.seeds, args.every, args.mbpo_budget, args.sac_budget = 1, 100, 300, 400
    if not args.alpha >= 0:
        raise ValueError(f"--alpha: expected a value >= 0 (0: tuned), got {args.alpha}")
    torch.set_num_threads(1)
    results: dict[str, list[tuple[int | None, float, float]]] = {"MBPO": [], "SAC": []}
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    for seed in seeds:
        for kind, budget in (("MBPO", args.mbpo_budget), ("SAC", args.sac_budget)):
            if kind not in args.methods:
                continue
            results[kind].append(run(kind, args.env, seed, budget, args))
            print(f"  {kind} seed {seed}: {results[kind][-1]}", flush=True)

    def cells(kind: str, i: int, budget: int, width: int) -> str:
        if kind not in args.methods:
            return f"{'-':>{width}} {'-':>7} {'-':>7}"
        steps, wall, cpu = results[kind][i]
        shown = f">{budget}" if steps is None else str(steps)
        return f"{shown:>{width}} {wall:7.0f} {cpu:7.0f}"

    alpha = "tuned towards -dim(A)" if args.alpha == 0 else f"fixed {args.alpha:g}"
    print(
        f"{args.env}: real steps to an evaluation return >= {args.target:g} (5 episodes, every "
        f"{args.every}); SAC {args.hidden}-{args.hidden}, batch {args.batch}, alpha {alpha}; MBPO "
        f"{args.updates} updates per real step, real ratio {args.real_ratio:g}, refit every {args.train_freq}"
    )
    side = f"{'wall s':>7} {'cpu s':>7}"
    header = f"{'seed':>4} | {'MBPO steps':>10} {side} | {'SAC steps':>9} {side}"
    print(header)
    print("-" * len(header))
    for i, seed in enumerate(seeds):
        print(f"{seed:4d} | {cells('MBPO', i, args.mbpo_budget, 10)} | {cells('SAC', i, args.sac_budget, 9)}")
    mbpo = [r[0] for r in results["MBPO"]]
    sac = [r[0] for r in results["SAC"]]
    if mbpo and sac and None not in mbpo and None not in sac:
        m, s = statistics.fmean(mbpo), statistics.fmean(sac)
        print(f"mean | {m:10.0f} {'':7} {'':7} | {s:9.0f}   SAC/MBPO real steps: {s / m:.1f}x")
    else:
        print(
            ", ".join(
                f"{kind} reached {sum(r[0] is not None for r in results[kind])}/{args.seeds}"
                for kind in args.methods
            )
        )


if __name__ == "__main__":
    main()
