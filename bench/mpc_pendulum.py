"""MPC on gymnasium's Pendulum-v1: swing-up return and time per step, ours against do-mpc.

Runs, side by side from the same random starts (``env.reset(seed=s)``), 200 steps each:

* ``casadi MPC`` — :func:`planners.mpc.pendulum_swing_up_mpc`: multiple shooting, horizon 30,
  the environment's cost plus a terminal energy term, |u| <= 2 and |theta_dot| <= 8 as bounds,
  built once and warm-started from the shifted solution, solved through ``opti.to_function``;
* ``do-mpc`` 5.1.2 — the same problem (discrete model with the same unclipped step, the same
  stage and terminal costs, the same bounds, horizon 30, ipopt with the same ``max_iter``, ``tol``
  and ``mu_init``),
  its own warm start (the previous solution); it is fed the unwrapped angle so a 2 pi jump of the
  observation does not spoil its warm start (ours re-wraps its warm start itself);
* ``CEM`` and ``MPPI`` (:mod:`planners.sampling_mpc`) on the same model with the plain reward.

The methods alternate within each seed, so a change in machine load hits all of them alike.
Time per step is the CPU time of the process (``time.process_time``) around one ``act`` /
``make_step``, which counts neither waits for a busy core nor other processes; the wall-clock
median is printed too. ``--quick`` runs 5 seeds instead of 20.

    .venv/bin/python bench/mpc_pendulum.py [--quick] [--seeds N] [--output runs/mpc_pendulum]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mbpg.models.pendulum import PendulumModel  # noqa: E402
from planners.mpc import pendulum_swing_up_mpc  # noqa: E402
from planners.sampling_mpc import CEM, MPPI  # noqa: E402

HORIZON = 30
ENERGY_WEIGHT = 0.9
MAX_ITER = 100
TOL = 1e-8
MU_INIT = 1e-3  # pendulum_swing_up_mpc's default; given to do-mpc too, so only the implementations differ


class DoMPCController:
    """do-mpc's MPC on the same discrete pendulum problem as ``pendulum_swing_up_mpc``."""

    def __init__(self, model: PendulumModel) -> None:
        import casadi

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # do-mpc warns at import about optional extras
            import do_mpc
        self.version = do_mpc.__version__
        dm = do_mpc.model.Model("discrete")
        theta = dm.set_variable("_x", "theta")
        theta_dot = dm.set_variable("_x", "theta_dot")
        u = dm.set_variable("_u", "u")
        x = casadi.vertcat(theta, theta_dot)
        nxt = model.casadi_step(x, u, clip=False)
        dm.set_rhs("theta", nxt[0])
        dm.set_rhs("theta_dot", nxt[1])
        dm.setup()
        mpc = do_mpc.controller.MPC(dm)
        mpc.settings.n_horizon = HORIZON
        mpc.settings.t_step = model.timestep
        mpc.settings.store_full_solution = False
        mpc.settings.nlpsol_opts = {
            "ipopt.print_level": 0,
            "ipopt.sb": "yes",
            "print_time": 0,
            "ipopt.max_iter": MAX_ITER,
            "ipopt.tol": TOL,
            "ipopt.mu_init": MU_INIT,
        }
        # After setup do-mpc's expressions are in its own symbols: rebuild the costs from them.
        x, u = casadi.vertcat(dm.x["theta"], dm.x["theta_dot"]), dm.u["u"]
        stage = model.casadi_cost(x, casadi.DM.zeros(1))  # the torque cost goes into lterm below
        lterm = stage + 0.001 * u**2
        mterm = stage + ENERGY_WEIGHT * (model.energy(x) - model.upright_energy) ** 2
        mpc.set_objective(lterm=lterm, mterm=mterm)
        mpc.set_rterm(u=0.0)
        mpc.bounds["lower", "_u", "u"] = -model.max_torque
        mpc.bounds["upper", "_u", "u"] = model.max_torque
        mpc.bounds["lower", "_x", "theta_dot"] = -model.max_speed
        mpc.bounds["upper", "_x", "theta_dot"] = model.max_speed
        with warnings.catch_warnings():
            # do-mpc 5.1.2 calls a numpy function on a casadi value in its setup (casadi FutureWarning).
            warnings.simplefilter("ignore", FutureWarning)
            mpc.setup()
        self.mpc, self.model = mpc, model
        self.failures = 0
        self._theta = None

    def reset(self, obs: np.ndarray) -> None:
        state = self.model.state_from_obs(obs)
        self._theta = state[0]
        self.mpc.reset_history()
        self.mpc.x0 = state.reshape(2, 1)
        self.mpc.u0 = np.zeros((1, 1))
        self.mpc.set_initial_guess()

    def act(self, obs: np.ndarray) -> np.ndarray:
        state = self.model.state_from_obs(obs)
        self._theta += (state[0] - self._theta + np.pi) % (2 * np.pi) - np.pi  # unwrap
        u = self.mpc.make_step(np.array([[self._theta], [state[1]]]))
        if not self.mpc.solver_stats["success"]:
            self.failures += 1  # do-mpc applies the failed iterate; we only count it
        return np.asarray(u, dtype=np.float64).reshape(1)


