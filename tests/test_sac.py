"""SAC: known answers (entropy target, squashed log-density, soft Q target, temperature gradient),
bad input, bitwise resumption after a crash, and (slow) learning Pendulum-v1 over three seeds."""

from __future__ import annotations

import copy
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from scipy.stats import norm

from mbpg import zoo
from mbpg.learners import SAC, KLAnchor, SACConfig
from mbpg.learners.sac import soft_q_target
from mbpg.policies import DeterministicMLPPolicy, TanhGaussianPolicy
from mbpg.rollout import evaluate

PENDULUM = gym.make("Pendulum-v1")
OBS, PENDULUM_ACT = PENDULUM.observation_space, PENDULUM.action_space


def small_sac(action_space=PENDULUM_ACT, terms=lambda policy: (), **options):
    torch.manual_seed(0)
    policy = TanhGaussianPolicy(
        OBS,
        action_space,
        hidden_sizes=(16,),
        activation="relu",
        state_dependent_std=True,
        dtype=torch.float64,
    )
    config = SACConfig(**{"batch_size": 8, "critic_hidden_sizes": (16,), **options})
    return SAC(policy, config, loss_terms=terms(policy))


def test_the_entropy_target_is_minus_the_action_dimension_unless_given():
    assert small_sac().target_entropy == -1.0
    assert small_sac(spaces.Box(-1.0, 1.0, (2, 3), np.float32)).target_entropy == -6.0
    assert small_sac(target_entropy=-0.5).target_entropy == -0.5


def test_bad_input_names_what_fits():
    with pytest.raises(TypeError, match="SAC: needs a TanhGaussianPolicy.*got DeterministicMLPPolicy"):
        SAC(DeterministicMLPPolicy(OBS, spaces.Box(-1.0, 1.0, (1,))))
    with pytest.raises(ValueError, match="SACConfig.initial_alpha: expected a positive value"):
        SACConfig(initial_alpha=0.0)
    with pytest.raises(ValueError, match="SACConfig.target_entropy: expected None or a finite value"):
        SACConfig(target_entropy=float("nan"))
    with pytest.raises(ValueError, match="SACConfig.buffer_size: expected at least batch_size"):
        SACConfig(buffer_size=10, batch_size=20)


def test_squashed_log_prob_matches_a_numerical_change_of_variables():
    # a = c + r tanh(u), u ~ N(mu, sigma) per dimension: P(A_i <= a) = Phi((atanh((a - c) / r) - mu) / sigma),
    # so the density is the derivative of that CDF, taken here by central differences in a.
    space = spaces.Box(np.array([-2.0, 0.0]), np.array([2.0, 1.0]), dtype=np.float64)
    torch.manual_seed(1)
    policy = TanhGaussianPolicy(OBS, space, hidden_sizes=(8,), state_dependent_std=True, dtype=torch.float64)
    obs = torch.as_tensor(np.random.default_rng(0).normal(size=(6, 3)))
    actions, log_prob = policy.sample_and_log_prob(obs, generator=torch.Generator().manual_seed(0))
    with torch.no_grad():
        mean, std = policy._mean_std(obs)
    c, r = (space.high + space.low) / 2, (space.high - space.low) / 2
    a, mu, sigma = actions.detach().numpy(), mean.numpy(), std.numpy()

    def cdf(x):
        return norm.cdf((np.arctanh((x - c) / r) - mu) / sigma)

    h = 1e-6 * r
    density = (cdf(a + h) - cdf(a - h)) / (2 * h)
    np.testing.assert_allclose(log_prob.detach().numpy(), np.log(density).sum(-1), rtol=1e-6, atol=1e-6)
    # and the same density through log_prob(obs, a) (the inverse of the squash)
    np.testing.assert_allclose(
        policy.log_prob(obs, actions).detach().numpy(), log_prob.detach().numpy(), atol=1e-8
    )


def test_soft_q_target_on_a_hand_built_batch():
    rewards = torch.tensor([1.0, 2.0, -0.5])
    terminated = torch.tensor([0.0, 1.0, 0.0])
    next_q = torch.tensor([[3.0, 5.0, -1.0], [4.0, 1.0, -2.0]])  # [critic, B]: min is [3, 1, -2]
    next_log_prob = torch.tensor([-1.0, 0.5, 2.0])
    y = soft_q_target(rewards, terminated, next_q, next_log_prob, alpha=0.2, discount=0.9)
    # 1 + 0.9 (3 - 0.2 (-1)); 2 (terminal: no bootstrap); -0.5 + 0.9 (-2 - 0.2 * 2)
    np.testing.assert_allclose(y.numpy(), [1 + 0.9 * 3.2, 2.0, -0.5 + 0.9 * -2.4], rtol=1e-6)


