"""Deterministic vs stochastic actor-critic on the continuous bandit of Silver et al. 2014, Sec. 5.1.

The cost is (a - a*)'C(a - a*) with a* = 4 * 1 and C a fixed random positive-definite matrix
(``mbpg.envs.continuous_bandit``), in dimension 10 and 50. Every method gets the same environment
steps, in batches of 2m one-step episodes with one actor update per batch (the paper's batch of
2m steps). Measured: the cost of the policy's mean action, against steps.

* ``COPDAC-Q`` — deterministic actor mu_theta = theta (LinearFeedbackPolicy on the constant
  observation), Gaussian behaviour noise of fixed width, compatible critic, Eqs. 18-20 (COPDACQ).
* ``SAC-B (QAC)`` — the paper's stochastic actor-critic: Gaussian policy N(theta, diag sigma^2)
  adapting mean and (log) standard deviation, compatible linear critic
  grad log pi(a)^T w plus a bias (QAC with its default features and state baseline).
* ``TD-AC`` — a further stochastic reference: the TD error of a linear (bias) critic as the
  advantage (TDActorCritic, lambda = 0), i.e. REINFORCE with a learned baseline on a bandit.

Hyperparameters: each method picks the best of the same-sized grid (actor step, critic step,
exploration width) by median final cost on tuning seeds that are not reported, then runs on the
reported seeds. Differences from the paper: the critics here are incremental (TD/LMS steps on each
batch), where the paper re-solved the critic by least squares on each batch; the Gaussian has a
diagonal, not isotropic, covariance.

    .venv/bin/python bench/dpg_bandit.py            # dims 10 and 50, 5 seeds
    .venv/bin/python bench/dpg_bandit.py --quick    # dim 10, 3 seeds, small grid and budget
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np
import torch

from mbpg.envs.continuous_bandit import ContinuousBanditEnv, ContinuousBanditVectorEnv
from mbpg.learners.base import NonFiniteUpdateError
from mbpg.learners.copdac import COPDACQ, COPDACQConfig
from mbpg.learners.qac import QAC, QACConfig
from mbpg.learners.td_actor_critic import TDActorCritic, TDActorCriticConfig
from mbpg.policies import LinearFeedbackPolicy, LinearGaussianPolicy

METHODS = ("COPDAC-Q", "SAC-B (QAC)", "TD-AC")
# Same size for every method: actor step x critic step x exploration width (behaviour sigma for
# COPDAC-Q, initial sigma for the stochastic ones).
GRIDS = {
    "COPDAC-Q": ([0.01, 0.03, 0.1, 0.3], [0.03, 0.1, 0.3], [0.3, 1.0, 3.0]),
    "SAC-B (QAC)": ([0.001, 0.003, 0.01, 0.03], [0.03, 0.1, 0.3], [0.3, 1.0, 3.0]),
    "TD-AC": ([0.003, 0.01, 0.03, 0.1], [0.1, 0.3, 1.0], [0.3, 1.0, 3.0]),
}
QUICK_GRIDS = {k: (v[0][1:3], v[1][1:2], v[2][:2]) for k, v in GRIDS.items()}


def make_learner(method: str, dim: int, actor_lr: float, critic_lr: float, width: float, seed: int):
    env = ContinuousBanditEnv(dim=dim)
    obs_space, act_space = env.observation_space, env.action_space
    n = 2 * dim
    if method == "COPDAC-Q":
        cfg = COPDACQConfig(
            actor_learning_rate=actor_lr,
            critic_learning_rate=critic_lr / width**2,  # in units of the feature scale sigma^2
            value_learning_rate=critic_lr,
            exploration_std=width,
            discount=0.0,
            num_envs=n,
            seed=seed,
        )
        return COPDACQ(LinearFeedbackPolicy(obs_space, act_space), cfg)
    policy = LinearGaussianPolicy(obs_space, act_space, std=width)
    if method == "SAC-B (QAC)":
        cfg = QACConfig(
            actor_learning_rate=actor_lr,
            critic_learning_rate=critic_lr * width**2,  # the scores scale as 1 / sigma (initially)
            discount=0.0,
            num_envs=n,
            seed=seed,
        )
        return QAC(policy, cfg)
    cfg = TDActorCriticConfig(
        actor_learning_rate=actor_lr, critic_learning_rate=critic_lr, discount=0.0, num_envs=n, seed=seed
    )
    return TDActorCritic(policy, cfg)


def mean_action(learner) -> np.ndarray:
    return learner.policy.act(np.ones((1, 1)), deterministic=True)[0]


def run(method: str, dim: int, params: tuple, seed: int, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """(steps [K], cost of the mean action [K]) after each update; inf after a divergence."""
    learner = make_learner(method, dim, *params, seed=seed)
    venv = ContinuousBanditVectorEnv(2 * dim, dim=dim)
    costs = [venv.cost(mean_action(learner))]

    def record(lr, m):
        costs.append(venv.cost(mean_action(lr)))

    try:
        learner.learn(venv, total_steps=steps, progress=False, callback=record)
    except NonFiniteUpdateError:
        pass
    n_updates = steps // (2 * dim) + 1
    xs = np.arange(n_updates) * 2 * dim
    out = np.full(n_updates, np.inf)
    c = np.asarray(costs, dtype=float)
    out[: len(c)] = np.where(np.isfinite(c), c, np.inf)
    return xs, out


def tune(method: str, dim: int, steps: int, grid: tuple, seeds: list[int]) -> tuple[tuple, float]:
    """The grid point with the lowest median final cost over ``seeds`` (the tuning seeds)."""
    best, best_cost = None, np.inf
    for params in itertools.product(*grid):
        finals = []
        for s in seeds:
            finals.append(run(method, dim, params, s, steps)[1][-1])
            if not finals[-1] < 10 * best_cost:  # hopeless (or diverged): skip its other seeds
                break
        final = np.median(finals) if len(finals) == len(seeds) else np.inf
        if best is None or final < best_cost:
            best, best_cost = params, final
    return best, best_cost


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="dim 10, 3 seeds, a small grid and budget")
    parser.add_argument("--dims", type=int, nargs="+", default=None)
    parser.add_argument("--seeds", type=int, default=None, help="reported seeds (default 5; quick 3)")
    parser.add_argument("--output", type=Path, default=Path("runs/dpg_bandit"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    dims = args.dims or ([10] if args.quick else [10, 50])
    seeds = list(range(args.seeds or (3 if args.quick else 5)))
    tune_seeds = [100] if args.quick else [100, 101]
    grids = QUICK_GRIDS if args.quick else GRIDS
    budget = {10: 4000 if args.quick else 20000, 50: 10000 if args.quick else 50000}
    args.output.mkdir(parents=True, exist_ok=True)
    rows, curves = [], {}
    start = time.perf_counter()
    for dim in dims:
        steps = budget.get(dim, 1000 * dim)
        for method in METHODS:
            t0 = time.perf_counter()
            params, tuned = tune(method, dim, steps, grids[method], tune_seeds)
            results = [run(method, dim, params, s, steps) for s in seeds]
            xs = results[0][0]
            costs = np.stack([r[1] for r in results])
            curves[(dim, method)] = (xs, costs)
            final = costs[:, -1]
            rows.append((dim, method, steps, params, costs[0, 0], np.median(final), final.min(), final.max()))
            took = time.perf_counter() - t0
            print(f"  dim {dim} {method}: tuned {params} (tuning cost {tuned:.3g}), {took:.0f} s", flush=True)
    print()
    head = f"{'dim':>4} {'method':<12} {'steps':>6} {'actor, critic, width':<22} {'initial':>8} "
    print(head + f"{'final median':>12} {'min':>9} {'max':>9}")
    for dim, method, steps, params, init, med, lo, hi in rows:
        p = ", ".join(f"{x:g}" for x in params)
        print(f"{dim:>4} {method:<12} {steps:>6} {p:<22} {init:>8.4g} {med:>12.4g} {lo:>9.4g} {hi:>9.4g}")
    print(f"\nseeds {seeds} (tuning seeds {tune_seeds}), {time.perf_counter() - start:.0f} s")
    np.savez(
        args.output / "curves.npz",
        **{f"dim{d}_{m.split()[0]}": np.stack([xs, *c]) for (d, m), (xs, c) in curves.items()},
    )
    _plot(curves, dims, args.output / "cost_vs_steps.png")


def _plot(curves: dict, dims: list[int], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(dims), figsize=(5 * len(dims), 4), squeeze=False)
    for ax, dim in zip(axes[0], dims, strict=True):
        top, bottom = 0.0, np.inf
        for method in METHODS:
            xs, costs = curves[(dim, method)]
            med = np.median(costs, axis=0)
            ax.plot(xs[1:], med[1:], label=f"{method} (median)")
            ax.fill_between(xs[1:], costs.min(0)[1:], costs.max(0)[1:], alpha=0.2)
            top = max(top, 10 * costs[:, 0].max())
            bottom = min(bottom, costs[np.isfinite(costs) & (costs > 0)].min() / 2)
        ax.set(xscale="log", yscale="log", xlabel="environment steps", ylabel="cost of the mean action")
        # Diverged seeds (inf) and transients far above the start would flatten everything else.
        ax.set_ylim(bottom, top)
        ax.set_title(f"continuous bandit, dim {dim}")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"plot: {path} (shaded: min to max over seeds); curves: {path.parent / 'curves.npz'}")


if __name__ == "__main__":
    main()
