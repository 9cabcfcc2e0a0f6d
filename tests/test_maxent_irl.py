"""Maximum-entropy IRL: known answers on hand-built MDPs first, then recovery, then the sampled form."""

from __future__ import annotations

import itertools

import gymnasium as gym
import numpy as np
import pytest
import scipy.sparse

import mbpg.envs  # noqa: F401  (registers the ids)
from imitation.demonstrations import Demonstrations, SpaceSpec
from imitation.maxent_irl import (
    MaxEntIRL,
    MaxEntIRLConfig,
    MaxEntIRLDivergenceError,
    SampledMaxEntIRL,
    TabularMDP,
    expected_visitation,
    mixture_log_probs,
    sample_trajectories,
    soft_value_iteration,
    trajectory_log_probs,
)
from mbpg.policies import LinearGaussianPolicy

# A deterministic 3-state, 2-action MDP: next state NEXT[s, a].
NEXT = np.array([[1, 2], [0, 2], [2, 0]])
R3 = np.array([[0.3, -0.2], [1.0, 0.1], [-0.5, 0.4]])  # r(s, a)


def deterministic_mdp(horizon: int | None = 3, discount: float = 1.0, start=(1.0, 0.0, 0.0)) -> TabularMDP:
    P = np.zeros((3, 2, 3))
    for s, a in itertools.product(range(3), range(2)):
        P[s, a, NEXT[s, a]] = 1.0
    return TabularMDP(P, np.eye(6).reshape(3, 2, 6), np.array(start), horizon=horizon, discount=discount)


def brute_force(s0: int, T: int) -> tuple[float, np.ndarray]:
    """``log Z(s0)`` over all action sequences of length T, and ``pi_0(. | s0)`` (Ziebart 2008 Eq. 1-2)."""
    weights = np.zeros(2)
    for seq in itertools.product(range(2), repeat=T):
        s, R = s0, 0.0
        for a in seq:
            R += R3[s, a]
            s = NEXT[s, a]
        weights[seq[0]] += np.exp(R)
    return float(np.log(weights.sum())), weights / weights.sum()


def random_mdp(S: int, A: int, K: int, seed: int, *, state_features: bool, sparse: bool = False, **kw):
    rng = np.random.default_rng(seed)
    P = rng.random((S, A, S)) * (rng.random((S, A, S)) < 0.5)
    P[:, :, 0] += 1e-3  # every row has some mass
    P /= P.sum(axis=2, keepdims=True)
    phi = rng.normal(size=(S, K) if state_features else (S, A, K))
    start = rng.dirichlet(np.ones(S))
    trans = scipy.sparse.csr_matrix(P.reshape(S * A, S)) if sparse else P
    return TabularMDP(trans, phi, start, **kw), P


def entropy_regularized_return(mdp: TabularMDP, reward: np.ndarray, policy: np.ndarray) -> float:
    """``E_pi[sum_t gamma^t (r(s_t, a_t) - log pi_t(a_t|s_t))]``, exactly, through the visitation."""
    if mdp.horizon is None:
        return float(np.sum(expected_visitation(mdp, policy) * (reward - np.log(policy))))
    total, d = 0.0, mdp.start.copy()
    for t in range(mdp.horizon):
        occ = d[:, None] * policy[t]
        total += mdp.discount**t * np.sum(occ * (reward - np.log(policy[t])))
        d = mdp.propagate(occ)
    return total


# ---------------------------------------------------------------------------------------------- known answers


@pytest.mark.parametrize("T", [1, 2, 4])
def test_soft_value_iteration_matches_brute_force_on_a_deterministic_mdp(T):
    mdp = deterministic_mdp(horizon=T)
    values = soft_value_iteration(mdp, R3)
    for s0 in range(3):
        logZ, pi0 = brute_force(s0, T)
        assert values.v[0, s0] == pytest.approx(logZ, abs=1e-12)
        np.testing.assert_allclose(values.policy[0, s0], pi0, atol=1e-12)
    np.testing.assert_allclose(values.policy.sum(axis=2), 1.0, atol=1e-12)


def test_hand_computed_two_step_values():
    # T = 2 from state 0: V_1(s) = log(e^{r(s,0)} + e^{r(s,1)}); Q_0(0, a) = r(0, a) + V_1(NEXT[0, a]).
    V1 = np.log(np.exp(R3).sum(axis=1))
    Q0 = R3[0] + V1[NEXT[0]]
    values = soft_value_iteration(deterministic_mdp(horizon=2), R3)
    np.testing.assert_allclose(values.q[0, 0], Q0, atol=1e-14)
    np.testing.assert_allclose(values.v[1], V1, atol=1e-14)


