"""ImportanceSampledPG: equality with GPOMDP on-policy, hand-computed mixture weights, unbiasedness
off-policy against the exact LQ gradient, ESS control, truncation, guards, determinism, checkpoints."""

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

import mbpg  # noqa: F401
from mbpg import lq
from mbpg.learners import GPOMDP, LikelihoodRatioConfig, NonFiniteUpdateError
from mbpg.learners.importance_sampling import ImportanceSampledPG, ImportanceSampledPGConfig
from mbpg.policies import LinearFeedbackPolicy, LinearGaussianPolicy, SoftmaxPolicy
from mbpg.rollout import Sampler

ENV = "mbpg/LinearQuadratic-v0"


@pytest.fixture(autouse=True, scope="module")
def one_thread():
    # Small tensors: a second torch thread only costs time, far more so on a loaded machine.
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def vec(policy):
    return torch.nn.utils.parameters_to_vector(policy.parameters()).detach().clone()


def set_params(policy, gain, std):
    with torch.no_grad():
        policy.linear.weight.fill_(gain)
        policy.log_std.fill_(math.log(std))


def lq_policy(gain=-0.2, std=1.0, horizon=None):
    env = gym.make(ENV) if horizon is None else gym.make(ENV, horizon=horizon)
    pol = LinearGaussianPolicy(env.observation_space, env.action_space)
    set_params(pol, gain, std)
    return pol, env


def make(seed=0, **kw):
    pol, env = lq_policy(gain=0.0)
    kw = {"learning_rate": 0.05, "optimizer": "adam", "batch_episodes": 8, "discount": 0.95, **kw}
    return ImportanceSampledPG(pol, ImportanceSampledPGConfig(seed=seed, **kw)), env


@pytest.mark.parametrize("baseline", ["none", "optimal"])
def test_current_batch_only_equals_gpomdp(baseline):
    pol, _ = lq_policy(gain=-0.3, std=0.7)
    batch = Sampler(ENV, num_envs=4, seed=1).sample(pol, episodes=12)
    learner = ImportanceSampledPG(pol, ImportanceSampledPGConfig(baseline=baseline, discount=0.95))
    learner.add_batch(batch)
    w = learner.importance_weights()
    assert torch.equal(w, torch.as_tensor(batch.episodes().mask, dtype=w.dtype))
    g_is, _ = learner.gradient()
    g_ref, _ = GPOMDP(pol, LikelihoodRatioConfig(baseline=baseline, discount=0.95)).gradient(batch)
    assert torch.allclose(g_is, g_ref, rtol=0, atol=1e-10)


def test_two_batches_of_one_policy_have_unit_weights_and_pool_like_gpomdp():
    pol, _ = lq_policy(gain=-0.3)
    sampler = Sampler(ENV, num_envs=4, seed=2)
    b1, b2 = sampler.sample(pol, episodes=8), sampler.sample(pol, episodes=4)
    learner = ImportanceSampledPG(pol, ImportanceSampledPGConfig(baseline="none", discount=0.95))
    learner.add_batch(b1)
    learner.add_batch(b2)
    w = learner.importance_weights()
    mask = np.concatenate([b1.episodes().mask, b2.episodes().mask])
    assert np.allclose(w.numpy(), mask, atol=1e-12)  # p / (2/3 p + 1/3 p) = 1
    assert learner.effective_sample_size(w) == pytest.approx(12.0)
    gpomdp = GPOMDP(pol, LikelihoodRatioConfig(baseline="none", discount=0.95))
    g_ref = (gpomdp.gradient(b1)[0] * 8 + gpomdp.gradient(b2)[0] * 4) / 12
    assert torch.allclose(learner.gradient()[0], g_ref, rtol=1e-9, atol=1e-9)


def test_mixture_weights_match_hand_computed_gaussian_densities():
    pol, _ = lq_policy(gain=-0.2, std=1.0, horizon=3)
    sampler = Sampler(gym.make(ENV, horizon=3), num_envs=2, seed=3)
    params = [(-0.2, 1.0, 4), (-0.7, 0.6, 2)]  # (gain, std, episodes) of the two behaviour policies
    batches = []
    learner = ImportanceSampledPG(pol, ImportanceSampledPGConfig(baseline="none"))
    for gain, std, n in params:
        set_params(pol, gain, std)
        batches.append(sampler.sample(pol, episodes=n))
        learner.add_batch(batches[-1])
    set_params(pol, -0.5, 0.8)
    w = learner.importance_weights().numpy()

    def density(x, a, gain, std):  # prod_{k<=t} N(a_k; gain x_k, std^2), cumulative over t
        return np.cumprod(np.exp(-0.5 * ((a - gain * x) / std) ** 2) / (std * np.sqrt(2 * np.pi)), axis=1)

    ep = [b.episodes() for b in batches]
    x = np.concatenate([e.obs[..., 0] for e in ep])
    a = np.concatenate([e.actions[..., 0] for e in ep])
    mix = sum(n / 6 * density(x, a, gain, std) for gain, std, n in params)
    assert np.allclose(w, density(x, a, -0.5, 0.8) / mix, rtol=1e-10)


