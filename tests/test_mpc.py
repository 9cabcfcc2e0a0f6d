"""Gradient-based MPC: LQR known answers, horizon convergence, failures and fallbacks, MLP models."""

from __future__ import annotations

import dataclasses

import casadi
import gymnasium as gym
import numpy as np
import pytest
import torch
from torch import nn

from mbpg import lq
from mbpg.interfaces import Planner
from mbpg.models import LinearModel
from mbpg.models.pendulum import PendulumModel
from planners.mpc import MPC, MPCConfig, PlanningError, pendulum_swing_up_mpc, torch_mlp_to_casadi

# Double integrator, dt = 0.1.
A = np.array([[1.0, 0.1], [0.0, 1.0]])
B = np.array([[0.005], [0.1]])
Q = np.diag([1.0, 0.5])
R = np.array([[0.1]])
K, P = lq.dlqr(A, B, Q, R)
X0S = np.array([[1.0, 0.0], [-0.5, 2.0], [0.3, -1.2]])


CONFIG_FIELDS = {f.name for f in dataclasses.fields(MPCConfig)}


def lq_mpc(horizon=5, **kwargs):
    """MPC on the LQ problem; ``kwargs`` that are :class:`MPCConfig` fields go into its config."""
    config = MPCConfig(horizon=horizon, **{k: v for k, v in kwargs.items() if k in CONFIG_FIELDS})
    problem = {k: v for k, v in kwargs.items() if k not in CONFIG_FIELDS}
    return MPC(LinearModel(A, B), config, Q=Q, R=R, **problem)


SOLVER_CASES = [
    pytest.param({"solver": "sqp"}, id="sqp"),
    pytest.param({"solver": "rti"}, id="rti"),
    pytest.param({"solver": "ipopt"}, id="ipopt"),
    pytest.param({"solver": "ipopt", "compiled": False}, id="ipopt-opti"),
]


@pytest.mark.parametrize("options", SOLVER_CASES)
def test_terminal_lqr_cost_reproduces_the_lqr_gain(options):
    mpc = lq_mpc(horizon=5, **options)
    assert isinstance(mpc, Planner)
    np.testing.assert_allclose(mpc.lqr_value, P)
    for x0 in X0S:
        result = mpc.plan(x0)
        # The rti solver's first solve is a full one; later ones are RTI steps, exact on an LQ problem.
        assert result.success and result.status in ("Solve_Succeeded", "RTI_Converged")
        assert result.fallback == ""
        np.testing.assert_allclose(result.actions[0], -K @ x0, rtol=0, atol=1e-6)
        # With the exact terminal value the finite-horizon cost is the infinite-horizon one.
        assert result.cost == pytest.approx(x0 @ P @ x0, rel=1e-6)
        assert result.actions.shape == (5, 1) and result.states.shape == (6, 2)
        np.testing.assert_allclose(result.states[0], x0, atol=1e-12)
        # The whole plan is the LQR closed loop.
        x = x0.copy()
        for k in range(5):
            np.testing.assert_allclose(result.actions[k], -K @ x, atol=1e-6)
            x = A @ x + B @ result.actions[k]


def finite_horizon_lqr(horizon, terminal):
    """Backward Riccati recursion (Bertsekas, DP and Optimal Control, vol. 1, sec. 4.1): K_0, P_0."""
    P_next = terminal
    for _ in range(horizon):
        gain = np.linalg.solve(R + B.T @ P_next @ B, B.T @ P_next @ A)
        P_next = Q + A.T @ P_next @ (A - B @ gain)
    return gain, P_next


@pytest.mark.parametrize("options", SOLVER_CASES)
@pytest.mark.parametrize("terminal", ["none", "matrix"])
def test_unconstrained_linear_quadratic_mpc_is_finite_horizon_lqr(options, terminal):
    P_f = np.zeros((2, 2)) if terminal == "none" else np.array([[3.0, 0.5], [0.5, 1.0]])
    mpc = lq_mpc(horizon=7, terminal_cost=None if terminal == "none" else P_f, **options)
    gain, value = finite_horizon_lqr(7, P_f)
    x = X0S[1].copy()
    for step in range(6):  # the first solve, then warm-started ones (one RTI step each for "rti")
        result = mpc.plan(x)
        assert result.success, result.status
        np.testing.assert_allclose(result.actions[0], -gain @ x, rtol=0, atol=1e-6)
        assert result.cost == pytest.approx(x @ value @ x, rel=1e-6, abs=1e-10)
        x = A @ x + B @ result.actions[0] + 0.05 * np.array([np.cos(step), np.sin(step)])  # off the plan
    if options["solver"] == "rti":  # one QP solves a linear-quadratic problem
        assert result.status == "RTI_Converged"


