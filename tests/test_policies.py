"""Policies: one contract test over every class, known answers for the maths, and the errors."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.stats import norm
from torch.distributions import Independent, Normal, TransformedDistribution
from torch.distributions.transforms import AffineTransform, TanhTransform

from mbpg import DeterministicPolicy, Policy, StochasticPolicy
from mbpg.policies import (
    CategoricalMLPPolicy,
    DeterministicMLPPolicy,
    GaussianMLPPolicy,
    LinearFeedbackPolicy,
    LinearGaussianPolicy,
    SoftmaxPolicy,
    TanhGaussianPolicy,
)

F64 = torch.float64
BOX_OBS = spaces.Box(-5.0, 5.0, shape=(3,), dtype=np.float64)
UNBOUNDED_ACT = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float64)
BOUNDED_ACT = spaces.Box(np.float32([-2.0, 0.0]), np.float32([1.0, 0.5]), dtype=np.float32)
DISCRETE_OBS = spaces.Discrete(4)
DISCRETE_ACT = spaces.Discrete(3, start=1)  # start != 0: act() must add it back

# (id, factory, bounded): bounded policies must keep act() inside the action space.
CASES = [
    ("linear-gaussian", lambda: LinearGaussianPolicy(BOX_OBS, UNBOUNDED_ACT, std=0.5), False),
    (
        "linear-gaussian-tabular-bias",
        lambda: LinearGaussianPolicy(DISCRETE_OBS, UNBOUNDED_ACT, bias=True, std=[0.3, 2.0]),
        False,
    ),
    ("softmax", lambda: SoftmaxPolicy(BOX_OBS, DISCRETE_ACT, bias=True), True),
    ("softmax-tabular", lambda: SoftmaxPolicy(DISCRETE_OBS, DISCRETE_ACT), True),
    (
        "softmax-features",
        lambda: SoftmaxPolicy(BOX_OBS, DISCRETE_ACT, features=lambda x: torch.cat([x, x**2], dim=-1)),
        True,
    ),
    (
        "softmax-learned-features",
        lambda: SoftmaxPolicy(BOX_OBS, DISCRETE_ACT, features=torch.nn.Linear(3, 5, dtype=F64)),
        True,
    ),
    ("gaussian-mlp", lambda: GaussianMLPPolicy(BOX_OBS, UNBOUNDED_ACT), False),
    (
        "gaussian-mlp-tabular",
        lambda: GaussianMLPPolicy(DISCRETE_OBS, BOUNDED_ACT, hidden_sizes=(8,)),
        False,
    ),
    ("categorical-mlp", lambda: CategoricalMLPPolicy(BOX_OBS, DISCRETE_ACT), True),
    ("tanh-gaussian", lambda: TanhGaussianPolicy(BOX_OBS, BOUNDED_ACT, std=2.0), True),
    (
        "tanh-gaussian-state-std",
        lambda: TanhGaussianPolicy(DISCRETE_OBS, BOUNDED_ACT, state_dependent_std=True, dtype=F64),
        True,
    ),
    ("deterministic-mlp", lambda: DeterministicMLPPolicy(BOX_OBS, BOUNDED_ACT), True),
    (
        "deterministic-mlp-unbounded",
        lambda: DeterministicMLPPolicy(BOX_OBS, UNBOUNDED_ACT, hidden_sizes=(16,)),
        False,
    ),
    (
        "linear-feedback",
        lambda: LinearFeedbackPolicy(BOX_OBS, UNBOUNDED_ACT, feedback_gain=np.arange(6.0).reshape(2, 3)),
        False,
    ),
    (
        "linear-feedback-clipped",
        lambda: LinearFeedbackPolicy(
            BOX_OBS, BOUNDED_ACT, feedback_gain=np.arange(6.0).reshape(2, 3), clip=True
        ),
        True,
    ),
]


def _obs_batch(space: spaces.Space, n: int, seed: int = 0) -> np.ndarray:
    space.seed(seed)
    return np.stack([space.sample() for _ in range(n)])


def _check_one_action(space: spaces.Space, a: np.ndarray) -> None:
    if isinstance(space, spaces.Discrete):
        assert np.ndim(a) == 0 and np.issubdtype(np.asarray(a).dtype, np.integer)
    else:
        assert a.shape == space.shape and a.dtype == space.dtype


@pytest.mark.parametrize(("make", "bounded"), [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_policy_contract(make, bounded):
    torch.manual_seed(0)  # the MLP initialisation draws from the global generator
    policy = make()
    assert isinstance(policy, Policy) and isinstance(policy, torch.nn.Module)
    obs_space, act_space = policy.observation_space, policy.action_space
    batch = _obs_batch(obs_space, 5)
    policy.reset()

    # One in, one out; a batch in, a batch out.
    single = policy.act(batch[0])
    _check_one_action(act_space, single)
    actions = policy.act(batch)
    assert actions.shape == (5, *act_space.shape) and actions.dtype == (
        np.int64 if isinstance(act_space, spaces.Discrete) else act_space.dtype
    )

    # B copies of one observation act like the one observation.
    copies = np.stack([batch[1]] * 4)
    one = policy.act(batch[1], deterministic=True)
    np.testing.assert_allclose(policy.act(copies, deterministic=True), np.stack([one] * 4), 1e-6)

    if bounded:
        many = policy.act(_obs_batch(obs_space, 200, seed=1))
        assert all(act_space.contains(a) for a in many)

    params = list(policy.parameters())
    assert params and all(isinstance(p, torch.nn.Parameter) for p in params)
    x = torch.as_tensor(batch)
    if isinstance(policy, StochasticPolicy):
        g1, g2 = torch.Generator().manual_seed(7), torch.Generator().manual_seed(7)
        np.testing.assert_array_equal(policy.act(batch, generator=g1), policy.act(batch, generator=g2))
        assert not np.array_equal(policy.act(batch, generator=g1), policy.act(batch, generator=g1))
        sampled = policy.sample(x, generator=torch.Generator().manual_seed(3)).detach()
        log_prob = policy.log_prob(x, sampled)
        assert log_prob.shape == (5,) and torch.isfinite(log_prob).all()
        assert policy.entropy(x).shape == (5,)
        log_prob.sum().backward()
    else:
        assert isinstance(policy, DeterministicPolicy)
        np.testing.assert_array_equal(policy.act(batch), policy.act(batch, deterministic=False))
        out = policy(x)
        assert out.shape == (5, policy.act_dim)
        out.sum().backward()
    grads = [p.grad for p in params]
    assert all(g is not None and torch.isfinite(g).all() for g in grads)
    assert any(bool(g.abs().sum() > 0) for g in grads)


@pytest.mark.parametrize(
    "make",
    [
        lambda: SoftmaxPolicy(DISCRETE_OBS, DISCRETE_ACT),
        lambda: CategoricalMLPPolicy(DISCRETE_OBS, DISCRETE_ACT),
        lambda: LinearGaussianPolicy(DISCRETE_OBS, UNBOUNDED_ACT),
    ],
    ids=["softmax", "categorical-mlp", "linear-gaussian"],
)
def test_discrete_observations_as_indices_or_one_hot(make):
    torch.manual_seed(0)
    policy = make()
    with torch.no_grad():
        for p in policy.parameters():
            p.normal_()  # away from the zero / near-zero start, where every state looks alike
    idx = torch.tensor([0, 3, 1])
    one_hot = torch.nn.functional.one_hot(idx, 4).to(torch.float32)
    torch.testing.assert_close(policy.mode(idx), policy.mode(one_hot))
    torch.testing.assert_close(policy.entropy(idx), policy.entropy(one_hot))


def test_default_dtypes():
    assert LinearGaussianPolicy(BOX_OBS, UNBOUNDED_ACT).linear.weight.dtype == F64
    assert SoftmaxPolicy(BOX_OBS, DISCRETE_ACT).linear.weight.dtype == F64
    assert LinearFeedbackPolicy(BOX_OBS, UNBOUNDED_ACT).K.dtype == F64
    assert GaussianMLPPolicy(BOX_OBS, UNBOUNDED_ACT).log_std.dtype == torch.float32
    policy = LinearGaussianPolicy(BOX_OBS, UNBOUNDED_ACT, dtype="float32")
    assert policy.mode(np.zeros(3)).dtype == torch.float32


# ---------------------------------------------------------------- known answers: linear Gaussian


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), bias=st.booleans())
def test_linear_gaussian_log_prob_and_score(seed, bias):
    rng = np.random.default_rng(seed)
    W = rng.normal(size=(2, 3))
    sigma = rng.uniform(0.2, 2.0, size=2)
    policy = LinearGaussianPolicy(BOX_OBS, UNBOUNDED_ACT, gain=W, std=sigma, bias=bias)
    np.testing.assert_array_equal(policy.gain, W)
    np.testing.assert_allclose(policy.std, sigma)
    x, a = rng.normal(size=3), rng.normal(size=2)

    log_prob = policy.log_prob(torch.as_tensor(x[None]), torch.as_tensor(a[None]))
    mean = W @ x
    expected = np.sum(-0.5 * ((a - mean) / sigma) ** 2 - np.log(sigma) - 0.5 * np.log(2 * np.pi))
    np.testing.assert_allclose(log_prob.item(), expected, rtol=1e-12)

    (score,) = torch.autograd.grad(log_prob.sum(), policy.linear.weight)
    np.testing.assert_allclose(score.numpy(), np.outer((a - mean) / sigma**2, x), rtol=1e-10)


def test_linear_gaussian_fixed_std_is_not_a_parameter():
    policy = LinearGaussianPolicy(BOX_OBS, UNBOUNDED_ACT, std=0.1, learn_std=False)
    assert [name for name, _ in policy.named_parameters()] == ["linear.weight"]
    vector = torch.nn.utils.parameters_to_vector(policy.parameters())
    assert vector.shape == (6,)
    np.testing.assert_allclose(policy.std, [0.1, 0.1])


def test_linear_gaussian_lqr_gain_and_mean():
    K = np.array([[1.0, 2.0, 3.0], [0.5, -1.0, 0.0]])
    policy = LinearGaussianPolicy(BOX_OBS, UNBOUNDED_ACT)
    np.testing.assert_array_equal(policy.gain, np.zeros((2, 3)))
    policy.gain = -K
    x = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(policy.act(x, deterministic=True), -K @ x)
    with pytest.raises(ValueError, match=r"gain: expected shape \(2, 3\), got shape \(3, 2\)"):
        policy.gain = K.T


# ---------------------------------------------------------------- known answers: softmax


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_softmax_probabilities_and_score(seed):
    rng = np.random.default_rng(seed)
    policy = SoftmaxPolicy(BOX_OBS, DISCRETE_ACT)
    theta = rng.normal(size=(3, 3))
    policy.theta = theta
    x = rng.uniform(-1, 1, size=3)
    a = int(rng.integers(3))
    logits = theta @ x
    pi = np.exp(logits - logits.max()) / np.exp(logits - logits.max()).sum()
    probs = policy.distribution(torch.as_tensor(x)).probs[0].detach().numpy()
    np.testing.assert_allclose(probs, pi)

    log_prob = policy.log_prob(torch.as_tensor(x[None]), torch.tensor([a]))
    (score,) = torch.autograd.grad(log_prob.sum(), policy.linear.weight)
    # grad_theta log pi(a|s) = (onehot(a) - pi(.|s)) phi(s)^T in the [n_actions, F] layout.
    np.testing.assert_allclose(score.numpy(), np.outer(np.eye(3)[a] - pi, x), atol=1e-12)


def test_softmax_tabular_and_uniform_start():
    policy = SoftmaxPolicy(DISCRETE_OBS, DISCRETE_ACT)
    probs = policy.distribution(np.arange(4)).probs.detach().numpy()
    np.testing.assert_allclose(probs, np.full((4, 3), 1 / 3))
    theta = np.zeros((3, 4))
    theta[2, 1] = 5.0  # prefer action index 2 (action 3 with start=1) in state 1 only
    policy.theta = theta
    assert policy.act(1, deterministic=True) == 3
    assert policy.act(0, deterministic=True) == 1  # ties: the lowest index


def test_softmax_features_size_and_score():
    rng = np.random.default_rng(0)
    policy = SoftmaxPolicy(
        BOX_OBS, DISCRETE_ACT, features=lambda x: torch.cat([torch.ones_like(x[:, :1]), x], -1)
    )
    assert policy.num_features == 4 and policy.theta.shape == (3, 4)
    learned = SoftmaxPolicy(BOX_OBS, DISCRETE_ACT, features=torch.nn.Linear(3, 5, dtype=F64))
    assert learned.num_features == 5
    assert [n for n, _ in learned.named_parameters()] == [
        "feature_fn.weight",
        "feature_fn.bias",
        "linear.weight",
    ]
    policy.theta = rng.normal(size=(3, 4))
    x = rng.normal(size=3)
    phi = np.concatenate([[1.0], x])
    log_prob = policy.log_prob(torch.as_tensor(x), torch.tensor([0]))
    (score,) = torch.autograd.grad(log_prob.sum(), policy.linear.weight)
    pi = policy.distribution(torch.as_tensor(x)).probs[0].detach().numpy()
    np.testing.assert_allclose(score.numpy(), np.outer(np.eye(3)[0] - pi, phi), atol=1e-12)


# ---------------------------------------------------------------- known answers: tanh Gaussian


def _tanh_policy_1d(low: float, high: float, std: float) -> TanhGaussianPolicy:
    space = spaces.Box(np.array([low]), np.array([high]), dtype=np.float64)
    policy = TanhGaussianPolicy(BOX_OBS, space, hidden_sizes=(8,), std=std, dtype=F64)
    with torch.no_grad():
        policy.net[-1].bias.fill_(0.7)  # a mean off the centre, so the test is not symmetric
    return policy


@settings(max_examples=20, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    low=st.floats(-3.0, 0.5),
    width=st.floats(0.1, 4.0),
    std=st.floats(0.1, 3.0),
)
def test_tanh_log_prob_matches_transformed_distribution(seed, low, width, std):
    space = spaces.Box(np.array([low, -1.0]), np.array([low + width, 2.0]), dtype=np.float64)
    torch.manual_seed(seed % 1000)
    policy = TanhGaussianPolicy(BOX_OBS, space, std=std, dtype=F64)
    x = torch.as_tensor(_obs_batch(BOX_OBS, 6, seed=seed % 1000))
    actions = policy.sample(x, generator=torch.Generator().manual_seed(seed))
    assert all(space.contains(a) for a in actions.detach().numpy())

    mean = policy.net(x)
    centre = torch.tensor([low + width / 2, 0.5], dtype=F64)
    radius = torch.tensor([width / 2, 1.5], dtype=F64)
    reference = TransformedDistribution(
        Independent(Normal(mean, torch.full_like(mean, std)), 1),
        [TanhTransform(), AffineTransform(centre, radius, event_dim=1)],
    )
    # Stay clear of the bounds, where the reference's unclamped atanh is infinite.
    inner = centre + radius * torch.tanh(torch.clamp(torch.atanh((actions - centre) / radius), -6, 6))
    torch.testing.assert_close(policy.log_prob(x, inner), reference.log_prob(inner))


@pytest.mark.parametrize(("low", "high", "std"), [(-1.0, 1.0, 1.0), (-2.0, 0.5, 0.3), (0.0, 4.0, 2.0)])
def test_tanh_density_integrates_to_one_and_entropy(low, high, std):
    policy = _tanh_policy_1d(low, high, std)
    x = torch.zeros(1, 3, dtype=F64)
    dist = policy.distribution(x)

    def density(a: float) -> float:
        return math.exp(dist.log_prob(torch.tensor([[a]], dtype=F64)).item())

    def neg_p_log_p(a: float) -> float:
        log_p = dist.log_prob(torch.tensor([[a]], dtype=F64)).item()
        return -math.exp(log_p) * log_p

    total, _ = quad(density, low, high, limit=200)
    assert total == pytest.approx(1.0, abs=1e-6)
    entropy, _ = quad(neg_p_log_p, low, high, limit=200)
    assert dist.entropy().item() == pytest.approx(entropy, abs=1e-3)
    # E[a] over the pre-squash u, where the integrand is smooth (the density of a piles up at
    # the bounds when std is large).
    c, r, mu = (high + low) / 2, (high - low) / 2, 0.7
    mean, _ = quad(lambda u: (c + r * math.tanh(u)) * norm.pdf(u, mu, std), -np.inf, np.inf)
    assert dist.mean.item() == pytest.approx(mean, abs=1e-4)


def test_tanh_log_prob_finite_at_bounds_and_sample_log_prob_consistent():
    policy = TanhGaussianPolicy(BOX_OBS, BOUNDED_ACT)
    x = torch.zeros(2, 3)
    bounds = torch.tensor([[-2.0, 0.0], [1.0, 0.5]])
    assert torch.isfinite(policy.log_prob(x, bounds)).all()
    xs = torch.as_tensor(_obs_batch(BOX_OBS, 8), dtype=torch.float32)
    actions, log_prob = policy.sample_and_log_prob(xs, generator=torch.Generator().manual_seed(0))
    torch.testing.assert_close(policy.log_prob(xs, actions), log_prob, rtol=1e-4, atol=1e-4)
    torch.testing.assert_close(policy.mode(x), torch.tensor([[-0.5, 0.25]] * 2), atol=1e-2, rtol=0)


def test_tanh_state_dependent_std_starts_at_std():
    policy = TanhGaussianPolicy(BOX_OBS, BOUNDED_ACT, state_dependent_std=True, std=0.5)
    dist = policy.distribution(torch.as_tensor(_obs_batch(BOX_OBS, 4)))
    torch.testing.assert_close(dist.base.scale, torch.full((4, 2), 0.5), atol=0.05, rtol=0)
    with pytest.raises(ValueError, match="std: expected values in"):
        TanhGaussianPolicy(BOX_OBS, BOUNDED_ACT, state_dependent_std=True, std=100.0)


# ---------------------------------------------------------------- known answers: deterministic


def test_linear_feedback_known_answer_and_gradient():
    K = np.array([[1.0, 2.0, 0.0], [0.0, -1.0, 3.0]])
    x_ref = np.array([0.5, 0.0, -1.0])
    policy = LinearFeedbackPolicy(BOX_OBS, UNBOUNDED_ACT, feedback_gain=K, x_ref=x_ref)
    x = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(policy.act(x), -(x - x_ref) @ K.T, rtol=1e-15)
    np.testing.assert_array_equal(policy.feedback_gain, K)
    # d u_0 / d K = -(x - x_ref) e_0^T.
    (grad,) = torch.autograd.grad(policy(torch.as_tensor(x[:1]))[0, 0], policy.K)
    expected = np.zeros((2, 3))
    expected[0] = -(x[0] - x_ref)
    np.testing.assert_allclose(grad.numpy(), expected)

    clipped = LinearFeedbackPolicy(BOX_OBS, BOUNDED_ACT, feedback_gain=K, x_ref=x_ref, clip=True)
    np.testing.assert_allclose(
        clipped.act(x), np.clip(-(x - x_ref) @ K.T, BOUNDED_ACT.low, BOUNDED_ACT.high), rtol=1e-6
    )


def test_deterministic_mlp_bounded_and_unbounded_dimensions():
    half = spaces.Box(np.array([-1.0, -np.inf]), np.array([3.0, np.inf]), dtype=np.float64)
    torch.manual_seed(0)
    policy = DeterministicMLPPolicy(BOX_OBS, half, hidden_sizes=(4,), dtype=F64)
    with torch.no_grad():
        policy.net[-1].weight.zero_()
        policy.net[-1].bias.copy_(torch.tensor([50.0, 50.0], dtype=F64))
    a = policy.act(np.zeros(3))
    np.testing.assert_allclose(a, [3.0, 50.0])  # tanh-scaled saturates at high; linear passes


# ---------------------------------------------------------------- errors


@pytest.mark.parametrize(
    ("cls", "space", "suggestion"),
    [
        (LinearGaussianPolicy, DISCRETE_ACT, "SoftmaxPolicy"),
        (GaussianMLPPolicy, DISCRETE_ACT, "CategoricalMLPPolicy"),
        (TanhGaussianPolicy, DISCRETE_ACT, "CategoricalMLPPolicy"),
        (DeterministicMLPPolicy, DISCRETE_ACT, "CategoricalMLPPolicy"),
        (LinearFeedbackPolicy, DISCRETE_ACT, "SoftmaxPolicy"),
        (SoftmaxPolicy, UNBOUNDED_ACT, "LinearGaussianPolicy"),
        (CategoricalMLPPolicy, UNBOUNDED_ACT, "GaussianMLPPolicy"),
    ],
)
def test_wrong_action_space_names_the_fitting_policy(cls, space, suggestion):
    expected = "Box action space" if isinstance(space, spaces.Discrete) else "Discrete action space"
    with pytest.raises(TypeError, match=expected) as info:
        cls(BOX_OBS, space)
    assert suggestion in str(info.value)


def test_construction_errors_name_the_argument():
    with pytest.raises(ValueError, match=r"TanhGaussianPolicy needs finite action bounds.*Box"):
        TanhGaussianPolicy(BOX_OBS, UNBOUNDED_ACT)
    with pytest.raises(ValueError, match=r"hidden_sizes: expected .*positive integers.*\(64, 0\)"):
        GaussianMLPPolicy(BOX_OBS, UNBOUNDED_ACT, hidden_sizes=(64, 0))
    with pytest.raises(ValueError, match="hidden_sizes"):
        CategoricalMLPPolicy(BOX_OBS, DISCRETE_ACT, hidden_sizes=64)
    with pytest.raises(ValueError, match=r"std: expected positive finite values, got -1.0"):
        LinearGaussianPolicy(BOX_OBS, UNBOUNDED_ACT, std=-1.0)
    with pytest.raises(ValueError, match=r"std: expected positive finite values"):
        GaussianMLPPolicy(BOX_OBS, UNBOUNDED_ACT, std=[1.0, 0.0])
    with pytest.raises(ValueError, match=r"std: .*shape \(2,\), got shape \(3,\)"):
        LinearGaussianPolicy(BOX_OBS, UNBOUNDED_ACT, std=[1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="activation: expected one of"):
        GaussianMLPPolicy(BOX_OBS, UNBOUNDED_ACT, activation="sigmoidish")
    with pytest.raises(ValueError, match="dtype: expected torch.float32 or torch.float64"):
        LinearGaussianPolicy(BOX_OBS, UNBOUNDED_ACT, dtype=torch.int64)
    with pytest.raises(ValueError, match=r"feedback_gain: expected shape \(2, 3\)"):
        LinearFeedbackPolicy(BOX_OBS, UNBOUNDED_ACT, feedback_gain=np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"x_ref: expected shape \(3,\)"):
        LinearFeedbackPolicy(BOX_OBS, UNBOUNDED_ACT, x_ref=np.zeros(2))
    with pytest.raises(TypeError, match="Box observation space"):
        LinearFeedbackPolicy(DISCRETE_OBS, UNBOUNDED_ACT)
    with pytest.raises(ValueError, match=r"features: expected a tensor \[B, F\]"):
        SoftmaxPolicy(BOX_OBS, DISCRETE_ACT, features=lambda x: x[0])
    with pytest.raises(TypeError, match="unexpected keyword argument 'sdt'"):
        GaussianMLPPolicy(BOX_OBS, UNBOUNDED_ACT, sdt=1.0)


@pytest.mark.parametrize("make", [c[1] for c in CASES[::3]], ids=[c[0] for c in CASES[::3]])
def test_bad_observations_raise(make):
    policy = make()
    if isinstance(policy.observation_space, spaces.Discrete):
        with pytest.raises(ValueError, match=r"obs: expected integers in \[0, 4\)"):
            policy.act(7)
        with pytest.raises(ValueError, match="obs: expected an integer or a 1-d batch"):
            policy.act(np.zeros((2, 2), dtype=np.int64))
        return
    with pytest.raises(ValueError, match=r"obs: expected shape \(3,\) or \[batch, \*\(3,\)\]"):
        policy.act(np.zeros(4))
    with pytest.raises(ValueError, match="obs: expected finite values, got NaN"):
        policy.act(np.array([0.0, np.nan, 1.0]))


# -- numpy rollout actors and the one-pass log-prob/entropy of the MLP heads ----------------------


def _mlp_policies():
    box = spaces.Box(-1.0, 1.0, shape=(3,), dtype=np.float32)
    torch.manual_seed(0)
    cat = CategoricalMLPPolicy(box, spaces.Discrete(3))
    gauss = GaussianMLPPolicy(box, spaces.Box(-1.0, 1.0, shape=(2,)), std=0.7)
    relu64 = CategoricalMLPPolicy(box, spaces.Discrete(4), activation="relu", dtype=torch.float64)
    for pol in (cat, gauss, relu64):  # larger weights than the 0.01 output init: non-trivial logits
        with torch.no_grad():
            list(pol.parameters())[-2].mul_(100.0)
    return [cat, gauss, relu64]


@pytest.mark.parametrize("index", range(3))
def test_rollout_actor_log_probs_and_mode_match_the_torch_policy(index):
    pol = _mlp_policies()[index]
    obs = np.random.default_rng(0).uniform(-1, 1, size=(50, 3)).astype(np.float32)
    actor = pol.rollout_actor(torch.Generator().manual_seed(0))
    actions, logp = actor(obs)
    torch_logp = pol.log_prob(torch.as_tensor(obs), torch.as_tensor(actions)).detach().double().numpy()
    np.testing.assert_allclose(logp, torch_logp, rtol=1e-5, atol=1e-6)
    mode, _ = actor(obs, deterministic=True)
    np.testing.assert_allclose(mode, pol.mode(torch.as_tensor(obs)).detach().numpy(), rtol=1e-5, atol=1e-6)


def test_rollout_actor_samples_the_policy_distribution_reproducibly():
    cat = _mlp_policies()[0]
    obs = np.zeros((1, 3), dtype=np.float32)
    probs = torch.softmax(cat.logits(torch.as_tensor(obs)), -1).detach().numpy()[0]
    actor = cat.rollout_actor(torch.Generator().manual_seed(1))
    draws = np.array([actor(obs)[0][0] for _ in range(4000)])
    freq = np.bincount(draws, minlength=3) / len(draws)
    np.testing.assert_allclose(freq, probs, atol=4 * np.sqrt(0.25 / len(draws)))
    again = cat.rollout_actor(torch.Generator().manual_seed(1))
    np.testing.assert_array_equal(draws[:300], [again(obs)[0][0] for _ in range(300)])


def test_rollout_actor_follows_the_observation_normaliser_and_refuses_what_it_cannot_mirror():
    from mbpg.normalization import attach_observation_normalizer

    cat = _mlp_policies()[0]
    norm = attach_observation_normalizer(cat)
    norm.update(np.random.default_rng(1).normal(0.5, 2.0, size=(100, 3)))
    obs = np.random.default_rng(2).uniform(-1, 1, size=(20, 3)).astype(np.float32)
    actions, logp = cat.rollout_actor(None)(obs)
    torch_logp = cat.log_prob(torch.as_tensor(obs), torch.as_tensor(actions)).detach().double().numpy()
    np.testing.assert_allclose(logp, torch_logp, rtol=1e-5, atol=1e-6)
    gelu = CategoricalMLPPolicy(cat.observation_space, cat.action_space, activation="gelu")
    assert gelu.rollout_actor(None) is None  # no numpy mirror of that layer: the torch path is used
    onehot = CategoricalMLPPolicy(spaces.Discrete(4), spaces.Discrete(2))
    assert onehot.rollout_actor(None) is None


@pytest.mark.parametrize(
    "activation, dtype, rtol", [("tanh", torch.float32, 1e-5), ("relu", torch.float64, 1e-12)]
)
def test_numpy_mlp_forward_equals_torch(activation, dtype, rtol):
    from mbpg.policies._common import ACTIVATIONS, NumpyMLP, mlp

    torch.manual_seed(0)
    net = mlp(5, (16, 8), 3, activation=ACTIVATIONS[activation], output_gain=1.0, dtype=dtype)
    with torch.no_grad():
        for p in net.parameters():
            p.add_(0.3 * torch.randn_like(p))  # non-zero biases, so their gradients are tested too
    x = torch.randn(40, 5, dtype=dtype)
    mirror = NumpyMLP.of(net)
    out = mirror.forward(x.numpy().copy())
    np.testing.assert_allclose(out, net(x).detach().numpy(), rtol=rtol, atol=rtol)
    with torch.no_grad():  # views: a write to the weights is seen by the mirror
        net[0].weight.mul_(2.0)
    np.testing.assert_allclose(
        mirror.forward(x.numpy().copy()), net(x).detach().numpy(), rtol=rtol, atol=rtol
    )


def test_numpy_mlp_refuses_what_is_not_an_mlp():
    from mbpg.policies._common import NumpyMLP

    assert NumpyMLP.of(torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.Tanh(), torch.nn.Tanh())) is None
    assert (
        NumpyMLP.of(torch.nn.Sequential(torch.nn.Linear(3, 4), torch.nn.GELU(), torch.nn.Linear(4, 1)))
        is None
    )
    assert NumpyMLP.of(torch.nn.Sequential(torch.nn.Linear(3, 4, bias=False))) is None


@pytest.mark.parametrize("index", range(3))
def test_log_prob_and_entropy_equal_the_distribution(index):
    pol = _mlp_policies()[index]
    obs = torch.as_tensor(np.random.default_rng(3).uniform(-1, 1, size=(30, 3)), dtype=pol._dtype())
    actions = pol.sample(obs, generator=torch.Generator().manual_seed(0))
    logp, ent = pol.log_prob_and_entropy(obs, actions)
    dist = pol.distribution(obs)
    torch.testing.assert_close(logp, dist.log_prob(actions))
    torch.testing.assert_close(ent, dist.entropy())
    assert logp.requires_grad and ent.shape == (30,)
