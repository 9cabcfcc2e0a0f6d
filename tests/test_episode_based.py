"""Episode-based learners: population rollouts, finite differences, Kohl & Stone, PGPE, xNES, SNES.

Known answers first: a one-step "bandit" whose return is an exact quadratic of a linear
deterministic policy's parameters (central differences are then exact, the optimum is known), and
a counting environment whose returns attribute to columns by hand.
"""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, SyncVectorEnv
from torch.nn.utils import parameters_to_vector

import mbpg  # noqa: F401
from mbpg.learners.base import NonFiniteUpdateError, set_flat_parameters
from mbpg.learners.finite_difference import (
    FiniteDifference,
    FiniteDifferenceConfig,
    KohlStone,
    KohlStoneConfig,
)
from mbpg.learners.nes import NES, NESConfig, SeparableNES, fitness_utilities
from mbpg.learners.pgpe import PGPE, PGPEConfig
from mbpg.learners.population import PopulationPolicy, column_returns
from mbpg.policies import (
    DeterministicMLPPolicy,
    LinearFeedbackPolicy,
    LinearGaussianPolicy,
    LinearThresholdPolicy,
    SoftmaxPolicy,
)
from mbpg.rollout import Sampler
from mbpg.zoo import RandomPolicy


class QuadraticBandit(gym.Env):
    """One step; observation the constant ``c``; reward ``-|u - target|^2`` (NaN if ``nan``)."""

    metadata = {"render_modes": []}

    def __init__(self, c=(1.0,), target=(1.0, -2.0, 0.5), nan=False):
        self.c = np.asarray(c, dtype=np.float64)
        self.target = np.asarray(target, dtype=np.float64)
        self.nan = nan
        self.observation_space = spaces.Box(-np.inf, np.inf, self.c.shape, np.float64)
        self.action_space = spaces.Box(-np.inf, np.inf, self.target.shape, np.float64)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self.c.copy(), {}

    def step(self, action):
        reward = np.nan if self.nan else -float(np.sum((np.asarray(action) - self.target) ** 2))
        return self.c.copy(), reward, True, False, {}


class LengthEnv(gym.Env):
    """Observation ``[1]``; the episode ends once its step count reaches the action ``a``; every step
    of the ``j``-th episode of this instance (from 1) pays ``j``. Return of episode ``j``: ``j ceil(a)``."""

    metadata = {"render_modes": []}

    def __init__(self):
        self.observation_space = spaces.Box(-np.inf, np.inf, (1,), np.float64)
        self.action_space = spaces.Box(-np.inf, np.inf, (1,), np.float64)
        self.episode = 0

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.episode += 1
        self.t = 0
        return np.ones(1), {}

    def step(self, action):
        self.t += 1
        return np.ones(1), float(self.episode), self.t >= float(action[0]), False, {}


for _id, _cls in (("test/QuadraticBandit-v0", QuadraticBandit), ("test/Length-v0", LengthEnv)):
    if _id not in gym.registry:
        gym.register(_id, entry_point=_cls)

BANDIT = "test/QuadraticBandit-v0"
OPTIMUM = -np.array([1.0, -2.0, 0.5])  # u = -K c = target with c = 1


def bandit_policy(**kw):
    env = gym.make(BANDIT, **kw)
    return LinearFeedbackPolicy(env.observation_space, env.action_space), env


# -- populations ------------------------------------------------------------------------------------


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP])
def test_each_episode_return_is_attributed_to_its_columns_parameter_vector(mode):
    env = SyncVectorEnv([LengthEnv for _ in range(3)], autoreset_mode=mode)
    policy = LinearFeedbackPolicy(env.single_observation_space, env.single_action_space)
    thetas = torch.tensor([[-1.0], [-3.0], [-2.0]], dtype=torch.float64)  # u = -K * 1: lengths 1, 3, 2
    batch = Sampler(env, num_envs=3, seed=0).sample(PopulationPolicy(policy, thetas), episodes=6)
    # Column i: episodes 1 and 2 of its env, of length L_i, paying 1 and 2 per step.
    np.testing.assert_array_equal(column_returns(batch, 2), [[1, 2], [3, 6], [2, 4]])
    np.testing.assert_allclose(column_returns(batch, 2, discount=0.5), [[1, 2], [1.75, 3.5], [1.5, 3]])
    with pytest.raises(ValueError, match="holds 2 complete episodes, expected 3"):
        column_returns(batch, 3)


