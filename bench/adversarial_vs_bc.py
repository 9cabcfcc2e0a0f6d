"""GAIL and AIRL against behaviour cloning at 1, 4 and 16 expert trajectories (Ho & Ermon 2016, Fig. 1).

Ho & Ermon's finding: behaviour cloning needs many trajectories (its errors compound on states the
expert never visited), GAIL reaches the expert's return from few. Here, on

* ``CartPole-v1``: the expert is the linearised cart-pole LQR gain (``mbpg.lq.dlqr`` on
  ``GymCartPoleModel.linearize`` at the upright, ``Q = diag(1, 1, 10, 1)``, ``R = 1``) thresholded to
  the two actions (push right when ``-K x > 0``), the expert of ``bench/dagger_vs_bc.py``; policy
  ``CategoricalMLPPolicy`` (64, 64);
* ``InvertedPendulum-v5`` (MuJoCo): the expert is :func:`pipelines.experts.make_expert`'s ``"lqr"``
  (LQR on the simulator linearised at the upright); policy ``GaussianMLPPolicy`` (64, 64), ``std`` 1;

for each seed, 16 expert episodes are demonstrated (deterministic expert, starts seeded ``1000 +
seed``, saved as ``demos_seed<seed>.npz`` under the output) and the first 1, 4 or 16 used by

* ``BC``: :class:`imitation.BehaviorCloning` (Adam, up to 200 epochs, early stopping on a 10% split,
  patience 20);
* ``GAIL``: :class:`imitation.GAIL` (reward ``-log(1 - D)``) with PPO as the generator;
* ``AIRL``: :class:`imitation.AIRL` (reward ``f - log pi``) with PPO as the generator;

the adversarial ones for ``--steps`` environment steps (CartPole 15,000, InvertedPendulum 30,000;
PPO ``n_steps`` 512 / 1024, 10 epochs, minibatch 64, learning rate 1e-3 / 3e-4). Every policy is
evaluated by its mode on 10 episodes (starts seeded ``10_000 + seed``); the table shows the mean
return over seeds as a fraction of the expert's mean return on the same starts (standard deviation
over seeds in brackets), and the CPU seconds per run (``time.process_time``; BC needs no environment
steps, the adversarial methods' seconds include their rollouts).

``--peer PYTHON`` also runs HumanCompatibleAI's ``imitation`` (its GAIL with Stable-Baselines3's PPO
and its ``BasicRewardNet``) in that interpreter, a separate virtual environment, on the same
demonstration files and budget (CartPole-v1 only), and prints its fraction and CPU time beside ours
with the ratio; its CPU time is the child process's (``resource.getrusage(RUSAGE_CHILDREN)``).

    .venv/bin/python bench/adversarial_vs_bc.py [--tasks CartPole-v1,InvertedPendulum-v5]
        [--demos 1,4,16] [--seeds 3] [--output runs/adversarial_vs_bc] [--peer /tmp/hc_venv/bin/python]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from imitation import (  # noqa: E402
    AIRL,
    GAIL,
    BCConfig,
    BehaviorCloning,
    Demonstrations,
    collect_demonstrations,
)
from mbpg.learners import PPO, PPOConfig  # noqa: E402
from mbpg.lq import dlqr  # noqa: E402
from mbpg.models import GymCartPoleModel  # noqa: E402
from mbpg.policies import CategoricalMLPPolicy, GaussianMLPPolicy  # noqa: E402
from mbpg.results import write_csv  # noqa: E402
from mbpg.rollout import evaluate  # noqa: E402

METHODS = ("BC", "GAIL", "AIRL")
STEPS = {"CartPole-v1": 15_000, "InvertedPendulum-v5": 30_000}
PPO_SETTINGS = {
    "CartPole-v1": {"n_steps": 512, "learning_rate": 1e-3},
    "InvertedPendulum-v5": {"n_steps": 1024, "learning_rate": 3e-4},
}


class CartPoleLQRExpert:
    """``a = 1`` (push right) when the LQR force ``-K x`` of the linearised cart-pole is positive."""

    name = "CartPoleLQR"

    def __init__(self, env: gym.Env) -> None:
        A, B = GymCartPoleModel().linearize(np.zeros(4), np.zeros(1))
        self.K, _ = dlqr(A, B, np.diag([1.0, 1.0, 10.0, 1.0]), np.array([[1.0]]))
        self.observation_space, self.action_space = env.observation_space, env.action_space

    def act(self, obs, *, deterministic: bool = False) -> np.ndarray:
        o = np.asarray(obs, dtype=np.float64)
        a = ((-(o.reshape(-1, 4) @ self.K.T))[:, 0] > 0).astype(np.int64)
        return a[0] if o.ndim == 1 else a

    def reset(self) -> None:
        pass


def make_expert(task: str, env: gym.Env):
    if task == "CartPole-v1":
        return CartPoleLQRExpert(env)
    from pipelines.experts import make_expert as planner_expert

    return planner_expert(env, "lqr")


def fresh_policy(env: gym.Env, seed: int):
    torch.manual_seed(seed)
    if isinstance(env.action_space, gym.spaces.Discrete):
        return CategoricalMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(64, 64))
    return GaussianMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(64, 64), std=1.0)


def run_one(task: str, method: str, demos: Demonstrations, seed: int, steps: int) -> tuple[float, float]:
    """``(evaluated return, CPU seconds)`` of ``method`` trained on ``demos``."""
    env = gym.make(task)
    policy = fresh_policy(env, seed)
    start = time.process_time()
    if method == "BC":
        BehaviorCloning(policy, BCConfig(epochs=200, patience=20, seed=seed)).fit(demos)
    else:
        ppo = PPO(policy, PPOConfig(batch_size=64, n_epochs=10, seed=seed, **PPO_SETTINGS[task]))
        (GAIL if method == "GAIL" else AIRL)(ppo, demos).learn(task, total_steps=steps, progress=False)
    cpu = time.process_time() - start
    return evaluate(policy, task, episodes=10, seed=10_000 + seed).mean, cpu


PEER_SCRIPT = r"""
import json, sys, time
import numpy as np, gymnasium as gym, torch
torch.set_num_threads(1)
from imitation.algorithms.adversarial.gail import GAIL
from imitation.data.types import Trajectory
from imitation.rewards.reward_nets import BasicRewardNet
from imitation.util.networks import RunningNorm
from imitation.util.util import make_vec_env
from stable_baselines3 import PPO
from stable_baselines3.ppo import MlpPolicy