def test_the_learner_s_critic_targets_are_the_soft_target_of_its_own_networks():
    learner = small_sac(initial_alpha=0.3, discount=0.95)
    rng = np.random.default_rng(0)
    nxt = torch.as_tensor(rng.normal(size=(5, 3)))
    rew, term = (
        torch.as_tensor(rng.normal(size=5)),
        torch.tensor([0.0, 0.0, 1.0, 0.0, 1.0], dtype=torch.float64),
    )
    gen_state = learner.generator.get_state()
    y = learner.critic_targets(rew, nxt, term)
    learner.generator.set_state(gen_state)  # the same a' ~ pi(.|s') by hand
    with torch.no_grad():
        a_next, logp = learner.policy.sample_and_log_prob(nxt, generator=learner.generator)
        q1, q2 = (q(nxt, a_next) for q in learner.critic_target)
    by_hand = rew + 0.95 * (1 - term) * (torch.minimum(q1, q2) - 0.3 * logp)
    np.testing.assert_allclose(y.numpy(), by_hand.numpy(), rtol=1e-6)
    assert not y.requires_grad


@pytest.mark.parametrize(("entropy", "alpha_moves"), [(-3.0, "up"), (1.0, "down")])
def test_the_temperature_gradient_raises_alpha_when_the_entropy_is_below_target(entropy, alpha_moves):
    learner = small_sac()  # target -1 for one action dimension
    log_prob = torch.full((4,), -entropy, dtype=torch.float64)
    loss = learner.alpha_loss(log_prob)
    (grad,) = torch.autograd.grad(loss, learner.log_alpha)
    # d/d log(alpha) of -log(alpha) (log pi + H_target) = -(log pi + H_target) = entropy - H_target
    assert math.isclose(float(grad), entropy - (-1.0), rel_tol=1e-12)
    before = learner.alpha
    learner.alpha_optimizer.zero_grad()
    learner.alpha_loss(log_prob).backward()
    learner.alpha_optimizer.step()
    assert (learner.alpha > before) == (alpha_moves == "up")


def test_an_update_moves_the_actor_critics_and_alpha_and_fixed_alpha_stays():
    def run(**options):
        learner = small_sac(learning_starts=20, **options)
        env = gym.make("Pendulum-v1")
        actor = torch.nn.utils.parameters_to_vector(learner.policy.parameters()).detach().clone()
        critic = torch.nn.utils.parameters_to_vector(learner.critics.parameters()).detach().clone()
        target = torch.nn.utils.parameters_to_vector(learner.critic_target.parameters()).detach().clone()
        result = learner.learn(env, total_steps=40, progress=False)
        for before, module in (
            (actor, learner.policy),
            (critic, learner.critics),
            (target, learner.critic_target),
        ):
            assert not torch.equal(before, torch.nn.utils.parameters_to_vector(module.parameters()))
        return learner, result

    learner, result = run()
    assert learner.critic_updates == 21 and learner.alpha != 1.0
    assert {"critic_loss", "actor_loss", "alpha", "alpha_loss", "entropy"} <= set(result.updates[-1].values)
    fixed, _ = run(learn_alpha=False, initial_alpha=0.1)
    assert math.isclose(fixed.alpha, 0.1, rel_tol=1e-12)


def test_add_transitions_fills_the_buffer_without_counting_steps():
    learner = small_sac()
    rng = np.random.default_rng(0)
    obs, nxt = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    learner.add_transitions(obs, rng.uniform(-2, 2, (5, 1)), rng.normal(size=5), nxt, np.zeros(5))
    assert learner.buffer.size == 5 and learner.total_steps == 0
    np.testing.assert_allclose(learner.buffer.next_obs[:5], nxt.astype(np.float32))
    with pytest.raises(ValueError, match=r"actions: expected shape \(5, 1\) \(M = 5 rewards\), got \(5,\)"):
        learner.add_transitions(obs, np.zeros(5), np.zeros(5), nxt, np.zeros(5))
    with pytest.raises(ValueError, match="next_obs: expected finite values"):
        learner.add_transitions(obs, np.zeros((5, 1)), np.zeros(5), nxt * np.nan, np.zeros(5))
    assert learner.buffer.size == 5  # a refused call adds nothing


