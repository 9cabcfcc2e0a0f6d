"""Imitate then refine on InvertedPendulum-v5 (LQR expert): which hand-over settings keep PPO from
collapsing after behaviour cloning, and does BC then RL reach the expert's return sooner than RL from
scratch?

Entries, every seed on the same evaluation starts: RL from scratch (PPO, sigma 1, lr 3e-4), BC alone
(2 LQR episodes with 0.1 action noise), the LQR expert, and BC then RL under several hand-over settings:

* ``all``      — critic fitted on the demonstrations' returns, sigma 0.3, lr 1e-4;
* ``naive``    — none of it: a fresh critic, the learner's sigma 1, lr 3e-4 (what users of other
  libraries do: imitation #862, #781, SB3 #543 report collapse);
* ``all-std``, ``all-lr``, ``all-critic`` — ``all`` with sigma 1, lr 3e-4, or a fresh critic;
* ``all+kl``, ``naive+kl`` — plus PPO's KL penalty towards the clone (coef 1, decay 0.9 a update);
  ``naive+kl`` is the pipeline's default (:class:`ImitateRefineConfig`);
* ``naive-noise`` — ``naive`` cloned from noise-free demonstrations (a weaker clone; BC alone's row
  is from the noisy ones).

For each: the learner's environment steps to the expert's return (within 5%) and the lowest return
after the hand-over relative to BC's, per seed. ``--quick``: 1 seed, 12,288 steps, fewer variants.

``--bc-mpc`` measures issue 7's figure instead: behaviour cloning of the Pendulum-v1 swing-up MPC
(40 demonstrations) into a 64-64 ``DeterministicMLPPolicy`` and into a ``GaussianMLPPolicy``'s mean,
evaluated on 20 starts the demonstrations never saw, the same for MPC and clones (the computation of
tests/test_bc_pendulum_mpc.py, which asserts the deterministic clone is within 10% on 3 seeds).

    .venv/bin/python bench/imitate_refine.py [--quick] [--out runs/bench_imitate_refine]
    .venv/bin/python bench/imitate_refine.py --bc-mpc [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from imitation import Demonstrations  # noqa: E402
from mbpg.experiment import Comparison, compare  # noqa: E402
from pipelines.imitate_refine import (  # noqa: E402
    BC_ALONE,
    BC_RL,
    SCRATCH,
    ImitateRefineConfig,
    bc_factory,
    demos_filename,
    expert_factory,
    refine_factory,
    scratch_factory,
    summarise,
)

BASE = ImitateRefineConfig()


def _variant(
    critic: bool, std: float, lr: float, *, kl: float = 0.0, noise: float = 0.1
) -> ImitateRefineConfig:
    # Explicit settings (not relative to the pipeline's defaults, so a row's meaning never moves).
    return dataclasses.replace(
        BASE,
        pretrain_critic=critic,
        handover_std=std,
        refine_learning_rate=lr,
        anchor_kl_coef=kl,
        anchor_kl_decay=0.9,
        demo_noise=noise,
    )


VARIANTS = {
    "all": _variant(True, 0.3, 1e-4),
    "naive": _variant(False, 1.0, 3e-4),
    "all-std": _variant(True, 1.0, 1e-4),
    "all-lr": _variant(True, 0.3, 3e-4),
    "all-critic": _variant(False, 0.3, 1e-4),
    "all+kl": _variant(True, 0.3, 1e-4, kl=1.0),
    "naive+kl": _variant(False, 1.0, 3e-4, kl=1.0),
    "naive-noise": _variant(False, 1.0, 3e-4, noise=0.0),
}
QUICK_VARIANTS = ("naive+kl", "all")


def bc_of_mpc(seeds: list[int], *, demo_episodes: int = 40, eval_episodes: int = 20) -> None:
    """Issue 7's table: MPC return, clone returns and their gaps, per seed."""
    import gymnasium as gym

    from imitation import BCConfig, BehaviourCloning, collect_demonstrations
    from mbpg.policies import DeterministicMLPPolicy, GaussianMLPPolicy
    from mbpg.rollout import evaluate
    from planners import pendulum_swing_up_mpc

    env = gym.make("Pendulum-v1")
    mpc = pendulum_swing_up_mpc(observation_space=env.observation_space, action_space=env.action_space)
    print(f"{'seed':>4} {'MPC':>8} {'ms/step':>8} {'det MLP':>8} {'gap':>7} {'Gauss mean':>10} {'gap':>7}")
    for seed in seeds:
        t0 = time.process_time()
        demos = collect_demonstrations(mpc, "Pendulum-v1", episodes=demo_episodes, seed=seed)
        ms = 1000 * (time.process_time() - t0) / len(demos)
        eval_seed = 10_000 + seed
        expert = evaluate(mpc, "Pendulum-v1", episodes=eval_episodes, seed=eval_seed).mean
        row = [f"{seed:>4}", f"{expert:>8.1f}", f"{ms:>8.2f}"]
        for kind in ("det", "gauss"):
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(seed)
                if kind == "det":
                    policy = DeterministicMLPPolicy(
                        env.observation_space, env.action_space, hidden_sizes=(64, 64)
                    )
                else:
                    policy = GaussianMLPPolicy(env.observation_space, env.action_space, std=0.5)
            BehaviourCloning(policy, BCConfig(epochs=300, patience=30, batch_size=256, seed=seed)).fit(demos)
            ret = evaluate(policy, "Pendulum-v1", episodes=eval_episodes, seed=eval_seed).mean
            row += [
                f"{ret:>8.1f}" if kind == "det" else f"{ret:>10.1f}",
                f"{(ret - expert) / abs(expert):>+7.1%}",
            ]
        print(" ".join(row), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--budget", type=int, default=None)
    parser.add_argument("--seeds", type=int, nargs="+", default=None)
    parser.add_argument("--variants", nargs="+", default=None, choices=sorted(VARIANTS))
    parser.add_argument("--eval-episodes", type=int, default=3)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_imitate_refine"))
    parser.add_argument("--bc-mpc", action="store_true", help="issue 7: BC of the pendulum MPC")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.bc_mpc:
        bc_of_mpc(args.seeds or [0, 1, 2])
        return
    budget = args.budget or (12_288 if args.quick else 30_720)
    seeds = args.seeds or ([0] if args.quick else [0, 1, 2])
    variants = args.variants or (QUICK_VARIANTS if args.quick else tuple(VARIANTS))
    expert, expert_entry = "lqr", "expert (LQR)"
    cache = str(args.out)
    args.out.mkdir(parents=True, exist_ok=True)
    entries = {
        SCRATCH: functools.partial(scratch_factory, config=BASE),
        BC_ALONE: functools.partial(bc_factory, config=BASE, expert=expert, cache_dir=cache),
        expert_entry: functools.partial(expert_factory, expert=expert),
    }
    for name in variants:
        entries[f"{BC_RL} [{name}]"] = functools.partial(
            refine_factory, config=VARIANTS[name], expert=expert, cache_dir=cache
        )
    start = time.perf_counter()
    comparison = compare(
        entries,
        "InvertedPendulum-v5",
        seeds=seeds,
        budget=budget,
        eval_every=BASE.n_steps,
        eval_episodes=args.eval_episodes,
        runner="process",
        workers=args.workers,
        out_dir=args.out,
    )
    wall = time.perf_counter() - start
    demo_steps = {}
    for seed in seeds:
        path = args.out / demos_filename(expert, seed, BASE.demo_episodes, BASE.demo_noise)
        demo_steps[seed] = len(Demonstrations.load(path)) if path.is_file() else 0
    print(
        f"\nInvertedPendulum-v5, LQR expert, {BASE.demo_episodes} demonstration episodes, PPO budget "
        f"{budget:,}, seeds {seeds}, {args.eval_episodes} evaluation episodes every {BASE.n_steps} steps"
    )
    print(
        f"{'variant':>9} {'seed':>4} {'expert':>7} {'BC':>7} {'scratch':>8} {'refined':>8} "
        f"{'steps scratch':>13} {'steps refined':>13} {'min/BC-1':>9}"
    )
    lines = []
    for name in variants:
        curves = {
            SCRATCH: comparison.curves[SCRATCH],
            BC_ALONE: comparison.curves[BC_ALONE],
            BC_RL: comparison.curves[f"{BC_RL} [{name}]"],
            expert_entry: comparison.curves[expert_entry],
        }
        sub = Comparison("InvertedPendulum-v5", budget, curves)
        figures, faster, no_collapse = summarise(
            sub, VARIANTS[name], expert_entry=expert_entry, demo_steps=demo_steps
        )
        for f in figures:
            steps_s = "never" if f.steps_scratch is None else f"{f.steps_scratch:,}"
            steps_r = "never" if f.steps_refined is None else f"{f.steps_refined:,}"
            print(
                f"{name:>9} {f.seed:>4} {f.expert_return:>7.1f} {f.bc_return:>7.1f} {f.scratch_final:>8.1f} "
                f"{f.refined_final:>8.1f} {steps_s:>13} {steps_r:>13} {f.min_ratio:>+9.1%}"
            )
        worst = min(f.min_ratio for f in figures)
        lines.append(
            f"{name:>9}: faster on every seed {faster}, no collapse on every seed {no_collapse} "
            f"(worst min/BC-1 {worst:+.1%})"
        )
    print("\n".join(lines))
    print(f"demonstration steps per seed: {demo_steps}; wall {wall:.0f} s; curves in {args.out}")


if __name__ == "__main__":
    main()