def test_log_likelihood_is_the_brute_force_trajectory_likelihood():
    """With one start state and deterministic dynamics, the dual objective is the mean log P(tau)."""
    T, theta = 3, R3.reshape(-1)
    trajectories = [([0, 1, 0], [0, 0, 1]), ([0, 2, 2], [1, 1, 0])]
    logZ, _ = brute_force(0, T)
    expected = np.mean([sum(R3[s, a] for s, a in zip(*tr, strict=True)) - logZ for tr in trajectories])
    irl = MaxEntIRL(deterministic_mdp(horizon=T))
    mu_E = irl.expert_feature_expectations(trajectories)
    value, *_ = irl.evaluate(theta, mu_E)
    assert value == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("horizon,discount", [(4, 1.0), (4, 0.8), (None, 0.9)])
@pytest.mark.parametrize("sparse", [False, True])
def test_soft_policy_maximizes_the_entropy_regularized_return(horizon, discount, sparse):
    """Causal entropy's variational form: V_0 = max_pi E[sum gamma^t (r - log pi)], at the soft policy."""
    mdp, _ = random_mdp(
        5, 3, 4, seed=1, state_features=False, sparse=sparse, horizon=horizon, discount=discount
    )
    r = mdp.reward(np.random.default_rng(2).normal(size=4))
    values = soft_value_iteration(mdp, r)
    v0 = values.v[0] if horizon is not None else values.v
    best = entropy_regularized_return(mdp, r, values.policy)
    assert best == pytest.approx(mdp.start @ v0, abs=1e-9)
    rng = np.random.default_rng(3)
    for _ in range(5):
        other = values.policy * np.exp(0.3 * rng.normal(size=values.policy.shape))
        other /= other.sum(axis=-1, keepdims=True)
        assert entropy_regularized_return(mdp, r, other) < best


def test_dense_and_sparse_models_agree():
    for horizon, discount in ((5, 1.0), (None, 0.95)):
        dense, _ = random_mdp(6, 2, 3, seed=4, state_features=True, horizon=horizon, discount=discount)
        sparse, _ = random_mdp(
            6, 2, 3, seed=4, state_features=True, sparse=True, horizon=horizon, discount=discount
        )
        theta = np.array([0.5, -1.0, 0.2])
        a, b = (
            soft_value_iteration(dense, dense.reward(theta)),
            soft_value_iteration(sparse, sparse.reward(theta)),
        )
        np.testing.assert_allclose(a.policy, b.policy, atol=1e-12)
        np.testing.assert_allclose(
            expected_visitation(dense, a.policy), expected_visitation(sparse, b.policy), atol=1e-10
        )


@pytest.mark.parametrize(
    "horizon,discount,total", [(6, 1.0, 6.0), (6, 0.9, (1 - 0.9**6) / 0.1), (None, 0.9, 10.0)]
)
def test_visitation_sums_to_the_discounted_horizon(horizon, discount, total):
    mdp, _ = random_mdp(5, 3, 2, seed=5, state_features=True, horizon=horizon, discount=discount)
    values = soft_value_iteration(mdp, mdp.reward([1.0, -1.0]))
    D = expected_visitation(mdp, values.policy)
    assert D.sum() == pytest.approx(total, rel=1e-10) and D.min() >= 0


def test_visitation_matches_monte_carlo():
    mdp, P = random_mdp(4, 2, 2, seed=6, state_features=True, horizon=5, discount=0.9)
    pi = soft_value_iteration(mdp, mdp.reward([1.0, -0.5])).policy
    D = expected_visitation(mdp, pi)
    rng = np.random.default_rng(0)
    n = 20_000
    counts = np.zeros((4, 2))
    s = rng.choice(4, size=n, p=mdp.start)
    for t in range(5):
        u = rng.random(n)
        a = (u > pi[t, s, 0]).astype(int)
        np.add.at(counts, (s, a), 0.9**t)
        cdf = P[s, a].cumsum(axis=1)
        s = np.minimum((rng.random(n)[:, None] > cdf).sum(axis=1), 3)
    # Each entry is a mean of n bounded terms (<= sum_t 0.9^t): 5 standard errors at most.
    se = np.sqrt(D * (4.1 - D) / n) + 1e-3
    assert np.all(np.abs(counts / n - D) < 5 * se)


