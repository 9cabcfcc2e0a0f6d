"""DynaPG (MBPO-style Dyna): config and construction errors, the real/model mixture, divergence cuts,
real-step counting, checkpoints that continue identically, the learned reward and termination, and
(slow) learning Pendulum-v1."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch

from mbpg import zoo
from mbpg.learners.base import flat_parameters
from mbpg.learners.ddpg import TD3, TD3Config
from mbpg.learners.dyna import DynaPG, DynaPGConfig, branched_rollouts, default_inner_learner
from mbpg.learners.pets import pendulum_observation_reward
from mbpg.learners.ppo import PPO, PPOConfig
from mbpg.learners.replay import MixedReplay, ReplayBuffer
from mbpg.learners.sac import SAC
from mbpg.policies import DeterministicMLPPolicy, GaussianMLPPolicy
from mbpg.rollout import evaluate
from tests.toy_envs import BoundedDriftEnv

TINY = DynaPGConfig(
    model_train_freq=50,
    fit_epochs=2,
    ensemble_size=2,
    hidden_sizes=(16,),
    rollouts_per_step=8,
    model_buffer_size=5000,
)


def make(
    config: DynaPGConfig = TINY,
    *,
    seed: int = 0,
    model=None,
    reward_fn=pendulum_observation_reward,
    env_id: str = "Pendulum-v1",
    termination_fn=None,
    learn_termination: bool = False,
    **inner_kwargs,
) -> DynaPG:
    env = gym.make(env_id)
    torch.manual_seed(seed)  # the networks' initialisation (the test may seed; the library never does)
    policy = DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(16,))
    options = dict(learning_starts=50, batch_size=32, critic_hidden_sizes=(16,), seed=seed)
    options.update(inner_kwargs)
    inner = TD3(policy, TD3Config(**options))
    config = dataclasses.replace(config, seed=seed)
    return DynaPG(
        inner,
        reward_fn=reward_fn,
        termination_fn=termination_fn,
        learn_termination=learn_termination,
        model=model,
        config=config,
    )


class RiggedEnsemble:
    """An 'ensemble' whose every member multiplies the observation by ``factor`` (NaN if None)."""

    ensemble_size = 3
    action_dim = 1

    def __init__(self, factor: float | None) -> None:
        self.factor = factor
        self.fitted = torch.tensor(False)
        self.fits = 0

    def fit(self, transitions, *, epochs, holdout_fraction, seed):
        from mbpg.models.learned import FitMetrics

        self.fitted = torch.tensor(True)
        self.fits += 1
        return FitMetrics(0.0, 0.0, 0.0, 1, 1.0, False)

    def step_members(self, obs, actions, members):
        assert members.shape == (len(obs),) and members.min() >= 0 and members.max() < 3
        if self.factor is None:
            return np.full_like(obs, np.nan)
        return obs * self.factor

    def state_dict(self):
        return {"fitted": self.fitted.clone()}

    def load_state_dict(self, state):
        self.fitted = state["fitted"].clone()


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("rollout_length", 0),
        ("rollouts_per_step", 1.5),
        ("real_ratio", 1.5),
        ("state_bound", float("inf")),
        ("range_multiple", -1.0),
        ("holdout_fraction", 0.0),
        ("hidden_sizes", ()),
        ("rollout_noise", float("nan")),
    ],
)
def test_config_errors_name_the_field(field, value):
    with pytest.raises(ValueError, match=f"DynaPGConfig.{field}"):
        DynaPGConfig(**{field: value})


def test_construction_errors_name_what_fits():
    env = gym.make("Pendulum-v1")
    ppo = PPO(GaussianMLPPolicy(env.observation_space, env.action_space), PPOConfig(n_steps=64))
    with pytest.raises(TypeError, match="SAC, DDPG or TD3.*got PPO.*ModelEnv"):
        DynaPG(ppo, reward_fn=pendulum_observation_reward)
    policy = DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(8,))
    with pytest.raises(ValueError, match="train_freq"):
        DynaPG(TD3(policy, TD3Config(train_freq=2)), reward_fn=pendulum_observation_reward)
    with pytest.raises(TypeError, match=r"reward_fn: expected a function reward_fn\(obs.*next_obs.*\(o, a\)"):
        DynaPG(TD3(policy), reward_fn=lambda o, a: o[:, 0])
    with pytest.raises(TypeError, match="reward_fn: expected None"):
        DynaPG(TD3(policy), reward_fn=3.0)
    with pytest.raises(ValueError, match="learn_termination: expected False when termination_fn"):
        DynaPG(
            TD3(policy), reward_fn=None, termination_fn=lambda o, a, n: o[:, 0] > 1, learn_termination=True
        )
    with pytest.raises(TypeError, match="model: expected an ensemble with predict_reward=True"):
        DynaPG(TD3(policy), reward_fn=None, model=RiggedEnsemble(1.0))
    learned = DynaPG(TD3(policy), reward_fn=None, learn_termination=True)
    assert learned.model.predict_reward and learned.model.predict_termination
    with pytest.raises(TypeError, match="config"):
        DynaPG(TD3(policy), reward_fn=pendulum_observation_reward, config={"real_ratio": 0.5})
    with pytest.raises(TypeError, match="model"):
        DynaPG(TD3(policy), reward_fn=pendulum_observation_reward, model=object())


def test_the_default_inner_learner_is_sac_for_a_bounded_box():
    env = gym.make("Pendulum-v1")
    inner = default_inner_learner(env.observation_space, env.action_space, seed=3, gradient_steps=20)
    assert isinstance(inner, SAC) and inner.config.gradient_steps == 20 and inner.config.seed == 3
    assert inner.policy.state_dependent_std
    assert isinstance(zoo.get("dyna")(env, 0).inner, SAC)  # the zoo's MBPO
    with pytest.raises(TypeError, match="action_space: DynaPG's inner learners.*finite bounds.*ModelEnv"):
        default_inner_learner(env.observation_space, gym.spaces.Discrete(3), seed=0)
    with pytest.raises(TypeError, match="action_space: .*finite bounds"):
        default_inner_learner(env.observation_space, gym.spaces.Box(-np.inf, np.inf, (1,)), seed=0)


def make_sac(seed: int = 0, **inner_options) -> DynaPG:
    env = gym.make("Pendulum-v1")
    torch.manual_seed(seed)
    options = dict(learning_starts=50, batch_size=32, gradient_steps=2, **inner_options)
    inner = default_inner_learner(
        env.observation_space, env.action_space, seed=seed, hidden_sizes=(16,), **options
    )
    return DynaPG(inner, reward_fn=pendulum_observation_reward, config=dataclasses.replace(TINY, seed=seed))


def test_sac_inside_trains_on_model_rollouts_sampled_from_its_policy_and_resumes(tmp_path):
    learner = make_sac()
    result = learner.learn(gym.make("Pendulum-v1"), total_steps=80, progress=False)
    # fitted at step 50; rollouts after each real step from 50 on, actions in the box
    assert learner.fit_count == 1 and learner.model_buffer.size == 31 * TINY.rollouts_per_step
    actions = learner.model_buffer.actions[: learner.model_buffer.size]
    assert np.all(np.abs(actions) <= 2.0) and np.std(actions) > 0.05  # sampled, not the mode alone
    assert learner.inner.critic_updates == 31 * 2 and "alpha" in result.updates[-1].values
    learner.save(tmp_path / "ck.pt")
    restored = make_sac(seed=5)
    restored.load(tmp_path / "ck.pt", config="checkpoint")
    for lr in (learner, restored):
        lr.learn(gym.make("Pendulum-v1"), total_steps=30, progress=False)
    assert torch.equal(flat_parameters(learner.policy), flat_parameters(restored.policy))
    assert torch.equal(learner.inner.log_alpha, restored.inner.log_alpha)
    np.testing.assert_array_equal(learner.model_buffer.actions, restored.model_buffer.actions)


def test_mixed_replay_draws_the_real_ratio():
    real, model = ReplayBuffer(100, (1,), 1), ReplayBuffer(100, (1,), 1)
    z = np.zeros((50, 1))
    real.add(z, z, np.ones(50), z, np.zeros(50))
    mixed = MixedReplay(real, model, real_ratio=0.25)
    rng = np.random.default_rng(0)
    # Empty model buffer: every row real.
    assert mixed.sample(40, rng)[2].sum() == 40
    model.add(z, z, np.zeros(50), z, np.zeros(50))
    rewards = mixed.sample(40, rng)[2]
    assert rewards.shape == (40,) and rewards.sum() == 10  # round(0.25 * 40) real rows
    assert mixed.size == 50


def test_branched_rollouts_cut_a_diverging_row_at_its_last_valid_step():
    starts = np.array([[1.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.5, 0.0, 0.0]])
    roll = branched_rollouts(
        RiggedEnsemble(10.0),
        starts,
        lambda obs: np.zeros((len(obs), 1)),
        length=4,
        reward_fn=pendulum_observation_reward,
        termination_fn=None,
        lower=np.full(3, -50.0),
        upper=np.full(3, 50.0),
        rng=np.random.default_rng(0),
    )
    # Row 1: 10 (valid), 100 (cut). Row 3: 30, 300 (cut). Row 0.5: 5, 50 (valid), 500 (cut).
    assert roll.started == 3 and roll.diverged == 3
    np.testing.assert_array_equal(np.sort(roll.next_obs[:, 0]), [5.0, 10.0, 30.0, 50.0])
    np.testing.assert_array_equal(np.sort(roll.obs[:, 0]), [0.5, 1.0, 3.0, 5.0])
    assert np.all(np.isfinite(roll.rewards)) and not roll.terminated.any()


def test_branched_rollouts_stop_terminated_rows():
    roll = branched_rollouts(
        RiggedEnsemble(1.0),
        np.ones((4, 3)),
        lambda obs: np.zeros((len(obs), 1)),
        length=5,
        reward_fn=pendulum_observation_reward,
        termination_fn=lambda o, a, n: np.ones(len(o), dtype=bool),
        lower=np.full(3, -2.0),
        upper=np.full(3, 2.0),
        rng=np.random.default_rng(0),
    )
    assert len(roll.rewards) == 4 and roll.terminated.all() and roll.diverged == 0


@pytest.mark.parametrize("factor", [None, 1e7])
def test_a_diverging_model_is_flagged_and_never_trained_on(factor):
    learner = make(model=RiggedEnsemble(factor), gradient_steps=1)
    result = learner.learn(gym.make("Pendulum-v1"), total_steps=80, progress=False)
    # Fitted at step 50, rollouts from then on: every row diverges at its first model step.
    assert learner.model.fits == 1
    assert learner.diverged_total == 31 * TINY.rollouts_per_step
    assert result.updates[-1].values["model_diverged"] == TINY.rollouts_per_step
    assert learner.model_buffer.size == 0
    assert all(np.isfinite(u.values.get("critic_loss", 0.0)) for u in result.updates)


def test_range_multiple_cuts_rows_leaving_the_data_range():
    # x 1.5 breaks Pendulum's data range |cos|, |sin| <= 1 by more than a width only from |x| > 2
    # (range_multiple 0.25 of a width 2 allows [-1.5, 1.5] for cos and sin).
    config = dataclasses.replace(TINY, range_multiple=0.25, rollout_length=3)
    learner = make(config, model=RiggedEnsemble(1.5), gradient_steps=1)
    learner.learn(gym.make("Pendulum-v1"), total_steps=60, progress=False)
    assert learner.diverged_total > 0
    size = learner.model_buffer.size
    stored = learner.model_buffer.next_obs[:size]
    assert np.all(stored >= learner.lower - 1e-6) and np.all(stored <= learner.upper + 1e-6)


def test_counts_real_steps_only():
    learner = make(gradient_steps=1)
    result = learner.learn(gym.make("Pendulum-v1"), total_steps=210, progress=False)
    assert learner.total_steps == 210 and result.updates[-1].steps == 210 and len(result.updates) == 210
    assert list(result.curve.steps) == [200]  # the curve: the one episode finished (200 steps)
    assert len(learner.transitions) == 210 and learner.inner.buffer.real.size == 210
    assert learner.inner.total_steps == 210
    # Fitted at steps 50, 100, 150, 200; rollouts (length 1) after each of the 161 real steps from 50 on.
    assert learner.fit_count == 4 and learner.diverged_total == 0
    assert learner.model_buffer.size == 161 * TINY.rollouts_per_step
    assert result.updates[-1].values["model_rollout_transitions"] == TINY.rollouts_per_step


def test_training_continues_identically_after_a_load(tmp_path):
    def fresh_env():
        return gym.make("Pendulum-v1")

    original = make(gradient_steps=2)
    original.learn(fresh_env(), total_steps=80, progress=False)
    original.save(tmp_path / "ck.pt")
    restored = make(seed=5, gradient_steps=1)  # another seed and UTD: everything comes from the file
    restored.load(tmp_path / "ck.pt", config="checkpoint")
    assert restored.inner.config.gradient_steps == 2 and restored.config.seed == 0
    original.learn(fresh_env(), total_steps=40, progress=False)
    restored.learn(fresh_env(), total_steps=40, progress=False)
    assert torch.equal(flat_parameters(original.policy), flat_parameters(restored.policy))
    assert torch.equal(flat_parameters(original.inner.critics), flat_parameters(restored.inner.critics))
    assert torch.equal(flat_parameters(original.model), flat_parameters(restored.model))
    np.testing.assert_array_equal(original.model_buffer.obs, restored.model_buffer.obs)
    assert original.total_steps == restored.total_steps == 120
    assert original.fit_count == restored.fit_count == 2


def test_same_seed_same_parameters():
    a, b = make(gradient_steps=1), make(gradient_steps=1)
    for learner in (a, b):
        learner.learn(gym.make("Pendulum-v1"), total_steps=70, progress=False)
    assert torch.equal(flat_parameters(a.policy), flat_parameters(b.policy))


def pendulum_dyna(seed: int) -> DynaPG:
    """The tuned configuration of bench/model_based_vs_model_free.py (make_dyna; kept in step)."""
    env = gym.make("Pendulum-v1")
    torch.manual_seed(seed)
    policy = DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(64, 64))
    inner = TD3(
        policy,
        TD3Config(
            learning_starts=200, gradient_steps=10, batch_size=128, critic_hidden_sizes=(64, 64), seed=seed
        ),
    )
    config = DynaPGConfig(real_ratio=0.5, rollout_length=1, rollouts_per_step=400, model_train_freq=200)
    return DynaPG(inner, reward_fn=pendulum_observation_reward, config=dataclasses.replace(config, seed=seed))


@pytest.mark.slow
def test_learns_pendulum_in_2000_real_steps():
    torch.set_num_threads(1)
    returns = []
    for seed in range(3):
        learner = pendulum_dyna(seed)
        learner.learn(gym.make("Pendulum-v1"), total_steps=2000, progress=False)
        ev = evaluate(learner.policy, gym.make("Pendulum-v1"), episodes=10, seed=1000 + seed)
        returns.append(float(ev.returns.mean()))
    assert sum(r >= -300 for r in returns) >= 2, returns


def test_replay_buffer_add_wraps_like_one_row_at_a_time():
    rng = np.random.default_rng(0)
    buf = ReplayBuffer(7, (2,), 1)
    ref = {k: [] for k in ("obs", "actions", "rewards", "next_obs", "terminated")}
    for count in (3, 0, 5, 1, 9, 2):  # wraps, and one add larger than the capacity
        rows = (
            rng.normal(size=(count, 2)),
            rng.normal(size=(count, 1)),
            rng.normal(size=count),
            rng.normal(size=(count, 2)),
            rng.random(count) < 0.5,
        )
        buf.add(*rows)
        for key, x in zip(ref, rows, strict=True):
            ref[key].extend(x)
    total = len(ref["rewards"])
    assert buf.size == 7 and buf.pos == total % 7
    for key in ref:  # slot (i mod capacity) holds the newest row i written there
        stored = getattr(buf, key)[[(total - 7 + j) % 7 for j in range(7)]]
        expected = np.asarray(ref[key][-7:], dtype=np.float32)
        np.testing.assert_array_equal(stored, expected.reshape(stored.shape))


def test_learned_reward_and_termination_run_and_resume(tmp_path):
    # BoundedDriftEnv ends an episode when |x_0| leaves 1: real terminal transitions for the
    # termination head; the reward is learned too.
    def build(seed=0):
        return make(
            seed=seed,
            reward_fn=None,
            env_id="test/BoundedDrift-v0",
            learn_termination=True,
            gradient_steps=1,
        )

    learner = build()
    result = learner.learn(gym.make("test/BoundedDrift-v0"), total_steps=200, progress=False)
    assert learner.total_steps == 200 and learner.fit_count == 4
    assert learner.transitions.terminated.any()  # the random phase left the strip
    fit = next(u.values for u in result.updates if "model_reward_holdout_mse" in u.values)
    assert np.isfinite(fit["model_reward_holdout_mse"]) and np.isfinite(fit["model_termination_accuracy"])
    assert learner.model_buffer.size > 0 and learner.diverged_total == 0
    assert np.all(np.isfinite(learner.model_buffer.rewards[: learner.model_buffer.size]))
    learner.save(tmp_path / "ck.pt")
    restored = build(seed=5)
    restored.load(tmp_path / "ck.pt", config="checkpoint")
    learner.learn(gym.make("test/BoundedDrift-v0"), total_steps=60, progress=False)
    restored.learn(gym.make("test/BoundedDrift-v0"), total_steps=60, progress=False)
    assert torch.equal(flat_parameters(learner.policy), flat_parameters(restored.policy))
    assert torch.equal(flat_parameters(learner.model), flat_parameters(restored.model))
    np.testing.assert_array_equal(learner.model_buffer.rewards, restored.model_buffer.rewards)


def test_branched_rollouts_take_the_members_reward_and_termination():
    from mbpg.models.learned import EnsembleModel, Transitions

    rng = np.random.default_rng(0)
    x, a = rng.uniform(-1.3, 1.3, (400, 2)), rng.uniform(-1, 1, (400, 2))
    nxt = x + 0.2 * a
    model = EnsembleModel(
        2, 2, ensemble_size=2, hidden_sizes=(16,), predict_reward=True, predict_termination=True
    )
    model.fit(
        Transitions(x, a, nxt, BoundedDriftEnv.reward(x, a), BoundedDriftEnv.terminated(x, a, nxt)), epochs=3
    )
    starts = x[:50]

    def policy(obs):
        return np.zeros((len(obs), 2))

    roll = branched_rollouts(
        model,
        starts,
        policy,
        length=1,
        reward_fn=None,
        termination_fn=None,
        lower=np.full(2, -1e6),
        upper=np.full(2, 1e6),
        rng=np.random.default_rng(3),
        learned_termination=True,
    )
    members = np.random.default_rng(3).integers(0, 2, size=50)  # the rollout's member draws
    assert roll.rewards.shape == (50,) and roll.terminated.dtype == bool and roll.diverged == 0
    # The model's means (sample_members is off): each row's reward and termination from its member.
    next_obs, reward, prob = model.transition_members(starts, policy(starts), members)
    np.testing.assert_array_equal(roll.next_obs, next_obs)
    np.testing.assert_array_equal(roll.rewards, reward)
    np.testing.assert_array_equal(roll.terminated, prob > 0.5)
    with pytest.raises(ValueError, match="learned_termination: expected False when a termination_fn"):
        branched_rollouts(
            model,
            starts,
            policy,
            length=1,
            reward_fn=None,
            termination_fn=BoundedDriftEnv.terminated,
            lower=np.full(2, -1e6),
            upper=np.full(2, 1e6),
            rng=np.random.default_rng(3),
            learned_termination=True,
        )
