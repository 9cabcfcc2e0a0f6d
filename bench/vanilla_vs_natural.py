"""Deisenroth, Neumann & Peters' (2013) claim, measured: vanilla vs natural policy gradients on
the scalar LQR and Kakade's two-state MDP.

Policy-search lecture after Deisenroth, Neumann & Peters (2013), slide "Are they useful?": on the
LQR "the standard gradient reduces the exploration too quickly", and on the two-state problem the
natural gradient escapes the plateau where the vanilla gradient crawls (Kakade 2001, Fig. 1;
Peters & Schaal 2008, Neurocomputing 71, Fig. 2).

Part 1, scalar LQ (``mbpg/LinearQuadratic-v0``, preset ``"scalar"``), ``u ~ N(W x, sigma^2)`` from
``W = 0`` (``K = -W``), ``sigma = 1``. The objective is the exact expected discounted return of the
environment's 50-step episodes (:func:`mbpg.lq.linear_policy_cost` with ``horizon=50``).

* Exact gradients: ``grad J`` by central differences of that closed form; the Fisher
  ``sum_t gamma^t E[psi psi']`` in closed form (``diag(X / sigma^2, 2 T)`` in ``(W, log sigma)``).
  Vanilla ascent in two parametrisations, ``log sigma`` (the library's ``LinearGaussianPolicy``)
  and ``sigma`` itself (the lecture's ``u ~ N(kx, sigma)``); natural ascent in both (it is
  parametrisation-invariant up to the step discretisation).
* Sampled: GPOMDP (optimal baseline, ``optimizer="sgd"``, 20 episodes = 1000 steps per update) in
  both parametrisations vs :class:`mbpg.learners.nac.NAC` (1000 steps per update).

Part 2, two-state MDP (``mbpg/TwoState-v0``), tabular :class:`~mbpg.policies.SoftmaxPolicy`
started with ``p(stay | 0)`` high and ``p(stay | 1)`` low, so the agent rarely sees the good state.

* Exact: the policy gradient ``d(s) pi(a|s) A(s, a)`` and the Fisher
  ``sum_s d(s) (diag pi_s - pi_s pi_s')`` from the tables (discounted: ``d`` the discounted
  visitation from state 0; average: the stationary distribution and the differential values),
  checked against finite differences of ``env.objective``; the natural gradient is the
  minimum-norm solution (each state's Fisher block is singular along ``theta[:, s] + c``).
* Sampled: GPOMDP (sgd) vs NAC on the environment's discounted objective (0.95, horizon 100).

Step sizes: every method runs a small grid of fixed steps (printed); the table marks the one that
is best by the stated rule (LQ: the gain settles within 5% of Riccati soonest — for the sampled
runs: on the most seeds, with the fewest collapsed runs, then soonest — ties to the larger final
return; two-state: reaches 90% of the optimum soonest). Every grid row is printed, so no rule hides
a result. The two-state exact part also sizes both steps for an equal first-step KL (0.01), and
its plots show those equal-KL runs.

    .venv/bin/python bench/vanilla_vs_natural.py [--quick] [--out runs/vanilla_vs_natural]
"""

from __future__ import annotations

import argparse
import math
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from torch import nn

import mbpg  # noqa: F401  (registers the environments)
from mbpg.learners.likelihood_ratio import GPOMDP, LikelihoodRatioConfig
from mbpg.learners.nac import NAC, NACConfig
from mbpg.policies import LinearGaussianPolicy, SoftmaxPolicy

LQ_ID, TWO_ID = "mbpg/LinearQuadratic-v0", "mbpg/TwoState-v0"
GAIN_TOL = 0.05  # the gain has "converged" once |K - K*| <= 5% K* for the rest of the run


# --------------------------------------------------------------------------------------------
# helpers


