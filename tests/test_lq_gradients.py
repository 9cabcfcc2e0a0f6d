"""The exact LQ policy gradient and Fisher matrix (mbpg.lq) and the unbiasedness of the likelihood-ratio
estimators against them.

The oracle is checked against central finite differences of the independently written
``linear_policy_cost``, a hand-computed scalar closed form and Monte Carlo; then the sample mean of every
REINFORCE / GPOMDP estimator (baselines none / average / time / optimal) must lie within 4 standard errors
of the exact gradient of the H-step discounted return. The batch-estimated baselines are biased by
O(1/E) (the baseline sees the episode it multiplies; for REINFORCE's average baseline exactly
``E[g] = (1 - 1/E) grad J``); the batches here have E = 1024 episodes, where that bias is below a
quarter of the standard error of these means (measured: at E = 16 it is 6-20 % of the gradient).
"""

from __future__ import annotations

import numpy as np
import pytest

import mbpg.envs  # noqa: F401  (registers the ids)
from mbpg import estimators as est
from mbpg import lq
from mbpg.envs import linear_quadratic_preset
from mbpg.learners.likelihood_ratio import GPOMDP, LikelihoodRatioConfig, Reinforce
from mbpg.learners.scores import episode_scores
from mbpg.policies import LinearGaussianPolicy
from mbpg.rollout import Sampler

ENV_ID = "mbpg/LinearQuadratic-v0"
# A two-state, two-action problem: exercises the Kronecker layout of vec W and a vector of sigmas.
TWO_STATE = dict(
    A=np.array([[0.9, 0.2], [-0.1, 0.7]]),
    B=np.array([[1.0, 0.0], [0.5, 1.0]]),
    Q=np.diag([1.0, 0.5]),
    R=np.diag([1.0, 2.0]),
    noise_cov=0.01 * np.eye(2),
    horizon=20,
    discount=0.9,
    init_mean=np.array([0.5, -0.5]),
    init_cov=np.eye(2),
    action_bound=None,
)


def _scalar() -> dict:
    return {**linear_quadratic_preset("scalar"), "action_bound": None}


def _closed_form_kwargs(problem: dict, horizon="env") -> dict:
    keys = ("noise_cov", "discount", "init_mean", "init_cov")
    return {**{k: problem[k] for k in keys}, "horizon": problem["horizon"] if horizon == "env" else horizon}


def _system(problem: dict) -> tuple:
    return problem["A"], problem["B"], problem["Q"], problem["R"]


CASES = [
    ("scalar", _scalar(), np.array([[0.2]]), np.array([0.7])),
    ("two-state", TWO_STATE, np.array([[0.3, 0.1], [0.0, 0.4]]), np.array([0.6, 0.9])),
]


def _cost(problem, K, log_std, horizon):
    return lq.linear_policy_cost(
        *_system(problem), K, sigma=np.exp(log_std), **_closed_form_kwargs(problem, horizon)
    )


@pytest.mark.parametrize("horizon", ["env", None])
@pytest.mark.parametrize(("name", "problem", "K", "std"), CASES)
def test_gradient_matches_central_differences_of_the_exact_cost(name, problem, K, std, horizon):
    dK, dlog = lq.linear_policy_gradient(
        *_system(problem), K, sigma=std, **_closed_form_kwargs(problem, horizon)
    )
    h = 1e-5
    fd_K = np.zeros_like(K)
    for idx in np.ndindex(K.shape):
        e = np.zeros_like(K)
        e[idx] = h
        fd_K[idx] = (
            _cost(problem, K + e, np.log(std), horizon) - _cost(problem, K - e, np.log(std), horizon)
        ) / (2 * h)
    fd_log = np.zeros_like(std)
    for i in range(len(std)):
        e = np.zeros_like(std)
        e[i] = h
        fd_log[i] = (
            _cost(problem, K, np.log(std) + e, horizon) - _cost(problem, K, np.log(std) - e, horizon)
        ) / (2 * h)
    np.testing.assert_allclose(dK, fd_K, rtol=1e-6, atol=1e-6 * np.abs(fd_K).max())
    np.testing.assert_allclose(dlog, fd_log, rtol=1e-6)
    # The oracle's return gradient in the policy's parameter order: (log sigma, vec W), W = -K.
    oracle = lq.policy_gradient_oracle(
        *_system(problem), K, sigma=std, **_closed_form_kwargs(problem, horizon)
    )
    np.testing.assert_allclose(oracle.gradient, np.concatenate([-dlog, dK.reshape(-1)]), rtol=1e-12)
    assert oracle.cost == pytest.approx(_cost(problem, K, np.log(std), horizon), rel=1e-12)