@pytest.mark.parametrize(
    "make",
    [
        lambda e: LinearFeedbackPolicy(e.observation_space, e.action_space),
        lambda e: DeterministicMLPPolicy(e.observation_space, e.action_space, hidden_sizes=(8,)),
        lambda e: LinearGaussianPolicy(e.observation_space, e.action_space, learn_std=False),
    ],
)
def test_population_acts_like_each_parameter_vector_alone(make):
    env = gym.make("Pendulum-v1")
    policy = make(env)
    theta = parameters_to_vector(policy.parameters()).detach()
    thetas = theta + 0.3 * torch.randn(5, len(theta), generator=torch.Generator().manual_seed(0)).to(
        theta.dtype
    )
    obs = np.random.default_rng(0).normal(size=(5, 3)).astype(np.float32)
    actions = PopulationPolicy(policy, thetas).act(obs)
    for i in range(5):
        set_flat_parameters(policy, thetas[i])
        np.testing.assert_allclose(actions[i], policy.act(obs[i], deterministic=True), rtol=1e-5, atol=1e-6)


def test_linear_threshold_policy_and_a_softmax_population_on_discrete_actions():
    env = gym.make("CartPole-v1")
    threshold = LinearThresholdPolicy(env.observation_space, env.action_space, weight=[1.0, 0, 0, 0])
    assert threshold.act(np.array([0.5, 0, 0, 0])) == 1 and threshold.act(np.array([-0.5, 0, 0, 0])) == 0
    obs = np.array([[1.0, 0, 0, 0], [1.0, 0, 0, 0]])
    pop = PopulationPolicy(
        threshold, torch.tensor([[1.0, 0, 0, 0, -2.0], [1.0, 0, 0, 0, 0.0]], dtype=torch.float64)
    )
    np.testing.assert_array_equal(pop.act(obs), [0, 1])
    softmax = SoftmaxPolicy(env.observation_space, env.action_space)
    rows = torch.tensor([[1.0, 0, 0, 0, -1.0, 0, 0, 0], [-1.0, 0, 0, 0, 1.0, 0, 0, 0]], dtype=torch.float64)
    np.testing.assert_array_equal(PopulationPolicy(softmax, rows).act(obs), [0, 1])  # argmax of the logits
    with pytest.raises(TypeError, match="Discrete\\(2\\)"):
        LinearThresholdPolicy(gym.make("Pendulum-v1").observation_space, gym.make("Pendulum-v1").action_space)
    with pytest.raises(ValueError, match="parameters: expected shape"):
        PopulationPolicy(threshold, torch.zeros(3, 4))


# -- finite differences ----------------------------------------------------------------------------


def exact_gradient(policy, c, target):
    K = policy.K.detach().clone().requires_grad_(True)
    u = -(K @ torch.as_tensor(c, dtype=torch.float64))
    (-((u - torch.as_tensor(target, dtype=torch.float64)) ** 2).sum()).backward()
    return K.grad.reshape(-1)


@pytest.mark.parametrize("perturbation", ["sign", "gaussian"])
def test_central_regression_gradient_is_exact_on_a_quadratic(perturbation):
    c, target = (1.0, 0.5), (0.3, -0.7)
    policy, env = bandit_policy(c=c, target=target)
    policy.feedback_gain = [[0.2, -0.1], [0.4, 0.3]]
    cfg = FiniteDifferenceConfig(epsilon=0.1, num_perturbations=12, perturbation=perturbation, seed=1)
    learner = FiniteDifference(policy, cfg)
    g = learner.gradient(learner.fitness(learner.collect(Sampler(env, num_envs=cfg.num_envs, seed=0))))
    np.testing.assert_allclose(g, exact_gradient(policy, c, target), atol=1e-6)


def test_one_sided_gradient_is_first_order_accurate():
    c, target = (1.0, 0.5), (0.3, -0.7)
    policy, env = bandit_policy(c=c, target=target)
    exact = exact_gradient(policy, c, target)
    errors = []
    for eps in (1e-2, 1e-3):
        cfg = FiniteDifferenceConfig(epsilon=eps, num_perturbations=12, variant="one-sided", seed=1)
        learner = FiniteDifference(policy, cfg)
        g = learner.gradient(learner.fitness(learner.collect(Sampler(env, num_envs=cfg.num_envs, seed=0))))
        errors.append(float((g - exact).norm()))
    assert errors[0] < 0.05 and errors[1] < errors[0] / 5  # bias O(eps)


