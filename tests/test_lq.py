"""Closed-form LQ maths: known answers, python-control, Monte Carlo rollouts of the vector env."""

from __future__ import annotations

import control
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import mbpg.envs  # noqa: F401  (registers the ids)
from mbpg import lq
from mbpg.envs import LinearQuadraticVectorEnv

GOLDEN = (1.0 + np.sqrt(5.0)) / 2.0


def test_dlqr_equals_python_control_undiscounted():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(3, 3))
    B = rng.normal(size=(3, 2))
    Q = np.diag([1.0, 2.0, 0.5])
    R = np.array([[1.0, 0.2], [0.2, 2.0]])
    K, P = lq.dlqr(A, B, Q, R)
    K_ref, P_ref, _ = control.dlqr(A, B, Q, R)
    np.testing.assert_allclose(K, K_ref, rtol=0, atol=1e-10)
    np.testing.assert_allclose(P, P_ref, rtol=0, atol=1e-10)


def test_scalar_closed_forms():
    # A = 1, B = 1, Q = 1, R = 1: P = 1 + P - P^2 / (1 + P)  =>  P^2 = P + 1, the golden ratio.
    K, P = lq.dlqr(1.0, 1.0, 1.0, 1.0)
    assert P[0, 0] == pytest.approx(GOLDEN, abs=1e-12)
    assert K[0, 0] == pytest.approx(GOLDEN / (1.0 + GOLDEN), abs=1e-12)  # = 1 / golden
    # A = 0: nothing to control; P = Q, K = 0.
    K, P = lq.dlqr(0.0, 1.0, 3.0, 2.0)
    assert P[0, 0] == pytest.approx(3.0, abs=1e-12)
    assert K[0, 0] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize("discount", [0.5, 0.95, 0.99])
def test_discounted_scalar_riccati(discount):
    # A = B = Q = R = 1 discounted: gamma P^2 + (1 - 2 gamma) P - 1 = 0 (positive root),
    # K = gamma P / (1 + gamma P).
    g = discount
    P_exact = ((2 * g - 1) + np.sqrt((1 - 2 * g) ** 2 + 4 * g)) / (2 * g)
    K, P = lq.dlqr(1.0, 1.0, 1.0, 1.0, discount=g)
    assert P[0, 0] == pytest.approx(P_exact, abs=1e-10)
    assert K[0, 0] == pytest.approx(g * P_exact / (1 + g * P_exact), abs=1e-10)


def test_discounted_riccati_equation_holds():
    rng = np.random.default_rng(1)
    A, B = rng.normal(size=(4, 4)), rng.normal(size=(4, 2))
    Q, R = np.eye(4), 0.5 * np.eye(2)
    g = 0.9
    K, P = lq.dlqr(A, B, Q, R, discount=g)
    S = R + g * B.T @ P @ B
    residual = Q + g * A.T @ P @ A - g**2 * A.T @ P @ B @ np.linalg.solve(S, B.T @ P @ A) - P
    np.testing.assert_allclose(residual, 0.0, atol=1e-8)
    np.testing.assert_allclose(K, g * np.linalg.solve(S, B.T @ P @ A), atol=1e-10)


def test_lyapunov_value_scalar():
    # P = m + gamma a^2 P  =>  P = m / (1 - gamma a^2).
    P = lq.lyapunov_value([[0.4]], [[1.25]], discount=0.95)
    assert P[0, 0] == pytest.approx(1.25 / (1 - 0.95 * 0.16), abs=1e-12)