task, path, n, seed, steps, n_steps, lr = sys.argv[1:8]
n, seed, steps, n_steps, lr = int(n), int(seed), int(steps), int(n_steps), float(lr)
d = np.load(path)
obs, act, lengths, term = d["observations"], d["actions"], d["episode_lengths"], d["terminated"]
trajs, start = [], 0
for L, t in zip(lengths[:n], term[:n]):
    o = obs[start:start + L]
    # HC's Trajectory holds L + 1 observations; the final one is not in the file: repeat the last.
    trajs.append(Trajectory(obs=np.concatenate([o, o[-1:]]), acts=act[start:start + L], infos=None,
                            terminal=bool(t)))
    start += L
rng = np.random.default_rng(seed)
venv = make_vec_env(task, rng=rng, n_envs=1)
learner = PPO(env=venv, policy=MlpPolicy, batch_size=64, n_epochs=10, n_steps=n_steps, learning_rate=lr,
              seed=seed, policy_kwargs={"net_arch": [64, 64]}, device="cpu")
net = BasicRewardNet(venv.observation_space, venv.action_space, normalize_input_layer=RunningNorm)
trainer = GAIL(demonstrations=trajs, demo_batch_size=256, gen_replay_buffer_capacity=n_steps,
               n_disc_updates_per_round=10, venv=venv, gen_algo=learner, reward_net=net,
               allow_variable_horizon=True)
t0 = time.process_time()
trainer.train(steps)
cpu = time.process_time() - t0
env = gym.make(task)
returns = []
for e in range(10):
    o, _ = env.reset(seed=10_000 + seed + e)
    done, total = False, 0.0
    while not done:
        a, _ = learner.predict(o, deterministic=True)
        o, r, te, tr, _ = env.step(a)
        total += r
        done = te or tr
    returns.append(total)
print(json.dumps({"return": float(np.mean(returns)), "cpu": cpu}))
"""


def run_peer(python: str, task: str, path: Path, n: int, seed: int, steps: int) -> tuple[float, float, float]:
    """HumanCompatibleAI's GAIL in ``python``: ``(return, its training CPU seconds, the child's CPU)``."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    cfg = PPO_SETTINGS[task]
    out = subprocess.run(
        [
            python,
            "-c",
            PEER_SCRIPT,
            task,
            str(path.resolve()),
            str(n),
            str(seed),
            str(steps),
            str(cfg["n_steps"]),
            str(cfg["learning_rate"]),
        ],
        capture_output=True,
        text=True,
        env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"},
        cwd=tempfile.gettempdir(),  # not the repository: its ``imitation`` package would shadow the peer's
        check=False,
    )
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if out.returncode != 0:
        raise RuntimeError(f"peer failed ({out.returncode}): {out.stderr[-2000:]}")
    figures = json.loads(out.stdout.strip().splitlines()[-1])
    child = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return figures["return"], figures["cpu"], child