def test_scalar_infinite_horizon_closed_form_by_hand():
    # a = 0.9, b = 1, q = r = 1, gamma = 0.95, k = 0.5, sigma = 0.3, sigma_w^2 = 0.04, x0 ~ N(1, 0.5).
    a, g, k, s2, w2 = 0.9, 0.95, 0.5, 0.09, 0.04
    c = a - k
    p = (1 + k**2) / (1 - g * c**2)  # P = m + gamma c^2 P
    sigma_K = (1.5 + g / (1 - g) * (s2 + w2)) / (1 - g * c**2)  # sum_t gamma^t E[x_t^2]
    e = 1 + g * p  # r + gamma b^2 p
    dK, dlog = lq.linear_policy_gradient(
        a, 1.0, 1.0, 1.0, [[k]], sigma=0.3, noise_cov=[[w2]], discount=g, init_mean=[1.0], init_cov=[[0.5]]
    )
    assert dK[0, 0] == pytest.approx(2 * (e * k - g * p * a) * sigma_K, rel=1e-12)
    assert dlog[0] == pytest.approx(2 * s2 * e / (1 - g), rel=1e-12)
    F = lq.linear_policy_fisher(
        a, 1.0, [[k]], sigma=0.3, weight_discount=g, noise_cov=[[w2]], init_mean=[1.0], init_cov=[[0.5]]
    )
    np.testing.assert_allclose(F, np.diag([2 / (1 - g), sigma_K / s2]), rtol=1e-12)


