"""DAgger against behaviour cloning at equal expert labels and equal optimiser steps, on CartPole-v1.

Ross, Gordon & Bagnell 2011 (AISTATS), Sec. 3-4: a cloned policy's errors take it to states the
expert never visited, where it has no data, so its mistakes compound over the horizon (``T^2 eps``
against DAgger's ``T eps``). Here:

* the expert is the linearised cart-pole LQR gain (``mbpg.lq.dlqr`` on ``GymCartPoleModel.linearize``
  at the upright, ``Q = diag(1, 1, 10, 1)``, ``R = 1``) thresholded to CartPole-v1's two actions
  (push right when ``-K x > 0``); it balances for all 500 steps from every start tried;
* the learner is a fresh ``CategoricalMLPPolicy`` (64, 64, tanh; float32), seeded per run;
* labels are spent in episodes of at most ``--train-steps`` (200) steps; DAgger (``expert_first``:
  round 0 is one expert episode, every later round one episode of the learner, every visited state
  labelled by the expert) fits ``--epochs`` Adam epochs per round on the aggregate, warm-started;
* behaviour cloning at the same number of expert labels (the first ``N`` transitions of the
  expert's own ``--train-steps`` episodes, the first of which is DAgger's round 0) is fitted from a
  fresh policy **with at least as many Adam steps as DAgger took in all its rounds so far** (the
  previous session found that on the LQ problems DAgger's apparent win was only its extra steps);
  ``BC (one fit)`` also shows BC with just ``--epochs`` epochs, the uncontrolled comparison;
* every policy is evaluated (mode, 10 episodes) on the full 500-step CartPole-v1 from the same
  starts (``evaluate(seed=1000 * seed + 10_000)``, the starts DAgger's own evaluation uses).

Prints, per DAgger round, the mean expert labels and the mean (standard error over seeds) return
of each method; writes ``results.json`` under ``--output`` (default ``runs/dagger_vs_bc``).

    .venv/bin/python bench/dagger_vs_bc.py [--quick] [--seeds N] [--rounds R] [--output DIR]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from imitation.bc import BCConfig, BehaviorCloning  # noqa: E402
from imitation.dagger import DAgger, DAggerConfig  # noqa: E402
from imitation.demonstrations import Demonstrations, collect_demonstrations  # noqa: E402
from mbpg.lq import dlqr  # noqa: E402
from mbpg.models import GymCartPoleModel  # noqa: E402
from mbpg.policies import CategoricalMLPPolicy  # noqa: E402
from mbpg.rollout import evaluate  # noqa: E402

ENV = "CartPole-v1"
BATCH = 64


class CartPoleLQRExpert:
    """``a = 1`` (push right) when the LQR force ``-K x`` of the linearised cart-pole is positive."""

    name = "CartPoleLQR"

    def __init__(self) -> None:
        A, B = GymCartPoleModel().linearize(np.zeros(4), np.zeros(1))
        self.K, _ = dlqr(A, B, np.diag([1.0, 1.0, 10.0, 1.0]), np.array([[1.0]]))
        env = gym.make(ENV)
        self.observation_space, self.action_space = env.observation_space, env.action_space

    def act(self, obs, *, deterministic: bool = False) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        a = ((-(o.reshape(-1, 4) @ self.K.T))[:, 0] > 0).astype(np.int64)
        return a[0] if o.ndim == 1 else a

    def reset(self) -> None:
        pass


def first_labels(demos: Demonstrations, n: int) -> Demonstrations:
    """The first ``n`` transitions of ``demos`` (the last episode cut, and marked truncated)."""
    ends = np.cumsum(demos.episode_lengths)
    e = int(np.searchsorted(ends, n))  # episode holding transition n - 1
    lengths = demos.episode_lengths[: e + 1].copy()
    lengths[-1] -= int(ends[e] - n)
    terminated = demos.terminated[: e + 1].copy()
    if ends[e] != n:
        terminated[-1] = False
    return Demonstrations(
        demos.observations[:n],
        demos.actions[:n],
        demos.rewards[:n],
        lengths,
        terminated,
        demos.observation_space,
        demos.action_space,
        demos.name,
    )


def fresh_policy(seed: int) -> CategoricalMLPPolicy:
    env = gym.make(ENV)
    torch.manual_seed(seed)  # a script: the initial weights of each run are seeded here
    return CategoricalMLPPolicy(env.observation_space, env.action_space, dtype=torch.float32)


def bc_config(epochs: int, seed: int) -> BCConfig:
    return BCConfig(epochs=epochs, batch_size=BATCH, validation_fraction=0.0, patience=None, seed=seed)


def run_seed(seed: int, *, rounds: int, train_steps: int, epochs: int, eval_episodes: int) -> dict:
    expert = CartPoleLQRExpert()
    train_env = gym.make(ENV, max_episode_steps=train_steps)
    base = 1000 * seed
    dagger_policy = fresh_policy(base)
    cfg = DAggerConfig(
        rounds=rounds,
        episodes_per_round=1,
        beta_schedule="expert_first",
        eval_episodes=eval_episodes,
        seed=base,
    )
    result = DAgger(
        expert, dagger_policy, train_env, config=cfg, bc_config=bc_config(epochs, base), eval_env=ENV
    ).run()
    expert_demos = collect_demonstrations(
        expert, gym.make(ENV, max_episode_steps=train_steps), episodes=rounds + 1, seed=base
    )
    assert len(expert_demos) == (rounds + 1) * train_steps, "the expert should never fail"
    rows, cum_steps = [], 0
    for r in result.rounds:
        cum_steps += r.bc.optimizer_steps
        n = r.total_labels
        demos = first_labels(expert_demos, n)
        batches = math.ceil(n / BATCH)
        matched = {}
        for label, ep in (("bc_equal_steps", math.ceil(cum_steps / batches)), ("bc_one_fit", epochs)):
            policy = fresh_policy(base)
            metrics = BehaviorCloning(policy, bc_config(ep, base)).fit(demos)
            ev = evaluate(policy, ENV, episodes=eval_episodes, seed=base + 10_000)  # DAgger's starts
            matched[label] = (ev.mean, metrics.optimizer_steps)
        rows.append(
            {
                "round": r.round,
                "labels": n,
                "dagger": r.eval_return,
                "dagger_steps": cum_steps,
                "bc_equal_steps": matched["bc_equal_steps"][0],
                "bc_equal_steps_steps": matched["bc_equal_steps"][1],
                "bc_one_fit": matched["bc_one_fit"][0],
                "bc_one_fit_steps": matched["bc_one_fit"][1],
            }
        )
    return {"seed": seed, "rounds": rows}


def summarise(runs: list[dict]) -> list[dict]:
    out = []
    for i in range(len(runs[0]["rounds"])):
        rows = [run["rounds"][i] for run in runs]
        entry = {"round": i, "labels": float(np.mean([r["labels"] for r in rows]))}
        for key in ("dagger", "bc_equal_steps", "bc_one_fit"):
            vals = np.array([r[key] for r in rows])
            entry[key] = float(vals.mean())
            entry[key + "_se"] = float(vals.std(ddof=1) / np.sqrt(len(vals))) if len(vals) > 1 else 0.0
        for key in ("dagger_steps", "bc_equal_steps_steps", "bc_one_fit_steps"):
            entry[key] = float(np.mean([r[key] for r in rows]))
        entry["dagger_minus_bc"] = float(np.mean([r["dagger"] - r["bc_equal_steps"] for r in rows]))
        out.append(entry)
    return out


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="4 seeds, 5 rounds")
    parser.add_argument("--seeds", type=int, default=None)
    parser.add_argument("--rounds", type=int, default=None)
    parser.add_argument("--train-steps", type=int, default=200)
    parser.add_argument("--epochs", type=int, default=20)
    parser.add_argument("--eval-episodes", type=int, default=10)
    parser.add_argument("--output", type=Path, default=Path("runs/dagger_vs_bc"))
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    seeds = args.seeds or (4 if args.quick else 6)
    rounds = args.rounds or (5 if args.quick else 8)
    start = time.time()
    runs = [
        run_seed(
            s,
            rounds=rounds,
            train_steps=args.train_steps,
            epochs=args.epochs,
            eval_episodes=args.eval_episodes,
        )
        for s in range(seeds)
    ]
    table = summarise(runs)
    print(
        f"DAgger vs BC on {ENV}: {seeds} seeds, episodes of <= {args.train_steps} labelled steps, "
        f"{args.epochs} epochs per DAgger round; return over {args.eval_episodes} episodes of 500 steps "
        "(mean +- s.e. over seeds)"
    )
    print(
        f"{'round':>5} {'labels':>7} {'DAgger':>15} {'BC equal steps':>15} {'BC one fit':>15} "
        f"{'steps D/BC':>12}"
    )
    for e in table:
        print(
            f"{e['round']:>5} {e['labels']:>7.0f} "
            f"{e['dagger']:>8.1f} +-{e['dagger_se']:>5.1f} "
            f"{e['bc_equal_steps']:>8.1f} +-{e['bc_equal_steps_se']:>5.1f} "
            f"{e['bc_one_fit']:>8.1f} +-{e['bc_one_fit_se']:>5.1f} "
            f"{e['dagger_steps']:>6.0f}/{e['bc_equal_steps_steps']:<5.0f}"
        )
    later = [e["dagger_minus_bc"] for e in table[1:]]
    print(f"mean DAgger - BC(equal steps) over rounds 1..{len(table) - 1}: {np.mean(later):.1f}")
    print(f"wall time {time.time() - start:.0f} s")
    args.output.mkdir(parents=True, exist_ok=True)
    payload = {"args": {k: str(v) for k, v in vars(args).items()}, "summary": table, "runs": runs}
    (args.output / "results.json").write_text(json.dumps(payload, indent=1))
    return payload


if __name__ == "__main__":
    main()
