"""BackpropThroughModel: known answers on linear-quadratic problems first, then learning and the contract."""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from mbpg import lq
from mbpg.learners.base import NonFiniteUpdateError
from mbpg.learners.bptt import BackpropThroughModel, BackpropThroughModelConfig, imagined_return
from mbpg.learners.pets import pendulum_observation_reward
from mbpg.models import EnsembleModel, LinearModel, PendulumModel
from mbpg.policies import (
    DeterministicMLPPolicy,
    GaussianMLPPolicy,
    LinearFeedbackPolicy,
    LinearGaussianPolicy,
    TanhGaussianPolicy,
)

A2 = np.array([[1.0, 0.1], [-0.2, 0.95]])
B2 = np.array([[0.0], [0.1]])
Q2 = np.diag([1.0, 0.5])
R2 = np.array([[0.2]])


def _space(dim, bound=np.inf):
    return spaces.Box(-bound, bound, (dim,), np.float64)


def _closed_form_gradient(A, B, Q, R, K, x0, horizon, discount):
    """dJ/dK of J = sum_{t<H} gamma^t x_t' (Q + K'RK) x_t, x_{t+1} = (A - BK) x_t, from x0.

    The deterministic case of lq.linear_policy_gradient's formula: with P_H = 0,
    P_t = M + gamma A_cl' P_{t+1} A_cl and S_t = x_t x_t',
    dJ/dK = 2 sum_t gamma^t [(R + gamma B' P_{t+1} B) K - gamma B' P_{t+1} A] S_t.
    """
    A_cl = A - B @ K
    M = Q + K.T @ R @ K
    P = [None] * (horizon + 1)
    P[horizon] = np.zeros_like(A)
    for t in range(horizon - 1, -1, -1):
        P[t] = M + discount * A_cl.T @ P[t + 1] @ A_cl
    grad, x = np.zeros_like(K), x0.copy()
    for t in range(horizon):
        G = (R + discount * B.T @ P[t + 1] @ B) @ K - discount * B.T @ P[t + 1] @ A
        grad += 2 * discount**t * G @ np.outer(x, x)
        x = A_cl @ x
    return grad


def _lq_objective(K, x0, horizon, discount):
    model = LinearModel(A2, B2, Q=Q2, R=R2)
    policy = LinearFeedbackPolicy(_space(2), _space(1), feedback_gain=K)
    ret = imagined_return(
        policy,
        model,
        model.reward,
        torch.as_tensor(x0[None], dtype=torch.float64),
        horizon=horizon,
        discount=discount,
    )
    return policy, ret


@pytest.mark.parametrize("horizon", [1, 5, 40])
def test_bptt_gradient_equals_closed_form_on_lq(horizon):
    K = np.array([[0.3, 0.8]])
    x0 = np.array([1.0, -0.5])
    discount = 0.97
    policy, ret = _lq_objective(K, x0, horizon, discount)
    # The imagined return is minus the exact H-step cost.
    cost = lq.linear_policy_cost(A2, B2, Q2, R2, K, discount=discount, init_mean=x0, horizon=horizon)
    np.testing.assert_allclose(-float(ret[0].detach()), cost, rtol=1e-12)
    ret.sum().backward()
    grad_return = policy.K.grad.numpy()
    expected = _closed_form_gradient(A2, B2, Q2, R2, K, x0, horizon, discount)
    # d(return)/dK = -dJ/dK.
    np.testing.assert_allclose(-grad_return, expected, rtol=1e-8, atol=1e-12)


@pytest.mark.parametrize("horizon", [1, 7])
def test_a_terminal_value_equal_to_the_policys_value_gives_the_infinite_horizon_return(horizon):
    # V(x) = -x' P_K x with P_K = M + gamma A_cl' P_K A_cl: bootstrapping any horizon with it gives the
    # infinite-horizon return exactly, and its gradient the infinite-horizon gradient.
    K, x0, discount = np.array([[0.3, 0.8]]), np.array([1.0, -0.5]), 0.97
    P = lq.lyapunov_value(A2 - B2 @ K, Q2 + K.T @ R2 @ K, discount=discount)
    P_t = torch.as_tensor(P)
    model = LinearModel(A2, B2, Q=Q2, R=R2)
    policy = LinearFeedbackPolicy(_space(2), _space(1), feedback_gain=K)
    x = torch.as_tensor(x0[None])
    ret = imagined_return(
        policy,
        model,
        model.reward,
        x,
        horizon=horizon,
        discount=discount,
        terminal_value=lambda o: -((o @ P_t) * o).sum(-1),
    )
    np.testing.assert_allclose(-float(ret[0].detach()), x0 @ P @ x0, rtol=1e-12)
    # With V fixed at P_K the gradient is not the infinite-horizon one (V does not move with K),
    # but it equals the H-step gradient plus the terminal term's: compare with finite differences.
    ret.sum().backward()
    h, fd = 1e-6, np.zeros_like(K)
    for j in range(2):
        e = np.zeros_like(K)
        e[0, j] = h
        vals = []
        for sign in (1, -1):
            pol = LinearFeedbackPolicy(_space(2), _space(1), feedback_gain=K + sign * e)
            r = imagined_return(
                pol,
                model,
                model.reward,
                x,
                horizon=horizon,
                discount=discount,
                terminal_value=lambda o: -((o @ P_t) * o).sum(-1),
            )
            vals.append(float(r[0].detach()))
        fd[0, j] = (vals[0] - vals[1]) / (2 * h)
    np.testing.assert_allclose(policy.K.grad.numpy(), fd, rtol=1e-6)


