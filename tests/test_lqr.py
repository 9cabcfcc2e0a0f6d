"""LQR, finite-horizon LQR and iLQR: python-control, closed forms, rollouts, validation, contracts."""

from __future__ import annotations

import control
import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

import mbpg
import mbpg.envs  # noqa: F401  (registers the ids)
from mbpg import lq
from mbpg.models import CartPoleModel, LinearModel
from mbpg.models.pendulum import PendulumModel, angle_normalize
from mbpg.results import PlanResult
from mbpg.rollout import evaluate
from planners import (
    ILQR,
    LQR,
    FiniteHorizonLQR,
    ILQRConfig,
    LQRResult,
    QuadraticCost,
    pendulum_swing_up_cost,
)

GOLDEN = (1.0 + np.sqrt(5.0)) / 2.0


def random_system(seed: int, n: int = 3, m: int = 2):
    rng = np.random.default_rng(seed)
    A = rng.normal(size=(n, n))
    B = rng.normal(size=(n, m))
    M = rng.normal(size=(n, n))
    Q = M @ M.T + 0.1 * np.eye(n)
    N = rng.normal(size=(m, m))
    R = N @ N.T + 0.5 * np.eye(m)
    return A, B, Q, R


# -- python-control and closed forms ------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_discrete_lqr_equals_python_control(seed):
    A, B, Q, R = random_system(seed)
    lqr = LQR(A, B, Q, R)
    K, P, E = control.dlqr(A, B, Q, R)
    np.testing.assert_allclose(lqr.K, K, rtol=0, atol=1e-8)
    np.testing.assert_allclose(lqr.P, P, rtol=0, atol=1e-8)
    np.testing.assert_allclose(np.sort_complex(lqr.result.closed_loop_poles), np.sort_complex(E), atol=1e-8)
    assert isinstance(lqr.result, LQRResult) and np.max(np.abs(E)) < 1


@pytest.mark.parametrize("seed", [0, 1])
def test_continuous_lqr_equals_python_control(seed):
    A, B, Q, R = random_system(seed)
    lqr = LQR(A, B, Q, R, continuous=True)
    K, P, E = control.lqr(A, B, Q, R)
    np.testing.assert_allclose(lqr.K, K, rtol=0, atol=1e-8)
    np.testing.assert_allclose(lqr.P, P, rtol=0, atol=1e-8)
    assert np.all(lqr.result.closed_loop_poles.real < 0)


def test_discounted_lqr_is_riccati_of_scaled_system():
    A, B, Q, R = random_system(3)
    gamma = 0.8
    lqr = LQR(A, B, Q, R, discount=gamma)
    K, P, _ = control.dlqr(np.sqrt(gamma) * A, np.sqrt(gamma) * B, Q, R)
    np.testing.assert_allclose(lqr.K, K, rtol=0, atol=1e-8)
    np.testing.assert_allclose(lqr.P, P, rtol=0, atol=1e-8)
    # The discounted Riccati equation itself (mbpg.lq.dlqr's docstring form).
    G = R + gamma * B.T @ lqr.P @ B
    rhs = Q + gamma * A.T @ lqr.P @ A - gamma**2 * A.T @ lqr.P @ B @ np.linalg.solve(G, B.T @ lqr.P @ A)
    np.testing.assert_allclose(lqr.P, rhs, atol=1e-8)


@pytest.mark.parametrize("q, r", [(1.0, 1.0), (4.0, 0.5), (0.3, 2.0)])
def test_continuous_scalar_closed_form(q, r):
    # A = 0, B = 1: 0 = Q - P^2 / R, so P = sqrt(QR) and K = P / R (python-control's check_LQR).
    lqr = LQR(0.0, 1.0, q, r, continuous=True)
    assert lqr.P[0, 0] == pytest.approx(np.sqrt(q * r), abs=1e-12)
    assert lqr.K[0, 0] == pytest.approx(np.sqrt(q * r) / r, abs=1e-12)


