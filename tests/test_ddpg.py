"""DDPG and TD3: bad input at construction, starting from a trained actor, transitions put in, the
anchor term towards a cloned actor."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import mbpg  # noqa: F401
from mbpg.learners import DDPG, TD3, DDPGConfig, SquaredDistanceAnchor, TD3Config
from mbpg.policies import CategoricalMLPPolicy, DeterministicMLPPolicy


def pendulum_td3(**kwargs):
    env = gym.make("Pendulum-v1")
    torch.manual_seed(0)
    policy = DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(16,))
    cfg = TD3Config(batch_size=16, critic_hidden_sizes=(16,), **kwargs)
    return TD3(policy, cfg), policy


def params(module):
    return torch.nn.utils.parameters_to_vector(module.parameters()).detach().clone()


def test_spaces_that_do_not_fit_are_refused_at_construction_naming_what_fits():
    cartpole = gym.make("CartPole-v1")
    with pytest.raises(TypeError, match="DDPG: needs a DeterministicPolicy.*got CategoricalMLPPolicy"):
        DDPG(CategoricalMLPPolicy(cartpole.observation_space, cartpole.action_space))
    unbounded = spaces.Box(-np.inf, np.inf, shape=(1,))
    policy = DeterministicMLPPolicy(spaces.Box(-1, 1, shape=(3,)), unbounded)
    with pytest.raises(TypeError, match="TD3: needs a Box action space with finite bounds.*PPO, A2C or TRPO"):
        TD3(policy)
    with pytest.raises(ValueError, match="DDPGConfig.warmup_actions: expected one of"):
        DDPGConfig(warmup_actions="expert")
    with pytest.raises(ValueError, match="DDPGConfig.actor_warmup_updates: expected a value >= 0"):
        DDPGConfig(actor_warmup_updates=-1)


def test_policy_warmup_acts_with_the_policy_and_the_actor_waits_for_the_critic():
    learner, policy = pendulum_td3(
        learning_starts=64, warmup_actions="policy", actor_warmup_updates=40, noise_std=1e-6
    )
    before = params(policy)
    batch = learner.collect(mbpg.rollout.Sampler("Pendulum-v1", seed=0))
    # Before learning_starts the behaviour is the policy (noise 1e-6 of the half-range), not uniform.
    with torch.no_grad():
        mu = policy(torch.as_tensor(batch.obs.reshape(-1, 3), dtype=torch.float32)).numpy()
    np.testing.assert_allclose(batch.actions.reshape(-1, 1), mu, atol=1e-4)
    critic_before = params(learner.critics)
    learner.learn("Pendulum-v1", total_steps=64 + 16 + 40, progress=False)
    # One critic step per environment step from step 64 on, about 57 by step 120: past the 40 the
    # actor waits for, so it has moved (that it does not move before is the run below).
    assert learner.critic_updates > 40
    assert not torch.equal(params(learner.critics), critic_before)
    assert not torch.equal(params(policy), before)
    waiting, _ = pendulum_td3(learning_starts=64, warmup_actions="policy", actor_warmup_updates=10_000)
    actor_before, target_before = params(waiting.policy), params(waiting.critic_target)
    waiting.learn("Pendulum-v1", total_steps=200, progress=False)
    assert waiting.critic_updates > 0 and torch.equal(params(waiting.policy), actor_before)
    assert not torch.equal(params(waiting.critic_target), target_before)  # the targets follow the critics


def test_uniform_warmup_is_the_default():
    learner, policy = pendulum_td3(learning_starts=64)
    batch = learner.collect(mbpg.rollout.Sampler("Pendulum-v1", seed=0))
    with torch.no_grad():
        mu = policy(torch.as_tensor(batch.obs.reshape(-1, 3), dtype=torch.float32)).numpy()
    assert np.abs(batch.actions.reshape(-1, 1) - mu).max() > 0.5  # uniform on [-2, 2], not mu(s)


def test_add_transitions_fills_the_buffer_without_counting_steps():
    learner, _ = pendulum_td3()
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


def _anchored(coef, **kwargs):
    env = gym.make("Pendulum-v1")
    torch.manual_seed(0)
    policy = DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(16,))
    cfg = TD3Config(batch_size=16, critic_hidden_sizes=(16,), learning_starts=50)
    terms = [SquaredDistanceAnchor(policy, coef=coef, **kwargs)] if coef > 0 else []
    return TD3(policy, cfg, loss_terms=terms)


def _distance_to_start(learner, start):
    obs = torch.as_tensor(np.random.default_rng(0).uniform(-1, 1, (256, 3)), dtype=torch.float32)
    with torch.no_grad():
        return float(((learner.policy(obs) - start(obs)) ** 2).mean())


def test_the_anchor_term_holds_the_actor_near_the_frozen_copy_and_decays():
    import copy

    free, anchored = _anchored(0.0), _anchored(50.0, decay=0.99)
    start = copy.deepcopy(free.policy)
    free.learn("Pendulum-v1", total_steps=400, progress=False)
    res = anchored.learn("Pendulum-v1", total_steps=400, progress=False)
    assert _distance_to_start(anchored, start) < 0.2 * _distance_to_start(free, start)
    key = "loss_term/squared_distance_anchor/coef"
    coefs = [u.values[key] for u in res.updates if key in u.values]
    assert coefs[0] == 50.0 and coefs[1] == pytest.approx(50.0 * 0.99)
    (term,) = anchored.loss_terms
    assert term.coef == pytest.approx(50.0 * 0.99 ** len(coefs))
    # The anchor is a frozen copy, not the trained policy itself.
    assert term.anchor is not anchored.policy and not any(p.requires_grad for p in term.anchor.parameters())


def test_a_zero_weight_anchor_trains_bitwise_as_no_anchor():
    env = gym.make("Pendulum-v1")
    runs = []
    for anchor in (False, True):
        torch.manual_seed(0)
        policy = DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(16,))
        cfg = TD3Config(batch_size=16, critic_hidden_sizes=(16,), learning_starts=50)
        terms = [SquaredDistanceAnchor(policy, coef=0.0)] if anchor else []
        learner = TD3(policy, cfg, loss_terms=terms)
        learner.learn("Pendulum-v1", total_steps=200, progress=False)
        runs.append(params(learner.policy))
    assert torch.equal(runs[0], runs[1])


def test_anchor_errors_and_checkpoints(tmp_path):
    env = gym.make("Pendulum-v1")
    policy = DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(16,))
    with pytest.raises(
        TypeError, match="anchor_policy expected a DeterministicPolicy, got CategoricalMLPPolicy"
    ):
        cartpole = gym.make("CartPole-v1")
        SquaredDistanceAnchor(
            CategoricalMLPPolicy(cartpole.observation_space, cartpole.action_space), coef=1.0
        )
    other = DeterministicMLPPolicy(spaces.Box(-1, 1, shape=(4,)), env.action_space)
    with pytest.raises(ValueError, match="anchor_policy.observation_space"):
        TD3(policy, loss_terms=[SquaredDistanceAnchor(other, coef=1.0)])
    with pytest.raises(ValueError, match="decay expected a value in"):
        SquaredDistanceAnchor(policy, coef=1.0, decay=1.5)
    learner = _anchored(5.0, decay=0.9)
    learner.learn("Pendulum-v1", total_steps=120, progress=False)
    learner.save(tmp_path / "td3.pt")
    again = _anchored(5.0, decay=0.9)
    again.load(tmp_path / "td3.pt")
    assert again.loss_terms[0].coef == learner.loss_terms[0].coef < 5.0
    assert torch.equal(params(again.loss_terms[0].anchor), params(learner.loss_terms[0].anchor))
    plain = _anchored(0.0)
    plain.learn("Pendulum-v1", total_steps=60, progress=False)
    before = (params(plain.policy), params(plain.critics), plain.total_steps, plain.buffer.size)
    with pytest.raises(
        ValueError,
        match=r"TD3: the checkpoint's loss terms are \['squared_distance_anchor' "
        r"\(SquaredDistanceAnchor\)\], this TD3 learner's are none",
    ):
        plain.load(tmp_path / "td3.pt")
    # Refused part-way: the learner is as it was (policy, critics, counters, buffer).
    assert torch.equal(params(plain.policy), before[0]) and torch.equal(params(plain.critics), before[1])
    assert (plain.total_steps, plain.buffer.size) == before[2:]


def test_shared_step_mechanics_actor_only_backward_polyak_and_replay_rows():
    from mbpg.learners.replay import ReplayBuffer, actor_backward, parameter_pairs, polyak_update

    learner, policy = pendulum_td3()
    obs = torch.randn(8, 3)
    loss = -learner.critics[0](obs, policy(obs)).mean()
    expected = torch.autograd.grad(loss, list(policy.parameters()), retain_graph=True)
    actor_backward(loss, learner._actor_parameters)
    for p, g in zip(policy.parameters(), expected, strict=True):
        torch.testing.assert_close(p.grad, g)
    assert all(p.grad is None for p in learner.critics.parameters())  # no critic weight gradients
    net, target = torch.nn.Linear(2, 2), torch.nn.Linear(2, 2)
    before = [t.detach().clone() for t in target.parameters()]
    polyak_update(parameter_pairs((net, target)), 0.1)
    for b, p, t in zip(before, net.parameters(), target.parameters(), strict=True):
        torch.testing.assert_close(t, 0.9 * b + 0.1 * p.detach())
    buffer = ReplayBuffer(4, (3,), 1)
    rows = np.arange(15, dtype=np.float64).reshape(5, 3)
    buffer.add(rows, rows[:, :1], rows[:, 0], rows + 1, np.zeros(5))  # 5 rows into 4: the oldest dropped
    obs_b, act_b, rew_b, nxt_b, _ = buffer.sample(32, np.random.default_rng(0))
    assert {tuple(r) for r in obs_b.tolist()} <= {tuple(r) for r in rows[1:].tolist()}
    torch.testing.assert_close(nxt_b, obs_b + 1)
    torch.testing.assert_close(rew_b, obs_b[:, 0])
    assert obs_b.dtype == torch.float32 and len(buffer.state()["obs"]) == 4