def test_bptt_gradient_matches_finite_differences_on_lq():
    K = np.array([[0.3, 0.8]])
    x0 = np.array([1.0, -0.5])
    horizon, discount, h = 25, 0.97, 1e-6
    policy, ret = _lq_objective(K, x0, horizon, discount)
    ret.sum().backward()
    fd = np.zeros_like(K)
    for j in range(K.shape[1]):
        e = np.zeros_like(K)
        e[0, j] = h
        plus = lq.linear_policy_cost(A2, B2, Q2, R2, K + e, discount=discount, init_mean=x0, horizon=horizon)
        minus = lq.linear_policy_cost(A2, B2, Q2, R2, K - e, discount=discount, init_mean=x0, horizon=horizon)
        fd[0, j] = -(plus - minus) / (2 * h)
    np.testing.assert_allclose(policy.K.grad.numpy(), fd, rtol=1e-7)


def test_reparameterised_gradient_is_unbiased_for_a_linear_gaussian_policy():
    # E over the action noise of the pathwise gradient = the exact gradient of the expected cost.
    K, sigma, horizon, discount = np.array([[0.3, 0.8]]), 0.3, 10, 0.97
    x0 = np.array([1.0, -0.5])
    model = LinearModel(A2, B2, Q=Q2, R=R2)
    policy = LinearGaussianPolicy(_space(2), _space(1), gain=-K, std=sigma)
    n = 20000
    start = torch.as_tensor(np.tile(x0, (n, 1)), dtype=torch.float64)
    gen = torch.Generator().manual_seed(0)
    per_row = imagined_return(
        policy, model, model.reward, start, horizon=horizon, discount=discount, generator=gen
    )
    # Per-row gradients via one backward of the sum: only the mean is needed, plus a standard error
    # from 20 groups.
    groups = per_row.reshape(20, -1).mean(1)
    grads = []
    for g in range(20):
        w, log_std = torch.autograd.grad(groups[g], [policy.linear.weight, policy.log_std], retain_graph=True)
        grads.append(np.concatenate([w.numpy().ravel(), log_std.numpy()]))
    grads = np.array(grads)
    dJ_dK, dJ_dlog_std = lq.linear_policy_gradient(
        A2, B2, Q2, R2, K, sigma=sigma, discount=discount, init_mean=x0, horizon=horizon
    )
    # The return ascends in W = -K: d(return)/dW = +dJ/dK; in log sigma it is -dJ/dlog sigma.
    expected = np.concatenate([dJ_dK.ravel(), -dJ_dlog_std])
    mean, se = grads.mean(0), grads.std(0, ddof=1) / np.sqrt(len(grads))
    assert np.all(np.abs(mean - expected) <= 4 * se), (mean, expected, se)
    assert np.all(se < 0.05 * np.abs(expected))  # the check has power: errors are a few percent


def _lq_learner(env, policy, **overrides):
    p = env.unwrapped.problem
    model = LinearModel(p.A, p.B, Q=p.Q, R=p.R)
    # gamma^H = 1e-6: the truncated objective's optimum is the infinite-horizon one.
    horizon = int(np.ceil(np.log(1e-6) / np.log(p.discount)))
    cfg = BackpropThroughModelConfig(
        horizon=horizon,
        discount=p.discount,
        rollouts=16,
        gradient_steps=50,
        learning_rate=0.05,
        batch_steps=50,
        max_grad_norm=1e3,
    )
    return BackpropThroughModel(
        policy, reward_fn=model.reward, model=model, config=dataclasses.replace(cfg, **overrides)
    )