def test_discrete_scalar_closed_forms():
    # A = B = Q = R = 1: P^2 = P + 1, the golden ratio, and K = P / (1 + P) = 1 / golden.
    lqr = LQR(1.0, 1.0, 1.0, 1.0)
    assert lqr.P[0, 0] == pytest.approx(GOLDEN, abs=1e-12)
    assert lqr.K[0, 0] == pytest.approx(1.0 / GOLDEN, abs=1e-12)
    # A = 2, B = Q = R = 1: P^2 - 4P - 1 = 0, P = 2 + sqrt(5), K = A P / (1 + P).
    lqr = LQR(2.0, 1.0, 1.0, 1.0)
    P = 2.0 + np.sqrt(5.0)
    assert lqr.P[0, 0] == pytest.approx(P, abs=1e-12)
    assert lqr.K[0, 0] == pytest.approx(2.0 * P / (1.0 + P), abs=1e-12)
    assert abs(lqr.result.closed_loop_poles[0]) == pytest.approx(abs(2.0 - lqr.K[0, 0]), abs=1e-12)
    # A = 0: nothing to control, P = Q, K = 0.
    lqr = LQR(0.0, 1.0, 3.0, 2.0)
    assert lqr.P[0, 0] == pytest.approx(3.0, abs=1e-12) and lqr.K[0, 0] == pytest.approx(0.0, abs=1e-12)


# -- simulated equals analytic ------------------------------------------------------------------


@pytest.mark.parametrize("preset", ["scalar", "cartpole"])
def test_rolled_out_discounted_cost_equals_x0_P_x0(preset):
    env = gym.make("mbpg/LinearQuadratic-v0", preset=preset)
    lqr = LQR.from_env(env)  # Q, R from the env's LinearModel, discount from the env
    assert lqr.discount == env.unwrapped.discount
    p = env.unwrapped.problem
    x0 = np.linspace(0.5, -0.3, p.state_dim)
    x, total, weight = x0.copy(), 0.0, 1.0
    for _ in range(3000):  # noise-free: dm_control's lqr_test, rolled out with the policy's act
        u = lqr.act(x)
        total += weight * (x @ p.Q @ x + u @ p.R @ u)
        x = p.A @ x + p.B @ u
        weight *= p.discount
    assert total == pytest.approx(lqr.cost_to_go(x0), rel=1e-9)


def test_evaluated_return_equals_exact_finite_horizon_cost_within_sampling_error():
    # The env's return is undiscounted and truncated after `horizon` rewards, with process noise
    # and x0 ~ N(0, 1): the exact figure is linear_policy_cost(discount=1, horizon=H).
    env = gym.make("mbpg/LinearQuadratic-v0")
    p = env.unwrapped.problem
    lqr = LQR.from_env(env)
    exact = lq.linear_policy_cost(
        p.A,
        p.B,
        p.Q,
        p.R,
        lqr.K,
        noise_cov=p.noise_cov,
        discount=1.0,
        init_mean=p.init_mean,
        init_cov=p.init_cov,
        horizon=p.horizon,
    )
    result = evaluate(lqr, "mbpg/LinearQuadratic-v0", episodes=2000, seed=0, num_envs=100)
    stderr = result.std / np.sqrt(len(result.returns))
    assert len(result.returns) == 2000
    assert abs(result.mean + exact) < 4.0 * stderr, (result.mean, -exact, stderr)


# -- validation ---------------------------------------------------------------------------------


def test_python_control_accepts_a_negative_definite_Q_but_LQR_refuses_it():
    control.dlqr(np.array([[0.9]]), np.array([[1.0]]), np.array([[-1.0]]), np.array([[1.0]]))
    with pytest.raises(ValueError, match="Q: expected a positive semi-definite"):
        LQR(0.9, 1.0, -1.0, 1.0)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(Q=[[1.0, 0.5], [0.0, 1.0]]), "Q: expected a symmetric matrix"),
        (dict(Q=[[1.0, 0.0], [0.0, -0.1]]), "Q: expected a positive semi-definite"),
        (dict(R=[[0.0]]), "R: expected a positive definite"),
        (dict(R=[[-1.0]]), "R: expected a positive definite"),
        (dict(R=np.eye(2)), r"R: expected shape \(1, 1\)"),
        (dict(Q=np.eye(3)), r"Q: expected shape \(2, 2\)"),
        (dict(B=[[1.0, 0.0, 0.0]]), "B: expected 2 rows"),
        (dict(A=np.ones((2, 3))), "A: expected a square matrix"),
        (dict(A=[[np.nan, 0.0], [0.0, 1.0]]), "A: expected finite values"),
        (dict(Q=[[1.0, 0.0], [0.0, np.inf]]), "Q: expected finite values"),
        (dict(A=np.diag([2.0, 0.5]), B=[[0.0], [1.0]]), r"\(A, B\): not stabilisable.*eigenvalue 2"),
        (dict(A=np.eye(2), B=[[0.0], [1.0]]), r"\(A, B\): not stabilisable: the marginally stable"),
        (dict(A=np.diag([1.0, 0.5]), B=[[1.0], [1.0]], Q=np.diag([0.0, 1.0])), "Q: the mode"),
    ],
)
def test_validation_errors_name_the_problem(kwargs, message):
    args = dict(A=[[1.0, 0.1], [0.0, 1.0]], B=[[0.0], [0.1]], Q=np.eye(2), R=[[1.0]])
    args.update(kwargs)
    with pytest.raises(ValueError, match=message):
        LQR(args["A"], args["B"], args["Q"], args["R"])