def fmt(values: list[float]) -> str:
    return f"{np.mean(values):.2f} ({np.std(values):.2f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", default="CartPole-v1,InvertedPendulum-v5")
    parser.add_argument("--demos", default="1,4,16", help="trajectory counts")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--methods", default=",".join(METHODS))
    parser.add_argument("--steps", type=int, default=None, help="adversarial budget (default: per task)")
    parser.add_argument("--output", default="runs/adversarial_vs_bc")
    parser.add_argument("--peer", default=None, help="python of a venv with HumanCompatibleAI's imitation")
    args = parser.parse_args()
    torch.set_num_threads(1)
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    counts = [int(c) for c in args.demos.split(",")]
    methods = [] if args.methods == "none" else args.methods.split(",")
    rows = []
    for task in args.tasks.split(","):
        env = gym.make(task)
        steps = STEPS[task] if args.steps is None else args.steps
        for seed in range(args.seeds):
            path = out / f"{task}_demos_seed{seed}.npz"
            if path.is_file():
                demos = Demonstrations.load(path)
            else:
                demos = collect_demonstrations(
                    make_expert(task, env), task, episodes=max(counts), seed=1000 + seed
                )
                demos.save(path)
            expert = evaluate(make_expert(task, env), task, episodes=10, seed=10_000 + seed).mean
            for n in counts:
                subset = demos.slice(range(n))
                for method in methods:
                    ret, cpu = run_one(task, method, subset, seed, steps)
                    rows.append(
                        {
                            "task": task,
                            "trajectories": n,
                            "seed": seed,
                            "method": method,
                            "return": ret,
                            "expert_return": expert,
                            "fraction": ret / expert,
                            "cpu_seconds": cpu,
                            "env_steps": 0 if method == "BC" else steps,
                        }
                    )
                    print(
                        f"{task} n={n} seed={seed} {method}: {ret:.1f} / {expert:.1f} ({cpu:.1f} s CPU)",
                        flush=True,
                    )
                if args.peer is not None and task == "CartPole-v1":
                    ret, cpu, child = run_peer(args.peer, task, path, n, seed, steps)
                    rows.append(
                        {
                            "task": task,
                            "trajectories": n,
                            "seed": seed,
                            "method": "HC GAIL",
                            "return": ret,
                            "expert_return": expert,
                            "fraction": ret / expert,
                            "cpu_seconds": cpu,
                            "env_steps": steps,
                            "child_cpu_seconds": child,
                        }
                    )
                    print(
                        f"{task} n={n} seed={seed} HC GAIL: {ret:.1f} / {expert:.1f} ({cpu:.1f} s CPU, "
                        f"child {child:.1f} s)",
                        flush=True,
                    )
                write_csv(out / "results.csv", rows)
    shown = [m for m in (*methods, "HC GAIL") if any(r["method"] == m for r in rows)]
    print("\nreturn as a fraction of the expert's: mean (std) over seeds; CPU seconds per run (mean)")
    header = f"{'task':<20} {'traj':>4} " + " ".join(f"{m:>14} {'cpu':>6}" for m in shown)
    print(header)
    for task in args.tasks.split(","):
        for n in counts:
            cells = []
            for m in shown:
                sel = [r for r in rows if r["task"] == task and r["trajectories"] == n and r["method"] == m]
                if sel:
                    cpu = np.mean([r["cpu_seconds"] for r in sel])
                    cells.append(f"{fmt([r['fraction'] for r in sel]):>14} {cpu:6.1f}")
                else:
                    cells.append(f"{'-':>14} {'-':>6}")
            print(f"{task:<20} {n:>4} " + " ".join(cells))
    if "HC GAIL" in shown and "GAIL" in shown:
        ours = [r["cpu_seconds"] for r in rows if r["method"] == "GAIL" and r["task"] == "CartPole-v1"]
        peer = [r["cpu_seconds"] for r in rows if r["method"] == "HC GAIL"]
        print(
            f"\nCartPole-v1 GAIL CPU seconds per run: ours {np.mean(ours):.1f}, HC {np.mean(peer):.1f}, "
            f"ratio ours/HC {np.mean(ours) / np.mean(peer):.2f}"
        )


if __name__ == "__main__":
    main()
