"""MPC on gymnasium's Pendulum-v1: swing-up return and time per step, our solver modes against do-mpc.

Runs, side by side from the same random starts (``env.reset(seed=s)``, seeds ``0..N-1``), 200 steps
each:

* ours — :func:`planners.mpc.pendulum_swing_up_mpc` (multiple shooting, horizon 30, the
  environment's cost plus a terminal energy term, |u| <= 2 and |theta_dot| <= 8 as bounds, built
  once and warm-started from the shifted solution) in each solver mode of :class:`planners.mpc.MPC`:
  ``sqp`` (the default), ``rti`` with one and two QPs per step, ``ipopt`` (``mu_init`` 1e-3), ipopt
  with the shifted multipliers (``warm_start_init_point``), ipopt through casadi ``Opti``; without
  ``--quick`` also ipopt with an L-BFGS Hessian, SQP with osqp for its QPs, and SQP with casadi's
  jit through gcc (where gcc is on the path);
* ``do-mpc`` 5.1.2 — the same NLP (discrete model with the same unclipped step, the same stage and
  terminal costs, the same bounds, horizon 30, ipopt with the same iteration limit, tolerance and
  ``mu_init``), its own warm start (the previous solution); it is fed the unwrapped angle so a 2 pi
  jump of the observation does not spoil its warm start (ours re-wraps its warm start itself);
* ``CEM`` and ``MPPI`` (:mod:`planners.sampling_mpc`) on the same model with the plain reward
  (``--no-sampling`` leaves them out).

The methods alternate within each seed, so a change in machine load hits all of them alike. Time
per step is measured around one ``act`` / ``make_step``, as CPU time of the process
(``time.process_time``, which counts neither waits for a busy core nor other processes) and as
wall-clock time (``time.perf_counter``); the ratios are do-mpc's median over ours. Agreement with
do-mpc: each of our modes plans again along do-mpc's observed trajectory (untimed); of the steps
where both succeeded, the table gives the share where the two found the same local solution (all
planned actions within ``SAME_PLAN``) and, over those, the largest first-action gap and the largest
relative gap of the optimal cost (do-mpc's cost evaluated on its optimal trajectory, relative to at
least ``COST_FLOOR``). The swing-up NLP has several local solutions (which way to swing), and from
the same warm start different methods may settle in different ones. Failures count the closed
loops only.
``--quick`` runs 5 seeds and the main modes.

    .venv/bin/python bench/mpc_pendulum.py [--quick] [--seeds N] [--no-sampling] [--output DIR]
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import shutil
import sys
import tempfile
import time
import warnings
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from mbpg.models.pendulum import PendulumModel  # noqa: E402
from planners.mpc import MPCConfig, pendulum_swing_up_mpc  # noqa: E402
from planners.sampling_mpc import CEM, MPPI, CEMConfig, MPPIConfig  # noqa: E402

HORIZON = 30
ENERGY_WEIGHT = 0.9
MAX_ITERATIONS = 100
TOLERANCE = 1e-8
MU_INIT = 1e-3  # pendulum_swing_up_mpc's default; given to do-mpc too, so only the implementations differ
SAME_PLAN = 1e-3  # plans whose actions are all this close are the same local solution
COST_FLOOR = 1e-3  # costs near the upright rest are ~0: relative gaps are taken against at least this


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
            "ipopt.max_iter": MAX_ITERATIONS,
            "ipopt.tol": TOLERANCE,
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
        X, U = casadi.SX.sym("X", 2, HORIZON + 1), casadi.SX.sym("U", 1, HORIZON)
        cost = sum(model.casadi_cost(X[:, k], U[:, k]) for k in range(HORIZON))
        cost += model.casadi_cost(X[:, HORIZON], casadi.DM.zeros(1))
        cost += ENERGY_WEIGHT * (model.energy(X[:, HORIZON]) - model.upright_energy) ** 2
        self._cost = casadi.Function("do_mpc_cost", [X, U], [cost])
        self.failures = 0
        self._theta = None

    def reset(self, obs: np.ndarray) -> None:
        state = self.model.state_from_obs(obs)
        self._theta = state[0]
        self.mpc.reset_history()
        self.mpc.x0 = state.reshape(2, 1)
        self.mpc.u0 = np.zeros((1, 1))
        self.mpc.set_initial_guess()

    def solution(self) -> tuple[np.ndarray, float, bool]:
        """The last solve's planned actions ``[H]``, optimal cost (the NLP's objective) and success."""
        opt = self.mpc.opt_x_num
        X = np.hstack([np.asarray(opt["_x", k, 0, 0]) for k in range(HORIZON + 1)])
        U = np.hstack([np.asarray(opt["_u", k, 0]) for k in range(HORIZON)])
        return U[0].copy(), float(self._cost(X, U)), bool(self.mpc.solver_stats["success"])

    def act(self, obs: np.ndarray) -> np.ndarray:
        state = self.model.state_from_obs(obs)
        self._theta += (state[0] - self._theta + np.pi) % (2 * np.pi) - np.pi  # unwrap
        u = self.mpc.make_step(np.array([[self._theta], [state[1]]]))
        if not self.mpc.solver_stats["success"]:
            self.failures += 1  # do-mpc applies the failed iterate; we only count it
        return np.asarray(u, dtype=np.float64).reshape(1)


def run_episode(env, seed, act, reset, after=None):
    """One 200-step episode from ``env.reset(seed=seed)``; CPU and wall seconds per ``act``.

    ``after(obs)``, where given, runs after each timed ``act`` (to record the solution untimed).
    """
    obs, _ = env.reset(seed=seed)
    reset(obs)
    total, cpu, wall = 0.0, [], []
    for _ in range(200):
        c0, w0 = time.process_time(), time.perf_counter()
        action = act(obs)
        cpu.append(time.process_time() - c0)
        wall.append(time.perf_counter() - w0)
        if after is not None:
            after(obs)
        obs, reward, *_ = env.step(action)
        total += reward
    return total, cpu, wall


def our_modes(model, env, quick):
    """The solver modes of :class:`planners.mpc.MPC` on the same swing-up NLP, by table name."""
    common = dict(
        energy_weight=ENERGY_WEIGHT, observation_space=env.observation_space, action_space=env.action_space
    )
    modes = {
        "sqp (default)": dict(solver="sqp"),
        "rti, 1 QP/step": dict(solver="rti"),
        "rti, 2 QP/step": dict(solver="rti", rti_iterations=2),
        "ipopt": dict(solver="ipopt", ipopt_options={"mu_init": MU_INIT}),
        "ipopt, warm duals": dict(
            solver="ipopt", ipopt_options={"mu_init": MU_INIT, "warm_start_init_point": "yes"}
        ),
        "ipopt via Opti": dict(solver="ipopt", compiled=False, ipopt_options={"mu_init": MU_INIT}),
    }
    if not quick:
        modes["ipopt, L-BFGS"] = dict(
            solver="ipopt", ipopt_options={"mu_init": MU_INIT, "hessian_approximation": "limited-memory"}
        )
        modes["sqp, osqp QPs"] = dict(solver="sqp", solver_options={"qpsol": "osqp"})
        if shutil.which("gcc"):
            modes["sqp, gcc jit"] = dict(  # casadi compiles in the working directory: a temporary one
                solver="sqp",
                solver_options={  # the temporary directory removes the files, not casadi at exit
                    "jit": True,
                    "jit_cleanup": False,
                    "compiler": "shell",
                    "jit_options": {"compiler": "gcc", "flags": ["-O2"], "verbose": False, "cleanup": False},
                },
            )
    planners = {}
    for name, options in modes.items():
        with tempfile.TemporaryDirectory() as scratch, contextlib.chdir(scratch):
            config = MPCConfig(horizon=HORIZON, max_iterations=MAX_ITERATIONS, tolerance=TOLERANCE, **options)
            planners[name] = pendulum_swing_up_mpc(model, config, **common)
    return planners


def agreement(mpc, states, reference):
    """How often and how closely ``mpc`` finds do-mpc's solution, planning along do-mpc's observations.

    ``mpc`` plans at each of do-mpc's observations in turn (so its warm start follows the same
    trajectory). A step has the same solution when the planned actions differ by at most
    ``SAME_PLAN`` all along the horizon; returns the fraction of such steps among those where both
    solvers succeeded, and over them the largest first-action gap and the largest cost gap
    ``|J - J_do| / max(|J_do|, COST_FLOOR)``.
    """
    du, dj, dplan = [], [], []
    for episode, refs in zip(states, reference, strict=True):
        mpc.reset()
        for obs, (plan_ref, cost_ref, ok_ref) in zip(episode, refs, strict=True):
            result = mpc.plan(obs)
            if result.success and ok_ref:
                du.append(abs(float(result.actions[0, 0]) - plan_ref[0]))
                dplan.append(float(np.max(np.abs(result.actions[:, 0] - plan_ref))))
                dj.append(abs(result.cost - cost_ref) / max(abs(cost_ref), COST_FLOOR))
    du, dj = np.array(du), np.array(dj)
    same = np.array(dplan) <= SAME_PLAN
    if not same.any():
        return float(same.mean()) if len(du) else float("nan"), float("nan"), float("nan")
    return float(same.mean()), float(du[same].max()), float(dj[same].max())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="5 seeds and the main modes only")
    parser.add_argument("--seeds", type=int, default=None, help="number of random starts")
    parser.add_argument("--output", type=Path, default=None, help="folder for a JSON of the figures")
    parser.add_argument("--no-do-mpc", action="store_true", help="skip do-mpc (if it is not installed)")
    parser.add_argument("--no-sampling", action="store_true", help="skip CEM and MPPI")
    args = parser.parse_args()
    torch.set_num_threads(1)
    seeds = args.seeds if args.seeds is not None else (5 if args.quick else 20)
    model = PendulumModel()
    env = gym.make("Pendulum-v1")
    ours = our_modes(model, env, args.quick)
    methods = {name: (mpc.act, lambda obs, mpc=mpc: mpc.reset()) for name, mpc in ours.items()}
    do = None
    if not args.no_do_mpc:
        do = DoMPCController(model)
        do_name = f"do-mpc {do.version}"
        methods[do_name] = (do.act, do.reset)
    planners = dict(ours)
    if not args.no_sampling:
        spaces_ = dict(observation_space=env.observation_space, action_space=env.action_space)
        sampling = dict(horizon=HORIZON, num_samples=200, seed=0)
        cem = CEM(model, CEMConfig(num_elites=20, iterations=4, **sampling), **spaces_)
        mppi = MPPI(model, MPPIConfig(iterations=2, temperature=1.0, **sampling), **spaces_)
        planners["CEM (200x4)"], planners["MPPI (200x2)"] = cem, mppi
        methods["CEM (200x4)"] = (cem.act, lambda obs: cem.reset())
        methods["MPPI (200x2)"] = (mppi.act, lambda obs: mppi.reset())

    load_before = os.getloadavg()
    results = {name: {"returns": [], "cpu": [], "wall": []} for name in methods}
    do_states, do_reference = [], []
    start = time.perf_counter()
    for seed in range(seeds):
        for name, (act, reset) in methods.items():
            after = None
            if do is not None and name == do_name:
                states, reference = [], []
                do_states.append(states)
                do_reference.append(reference)

                def after(obs, states=states, reference=reference):
                    states.append(obs)
                    reference.append(do.solution())

            total, cpu, wall = run_episode(env, seed, act, reset, after)
            results[name]["returns"].append(total)
            results[name]["cpu"] += cpu
            results[name]["wall"] += wall
    elapsed = time.perf_counter() - start
    fallbacks = {name: p.fallback_count for name, p in planners.items()}  # the closed loops' only
    agree = {}
    if do is not None:
        for name, mpc in ours.items():
            agree[name] = agreement(mpc, do_states, do_reference)
    load_after = os.getloadavg()

    print(
        f"Pendulum-v1 swing-up, seeds 0..{seeds - 1} x 200 steps (the same starts for every method), horizon "
        f"{HORIZON}; load average {load_before[0]:.1f} before, {load_after[0]:.1f} after "
        f"({os.cpu_count()} cores); {elapsed:.0f} s"
    )
    columns = [
        ("method", 20, "s"),
        ("CPU ms med", 10, ".3f"),
        ("CPU ms mean", 11, ".3f"),
        ("wall ms med", 11, ".3f"),
        ("do-mpc/x CPU", 12, ".1f"),
        ("do-mpc/x wall", 13, ".1f"),
        ("mean return", 11, ".2f"),
        ("worst", 7, ".1f"),
        ("same sol %", 10, ".1f"),
        ("max |du0|", 9, ".1e"),
        ("max dJ/|J|", 10, ".1e"),
        ("failures", 20, "s"),
    ]
    print("| " + " | ".join(f"{c:>{w}}" if f != "s" else f"{c:<{w}}" for c, w, f in columns) + " |")
    print("|" + "|".join("-" * (w + 2) for _, w, _ in columns) + "|")
    ref = results[do_name] if do is not None else None
    ref_cpu = float(np.median(ref["cpu"])) if ref else float("nan")
    ref_wall = float(np.median(ref["wall"])) if ref else float("nan")
    summary = {}
    for name, r in results.items():
        cpu, wall = np.array(r["cpu"]), np.array(r["wall"])
        if name in planners:
            failures = f"{fallbacks[name]} fallbacks"
        else:
            failures = f"{do.failures} failed solves"
        same, du, dj = agree.get(name, (float("nan"), float("nan"), float("nan")))
        row = {
            "cpu_ms_median": 1e3 * float(np.median(cpu)),
            "cpu_ms_mean": 1e3 * float(np.mean(cpu)),
            "cpu_ms_p90": 1e3 * float(np.percentile(cpu, 90)),
            "wall_ms_median": 1e3 * float(np.median(wall)),
            "wall_ms_mean": 1e3 * float(np.mean(wall)),
            "ratio_cpu_median": ref_cpu / float(np.median(cpu)),
            "ratio_wall_median": ref_wall / float(np.median(wall)),
            "mean_return": float(np.mean(r["returns"])),
            "worst_return": float(np.min(r["returns"])),
            "same_solution_fraction": same,
            "max_first_action_gap": du,
            "max_cost_rel_gap": dj,
            "returns": [float(x) for x in r["returns"]],
            "failures": failures,
        }
        summary[name] = row
        values = [
            name,
            row["cpu_ms_median"],
            row["cpu_ms_mean"],
            row["wall_ms_median"],
            row["ratio_cpu_median"],
            row["ratio_wall_median"],
            row["mean_return"],
            row["worst_return"],
            100 * same,
            du,
            dj,
            failures,
        ]
        print(
            "| "
            + " | ".join(
                f"{v:<{w}}" if f == "s" else ("-" * w if not np.isfinite(v) else f"{v:>{w}{f}}")
                for v, (_, w, f) in zip(values, columns, strict=True)
            )
            + " |"
        )
    if do is not None:
        mine = summary["sqp (default)"]
        print(
            f"default (sqp) against do-mpc: {mine['ratio_cpu_median']:.1f}x faster per step (CPU median), "
            f"{1e3 * np.mean(ref['cpu']) / mine['cpu_ms_mean']:.1f}x (CPU mean), "
            f"{mine['ratio_wall_median']:.1f}x (wall median); mean return {mine['mean_return']:.2f} vs "
            f"{summary[do_name]['mean_return']:.2f}"
        )
    if args.output is not None:
        args.output.mkdir(parents=True, exist_ok=True)
        payload = {"seeds": seeds, "load_average": [load_before, load_after], "results": summary}
        (args.output / "mpc_pendulum.json").write_text(json.dumps(payload, indent=2))


if __name__ == "__main__":
    main()