def test_inactive_bounds_do_not_change_the_answer():
    mpc = lq_mpc(horizon=4, action_low=-50.0, action_high=50.0, state_low=-50.0, state_high=50.0)
    for x0 in X0S:
        np.testing.assert_allclose(mpc.plan(x0).actions[0], -K @ x0, rtol=0, atol=1e-6)


def test_cost_approaches_the_infinite_horizon_optimum():
    x0 = X0S[1]
    optimum = x0 @ P @ x0
    costs = [lq_mpc(horizon=h, terminal_cost=None).plan(x0).cost for h in (1, 3, 10, 30, 80)]
    assert all(a <= b + 1e-9 for a, b in zip(costs, costs[1:], strict=False))  # more stages, more cost
    gaps = [optimum - c for c in costs]
    assert gaps[0] > 0.1 * optimum and all(g >= -1e-7 for g in gaps)
    assert gaps[-1] < 1e-6 * optimum


def test_active_action_bound_is_respected():
    mpc = lq_mpc(horizon=10, action_low=-0.5, action_high=0.5, terminal_cost=None)
    result = mpc.plan(np.array([5.0, 0.0]))
    assert result.success
    assert result.actions.min() >= -0.5 - 1e-7 and result.actions[0, 0] == pytest.approx(-0.5, abs=1e-6)


def test_closed_loop_cost_equals_x0_P_x0():
    mpc = lq_mpc(horizon=3)
    x = X0S[0].copy()
    total = 0.0
    for _ in range(150):
        u = mpc.act(x)
        total += x @ Q @ x + u @ R @ u
        x = A @ x + B @ u
    assert total == pytest.approx(X0S[0] @ P @ X0S[0], rel=1e-6)


def test_act_single_and_batched_with_separate_warm_starts():
    mpc = lq_mpc(horizon=4)
    single = mpc.act(X0S[0])
    assert single.shape == (1,) and single.dtype == mpc.action_space.dtype
    batch = mpc.act(X0S)
    assert batch.shape == (3, 1)
    np.testing.assert_allclose(batch, -X0S @ K.T, atol=1e-6)
    assert set(mpc._slots) == {0, 1, 2}
    mpc.reset()
    assert not mpc._slots
    with pytest.raises(ValueError, match="obs"):
        mpc.act(np.zeros(3))


@pytest.mark.parametrize("options", SOLVER_CASES)
def test_iteration_limit_is_a_reported_failure_with_lqr_fallback(options):
    model = PendulumModel()
    mpc = pendulum_swing_up_mpc(model, MPCConfig(horizon=20, max_iterations=1, **options))
    obs = model.observe(np.array([np.pi - 0.1, 0.0]))
    result = mpc.plan(obs)
    assert not result.success
    assert result.status == "Maximum_Iterations_Exceeded"
    assert result.fallback == "lqr" and mpc.fallback_count == 1 and mpc.fallbacks["lqr"] == 1
    x = model.state_from_obs(obs)
    expected = np.clip(-mpc.lqr_gain @ x, -2, 2)
    np.testing.assert_allclose(result.actions[0], expected)
    assert np.isfinite(result.states).all() and np.isfinite(result.cost)


def test_nan_state_after_a_success_falls_back_to_the_shifted_plan():
    mpc = lq_mpc(horizon=6)
    first = mpc.plan(X0S[1])
    assert first.success
    failed = mpc.plan(np.array([np.nan, 0.0]))
    assert not failed.success and "non-finite" in failed.status and failed.fallback == "shifted_plan"
    np.testing.assert_array_equal(failed.actions[:-1], first.actions[1:])
    np.testing.assert_array_equal(failed.actions[-1], first.actions[-1])
    again = mpc.plan(np.array([0.0, np.inf]))
    np.testing.assert_array_equal(again.actions[:-2], first.actions[2:])
    assert mpc.fallback_count == 2 and mpc.fallbacks["shifted_plan"] == 2
    # A fresh solve succeeds again and resets the age of the kept plan.
    assert mpc.plan(X0S[0]).success