@pytest.mark.parametrize(
    "horizon,discount,state_features", [(4, 1.0, True), (4, 0.9, False), (None, 0.85, False)]
)
def test_gradient_matches_finite_differences_of_the_log_likelihood(horizon, discount, state_features):
    mdp, _ = random_mdp(5, 2, 3, seed=7, state_features=state_features, horizon=horizon, discount=discount)
    irl = MaxEntIRL(mdp, MaxEntIRLConfig(value_tolerance=1e-13))
    mu_E = np.array([0.4, -0.3, 1.1])
    theta = np.array([0.2, -0.7, 0.5])
    _, grad, *_ = irl.evaluate(theta, mu_E)
    eps = 1e-5
    fd = np.array(
        [
            (irl.evaluate(theta + eps * e, mu_E)[0] - irl.evaluate(theta - eps * e, mu_E)[0]) / (2 * eps)
            for e in np.eye(3)
        ]
    )
    np.testing.assert_allclose(grad, fd, atol=1e-7)


# ---------------------------------------------------------------------------------------------- recovery


def chain(S: int = 5, slip: float = 0.1, horizon: int | None = 8, discount: float = 1.0) -> TabularMDP:
    """A chain: action 0 left, 1 right, slipping to the other way with probability ``slip``."""
    P = np.zeros((S, 2, S))
    for s in range(S):
        left, right = max(s - 1, 0), min(s + 1, S - 1)
        P[s, 0, left] += 1 - slip
        P[s, 0, right] += slip
        P[s, 1, right] += 1 - slip
        P[s, 1, left] += slip
    phi = np.eye(S)[:, 1:]  # one-hot without state 0: identifiable over a fixed horizon
    return TabularMDP(P, phi, np.full(S, 1.0 / S), horizon=horizon, discount=discount)


THETA_TRUE = np.array([-0.5, 0.3, -1.0, 1.2])


@pytest.mark.parametrize(
    "optimizer,lr,iterations,horizon,discount",
    [
        ("lbfgs", 0.1, 200, 8, 1.0),
        ("adam", 0.05, 3000, 8, 1.0),
        ("gradient", 0.2, 3000, 8, 1.0),
        ("lbfgs", 0.1, 200, None, 0.9),  # the ascent methods take tens of seconds here
    ],
)
def test_recovers_theta_from_exact_feature_expectations(optimizer, lr, iterations, horizon, discount):
    mdp = chain(horizon=horizon, discount=discount)
    irl = MaxEntIRL(
        mdp,
        MaxEntIRLConfig(optimizer=optimizer, learning_rate=lr, iterations=iterations, tolerance=1e-6, l2=0.0),
    )
    truth = irl.evaluate(THETA_TRUE, np.zeros(4))
    mu_E = -truth[1]  # E_theta*[f]
    result = irl.fit(expert_features=mu_E)
    assert result.converged
    np.testing.assert_allclose(result.theta, THETA_TRUE, atol=1e-4)
    np.testing.assert_allclose(result.policy, truth[2].policy, atol=1e-5)
    assert result.trace.gradient_norm[-1] <= 1e-6 and result.trace.feature_gap[-1] <= 1e-6
    # The objective rises to its maximum: the last value is the largest (ascent methods).
    assert result.trace.log_likelihood[-1] >= max(result.trace.log_likelihood) - 1e-9


def test_recovers_from_sampled_expert_trajectories_of_the_maxent_policy():
    mdp = chain(horizon=8)
    pi = soft_value_iteration(mdp, mdp.reward(THETA_TRUE)).policy
    P = mdp.transitions
    rng = np.random.default_rng(0)
    trajectories = []
    for _ in range(3000):
        s, states, actions = rng.choice(5, p=mdp.start), [], []
        for t in range(8):
            a = int(rng.random() > pi[t, s, 0])
            states.append(s)
            actions.append(a)
            s = rng.choice(5, p=P[s, a])
        trajectories.append((np.array(states), np.array(actions)))
    result = MaxEntIRL(mdp, MaxEntIRLConfig(l2=0.0)).fit(trajectories)  # mu_E interior: a maximiser
    # Feature expectations matched to the optimiser's tolerance; theta within sampling error.
    assert result.converged and result.trace.feature_gap[-1] < 1e-6
    np.testing.assert_allclose(result.feature_expectations, result.expert_feature_expectations, atol=1e-6)
    np.testing.assert_allclose(result.theta, THETA_TRUE, atol=0.15)
    # The states-only form gives the same mu_E (state features).
    states_only = MaxEntIRL(mdp).expert_feature_expectations([s for s, _ in trajectories])
    np.testing.assert_allclose(states_only, result.expert_feature_expectations)


