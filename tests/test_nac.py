"""Step-based Natural Actor-Critic: the critic's w against known answers, the loop's guards."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import mbpg  # noqa: F401  (registers the environments)
from mbpg import lq
from mbpg.learners.base import NonFiniteUpdateError
from mbpg.learners.nac import NAC, NACConfig, quadratic_features
from mbpg.policies import LinearFeedbackPolicy, LinearGaussianPolicy, SoftmaxPolicy
from mbpg.rollout import Sampler

LQ = "mbpg/LinearQuadratic-v0"


def exact_natural_gradient_scalar_lq(env, gain, std, h=1e-5):
    """``F^-1 grad J`` for ``u ~ N(gain x, std^2)`` on the scalar LQ, in the policy's parameter order
    ``(log_std, W)``, for the infinite-horizon discounted objective.

    ``grad J``: central finite differences of the exact cost :func:`mbpg.lq.linear_policy_cost`.
    ``F = sum_t gamma^t E[psi psi']`` exactly: with ``eps = u - W x``, ``psi_W = eps x / sigma^2`` and
    ``psi_logsigma = eps^2 / sigma^2 - 1``, so ``F = diag(2 / (1 - gamma), X / sigma^2)`` where
    ``X = sum_t gamma^t E[x_t^2] = (S_0 + gamma / (1 - gamma) (B^2 sigma^2 + sigma_w^2)) / (1 - gamma a^2)``,
    ``a = A + B W`` (the cross terms are odd moments of ``eps``, zero).
    """
    p = env.unwrapped.problem
    A, B, sw, S0, g = p.A[0, 0], p.B[0, 0], p.noise_cov[0, 0], p.init_cov[0, 0], p.discount

    def J(log_std, W):
        return -lq.linear_policy_cost(
            p.A,
            p.B,
            p.Q,
            p.R,
            np.array([[-W]]),
            sigma=np.exp(log_std),
            noise_cov=p.noise_cov,
            discount=g,
            init_mean=p.init_mean,
            init_cov=p.init_cov,
        )

    ls = np.log(std)
    grad = np.array(
        [(J(ls + h, gain) - J(ls - h, gain)) / (2 * h), (J(ls, gain + h) - J(ls, gain - h)) / (2 * h)]
    )
    s2, a = std**2, A + B * gain
    X = (S0 + g / (1 - g) * (B * B * s2 + sw)) / (1 - g * a * a)
    fisher = np.diag([2 / (1 - g), X / s2])
    return np.linalg.solve(fisher, grad)


def test_critic_weights_are_the_exact_natural_gradient_on_the_scalar_lq():
    env = gym.make(LQ)
    gain, std = -0.2, 0.7
    expected = exact_natural_gradient_scalar_lq(env, gain, std)
    pol = LinearGaussianPolicy(env.observation_space, env.action_space, gain=[[gain]], std=std)
    assert [n for n, _ in pol.named_parameters()] == ["log_std", "linear.weight"]
    # A negligible step: w is estimated at (gain, std) and the policy stays there.
    cfg = NACConfig(batch_steps=50_000, num_envs=50, discount=0.95, learning_rate=1e-12, seed=1)
    learner = NAC(pol, cfg)
    learner.learn(LQ, total_steps=50_000, progress=False)
    # Over 5 seeds at this batch the spread was 0.4% (log_std) and 0.6% (W): 3% is > 5 std errors.
    np.testing.assert_allclose(learner.natural_gradient, expected, rtol=0.03)
    # The value part recovers V(x) = -(P x^2 + c) of the closed loop: the x^2 weight is -P.
    p = env.unwrapped.problem
    P = lq.lyapunov_value(p.A + p.B * gain, p.Q + p.R * gain**2, discount=p.discount)[0, 0]
    assert learner.value_weights[1] == pytest.approx(-P, rel=0.03)


def test_the_two_exact_natural_gradients_agree():
    # This file's finite-difference oracle against mbpg.lq's closed-form one (infinite horizon).
    env = gym.make(LQ)
    p = env.unwrapped.problem
    for gain, std in [(-0.2, 0.7), (0.0, 1.0), (-0.5, 0.3)]:
        oracle = lq.policy_gradient_oracle(
            p.A,
            p.B,
            p.Q,
            p.R,
            np.array([[-gain]]),
            sigma=std,
            noise_cov=p.noise_cov,
            discount=p.discount,
            init_mean=p.init_mean,
            init_cov=p.init_cov,
        )
        np.testing.assert_allclose(
            exact_natural_gradient_scalar_lq(env, gain, std), oracle.natural_gradient, rtol=1e-5
        )


class ChainEnv(gym.Env):
    """s0 --a--> s1 --any--> end. Rewards r(s0, 0) = 1, r(s0, 1) = 3, r(s1, .) = 2.

    ``terminal=True`` ends with termination; else the episode is truncated there and the final
    observation is s1 again (a self-loop whose value is bootstrapped).
    """

    metadata = {"render_modes": []}

    def __init__(self, terminal=True):
        self.terminal = terminal
        self.observation_space = spaces.Discrete(2)
        self.action_space = spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.s = 0
        return 0, {}

    def step(self, action):
        if self.s == 0:
            self.s = 1
            return 1, (1.0, 3.0)[int(action)], False, False, {}
        return 1, 2.0, self.terminal, not self.terminal, {}


@pytest.mark.parametrize("trace_decay", [0.0, 0.7])
def test_lstd_on_a_two_step_chain_gives_the_hand_computed_solution(trace_decay):
    # Uniform tabular softmax, gamma = 0.9, the chain ends by termination:
    #   V(s1) = 2, V(s0) = E[r(s0, a)] + 0.9 * 2 = 3.8; A(s0, 0) = -1, A(s0, 1) = +1, A(s1, .) = 0.
    # The compatible features psi(s0, a) = (onehot(a) - 1/2) at column s0 of theta [action, state];
    # the minimum-norm w (the ridge removes the directions the scores never span) is
    # theta[0, s0] = -1, theta[1, s0] = +1, zero in state s1. Deterministic transitions make every
    # sampled Bellman equation exact, so LSTD hits this for any sample that has both actions.
    env = ChainEnv(terminal=True)
    pol = SoftmaxPolicy(env.observation_space, env.action_space)
    cfg = NACConfig(
        batch_steps=200, num_envs=1, discount=0.9, trace_decay=trace_decay, ridge=1e-10, learning_rate=1e-12
    )
    learner = NAC(pol, cfg)
    learner.learn(env, total_steps=200, progress=False)
    np.testing.assert_allclose(learner.value_weights, [3.8, 2.0], atol=1e-6)
    np.testing.assert_allclose(learner.natural_gradient, [-1.0, 0.0, 1.0, 0.0], atol=1e-6)


def test_truncation_bootstraps_and_termination_does_not():
    # Truncated at s1: the next state is s1 itself, so V(s1) = 2 + 0.9 V(s1) = 20 and
    # V(s0) = 2 + 0.9 * 20 = 20. Treating the time limit as terminal would give 2 and 3.8.
    env = ChainEnv(terminal=False)
    pol = SoftmaxPolicy(env.observation_space, env.action_space)
    cfg = NACConfig(batch_steps=200, num_envs=1, discount=0.9, ridge=1e-10, learning_rate=1e-12)
    learner = NAC(pol, cfg)
    learner.learn(env, total_steps=200, progress=False)
    np.testing.assert_allclose(learner.value_weights, [20.0, 20.0], rtol=1e-6)
    np.testing.assert_allclose(learner.natural_gradient, [-1.0, 0.0, 1.0, 0.0], atol=1e-6)


def test_traces_carry_over_between_batches():
    # With nothing forgotten and a negligible actor step, two batches of 120 steps per env must
    # give the statistics of one batch of 240 (episodes of 50 steps cross the batch boundary).
    env = gym.make(LQ)

    def run(batch_steps, total):
        pol = LinearGaussianPolicy(env.observation_space, env.action_space, gain=[[-0.3]], std=0.8)
        cfg = NACConfig(
            batch_steps=batch_steps,
            num_envs=2,
            discount=0.95,
            trace_decay=0.8,
            forgetting=1.0,
            learning_rate=1e-12,
            seed=5,
        )
        learner = NAC(pol, cfg)
        learner.learn(LQ, total_steps=total, progress=False)
        return learner

    split, whole = run(240, 480), run(480, 480)
    assert split.iteration == 2 and whole.iteration == 1
    np.testing.assert_allclose(split._A, whole._A, rtol=1e-8, atol=1e-8)
    np.testing.assert_allclose(split._b, whole._b, rtol=1e-8, atol=1e-8)


def test_quadratic_features_known_values():
    x = np.array([[1.0, 2.0], [0.0, -3.0]])
    np.testing.assert_array_equal(quadratic_features(x), [[1, 2, 1, 2, 4, 1], [0, -3, 0, 0, 9, 1]])


def test_a_user_value_feature_map_is_used_and_checked():
    env = gym.make(LQ)
    pol = LinearGaussianPolicy(env.observation_space, env.action_space)
    learner = NAC(
        pol,
        NACConfig(batch_steps=100, num_envs=2),
        value_features=lambda x: np.concatenate([x**2, np.ones((len(x), 1))], axis=1),
    )
    assert learner.num_value_features == 2
    learner.learn(LQ, total_steps=100, progress=False)
    assert learner.value_weights.shape == (2,)
    with pytest.raises(ValueError, match="value_features"):
        NAC(pol, NACConfig(), value_features=lambda x: np.ones(len(x)))
    with pytest.raises(TypeError, match="value_features"):
        NAC(pol, NACConfig(), value_features="quadratic")


@pytest.mark.parametrize(
    "field, value",
    [
        ("learning_rate", 0.0),
        ("batch_steps", 0),
        ("batch_steps", 2.5),
        ("num_envs", 0),
        ("discount", 1.5),
        ("trace_decay", -0.1),
        ("forgetting", 1.1),
        ("ridge", 0.0),
        ("angle_tolerance", 0.0),
        ("angle_tolerance", 4.0),
    ],
)
def test_nonsensical_config_raises_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        NACConfig(**{field: value})


def test_a_deterministic_policy_is_refused_naming_what_fits():
    env = gym.make(LQ)
    with pytest.raises(TypeError, match="StochasticPolicy.*LinearGaussianPolicy"):
        NAC(LinearFeedbackPolicy(env.observation_space, env.action_space))


def test_same_seed_same_parameters():
    env = gym.make(LQ)

    def train(seed):
        pol = LinearGaussianPolicy(env.observation_space, env.action_space)
        learner = NAC(
            pol,
            NACConfig(
                batch_steps=400, num_envs=4, discount=0.95, trace_decay=0.5, learning_rate=0.05, seed=seed
            ),
        )
        learner.learn(LQ, total_steps=1600, progress=False)
        return torch.nn.utils.parameters_to_vector(pol.parameters()).detach()

    a, b, c = train(3), train(3), train(4)
    assert torch.equal(a, b)
    assert not torch.equal(a, c)


def test_a_non_finite_update_is_refused_and_nothing_changes(monkeypatch):
    env = gym.make(LQ)
    pol = LinearGaussianPolicy(env.observation_space, env.action_space)
    learner = NAC(pol, NACConfig(batch_steps=100, num_envs=2, discount=0.95, forgetting=1.0))
    learner.learn(LQ, total_steps=100, progress=False)
    before = torch.nn.utils.parameters_to_vector(pol.parameters()).detach().clone()
    A, b = learner._A.copy(), learner._b.copy()
    monkeypatch.setattr(learner, "solve", lambda A, b, n, squares: (np.zeros(3), np.full(2, np.nan)))
    with pytest.raises(NonFiniteUpdateError, match="NAC: non-finite natural_gradient at iteration 1"):
        learner.learn(LQ, total_steps=100, progress=False)
    assert torch.equal(before, torch.nn.utils.parameters_to_vector(pol.parameters()))
    np.testing.assert_array_equal(learner._A, A)
    np.testing.assert_array_equal(learner._b, b)


def test_angle_tolerance_holds_the_actor_until_successive_estimates_agree():
    env = gym.make(LQ)
    pol = LinearGaussianPolicy(env.observation_space, env.action_space)
    learner = NAC(
        pol, NACConfig(batch_steps=2000, num_envs=8, discount=0.95, angle_tolerance=0.2, learning_rate=0.01)
    )
    before = torch.nn.utils.parameters_to_vector(pol.parameters()).detach().clone()
    res = learner.learn(LQ, total_steps=2000, progress=False)
    # The first batch has no previous estimate to compare with: no actor step, statistics kept.
    assert res.updates[0].values["actor_updated"] == 0.0
    assert torch.equal(before, torch.nn.utils.parameters_to_vector(pol.parameters()))
    assert learner._count == 2000
    res = learner.learn(LQ, total_steps=6000, progress=False)
    assert any(u.values["actor_updated"] == 1.0 for u in res.updates)


def test_checkpoint_round_trip_keeps_the_critic(tmp_path):
    env = gym.make(LQ)
    pol = LinearGaussianPolicy(env.observation_space, env.action_space)
    cfg = NACConfig(batch_steps=200, num_envs=2, discount=0.95, forgetting=0.5)
    learner = NAC(pol, cfg)
    learner.learn(LQ, total_steps=400, progress=False, checkpoint_dir=tmp_path)
    fresh = NAC(LinearGaussianPolicy(env.observation_space, env.action_space), cfg)
    fresh.load(tmp_path / "latest.pt")
    np.testing.assert_array_equal(fresh._A, learner._A)
    np.testing.assert_array_equal(fresh.natural_gradient, learner.natural_gradient)
    fresh.learn(LQ, total_steps=200, progress=False)
    assert fresh.total_steps == 600


def test_nac_moves_the_scalar_lq_gain_towards_riccati():
    env = gym.make(LQ)
    K = env.unwrapped.riccati()[0][0, 0]
    pol = LinearGaussianPolicy(env.observation_space, env.action_space, std=1.0)
    learner = NAC(pol, NACConfig(batch_steps=2000, num_envs=20, discount=0.95, learning_rate=0.05))
    learner.learn(LQ, total_steps=20_000, progress=False)
    assert abs(pol.gain[0, 0] + K) < 0.5 * K
    assert np.isfinite(pol.std).all()


def test_steps_mode_sampler_is_used():
    # NACConfig has no batch_episodes: BatchLearner.collect samples batch_steps continuing steps.
    env = gym.make(LQ)
    pol = LinearGaussianPolicy(env.observation_space, env.action_space)
    learner = NAC(pol, NACConfig(batch_steps=30, num_envs=2))
    batch = learner.collect(Sampler(LQ, num_envs=2, seed=0))
    assert batch.rewards.shape == (15, 2) and batch.num_episodes == 0


def test_one_noise_free_cartpole_episode_gives_the_exact_natural_gradient():
    # The cart-pole preset has no process noise, its value function V(x) = -(x' P x + c) is in the
    # quadratic features and its advantage -2 eps' G x - (eps' H eps - sigma^2 H) is exactly
    # compatible (in the scores of W and log sigma), so every sampled Bellman equation holds
    # exactly and LSTD-Q(0) recovers F^-1 grad J from one 600-step episode (to the ridge). With the
    # old absolute ridge 1e-6 * I this estimate pointed away from the optimum (the quadratic
    # features of the 0.05-0.1 start are ~1e-3).
    env = gym.make(LQ, preset="cartpole")
    p = env.unwrapped.problem
    K0 = lq.dlqr(p.A, p.B, np.eye(4), np.eye(1), discount=p.discount)[0]  # stabilising, not optimal
    pol = LinearGaussianPolicy(env.observation_space, env.action_space, gain=-K0, std=0.5)
    learner = NAC(pol, NACConfig(batch_steps=600, num_envs=1, discount=p.discount, learning_rate=1e-12))
    learner.learn(env, total_steps=600, progress=False)
    oracle = lq.policy_gradient_oracle(
        p.A,
        p.B,
        p.Q,
        p.R,
        K0,
        sigma=0.5,
        noise_cov=p.noise_cov,
        discount=p.discount,
        init_mean=p.init_mean,
        init_cov=p.init_cov,
    )
    np.testing.assert_allclose(learner.natural_gradient, oracle.natural_gradient, rtol=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_nac_reaches_the_cartpole_riccati_gain_within_the_papers_ten_minutes(seed):
    # Peters & Schaal 2008: NAC finds the optimal cart-pole gain in under 10 minutes at 60 Hz
    # (36,000 steps). From the LQR gain of the wrong costs (relative error 0.69), the settings of
    # bench/nac_cartpole.py (alpha = 10, the actor step when successive w are within 1 degree,
    # tested every 60 steps, beta = 0) got within 5% after about 7,000 steps; here 18,000 may be used.
    env = gym.make(LQ, preset="cartpole")
    p = env.unwrapped.problem
    K_star = lq.dlqr(p.A, p.B, p.Q, p.R, discount=p.discount)[0]
    K0 = lq.dlqr(p.A, p.B, np.eye(4), np.eye(1), discount=p.discount)[0]
    pol = LinearGaussianPolicy(env.observation_space, env.action_space, gain=-K0, std=0.6)
    cfg = NACConfig(
        learning_rate=10.0,
        batch_steps=60,
        discount=p.discount,
        angle_tolerance=np.pi / 180,
        num_envs=1,
        seed=seed,
    )
    errors = []

    def callback(learner, metrics):
        errors.append(np.linalg.norm(-pol.gain - K_star) / np.linalg.norm(K_star))
        return errors[-1] > 0.05

    NAC(pol, cfg).learn(env, total_steps=18_000, callback=callback, progress=False)
    assert errors[0] > 0.5 and min(errors) <= 0.05


def test_the_ridge_is_relative_so_rescaled_value_features_give_the_same_w():
    # (A / n + ridge D) with D the features' mean squares: multiplying phi by c scales v by 1 / c
    # and leaves w alone. An absolute ridge * I would damp the 1e-4-scaled features 1e8 times harder.
    env = gym.make(LQ)

    def fit(scale):
        pol = LinearGaussianPolicy(env.observation_space, env.action_space, gain=[[-0.3]], std=0.8)
        cfg = NACConfig(batch_steps=1000, num_envs=2, discount=0.95, ridge=1e-3, learning_rate=1e-12, seed=2)
        learner = NAC(pol, cfg, value_features=lambda x: scale * quadratic_features(x))
        learner.learn(LQ, total_steps=1000, progress=False)
        return learner

    one, small = fit(1.0), fit(1e-4)
    np.testing.assert_allclose(small.natural_gradient, one.natural_gradient, rtol=1e-6)
    np.testing.assert_allclose(small.value_weights * 1e-4, one.value_weights, rtol=1e-6)