def test_exhausted_plan_then_lqr_then_zero():
    mpc = lq_mpc(horizon=2)
    mpc.plan(X0S[0])
    assert mpc.plan(np.array([np.nan, 0.0])).fallback == "shifted_plan"
    # The plan is used up; the LQR action needs a finite state, so zero comes next.
    zero = mpc.plan(np.array([np.nan, 0.0]))
    assert zero.fallback == "zero" and np.array_equal(zero.actions, np.zeros((2, 1)))
    assert np.isnan(zero.cost)
    no_lqr = MPC(
        LinearModel(A, B),
        MPCConfig(horizon=3),
        stage_cost=lambda x, u: casadi.sumsqr(x) + casadi.sumsqr(u),
        terminal_cost=None,
        action_low=0.5,
        action_high=1.0,
    )
    result = no_lqr.plan(np.array([np.nan, 1.0]))
    assert result.fallback == "zero" and np.array_equal(result.actions, np.full((3, 1), 0.5))  # 0 projected


def test_infeasible_initial_state_is_a_failure_not_a_solution():
    mpc = lq_mpc(horizon=5, state_low=-1.0, state_high=1.0)
    result = mpc.plan(np.array([3.0, 0.0]))
    assert not result.success
    assert result.status != "Solve_Succeeded" and result.status
    assert result.fallback == "lqr"
    np.testing.assert_allclose(result.actions[0], -K @ np.array([3.0, 0.0]))


def test_warm_start_is_the_shifted_solution_and_its_multipliers():
    model = PendulumModel()
    mpc = pendulum_swing_up_mpc(model, MPCConfig(horizon=10))
    first = mpc.plan(model.observe(np.array([2.5, 1.0])))
    assert first.success
    slot = mpc._slots[0]
    x1 = first.states[1] + np.array([2 * np.pi, 0.0])  # the same state, its angle 2 pi further on
    w0, lam_w0, lam_g0, _ = mpc._prepare(slot.w, slot.lam_w, slot.lam_g, x1)
    w0 = np.array(w0.nonzeros())
    X0, U0 = w0[:22].reshape(11, 2), w0[22:].reshape(10, 1)
    np.testing.assert_allclose(X0[0], x1)
    np.testing.assert_allclose(X0[1:-1], first.states[2:] + [2 * np.pi, 0.0], atol=1e-12)
    np.testing.assert_allclose(X0[-1], X0[-2])
    np.testing.assert_allclose(U0[:-1], first.actions[1:])
    np.testing.assert_allclose(U0[-1], first.actions[-1])
    lam_g, lam_g0 = np.array(slot.lam_g.nonzeros()).reshape(11, 2), np.array(lam_g0.nonzeros()).reshape(11, 2)
    assert np.abs(lam_g).max() > 0
    np.testing.assert_allclose(lam_g0[:-1], lam_g[1:])
    # From the predicted next state the shifted solution is nearly optimal: one or two QPs.
    second = mpc.plan(model.observe(first.states[1]))
    assert second.success and mpc._nlpsol.stats()["iter_count"] <= 2
    np.testing.assert_allclose(second.actions[:-1], first.actions[1:], atol=1e-4)


def test_sqp_and_rti_agree_with_ipopt_on_the_swing_up():
    env = gym.make("Pendulum-v1")
    spaces_ = dict(observation_space=env.observation_space, action_space=env.action_space)
    planners = {
        s: pendulum_swing_up_mpc(config=MPCConfig(solver=s), **spaces_) for s in ("ipopt", "sqp", "rti")
    }
    obs, _ = env.reset(seed=0)
    for _ in range(25):
        results = {s: mpc.plan(obs) for s, mpc in planners.items()}
        assert all(r.success for r in results.values()), {s: r.status for s, r in results.items()}
        for s in ("sqp", "rti"):
            np.testing.assert_allclose(results[s].actions[0], results["ipopt"].actions[0], atol=2e-3)
        # ipopt stays inside weakly active bounds by up to ~1e-5, the active-set QPs sit on them.
        np.testing.assert_allclose(results["sqp"].actions, results["ipopt"].actions, atol=1e-4)
        assert results["sqp"].cost == pytest.approx(results["ipopt"].cost, rel=1e-6, abs=1e-9)
        obs, *_ = env.step(results["ipopt"].actions[0].astype(np.float32))


def test_failed_rti_step_is_not_applied_and_the_next_step_solves_fully():
    mpc = lq_mpc(horizon=5, state_low=-4.0, state_high=4.0, solver="rti")
    first = mpc.plan(np.array([1.0, 0.0]))
    assert first.success and first.status == "Solve_Succeeded"
    assert mpc.plan(first.states[1]).status == "RTI_Converged"
    failed = mpc.plan(np.array([6.0, 0.0]))  # outside the state bounds: the QP is infeasible
    assert not failed.success and failed.status.startswith("RTI:") and failed.fallback == "shifted_plan"
    assert not mpc._slots[0].converged
    again = mpc.plan(np.array([0.5, 0.0]))  # a full solve again, not an RTI step from the fallback
    assert again.success and again.status == "Solve_Succeeded"
    np.testing.assert_allclose(again.actions[0], -K @ np.array([0.5, 0.0]), atol=1e-6)
    strict = lq_mpc(horizon=5, state_low=-4.0, state_high=4.0, solver="rti", strict=True)
    strict.plan(np.array([1.0, 0.0]))
    with pytest.raises(PlanningError, match="RTI"):
        strict.plan(np.array([6.0, 0.0]))