def test_finite_difference_step_and_convergence():
    policy, env = bandit_policy()
    learner = FiniteDifference(
        policy, FiniteDifferenceConfig(learning_rate=0.25, epsilon=0.1, num_perturbations=6)
    )
    learner.learn(env, total_steps=30 * learner.config.num_envs, progress=False)
    np.testing.assert_allclose(
        policy.feedback_gain.ravel(), OPTIMUM, atol=1e-6
    )  # exact gradient: g = -2(K - K*)


def test_kohl_stone_adjustment_by_hand():
    policy, _ = bandit_policy(target=(0.0, 0.0))  # D = 2
    learner = KohlStone(policy, KohlStoneConfig(num_policies=4, step_size=0.5))
    learner._signs = torch.tensor([[1.0, 0], [-1, 1], [0, -1], [1, 1]])
    # dim 0: avg+ = (4+3)/2, avg- = 1, avg0 = 2 -> 2.5; dim 1: avg0 = 4 beats avg+ = 2 and avg- = 2 -> 0.
    np.testing.assert_allclose(learner.adjustment(np.array([4.0, 1, 2, 3])), [2.5, 0.0])
    learner._signs = torch.tensor([[1.0, 1], [0, 1], [0, 1], [1, 1]])  # nobody drew -eps in either dim
    np.testing.assert_allclose(learner.adjustment(np.array([4.0, 1, 2, 3])), [0.0, 0.0])


def test_kohl_stone_steps_of_fixed_length_towards_the_optimum():
    policy, env = bandit_policy()
    learner = KohlStone(policy, KohlStoneConfig(step_size=0.1, epsilon=0.05, num_policies=15))
    learner.learn(env, total_steps=15, progress=False)
    assert np.linalg.norm(policy.feedback_gain) == pytest.approx(0.1)  # |eta A / |A|| = eta, from K = 0
    learner.learn(env, total_steps=40 * 15, progress=False)
    assert np.linalg.norm(policy.feedback_gain.ravel() - OPTIMUM) < 0.3  # from 2.29 at K = 0
    scaled = KohlStone(
        bandit_policy()[0],
        KohlStoneConfig(step_size=1.0, epsilon=(0.1, 0.2, 0.3), scale_step_by_epsilon=True),
    )
    scaled.learn(env, total_steps=15, progress=False)
    A = params(scaled).numpy() / np.array([0.1, 0.2, 0.3])
    assert np.linalg.norm(A) == pytest.approx(1.0)  # eta eps_n A_n / |A| with eta = 1


# -- PGPE and NES ------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    "cfg",
    [
        PGPEConfig(learning_rate=0.5, learning_rate_std=0.1, num_samples=8, reward_normalization="max"),
        PGPEConfig(learning_rate=0.1, learning_rate_std=0.02, num_samples=8),
        PGPEConfig(
            learning_rate=0.1, learning_rate_std=0.02, num_samples=16, symmetric=False, baseline="optimal"
        ),
    ],
    ids=["symmetric-max", "symmetric", "plain-optimal-baseline"],
)
def test_pgpe_mean_converges_to_the_optimum(cfg):
    policy, env = bandit_policy()
    learner = PGPE(policy, cfg)
    learner.learn(env, total_steps=60 * cfg.num_envs, progress=False)
    np.testing.assert_allclose(learner.mean, OPTIMUM, atol=0.1)
    np.testing.assert_array_equal(parameters_to_vector(learner.policy.parameters()).detach(), learner.mean)
    assert float(learner.std.max()) < 1.0  # exploration shrinks near the optimum


@pytest.mark.parametrize(
    "symmetric, baseline", [(True, "moving_average"), (False, "none"), (False, "optimal"), (True, "optimal")]
)
def test_pgpe_steps_are_sigma_squared_times_the_exact_gradient(symmetric, baseline):
    # J(theta) = -|theta - theta*|^2 under N(mu, sigma^2): E J = -|mu - theta*|^2 - sum sigma^2, so
    # grad_mu = -2 (mu - theta*), grad_sigma = -2 sigma; the paper's steps are sigma^2 times these.
    policy, _ = bandit_policy()
    cfg = PGPEConfig(initial_std=0.5, num_samples=40_000, symmetric=symmetric, baseline=baseline)
    learner = PGPE(policy, cfg)
    theta = learner.sample_candidates().numpy()
    J = -((theta - OPTIMUM) ** 2).sum(axis=1)
    d_mu, d_sigma = learner.steps(J)
    tol = 0.15 if baseline == "none" else 0.05  # 1.5x the worst of 10 seeds; no baseline, more variance
    np.testing.assert_allclose(d_mu, 0.25 * -2 * (0 - OPTIMUM), atol=tol)
    np.testing.assert_allclose(d_sigma, 0.25 * -2 * 0.5 * np.ones(3), atol=tol)