def test_actor_warmup_holds_the_actor_and_alpha_while_the_critics_learn():
    learner = small_sac(learning_starts=20, actor_warmup_updates=30)
    env = gym.make("Pendulum-v1")
    actor = torch.nn.utils.parameters_to_vector(learner.policy.parameters()).detach().clone()
    critic = torch.nn.utils.parameters_to_vector(learner.critics.parameters()).detach().clone()
    learner.learn(env, total_steps=40, progress=False)  # 21 critic steps, all within the warm-up
    assert learner.critic_updates == 21 and learner.alpha == 1.0
    assert torch.equal(actor, torch.nn.utils.parameters_to_vector(learner.policy.parameters()))
    assert not torch.equal(critic, torch.nn.utils.parameters_to_vector(learner.critics.parameters()))
    learner.learn(env, total_steps=60, progress=False)  # past the warm-up: the actor and alpha move
    assert not torch.equal(actor, torch.nn.utils.parameters_to_vector(learner.policy.parameters()))
    assert learner.alpha != 1.0
    with pytest.raises(ValueError, match="SACConfig.actor_warmup_updates: expected an integer >= 0, got -1"):
        SACConfig(actor_warmup_updates=-1)


def test_loss_terms_join_the_actor_loss_a_zero_weight_one_trains_bitwise_as_none():
    runs = []
    for coef in (None, 0.0, 5.0):

        def terms(policy, coef=coef):
            return () if coef is None else (KLAnchor(copy.deepcopy(policy), coef=coef),)

        learner = small_sac(learning_starts=20, terms=terms)
        result = learner.learn(gym.make("Pendulum-v1"), total_steps=60, progress=False)
        runs.append((torch.nn.utils.parameters_to_vector(learner.policy.parameters()).detach(), result))
    assert torch.equal(runs[0][0], runs[1][0])
    assert not torch.equal(runs[0][0], runs[2][0])
    assert "loss_term/kl_anchor" in runs[2][1].updates[-1].values


class _Crash(RuntimeError):
    pass


def test_a_crashed_run_resumes_bitwise_as_the_uninterrupted_one(tmp_path):
    seen = []

    def train(ck, crash_at=None):
        learner = small_sac(learning_starts=30, buffer_size=500, seed=4)
        env = gym.make("Pendulum-v1")
        seen.clear()

        def callback(lr, metrics):
            seen.append(metrics.iteration)
            if metrics.iteration == crash_at:
                raise _Crash

        result = learner.learn(
            env,
            total_steps=260,
            progress=False,
            checkpoint_dir=ck,
            checkpoint_every=50,
            callback=callback,
            resume=True,
        )
        return learner, result

    with pytest.raises(_Crash):
        train(tmp_path / "ck", crash_at=175)  # after the checkpoint of iteration 150
    resumed, rb = train(tmp_path / "ck")
    assert seen[0] == 151  # it went on from the checkpoint, not from the start
    straight, ra = train(tmp_path / "other")
    for module in ("policy", "critics", "critic_target"):
        for p, q in zip(
            getattr(resumed, module).parameters(), getattr(straight, module).parameters(), strict=True
        ):
            assert torch.equal(p, q)
    assert torch.equal(resumed.log_alpha, straight.log_alpha)
    assert [u.values for u in ra.updates] == [u.values for u in rb.updates]
    assert np.array_equal(ra.curve.return_mean, rb.curve.return_mean)


def test_the_zoo_entry_builds_sb3_s_network_with_rl_zoo_settings_on_pendulum():
    learner = zoo.get("sac")(gym.make("Pendulum-v1"), 3)
    assert isinstance(learner, SAC) and learner.config.seed == 3
    assert learner.config.actor_learning_rate == 1e-3  # RL Baselines3 Zoo's Pendulum-v1 setting
    assert learner.policy.state_dependent_std
    assert zoo.get("sac")(gym.make("InvertedPendulum-v5"), 0).config.actor_learning_rate == 3e-4


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_learns_pendulum(seed):
    env = gym.make("Pendulum-v1")
    torch.manual_seed(seed)
    policy = TanhGaussianPolicy(
        env.observation_space,
        env.action_space,
        hidden_sizes=(64, 64),
        activation="relu",
        state_dependent_std=True,
    )
    config = SACConfig(
        actor_learning_rate=1e-3,
        critic_learning_rate=1e-3,
        alpha_learning_rate=1e-3,
        batch_size=128,
        critic_hidden_sizes=(64, 64),
        seed=seed,
    )
    learner = SAC(policy, config)
    learner.learn(env, total_steps=4000, progress=False)
    returns = evaluate(policy, gym.make("Pendulum-v1"), episodes=5, seed=100 + seed, deterministic=True)
    assert returns.mean > -400, returns.returns  # random: about -1200; swung up and held: about -150