def _exact_return(env, gain, log_std):
    p = env.unwrapped.problem
    cost = lq.linear_policy_cost(
        p.A,
        p.B,
        p.Q,
        p.R,
        np.array([[-gain]]),
        sigma=math.exp(log_std),
        noise_cov=p.noise_cov,
        discount=p.discount,
        init_mean=p.init_mean,
        init_cov=p.init_cov,
        horizon=p.horizon,
    )
    return -cost


def test_off_policy_estimate_is_unbiased_for_the_exact_lq_gradient():
    # Two behaviour policies, target theta between them; horizon 4 keeps the weights tame.
    pol, env = lq_policy(horizon=4)
    target = (-0.15, 0.85)
    h = 1e-5
    d_gain = (
        _exact_return(env, target[0] + h, math.log(target[1]))
        - _exact_return(env, target[0] - h, math.log(target[1]))
    ) / (2 * h)
    d_log_std = (
        _exact_return(env, target[0], math.log(target[1]) + h)
        - _exact_return(env, target[0], math.log(target[1]) - h)
    ) / (2 * h)
    by_name = {"linear.weight": d_gain, "log_std": d_log_std}
    exact = np.array([by_name[name] for name, _ in pol.named_parameters()])  # parameters() order
    sampler = Sampler(gym.make(ENV, horizon=4), num_envs=20, seed=11)
    cfg = ImportanceSampledPGConfig(baseline="none", discount=env.unwrapped.discount, max_batches=2)
    estimates = []
    for _ in range(150):
        learner = ImportanceSampledPG(pol, cfg)
        for gain, std in ((0.05, 1.0), (-0.4, 0.7)):
            set_params(pol, gain, std)
            learner.add_batch(sampler.sample(pol, episodes=20))
        set_params(pol, *target)
        estimates.append(learner.gradient()[0].numpy())
    estimates = np.array(estimates)
    mean, se = estimates.mean(axis=0), estimates.std(axis=0, ddof=1) / np.sqrt(len(estimates))
    assert np.all(np.abs(mean - exact) < 4 * se), (mean, exact, se)
    assert np.all(se < 0.1 * np.abs(exact))  # the test has power: the errors are small vs the gradient


@pytest.mark.parametrize(
    "field, value",
    [
        ("learning_rate", 0.0),
        ("batch_episodes", 0),
        ("discount", 1.5),
        ("baseline", "time"),
        ("optimizer", "lbfgs"),
        ("max_batches", 0),
        ("min_ess_fraction", 1.5),
        ("steps_per_batch", 0),
        ("truncation", 0.5),
        ("max_grad_norm", -1.0),
        ("num_envs", 0),
    ],
)
def test_nonsensical_config_raises_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        ImportanceSampledPGConfig(**{field: value})


def test_a_deterministic_policy_is_refused_naming_what_fits():
    env = gym.make(ENV)
    with pytest.raises(TypeError, match="StochasticPolicy"):
        ImportanceSampledPG(LinearFeedbackPolicy(env.observation_space, env.action_space))


def test_a_batch_from_another_policy_is_refused():
    pol, _ = lq_policy(gain=-0.2)
    batch = Sampler(ENV, num_envs=2, seed=0).sample(pol, episodes=2)
    learner = ImportanceSampledPG(pol)
    set_params(pol, -0.5, 1.0)
    with pytest.raises(ValueError, match="collected by the current policy"):
        learner.add_batch(batch)


def test_a_non_finite_gradient_is_refused_and_parameters_stay(monkeypatch):
    learner, env = make(optimizer="sgd")
    before = vec(learner.policy)
    monkeypatch.setattr(learner, "gradient", lambda w=None: (torch.full_like(before, float("nan")), {}))
    with pytest.raises(NonFiniteUpdateError, match="ImportanceSampledPG: non-finite gradient at iteration 0"):
        learner.learn(env, total_steps=100, progress=False)
    assert torch.equal(before, vec(learner.policy))


def test_memory_bound_and_ess_control_drop_the_oldest_batches():
    pol, _ = lq_policy(gain=-0.2)
    sampler = Sampler(ENV, num_envs=4, seed=5)
    learner = ImportanceSampledPG(pol, ImportanceSampledPGConfig(max_batches=3, min_ess_fraction=0.0))
    for _ in range(5):
        learner.add_batch(sampler.sample(pol, episodes=4))
    assert learner.num_batches == 3 and len(learner.importance_weights()) == 12
    # Move theta far from the stored data: the 12 old episodes' weights vanish, the 4 new ones
    # weigh 16/4 each, so ESS/N ~ 4/16 < 0.5.
    strict = ImportanceSampledPG(pol, ImportanceSampledPGConfig(min_ess_fraction=0.5, learning_rate=1e-4))
    strict.add_batch(sampler.sample(pol, episodes=12))
    set_params(pol, -1.2, 0.3)
    figures = strict.update(sampler.sample(pol, episodes=4))
    assert figures["dropped"] == 1.0 and strict.num_batches == 1 and figures["ess_fraction"] == 1.0