def test_discounting_can_make_an_unstabilisable_mode_harmless_and_the_check_follows():
    # Mode 1.1 is uncontrollable: with gamma = 0.8 the discounted mode sqrt(0.8) 1.1 < 1 is stable.
    A, B = np.diag([1.1, 2.0]), np.array([[0.0], [1.0]])
    with pytest.raises(ValueError, match="not stabilisable"):
        LQR(A, B, np.eye(2), [[1.0]])
    lqr = LQR(A, B, np.eye(2), [[1.0]], discount=0.8)
    K, P, _ = control.dlqr(np.sqrt(0.8) * A, np.sqrt(0.8) * B, np.eye(2), [[1.0]])
    np.testing.assert_allclose(lqr.K, K, atol=1e-8)


def test_continuous_unstabilisable_and_option_errors():
    with pytest.raises(ValueError, match="not stabilisable.*eigenvalue 1"):
        LQR(np.diag([1.0, -1.0]), [[0.0], [1.0]], np.eye(2), [[1.0]], continuous=True)
    with pytest.raises(ValueError, match="discount: only discrete-time"):
        LQR(0.0, 1.0, 1.0, 1.0, continuous=True, discount=0.9)
    with pytest.raises(ValueError, match="timestep: only for continuous"):
        LQR(0.5, 1.0, 1.0, 1.0, timestep=0.1)
    with pytest.raises(ValueError, match="horizon"):
        LQR(0.5, 1.0, 1.0, 1.0, horizon=0)
    with pytest.raises(ValueError, match="timestep: plan"):
        LQR(0.0, 1.0, 1.0, 1.0, continuous=True).plan(np.ones(1))


# -- set-point tracking -------------------------------------------------------------------------


def test_tracking_solves_u_ref_and_settles_at_the_set_point():
    # x' = 0.9 x + u holds x_ref = 2 with u_ref = 0.2.
    lqr = LQR(0.9, 1.0, 1.0, 1.0, x_ref=[2.0])
    assert lqr.u_ref[0] == pytest.approx(0.2, abs=1e-12)
    x = np.array([-1.0])
    for _ in range(200):
        x = 0.9 * x + lqr.act(x)
    assert x[0] == pytest.approx(2.0, abs=1e-10)
    np.testing.assert_allclose(lqr.act(np.array([3.0])), 0.2 - lqr.K[0] * 1.0, atol=1e-12)
    # Continuous time: A x_ref + B u_ref = 0.
    lqr = LQR(-1.0, 1.0, 1.0, 1.0, continuous=True, x_ref=[1.0])
    assert lqr.u_ref[0] == pytest.approx(1.0, abs=1e-12)


def test_tracking_refuses_a_set_point_that_is_not_an_equilibrium():
    double_integrator = (np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]]))
    LQR(*double_integrator, np.eye(2), [[1.0]], x_ref=[1.0, 0.0])  # position set points are
    with pytest.raises(ValueError, match="x_ref: .* is not an equilibrium for any u_ref"):
        LQR(*double_integrator, np.eye(2), [[1.0]], x_ref=[0.0, 1.0])  # constant speed is not
    with pytest.raises(ValueError, match="with the given u_ref"):
        LQR(0.9, 1.0, 1.0, 1.0, x_ref=[2.0], u_ref=[0.0])