@pytest.mark.parametrize("cls", [NES, SeparableNES])
@pytest.mark.parametrize("shaping", [True, False])
def test_nes_mean_converges_to_the_optimum(cls, shaping):
    policy, env = bandit_policy()
    lr = {} if shaping else {"learning_rate": 0.2, "learning_rate_std": 0.05}
    learner = cls(policy, NESConfig(population_size=10, fitness_shaping=shaping, **lr))
    learner.learn(env, total_steps=60 * 10, progress=False)
    np.testing.assert_allclose(learner.mean, OPTIMUM, atol=0.05)
    assert float(torch.linalg.eigvalsh(learner.covariance).max()) < 0.5  # from 1


def test_fitness_utilities_by_hand():
    # lam = 4: log(3) - log(k) for k = 1, 2 (0 beyond), normalised, minus 1/4; ranks follow fitness.
    w = np.array([np.log(3), np.log(1.5), 0, 0])
    expected = w / w.sum() - 0.25
    np.testing.assert_allclose(fitness_utilities(np.array([1.0, 5.0, -2.0, 3.0])), expected[[2, 0, 3, 1]])
    np.testing.assert_allclose(fitness_utilities(np.array([1.0, 3.0]), shaping=False), [-0.5, 0.5])


def test_xnes_mean_step_is_the_natural_gradient_with_the_closed_form_fisher():
    policy, env = bandit_policy()
    learner = NES(policy, NESConfig(population_size=10, learning_rate=0.7))
    learner.learn(env, total_steps=30, progress=False)  # three steps: B is no longer the identity
    sampler = Sampler(env, num_envs=10, seed=5)
    mu, Sigma = learner.mean, learner.covariance.clone()
    batch = learner.collect(sampler)
    z = learner._candidates
    learner.update(batch)
    u = fitness_utilities(learner.fitness(batch))
    grad = (u[:, None] * torch.linalg.solve(Sigma, (z - mu).T).T).sum(0)  # sum_k u_k Sigma^-1 (z_k - mu)
    natural = torch.linalg.solve(torch.linalg.inv(Sigma), grad)  # F_mu^-1 grad with F_mu = Sigma^-1
    np.testing.assert_allclose(learner.mean - mu, 0.7 * natural, atol=1e-10)


# -- configs, refusals, faults, determinism, checkpoints ---------------------------------------------


@pytest.mark.parametrize(
    "cls, field, value",
    [
        (FiniteDifferenceConfig, "learning_rate", 0.0),
        (FiniteDifferenceConfig, "epsilon", -1.0),
        (FiniteDifferenceConfig, "num_perturbations", 0),
        (FiniteDifferenceConfig, "variant", "forward"),
        (FiniteDifferenceConfig, "perturbation", "uniform"),
        (FiniteDifferenceConfig, "discount", 1.5),
        (KohlStoneConfig, "step_size", 0.0),
        (KohlStoneConfig, "epsilon", (0.1, -0.1)),
        (KohlStoneConfig, "num_policies", 1.5),
        (PGPEConfig, "learning_rate_std", 0.0),
        (PGPEConfig, "baseline", "median"),
        (PGPEConfig, "reward_normalization", "rank"),
        (PGPEConfig, "baseline_decay", 2.0),
        (PGPEConfig, "min_std", 2.0),
        (NESConfig, "population_size", 1),
        (NESConfig, "learning_rate_std", -0.1),
        (NESConfig, "episodes_per_candidate", 0),
    ],
)
def test_nonsensical_config_raises_naming_the_field(cls, field, value):
    with pytest.raises(ValueError, match=field):
        cls(**{field: value})


def test_max_normalisation_needs_symmetric_sampling():
    with pytest.raises(ValueError, match="reward_normalization.*symmetric=True"):
        PGPEConfig(symmetric=False, reward_normalization="max")


LEARNERS = [
    (FiniteDifference, FiniteDifferenceConfig(num_perturbations=4)),
    (KohlStone, KohlStoneConfig(num_policies=6)),
    (PGPE, PGPEConfig(num_samples=4)),
    (NES, NESConfig()),
    (SeparableNES, NESConfig()),
]
IDS = [c.__name__ for c, _ in LEARNERS]