def test_inner_steps_stop_when_ess_falls():
    pol, _ = lq_policy(gain=0.0)
    sampler = Sampler(ENV, num_envs=4, seed=6)
    cfg = ImportanceSampledPGConfig(
        steps_per_batch=50, min_ess_fraction=0.5, learning_rate=0.02, discount=0.95
    )
    figures = ImportanceSampledPG(pol, cfg).update(sampler.sample(pol, episodes=16))
    assert 1 <= figures["inner_steps"] < 50 and figures["ess_fraction_last"] < 0.5


def test_truncation_caps_each_weight_at_c_times_the_mean():
    pol, _ = lq_policy(gain=-0.2)
    sampler = Sampler(ENV, num_envs=4, seed=7)
    learner = ImportanceSampledPG(pol, ImportanceSampledPGConfig(truncation=1.0, baseline="none"))
    learner.add_batch(sampler.sample(pol, episodes=8))
    set_params(pol, -0.6, 0.8)
    w = learner.importance_weights()
    g_trunc, info = learner.gradient(w)
    mask = torch.as_tensor(learner._episodes.mask)
    capped = torch.minimum(w, w.sum(dim=0) / mask.sum(dim=0).clamp(min=1))  # c = 1: at the mean
    assert info["truncated_fraction"] == pytest.approx(float(((w > capped) & mask).sum() / mask.sum()))
    assert 0.0 < info["truncated_fraction"] < 1.0
    learner.config = dataclasses.replace(learner.config, truncation=None)
    g_plain, _ = learner.gradient(w)
    # With no truncation, feeding the capped weights reproduces the truncated estimate exactly.
    assert torch.allclose(learner.gradient(capped)[0], g_trunc, rtol=1e-12, atol=1e-12)
    assert not torch.allclose(g_trunc, g_plain)


def test_same_seed_identical_parameters_after_training():
    runs = []
    for seed in (3, 3, 4):
        learner, env = make(seed=seed, steps_per_batch=3, max_batches=4)
        learner.learn(env, total_steps=1200, progress=False)
        runs.append(vec(learner.policy))
    assert torch.equal(runs[0], runs[1]) and not torch.equal(runs[0], runs[2])


def test_checkpoint_keeps_the_stored_batches_and_training_continues_identically(tmp_path):
    learner, env = make(steps_per_batch=2, max_batches=4)
    learner.learn(env, total_steps=1200, progress=False)
    learner.save(tmp_path / "is.pt")
    loaded, _ = make(steps_per_batch=2, max_batches=4)
    loaded.load(tmp_path / "is.pt")
    assert loaded.num_batches == learner.num_batches >= 2
    assert torch.equal(loaded.gradient()[0], learner.gradient()[0])
    # Both draw the same fresh batches (new sampler, seed from the iteration) and reuse the history.
    for x in (learner, loaded):
        x.learn(gym.make(ENV), total_steps=800, progress=False)
    assert torch.equal(vec(learner.policy), vec(loaded.policy))
    # The history matters: the same checkpoint continued without it ends elsewhere.
    forgetful, _ = make(steps_per_batch=2, max_batches=4)
    forgetful.load(tmp_path / "is.pt")
    forgetful.clear_history()
    forgetful.learn(gym.make(ENV), total_steps=800, progress=False)
    assert not torch.equal(vec(forgetful.policy), vec(loaded.policy))


def test_optimal_baseline_stays_unbiased_when_episodes_terminate():
    # CartPole pays +1 per step while running: a per-step baseline averaged over the running
    # episodes only would equal the reward and cancel every term. Paired on the same batches, the
    # optimal-baseline estimate must agree in mean with the (unbiased) no-baseline one.
    env = gym.make("CartPole-v1")
    pol = SoftmaxPolicy(env.observation_space, env.action_space)
    with torch.no_grad():
        pol.linear.weight.copy_(torch.tensor([[0.0, 0.0, -0.3, -0.15], [0.0, 0.0, 0.3, 0.15]]))  # ~27 steps
    sampler = Sampler("CartPole-v1", num_envs=10, seed=0)
    diffs, plain = [], []
    for _ in range(60):
        learner = ImportanceSampledPG(pol, ImportanceSampledPGConfig(baseline="none"))
        learner.add_batch(sampler.sample(pol, episodes=10))
        g_none = learner.gradient()[0]
        learner.config = dataclasses.replace(learner.config, baseline="optimal")
        diffs.append((learner.gradient()[0] - g_none).numpy())
        plain.append(g_none.numpy())
    diffs, plain = np.array(diffs), np.array(plain)
    se = lambda x: x.std(axis=0, ddof=1) / np.sqrt(len(x))  # noqa: E731
    assert np.all(np.abs(diffs.mean(axis=0)) < 4 * se(diffs) + 1e-12)
    assert np.any(np.abs(plain.mean(axis=0)) > 4 * se(plain))  # there is a gradient to lose