def test_pendulum_ipopt_gets_mu_init_unless_given():
    assert pendulum_swing_up_mpc(config=MPCConfig(horizon=5, solver="ipopt")).ipopt_options == {
        "mu_init": 1e-3
    }
    given = pendulum_swing_up_mpc(
        config=MPCConfig(horizon=5, solver="ipopt", ipopt_options={"mu_init": 0.1, "max_cpu_time": 1})
    )
    assert given.ipopt_options == {"mu_init": 0.1, "max_cpu_time": 1}
    assert pendulum_swing_up_mpc(config=MPCConfig(horizon=5)).ipopt_options == {}


@pytest.mark.parametrize("solver", ["sqp", "rti"])
def test_pendulum_swing_up_from_a_few_starts(solver):
    env = gym.make("Pendulum-v1")
    mpc = pendulum_swing_up_mpc(
        config=MPCConfig(solver=solver),
        observation_space=env.observation_space,
        action_space=env.action_space,
    )
    for seed in (0, 2, 4):
        obs, _ = env.reset(seed=seed)
        mpc.reset()
        total = 0.0
        for _ in range(200):
            obs, reward, *_ = env.step(mpc.act(obs))
            total += reward
        assert abs(np.arctan2(obs[1], obs[0])) < 0.05, f"seed {seed} did not end upright"
        assert total > -250, (seed, total)
    assert mpc.fallback_count == 0


def test_strict_raises_with_the_status():
    mpc = lq_mpc(horizon=5, state_low=-1.0, state_high=1.0, strict=True)
    with pytest.raises(PlanningError) as info:
        mpc.plan(np.array([3.0, 0.0]))
    assert info.value.status != "Solve_Succeeded"
    with pytest.raises(PlanningError, match="non-finite"):
        mpc.plan(np.array([np.nan, 0.0]))
    assert mpc.fallback_count == 0


