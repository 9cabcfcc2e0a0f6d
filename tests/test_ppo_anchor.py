"""PPO's KL penalty towards a frozen anchor policy (imitate-then-refine)."""

import copy

import gymnasium as gym
import pytest
import torch

import mbpg  # noqa: F401
from mbpg.learners.ppo import PPO, PPOConfig
from mbpg.policies import CategoricalMLPPolicy, GaussianMLPPolicy, TanhGaussianPolicy

CFG = PPOConfig(n_steps=128, batch_size=64, n_epochs=4, learning_rate=3e-3, seed=3)


def cartpole_policy(seed=0):
    torch.manual_seed(seed)
    env = gym.make("CartPole-v1")
    return CategoricalMLPPolicy(env.observation_space, env.action_space)


def params(module):
    return torch.nn.utils.parameters_to_vector(module.parameters()).detach().clone()


def anchor_kl(anchor, policy, obs):
    with torch.no_grad():
        return float(
            torch.distributions.kl_divergence(anchor.distribution(obs), policy.distribution(obs)).mean()
        )


def test_zero_coefficient_is_plain_ppo_bitwise():
    plain = PPO(cartpole_policy(), CFG)
    anchor = cartpole_policy(seed=5)
    anchored = PPO(cartpole_policy(), CFG, anchor_policy=anchor)  # the critic's init follows torch's seed
    plain.learn("CartPole-v1", total_steps=256, progress=False)
    res = anchored.learn("CartPole-v1", total_steps=256, progress=False)
    assert torch.equal(params(plain.policy), params(anchored.policy))
    assert torch.equal(params(plain.critic), params(anchored.critic))
    assert res.updates[-1].values["anchor_kl_coef"] == 0.0


def test_huge_coefficient_keeps_the_policy_near_the_anchor():
    # Imitate-then-refine: RL starts from the anchor itself. A strong pull keeps the policy on it,
    # while plain PPO from the same start drifts away (over seeds 0-3: pulled KL <= 5e-4, free >= 0.29).
    anchor = cartpole_policy(seed=1)
    with torch.no_grad():
        anchor.logits_net[-1].weight.mul_(30.0)  # a confident anchor, as behaviour cloning leaves one
    obs = torch.randn(512, 4, generator=torch.Generator().manual_seed(0))
    cfg = CFG
    pulled = PPO(
        copy.deepcopy(anchor), PPOConfig(**{**vars(cfg), "anchor_kl_coef": 1e3}), anchor_policy=anchor
    )
    free = PPO(copy.deepcopy(anchor), cfg)
    pulled.learn("CartPole-v1", total_steps=1024, progress=False)
    free.learn("CartPole-v1", total_steps=1024, progress=False)
    drift_free = anchor_kl(anchor, free.policy, obs)
    assert drift_free > 0.1
    assert anchor_kl(anchor, pulled.policy, obs) < 2e-3
    # The anchor itself is a frozen copy: untouched by training and by later edits of the original.
    assert all(not p.requires_grad for p in pulled.anchor.parameters())
    assert pulled.anchor is not anchor and torch.equal(params(pulled.anchor), params(anchor))


def test_coefficient_decays_and_is_checkpointed(tmp_path):
    cfg = PPOConfig(**{**vars(CFG), "n_epochs": 1, "anchor_kl_coef": 2.0, "anchor_kl_decay": 0.5})
    learner = PPO(cartpole_policy(), cfg, anchor_policy=cartpole_policy(seed=1))
    res = learner.learn("CartPole-v1", total_steps=384, progress=False)
    assert [u.values["anchor_kl_coef"] for u in res.updates] == [2.0, 1.0, 0.5]
    assert all(u.values["anchor_kl"] >= 0 for u in res.updates)
    assert learner.anchor_kl_coef == 0.25
    learner.save(tmp_path / "ck.pt")
    other = PPO(cartpole_policy(seed=7), cfg, anchor_policy=cartpole_policy(seed=8))
    other.load(tmp_path / "ck.pt")
    assert other.anchor_kl_coef == 0.25
    assert torch.equal(params(other.anchor), params(learner.anchor))
    with pytest.raises(ValueError, match="anchor policy but this learner has none"):
        PPO(cartpole_policy(), CFG).load(tmp_path / "ck.pt")


def test_gaussian_and_tanh_anchors_take_a_closed_form_kl():
    env = gym.make("Pendulum-v1")
    for cls in (GaussianMLPPolicy, TanhGaussianPolicy):
        torch.manual_seed(0)
        policy = cls(env.observation_space, env.action_space)
        anchor = copy.deepcopy(policy)
        cfg = PPOConfig(n_steps=64, batch_size=32, n_epochs=1, anchor_kl_coef=1.0)
        res = PPO(policy, cfg, anchor_policy=anchor).learn("Pendulum-v1", total_steps=64, progress=False)
        # On the first minibatch policy == anchor: the KL is exactly 0 there and small after one epoch.
        assert 0.0 <= res.updates[0].values["anchor_kl"] < 1e-2


def test_anchor_errors_name_the_problem():
    with pytest.raises(ValueError, match="anchor_kl_coef is 1.0 but no anchor_policy"):
        PPO(cartpole_policy(), PPOConfig(anchor_kl_coef=1.0))
    env = gym.make("Acrobot-v1")
    other = CategoricalMLPPolicy(env.observation_space, env.action_space)
    with pytest.raises(ValueError, match="anchor_policy.observation_space"):
        PPO(cartpole_policy(), PPOConfig(anchor_kl_coef=1.0), anchor_policy=other)
    with pytest.raises(ValueError, match="anchor_kl_coef"):
        PPOConfig(anchor_kl_coef=-1.0)
    with pytest.raises(ValueError, match="anchor_kl_decay"):
        PPOConfig(anchor_kl_decay=1.5)
