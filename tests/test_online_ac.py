"""Online actor-critics (QAC, TD(lambda) actor-critic) and COPDAC-Q: known answers, traces, faults."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from mbpg.envs.continuous_bandit import ContinuousBanditEnv, ContinuousBanditVectorEnv
from mbpg.learners.base import NonFiniteUpdateError, flat_parameters
from mbpg.learners.copdac import COPDACQ, COPDACQConfig
from mbpg.learners.online_ac import value_gradients
from mbpg.learners.qac import QAC, QACConfig
from mbpg.learners.td_actor_critic import TDActorCritic, TDActorCriticConfig
from mbpg.policies import LinearFeedbackPolicy, LinearGaussianPolicy, SoftmaxPolicy
from mbpg.rollout import Batch

GAMMA = 0.9


class ChainEnv(gym.Env):
    """States 0 -> 1 -> 2 -> end, reward 1 per step whatever the action: V = [1+g+g^2, 1+g, 1]."""

    def __init__(self):
        self.observation_space = spaces.Discrete(3)
        self.action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = 0
        return 0, {}

    def step(self, action):
        self.s += 1
        done = self.s == 3
        return (0 if done else self.s), 1.0, done, False, {}


CHAIN_V = np.array([1 + GAMMA + GAMMA**2, 1 + GAMMA, 1.0])


def bandit_vector(num_envs, **kw):
    return gym.vector.SyncVectorEnv(
        [lambda: ContinuousBanditEnv(**kw)] * num_envs, autoreset_mode=gym.vector.AutoresetMode.SAME_STEP
    )


def box(n=1, low=-np.inf, high=np.inf):
    return spaces.Box(low, high, (n,), np.float64)


def gaussian(obs_dim=1, act_dim=1, **kw):
    return LinearGaussianPolicy(box(obs_dim), box(act_dim, -10.0, 10.0), **kw)


def one_step_batch(obs, action, reward, next_obs, *, terminated=False, truncated=False):
    """A Batch of one transition (T = N = 1) from plain numbers or vectors."""

    def arr(x):
        return np.asarray(x, dtype=np.float64).reshape(1, 1, -1)

    return Batch(
        obs=arr(obs),
        actions=arr(action),
        rewards=np.array([[float(reward)]]),
        next_obs=arr(next_obs),
        terminated=np.array([[terminated]]),
        truncated=np.array([[truncated]]),
        valid=np.ones((1, 1), bool),
        log_probs=np.zeros((1, 1)),
        episode_returns=np.zeros(0),
        episode_lengths=np.zeros(0, np.int64),
        starts_fresh=np.ones(1, bool),
    )


def test_td0_linear_critic_equals_the_chain_values():
    policy = SoftmaxPolicy(spaces.Discrete(3), spaces.Discrete(2))
    cfg = TDActorCriticConfig(actor_learning_rate=0.0, critic_learning_rate=0.5, discount=GAMMA)
    learner = TDActorCritic(policy, cfg)
    learner.learn(ChainEnv(), total_steps=300, progress=False)
    np.testing.assert_allclose(learner.critic.weight.detach().numpy(), CHAIN_V, atol=1e-6)
    np.testing.assert_array_equal(learner.policy.theta, 0.0)  # a frozen actor stays put


def test_qac_tabular_critic_equals_the_chain_action_values():
    def tabular(obs, actions):  # one-hot of (s, a)
        return (obs.long() * 2 + actions.long())[:, None] == torch.arange(6)

    policy = SoftmaxPolicy(spaces.Discrete(3), spaces.Discrete(2))
    cfg = QACConfig(
        actor_learning_rate=0.0,
        critic_learning_rate=0.5,
        discount=GAMMA,
        features=lambda o, a: tabular(o, a).double(),
        state_baseline=False,
    )
    learner = QAC(policy, cfg)
    learner.learn(ChainEnv(), total_steps=600, progress=False)
    # Actions do not matter in the chain: Q(s, a) = V(s) for both actions.
    np.testing.assert_allclose(learner.critic_weight.numpy(), np.repeat(CHAIN_V, 2), atol=1e-6)


def test_traces_follow_the_recursion_by_hand_for_three_steps():
    sigma, alpha, beta, lam = 0.5, 0.1, 0.2, 0.7
    policy = gaussian(std=sigma, learn_std=False, gain=[[0.3]])
    cfg = TDActorCriticConfig(
        actor_learning_rate=alpha, critic_learning_rate=beta, discount=GAMMA, trace_decay=lam
    )
    learner = TDActorCritic(policy, cfg)
    steps = [  # (s, a, r, s', truncated): an episode cut by a time limit after three steps
        (1.0, 0.8, 0.5, 2.0, False),
        (2.0, 0.1, -1.0, -1.0, False),
        (-1.0, -0.6, 2.0, 0.5, True),
    ]
    W, v = 0.3, np.zeros(2)
    e, z = 0.0, np.zeros(2)
    for s, a, r, s2, trunc in steps:
        x, x2 = np.array([s, 1.0]), np.array([s2, 1.0])
        delta = r + GAMMA * x2 @ v - x @ v  # a time limit bootstraps
        e = GAMMA * lam * e + (a - W * s) * s / sigma**2
        z = GAMMA * lam * z + x
        W, v = W + alpha * delta * e, v + beta * delta * z
        learner.update(one_step_batch(s, a, r, s2, truncated=trunc))
        assert learner.policy.gain[0, 0] == pytest.approx(W, rel=1e-12)
        np.testing.assert_allclose(learner.critic.weight.detach().numpy(), v, rtol=1e-12)
        if not trunc:
            assert learner.actor_trace[0, 0].item() == pytest.approx(e, rel=1e-12)
            np.testing.assert_allclose(learner.critic_trace[0].numpy(), z, rtol=1e-12)
    # The episode ended: the next one starts with fresh traces.
    assert learner.actor_trace.abs().sum() == 0 and learner.critic_trace.abs().sum() == 0


def make_learner(kind, seed=0):
    bandit = ContinuousBanditEnv(dim=2)
    obs_space, act_space = bandit.observation_space, bandit.action_space
    if kind == "qac":
        return QAC(LinearGaussianPolicy(obs_space, act_space), QACConfig(discount=GAMMA, seed=seed))
    if kind == "td":
        return TDActorCritic(
            LinearGaussianPolicy(obs_space, act_space), TDActorCriticConfig(discount=GAMMA, seed=seed)
        )
    return COPDACQ(LinearFeedbackPolicy(obs_space, act_space), COPDACQConfig(discount=GAMMA, seed=seed))


def _value(learner):
    return (
        learner.value
        if isinstance(learner, COPDACQ)
        else getattr(learner, "baseline", None) or learner.critic
    )


@pytest.mark.parametrize("kind", ["qac", "td", "copdac"])
def test_termination_cuts_the_bootstrap_and_truncation_keeps_it(kind):
    learner = make_learner(kind)
    with torch.no_grad():
        _value(learner).weight.copy_(torch.tensor([2.0, 1.0]))  # V(s) = 2 s + 1
    s, s2, r = 1.0, 0.5, -1.0
    a = np.zeros(2)
    cut = learner.update(one_step_batch([s], a, r, [s2], terminated=True))["td_error"]
    with torch.no_grad():
        _value(learner).weight.copy_(torch.tensor([2.0, 1.0]))
        if hasattr(learner, "critic_weight"):
            learner.critic_weight.zero_()
    kept = learner.update(one_step_batch([s], a, r, [s2], truncated=True))["td_error"]
    assert cut == pytest.approx(r - 3.0)
    assert kept == pytest.approx(r + GAMMA * 2.0 - 3.0)


def test_copdac_actor_step_is_the_exact_deterministic_policy_gradient():
    env = ContinuousBanditEnv(dim=3, matrix_seed=1)
    policy = LinearFeedbackPolicy(
        env.observation_space, env.action_space, feedback_gain=[[1.0], [-2.0], [0.5]]
    )
    alpha = 0.05
    learner = COPDACQ(policy, COPDACQConfig(actor_learning_rate=alpha))
    obs = torch.ones(1, 1, dtype=torch.float64)
    mu, jac = learner.jacobians(obs)
    J = jac[0].numpy()  # [act_dim, D]
    C, a_star = env.cost_matrix, env.optimal_action
    grad_a_q = -2 * C @ (mu[0].numpy() - a_star)
    # The compatible critic's least-squares fixed point: w = (J^T J)^-1 J^T grad_a Q.
    learner.critic_weight.copy_(torch.as_tensor(np.linalg.solve(J.T @ J, J.T @ grad_a_q)))
    K = policy.K.detach().clone().requires_grad_(True)
    u = -K @ torch.ones(1, dtype=torch.float64)
    d = u - torch.as_tensor(a_star)
    cost = d @ torch.as_tensor(C) @ d
    (exact,) = torch.autograd.grad(-cost, K)  # dJ/dK with J = -cost, the exact DPG
    before = flat_parameters(policy)
    learner.update(
        one_step_batch([1.0], mu[0].numpy() + 0.3, -env.cost(mu[0].numpy() + 0.3), [1.0], terminated=True)
    )
    np.testing.assert_allclose(
        (flat_parameters(policy) - before).numpy(), alpha * exact.reshape(-1).numpy(), rtol=1e-10
    )


def test_copdac_critic_fits_the_compatible_fixed_point_and_points_along_the_gradient():
    env = ContinuousBanditEnv(dim=3, matrix_seed=2)
    policy = LinearFeedbackPolicy(env.observation_space, env.action_space)  # mu = 0, far from a* = 4
    cfg = COPDACQConfig(
        actor_learning_rate=0.0,
        critic_learning_rate=1.0,
        value_learning_rate=0.3,  # the default state features [1, 1] of a constant observation double it
        exploration_std=0.5,
        num_envs=64,
        seed=3,
    )
    learner = COPDACQ(policy, cfg)
    ws = []
    learner.learn(
        bandit_vector(64, dim=3, matrix_seed=2),
        total_steps=64 * 200,
        progress=False,
        callback=lambda lr, m: ws.append(lr.critic_weight.clone()),
    )
    w = torch.stack(ws[100:]).mean(0).numpy()
    # In K-coordinates d mu / d K = -I, so w* = -grad_a Q = 2 C (mu - a*) and the actor step J^T J w = w.
    w_star = 2 * env.cost_matrix @ (np.zeros(3) - env.optimal_action)
    assert np.linalg.norm(w - w_star) < 0.05 * np.linalg.norm(w_star)
    cos = w @ w_star / np.linalg.norm(w) / np.linalg.norm(w_star)
    assert cos > 0.998


def test_qac_compatible_critic_gives_the_exact_gradient_in_expectation():
    # Compatible function approximation: at the least-squares w, E[phi phi^T w] = F w = grad J.
    env = ContinuousBanditEnv(dim=2, matrix_seed=4)
    sigma = np.array([0.7, 1.2])
    policy = LinearGaussianPolicy(env.observation_space, env.action_space, gain=[[1.0], [2.0]], std=sigma)
    cfg = QACConfig(actor_learning_rate=0.0, critic_learning_rate=0.1, num_envs=64, seed=5)
    learner = QAC(policy, cfg)
    ws = []
    learner.learn(
        bandit_vector(64, dim=2, matrix_seed=4),
        total_steps=64 * 200,
        progress=False,
        callback=lambda lr, m: ws.append(lr.critic_weight.clone()),
    )
    w = torch.stack(ws[100:]).mean(0).numpy()
    # The exact gradient of J = -(d'Cd + sum_i C_ii sigma_i^2), d = W 1 - a*, by autograd, in the
    # policy's own parameter order (log_std comes first in parameters()).
    C, a_star = torch.as_tensor(env.cost_matrix), torch.as_tensor(env.optimal_action)
    d = policy.linear.weight[:, 0] - a_star
    J = -(d @ C @ d + (torch.diag(C) * torch.exp(2 * policy.log_std)).sum())
    exact = torch.cat([g.reshape(-1) for g in torch.autograd.grad(J, list(policy.parameters()))]).numpy()
    fisher_blocks = {"log_std": np.full(2, 2.0), "linear.weight": 1 / sigma**2}  # Gaussian Fisher, diagonal
    fisher = np.diag(np.concatenate([fisher_blocks[n] for n, _ in policy.named_parameters()]))
    step = fisher @ w
    assert step @ exact / np.linalg.norm(step) / np.linalg.norm(exact) > 0.995
    np.testing.assert_allclose(step, exact, rtol=0.1, atol=0.05 * np.linalg.norm(exact))


def test_network_value_gradients_match_autograd():
    td = TDActorCritic(gaussian(obs_dim=3), TDActorCriticConfig(critic="network", value_hidden_sizes=(4,)))
    obs = torch.randn(2, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    g = value_gradients(td.critic, obs)
    for i in range(2):
        td.critic.zero_grad()
        td.critic(obs[i : i + 1]).sum().backward()
        ref = torch.cat([p.grad.reshape(-1) for p in td.critic.parameters()])
        torch.testing.assert_close(g[i], ref.double())


@pytest.mark.parametrize(
    ("make", "field"),
    [
        (lambda: QACConfig(critic_learning_rate=0.0), "critic_learning_rate"),
        (lambda: QACConfig(actor_learning_rate=-1.0), "actor_learning_rate"),
        (lambda: QACConfig(features="phi"), "features"),
        (lambda: TDActorCriticConfig(trace_decay=1.5), "trace_decay"),
        (lambda: TDActorCriticConfig(critic="tree"), "critic"),
        (lambda: TDActorCriticConfig(n_steps=0), "n_steps"),
        (lambda: TDActorCriticConfig(discount=1.1), "discount"),
        (lambda: COPDACQConfig(exploration_std=0.0), "exploration_std"),
        (lambda: COPDACQConfig(value_learning_rate=-0.1), "value_learning_rate"),
        (lambda: COPDACQConfig(num_envs=2.5), "num_envs"),
    ],
)
def test_configs_name_the_bad_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_wrong_policy_types_are_refused_naming_what_fits():
    det = LinearFeedbackPolicy(box(), box(1, -1.0, 1.0))
    for cls in (QAC, TDActorCritic):
        with pytest.raises(TypeError, match="StochasticPolicy"):
            cls(det)
    with pytest.raises(TypeError, match="DeterministicPolicy"):
        COPDACQ(gaussian())


@pytest.mark.parametrize("kind", ["qac", "td", "copdac"])
def test_non_finite_update_is_refused_with_parameters_unchanged(kind):
    learner = make_learner(kind)
    learner.update(one_step_batch([1.0], [0.5, -0.5], -3.0, [1.0], terminated=True))
    before = [flat_parameters(learner.policy), flat_parameters(_value(learner))]
    with pytest.raises(NonFiniteUpdateError, match=learner.name):
        learner.update(one_step_batch([1.0], [0.5, -0.5], np.nan, [1.0], terminated=True))
    torch.testing.assert_close(flat_parameters(learner.policy), before[0], rtol=0, atol=0)
    torch.testing.assert_close(flat_parameters(_value(learner)), before[1], rtol=0, atol=0)


@pytest.mark.parametrize("kind", ["qac", "td", "copdac"])
def test_same_seed_gives_identical_parameters(kind, tmp_path):
    def run(seed):
        learner = make_learner(kind, seed)
        learner.learn(ContinuousBanditEnv(dim=2), total_steps=30, progress=False)
        return learner, torch.cat([flat_parameters(learner.policy), flat_parameters(_value(learner))])

    a, pa = run(1)
    _, pb = run(1)
    _, pc = run(2)
    torch.testing.assert_close(pa, pb, rtol=0, atol=0)
    assert not torch.equal(pa, pc)
    # A checkpoint restores the critic too.
    a.save(tmp_path / "l.pt")
    fresh = make_learner(kind)
    fresh.load(tmp_path / "l.pt", config="checkpoint")
    torch.testing.assert_close(flat_parameters(_value(fresh)), flat_parameters(_value(a)), rtol=0, atol=0)


# The bandit's action box is Silver et al.'s (around a* = 4), not gymnasium's recommended [-1, 1].
@pytest.mark.filterwarnings("ignore:.*symmetric and normalized space:UserWarning")
def test_continuous_bandit_env():
    env = ContinuousBanditEnv(dim=5, matrix_seed=3)
    check_env(env, skip_render_check=True)
    lam = np.linalg.eigvalsh(env.cost_matrix)
    assert set(np.round(lam, 12)) <= {0.1, 1.0}
    uni = np.linalg.eigvalsh(ContinuousBanditEnv(dim=5, eigenvalues="uniform").cost_matrix)
    assert uni.min() >= 0.1 - 1e-12 and uni.max() <= 1.0 + 1e-12
    np.testing.assert_array_equal(env.cost_matrix, ContinuousBanditEnv(dim=5, matrix_seed=3).cost_matrix)
    env.reset(seed=0)
    assert env.step(np.full(5, 4.0))[1:3] == (0.0, True)
    a = np.arange(5.0)
    d = a - 4.0
    assert env.step(a)[1] == pytest.approx(-d @ env.cost_matrix @ d)
    assert ContinuousBanditEnv(dim=2, cost_matrix=np.eye(2)).cost(np.zeros(2)) == pytest.approx(32.0)
    with pytest.raises(ValueError, match="cost_matrix"):
        ContinuousBanditEnv(dim=2, cost_matrix=-np.eye(2))
    with pytest.raises(ValueError, match="eigenvalues"):
        ContinuousBanditEnv(dim=2, eigenvalues="normal")


def test_continuous_bandit_vector_env_matches_the_single_env():
    single, vec = ContinuousBanditEnv(dim=3), ContinuousBanditVectorEnv(4, dim=3)
    actions = np.arange(12.0).reshape(4, 3) - 5
    obs, rewards, terminated, truncated, info = vec.step(actions)
    np.testing.assert_allclose(rewards, [single.step(a)[1] for a in actions])
    assert terminated.all() and not truncated.any() and info["_final_obs"].all()
    np.testing.assert_array_equal(obs, np.ones((4, 1)))
    with pytest.raises(ValueError, match="actions"):
        vec.step(np.full((4, 3), 11.0))
    with pytest.raises(ValueError, match="actions"):
        vec.step(np.zeros((3, 3)))
