"""How good is the learned ensemble on REAL Pendulum-v1 transitions?

For each seed: collect transitions from gymnasium's Pendulum-v1 with uniformly random torques and
with a swing-up policy (energy pumping, then LQR near the top, plus noise), fit an
:class:`mbpg.models.EnsembleModel` on part of the episodes, and measure on held-out *episodes*
(other reset seeds):

* ``nMSE`` — the normalised MSE of the predicted one-step state change,
  ``mean_j E[(d_hat_j - d_j)^2] / Var_train(d_j)`` (1 is the error of predicting the mean change
  on data like the training set), on the random-action test episodes and on the policy test
  episodes; ``holdout_nmse`` is the fit's own (random 10% of the training transitions, normalised
  by their variance); least squares (a linear model) is the reference;
* ``cal`` — the fraction of test residuals within 2 predicted standard deviations (0.954 if
  calibrated);
* the predicted variance far from the data over near it: mean total variance (aleatoric plus the
  members' disagreement) and mean epistemic variance (the members' disagreement alone) at inputs
  outside the data (speeds and torques three times the largest seen) over the same at the test
  inputs.

Run: ``.venv/bin/python bench/ensemble_pendulum.py`` (``--quick`` for a short version).
"""

from __future__ import annotations

import argparse
import time

import gymnasium as gym
import numpy as np
import torch

from mbpg import lq
from mbpg.models import EnsembleModel, LinearRegressionModel, PendulumModel, Transitions


def swing_up_action(obs: np.ndarray, gain: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
    """Energy pumping ``u = 2 sign(theta_dot (e_up - e))`` below the top, LQR ``-K (theta, theta_dot)``
    near it, plus Gaussian noise, clipped to +-2 (Pendulum-v1's ``e = theta_dot^2 / 2 + 15 cos``)."""
    cos, sin, theta_dot = (float(v) for v in obs)
    theta = np.arctan2(sin, cos)
    if cos > 0.85:
        u = -(gain @ np.array([theta, theta_dot]))[0]
    else:
        energy = theta_dot**2 / 2 + 15.0 * cos
        u = 2.0 * np.sign(theta_dot * (15.0 - energy) + 1e-9)
    return np.clip([u + noise * rng.normal()], -2.0, 2.0).astype(np.float32)


def collect(episodes: int, *, policy: bool, seed: int) -> Transitions:
    """Real Pendulum-v1 transitions of ``episodes`` episodes (200 steps each)."""
    env = gym.make("Pendulum-v1")
    rng = np.random.default_rng(seed)
    A, B = PendulumModel().upright_linearization()
    gain, _ = lq.dlqr(A, B, np.diag([1.0, 0.1]), np.array([[0.001]]))
    states, actions, nexts = [], [], []
    for e in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + e)
        done = False
        while not done:
            if policy:
                a = swing_up_action(obs, gain, rng, noise=0.3)
            else:
                a = rng.uniform(-2.0, 2.0, size=1).astype(np.float32)
            nxt, _, terminated, truncated, _ = env.step(a)
            states.append(obs)
            actions.append(a)
            nexts.append(nxt)
            obs, done = nxt, terminated or truncated
    return Transitions(np.array(states), np.array(actions), np.array(nexts))


def normalized_mse(pred_next: np.ndarray, data: Transitions, scale: np.ndarray) -> float:
    """``mean_j E[(d_hat_j - d_j)^2] / scale_j`` (``scale``: the training set's ``Var(d_j)``: a test
    set's own variance is tiny for a random-torque episode that barely leaves the bottom)."""
    delta = data.next_states - data.states
    err = ((pred_next - data.states - delta) ** 2).mean(0)
    return float((err / scale).mean())