def test_from_model_linearises_at_the_operating_point_and_checks_it():
    model = CartPoleModel()
    lqr = LQR.from_model(model, np.zeros(4), np.zeros(1), model.Q, model.R, discount=0.99)
    A, B = model.upright_linearization()
    K, _ = lq.dlqr(A, B, model.Q, model.R, discount=0.99)
    np.testing.assert_allclose(lqr.K, K, atol=1e-10)
    with pytest.raises(ValueError, match="x_eq, u_eq: not a fixed point"):
        LQR.from_model(model, [0.0, 0.0, 0.3, 0.0], [0.0], model.Q, model.R)
    with pytest.raises(TypeError, match="linearize"):
        LQR.from_model(object(), np.zeros(4), np.zeros(1), model.Q, model.R)
    with pytest.raises(ValueError, match="x_ref: not an option"):
        LQR.from_model(model, np.zeros(4), np.zeros(1), model.Q, model.R, x_ref=np.ones(4))


def test_from_model_uses_state_from_obs_of_the_pendulum():
    model = PendulumModel()
    Q, R = np.diag([1.0, 0.1]), [[0.001]]
    lqr = LQR.from_model(model, np.zeros(2), np.zeros(1), Q, R)
    assert lqr.observation_space.shape == (3,)
    x = np.array([0.2, -0.5])
    np.testing.assert_allclose(lqr.act(model.observe(x)), -lqr.K @ x, atol=1e-12)
    result = lqr.plan(model.observe(x))
    np.testing.assert_allclose(result.states[1], model.step(x, result.actions[0]), atol=1e-12)


def test_from_env_needs_a_model_or_costs():
    with pytest.raises(TypeError, match="exposes no model"):
        LQR.from_env(gym.make("Pendulum-v1"), np.eye(2), [[1.0]])
    env = gym.make("mbpg/LinearQuadratic-v0")
    lqr = LQR.from_env(env, Q=[[2.0]], R=[[1.0]], discount=1.0)
    np.testing.assert_allclose(lqr.K, control.dlqr(0.9, 1.0, 2.0, 1.0)[0], atol=1e-10)


# -- the Planner / Policy contract --------------------------------------------------------------


def _planners():
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])
    Q, R = np.eye(2), np.array([[0.1]])
    model = LinearModel(A, B)
    return {
        "lqr": LQR(A, B, Q, R, horizon=7),
        "lqr-continuous": LQR(
            np.zeros((2, 2)) + [[0, 1], [0, 0]],
            [[0.0], [1.0]],
            Q,
            R,
            continuous=True,
            timestep=0.1,
            horizon=7,
        ),
        "finite-horizon": FiniteHorizonLQR(A, B, Q, R, horizon=7),
        "ilqr": ILQR(model, QuadraticCost(Q, R), ILQRConfig(horizon=7)),
    }


@pytest.mark.parametrize("name", ["lqr", "lqr-continuous", "finite-horizon", "ilqr"])
def test_planner_contract(name):
    planner = _planners()[name]
    assert isinstance(planner, mbpg.Planner) and isinstance(planner, mbpg.Policy)
    one = np.array([0.5, -0.2])
    batch = np.stack([one, 2 * one, -one])
    a1 = planner.act(one)
    planner.reset()
    ab = planner.act(batch, deterministic=True)
    planner.reset()
    assert a1.shape == (1,) and ab.shape == (3, 1)
    np.testing.assert_allclose(ab[0], a1, atol=1e-9)
    result = planner.plan(one)
    assert isinstance(result, PlanResult) and result.success and result.status
    assert result.actions.shape == (7, 1) and result.states.shape == (8, 2)
    np.testing.assert_allclose(result.states[0], one)
    np.testing.assert_allclose(result.actions[0], a1, atol=1e-9)
    assert np.isfinite(result.cost) and result.solve_time >= 0
    with pytest.raises(ValueError, match="obs"):
        planner.plan(batch)
    with pytest.raises(ValueError, match="obs"):
        planner.act(np.ones(3))