def test_learner_converges_to_the_lqr_gain_on_the_known_scalar_model():
    env = gym.make("mbpg/LinearQuadratic-v0", discount=0.5)
    p = env.unwrapped.problem
    K_star, _ = lq.dlqr(p.A, p.B, p.Q, p.R, discount=p.discount)
    policy = LinearFeedbackPolicy(env.observation_space, env.action_space)
    learner = _lq_learner(env, policy)
    result = learner.learn(env, total_steps=300, progress=False)
    assert result.total_steps == 300  # real steps only
    np.testing.assert_allclose(policy.feedback_gain, K_star, rtol=1e-5)


@pytest.mark.slow
def test_learner_converges_to_the_lqr_gain_on_a_two_dimensional_model():
    env = gym.make(
        "mbpg/LinearQuadratic-v0", A=A2, B=B2, Q=Q2, R=R2, discount=0.9, init_cov=np.eye(2), noise_std=0.1
    )
    p = env.unwrapped.problem
    K_star, _ = lq.dlqr(p.A, p.B, p.Q, p.R, discount=p.discount)
    policy = LinearFeedbackPolicy(env.observation_space, env.action_space)
    _lq_learner(env, policy).learn(env, total_steps=1000, progress=False)
    np.testing.assert_allclose(policy.feedback_gain, K_star, rtol=1e-5)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="horizon"):
        BackpropThroughModelConfig(horizon=0)
    with pytest.raises(ValueError, match="discount"):
        BackpropThroughModelConfig(discount=1.5)
    with pytest.raises(ValueError, match="exploration_std"):
        BackpropThroughModelConfig(exploration_std=-0.1)
    with pytest.raises(ValueError, match="hidden_sizes"):
        BackpropThroughModelConfig(hidden_sizes=())
    with pytest.raises(ValueError, match="holdout_fraction"):
        BackpropThroughModelConfig(holdout_fraction=0.0)
    with pytest.raises(ValueError, match="max_grad_norm"):
        BackpropThroughModelConfig(max_grad_norm=float("nan"))
    with pytest.raises(ValueError, match="value_hidden_sizes"):
        BackpropThroughModelConfig(value_hidden_sizes=(0,))
    with pytest.raises(ValueError, match="terminal_value"):
        BackpropThroughModelConfig(terminal_value=1)


def test_construction_rejects_what_does_not_fit():
    from mbpg.policies import SoftmaxPolicy

    reward = pendulum_observation_reward
    with pytest.raises(TypeError, match="DeterministicPolicy"):
        BackpropThroughModel(SoftmaxPolicy(_space(3), spaces.Discrete(2)), reward_fn=reward)
    policy = DeterministicMLPPolicy(_space(3), spaces.Box(-2.0, 2.0, (1,)), hidden_sizes=(4,))
    with pytest.raises(TypeError, match="torch_step"):
        BackpropThroughModel(policy, reward_fn=reward, model=object())
    with pytest.raises(TypeError, match="reward_fn: expected a differentiable function.*PendulumModel"):
        BackpropThroughModel(policy, reward_fn=None, model=PendulumModel())
    with pytest.raises(TypeError, match=r"reward_fn: expected a function reward_fn\(obs.*next_obs.*\(o, a\)"):
        BackpropThroughModel(policy, reward_fn=lambda o, a: o[:, 0], model=PendulumModel())
    with pytest.raises(TypeError, match="model: expected an ensemble with predict_reward=True"):
        BackpropThroughModel(policy, reward_fn=None, model=EnsembleModel(3, 1))
    assert BackpropThroughModel(policy, reward_fn=None).model.predict_reward
    with pytest.raises(ValueError, match="EnsembleModel on"):
        BackpropThroughModel(policy, reward_fn=reward, model=EnsembleModel(2, 1))
    unbounded = LinearFeedbackPolicy(_space(1), _space(1))
    with pytest.raises(ValueError, match="initial_steps"):
        BackpropThroughModel(
            unbounded,
            reward_fn=reward,
            model=LinearModel(np.eye(1), np.eye(1)),
            config=BackpropThroughModelConfig(initial_steps=10),
        )


