"""Imitate then refine on several tasks, experts and refiners: does BC then RL beat its expert?

Each case is one :func:`pipelines.imitate_refine.run_imitate_refine` (RL from scratch, BC alone, BC
then RL and the expert, every seed on the same evaluation starts) and one row of the table: the
expert's, BC's, scratch's and BC then RL's final returns (mean over seeds), BC then RL's gain over
the expert, the median steps BC then RL needs to reach RL from scratch's final return (against the
budget) and the median steps RL from scratch itself needs to come within the same tolerance of its
own final return (a budget far past that makes "within a third of the budget" easy), the seeds on
which BC alone is already there (``BC>=``: nothing left to refine on them), and the pipeline's four
claims over seeds (faster to the expert's return, no collapse after the hand-over, ends 10% above
expert and BC, scratch's final within a third of the budget). CPU seconds of all jobs (children's
user + system time) beside the wall time.

Cases (``--cases``):

* ``pendulum-flawed-mpc-ppo``: Pendulum-v1, the task's default expert: the casadi MPC without its
  terminal energy term (it pushes at full torque forever from some starts near the bottom), 40 noisy
  demonstrations, PPO with RL Zoo's settings;
* ``pendulum-flawed-mpc-td3``: the same expert and demonstrations, TD3 as the refiner (the
  demonstrations go into its replay buffer);
* ``pendulum-flawed-mpc-td3-pretrained``: the same with 4,000 updates of TD3 on the demonstrations
  alone before its first environment step, the actor held (``demo_updates``);
* ``pendulum-flawed-mpc-sac``: the same with SAC (the demonstrations in its replay buffer, the
  critics' warm-up before the actor moves, the KL anchor decaying per gradient step);
* ``pendulum-weak-cem-ppo``: the same with CEM of a 10-step horizon and 30 samples on the exact model;
* ``pendulum-mpc-ppo``: the same with the strong casadi swing-up MPC (horizon 30) as the expert;
* ``inverted-pendulum-lqr-ppo``, ``inverted-pendulum-lqr-td3``: InvertedPendulum-v5 with the LQR
  expert (the clone starts at the maximum: only the hand-over without collapse can show);
* ``halfcheetah-mppi-td3``: HalfCheetah-v5 with a short-horizon MPPI on the simulator (long).

``--bc-mpc`` measures behaviour cloning of the Pendulum-v1 swing-up MPC alone (40 demonstrations)
into a 64-64 ``DeterministicMLPPolicy`` and a ``GaussianMLPPolicy``'s mean on 20 unseen starts.

    .venv/bin/python bench/imitate_refine.py [--quick] [--cases pendulum-weak-cem-ppo ...]
    .venv/bin/python bench/imitate_refine.py --bc-mpc [--seeds 0 1 2]
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from pipelines.imitate_refine import SCRATCH, ImitateRefineConfig, run_imitate_refine  # noqa: E402


@dataclass(frozen=True)
class Case:
    env_id: str
    expert: str
    refiner: str
    budget: int
    quick_budget: int
    expert_options: dict[str, Any] | None = None
    kwargs: dict[str, Any] = field(default_factory=dict)


CASES = {
    "pendulum-flawed-mpc-ppo": Case("Pendulum-v1", "mpc", "ppo", 40_960, 20_480),
    "pendulum-flawed-mpc-td3": Case("Pendulum-v1", "mpc", "td3", 15_000, 6_000),
    "pendulum-flawed-mpc-td3-pretrained": Case(
        "Pendulum-v1", "mpc", "td3", 15_000, 6_000, kwargs={"config": ImitateRefineConfig(demo_updates=4000)}
    ),
    "pendulum-flawed-mpc-sac": Case("Pendulum-v1", "mpc", "sac", 15_000, 6_000),
    "pendulum-weak-cem-ppo": Case(
        "Pendulum-v1",
        "cem",
        "ppo",
        40_960,
        20_480,
        expert_options={"horizon": 10, "num_samples": 30, "num_elites": 3, "iterations": 3},
    ),
    "pendulum-mpc-ppo": Case("Pendulum-v1", "mpc", "ppo", 40_960, 20_480, expert_options={}),
    "inverted-pendulum-lqr-ppo": Case("InvertedPendulum-v5", "lqr", "ppo", 30_720, 12_288),
    "inverted-pendulum-lqr-td3": Case("InvertedPendulum-v5", "lqr", "td3", 20_000, 6_000),
    "halfcheetah-mppi-td3": Case("HalfCheetah-v5", "mppi", "td3", 100_000, 10_000),
}
DEFAULT_CASES = ("pendulum-flawed-mpc-ppo", "pendulum-mpc-ppo", "inverted-pendulum-lqr-ppo")


def _children_cpu() -> float:
    ru = resource.getrusage(resource.RUSAGE_CHILDREN)
    return ru.ru_utime + ru.ru_stime


def run_case(name: str, case: Case, *, seeds: list[int], quick: bool, out: Path, workers: int) -> str:
    budget = case.quick_budget if quick else case.budget
    wall, cpu = time.perf_counter(), _children_cpu()
    result = run_imitate_refine(
        out / name,
        env_id=case.env_id,
        expert=None if case.expert_options is None else case.expert,
        expert_options=case.expert_options,
        refiner=case.refiner,
        budget=budget,
        seeds=seeds,
        runner="process",
        workers=workers,
        progress=False,
        **case.kwargs,
    )
    wall, cpu = time.perf_counter() - wall, _children_cpu() - cpu
    print(result.table(), flush=True)
    f = result.seeds
    median = _median_steps([s.steps_refined_to_scratch_final for s in f])
    # How long RL from scratch itself takes to come within the tolerance of its own final return: a
    # budget far beyond it makes "within a third of the budget" easy for any start.
    scratch_curves = result.comparison.curves[SCRATCH]
    own = _median_steps([scratch_curves[s.seed].steps_to(s.scratch_target) for s in f])
    # Seeds where BC alone is already within the tolerance of scratch's final: nothing to refine there.
    trivial = sum(s.bc_return >= s.scratch_target for s in f)

    def mean(attr: str) -> float:
        return float(np.mean([getattr(s, attr) for s in f]))

    return (
        f"{name:<26} {result.expert:<16} {result.refiner:<5} {budget:>7,} {mean('expert_return'):>8.1f} "
        f"{mean('bc_return'):>8.1f} {mean('scratch_final'):>8.1f} {mean('refined_final'):>8.1f} "
        f"{mean('gain_over_expert'):>+8.1%} {median:>12} {own:>12} {trivial:>4} "
        f"{result.faster!s:>6} {result.no_collapse!s:>6} "
        f"{result.beats_expert!s:>6} {result.third_of_steps!s:>6} {cpu:>7.0f} {wall:>6.0f}"
    )


def _median_steps(steps: list[int | None]) -> str:
    reached = [s for s in steps if s is not None]
    if len(reached) < len(steps):
        return f"{len(reached)}/{len(steps)} seeds"
    return f"{np.median(reached):,.0f}"


def bc_of_mpc(seeds: list[int], *, demo_episodes: int = 40, eval_episodes: int = 20) -> None:
    """Issue 7's table: MPC return, clone returns and their gaps, per seed."""
    import gymnasium as gym

    from imitation import BCConfig, BehaviorCloning, collect_demonstrations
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
            BehaviorCloning(policy, BCConfig(epochs=300, patience=30, batch_size=256, seed=seed)).fit(demos)
            ret = evaluate(policy, "Pendulum-v1", episodes=eval_episodes, seed=eval_seed).mean
            row += [
                f"{ret:>8.1f}" if kind == "det" else f"{ret:>10.1f}",
                f"{(ret - expert) / abs(expert):>+7.1%}",
            ]
        print(" ".join(row), flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1 seed, smaller budgets")
    parser.add_argument("--cases", nargs="+", default=None, choices=sorted(CASES))
    parser.add_argument("--seeds", type=int, nargs="+", default=None)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("runs/bench_imitate_refine"))
    parser.add_argument("--bc-mpc", action="store_true", help="behaviour cloning of the pendulum MPC alone")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.bc_mpc:
        bc_of_mpc(args.seeds or [0, 1, 2])
        return
    seeds = args.seeds or ([0] if args.quick else [0, 1, 2])
    rows = [
        run_case(name, CASES[name], seeds=seeds, quick=args.quick, out=args.out, workers=args.workers)
        for name in (args.cases or DEFAULT_CASES)
    ]
    print(f"\nseeds {seeds}; returns are means over seeds of the last evaluation")
    print(
        f"{'case':<26} {'expert':<16} {'RL':<5} {'budget':>7} {'expert':>8} {'BC':>8} {'scratch':>8} "
        f"{'BC+RL':>8} {'vs exp.':>8} {'to scratch':>12} {'scr. itself':>12} {'BC>=':>4} {'faster':>6} "
        f"{'no col':>6} {'beats':>6} "
        f"{'third':>6} {'cpu s':>7} {'wall s':>6}"
    )
    print("\n".join(rows))


if __name__ == "__main__":
    main()