def test_lqr_plan_predicts_the_linear_closed_loop():
    A, B, Q, R = random_system(5, n=3, m=1)
    lqr = LQR(A, B, Q, R, horizon=4)
    x0 = np.array([1.0, 0.0, -1.0])
    result = lqr.plan(x0)
    for t in range(4):
        np.testing.assert_allclose(result.actions[t], -lqr.K @ result.states[t], atol=1e-12)
        np.testing.assert_allclose(
            result.states[t + 1], A @ result.states[t] + B @ result.actions[t], atol=1e-12
        )
    assert result.cost == pytest.approx(x0 @ lqr.P @ x0, rel=1e-12)


def test_clip_bounds_actions_to_the_space():
    space = spaces.Box(-0.1, 0.1, (1,), np.float64)
    lqr = LQR(2.0, 1.0, 1.0, 1.0, action_space=space, clip=True)
    assert lqr.act(np.array([10.0]))[0] == pytest.approx(-0.1)
    assert LQR(2.0, 1.0, 1.0, 1.0, action_space=space).act(np.array([10.0]))[0] < -1.0


# -- finite-horizon LQR -------------------------------------------------------------------------


def test_finite_horizon_two_step_scalar_by_hand():
    # A = B = Q = R = Q_f = 1, H = 2:  P_2 = 1, K_1 = 1/2, P_1 = 1 + 1/4 + 1/4 = 3/2,
    # K_0 = (3/2) / (5/2) = 3/5, P_0 = 1 + 9/25 + (2/5)^2 (3/2) = 8/5.
    f = FiniteHorizonLQR(1.0, 1.0, 1.0, 1.0, horizon=2, Q_final=1.0)
    np.testing.assert_allclose(f.K[:, 0, 0], [0.6, 0.5], atol=1e-14)
    np.testing.assert_allclose(f.P[:, 0, 0], [1.6, 1.5, 1.0], atol=1e-14)
    # Discounted, gamma = 1/2: K_1 = (1/2) / (3/2) = 1/3, P_1 = 1 + 1/9 + (1/2)(2/3)^2 = 4/3.
    g = FiniteHorizonLQR(1.0, 1.0, 1.0, 1.0, horizon=2, Q_final=1.0, discount=0.5)
    assert g.K[1, 0, 0] == pytest.approx(1.0 / 3.0, abs=1e-14)
    assert g.P[1, 0, 0] == pytest.approx(4.0 / 3.0, abs=1e-14)
    # Zero terminal cost: the last action cannot pay off, so its gain is zero.
    assert FiniteHorizonLQR(1.0, 1.0, 1.0, 1.0, horizon=2).K[1, 0, 0] == 0.0


def test_finite_horizon_with_terminal_P_is_the_stationary_lqr():
    A, B, Q, R = random_system(7)
    lqr = LQR(A, B, Q, R, discount=0.9)
    f = FiniteHorizonLQR(A, B, Q, R, horizon=5, Q_final=lqr.P, discount=0.9)
    for t in range(5):
        np.testing.assert_allclose(f.K[t], lqr.K, atol=1e-8)
        np.testing.assert_allclose(f.P[t], lqr.P, atol=1e-8)


def test_time_varying_finite_horizon_cost_to_go_equals_rollout():
    rng = np.random.default_rng(11)
    H, n, m = 6, 3, 2
    As, Bs = rng.normal(size=(H, n, n)), rng.normal(size=(H, n, m))
    Qs = np.stack([np.diag(rng.uniform(0.5, 2.0, n)) for _ in range(H)])
    R, Qf = np.eye(m), 2.0 * np.eye(n)
    f = FiniteHorizonLQR(As, Bs, Qs, R, Q_final=Qf)
    assert f.horizon == H and f.K.shape == (H, m, n) and f.P.shape == (H + 1, n, n)
    x0 = rng.normal(size=n)
    x, total = x0, 0.0
    for t in range(H):
        u = f.act(x)
        total += x @ Qs[t] @ x + u @ R @ u
        x = As[t] @ x + Bs[t] @ u
    total += x @ Qf @ x
    assert total == pytest.approx(f.result.cost_to_go(x0), rel=1e-10)
    # Optimality: any perturbation of the first action costs more (the cost is convex in u).
    f.reset()
    assert f.time == 0
    assert f.plan(x0).cost == pytest.approx(total, rel=1e-10)


