"""SAC, TD3 and DDPG: mbpg against Stable-Baselines3 at the same settings, steps per second and returns.

Both libraries get the same settings: SB3's defaults for each algorithm (SAC: Adam 3e-4 for actor,
critics and the temperature, automatic entropy tuning towards -dim(A), batch 256, tau 0.005,
gamma 0.99; TD3/DDPG: Adam 1e-3, batch 256, tau 0.005, gamma 0.99, Gaussian exploration noise of
0.1 of the action half-width, TD3's delay 2 and target smoothing 0.2 clipped at 0.5), with
RL Baselines3 Zoo's SAC learning rate 1e-3 on Pendulum-v1, 256-256 ReLU networks on both sides
(SB3's TD3/DDPG default is 400-300: set to 256-256 here so the two libraries do the same
arithmetic), one gradient step per environment step, 1000 uniformly random steps first, torch on
one thread. Each seed's final policy is evaluated deterministically on 10 episodes (the same
evaluation seeds for both libraries).

Speed is environment steps per second over the whole ``learn`` call, by wall clock and by the
process's CPU time (``time.process_time``): the machine may be shared, so compare the ratio of
one run, where both libraries ran under the same load, not absolute figures across runs.

    .venv/bin/python bench/sac_vs_sb3.py                 # Pendulum-v1, InvertedPendulum-v5: 10k, 3 seeds
    .venv/bin/python bench/sac_vs_sb3.py --algos SAC --seeds 1 --steps 3000 --envs Pendulum-v1
    .venv/bin/python bench/sac_vs_sb3.py --halfcheetah   # adds HalfCheetah-v5 (50k steps, 1 seed)

"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
import torch

from mbpg.learners import DDPG, SAC, TD3, DDPGConfig, SACConfig, TD3Config
from mbpg.policies import DeterministicMLPPolicy, TanhGaussianPolicy

ALGOS = ("SAC", "TD3", "DDPG")
STEPS = {"Pendulum-v1": 10_000, "InvertedPendulum-v5": 10_000, "HalfCheetah-v5": 50_000}
LEARNING_STARTS = 1000
HIDDEN = (256, 256)


def learning_rate(algo: str, env_id: str) -> float:
    if algo == "SAC":
        return 1e-3 if env_id == "Pendulum-v1" else 3e-4  # RL Baselines3 Zoo's sac.yml, Pendulum-v1
    return 1e-3


def evaluate_fn(act, env_id: str, seed: int, episodes: int = 10) -> float:
    """Mean undiscounted return of ``act(obs) -> action`` over ``episodes`` (seeds ``seed + i``)."""
    env = gym.make(env_id)
    returns = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        done, total = False, 0.0
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += float(reward)
            done = terminated or truncated
        returns.append(total)
    return float(np.mean(returns))


def run_mbpg(algo: str, env_id: str, seed: int, steps: int) -> tuple[float, float, float]:
    torch.manual_seed(seed)
    env = gym.make(env_id)
    lr = learning_rate(algo, env_id)
    common = dict(batch_size=256, learning_starts=LEARNING_STARTS, critic_hidden_sizes=HIDDEN, seed=seed)
    if algo == "SAC":
        policy = TanhGaussianPolicy(
            env.observation_space,
            env.action_space,
            hidden_sizes=HIDDEN,
            activation="relu",
            state_dependent_std=True,
        )
        cfg = SACConfig(actor_learning_rate=lr, critic_learning_rate=lr, alpha_learning_rate=lr, **common)
        learner = SAC(policy, cfg)
    else:
        policy = DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=HIDDEN)
        config_cls, learner_cls = (TD3Config, TD3) if algo == "TD3" else (DDPGConfig, DDPG)
        cfg = config_cls(actor_learning_rate=lr, critic_learning_rate=lr, noise_std=0.1, **common)
        learner = learner_cls(policy, cfg)
    wall, cpu = time.perf_counter(), time.process_time()
    result = learner.learn(env, total_steps=steps, progress=False)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    ret = evaluate_fn(lambda o: policy.act(o, deterministic=True), env_id, 10_000 + 100 * seed)
    return result.total_steps / wall, result.total_steps / cpu, ret


def run_sb3(algo: str, env_id: str, seed: int, steps: int) -> tuple[float, float, float]:
    import stable_baselines3 as sb3
    from stable_baselines3.common.noise import NormalActionNoise

    env = gym.make(env_id)
    lr = learning_rate(algo, env_id)
    kwargs = dict(
        learning_rate=lr,
        batch_size=256,
        learning_starts=LEARNING_STARTS,
        policy_kwargs=dict(net_arch=list(HIDDEN)),
        seed=seed,
        device="cpu",
        verbose=0,
    )
    if algo != "SAC":  # SB3 adds the noise to actions scaled to [-1, 1]: 0.1 of the half-width
        dim = env.action_space.shape[0]
        kwargs["action_noise"] = NormalActionNoise(np.zeros(dim), np.full(dim, 0.1))
    model = getattr(sb3, algo)("MlpPolicy", env, **kwargs)
    wall, cpu = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    ret = evaluate_fn(lambda o: model.predict(o, deterministic=True)[0], env_id, 10_000 + 100 * seed)
    return model.num_timesteps / wall, model.num_timesteps / cpu, ret


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--algos", nargs="+", default=list(ALGOS), choices=ALGOS)
    parser.add_argument("--envs", nargs="+", default=["Pendulum-v1", "InvertedPendulum-v5"])
    parser.add_argument("--halfcheetah", action="store_true", help="add HalfCheetah-v5 (1 seed)")
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--steps", type=int, default=None, help="steps per run (default: per task)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    envs = list(args.envs) + (["HalfCheetah-v5"] if args.halfcheetah else [])
    header = (
        f"{'algo':5} {'env':20} {'steps':>6} {'seeds':>5} | {'mbpg wall/s':>11} {'sb3 wall/s':>10} "
        f"{'ratio':>5} | {'mbpg cpu/s':>10} {'sb3 cpu/s':>9} {'ratio':>5} | {'mbpg return':>16} "
        f"{'sb3 return':>16}"
    )
    rows = []
    for env_id in envs:
        steps = args.steps or STEPS.get(env_id, 10_000)
        seeds = range(1 if env_id == "HalfCheetah-v5" and args.seeds > 1 else args.seeds)
        for algo in args.algos:
            ours, theirs = [], []
            for seed in seeds:  # alternate the libraries so that both see the same load
                ours.append(run_mbpg(algo, env_id, seed, steps))
                theirs.append(run_sb3(algo, env_id, seed, steps))
                print(f"  {algo} {env_id} seed {seed}: mbpg {ours[-1]}, sb3 {theirs[-1]}", flush=True)

            def mean(xs, i):
                return statistics.fmean(x[i] for x in xs)

            def ret(xs):
                values = [x[2] for x in xs]
                spread = statistics.pstdev(values) if len(values) > 1 else 0.0
                return f"{statistics.fmean(values):8.1f} ± {spread:5.1f}"

            rows.append(
                f"{algo:5} {env_id:20} {steps:6d} {len(seeds):5d} | {mean(ours, 0):11.1f} "
                f"{mean(theirs, 0):10.1f} {mean(ours, 0) / mean(theirs, 0):5.2f} | {mean(ours, 1):10.1f} "
                f"{mean(theirs, 1):9.1f} {mean(ours, 1) / mean(theirs, 1):5.2f} | {ret(ours):>16} "
                f"{ret(theirs):>16}"
            )
    print(header)
    print("-" * len(header))
    print("\n".join(rows))


if __name__ == "__main__":
    main()