def test_linear_policy_cost_scalar_known_answers():
    # a = 0.9, b = 1, k = 0.5, q = r = 1, gamma = 0.95, x0 = 1: c = 0.4, m = q + k^2 r = 1.25.
    kwargs = dict(discount=0.95, init_mean=[1.0])
    J = lq.linear_policy_cost(0.9, 1.0, 1.0, 1.0, [[0.5]], **kwargs)
    assert J == pytest.approx(1.25 / (1 - 0.95 * 0.16), abs=1e-12)
    # Horizon 1: only c_0 = m x0^2; horizon 2 adds gamma m c^2 x0^2.
    assert lq.linear_policy_cost(0.9, 1, 1, 1, [[0.5]], horizon=1, **kwargs) == pytest.approx(1.25)
    assert lq.linear_policy_cost(0.9, 1, 1, 1, [[0.5]], horizon=2, **kwargs) == pytest.approx(
        1.25 + 0.95 * 1.25 * 0.16
    )
    # With action noise s_u = 0.3 and process noise s_w^2 = 0.04, x0 ~ N(1, 0.5):
    s_u2, s_w2, g, c2, m = 0.09, 0.04, 0.95, 0.16, 1.25
    injected = s_u2 + s_w2
    expected = m * ((1.5 + g / (1 - g) * injected) / (1 - g * c2)) + 1.0 * s_u2 / (1 - g)
    J = lq.linear_policy_cost(
        0.9,
        1.0,
        1.0,
        1.0,
        [[0.5]],
        sigma=0.3,
        noise_cov=[[s_w2]],
        discount=g,
        init_mean=[1.0],
        init_cov=[[0.5]],
    )
    assert J == pytest.approx(expected, abs=1e-12)


def test_finite_horizon_tends_to_infinite_horizon():
    rng = np.random.default_rng(2)
    A, B = 0.5 * rng.normal(size=(3, 3)), rng.normal(size=(3, 1))
    Q, R = np.eye(3), np.eye(1)
    K, _ = lq.dlqr(A, B, Q, R, discount=0.9)
    kwargs = dict(sigma=0.2, noise_cov=0.01 * np.eye(3), discount=0.9, init_cov=np.eye(3))
    infinite = lq.linear_policy_cost(A, B, Q, R, K, **kwargs)
    finite = lq.linear_policy_cost(A, B, Q, R, K, horizon=600, **kwargs)
    assert finite == pytest.approx(infinite, rel=1e-12)


def test_optimal_gain_cost_is_riccati_cost():
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])
    Q, R = np.eye(2), np.array([[0.1]])
    K, P = lq.dlqr(A, B, Q, R, discount=0.95)
    x0 = np.array([1.0, -0.5])
    W = 0.01 * np.eye(2)
    J = lq.linear_policy_cost(A, B, Q, R, K, noise_cov=W, discount=0.95, init_mean=x0)
    expected = x0 @ P @ x0 + 0.95 / 0.05 * np.trace(P @ W)
    assert J == pytest.approx(expected, rel=1e-10)
    assert lq.optimal_cost(P, noise_cov=W, discount=0.95, init_mean=x0) == pytest.approx(expected)


def test_unstable_closed_loop_raises():
    with pytest.raises(ValueError, match="unstable"):
        lq.linear_policy_cost(1.1, 1.0, 1.0, 1.0, [[0.0]], init_mean=[1.0])
    with pytest.raises(ValueError, match="unstable"):
        lq.lyapunov_value([[1.0]], [[1.0]], discount=1.0)
    # Discounting rescues a mildly unstable loop: sqrt(0.8) * 1.1 < 1.
    assert np.isfinite(lq.linear_policy_cost(1.1, 1.0, 1.0, 1.0, [[0.0]], discount=0.8))
    # A finite horizon is always finite.
    assert np.isfinite(lq.linear_policy_cost(2.0, 1.0, 1.0, 1.0, [[0.0]], horizon=10))


def test_undiscounted_noise_is_infinite():
    with pytest.raises(ValueError, match="discount"):
        lq.linear_policy_cost(0.5, 1.0, 1.0, 1.0, [[0.1]], sigma=0.1)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        (dict(Q=[[1.0, 2.0], [0.0, 1.0]]), "Q"),  # not symmetric
        (dict(Q=[[-1.0, 0.0], [0.0, 1.0]]), "Q"),  # not PSD
        (dict(R=[[0.0]]), "R"),  # not PD
        (dict(R=[[np.nan]]), "R"),
        (dict(B=np.ones((3, 1))), "B"),  # wrong rows
        (dict(A=np.ones((2, 3))), "A"),
    ],
)
def test_dlqr_validation_names_the_argument(kwargs, name):
    problem = dict(A=np.eye(2), B=np.ones((2, 1)), Q=np.eye(2), R=[[1.0]])
    problem.update(kwargs)
    with pytest.raises(ValueError, match=f"^{name}:"):
        lq.dlqr(**problem)


