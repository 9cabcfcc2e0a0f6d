"""PPO and A2C on CartPole-v1: mbpg against Stable-Baselines3, same settings, one run.

Both use SB3's defaults (PPO: n_steps 2048, batch 64, 10 epochs, lr 3e-4, gamma 0.99, GAE 0.95,
clip 0.2, Adam eps 1e-5; A2C: n_steps 5, RMSprop lr 7e-4; separate 64-64 tanh actor and critic),
torch pinned to one thread, the same number of environments, and each seed's final policy
evaluated deterministically on 20 episodes. ``A2C-zoo`` is A2C with RL Baselines3 Zoo's tuned
CartPole-v1 settings (8 environments, 500,000 steps, otherwise the defaults), the budget at which
A2C is expected to solve the task: with the defaults at 51,200 steps neither library's A2C
reaches 475 on every seed. Prints env-steps per second and final returns side by side, with the
ratio. ``vf_coef`` means the same on both sides (the weight of the plain mean squared error, SB3's
convention, which mbpg's PPO and A2C follow). bench/a2c_vs_sb3.py compares A2C at the zoo's settings
over 6 seeds at 4 and 8 environments, with wall and CPU steps per second.

    .venv/bin/python bench/ppo_vs_sb3.py            # 3 seeds: 51,200 steps, 1 and 4 envs; A2C-zoo
    .venv/bin/python bench/ppo_vs_sb3.py --quick    # 1 seed, 20,480 steps, 1 env, PPO and A2C
    .venv/bin/python bench/ppo_vs_sb3.py --quick --envs 1 4 --algos PPO --steps 10240
    .venv/bin/python bench/ppo_vs_sb3.py --algos A2C-zoo
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import torch

import mbpg
from mbpg.learners import A2C, PPO, A2CConfig, PPOConfig
from mbpg.policies import CategoricalMLPPolicy

ALGOS = ("PPO", "A2C", "A2C-zoo")
ZOO_A2C_ENVS, ZOO_A2C_STEPS = 8, 500_000  # rl-baselines3-zoo hyperparams/a2c.yml, CartPole-v1


def run_mbpg(algo: str, seed: int, steps: int, num_envs: int) -> tuple[float, float]:
    torch.manual_seed(seed)
    env = gym.make("CartPole-v1")
    policy = CategoricalMLPPolicy(env.observation_space, env.action_space)
    if algo == "PPO":
        learner = PPO(policy, PPOConfig(seed=seed, num_envs=num_envs, n_steps=2048 // num_envs))
    else:
        learner = A2C(policy, A2CConfig(seed=seed, num_envs=num_envs))
    t0 = time.perf_counter()
    result = learner.learn("CartPole-v1", total_steps=steps, progress=False)
    rate = result.total_steps / (time.perf_counter() - t0)
    ret = mbpg.evaluate(policy, "CartPole-v1", episodes=20, seed=10_000 + seed).mean
    return rate, ret


def run_sb3(algo: str, seed: int, steps: int, num_envs: int) -> tuple[float, float]:
    import stable_baselines3
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    venv = make_vec_env("CartPole-v1", n_envs=num_envs, seed=seed)
    kwargs = {"n_steps": 2048 // num_envs} if algo == "PPO" else {}
    model = getattr(stable_baselines3, algo)("MlpPolicy", venv, seed=seed, device="cpu", verbose=0, **kwargs)
    t0 = time.perf_counter()
    model.learn(total_timesteps=steps)
    rate = model.num_timesteps / (time.perf_counter() - t0)
    eval_env = gym.make("CartPole-v1")
    eval_env.reset(seed=10_000 + seed)
    ret, _ = evaluate_policy(model, eval_env, n_eval_episodes=20, deterministic=True)
    return rate, float(ret)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--seeds", type=int, default=None)
    parser.add_argument("--steps", type=int, default=None)
    parser.add_argument("--envs", type=int, nargs="+", default=None, help="numbers of environments")
    parser.add_argument("--algos", nargs="+", default=None, choices=ALGOS)
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = range(args.seeds or (1 if args.quick else 3))
    steps = args.steps or (20_480 if args.quick else 51_200)
    env_counts = args.envs or ((1,) if args.quick else (1, 4))
    algos = args.algos or (("PPO", "A2C") if args.quick else ALGOS)
    runs = []
    for algo in algos:
        if algo == "A2C-zoo":
            runs.append(("A2C", ZOO_A2C_ENVS, ZOO_A2C_STEPS, "A2C-zoo"))
        else:
            runs += [(algo, n, steps, algo) for n in env_counts]

    rows = []
    for algo, num_envs, budget, label in runs:
        # Interleaved seed by seed, so that a change of machine load falls on both sides alike.
        ours, theirs = [], []
        for s in seeds:
            ours.append(run_mbpg(algo, s, budget, num_envs))
            theirs.append(run_sb3(algo, s, budget, num_envs))
        r_ours = statistics.median(r for r, _ in ours)
        r_theirs = statistics.median(r for r, _ in theirs)
        rows.append(
            (
                f"{label}, {num_envs} env, {budget // 1000}k",
                r_ours,
                r_theirs,
                r_ours / r_theirs,
                [round(x) for _, x in ours],
                [round(x) for _, x in theirs],
            )
        )
    print(f"CartPole-v1, seeds {list(seeds)}, torch threads {torch.get_num_threads()}")
    print(f"{'run':24s} {'mbpg steps/s':>13s} {'SB3 steps/s':>12s} {'ratio':>6s}  mbpg returns / SB3 returns")
    for name, a, b, ratio, ra, rb in rows:
        print(f"{name:24s} {a:13.0f} {b:12.0f} {ratio:6.2f}  {ra} / {rb}")


if __name__ == "__main__":
    main()
