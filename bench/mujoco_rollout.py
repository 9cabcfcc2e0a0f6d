"""Batched MuJoCo rollouts and the sampling MPC on the simulator.

Part 1, rollout throughput: ``B`` open-loop action sequences of ``H`` steps from ``B`` states, on
InvertedPendulum-v5 and HalfCheetah-v5 (the env's frame_skip), by

* ``mj_step loop``: raw ``mujoco.mj_step`` in a Python loop over rows, steps and sub-steps;
* ``per-row step``: the per-row ``MujocoModel.step`` this library had before the batched path
  (a Python loop over rows, ``mj_step(nstep=frame_skip)`` and a warning check per row), called
  once per step of the horizon (reproduced here as ``per_row_step``);
* ``step x H``: today's ``MujocoModel.step`` (a one-step ``mujoco.rollout``), once per step;
* ``rollout``: ``MujocoModel.rollout``, the whole batch and horizon in one ``mujoco.rollout``
  call, on 1 and 2 threads.

Reported: simulator sub-steps per second of wall and of CPU time (``time.process_time``, all
threads of the process), the ratio to the ``mj_step loop`` in the same run, and the largest
difference of the final states from ``rollout``'s.

Part 2, the simulator MPC (``planners.simulator_mpc``) as an expert on HalfCheetah-v5: wall and
CPU seconds per ``act`` and the return over a few episodes, for MPPI and CEM, against a zero
action policy and a random one; and the time per ``act`` with the planner stepping the horizon
(``use_model_rollout=False``) in the same run.

    .venv/bin/python bench/mujoco_rollout.py [--quick]

Timings are of a shared machine: compare the ratios within one run.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import gymnasium as gym
import mujoco
import numpy as np

from mbpg.models.mujoco_model import MujocoModel, UnstableSimulationError
from planners import CEMConfig, MPPIConfig, simulator_mpc


def per_row_step(model: MujocoModel, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The previous ``MujocoModel.step``: one Python iteration per row (``x [B, n]``, ``u [B, m]``)."""
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        if not (np.all(np.isfinite(x[i])) and np.all(np.isfinite(u[i]))):
            raise ValueError(f"row {i}: non-finite input")
        model._set_state(model.model, model.data, x[i])
        model.data.ctrl[:] = u[i]
        mujoco.mj_step(model.model, model.data, nstep=model.frame_skip)
        warned = model._warnings(model.data)
        if warned:
            raise UnstableSimulationError(f"row {i}: {warned}")
        out[i] = model._get_state(model.data)
    return out