def test_a_non_finite_gradient_is_refused_and_the_parameters_stay():
    env = gym.make("mbpg/LinearQuadratic-v0")
    policy = LinearFeedbackPolicy(env.observation_space, env.action_space, feedback_gain=[[0.2]])
    p = env.unwrapped.problem
    model = LinearModel(p.A, p.B, Q=p.Q, R=p.R)
    calls = {"n": 0}

    def reward(obs, action, next_obs):
        calls["n"] += 1
        r = model.reward(obs, action, next_obs)
        # Finite for the first gradient steps, NaN later: the steps already taken are undone too.
        return r * float("nan") if calls["n"] > 3 * 5 else r

    cfg = BackpropThroughModelConfig(horizon=5, rollouts=4, gradient_steps=10, batch_steps=20)
    learner = BackpropThroughModel(policy, reward_fn=reward, model=model, config=cfg)
    before = policy.feedback_gain
    with pytest.raises(NonFiniteUpdateError, match="BackpropThroughModel.*gradient step 3"):
        learner.learn(env, total_steps=20, progress=False)
    np.testing.assert_array_equal(policy.feedback_gain, before)
    assert not learner.optimizer.state  # Adam's moments are as before the update (none yet)
    assert learner.transitions is None and learner.total_steps == 0  # the refused batch is not kept


def test_imagined_return_differentiates_through_the_members_predicted_reward():
    from mbpg.models.learned import Transitions

    rng = np.random.default_rng(0)
    obs = PendulumModel().observe(np.column_stack([rng.uniform(-np.pi, np.pi, 300), rng.uniform(-8, 8, 300)]))
    actions = rng.uniform(-2, 2, (300, 1))
    nxt = rng.normal(size=(300, 3)) * 0.1 + obs
    model = EnsembleModel(3, 1, ensemble_size=2, hidden_sizes=(16,), predict_reward=True, dtype=torch.float64)
    model.fit(Transitions(obs, actions, nxt, pendulum_observation_reward(obs, actions, nxt)), epochs=2)
    policy = DeterministicMLPPolicy(_space(3), spaces.Box(-2.0, 2.0, (1,)), hidden_sizes=(4,))
    policy = policy.to(torch.float64)
    start = torch.as_tensor(obs[:4])
    members = torch.tensor([0, 1, 1, 0])
    ret = imagined_return(policy, model, None, start, horizon=3, discount=0.9, members=members)
    # By hand: each row's reward is its member's mean reward, the state its member's mean step.
    expected, state = torch.zeros(4, dtype=torch.float64), start
    for t in range(3):
        state, reward, _ = model.transition_members(state, policy(state), members, sample=False)
        expected = expected + 0.9**t * reward
    torch.testing.assert_close(ret, expected)
    ret.sum().backward()
    grads = [p.grad for p in policy.parameters()]
    assert all(g is not None and torch.isfinite(g).all() for g in grads) and any(
        g.abs().sum() > 0 for g in grads
    )
    with pytest.raises(ValueError, match="reward_fn: expected a function.*predict_reward=True"):
        imagined_return(policy, PendulumModel(), None, start, horizon=3, discount=0.9)


def _pendulum(policy_factory, model, seed=0, reward_fn=pendulum_observation_reward, **overrides):
    env = gym.make("Pendulum-v1")
    cfg = BackpropThroughModelConfig(
        horizon=5, rollouts=8, gradient_steps=2, batch_steps=50, seed=seed, **overrides
    )
    policy = policy_factory(env)
    return env, BackpropThroughModel(policy, reward_fn=reward_fn, model=model, config=cfg)


POLICIES = {
    "deterministic-mlp": lambda env: DeterministicMLPPolicy(
        env.observation_space, env.action_space, hidden_sizes=(16,)
    ),
    "gaussian-mlp": lambda env: GaussianMLPPolicy(
        env.observation_space, env.action_space, hidden_sizes=(16,)
    ),
    "tanh-gaussian": lambda env: TanhGaussianPolicy(
        env.observation_space, env.action_space, hidden_sizes=(16,)
    ),
}


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_every_policy_kind_trains_through_the_known_pendulum(name):
    env, learner = _pendulum(POLICIES[name], PendulumModel())
    before = torch.nn.utils.parameters_to_vector(learner.policy.parameters()).detach().clone()
    result = learner.learn(env, total_steps=50, progress=False)
    after = torch.nn.utils.parameters_to_vector(learner.policy.parameters()).detach()
    assert result.total_steps == 50 and torch.isfinite(after).all()
    assert not torch.equal(before, after)
    assert np.isfinite(result.updates[-1].values["imagined_return_last"])