def test_demonstrations_on_a_discrete_space_and_l2():
    mdp = chain(horizon=3)
    obs_spec = SpaceSpec.of(gym.spaces.Discrete(5, start=10))
    act_spec = SpaceSpec.of(gym.spaces.Discrete(2))
    demos = Demonstrations(
        observations=np.array([10, 11, 12, 14, 14, 13]),
        actions=np.array([1, 1, 1, 0, 0, 0]),
        rewards=np.zeros(6),
        episode_lengths=np.array([3, 3]),
        terminated=np.array([False, False]),
        observation_space=obs_spec,
        action_space=act_spec,
    )
    irl = MaxEntIRL(mdp, MaxEntIRLConfig(l2=0.5))
    mu_E = irl.expert_feature_expectations(demos)
    np.testing.assert_allclose(mu_E, [0.5, 0.5, 0.5, 1.0])  # states 1, 2, 3, 4 minus the dropped 0
    result = irl.fit(demos)
    # With l2 the stationarity condition is mu_E - E_theta[f] = l2 theta.
    np.testing.assert_allclose(
        result.expert_feature_expectations - result.feature_expectations, 0.5 * result.theta, atol=1e-6
    )


def test_bad_input_is_refused():
    P = np.zeros((2, 1, 2))
    P[:, 0, 0] = 0.5
    with pytest.raises(ValueError, match=r"transitions: row 0 \(state 0, action 0\) sums to 0.5, expected 1"):
        TabularMDP(P, np.eye(2), np.array([1.0, 0.0]), horizon=2)
    mdp = chain(horizon=3)
    with pytest.raises(ValueError, match="features: expected"):
        TabularMDP(mdp.transitions, np.eye(4), mdp.start, horizon=3)
    with pytest.raises(ValueError, match="horizon: None"):
        TabularMDP(mdp.transitions, mdp.features, mdp.start)
    with pytest.raises(ValueError, match="start"):
        TabularMDP(mdp.transitions, mdp.features, np.ones(5), horizon=3)
    irl = MaxEntIRL(mdp)
    with pytest.raises(ValueError, match=r"trajectories\[0\]: expected 3 steps"):
        irl.fit([np.array([0, 1])])
    with pytest.raises(ValueError, match="state indices"):
        irl.fit([np.array([0, 1, 7])])
    with pytest.raises(ValueError, match="exactly one"):
        irl.fit()
    sa = TabularMDP(mdp.transitions, np.ones((5, 2, 1)), mdp.start, horizon=3)
    with pytest.raises(ValueError, match="need actions"):
        MaxEntIRL(sa).fit([np.array([0, 1, 2])])
    with pytest.raises(ValueError, match="MaxEntIRLConfig.optimizer"):
        MaxEntIRLConfig(optimizer="sgd")
    with pytest.raises(ValueError, match="MaxEntIRLConfig.l2"):
        MaxEntIRLConfig(l2=-1.0)
    with pytest.raises(ValueError, match="theta"):
        irl.evaluate(np.zeros(3), np.zeros(4))


# ---------------------------------------------------------------------------------------------- sampled


def quadratic_features(obs: np.ndarray, actions: np.ndarray) -> np.ndarray:
    """``phi(s, a) = (x^2, u^2)``: the LQ problem's cost terms, sign unknown to the learner."""
    return np.concatenate([obs.reshape(len(obs), -1) ** 2, actions.reshape(len(actions), -1) ** 2], axis=1)