@pytest.mark.parametrize(("name", "problem", "K", "std"), CASES)
def test_long_finite_horizon_tends_to_the_infinite_horizon_closed_forms(name, problem, K, std):
    finite = lq.policy_gradient_oracle(*_system(problem), K, sigma=std, **_closed_form_kwargs(problem, 1500))
    infinite = lq.policy_gradient_oracle(
        *_system(problem), K, sigma=std, **_closed_form_kwargs(problem, None)
    )
    np.testing.assert_allclose(finite.gradient, infinite.gradient, rtol=1e-9)
    np.testing.assert_allclose(finite.fisher, infinite.fisher, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(finite.natural_gradient, infinite.natural_gradient, rtol=1e-9)
    assert infinite.trajectory_fisher is None
    if K.shape[0] == 1:  # one action, stationary values: the advantage is exactly compatible
        np.testing.assert_allclose(infinite.enac_weights, infinite.natural_gradient, rtol=1e-9)


def test_parameter_order_of_the_linear_gaussian_policy():
    # The oracle's vectors follow parameters(): torch lists a module's own parameters before its children's.
    env = Sampler(ENV_ID, num_envs=1, preset="scalar")
    policy = LinearGaussianPolicy(env.observation_space, env.action_space)
    assert [n for n, _ in policy.named_parameters()] == ["log_std", "linear.weight"]


def test_kl_is_quadratic_in_the_fisher():
    p = TWO_STATE
    K, std = np.array([[0.3, 0.1], [0.0, 0.4]]), np.array([0.6, 0.9])
    kw = dict(
        noise_cov=p["noise_cov"], init_mean=p["init_mean"], init_cov=p["init_cov"], horizon=p["horizon"]
    )
    F = lq.linear_policy_fisher(p["A"], p["B"], K, sigma=std, weight_discount=1.0, **kw)
    rng = np.random.default_rng(0)
    direction = rng.normal(size=6)
    for scale in (1e-2, 1e-3):
        d = scale * direction
        K_new = K - d[2:].reshape(2, 2)  # d is in (log sigma, vec W) and W = -K
        kl = lq.linear_policy_kl(
            p["A"], p["B"], K, K_new, sigma=std, sigma_new=std * np.exp(d[:2]), weight_discount=1.0, **kw
        )
        quadratic = 0.5 * d @ F @ d
        assert kl == pytest.approx(quadratic, rel=10 * scale)
    assert (
        lq.linear_policy_kl(p["A"], p["B"], K, K, sigma=std, sigma_new=std, weight_discount=1.0, **kw) == 0.0
    )


# ------------------------------------------------------------------------------------------------------
# Monte Carlo: the Fisher matrices and the estimators, on shared batches. The per-step scores are computed
# in closed form here (independently of mbpg.learners.scores, and much faster than its per-sample autograd);
# test_closed_form_scores_equal_the_library_scores ties them to the learners' path.


def _batches(problem: dict, K, std, *, count: int, episodes: int, seed: int):
    kwargs = {k: v for k, v in problem.items() if k in TWO_STATE}
    sampler = Sampler(ENV_ID, num_envs=episodes, seed=seed, **kwargs)
    policy = LinearGaussianPolicy(sampler.observation_space, sampler.action_space, gain=-K, std=std)
    return policy, [sampler.sample(policy, episodes=episodes).episodes() for _ in range(count)]


def _scores(episodes, K, std) -> np.ndarray:
    """``grad log pi`` in (log sigma, vec W) at every step: ``[E, L, m + m n]`` (eps = u - W x, W = -K)."""
    x, u = episodes.obs, episodes.actions
    eps = u + x @ K.T
    psi_log = eps**2 / std**2 - 1.0
    psi_W = (eps / std**2)[..., :, None] * x[..., None, :]
    out = np.concatenate([psi_log, psi_W.reshape(*x.shape[:2], -1)], axis=-1)
    return np.where(episodes.mask[..., None], out, 0.0)


@pytest.fixture(scope="module", params=[0, 1], ids=["scalar", "two-state"])
def shared(request):
    name, problem, K, std = CASES[request.param]
    policy, batches = _batches(problem, K, std, count=16, episodes=1024, seed=10 + request.param)
    oracle = lq.policy_gradient_oracle(*_system(problem), K, sigma=std, **_closed_form_kwargs(problem))
    scores = [_scores(e, K, std) for e in batches]
    return problem, policy, batches, scores, oracle


def assert_within_standard_errors(samples: np.ndarray, exact: np.ndarray, k: float = 4.0) -> None:
    mean = samples.mean(axis=0)
    se = samples.std(axis=0, ddof=1) / np.sqrt(len(samples))
    assert np.all(np.abs(mean - exact) < k * se), (mean, exact, se)


def test_closed_form_scores_equal_the_library_scores(shared):
    problem, policy, batches, scores, _ = shared
    small = batches[0]
    subset = type(small)(*(getattr(small, f)[:64] for f in small.__dataclass_fields__))
    np.testing.assert_allclose(episode_scores(policy, subset).numpy(), scores[0][:64], rtol=1e-10, atol=1e-10)


def test_fisher_matches_monte_carlo_of_the_scores(shared):
    problem, _, _, scores, oracle = shared
    gamma = problem["discount"]
    discounted, trajectory, summed = [], [], []
    for sc in scores:
        powers = gamma ** np.arange(sc.shape[1])
        discounted.append(np.einsum("eld,l,elk->edk", sc, powers, sc).reshape(len(sc), -1))
        trajectory.append(np.einsum("eld,elk->edk", sc, sc).reshape(len(sc), -1))
        total = sc.sum(axis=1)
        summed.append(np.einsum("ed,ek->edk", total, total).reshape(len(sc), -1))
    assert_within_standard_errors(np.concatenate(discounted), oracle.fisher.reshape(-1))
    assert_within_standard_errors(np.concatenate(trajectory), oracle.trajectory_fisher.reshape(-1))
    # The Fisher of the trajectory distribution, E[grad log p(tau) grad log p(tau)']: cross terms vanish.
    assert_within_standard_errors(np.concatenate(summed), oracle.trajectory_fisher.reshape(-1))


ESTIMATORS = [(Reinforce, b) for b in ("none", "average", "optimal")] + [
    (GPOMDP, b) for b in ("none", "average", "time", "optimal")
]


def _estimates(shared, learner_cls, baseline) -> np.ndarray:
    problem, policy, batches, scores, _ = shared
    learner = learner_cls(policy, LikelihoodRatioConfig(discount=problem["discount"], baseline=baseline))
    return np.stack(
        [learner.estimate(sc, e.rewards, e.mask)[0] for sc, e in zip(scores, batches, strict=True)]
    )


@pytest.mark.parametrize(
    ("learner_cls", "baseline"), ESTIMATORS, ids=[f"{c.name}-{b}" for c, b in ESTIMATORS]
)
def test_estimator_is_unbiased_for_the_exact_gradient(shared, learner_cls, baseline):
    assert_within_standard_errors(_estimates(shared, learner_cls, baseline), shared[4].gradient)


def _gpomdp_terms(sc, episodes, discount, baseline) -> np.ndarray:
    """GPOMDP's per-episode terms ``sum_t (sum_{k<=t} psi_k)(gamma^t r_t - b_t)``: ``[E, D]``."""
    rho = np.where(episodes.mask, episodes.rewards, 0.0) * discount ** np.arange(sc.shape[1])
    # Leave-one-out baselines, as the learner computes them (each episode's from the others).
    if baseline == "average":
        counts = episodes.mask.sum(axis=1).astype(float)
        b = est.leave_one_out_ratio(rho.sum(axis=1), counts, 0.0)[:, None, None]
    else:
        b = est.optimal_time_baseline(sc, rho, episodes.mask, leave_one_out=True)
    return (np.cumsum(sc, axis=1) * np.where(episodes.mask[..., None], rho[..., None] - b, 0.0)).sum(1)


def test_optimal_baseline_has_no_larger_variance_than_the_average(shared):
    # The variance of a batch mean is Var(per-episode term) / E (to O(1/E^2) from the baseline's own
    # noise), so compare the per-episode terms' variance on the same 16k episodes: far less noisy than
    # the spread of 16 batch means.
    problem, policy, batches, scores, oracle = shared
    gamma = problem["discount"]
    learner = GPOMDP(policy, LikelihoodRatioConfig(discount=gamma, baseline="optimal"))
    terms = {}
    for baseline in ("average", "optimal"):
        per_batch = [_gpomdp_terms(sc, e, gamma, baseline) for sc, e in zip(scores, batches, strict=True)]
        if baseline == "optimal":  # the same estimator as the learner's
            np.testing.assert_allclose(
                per_batch[0].mean(0), learner.estimate(scores[0], batches[0].rewards, batches[0].mask)[0]
            )
        terms[baseline] = np.concatenate(per_batch)
    optimal, average = terms["optimal"].var(axis=0), terms["average"].var(axis=0)
    assert np.all(optimal <= average), (optimal, average)


def test_reinforce_optimal_baseline_minimises_the_per_episode_second_moment(shared):
    # b_h = sum g_h^2 R / sum g_h^2 minimises sum_e g_eh^2 (R_e - b_h)^2 on the batch itself (exactly),
    # the batch's estimate of the single-episode estimator's second moment.
    problem, _, batches, scores, _ = shared
    g = scores[0].sum(axis=1)  # [E, D]
    returns = batches[0].returns(problem["discount"])
    b_opt = est.optimal_baseline(g, returns)
    moment = lambda b: ((g * (returns[:, None] - b)) ** 2).sum(0)  # noqa: E731
    for b in (np.full(g.shape[1], returns.mean()), b_opt * 1.01, b_opt * 0.99):
        assert np.all(moment(b_opt) <= moment(b))
