"""NaturalPG and eNAC against the exact natural gradient of the LQ oracle, plus their guards.

The exact ``F^-1 grad J`` (mbpg.lq.policy_gradient_oracle, tested in test_lq_gradients.py) is the
natural gradient of the H-step discounted return with the discounted-state Fisher; eNAC's regression
converges to ``.enac_weights`` (the compatible fit under the weights ``gamma^2t``), which differs from it
by the time-variation of the finite-horizon values (cosine 0.99999 on these settings).
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import mbpg.envs  # noqa: F401  (registers the ids)
from mbpg import lq
from mbpg.learners.base import NonFiniteUpdateError, flat_parameters
from mbpg.learners.enac import ENAC, ENACConfig
from mbpg.learners.linalg import conjugate_gradient, damped_solve
from mbpg.learners.natural import NaturalPG, NaturalPGConfig, kl_step_size
from mbpg.policies import LinearFeedbackPolicy, LinearGaussianPolicy
from mbpg.rollout import Sampler

ENV_ID = "mbpg/LinearQuadratic-v0"
# The scalar preset, cut to 20 steps to keep the score computation fast.
SCALAR = dict(preset="scalar", horizon=20, action_bound=None)
GAIN, STD = 0.2, 0.7


def _policy(sampler, gain=GAIN, std=STD):
    return LinearGaussianPolicy(sampler.observation_space, sampler.action_space, gain=[[-gain]], std=std)


def _oracle(sampler, gain=GAIN, std=STD):
    p = sampler.env.problem
    return lq.policy_gradient_oracle(
        p.A,
        p.B,
        p.Q,
        p.R,
        [[gain]],
        sigma=std,
        noise_cov=p.noise_cov,
        discount=p.discount,
        init_mean=p.init_mean,
        init_cov=p.init_cov,
        horizon=p.horizon,
    )


@pytest.fixture(scope="module")
def large_batch():
    sampler = Sampler(ENV_ID, num_envs=1024, seed=3, **SCALAR)
    policy = _policy(sampler)
    return sampler, policy, sampler.sample(policy, episodes=4096), _oracle(sampler)


def _cosine(a, b) -> float:
    return float(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b))


def test_npg_direction_matches_the_exact_natural_gradient(large_batch):
    sampler, policy, batch, oracle = large_batch
    learner = NaturalPG(policy, NaturalPGConfig(discount=sampler.env.discount))
    d, g, _ = learner.natural_gradient(batch)
    assert _cosine(g.numpy(), oracle.gradient) > 0.99
    assert _cosine(d.numpy(), oracle.natural_gradient) > 0.99
    np.testing.assert_allclose(d.numpy(), oracle.natural_gradient, rtol=0.1)
    # The trajectory-distribution Fisher: a different metric, a different (exact) natural gradient.
    traj = NaturalPG(policy, NaturalPGConfig(discount=sampler.env.discount, fisher="trajectory"))
    exact = np.linalg.solve(oracle.trajectory_fisher, oracle.gradient)
    assert _cosine(traj.natural_gradient(batch)[0].numpy(), exact) > 0.99
    # The direct and the conjugate-gradient solves agree (D = 2: CG is exact after 2 iterations).
    cg = NaturalPG(policy, NaturalPGConfig(discount=sampler.env.discount, solver="cg"))
    np.testing.assert_allclose(cg.natural_gradient(batch)[0].numpy(), d.numpy(), rtol=1e-8)


def test_enac_weights_match_the_exact_natural_gradient(large_batch):
    sampler, policy, batch, oracle = large_batch
    assert _cosine(oracle.enac_weights, oracle.natural_gradient) > 0.9999
    learner = ENAC(policy, ENACConfig(discount=sampler.env.discount))
    w, info = learner.regression(batch)
    assert _cosine(w.numpy(), oracle.natural_gradient) > 0.99
    np.testing.assert_allclose(w.numpy(), oracle.enac_weights, rtol=0.1)
    # The constant of the regression is the expected return from the start distribution.
    assert info["value"] == pytest.approx(oracle.return_, rel=0.05)


def test_kl_step_has_the_predicted_quadratic_kl(large_batch):
    sampler, policy, batch, _ = large_batch
    p = sampler.env.problem
    before = policy.state_dict()
    try:
        for learner in (
            NaturalPG(policy, NaturalPGConfig(discount=p.discount, max_kl=1e-3)),
            ENAC(policy, ENACConfig(discount=p.discount, max_kl=1e-3)),
        ):
            policy.load_state_dict(before)
            metrics = learner.update(batch)
            # Up to the damping (1e-4 relative), the batch Fisher's quadratic KL is the bound.
            assert metrics["kl_quadratic"] == pytest.approx(1e-3, rel=1e-3)
            # The exact discounted KL of the step, from the closed form, is close to it.
            exact = lq.linear_policy_kl(
                p.A,
                p.B,
                [[GAIN]],
                -policy.gain,
                sigma=STD,
                sigma_new=policy.std,
                weight_discount=p.discount,
                noise_cov=p.noise_cov,
                init_mean=p.init_mean,
                init_cov=p.init_cov,
                horizon=p.horizon,
            )
            assert exact == pytest.approx(1e-3, rel=0.1)
    finally:
        policy.load_state_dict(before)


def test_kl_step_size_formula():
    g, d = torch.tensor([1.0, 2.0]), torch.tensor([0.5, 0.25])  # g'd = 1
    assert kl_step_size(g, d, 0.02) == pytest.approx(0.2)
    assert kl_step_size(torch.zeros(2), torch.zeros(2), 0.02) == 0.0


def test_enac_step_rules():
    sampler = Sampler(ENV_ID, num_envs=8, seed=0, preset="scalar", horizon=10)
    policy = _policy(sampler)
    batch = sampler.sample(policy, episodes=32)
    w, _ = ENAC(policy, ENACConfig(discount=0.95)).regression(batch)
    for rule, expected in (("fixed", 0.05 * w), ("normalized", 0.05 * w / w.norm())):
        policy_copy = _policy(sampler)
        theta = flat_parameters(policy_copy)
        ENAC(policy_copy, ENACConfig(discount=0.95, step_rule=rule, learning_rate=0.05)).update(batch)
        np.testing.assert_allclose(
            (flat_parameters(policy_copy) - theta).numpy(), expected.numpy(), rtol=1e-10
        )


def test_damping_keeps_a_singular_fisher_finite():
    # The second state is always 0, so the score of W[0, 1] is 0 in every step: F is singular.
    env = dict(
        A=np.diag([0.9, 0.5]),
        B=np.array([[1.0], [0.0]]),
        Q=np.eye(2),
        R=np.eye(1),
        init_mean=np.zeros(2),
        init_cov=np.diag([1.0, 0.0]),
        horizon=10,
        discount=0.9,
    )
    sampler = Sampler(ENV_ID, num_envs=8, seed=0, **env)
    policy = LinearGaussianPolicy(sampler.observation_space, sampler.action_space)
    batch = sampler.sample(policy, episodes=16)
    for learner in (NaturalPG(policy, NaturalPGConfig(discount=0.9)), ENAC(policy, ENACConfig(discount=0.9))):
        theta = flat_parameters(policy)
        learner.update(batch)
        step = flat_parameters(policy) - theta
        assert torch.isfinite(step).all()
        assert step[2] == 0.0  # W[0, 1]: no information, no move
        assert step.abs().max() > 0
    singular = torch.tensor([[1.0, 1.0], [1.0, 1.0]], dtype=torch.float64)
    x = damped_solve(singular, torch.tensor([1.0, -1.0], dtype=torch.float64), 1e-8)
    assert torch.isfinite(x).all()


def test_conjugate_gradient_solves_a_positive_definite_system():
    rng = np.random.default_rng(0)
    M = rng.normal(size=(6, 6))
    M = torch.as_tensor(M @ M.T + 0.1 * np.eye(6))
    b = torch.as_tensor(rng.normal(size=6))
    x = conjugate_gradient(lambda v: M @ v, b, max_iterations=50, tolerance=1e-20)
    np.testing.assert_allclose(x.numpy(), np.linalg.solve(M.numpy(), b.numpy()), rtol=1e-8)
    np.testing.assert_allclose(damped_solve(M, b, 1e-3).numpy(), np.linalg.solve(M + 1e-3 * torch.eye(6), b))
    with pytest.raises(ValueError, match="max_iterations"):
        conjugate_gradient(lambda v: v, b, max_iterations=0)


@pytest.mark.parametrize(
    ("config_cls", "field", "value"),
    [
        (NaturalPGConfig, "max_kl", 0.0),
        (NaturalPGConfig, "damping", -1.0),
        (NaturalPGConfig, "solver", "lu"),
        (NaturalPGConfig, "fisher", "average"),
        (NaturalPGConfig, "step_rule", "adam"),
        (NaturalPGConfig, "baseline", "value"),
        (NaturalPGConfig, "discount", 1.5),
        (NaturalPGConfig, "batch_episodes", 0),
        (ENACConfig, "batch_episodes", 1),
        (ENACConfig, "ridge", 0.0),
        (ENACConfig, "step_rule", "kl-line-search"),
        (ENACConfig, "learning_rate", -0.1),
    ],
)
def test_config_validation_names_the_field(config_cls, field, value):
    with pytest.raises(ValueError, match=field):
        config_cls(**{field: value})


@pytest.mark.parametrize("learner_cls", [NaturalPG, ENAC])
def test_deterministic_policy_is_refused_naming_what_fits(learner_cls):
    sampler = Sampler(ENV_ID, num_envs=1, preset="scalar")
    policy = LinearFeedbackPolicy(sampler.observation_space, sampler.action_space)
    with pytest.raises(TypeError, match="StochasticPolicy.*LinearGaussianPolicy"):
        learner_cls(policy)


@pytest.mark.parametrize("learner_cls", [NaturalPG, ENAC])
def test_non_finite_update_is_refused_and_parameters_unchanged(learner_cls):
    sampler = Sampler(ENV_ID, num_envs=8, seed=0, preset="scalar", horizon=10)
    policy = _policy(sampler)
    batch = sampler.sample(policy, episodes=8)
    rewards = batch.rewards.copy()
    rewards[3, 2] = np.nan
    bad = dataclasses.replace(batch, rewards=rewards)
    theta = flat_parameters(policy)
    with pytest.raises(NonFiniteUpdateError, match="iteration 0"):
        learner_cls(policy).update(bad)
    assert torch.equal(flat_parameters(policy), theta)


@pytest.mark.parametrize(
    ("learner_cls", "config"),
    [
        (NaturalPG, NaturalPGConfig(discount=0.95, batch_episodes=8, seed=5)),
        (ENAC, ENACConfig(discount=0.95, batch_episodes=8, seed=5)),
    ],
)
def test_same_seed_same_parameters(learner_cls, config):
    results = []
    for _ in range(2):
        sampler = Sampler(ENV_ID, num_envs=1, preset="scalar")
        learner = learner_cls(_policy(sampler), config)
        learner.learn("mbpg/LinearQuadratic-v0", total_steps=3 * 8 * 50, progress=False)
        results.append(flat_parameters(learner.policy))
    assert torch.equal(results[0], results[1])
    assert not torch.equal(results[0], flat_parameters(_policy(sampler)))