def mj_step_loop(model: MujocoModel, x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Raw ``mujoco.mj_step`` in Python: ``[B, n]`` final states of ``u [B, H, m]``."""
    raw, data = model.model, mujoco.MjData(model.model)
    out = np.empty_like(x)
    for i in range(x.shape[0]):
        mujoco.mj_resetData(raw, data)
        data.qpos[:], data.qvel[:] = x[i, : model.nq], x[i, model.nq :]
        for k in range(u.shape[1]):
            data.ctrl[:] = u[i, k]
            for _ in range(model.frame_skip):
                mujoco.mj_step(raw, data)
        out[i] = np.concatenate([data.qpos, data.qvel])
    return out


def timed(fn, repeats: int) -> tuple[float, float, object]:
    wall, cpu = time.perf_counter(), time.process_time()
    for _ in range(repeats):
        result = fn()
    return (time.perf_counter() - wall) / repeats, (time.process_time() - cpu) / repeats, result


def throughput(env_id: str, batch: int, horizon: int, repeats: int) -> list[dict]:
    env = gym.make(env_id)
    env.reset(seed=0)
    model = MujocoModel.from_env(env)
    threaded = MujocoModel.from_env(env, nthread=2)
    rng = np.random.default_rng(0)
    base = np.concatenate([env.unwrapped.data.qpos, env.unwrapped.data.qvel])
    x = base + np.concatenate([rng.uniform(-0.02, 0.02, (batch, model.nq)), np.zeros((batch, model.nv))], 1)
    low, high = env.action_space.low, env.action_space.high
    u = rng.uniform(0.3 * low, 0.3 * high, (batch, horizon, model.action_dim))

    def chained(step):
        def run():
            s = x
            for k in range(horizon):
                s = step(s, u[:, k])
            return s

        return run

    methods = {
        "mj_step loop": lambda: mj_step_loop(model, x, u),
        "per-row step": chained(lambda s, a: per_row_step(model, s, a)),
        "step x H": chained(model.step),
        "rollout": lambda: model.rollout(x, u)[:, -1],
        "rollout, 2 threads": lambda: threaded.rollout(x, u)[:, -1],
    }
    rows, reference = [], None
    substeps = batch * horizon * model.frame_skip
    results = {name: timed(fn, repeats) for name, fn in methods.items()}
    reference = results["rollout"][2]
    base_wall, base_cpu = results["mj_step loop"][:2]
    for name, (wall, cpu, final) in results.items():
        rows.append(
            dict(
                env=env_id,
                method=name,
                wall=substeps / wall,
                cpu=substeps / cpu,
                speed_wall=base_wall / wall,
                speed_cpu=base_cpu / cpu,
                diff=float(np.max(np.abs(np.asarray(final) - reference))),
            )
        )
    env.close()
    return rows


def episodes(policy, env: gym.Env, count: int, steps: int) -> tuple[list[float], float, float]:
    returns, acts, wall, cpu = [], 0, 0.0, 0.0
    for episode in range(count):
        obs, _ = env.reset(seed=100 + episode)
        if hasattr(policy, "reset"):
            policy.reset()
        total = 0.0
        for _ in range(steps):
            w, c = time.perf_counter(), time.process_time()
            action = policy.act(obs)
            wall += time.perf_counter() - w
            cpu += time.process_time() - c
            acts += 1
            obs, reward, terminated, truncated, _ = env.step(action)
            total += float(reward)
            if terminated or truncated:
                break
        returns.append(total)
    return returns, wall / acts, cpu / acts


class ZeroPolicy:
    def __init__(self, space):
        self.space = space

    def act(self, obs):
        return np.zeros(self.space.shape, self.space.dtype)


class RandomPolicy:
    def __init__(self, space, seed):
        self.space = space
        self.space.seed(seed)

    def act(self, obs):
        return self.space.sample()


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--quick", action="store_true", help="small batches, one short episode")
    args = parser.parse_args()
    os.chdir(tempfile.mkdtemp())  # MuJoCo writes its XML deprecation notice to MUJOCO_LOG.TXT here
    if args.quick:
        batch, horizon, repeats = 32, 10, 2
        count, steps = 1, 30
        mppi = dict(horizon=15, num_samples=48)
        cem = dict(horizon=15, num_samples=32, iterations=3)
    else:
        batch, horizon, repeats = 128, 30, 3
        count, steps = 2, 200
        mppi = dict(horizon=20, num_samples=96)
        cem = dict(horizon=20, num_samples=48, iterations=3)

    print(f"## Rollout throughput: B={batch} sequences of H={horizon} steps, {repeats} repeats")
    print()
    print(
        "| env | method | sub-steps/s (wall) | sub-steps/s (CPU) | x mj_step loop (wall) | x (CPU) "
        "| max diff |"
    )
    print("|---|---|---:|---:|---:|---:|---:|")
    for env_id in ("InvertedPendulum-v5", "HalfCheetah-v5"):
        for r in throughput(env_id, batch, horizon, repeats):
            print(
                f"| {r['env']} | {r['method']} | {r['wall']:,.0f} | {r['cpu']:,.0f} | "
                f"{r['speed_wall']:.2f} | {r['speed_cpu']:.2f} | {r['diff']:.1e} |"
            )
    print()

    env = gym.make("HalfCheetah-v5")
    print(f"## Simulator MPC on HalfCheetah-v5: {count} episode(s) of {steps} steps (seeds 100...)")
    print()
    print("| policy | settings | s/act (wall) | s/act (CPU) | return mean | returns |")
    print("|---|---|---:|---:|---:|---|")
    policies = {
        "zero action": (ZeroPolicy(env.action_space), "-"),
        "random": (RandomPolicy(env.action_space, 0), "-"),
        "MPPI": (
            simulator_mpc(env, "mppi", MPPIConfig(seed=0, **mppi)),
            ", ".join(f"{k}={v}" for k, v in mppi.items()),
        ),
        "CEM": (
            simulator_mpc(env, "cem", CEMConfig(seed=0, **cem)),
            ", ".join(f"{k}={v}" for k, v in cem.items()),
        ),
    }
    for name, (policy, settings) in policies.items():
        returns, wall, cpu = episodes(policy, env, count, steps)
        shown = ", ".join(f"{r:.0f}" for r in returns)
        print(f"| {name} | {settings} | {wall:.4f} | {cpu:.4f} | {np.mean(returns):.1f} | {shown} |")
    print()

    print("## Time per act, the planner's horizon in one model.rollout call or stepped (MPPI, same settings)")
    print()
    print("| path | s/act (wall) | s/act (CPU) |")
    print("|---|---:|---:|")
    obs, _ = env.reset(seed=100)
    acts = 3 if args.quick else 5
    for use in (True, False):
        planner = simulator_mpc(env, "mppi", MPPIConfig(seed=0, use_model_rollout=use, **mppi))
        wall, cpu, _ = timed(lambda p=planner: p.act(obs), acts)
        print(f"| {'model.rollout' if use else 'model.step x H'} | {wall:.4f} | {cpu:.4f} |")
    env.close()


if __name__ == "__main__":
    main()