@pytest.mark.parametrize("cls, cfg", LEARNERS, ids=IDS)
def test_policies_that_do_not_fit_are_refused_at_construction(cls, cfg):
    env = gym.make("Pendulum-v1")
    with pytest.raises(TypeError, match="learn_std=False"):
        cls(LinearGaussianPolicy(env.observation_space, env.action_space), cfg)
    with pytest.raises(TypeError, match="DeterministicPolicy"):
        cls(RandomPolicy(env.observation_space, env.action_space, seed=0), cfg)


def test_full_covariance_nes_refuses_a_large_network_naming_separable_nes():
    env = gym.make("Pendulum-v1")
    with pytest.raises(ValueError, match="SeparableNES"):
        NES(DeterministicMLPPolicy(env.observation_space, env.action_space))  # about 67,000 parameters


def test_kohl_stone_epsilon_must_match_the_parameters():
    with pytest.raises(ValueError, match="epsilon: expected one value or 3"):
        KohlStone(bandit_policy()[0], KohlStoneConfig(epsilon=(0.1, 0.2)))


@pytest.mark.parametrize("cls, cfg", LEARNERS, ids=IDS)
@pytest.mark.filterwarnings("ignore:.*reward is a NaN")
def test_non_finite_returns_are_refused_with_parameters_unchanged(cls, cfg):
    policy, env = bandit_policy(nan=True)
    policy.feedback_gain = [[0.1], [0.2], [0.3]]
    learner = cls(policy, cfg)
    before = parameters_to_vector(policy.parameters()).detach().clone()
    with pytest.raises(NonFiniteUpdateError, match="iteration 0"):
        learner.learn(env, total_steps=1, progress=False)
    assert torch.equal(parameters_to_vector(policy.parameters()).detach(), before)


def train(cls, cfg, iterations, learner=None):
    policy, env = bandit_policy()
    learner = learner or cls(policy, cfg)
    for _ in range(iterations):
        learner.learn(env, total_steps=1, progress=False)
    return learner


def params(learner):
    return parameters_to_vector(learner.policy.parameters()).detach()


@pytest.mark.parametrize("cls, cfg", LEARNERS, ids=IDS)
def test_same_seed_same_parameters_other_seed_other_parameters(cls, cfg):
    a, b = train(cls, cfg, 3), train(cls, cfg, 3)
    c = train(cls, dataclasses.replace(cfg, seed=1), 3)
    assert torch.equal(params(a), params(b))
    assert not torch.equal(params(a), params(c))


@pytest.mark.parametrize("cls, cfg", LEARNERS, ids=IDS)
def test_save_and_load_continue_identically(cls, cfg, tmp_path):
    learner = train(cls, cfg, 3)
    learner.save(tmp_path / "ckpt.pt")
    train(cls, cfg, 2, learner)
    resumed = cls(bandit_policy()[0], cfg)
    resumed.load(tmp_path / "ckpt.pt")
    train(cls, cfg, 2, resumed)
    assert torch.equal(params(resumed), params(learner))
    assert resumed.iteration == learner.iteration == 5


# -- learning on CartPole (slow, over seeds) ----------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize(
    "cls, cfg",
    [
        (
            FiniteDifference,
            FiniteDifferenceConfig(learning_rate=0.5, epsilon=0.1, num_perturbations=5, normalize_step=True),
        ),
        (KohlStone, KohlStoneConfig(step_size=0.5, epsilon=0.1)),
        (PGPE, PGPEConfig(learning_rate=1.0, num_samples=5, reward_normalization="max")),
        (NES, NESConfig()),
        (SeparableNES, NESConfig()),
    ],
    ids=IDS,
)
def test_solves_cartpole_with_a_linear_threshold_policy_on_three_seeds(cls, cfg):
    from mbpg.rollout import evaluate

    for seed in range(3):
        env = gym.make("CartPole-v1")
        learner = cls(
            LinearThresholdPolicy(env.observation_space, env.action_space),
            dataclasses.replace(cfg, seed=seed),
        )
        solved = []

        def check(learner, metrics, seed=seed, solved=solved):
            if (
                evaluate(
                    learner.policy, "CartPole-v1", episodes=20, seed=10_000 * seed + metrics.iteration
                ).mean
                >= 475
            ):
                solved.append(metrics.episodes)
                return False
            return metrics.episodes < 3000

        learner.learn("CartPole-v1", total_steps=10**8, callback=check, progress=False)
        assert solved, f"{cls.__name__} seed {seed}: not solved within 3000 episodes"