def test_dlqr_unstabilisable_raises():
    with pytest.raises(ValueError, match="stabilising"):
        lq.dlqr(2.0 * np.eye(2), np.zeros((2, 1)), np.eye(2), [[1.0]])


def _rollout_costs(env: LinearQuadraticVectorEnv, K, sigma, horizon, seed) -> np.ndarray:
    """Discounted cost of one episode per copy, for u = -K x + sigma * eps."""
    rng = np.random.default_rng(seed + 1)
    obs, _ = env.reset(seed=seed)
    total = np.zeros(env.num_envs)
    weight = 1.0
    for _ in range(horizon):
        actions = -obs @ K.T + sigma * rng.standard_normal((env.num_envs, K.shape[0]))
        obs, rewards, _, _, _ = env.step(actions)
        total -= weight * rewards
        weight *= env.discount
    return total


def _assert_within_standard_errors(samples, exact, k=4.0):
    se = samples.std(ddof=1) / np.sqrt(len(samples))
    assert abs(samples.mean() - exact) < k * se, (samples.mean(), exact, se)


def test_riccati_cost_matches_rollouts_of_the_optimal_controller():
    # Long horizon so gamma^H (0.95^300 ~ 2e-7) is negligible: the infinite-horizon closed form.
    env = LinearQuadraticVectorEnv(16384, preset="scalar", horizon=300)
    K = env.optimal_gain()
    costs = _rollout_costs(env, K, 0.0, 300, seed=0)
    _assert_within_standard_errors(costs, env.optimal_cost())


def test_linear_policy_cost_matches_monte_carlo_finite_and_infinite():
    env = LinearQuadraticVectorEnv(4096, preset="scalar")
    K = np.array([[0.3]])
    finite = env.policy_cost(K, action_std=0.5, horizon=env.horizon)
    _assert_within_standard_errors(_rollout_costs(env, K, 0.5, env.horizon, seed=1), finite)
    long_env = LinearQuadraticVectorEnv(4096, preset="scalar", horizon=300)
    infinite = long_env.policy_cost(K, action_std=0.5)
    _assert_within_standard_errors(_rollout_costs(long_env, K, 0.5, 300, seed=2), infinite)


def test_linear_policy_cost_matches_monte_carlo_cartpole_preset():
    env = LinearQuadraticVectorEnv(2048, preset="cartpole", horizon=120, action_bound=None)
    K = env.optimal_gain()
    exact = env.policy_cost(K, action_std=1.0, horizon=120)
    _assert_within_standard_errors(_rollout_costs(env, K, 1.0, 120, seed=3), exact)


@st.composite
def _systems(draw):
    n = draw(st.integers(1, 3))
    m = draw(st.integers(1, 2))
    seed = draw(st.integers(0, 2**31 - 1))
    rng = np.random.default_rng(seed)
    return rng.normal(size=(n, n)), rng.normal(size=(n, m)), draw(st.sampled_from([0.9, 1.0]))


@settings(max_examples=25, deadline=None)
@given(_systems())
def test_riccati_properties(system):
    A, B, discount = system
    n, m = B.shape
    Q, R = np.eye(n), np.eye(m)
    K, P = lq.dlqr(A, B, Q, R, discount=discount)
    np.testing.assert_allclose(P, P.T, atol=1e-10)
    assert np.min(np.linalg.eigvalsh(P)) >= -1e-10
    assert lq.spectral_radius(np.sqrt(discount) * (A - B @ K)) < 1.0
    # The Riccati gain's cost is x0' P x0, and it is no worse than a perturbed gain.
    x0 = np.ones(n)
    J = lq.linear_policy_cost(A, B, Q, R, K, discount=discount, init_mean=x0)
    assert J == pytest.approx(x0 @ P @ x0, rel=1e-7)
    perturbed = K + 1e-3 * np.ones_like(K)
    try:
        J_perturbed = lq.linear_policy_cost(A, B, Q, R, perturbed, discount=discount, init_mean=x0)
    except ValueError:
        return  # perturbed out of the stabilising set: infinitely worse
    assert J_perturbed >= J - 1e-9 * max(1.0, J)