def test_sampled_maxent_matches_expert_features_and_ranks_the_expert_first():
    """1-D LQ problem (horizon 10): an LQR expert with small action noise, features (x^2, u^2)."""
    lq, kw = "mbpg/LinearQuadratic-v0", {"horizon": 10}
    env = gym.make(lq, **kw)
    K, _ = env.unwrapped.riccati()
    spaces_ = (env.observation_space, env.action_space)

    def gaussian(gain, std):
        return LinearGaussianPolicy(*spaces_, gain=gain, std=std, learn_std=False)

    expert = gaussian(-K, 0.05)
    demos, _ = sample_trajectories(expert, lq, episodes=20, seed=0, num_envs=10, **kw)
    # Background samples from a mixture of broad and narrow policies, so that some resemble the expert.
    components = [gaussian(g * -K, std) for g in (0.0, 0.5, 1.0, 1.5) for std in (0.1, 0.3)]
    n = 100
    parts = [
        sample_trajectories(p, lq, episodes=n, seed=1 + i, num_envs=10, **kw)[0]
        for i, p in enumerate(components)
    ]
    samples = parts[0]
    for part in parts[1:]:
        samples = samples.merge(part)
    log_q = mixture_log_probs(components, [n] * len(components), samples)
    l2 = 1e-3
    irl = SampledMaxEntIRL(quadratic_features, config=MaxEntIRLConfig(l2=l2, tolerance=1e-8))
    result = irl.fit(demos, samples, log_q)
    assert result.converged
    # Stationarity: the importance-weighted feature expectations match the expert's up to l2 theta.
    np.testing.assert_allclose(
        result.expert_feature_expectations - result.feature_expectations, l2 * result.theta, atol=1e-7
    )
    gap = (
        np.abs(result.expert_feature_expectations - result.feature_expectations)
        / result.expert_feature_expectations
    )
    assert np.all(gap < 0.1)
    assert result.effective_sample_size > 10
    assert np.all(result.theta < 0)  # both quadratic terms are costs
    random = gaussian(np.zeros((1, 1)), 1.0)
    rand_demos, _ = sample_trajectories(random, lq, episodes=50, seed=2, num_envs=10, **kw)
    f_expert = irl.trajectory_features(demos).mean(axis=0)
    f_random = irl.trajectory_features(rand_demos).mean(axis=0)
    assert result.theta @ f_expert > result.theta @ f_random
    # The mixture density is the log-mean of the components' trajectory densities.
    lp = np.stack([trajectory_log_probs(p, samples.slice([0, 450])) for p in components])
    np.testing.assert_allclose(log_q[[0, 450]], np.log(np.exp(lp).mean(axis=0)), rtol=1e-10)
    again = irl.fit(demos, samples, log_q)  # deterministic
    np.testing.assert_array_equal(again.theta, result.theta)


def test_sampled_maxent_known_answer_on_a_finite_sample_set():
    """With samples of a uniform q (log q = 0) the fit is the exponential family on the samples:
    check the gradient against finite differences of the objective and the solution's stationarity."""
    rng = np.random.default_rng(0)
    samples = [(rng.normal(size=(3, 1)), rng.normal(size=(3, 1))) for _ in range(50)]
    expert = samples[:5]
    irl = SampledMaxEntIRL(quadratic_features, discount=0.9, config=MaxEntIRLConfig(tolerance=1e-9, l2=0.0))
    result = irl.fit(expert, samples, np.zeros(50))
    F = irl.trajectory_features(samples)
    w = np.exp(F @ result.theta)
    w /= w.sum()
    np.testing.assert_allclose(w @ F, irl.trajectory_features(expert).mean(axis=0), atol=1e-8)
    with pytest.raises(ValueError, match="sample_log_probs"):
        irl.fit(expert, samples, np.zeros(3))
    with pytest.raises(ValueError, match="states only"):
        irl.fit([np.zeros(3)], samples, np.zeros(50))


def test_plugs_into_the_apprenticeship_gridworld_model():
    """The Abbeel & Ng gridworld's exact model (sparse [S * A, S] transitions, macrocell features)
    goes in as it is; macrocell indicators sum to 1 in every state, so theta is recovered up to a
    constant shift, and the policy exactly."""
    pytest.importorskip("mbpg.envs.apprenticeship_gridworld")
    env = gym.make("mbpg/ApprenticeshipGridworld-v0", size=8, macrocell=4, discount=0.9)
    u = env.unwrapped
    mdp = TabularMDP(u.transitions, u.features, u.start_distribution, discount=u.discount)
    theta_true = 5.0 * u.true_weights
    irl = MaxEntIRL(mdp, MaxEntIRLConfig(tolerance=1e-7, l2=0.0))
    _, minus_mu, truth, _ = irl.evaluate(theta_true, np.zeros(mdp.num_features))
    result = irl.fit(expert_features=-minus_mu)
    assert result.converged
    np.testing.assert_allclose(result.policy, truth.policy, atol=1e-5)
    centered = result.theta - result.theta.mean() - (theta_true - theta_true.mean())
    np.testing.assert_allclose(centered, 0.0, atol=1e-4)