def run_seed(seed: int, *, episodes: int, epochs: int, ensemble_size: int, hidden: tuple[int, ...]) -> dict:
    torch.manual_seed(seed)  # nothing in mbpg draws from it; set so that a stray use is reproducible
    train = _concat(
        collect(episodes, policy=False, seed=seed), collect(episodes, policy=True, seed=seed + 100)
    )
    test_random = collect(max(2, episodes // 2), policy=False, seed=seed + 200)
    test_policy = collect(max(2, episodes // 2), policy=True, seed=seed + 300)
    scale = (train.next_states - train.states).var(0)
    model = EnsembleModel(3, 1, ensemble_size=ensemble_size, hidden_sizes=hidden, batch_size=64, seed=seed)
    start = time.perf_counter()
    fit = model.fit(train, epochs=epochs, holdout_fraction=0.1, seed=seed)
    fit_time = time.perf_counter() - start
    linear = LinearRegressionModel()
    linear.fit(train)
    test_all = _concat(test_random, test_policy)
    mean, var = model.predict(test_all.states, test_all.actions)
    calibration = float((np.abs(test_all.next_states - mean) <= 2 * np.sqrt(var)).mean())
    # Far from the data: speeds and torques three times the largest seen in training.
    far_states, far_actions = test_all.states.copy(), test_all.actions.copy()
    far_states[:, 2] *= 3.0 * np.abs(train.states[:, 2]).max() / max(np.abs(far_states[:, 2]).max(), 1e-9)
    far_actions *= 3.0
    near_total = float(var.mean())
    far_total = float(model.predict(far_states, far_actions)[1].mean())
    near_epi = float(model.predict_members(test_all.states, test_all.actions)[0].var(0).mean())
    far_epi = float(model.predict_members(far_states, far_actions)[0].var(0).mean())
    return {
        "seed": seed,
        "train": len(train),
        "epochs": fit.epochs,
        "holdout_nmse": fit.holdout_normalized_mse,
        "nmse_random": normalized_mse(
            model.step(test_random.states, test_random.actions), test_random, scale
        ),
        "nmse_policy": normalized_mse(
            model.step(test_policy.states, test_policy.actions), test_policy, scale
        ),
        "linear_random": normalized_mse(
            linear.step(test_random.states, test_random.actions), test_random, scale
        ),
        "linear_policy": normalized_mse(
            linear.step(test_policy.states, test_policy.actions), test_policy, scale
        ),
        "calibration": calibration,
        "var_ratio": far_total / near_total,
        "epistemic_ratio": far_epi / near_epi,
        "fit_s": fit_time,
    }


def _concat(a: Transitions, b: Transitions) -> Transitions:
    return Transitions(
        np.concatenate([a.states, b.states]),
        np.concatenate([a.actions, b.actions]),
        np.concatenate([a.next_states, b.next_states]),
    )


COLUMNS = (
    ("seed", "{:d}"),
    ("train", "{:d}"),
    ("epochs", "{:d}"),
    ("holdout_nmse", "{:.2e}"),
    ("nmse_random", "{:.2e}"),
    ("nmse_policy", "{:.2e}"),
    ("linear_random", "{:.2e}"),
    ("linear_policy", "{:.2e}"),
    ("calibration", "{:.3f}"),
    ("var_ratio", "{:.1f}"),
    ("epistemic_ratio", "{:.1f}"),
    ("fit_s", "{:.1f}"),
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer episodes, epochs and members")
    parser.add_argument("--seeds", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.quick:
        options = dict(episodes=2, epochs=20, ensemble_size=3, hidden=(64, 64))
    else:
        options = dict(episodes=5, epochs=100, ensemble_size=5, hidden=(200, 200))
    print(
        f"EnsembleModel on real Pendulum-v1 transitions ({options['episodes']} random + "
        f"{options['episodes']} swing-up episodes per seed; {options['ensemble_size']} members "
        f"{options['hidden']}; nMSE of the one-step change on held-out episodes, over the training variance)"
    )
    rows = [run_seed(s, **options) for s in range(args.seeds)]
    header = " | ".join(f"{name:>15}" for name, _ in COLUMNS)
    print(header)
    print("-" * len(header))
    for row in rows:
        print(" | ".join(f"{fmt.format(row[name]):>15}" for name, fmt in COLUMNS))
    print("-" * len(header))
    summary = []
    for name, _ in COLUMNS:
        if name == "seed":
            summary.append(f"{'mean+-std':>15}")
            continue
        values = np.array([row[name] for row in rows], dtype=float)
        cell = (
            f"{values.mean():.3g}+-{values.std():.1g}" if name not in ("train",) else f"{values.mean():.0f}"
        )
        summary.append(f"{cell:>15}")
    print(" | ".join(summary))


if __name__ == "__main__":
    main()