def test_torch_mlp_to_casadi_matches_torch():
    torch.manual_seed(0)
    net = nn.Sequential(
        nn.Linear(3, 16),
        nn.Tanh(),
        nn.Linear(16, 16),
        nn.ReLU(),
        nn.Linear(16, 8),
        nn.Sigmoid(),
        nn.Linear(8, 2),
    ).double()
    f = torch_mlp_to_casadi(net)
    g = torch_mlp_to_casadi(net, residual=True)
    x, u = casadi.SX.sym("x", 2), casadi.SX.sym("u", 1)
    F = casadi.Function("F", [x, u], [f(x, u)])
    G = casadi.Function("G", [x, u], [g(x, u)])
    rng = np.random.default_rng(0)
    for _ in range(20):
        xv, uv = rng.normal(size=2) * 3, rng.normal(size=1)
        expected = net(torch.tensor(np.concatenate([xv, uv]))).detach().numpy()
        np.testing.assert_allclose(np.asarray(F(xv, uv)).ravel(), expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(np.asarray(G(xv, uv)).ravel(), xv + expected, rtol=0, atol=1e-12)
    with pytest.raises(TypeError, match=r"module\[1\]"):
        torch_mlp_to_casadi(nn.Sequential(nn.Linear(3, 2), nn.GELU()))
    with pytest.raises(TypeError, match="Sequential"):
        torch_mlp_to_casadi(nn.Linear(3, 2))
    with pytest.raises(ValueError, match="inputs"):
        f(casadi.SX.sym("x", 3), u)


def test_mpc_on_an_mlp_that_is_the_linear_model_gives_lqr():
    layer = nn.Linear(3, 2, bias=False).double()
    with torch.no_grad():
        layer.weight.copy_(torch.tensor(np.hstack([A, B])))
    mpc = MPC(
        LinearModel(A, B), MPCConfig(horizon=4), Q=Q, R=R, dynamics=torch_mlp_to_casadi(nn.Sequential(layer))
    )
    for x0 in X0S:
        np.testing.assert_allclose(mpc.plan(x0).actions[0], -K @ x0, atol=1e-6)


def test_mpc_on_a_tanh_mlp_solves():
    torch.manual_seed(1)
    net = nn.Sequential(nn.Linear(3, 8), nn.Tanh(), nn.Linear(8, 2)).double()
    with torch.no_grad():
        net[2].weight.mul_(0.05)
    mpc = MPC(
        LinearModel(A, B),
        MPCConfig(horizon=8),
        Q=Q,
        R=R,
        terminal_cost=None,
        action_low=-1,
        action_high=1,
        dynamics=torch_mlp_to_casadi(net, residual=True),
    )
    result = mpc.plan(np.array([1.0, 0.0]))
    assert result.success, result.status
    # The predicted states follow the network.
    x = torch.tensor([1.0, 0.0], dtype=torch.float64)
    for k in range(8):
        x = x + net(torch.cat([x, torch.tensor(result.actions[k])])).detach()
        np.testing.assert_allclose(result.states[k + 1], x.numpy(), atol=1e-7)


def test_pendulum_mpc_holds_the_upright():
    env = gym.make("Pendulum-v1")
    mpc = pendulum_swing_up_mpc(
        config=MPCConfig(horizon=15), observation_space=env.observation_space, action_space=env.action_space
    )
    env.reset(seed=0)
    env.unwrapped.state = np.array([0.3, -0.5])
    # The observation of that state, (cos, sin, theta_dot) as the env would return it.
    obs = PendulumModel().observe(env.unwrapped.state).astype(np.float32)
    for _ in range(40):
        obs, *_ = env.step(mpc.act(obs))
    assert abs(np.arctan2(obs[1], obs[0])) < 0.02 and abs(obs[2]) < 0.05
    assert mpc.fallback_count == 0


def test_bad_arguments_are_named():
    model = LinearModel(A, B)
    three = MPCConfig(horizon=3)
    with pytest.raises(ValueError, match="MPCConfig.horizon"):
        MPCConfig(horizon=0)
    with pytest.raises(ValueError, match="Q, R"):
        MPC(model, three, Q=Q)
    with pytest.raises(ValueError, match="stage_cost"):
        MPC(model, three, terminal_cost=None)
    with pytest.raises(ValueError, match="terminal_cost"):
        MPC(model, three, stage_cost=lambda x, u: casadi.sumsqr(x))
    with pytest.raises(ValueError, match="terminal_cost"):
        MPC(model, three, Q=Q, R=R, terminal_cost="energy")
    with pytest.raises(ValueError, match="action_low"):
        MPC(model, three, Q=Q, R=R, action_low=1.0, action_high=-1.0)
    with pytest.raises(ValueError, match="x_ref, u_ref"):
        MPC(model, three, Q=Q, R=R, x_ref=[np.inf, 0.0])
    with pytest.raises(TypeError, match="casadi_step"):
        MPC(object(), three, Q=Q, R=R)
    with pytest.raises(TypeError, match="MPC: config: expected a MPCConfig"):
        MPC(model, {"horizon": 3}, Q=Q, R=R)
    with pytest.raises(ValueError, match="MPCConfig.solver: expected one of .*got 'newton'"):
        MPCConfig(solver="newton")
    with pytest.raises(ValueError, match="MPCConfig.rti_iterations: expected a positive integer, got 0"):
        MPCConfig(solver="rti", rti_iterations=0)
    with pytest.raises(ValueError, match="MPCConfig.max_iterations"):
        MPCConfig(max_iterations=True)
    with pytest.raises(ValueError, match="MPCConfig.tolerance: expected a finite number in .*got -1"):
        MPCConfig(tolerance=-1.0)
    with pytest.raises(ValueError, match="MPCConfig.ipopt_options"):
        MPCConfig(solver="sqp", ipopt_options={"mu_init": 1e-3})
    with pytest.raises(dataclasses.FrozenInstanceError):
        three.horizon = 4


@pytest.mark.slow
@pytest.mark.parametrize("solver", ["sqp", "rti", "ipopt"])
def test_pendulum_swing_up_from_random_starts(solver):
    env = gym.make("Pendulum-v1")
    mpc = pendulum_swing_up_mpc(
        config=MPCConfig(solver=solver),
        observation_space=env.observation_space,
        action_space=env.action_space,
    )
    returns = []
    for seed in range(10):
        obs, _ = env.reset(seed=seed)
        mpc.reset()
        total = 0.0
        for _ in range(200):
            obs, reward, *_ = env.step(mpc.act(obs))
            total += reward
        returns.append(total)
        assert abs(np.arctan2(obs[1], obs[0])) < 0.05, f"seed {seed} did not end upright"
    assert np.mean(returns) > -150, returns
    assert mpc.fallback_count == 0