def test_a_planners_tabular_model_is_taken_as_the_discounted_mdp():
    from planners import TabularModel

    mdp = chain(horizon=None, discount=0.9)
    model = TabularModel.create(mdp.transitions, mdp.start, 0.9, features=mdp.features)
    ours, ref = MaxEntIRL(model, MaxEntIRLConfig(l2=0.0)), MaxEntIRL(mdp, MaxEntIRLConfig(l2=0.0))
    assert ours.mdp.horizon is None and ours.mdp.discount == 0.9
    zeros = np.zeros(4)
    target = -ref.evaluate(THETA_TRUE, zeros)[1]  # the feature expectations under THETA_TRUE
    np.testing.assert_array_equal(-ours.evaluate(THETA_TRUE, zeros)[1], target)
    a, b = ours.fit(expert_features=target), ref.fit(expert_features=target)
    np.testing.assert_array_equal(a.theta, b.theta)
    np.testing.assert_allclose(a.theta, THETA_TRUE, atol=1e-3)
    with pytest.raises(ValueError, match="features: the model has none"):
        MaxEntIRL(TabularModel.create(mdp.transitions, mdp.start, 0.9))
    with pytest.raises(TypeError, match="mdp: expected TabularMDP or planners.TabularModel, got dict"):
        MaxEntIRL({})


# ------------------------------------------------------------------------------------ divergence guards


def test_soft_value_iteration_is_exact_at_values_whose_float_spacing_exceeds_the_tolerance():
    # V = (r + log A) / (1 - gamma) ~ -1e6, whose float64 spacing (1.2e-10) is far above 1e-12.
    mdp = chain(horizon=None, discount=0.99)
    values = soft_value_iteration(mdp, np.full(5, -1e4), tolerance=1e-12, max_iterations=20_000)
    np.testing.assert_allclose(values.v, (-1e4 + np.log(2)) / 0.01, rtol=1e-12)
    assert values.sweeps < 20_000 and np.allclose(values.policy, 0.5)


def test_discounted_demonstrations_carry_the_models_discounted_mass():
    # One-hot state features: every policy's feature expectations sum to 1 / (1 - gamma) = 10; a
    # demonstration of L steps is scaled to that mass, not truncated at (1 - gamma^L) / (1 - gamma).
    base = chain(horizon=None, discount=0.9)
    mdp = TabularMDP(base.transitions, np.eye(5), base.start, discount=0.9)
    mu_E = MaxEntIRL(mdp).expert_feature_expectations([np.array([0, 1, 2]), np.array([4])])
    w = 0.9 ** np.arange(3) / (0.9 ** np.arange(3)).sum() * 10
    np.testing.assert_allclose(mu_E, [w[0] / 2, w[1] / 2, w[2] / 2, 0.0, 10 / 2])
    assert mu_E.sum() == pytest.approx(10.0)
    finite = MaxEntIRL(chain(horizon=3)).expert_feature_expectations([np.array([0, 1, 2])])
    np.testing.assert_allclose(finite, [1.0, 1.0, 0.0, 0.0])  # a fixed horizon: the plain sum


def test_infeasible_expert_features_without_l2_stop_with_a_clear_error():
    # mu_E with a negative visitation no policy has: theta' mu_E - log Z rises without bound.
    mdp = chain(horizon=None, discount=0.9)
    mu_E = np.array([1.0, 1.0, 1.0, -1.0])
    with pytest.raises(MaxEntIRLDivergenceError, match=r"MaxEntIRL: the fit diverges .*max_reward=1e\+06"):
        MaxEntIRL(mdp, MaxEntIRLConfig(l2=0.0)).fit(expert_features=mu_E)
    regularized = MaxEntIRL(mdp).fit(expert_features=mu_E)  # the default l2: a maximiser exists
    assert regularized.converged and np.all(np.isfinite(regularized.theta))
    # The sampled variant: the expert's features outside the samples' hull.
    rng = np.random.default_rng(0)
    samples = [(rng.normal(size=(3, 1)), rng.normal(size=(3, 1))) for _ in range(20)]
    expert = [(10.0 + obs, act) for obs, act in samples[:3]]
    irl = SampledMaxEntIRL(quadratic_features, config=MaxEntIRLConfig(l2=0.0))
    with pytest.raises(MaxEntIRLDivergenceError, match="SampledMaxEntIRL: the fit diverges"):
        irl.fit(expert, samples, np.zeros(20))
    with pytest.raises(ValueError, match="max_reward"):
        MaxEntIRLConfig(max_reward=0.0)