def table(headers: list[str], rows: list[list], title: str) -> str:
    cells = [[_fmt(c) for c in r] for r in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) for i, h in enumerate(headers)]
    line = "  ".join(h.rjust(w) for h, w in zip(headers, widths, strict=True))
    out = [title, line, "-" * len(line)]
    out += ["  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)) for r in cells]
    return "\n".join(out)


def _fmt(c) -> str:
    if isinstance(c, float):
        if math.isnan(c):
            return "-"
        return f"{c:.4g}"
    return str(c)


def settled_at(gain: np.ndarray, k_star: float) -> int | None:
    """First iteration (1-based) after which ``|K - K*| <= GAIN_TOL K*`` holds to the end."""
    ok = np.abs(-gain - k_star) <= GAIN_TOL * k_star
    if not len(ok) or not ok[-1]:
        return None
    bad = np.flatnonzero(~ok)
    return int(bad[-1] + 2) if len(bad) else 1


class SigmaGaussianPolicy(LinearGaussianPolicy):
    """``u ~ N(W x, sigma^2)`` with ``sigma`` itself the parameter (the lecture's parametrisation).

    Parameters in order: ``linear.weight``, ``sigma``. A step that makes ``sigma <= 0`` ends the
    run (the distribution no longer exists); the bench reports it as a collapse.
    """

    def __init__(self, observation_space, action_space, *, std: float = 1.0) -> None:
        super().__init__(observation_space, action_space, std=std, learn_std=False)
        self.sigma = nn.Parameter(torch.full((self.act_dim,), float(std), dtype=torch.float64))

    @property
    def std(self) -> np.ndarray:
        return self.sigma.detach().numpy().copy()

    def _mean_std(self, obs):
        mean = self.linear(self.features(obs))
        return mean, self.sigma.expand_as(mean)


# --------------------------------------------------------------------------------------------
# Part 1: scalar LQ


class ScalarLQ:
    """Exact objective, gradient and Fisher of ``u ~ N(W x, sigma^2)`` on the scalar preset."""

    def __init__(self) -> None:
        self.env = gym.make(LQ_ID, preset="scalar")
        p = self.env.unwrapped.problem
        self.p = p
        self.k_star = float(self.env.unwrapped.riccati()[0][0, 0])
        self.optimum = -self.env.unwrapped.policy_cost(np.array([[self.k_star]]), horizon=p.horizon)

    def J(self, W: float, sigma: float) -> float:
        """Expected discounted return of the 50-step episodes (raises ValueError if unstable)."""
        with np.errstate(all="raise"):
            try:
                return -self.env.unwrapped.policy_cost(
                    np.array([[-W]]), action_std=sigma, horizon=self.p.horizon
                )
            except FloatingPointError as error:
                raise ValueError(f"the cost overflowed at W={W}, sigma={sigma}") from error

    def grad_fisher(self, W: float, sigma: float, *, log_param: bool, h: float = 1e-6):
        """``(grad [2], Fisher [2, 2])`` in ``(W, log sigma)`` or ``(W, sigma)``."""
        ls = math.log(sigma)
        gW = (self.J(W + h, sigma) - self.J(W - h, sigma)) / (2 * h)
        gl = (self.J(W, math.exp(ls + h)) - self.J(W, math.exp(ls - h))) / (2 * h)
        p = self.p
        A, B, sw, g = p.A[0, 0], p.B[0, 0], p.noise_cov[0, 0], p.discount
        S, X, T, wt = p.init_cov[0, 0] + p.init_mean[0] ** 2, 0.0, 0.0, 1.0
        for _ in range(p.horizon):
            X, T = X + wt * S, T + wt
            S = (A + B * W) ** 2 * S + B * B * sigma**2 + sw
            wt *= g
        if log_param:
            return np.array([gW, gl]), np.diag([X / sigma**2, 2 * T])
        return np.array([gW, gl / sigma]), np.diag([X / sigma**2, 2 * T / sigma**2])


def lq_exact(lqp: ScalarLQ, iterations: int) -> tuple[list[list], dict]:
    grids = {
        "vanilla, log sigma": (False, True, [1e-4, 2e-4, 5e-4, 1e-3]),
        "vanilla, sigma": (False, False, [1e-4, 2e-4, 5e-4, 1e-3]),
        "natural, log sigma": (True, True, [0.01, 0.03, 0.1, 0.2]),
        "natural, sigma": (True, False, [0.01, 0.03, 0.1, 0.2]),
    }
    rows, curves = [], {}
    for name, (natural, log_param, steps) in grids.items():
        best = None
        for lr in steps:
            W, s = 0.0, 1.0
            hist, note = [(0.0, 1.0, lqp.J(0.0, 1.0))], ""
            for it in range(iterations):
                try:
                    g, F = lqp.grad_fisher(W, s, log_param=log_param)
                except ValueError:
                    note = f"diverged at {it}"
                    break
                d = np.linalg.solve(F, g) if natural else g
                W += lr * d[0]
                s = s * math.exp(lr * d[1]) if log_param else s + lr * d[1]
                if not s > 0:
                    note = f"sigma<=0 at {it + 1}"
                    break
                try:
                    hist.append((W, s, lqp.J(W, s)))
                except ValueError:
                    note = f"diverged at {it + 1}"
                    break
            h = np.array(hist)
            at = settled_at(h[1:, 0], lqp.k_star) if not note else None
            row = [
                name,
                lr,
                at if at else "never",
                h[at, 1] if at else float("nan"),
                h[-1, 1],
                -h[-1, 0],
                h[-1, 2],
                note,
            ]
            rows.append(row)
            key = (at if at else 10**9, -h[-1, 2])
            if best is None or key < best[0]:
                best = (key, lr, h, row)
        best[3][-1] = (best[3][-1] + " <- chosen").strip()
        curves[f"{name} (step {best[1]:g})"] = best[2]
    return rows, curves


def lq_sampled(lqp: ScalarLQ, iterations: int, seeds: list[int]) -> tuple[list[list], dict]:
    env = lqp.env
    methods = {
        "GPOMDP sgd, log sigma": ("gpomdp", LinearGaussianPolicy, [1e-4, 2e-4, 5e-4]),
        "GPOMDP sgd, sigma": ("gpomdp", SigmaGaussianPolicy, [1e-4, 2e-4, 5e-4]),
        "NAC, log sigma": ("nac", LinearGaussianPolicy, [0.01, 0.03, 0.1]),
    }
    rows, curves = [], {}
    for name, (kind, cls, steps) in methods.items():
        best = None
        for lr in steps:
            runs, notes = [], []
            for seed in seeds:
                pol = cls(env.observation_space, env.action_space, std=1.0)
                if kind == "gpomdp":
                    cfg = LikelihoodRatioConfig(
                        learning_rate=lr,
                        batch_episodes=20,
                        discount=lqp.p.discount,
                        baseline="optimal",
                        optimizer="sgd",
                        num_envs=20,
                        seed=seed,
                    )
                    learner = GPOMDP(pol, cfg)
                else:
                    cfg = NACConfig(
                        learning_rate=lr, batch_steps=1000, num_envs=20, discount=lqp.p.discount, seed=seed
                    )
                    learner = NAC(pol, cfg)
                hist = [(0.0, 1.0, lqp.J(0.0, 1.0))]
                note = ""
                for it in range(iterations):
                    try:
                        learner.learn(LQ_ID, total_steps=1000, progress=False)
                        W, s = float(pol.gain[0, 0]), float(pol.std[0])
                        if not s > 0:
                            raise ValueError("sigma<=0")
                        hist.append((W, s, lqp.J(W, s)))
                    except (ValueError, FloatingPointError) as error:
                        note = "sigma<=0" if "sigma" in str(error) or "scale" in str(error) else "diverged"
                        note += f" at {it + 1}"
                        break
                runs.append(np.array(hist))
                notes.append(note)
            finished = [r for r, n in zip(runs, notes, strict=True) if not n]
            ats = [settled_at(r[1:, 0], lqp.k_star) for r in finished]
            ok = [a for a in ats if a]
            med_at = float(np.median(ok)) if len(ok) == len(seeds) else float("nan")
            sig_at = (
                float(np.median([r[a, 1] for r, a in zip(finished, ats, strict=True) if a]))
                if ok
                else float("nan")
            )
            final = [r[-1] for r in finished]
            row = [
                name,
                lr,
                f"{len(ok)}/{len(seeds)}",
                med_at,
                sig_at,
                float(np.median([f[1] for f in final])) if final else float("nan"),
                float(np.median([-f[0] for f in final])) if final else float("nan"),
                float(np.median([f[2] for f in final])) if final else float("nan"),
                "; ".join(n for n in notes if n),
            ]
            rows.append(row)
            collapsed = sum(1 for n in notes if n)
            key = (len(seeds) - len(ok), collapsed, med_at if ok else 1e9, -(row[7] if final else -1e18))
            if best is None or key < best[0]:
                best = (key, lr, runs, row)
        best[3][-1] = (best[3][-1] + " <- chosen").strip()
        curves[f"{name} (step {best[1]:g})"] = best[2]
    return rows, curves


# --------------------------------------------------------------------------------------------
# Part 2: two-state MDP


class TwoStateExact:
    """Exact objective, gradient and Fisher of a tabular softmax ``theta [2 actions, 2 states]``."""

    def __init__(self, variant: str) -> None:
        self.env = gym.make(TWO_ID, variant=variant).unwrapped
        self.variant = variant
        self.optimum = self.env.objective(np.array([[0.0, 1.0], [1.0, 0.0]]))  # switch in 0, stay in 1

    @staticmethod
    def pi(theta: np.ndarray) -> np.ndarray:
        """``pi [K, s, a]`` from ``theta [K, a, s]`` (the SoftmaxPolicy's ``linear.weight``)."""
        z = np.swapaxes(theta, 1, 2)
        z = np.exp(z - z.max(axis=2, keepdims=True))
        return z / z.sum(axis=2, keepdims=True)

    def quantities(self, theta: np.ndarray):
        """``(J [K], grad [K, 4], natural [K, 4], fisher [K, 4, 4])`` for a batch of ``theta [K, 2, 2]``."""
        env, K = self.env, len(theta)
        pi = self.pi(theta)
        Ppi = np.einsum("ksa,sat->kst", pi, env.P)
        r = np.sum(pi * env.R, axis=2)
        eye = np.broadcast_to(np.eye(2), (K, 2, 2))
        if self.variant == "discounted":
            g = env.discount
            V = np.linalg.solve(eye - g * Ppi, r[..., None])[..., 0]
            Q = env.R + g * np.einsum("sat,kt->ksa", env.P, V)
            d = np.linalg.solve(
                np.swapaxes(eye - g * Ppi, 1, 2), np.broadcast_to(env.start_distribution, (K, 2))[..., None]
            )[..., 0]
            J = V @ env.start_distribution
        else:
            p, q = pi[:, 0, 1], pi[:, 1, 1]
            d = np.stack([q, p], axis=1) / (p + q)[:, None]
            rho = np.sum(d * r, axis=1)
            # differential values h = (I - P_pi + 1 d')^-1 (r - rho)  (Puterman 1994, Sec. 8.2)
            h = np.linalg.solve(eye - Ppi + d[:, None, :], (r - rho[:, None])[..., None])[..., 0]
            Q = env.R - rho[:, None, None] + np.einsum("sat,kt->ksa", env.P, h)
            J = rho
        A = Q - np.sum(pi * Q, axis=2, keepdims=True)
        grad = np.swapaxes(d[:, :, None] * pi * A, 1, 2).reshape(K, 4)  # flat order theta[a, s]
        blocks = d[:, :, None, None] * (pi[..., :, None] * eye[:, None] - pi[..., :, None] * pi[..., None, :])
        fisher = np.zeros((K, 4, 4))
        for s in range(2):
            idx = np.array([s, 2 + s])  # theta[0, s], theta[1, s]
            fisher[:, idx[:, None], idx[None, :]] = blocks[:, s]
        # minimum-norm natural gradient per state block (pinv: the blocks are singular by construction)
        gblk = np.swapaxes(grad.reshape(K, 2, 2), 1, 2)  # [K, s, a]
        nat = np.einsum("ksab,ksb->ksa", np.linalg.pinv(blocks, rcond=1e-12, hermitian=True), gblk)
        return J, grad, np.swapaxes(nat, 1, 2).reshape(K, 4), fisher

    def check_gradient(self, theta: np.ndarray, h: float = 1e-6) -> float:
        """Max abs error of the exact gradient against central differences of ``env.objective``."""
        _, grad, _, _ = self.quantities(theta[None])
        fd = np.zeros(4)
        for i in range(4):
            e = np.zeros(4)
            e[i] = h
            up, dn = (theta.ravel() + e).reshape(2, 2), (theta.ravel() - e).reshape(2, 2)
            fd[i] = (self.env.objective(self.pi(up[None])[0]) - self.env.objective(self.pi(dn[None])[0])) / (
                2 * h
            )
        return float(np.max(np.abs(fd - grad[0])))


def start_theta(p_stay0: float, p_stay1: float) -> np.ndarray:
    """``theta [a, s]`` with ``p(stay | s)`` as given (switch logits zero)."""
    return np.array([[math.log(p_stay0 / (1 - p_stay0)), math.log(p_stay1 / (1 - p_stay1))], [0.0, 0.0]])


def two_state_exact(starts: dict, max_iterations: int, kl: float) -> tuple[list[list], dict, list[str]]:
    rows, curves, checks = [], {}, []
    vanilla_steps, natural_steps = [0.1, 1.0, 10.0, 100.0, 1000.0], [0.1, 1.0, 10.0]
    for variant in ("average", "discounted"):
        ex = TwoStateExact(variant)
        target = 0.9 * ex.optimum
        for start_name, (ps0, ps1) in starts.items():
            th0 = start_theta(ps0, ps1)
            err = ex.check_gradient(th0)
            checks.append(f"{variant}, start {start_name}: |exact grad - finite differences| = {err:.2e}")
            J0, g0, w0, F0 = ex.quantities(th0[None])
            # equal first-step KL: 0.5 a^2 d'Fd = kl for each direction d at the start
            kl_steps = {
                "vanilla": math.sqrt(2 * kl / float(g0[0] @ F0[0] @ g0[0])),
                "natural": math.sqrt(2 * kl / float(w0[0] @ F0[0] @ w0[0])),
            }
            for method in ("vanilla", "natural"):
                steps = list(vanilla_steps if method == "vanilla" else natural_steps) + [kl_steps[method]]
                labels = [f"{s:g}" for s in steps[:-1]] + [f"{steps[-1]:.3g} (KL {kl:g})"]
                K = len(steps)
                theta = np.repeat(th0[None], K, axis=0)
                lr = np.array(steps)[:, None]
                hit = np.full(K, -1)
                record_at = set(np.unique(np.geomspace(1, max_iterations, 400).astype(int)).tolist())
                hist = {
                    "it": [0],
                    "J": [np.full(K, J0[0])],
                    "p_stay0": [np.full(K, ex.pi(th0[None])[0, 0, 0])],
                    "p_stay1": [np.full(K, ex.pi(th0[None])[0, 1, 0])],
                }
                for it in range(1, max_iterations + 1):
                    J, g, w, _ = ex.quantities(theta)
                    reached = (J >= target) & (hit < 0)
                    hit[reached] = it - 1
                    if (hit >= 0).all():
                        break
                    # runs that reached the target stop moving (a large natural step would
                    # otherwise saturate the softmax into overflow while the others continue)
                    active = (hit < 0)[:, None]
                    theta = theta + (active * lr * (w if method == "natural" else g)).reshape(K, 2, 2)
                    if it in record_at:
                        Jn = ex.quantities(theta)[0]
                        hist["it"].append(it)
                        hist["J"].append(Jn)
                        hist["p_stay0"].append(ex.pi(theta)[:, 0, 0])
                        hist["p_stay1"].append(ex.pi(theta)[:, 1, 0])
                fixed = [i for i in range(K - 1) if hit[i] >= 0]
                best = min(fixed, key=lambda i: hit[i]) if fixed else None
                for i in range(K):
                    mark = " <- best fixed" if i == best else ""
                    rows.append(
                        [
                            variant,
                            start_name,
                            method,
                            labels[i],
                            int(hit[i]) if hit[i] >= 0 else f"> {max_iterations}",
                            mark,
                        ]
                    )
                # the plot shows the equal-first-step-KL runs (the last of the grid): same step size
                # in policy space for both methods at the start
                pick = K - 1
                curves[(variant, start_name, method)] = (
                    np.array(hist["it"]),
                    np.array(hist["J"])[:, pick] / ex.optimum,
                    np.array(hist["p_stay0"])[:, pick],
                    np.array(hist["p_stay1"])[:, pick],
                    labels[pick],
                )
    return rows, curves, checks


def two_state_sampled(starts: dict, iterations: int, seeds: list[int]) -> tuple[list[list], dict]:
    ex = TwoStateExact("discounted")
    target = 0.9 * ex.optimum
    env = gym.make(TWO_ID)
    methods = {"GPOMDP sgd": ("gpomdp", [0.1, 1.0, 10.0]), "NAC": ("nac", [0.1, 1.0])}
    rows, curves = [], {}
    for start_name, (ps0, ps1) in starts.items():
        for name, (kind, steps) in methods.items():
            best = None
            for lr in steps:
                hits, runs = [], []
                for seed in seeds:
                    pol = SoftmaxPolicy(env.observation_space, env.action_space)
                    pol.theta = start_theta(ps0, ps1)
                    if kind == "gpomdp":
                        cfg = LikelihoodRatioConfig(
                            learning_rate=lr,
                            batch_episodes=10,
                            discount=ex.env.discount,
                            baseline="optimal",
                            optimizer="sgd",
                            num_envs=10,
                            seed=seed,
                        )
                        learner = GPOMDP(pol, cfg)
                    else:
                        cfg = NACConfig(
                            learning_rate=lr,
                            batch_steps=1000,
                            num_envs=10,
                            discount=ex.env.discount,
                            seed=seed,
                        )
                        learner = NAC(pol, cfg)
                    J = [ex.quantities(pol.theta[None])[0][0]]
                    hit = None
                    for it in range(1, iterations + 1):
                        learner.learn(TWO_ID, total_steps=1000, progress=False)
                        J.append(ex.quantities(pol.theta[None])[0][0])
                        if hit is None and J[-1] >= target:
                            hit = it
                            break
                    hits.append(hit)
                    runs.append(np.array(J) / ex.optimum)
                reached = [h for h in hits if h is not None]
                med = float(np.median(reached)) if len(reached) == len(seeds) else float("nan")
                row = [
                    start_name,
                    name,
                    lr,
                    f"{len(reached)}/{len(seeds)}",
                    med,
                    ", ".join(str(h) if h else f">{iterations}" for h in hits),
                    "",
                ]
                rows.append(row)
                # ties (e.g. no seed reached the target) go to the higher median final J / J*
                key = (
                    len(seeds) - len(reached),
                    med if reached else 1e9,
                    -float(np.median([r[-1] for r in runs])),
                )
                if best is None or key < best[0]:
                    best = (key, lr, runs, row)
            best[3][-1] = (
                "<- best" if best[0][0] < len(seeds) else "<- plotted (none reached; highest final J)"
            )
            curves[(start_name, f"{name} (step {best[1]:g})")] = best[2]
    return rows, curves


# --------------------------------------------------------------------------------------------
# plots


def plot_lq(curves: dict, lqp: ScalarLQ, path: Path, title: str, sampled: bool) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 3, figsize=(14, 4), dpi=110)
    for i, (label, data) in enumerate(curves.items()):
        color = f"C{i}"
        runs = data if sampled else [data]
        for j, h in enumerate(runs):
            its = np.arange(len(h))
            kw = dict(
                color=color,
                alpha=0.9 if j == 0 else 0.35,
                lw=1.4 if j == 0 else 0.8,
                label=label if j == 0 else None,
            )
            axes[0].plot(its, h[:, 2], **kw)
            axes[1].plot(its, h[:, 1], **kw)
            axes[2].plot(its, -h[:, 0], **kw)
    axes[0].axhline(lqp.optimum, color="k", ls=":", lw=1, label="Riccati optimum")
    axes[0].set_ylim(max(min(a.get_ylim()[0] for a in axes[:1]), 5 * lqp.optimum), lqp.optimum * 0.5)
    axes[0].set_ylabel("expected discounted return J")
    axes[1].set_ylabel("exploration sigma")
    axes[2].axhline(lqp.k_star, color="k", ls=":", lw=1)
    axes[2].set_ylabel("gain K = -W")
    for ax in axes:
        ax.set_xlabel("iteration")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def plot_two_state(exact: dict, sampled: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = sorted({(v, s) for v, s, _ in exact})
    fig, axes = plt.subplots(2, len(keys) + 1, figsize=(5 * (len(keys) + 1), 7.5), dpi=100, squeeze=False)
    for c, (variant, start) in enumerate(keys):
        for m, method in enumerate(("vanilla", "natural")):
            its, J, ps0, ps1, label = exact[(variant, start, method)]
            x = np.maximum(its, 1) if len(its) else its
            axes[0, c].semilogx(x, J, color=f"C{m}", label=f"{method} (step {label})")
            axes[1, c].semilogx(x, ps1, color=f"C{m}", label=f"{method}: p(stay | 1)")
            axes[1, c].semilogx(x, ps0, color=f"C{m}", ls="--", label=f"{method}: p(stay | 0)")
        axes[0, c].axhline(0.9, color="k", ls=":", lw=1)
        axes[0, c].set_title(f"exact, {variant}, start {start}", fontsize=9)
        axes[0, c].set_ylabel("J / J*")
        axes[1, c].set_ylabel("p(stay | s)")
        axes[1, c].legend(fontsize=7)
        axes[1, c].set_xlabel("iteration (log)")
        axes[0, c].legend(fontsize=7)
    ax = axes[0, -1]
    for i, ((start, label), runs) in enumerate(sampled.items()):
        for j, r in enumerate(runs):
            ax.plot(
                np.arange(len(r)),
                r,
                color=f"C{i}",
                alpha=1.0 if j == 0 else 0.4,
                label=f"{label}, start {start}" if j == 0 else None,
            )
    ax.axhline(0.9, color="k", ls=":", lw=1)
    ax.set_title("sampled (discounted), per seed", fontsize=9)
    ax.set_xlabel("iteration (1000 steps each)")
    ax.set_ylabel("J / J* (exact, of the current policy)")
    ax.legend(fontsize=6)
    axes[1, -1].axis("off")
    for a in axes.ravel():
        a.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


# --------------------------------------------------------------------------------------------


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="short version (fewer iterations and seeds)")
    parser.add_argument("--out", default="runs/vanilla_vs_natural", help="output folder for PNGs and tables")
    args = parser.parse_args(argv)
    torch.set_num_threads(1)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    quick = args.quick
    report: list[str] = []

    def emit(text: str) -> None:
        print(text + "\n", flush=True)
        report.append(text)

    t0 = time.perf_counter()
    lqp = ScalarLQ()
    emit(
        f"Scalar LQ: K* = {lqp.k_star:.4f}, optimal J (50 steps, discount {lqp.p.discount}) = "
        f"{lqp.optimum:.4f}; "
        f"start W = 0 (K = 0), sigma = 1, J = {lqp.J(0.0, 1.0):.3f}"
    )
    rows, curves = lq_exact(lqp, 100 if quick else 300)
    emit(
        table(
            ["method", "step", "gain settled at", "sigma then", "final sigma", "final K", "final J", "note"],
            rows,
            f"1a. Exact gradients, {100 if quick else 300} iterations ('settled': |K-K*| <= 5% K* "
            "from then on; chosen: settles soonest)",
        )
    )
    plot_lq(curves, lqp, out / "lq_exact.png", "Scalar LQ, exact gradients", sampled=False)

    seeds = [0] if quick else [0, 1, 2]
    its = 40 if quick else 100
    rows, curves = lq_sampled(lqp, its, seeds)
    emit(
        table(
            [
                "method",
                "step",
                "settled",
                "median settled at",
                "sigma then",
                "final sigma",
                "final K",
                "final J",
                "note",
            ],
            rows,
            f"1b. Sampled, 1000 steps per iteration, {its} iterations, seeds {seeds} (medians over seeds; "
            "J, sigma, K exact for the learned parameters)",
        )
    )
    plot_lq(
        curves, lqp, out / "lq_sampled.png", "Scalar LQ, sampled learners (one line per seed)", sampled=True
    )

    starts = {"0.9/0.1": (0.9, 0.1), "0.95/0.2": (0.95, 0.2)}
    max_its = 20_000 if quick else 300_000
    rows, ex_curves, checks = two_state_exact(starts, max_its, kl=0.01)
    for c in checks:
        emit(c)
    emit(
        table(
            ["objective", "start p(stay|0)/p(stay|1)", "method", "step", "iterations to 90% of J*", ""],
            rows,
            "2a. Two-state MDP, exact gradients: iterations to reach 90% of the optimum",
        )
    )
    ratio_rows = []
    for variant in ("average", "discounted"):
        for start in starts:
            best = {}
            for r in rows:
                if r[0] == variant and r[1] == start and "best" in r[5]:
                    best[r[2]] = r[4]
            kl = {r[2]: r[4] for r in rows if r[0] == variant and r[1] == start and "KL" in r[3]}

            def ratio(d):
                v, n = d.get("vanilla"), d.get("natural")
                if n is None or isinstance(n, str) or n == 0:
                    return "-"
                if v is None or isinstance(v, str):
                    return f"> {max_its / max(n, 1):.3g}"
                return f"{v / max(n, 1):.3g}"

            ratio_rows.append(
                [
                    variant,
                    start,
                    best.get("vanilla", f"> {max_its}"),
                    best.get("natural", "-"),
                    ratio(best),
                    kl.get("vanilla"),
                    kl.get("natural"),
                    ratio(kl),
                ]
            )
    emit(
        table(
            [
                "objective",
                "start",
                "vanilla (best fixed)",
                "natural (best fixed)",
                "ratio",
                "vanilla (equal KL)",
                "natural (equal KL)",
                "ratio (KL)",
            ],
            ratio_rows,
            "2b. Plateau escape, vanilla / natural iterations (a natural count of 0 is taken as 1)",
        )
    )

    s_its = 60 if quick else 150
    s_starts = {"0.95/0.2": starts["0.95/0.2"]} if quick else starts
    rows, s_curves = two_state_sampled(s_starts, s_its, seeds)
    emit(
        table(
            ["start", "method", "step", "reached", "median iterations", "per seed", ""],
            rows,
            f"2c. Two-state MDP, sampled learners (discounted 0.95, horizon 100; 1000 steps per iteration, "
            "at most "
            f"{s_its} iterations, seeds {seeds}): iterations to 90% of J*",
        )
    )
    plot_two_state(ex_curves, s_curves, out / "two_state.png")
    emit(
        f"PNGs: {out / 'lq_exact.png'}, {out / 'lq_sampled.png'}, {out / 'two_state.png'}; "
        f"wall time {time.perf_counter() - t0:.0f} s"
    )
    (out / "tables.txt").write_text("\n\n".join(report) + "\n")


if __name__ == "__main__":
    main()
