"""GAIL and AIRL (imitation.gail, imitation.airl, imitation.adversarial): known answers, the reward
replacement reaching the learner's update, bad input refused, and one slow imitation test."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from imitation import (
    AIRL,
    GAIL,
    AIRLConfig,
    Demonstrations,
    GAILConfig,
    RewardFunctionWrapper,
    collect_demonstrations,
    discriminator_loss,
    gail_reward,
)
from imitation.adversarial import Samples
from imitation.airl import airl_logits
from mbpg.learners import PPO, TRPO, PPOConfig, TRPOConfig
from mbpg.learners.base import BatchLearner
from mbpg.policies import CategoricalMLPPolicy, GaussianMLPPolicy
from mbpg.rollout import Sampler


class SetPointExpert:
    """A CartPole controller that balances the pole and holds the cart near ``x_ref`` (what a policy
    rewarded for surviving alone has no reason to do)."""

    name = "set-point"

    def __init__(self, env: gym.Env, x_ref: float = 0.0) -> None:
        self.observation_space, self.action_space, self.x_ref = env.observation_space, env.action_space, x_ref

    def act(self, obs, *, deterministic=False):
        o = np.asarray(obs)
        u = o[..., 2] * 10 + o[..., 3] * 2 + (o[..., 0] - self.x_ref) * 0.3 + o[..., 1] * 0.8
        return (u > 0).astype(np.int64)

    def reset(self) -> None:
        pass


@pytest.fixture(scope="module")
def cartpole():
    env = gym.make("CartPole-v1")
    demos = collect_demonstrations(SetPointExpert(env), env, episodes=2, seed=3)
    return env, demos


def small_ppo(env: gym.Env, seed: int = 0, **kw) -> PPO:
    policy = CategoricalMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(16,))
    return PPO(policy, PPOConfig(n_steps=64, batch_size=32, n_epochs=1, seed=seed, **kw))


# -- known answers ---------------------------------------------------------------------------------


def test_discriminator_loss_on_a_hand_built_batch():
    # D = sigmoid(l); expert D = (1/2, 3/4), policy D = (1/2, 1/4).
    le = torch.tensor([0.0, math.log(3.0)], dtype=torch.float64)
    lp = torch.tensor([0.0, -math.log(3.0)], dtype=torch.float64)
    expected = 0.5 * (-(math.log(0.5) + math.log(0.75)) / 2 - (math.log(0.5) + math.log(0.75)) / 2)
    assert float(discriminator_loss(le, lp)) == pytest.approx(expected, abs=1e-14)
    bce = torch.nn.functional.binary_cross_entropy_with_logits
    both = 0.5 * (bce(le, torch.ones(2, dtype=le.dtype)) + bce(lp, torch.zeros(2, dtype=lp.dtype)))
    assert float(discriminator_loss(le, lp)) == pytest.approx(float(both), abs=1e-14)
    # Unequal sides: each side's mean is weighted 1/2.
    one = torch.tensor([0.0], dtype=torch.float64)
    assert float(discriminator_loss(one, lp)) == pytest.approx(
        0.5 * (math.log(2) - (math.log(0.5) + math.log(0.75)) / 2)
    )


def test_gail_reward_formulas():
    d = torch.tensor([0.75, 0.5, 0.1], dtype=torch.float64)
    logits = torch.log(d) - torch.log1p(-d)
    np.testing.assert_allclose(gail_reward(logits, "positive"), -torch.log1p(-d), rtol=1e-13)
    np.testing.assert_allclose(gail_reward(logits, "logit"), torch.log(d) - torch.log1p(-d), rtol=1e-13)
    assert float(gail_reward(logits, "positive")[0]) == pytest.approx(math.log(4.0))
    assert bool((gail_reward(logits, "positive") > 0).all())
    with pytest.raises(ValueError, match="kind"):
        gail_reward(logits, "log")


def test_airl_logits_shaping_with_discount_and_terminal():
    g = torch.tensor([1.0, 1.0], dtype=torch.float64)
    h = torch.tensor([2.0, 2.0], dtype=torch.float64)
    h_next = torch.tensor([3.0, 3.0], dtype=torch.float64)
    term = torch.tensor([0.0, 1.0], dtype=torch.float64)
    logp = torch.tensor([-0.5, -0.5], dtype=torch.float64)
    f, logit = airl_logits(g, h, h_next, term, logp, 0.9)
    np.testing.assert_allclose(f, [1.0 + 0.9 * 3.0 - 2.0, 1.0 - 2.0], rtol=1e-14)
    np.testing.assert_allclose(logit, [1.7 + 0.5, -1.0 + 0.5], rtol=1e-14)
    # D = exp(f) / (exp(f) + pi): its logit is f - log pi.
    D = torch.exp(f) / (torch.exp(f) + torch.exp(logp))
    np.testing.assert_allclose(torch.sigmoid(logit), D, rtol=1e-13)


def test_airl_f_has_the_shaped_structure_and_reward_is_f_minus_log_pi(cartpole):
    env, demos = cartpole
    airl = AIRL(small_ppo(env), demos, AIRLConfig(discount=0.9, hidden_sizes=(8,)))
    h = airl.discriminator["h"]
    with torch.no_grad():  # h(s) = 2 everywhere: the shaping is (0.9 - 1) * 2 or, at a terminal step, -2
        for p in h.parameters():
            p.zero_()
        h[-1].bias.fill_(2.0)
    obs, act, _, next_obs, term = demos.transitions()
    term[:3] = [0.0, 1.0, 0.0]
    logp = airl._policy_log_probs(obs[:3], act[:3])
    s = Samples(obs[:3], act[:3], next_obs[:3], term[:3], logp)
    with torch.no_grad():
        f, logits = airl.f_and_logits(s)
        x = torch.cat([airl.encoder.observations(s.obs), airl.encoder.actions(s.actions)], dim=1)
        g = airl.discriminator["g"](x).squeeze(-1)
    np.testing.assert_allclose(f, g + torch.tensor([-0.2, -2.0, -0.2], dtype=g.dtype), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(logits, f - torch.as_tensor(logp, dtype=f.dtype), rtol=1e-6, atol=1e-6)
    np.testing.assert_allclose(airl.reward_from_logits(logits), logits)
    # The recovered rewards: g alone, and the shaped f (frozen copies, numpy in and out).
    np.testing.assert_allclose(
        airl.reward_function("g")(s.obs, s.actions, s.next_obs, s.terminated), g, rtol=1e-6
    )
    np.testing.assert_allclose(
        airl.reward_function("f")(s.obs, s.actions, s.next_obs, s.terminated), f, rtol=1e-6
    )
    assert airl.config.discount == 0.9
    assert AIRL(small_ppo(env), demos).config.discount == 0.99  # the learner's


def test_airl_state_only_reward_ignores_the_action(cartpole):
    env, demos = cartpole
    airl = AIRL(small_ppo(env), demos, AIRLConfig(state_only=True, hidden_sizes=(8,)))
    obs = demos.observations[:5]
    r = airl.reward_function("g")
    np.testing.assert_array_equal(r(obs, np.zeros(5), obs, np.zeros(5)), r(obs, np.ones(5), obs, np.zeros(5)))


class RecordingLearner(BatchLearner):
    """An on-policy learner that only records the batches its update is given."""

    name = "Recording"
    config_class = PPOConfig

    def __init__(self, policy, config) -> None:
        super().__init__(policy, config)
        self.seen: list = []

    def collect(self, sampler):
        return sampler.sample(self._policy, steps=self.config.batch_steps)

    def update(self, batch):
        self.seen.append(batch)
        return {"recorded": 1.0}


def test_reward_replacement_reaches_the_learners_update(cartpole):
    env, demos = cartpole
    policy = CategoricalMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(16,))
    inner = RecordingLearner(policy, PPOConfig(n_steps=100, num_envs=2, seed=1))
    gail = GAIL(inner, demos, GAILConfig(hidden_sizes=(8,), discriminator_steps=2, batch_size=16))
    result = gail.learn("CartPole-v1", total_steps=400, progress=False)
    assert len(inner.seen) == 2 and inner.iteration == 2 and inner.total_steps == result.total_steps
    batch = inner.seen[-1]
    # The update saw the discriminator's reward -log(1 - D(s, a)) = softplus(logit) of its own
    # (post-step) discriminator at valid steps, 0 elsewhere; everything else is the sampler's batch.
    flat = Samples(
        batch.obs.reshape(200, 4),
        batch.actions.reshape(200),
        batch.next_obs.reshape(200, 4),
        np.zeros(200),
        np.zeros(200),
    )
    with torch.no_grad():
        expected = torch.nn.functional.softplus(gail.logits(flat)).double().numpy().reshape(100, 2)
    np.testing.assert_allclose(batch.rewards, np.where(batch.valid, expected, 0.0), rtol=1e-6)
    assert not np.all(batch.rewards == 1.0)  # CartPole's own reward is 1 at every step
    # The training curve keeps the environment's returns (CartPole: the episode lengths).
    np.testing.assert_array_equal(batch.episode_returns, batch.episode_lengths)
    assert {"recorded", "discriminator_loss", "expert_accuracy", "discriminator_reward_mean"} <= set(
        result.updates[-1].values
    )


@pytest.mark.parametrize("make", ["ppo", "trpo"])
def test_ppo_and_trpo_update_on_the_discriminator_reward(cartpole, make, monkeypatch):
    env, demos = cartpole
    policy = CategoricalMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(16,))
    if make == "ppo":
        learner = PPO(policy, PPOConfig(n_steps=64, batch_size=32, n_epochs=1, seed=0))
    else:
        learner = TRPO(policy, TRPOConfig(n_steps=64, seed=0))
    seen = []
    original = learner.update

    def spy(batch):
        seen.append(batch.rewards.copy())
        return original(batch)

    monkeypatch.setattr(learner, "update", spy)
    airl = AIRL(learner, demos, AIRLConfig(hidden_sizes=(8,), discriminator_steps=1, batch_size=16))
    before = [p.detach().clone() for p in policy.parameters()]
    airl.learn("CartPole-v1", total_steps=128, progress=False)
    assert len(seen) == 2 and not np.allclose(seen[-1], 1.0)
    assert any(not torch.equal(a, b) for a, b in zip(before, policy.parameters(), strict=True))
    assert learner.iteration == airl.iteration == 2


def test_checkpoint_round_trip(cartpole, tmp_path):
    env, demos = cartpole
    gail = GAIL(small_ppo(env), demos, GAILConfig(hidden_sizes=(8,), discriminator_steps=1, batch_size=16))
    gail.learn("CartPole-v1", total_steps=64, progress=False)
    path = gail.save(tmp_path / "gail.pt")
    other = GAIL(small_ppo(env), demos, GAILConfig(hidden_sizes=(8,), discriminator_steps=1, batch_size=16))
    other.load(path)
    for a, b in zip(gail.discriminator.parameters(), other.discriminator.parameters(), strict=True):
        assert torch.equal(a, b)
    assert other.learner.iteration == 1 and other.iteration == 1
    for a, b in zip(gail.learner.critic.parameters(), other.learner.critic.parameters(), strict=True):
        assert torch.equal(a, b)


def test_reward_function_wrapper_replaces_the_reward(cartpole):
    env, demos = cartpole
    airl = AIRL(small_ppo(env), demos, AIRLConfig(hidden_sizes=(8,)))
    fn = airl.reward_function("f")
    wrapped = RewardFunctionWrapper(gym.make("CartPole-v1"), fn)
    obs, _ = wrapped.reset(seed=0)
    nxt, r, term, _, info = wrapped.step(1)
    assert info["env_reward"] == 1.0
    assert r == pytest.approx(float(fn(obs[None], np.array([1]), nxt[None], np.array([float(term)]))[0]))
    with pytest.raises(TypeError, match="reward_fn"):
        RewardFunctionWrapper(gym.make("CartPole-v1"), 3.0)


# -- bad input --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("cls", "kwargs", "field"),
    [
        (GAILConfig, {"reward": "log"}, "GAILConfig.reward"),
        (GAILConfig, {"batch_size": 0}, "GAILConfig.batch_size"),
        (GAILConfig, {"discriminator_steps": 1.5}, "GAILConfig.discriminator_steps"),
        (GAILConfig, {"learning_rate": -1.0}, "GAILConfig.learning_rate"),
        (GAILConfig, {"hidden_sizes": [64]}, "GAILConfig.hidden_sizes"),
        (GAILConfig, {"weight_decay": float("nan")}, "GAILConfig.weight_decay"),
        (GAILConfig, {"seed": -1}, "GAILConfig.seed"),
        (AIRLConfig, {"discount": 1.5}, "AIRLConfig.discount"),
        (AIRLConfig, {"state_only": 1}, "AIRLConfig.state_only"),
        (AIRLConfig, {"num_envs": 0}, "AIRLConfig.num_envs"),
    ],
)
def test_config_refuses_bad_values_naming_the_field(cls, kwargs, field):
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        cls(**kwargs)


def test_configs_are_frozen():
    with pytest.raises(dataclasses.FrozenInstanceError):
        GAILConfig().reward = "logit"


def test_bad_learners_and_demonstrations_refused(cartpole):
    env, demos = cartpole
    from mbpg.learners import DDPG, DDPGConfig
    from mbpg.policies import DeterministicMLPPolicy

    pend = gym.make("Pendulum-v1")
    ddpg = DDPG(DeterministicMLPPolicy(pend.observation_space, pend.action_space), DDPGConfig())
    pend_demos = collect_demonstrations(
        GaussianMLPPolicy(pend.observation_space, pend.action_space), pend, episodes=1, seed=0
    )
    with pytest.raises(TypeError, match="on-policy"):
        GAIL(ddpg, pend_demos)
    with pytest.raises(TypeError, match="learner"):
        GAIL(object(), demos)
    with pytest.raises(TypeError, match="demonstrations"):
        GAIL(small_ppo(env), demos.observations)
    with pytest.raises(ValueError, match="do not fit"):
        AIRL(small_ppo(env), pend_demos)
    with pytest.raises(ValueError, match=r"GAILConfig\.num_envs"):
        GAIL(small_ppo(env), demos, GAILConfig(num_envs=2))
    with pytest.raises(TypeError, match="config"):
        GAIL(small_ppo(env), demos, AIRLConfig())
    with pytest.raises(ValueError, match="expert_logits"):
        discriminator_loss(torch.zeros(0), torch.zeros(2))


def test_one_step_truncated_demonstrations_refused(cartpole):
    env, demos = cartpole
    one = Demonstrations(
        demos.observations[:1],
        demos.actions[:1],
        demos.rewards[:1],
        np.array([1]),
        np.array([False]),
        demos.observation_space,
        demos.action_space,
    )
    with pytest.raises(ValueError, match="next observation"):
        GAIL(small_ppo(env), one)


# -- learning -----------------------------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_gail_imitates_a_controller_on_cartpole(seed):
    """GAIL with PPO from 4 demonstrations of a balancing controller reaches >= 400 of its 500.

    CartPole's own reward is 1 per step, and GAIL's default reward -log(1 - D) is positive too
    (a survival bonus): this checks that the loop learns, not that the policy copies the expert's
    way of balancing (that one also holds the cart near x = 1; in the runs tried, GAIL's policies did
    so at some updates and not at others, so that is not asserted).
    """
    env = gym.make("CartPole-v1")
    demos = collect_demonstrations(SetPointExpert(env, x_ref=1.0), env, episodes=4, seed=1)
    policy = CategoricalMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(64, 64))
    ppo = PPO(policy, PPOConfig(n_steps=512, batch_size=64, n_epochs=10, seed=seed, learning_rate=1e-3))
    GAIL(ppo, demos).learn("CartPole-v1", total_steps=20_000, progress=False)
    mine = collect_demonstrations(policy, "CartPole-v1", episodes=5, seed=50)
    assert mine.episode_returns().mean() >= 400


def test_sampler_batches_keep_their_shape_through_rewards(cartpole):
    env, demos = cartpole
    gail = GAIL(small_ppo(env), demos, GAILConfig(hidden_sizes=(8,)))
    sampler = Sampler("CartPole-v1", num_envs=1, seed=0)
    batch = sampler.sample(gail.policy, steps=10)
    r = gail.rewards(batch)
    assert r.shape == batch.rewards.shape and r.dtype == np.float64 and np.all(r[batch.valid] > 0)


# -- the imitation step of the imitate-then-refine pipeline --------------------------------------------


def test_imitate_refine_config_refuses_an_unknown_imitation():
    from pipelines.imitate_refine import ImitateRefineConfig

    with pytest.raises(ValueError, match=r"ImitateRefineConfig\.imitation: expected one of"):
        ImitateRefineConfig(imitation="dagger")
    with pytest.raises(ValueError, match=r"ImitateRefineConfig\.imitation_steps"):
        ImitateRefineConfig(imitation="gail", imitation_steps=0)


def test_imitate_refine_refuses_gail_with_an_off_policy_refiner_in_one_line(tmp_path, capsys):
    from pipelines.cli import main as mbpg_main

    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:
        mbpg_main(
            [
                "imitate-refine",
                "--imitation",
                "airl",
                "--refiner",
                "td3",
                "--out",
                str(out),
                "--runner",
                "serial",
                "--quiet",
            ]
        )
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("mbpg: error: ImitateRefineConfig.imitation: 'airl'") and "\n" not in err, err
    assert "on-policy refiner" in err and not out.exists()


def test_imitate_refine_with_gail_as_the_imitation_step(tmp_path, monkeypatch):
    import pipelines.imitate_refine as ir

    calls = []
    original = ir.GAIL.learn

    def counting(self, env, **kw):
        calls.append(kw["total_steps"])
        return original(self, env, **kw)

    monkeypatch.setattr(ir.GAIL, "learn", counting)
    cfg = ir.ImitateRefineConfig(demo_episodes=1, imitation="gail", imitation_steps=128)
    result = ir.run_imitate_refine(
        tmp_path, budget=256, seeds=(0,), eval_episodes=1, config=cfg, runner="serial", progress=False
    )
    assert calls == [128, 128]  # the imitation step of "BC alone" and of "BC then RL"
    assert result.paths["summary"].is_file()
    assert set(result.comparison.entries) >= {ir.SCRATCH, ir.BC_ALONE, ir.BC_RL}