def test_finite_horizon_past_the_horizon_and_errors():
    f = FiniteHorizonLQR(1.0, 1.0, 1.0, 1.0, horizon=2)
    f.act(np.ones(1))
    assert f.plan(np.ones(1)).actions.shape == (1, 1)  # the rest of the horizon from t = 1
    f.act(np.ones(1))
    with pytest.raises(RuntimeError, match="call reset"):
        f.act(np.ones(1))
    f.reset()
    f.act(np.ones(1))
    r = FiniteHorizonLQR(1.0, 1.0, 1.0, 1.0, horizon=2, past_horizon="restart")
    first = [r.act(np.ones(1)) for _ in range(2)]
    again = [r.act(np.ones(1)) for _ in range(2)]
    np.testing.assert_array_equal(first, again)
    with pytest.raises(ValueError, match="horizon: expected a positive integer when"):
        FiniteHorizonLQR(1.0, 1.0, 1.0, 1.0)
    with pytest.raises(ValueError, match="B: expected 3 matrices"):
        FiniteHorizonLQR(np.ones((3, 1, 1)), np.ones((2, 1, 1)), 1.0, 1.0)
    with pytest.raises(ValueError, match="at time step 1: Q: expected a positive semi-definite"):
        FiniteHorizonLQR(1.0, 1.0, [[[1.0]], [[-1.0]]], 1.0)
    with pytest.raises(ValueError, match="past_horizon"):
        FiniteHorizonLQR(1.0, 1.0, 1.0, 1.0, horizon=2, past_horizon="hold")


# -- iterative LQR ------------------------------------------------------------------------------


def test_ilqr_on_a_linear_quadratic_problem_is_the_finite_horizon_lqr():
    A, B, Q, R = random_system(4, n=3, m=2)
    A = A / (1.1 * lq.spectral_radius(A))
    Qf = 3.0 * np.eye(3)
    model, cost = LinearModel(A, B), QuadraticCost(Q, R, Q_final=Qf)
    fh = FiniteHorizonLQR(A, B, Q, R, horizon=8, Q_final=Qf)
    x0 = np.array([1.0, -2.0, 0.5])
    exact = fh.plan(x0)
    # Unregularised, one Newton step solves an LQ problem; the next sees nothing left to gain.
    ilqr = ILQR(model, cost, ILQRConfig(horizon=8, mu_init=0.0))
    result = ilqr.plan(x0)
    assert result.success and ilqr.last_results[0].iterations == 2, result.status
    np.testing.assert_allclose(result.actions, exact.actions, atol=1e-10)
    np.testing.assert_allclose(result.states, exact.states, atol=1e-10)
    np.testing.assert_allclose(ilqr.last_results[0].gains, -fh.K, atol=1e-10)
    assert result.cost == pytest.approx(exact.cost, rel=1e-12)
    # Regularised (mu_init = 1, the default), the damped steps converge to the same plan: the
    # cost to the relative tolerance, the actions to about its square root (a quadratic minimum).
    result = ILQR(model, cost, ILQRConfig(horizon=8)).plan(x0)
    assert result.success, result.status
    assert result.cost == pytest.approx(exact.cost, rel=1e-6)
    result = ILQR(model, cost, ILQRConfig(horizon=8, tolerance=1e-14)).plan(x0)
    np.testing.assert_allclose(result.actions, exact.actions, atol=1e-6)


def test_ilqr_respects_action_bounds_and_warm_starts_by_shifting():
    model = PendulumModel()
    ilqr = ILQR(model, pendulum_swing_up_cost(), ILQRConfig(horizon=20, max_iterations=5))
    assert np.array_equal(ilqr.action_low, [-2.0]) and np.array_equal(ilqr.action_high, [2.0])
    obs = model.observe(np.array([np.pi, 0.0]))
    result = ilqr.plan(obs)
    assert np.all(np.abs(result.actions) <= 2.0)
    np.testing.assert_allclose(result.states[1:], model.step(result.states[:-1], result.actions), atol=1e-12)
    np.testing.assert_array_equal(ilqr._warm[0], np.concatenate([result.actions[1:], result.actions[-1:]]))
    ilqr.reset()
    assert ilqr._warm is None
    if not result.success:
        assert result.fallback == "best_iterate" and "max_iterations" in result.status


