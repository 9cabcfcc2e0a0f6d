"""A2C on CartPole-v1 at RL Baselines3 Zoo's settings: mbpg against Stable-Baselines3, one run.

The zoo's hyperparams/a2c.yml entry for CartPole-v1 is ``n_envs: 8, n_timesteps: 5e5, policy:
MlpPolicy, ent_coef: 0.0``, everything else SB3's A2C defaults (n_steps 5, lr 7e-4, gamma 0.99,
gae_lambda 1, vf_coef 0.5, max_grad_norm 0.5, torch RMSprop alpha 0.99 eps 1e-5, no advantage
normalization, separate 64-64 tanh actor and critic with orthogonal init). Both sides get exactly
those settings, with ``mbpg.zoo.a2c``'s config fields spelled as mbpg spells them, here at a reduced
budget (``--steps``, 50,000 by default: a tenth of the zoo's), for ``--envs`` environments and
``--seeds`` seeds, interleaved seed by seed so that a change of machine load falls on both alike.

Each seed's final policy is evaluated by the same loop for both libraries (greedy actions, 20
episodes on CartPole-v1 reset with seeds ``10_000 + 100 * seed + k``). The table gives the median and
range of those final returns, env-steps per second of training in wall time and in CPU time
(``time.process_time``; torch runs on one thread), and the ratios mbpg / SB3.

Environments: SB3 steps ``n_envs`` separate CartPole-v1 environments in turn (``DummyVecEnv``).
mbpg does the same up to four environments; with more it steps gymnasium's native vectorized
CartPole (``CartPoleVectorEnv``, NEXT_STEP autoreset: one extra, invalid reset row per episode in a
batch, not counted as a step). ``--separate-envs`` gives mbpg separate environments at every count
too (a SAME_STEP ``SyncVectorEnv`` of ``gym.make("CartPole-v1")``), like with like.
``--mbpg-vf-coef 0.25`` gives mbpg's critic the weight the earlier ``vf_coef * 0.5 * MSE``
convention gave the zoo's ``vf_coef: 0.5`` (half SB3's), for comparison.

    .venv/bin/python bench/a2c_vs_sb3.py                        # 6 seeds, 4 and 8 envs, 50k steps
    .venv/bin/python bench/a2c_vs_sb3.py --separate-envs        # mbpg on separate envs too
    .venv/bin/python bench/a2c_vs_sb3.py --seeds 1 --steps 10000 --envs 8   # a quick look
    .venv/bin/python bench/a2c_vs_sb3.py --lockstep 1000    # same data: do the updates agree?

``--lockstep`` separates the update from the data: from SB3's initial weights and on SB3's own
rollouts, both libraries' A2C updates step side by side, and the largest parameter difference
after them is printed (float32 rounding, not a difference of method, if they agree).
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable

import gymnasium as gym
import numpy as np
import torch

from mbpg import zoo

EVAL_EPISODES = 20


def final_return(act: Callable[[np.ndarray], int], seed: int) -> float:
    """Mean undiscounted return of ``act`` (one observation -> one action) over the evaluation episodes."""
    env = gym.make("CartPole-v1")
    total = 0.0
    for k in range(EVAL_EPISODES):
        obs, _ = env.reset(seed=10_000 + 100 * seed + k)
        done = False
        while not done:
            obs, reward, terminated, truncated, _ = env.step(act(obs))
            total += float(reward)
            done = terminated or truncated
    env.close()
    return total / EVAL_EPISODES


def run_mbpg(
    seed: int, steps: int, num_envs: int, separate: bool, vf_coef: float | None = None
) -> tuple[float, float, float]:
    """``(final return, steps/s wall, steps/s CPU)`` of mbpg's A2C at the zoo's settings."""
    torch.manual_seed(seed)
    overrides = {} if vf_coef is None else {"vf_coef": vf_coef}
    learner = zoo.a2c(gym.make("CartPole-v1"), seed, num_envs=num_envs, **overrides)
    env: object = "CartPole-v1"
    if separate and num_envs > 1:
        env = gym.vector.SyncVectorEnv(
            [lambda: gym.make("CartPole-v1") for _ in range(num_envs)],
            autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
        )
    t0, c0 = time.perf_counter(), time.process_time()
    result = learner.learn(env, total_steps=steps, progress=False)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    policy = learner.policy
    ret = final_return(lambda obs: int(policy.act(obs, deterministic=True)), seed)
    return ret, result.total_steps / wall, result.total_steps / cpu


def run_sb3(seed: int, steps: int, num_envs: int) -> tuple[float, float, float]:
    """``(final return, steps/s wall, steps/s CPU)`` of SB3's A2C at the zoo's settings."""
    from stable_baselines3 import A2C
    from stable_baselines3.common.env_util import make_vec_env

    venv = make_vec_env("CartPole-v1", n_envs=num_envs, seed=seed)
    model = A2C("MlpPolicy", venv, ent_coef=0.0, seed=seed, device="cpu", verbose=0)
    t0, c0 = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=steps)
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    ret = final_return(lambda obs: int(model.predict(obs, deterministic=True)[0]), seed)
    return ret, model.num_timesteps / wall, model.num_timesteps / cpu


def lockstep(num_envs: int, updates: int, seed: int = 0) -> float:
    """The largest parameter difference between the two A2Cs after ``updates`` updates on the same data.

    mbpg's actor and critic start from SB3's initial weights; each update, SB3 collects a rollout
    (``collect_rollouts``, its own method), mbpg's :meth:`A2C.update` steps on that rollout as a
    :class:`~mbpg.rollout.Batch` and SB3's ``train()`` steps on it too. SB3 has already added
    ``gamma V(terminal obs)`` to the reward of a time-limit truncation, so such a step enters the
    batch as an episode end without bootstrap, which is the same advantage.
    """
    from stable_baselines3 import A2C as SB3A2C
    from stable_baselines3.common.env_util import make_vec_env

    from mbpg.rollout import Batch

    model = SB3A2C(
        "MlpPolicy", make_vec_env("CartPole-v1", n_envs=num_envs, seed=seed), seed=seed, device="cpu"
    )
    learner = zoo.a2c(gym.make("CartPole-v1"), seed, num_envs=num_envs)
    sp = model.policy
    pairs = list(
        zip(
            [*learner.policy.logits_net[::2], *learner.critic.net[::2]],
            [
                *sp.mlp_extractor.policy_net[::2],
                sp.action_net,
                *sp.mlp_extractor.value_net[::2],
                sp.value_net,
            ],
            strict=True,
        )
    )
    with torch.no_grad():  # in place: mbpg's optimizer keeps its parameters
        for ours, theirs in pairs:
            ours.weight.copy_(theirs.weight)
            ours.bias.copy_(theirs.bias)
    _, callback = model._setup_learn(updates * num_envs * model.n_steps, None)
    callback.on_training_start(locals(), globals())
    T, N = model.n_steps, num_envs
    diff = 0.0
    for _ in range(updates):
        model.collect_rollouts(model.env, callback, model.rollout_buffer, n_rollout_steps=T)
        rb = model.rollout_buffer
        ends = np.zeros((T, N), dtype=bool)
        ends[:-1] = rb.episode_starts[1:] > 0.5
        ends[-1] = model._last_episode_starts
        batch = Batch(
            obs=rb.observations.copy(),
            actions=rb.actions.reshape(T, N).astype(np.int64),
            rewards=rb.rewards.astype(np.float64),
            next_obs=np.concatenate([rb.observations[1:], model._last_obs[None]]),  # unused at ends
            terminated=ends,
            truncated=np.zeros((T, N), dtype=bool),
            valid=np.ones((T, N), dtype=bool),
            log_probs=rb.log_probs.astype(np.float64),
            episode_returns=np.zeros(0),
            episode_lengths=np.zeros(0, dtype=np.int64),
            starts_fresh=np.ones(N, dtype=bool),
        )
        learner.update(batch)
        model.train()
        with torch.no_grad():
            for ours, theirs in pairs:
                for a, b in ((ours.weight, theirs.weight), (ours.bias, theirs.bias)):
                    diff = max(diff, float((a - b).abs().max()))
    return diff


def _summary(returns: list[float]) -> str:
    return f"{statistics.median(returns):5.0f} ({min(returns):3.0f}-{max(returns):3.0f})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=6)
    parser.add_argument("--first-seed", type=int, default=0, help="the first of the seeds")
    parser.add_argument("--steps", type=int, default=50_000)
    parser.add_argument("--envs", type=int, nargs="+", default=[4, 8], help="numbers of environments")
    parser.add_argument("--separate-envs", action="store_true", help="mbpg on separate envs at any count")
    parser.add_argument(
        "--mbpg-vf-coef",
        type=float,
        default=None,
        help="mbpg's vf_coef only (0.25: the critic weight the old 0.5 * MSE convention gave vf_coef 0.5)",
    )
    parser.add_argument(
        "--lockstep",
        type=int,
        default=0,
        metavar="UPDATES",
        help="only check that both libraries' updates agree on the same rollouts, for this many updates",
    )
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.lockstep:
        for num_envs in args.envs:
            diff = lockstep(num_envs, args.lockstep)
            print(
                f"{num_envs} envs, {args.lockstep} updates from SB3's initial weights on SB3's rollouts: "
                f"max |theta_mbpg - theta_SB3| = {diff:.2e}"
            )
        return
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    rows = []
    for num_envs in args.envs:
        ours, theirs = [], []
        for s in seeds:
            ours.append(run_mbpg(s, args.steps, num_envs, args.separate_envs, args.mbpg_vf_coef))
            theirs.append(run_sb3(s, args.steps, num_envs))
            print(f"  {num_envs} envs, seed {s}: mbpg {ours[-1][0]:.0f}, SB3 {theirs[-1][0]:.0f}", flush=True)
        rows.append((num_envs, ours, theirs))

    vec = "separate envs" if args.separate_envs else "native vector env above 4 envs"
    print(
        f"A2C, CartPole-v1, zoo settings (ent_coef 0, SB3 defaults), {args.steps:,} steps "
        f"(the zoo's budget: 500,000), seeds {list(seeds)}, torch threads {torch.get_num_threads()}, "
        f"mbpg on {vec}" + ("" if args.mbpg_vf_coef is None else f", mbpg vf_coef {args.mbpg_vf_coef}")
    )
    print(
        f"{'envs':>4s}  {'final return mbpg':>18s}  {'SB3':>16s}  {'ratio':>5s}  "
        f"{'steps/s wall mbpg':>17s} {'SB3':>6s} {'ratio':>5s}  "
        f"{'steps/s CPU mbpg':>16s} {'SB3':>6s} {'ratio':>5s}"
    )
    for num_envs, ours, theirs in rows:
        r_o, r_t = [x[0] for x in ours], [x[0] for x in theirs]
        w_o, w_t = statistics.median(x[1] for x in ours), statistics.median(x[1] for x in theirs)
        c_o, c_t = statistics.median(x[2] for x in ours), statistics.median(x[2] for x in theirs)
        ratio = statistics.median(r_o) / statistics.median(r_t)
        print(
            f"{num_envs:4d}  {_summary(r_o):>18s}  {_summary(r_t):>16s}  {ratio:5.2f}  "
            f"{w_o:17.0f} {w_t:6.0f} {w_o / w_t:5.2f}  {c_o:16.0f} {c_t:6.0f} {c_o / c_t:5.2f}"
        )
    print("per seed (mbpg / SB3):")
    for num_envs, ours, theirs in rows:
        print(f"  {num_envs} envs: {[round(x[0]) for x in ours]} / {[round(x[0]) for x in theirs]}")


if __name__ == "__main__":
    main()