def run_episode(env, seed, act, reset):
    obs, _ = env.reset(seed=seed)
    reset(obs)
    total, cpu, wall = 0.0, [], []
    for _ in range(200):
        c0, w0 = time.process_time(), time.perf_counter()
        action = act(obs)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
        obs, reward, *_ = env.step(action)
        total += reward
    return total, cpu, wall


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="5 seeds instead of 20")
    parser.add_argument("--seeds", type=int, default=None, help="number of random starts")
    parser.add_argument("--output", type=Path, default=None, help="folder for a JSON of the figures")
    parser.add_argument("--no-do-mpc", action="store_true", help="skip do-mpc (if it is not installed)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = args.seeds if args.seeds is not None else (5 if args.quick else 20)
    model = PendulumModel()
    env = gym.make("Pendulum-v1")
    ours = pendulum_swing_up_mpc(
        model,
        horizon=HORIZON,
        energy_weight=ENERGY_WEIGHT,
        max_iter=MAX_ITER,
        tol=TOL,
        ipopt_options={"mu_init": MU_INIT},
        observation_space=env.observation_space,
        action_space=env.action_space,
    )
    sampling = dict(
        horizon=HORIZON,
        num_samples=200,
        observation_space=env.observation_space,
        action_space=env.action_space,
        seed=0,
    )
    cem = CEM(model, num_elites=20, iterations=4, **sampling)
    mppi = MPPI(model, iterations=2, temperature=1.0, **sampling)
    methods = {
        "casadi MPC (ours)": (ours.act, lambda obs: ours.reset()),
    }
    do = None
    if not args.no_do_mpc:
        do = DoMPCController(model)
        methods[f"do-mpc {do.version}"] = (do.act, do.reset)
    methods["CEM (ours, 200x4)"] = (cem.act, lambda obs: cem.reset())
    methods["MPPI (ours, 200x2)"] = (mppi.act, lambda obs: mppi.reset())

    load_before = os.getloadavg()
    results = {name: {"returns": [], "cpu": [], "wall": []} for name in methods}
    start = time.perf_counter()
    for seed in range(seeds):
        for name, (act, reset) in methods.items():
            total, cpu, wall = run_episode(env, seed, act, reset)
            results[name]["returns"].append(total)
            results[name]["cpu"] += cpu
            results[name]["wall"] += wall
    elapsed = time.perf_counter() - start
    load_after = os.getloadavg()

    failures = {
        "casadi MPC (ours)": f"{ours.fallback_count} fallbacks",
        "CEM (ours, 200x4)": f"{cem.fallback_count} fallbacks",
        "MPPI (ours, 200x2)": f"{mppi.fallback_count} fallbacks",
    }
    if do is not None:
        failures[f"do-mpc {do.version}"] = f"{do.failures} failed solves"
    print(
        f"Pendulum-v1 swing-up, {seeds} seeds x 200 steps, horizon {HORIZON}; "
        f"load average {load_before[0]:.1f} before, {load_after[0]:.1f} after ({os.cpu_count()} cores); "
        f"{elapsed:.0f} s"
    )
    header = (
        f"| {'method':<22} | {'mean return':>11} | {'worst':>7} | {'CPU ms median':>13} | "
        f"{'CPU ms p90':>10} | {'wall ms median':>14} | {'failures':<18} |"
    )
    print(header)
    print("|" + "|".join("-" * (len(c)) for c in header.split("|")[1:-1]) + "|")
    summary = {}
    for name, r in results.items():
        cpu, wall = 1e3 * np.array(r["cpu"]), 1e3 * np.array(r["wall"])
        row = {
            "mean_return": float(np.mean(r["returns"])),
            "worst_return": float(np.min(r["returns"])),
            "cpu_ms_median": float(np.median(cpu)),
            "cpu_ms_p90": float(np.percentile(cpu, 90)),
            "wall_ms_median": float(np.median(wall)),
            "returns": [float(x) for x in r["returns"]],
            "failures": failures[name],
        }
        summary[name] = row
        print(
            f"| {name:<22} | {row['mean_return']:>11.1f} | {row['worst_return']:>7.1f} | "
            f"{row['cpu_ms_median']:>13.2f} | {row['cpu_ms_p90']:>10.2f} | {row['wall_ms_median']:>14.2f} | "
            f"{failures[name]:<18} |"
        )
    if do is not None:
        ref, mine = summary[f"do-mpc {do.version}"], summary["casadi MPC (ours)"]
        ratio = ref["cpu_ms_median"] / mine["cpu_ms_median"]
        print(
            f"speed-up of ours over do-mpc: {ratio:.2f}x (CPU median), "
            f"{ref['cpu_ms_p90'] / mine['cpu_ms_p90']:.2f}x (CPU p90), "
            f"{ref['wall_ms_median'] / mine['wall_ms_median']:.2f}x (wall median); "
            f"return {mine['mean_return']:.1f} vs {ref['mean_return']:.1f}"
        )
    if args.output is not None:
        args.output.mkdir(parents=True, exist_ok=True)
        payload = {"seeds": seeds, "load_average": [load_before, load_after], "results": summary}
        (args.output / "mpc_pendulum.json").write_text(json.dumps(payload, indent=2))


if __name__ == "__main__":
    main()