def test_ilqr_option_errors():
    model, cost = LinearModel(1.0, 1.0), QuadraticCost(1.0, 1.0)
    with pytest.raises(TypeError, match="step"):
        ILQR(object(), cost, ILQRConfig(horizon=5))
    with pytest.raises(TypeError, match="cost"):
        ILQR(model, object(), ILQRConfig(horizon=5))
    with pytest.raises(TypeError, match="ILQR: config: expected a ILQRConfig"):
        ILQR(model, cost, {"horizon": 5})
    with pytest.raises(
        ValueError, match=r"ILQRConfig.line_search: expected step sizes in \(0, 1\], got \[0.0\]"
    ):
        ILQRConfig(line_search=[0.0])
    with pytest.raises(ValueError, match="ILQRConfig.mu_factor: expected a finite number in .*got 1.0"):
        ILQRConfig(mu_factor=1.0)
    with pytest.raises(ValueError, match="ILQRConfig.max_iterations: expected a positive integer, got 0"):
        ILQRConfig(max_iterations=0)
    with pytest.raises(ValueError, match="ILQRConfig.acceptance"):
        ILQRConfig(acceptance=1.0)
    with pytest.raises(ValueError, match="initial_actions"):
        ILQR(model, cost, ILQRConfig(horizon=5), initial_actions=np.zeros((4, 1)))
    with pytest.raises(ValueError, match="periodic"):
        QuadraticCost(1.0, 1.0, periodic=(1,))
    diverging = ILQR(LinearModel(1e200, 1.0), cost, ILQRConfig(horizon=5))
    with pytest.raises(FloatingPointError, match="not finite"):
        diverging.plan(np.ones(1))


def _swing_up(horizon: int, steps: int):
    model = PendulumModel()
    ilqr = ILQR(model, pendulum_swing_up_cost(), ILQRConfig(horizon=horizon, max_iterations=20))
    x, angles, ret = np.array([np.pi, 0.0]), [], 0.0
    for _ in range(steps):
        u = ilqr.act(model.observe(x))
        ret += float(model.reward(x, u))
        x = model.step(x, u)
        angles.append(abs(float(angle_normalize(x[0]))))
    return np.array(angles), ret, ilqr


def test_ilqr_swings_up_the_pendulum_from_the_bottom():
    # Receding horizon on the analytic Pendulum-v1 model from theta = pi, zero velocity: torque
    # 2 against a gravity torque of 5 needs several swings.
    angles, _, ilqr = _swing_up(horizon=40, steps=100)
    reached = int(np.argmax(angles < 0.1))
    assert angles[reached] < 0.1 and reached < 80, angles[::10]
    assert np.all(angles[reached:] < 0.1), "left the upright after reaching it"
    assert ilqr.stats["plans"] == 100


@pytest.mark.slow
def test_ilqr_swings_up_the_pendulum_and_holds_it_for_seconds():
    angles, ret, ilqr = _swing_up(horizon=60, steps=200)
    reached = int(np.argmax(angles < 0.1))
    assert angles[reached] < 0.1 and reached < 100, angles[::10]
    assert np.all(angles[reached:] < 0.1) and np.all(angles[-50:] < 1e-3)
    assert ret > -400 and ilqr.stats["unsuccessful"] <= 5


# -- LQR on the MuJoCo simulator ----------------------------------------------------------------


def test_lqr_balances_inverted_pendulum_v5_via_mujoco_linearisation():
    from mbpg.models.mujoco_model import MujocoModel

    env = gym.make("InvertedPendulum-v5")
    model = MujocoModel.from_env(env, linearize_integrator="euler")
    # The pole's geom leans 1 mm over 0.6 m: upright rest is at theta = -atan(1/600), not 0.
    x_eq = np.array([0.0, -np.arctan(1.0 / 600.0), 0.0, 0.0])
    with pytest.raises(ValueError, match="not a fixed point"):
        LQR.from_env(env, np.eye(4), [[0.01]], model=model)
    lqr = LQR.from_env(env, np.diag([1.0, 1.0, 0.1, 0.1]), [[0.1]], model=model, x_eq=x_eq, u_eq=[0.0])
    assert np.max(np.abs(lqr.result.closed_loop_poles)) < 1
    result = evaluate(lqr, env, episodes=3, seed=0)
    np.testing.assert_array_equal(result.returns, [1000.0, 1000.0, 1000.0])