@pytest.mark.parametrize(
    "kind", ["lq-known-linear", "known-deterministic", "learned-stochastic", "learned-reward"]
)
def test_training_continues_identically_after_a_load(kind, tmp_path):
    def make(seed):
        if kind == "lq-known-linear":  # as tests/test_contracts.py runs the zoo's learners
            env = gym.make("mbpg/LinearQuadratic-v0")
            policy = LinearGaussianPolicy(env.observation_space, env.action_space, std=0.3)
            learner = _lq_learner(
                env,
                policy,
                horizon=10,
                gradient_steps=3,
                seed=seed,
                terminal_value=True,
                value_hidden_sizes=(8,),
            )
            return env, learner
        if kind == "known-deterministic":
            return _pendulum(POLICIES["deterministic-mlp"], PendulumModel(), seed=seed, exploration_std=0.2)
        return _pendulum(
            POLICIES["gaussian-mlp"],
            None,
            seed=seed,
            reward_fn=None if kind == "learned-reward" else pendulum_observation_reward,
            initial_steps=50,
            ensemble_size=2,
            hidden_sizes=(16,),
            fit_epochs=2,
        )

    env, original = make(0)
    original.learn(env, total_steps=100, progress=False)
    original.save(tmp_path / "ck.pt")
    _, restored = make(5)
    restored.load(tmp_path / "ck.pt", config="checkpoint")
    original.learn(make(0)[0], total_steps=100, progress=False)
    restored.learn(make(0)[0], total_steps=100, progress=False)
    for p, q in zip(original.policy.parameters(), restored.policy.parameters(), strict=True):
        assert torch.equal(p, q)
    assert original.total_steps == restored.total_steps == 200
    if kind == "lq-known-linear":
        for p, q in zip(original.value.parameters(), restored.value.parameters(), strict=True):
            assert torch.equal(p, q)
    if kind in ("learned-stochastic", "learned-reward"):
        assert original.model.predict_reward == (kind == "learned-reward")
        assert original.fit_count == restored.fit_count >= 3
        for p, q in zip(original.model.parameters(), restored.model.parameters(), strict=True):
            assert torch.equal(p, q)


def pendulum_run(seed, *, learned, total_steps, eval_every=200, eval_episodes=10):
    """Train a deterministic MLP policy on Pendulum-v1 by BPTT through the known PendulumModel or a
    learned ensemble; the evaluation return (``eval_episodes`` episodes, fixed seeds) after every
    ``eval_every`` real steps: ``[(steps, return)]``. Used by the slow tests and the report."""
    from mbpg.rollout import evaluate

    env = gym.make("Pendulum-v1")
    torch.manual_seed(seed)  # the policy's initialisation draws from torch's global generator
    policy = DeterministicMLPPolicy(
        env.observation_space, env.action_space, hidden_sizes=(64, 64), activation="tanh"
    )
    cfg = BackpropThroughModelConfig(
        horizon=30,
        discount=0.99,
        rollouts=64,
        gradient_steps=20,
        learning_rate=3e-3,
        batch_steps=eval_every,
        seed=seed,
        initial_steps=200 if learned else 0,
        # Noise for the ensemble's sake (wider data). It does not remove BPTT's local optimum (the
        # policy balances from the upper half but hangs from the bottom, return ~ -635): exploration
        # 0.3 was measured stuck on 1 of 3 seeds with the known model too.
        exploration_std=0.1 if learned else 0.0,
    )
    learner = BackpropThroughModel(
        policy,
        reward_fn=pendulum_observation_reward,
        model=None if learned else PendulumModel(),
        config=cfg,
    )
    curve = []

    def record(lr, metrics):
        returns = evaluate(policy, gym.make("Pendulum-v1"), episodes=eval_episodes, seed=100).returns
        curve.append((metrics.steps, float(np.mean(returns))))

    learner.learn(env, total_steps=total_steps, progress=False, callback=record)
    return curve


@pytest.mark.slow
@pytest.mark.parametrize("learned", [False, True], ids=["known-model", "learned-ensemble"])
def test_pendulum_swing_up_over_seeds(learned):
    # Measured (evaluation over 10 episodes every 200 real steps, seeds 0-2): known model, final
    # -197, -179, -637 (first above -300 at 2,000 and 1,600 steps; seed 2 stuck in the local
    # optimum); learned ensemble, final -185, -634, -209 (first above -300 at 2,200 and 2,400).
    finals, firsts = [], []
    for seed in range(3):
        curve = pendulum_run(seed, learned=learned, total_steps=3000)
        finals.append(curve[-1][1])
        firsts.append(next((s for s, r in curve if r > -300), None))
    print(
        "\nBPTT Pendulum-v1",
        "learned" if learned else "known",
        "final returns",
        finals,
        "first >-300",
        firsts,
    )
    assert sum(f > -300 for f in finals) >= 2, finals
    assert np.mean(finals) > -500, finals
