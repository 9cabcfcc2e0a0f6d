"""What enters the library is checked where it enters: actions, rewards and observations in the
sampler and ``act``, copies of a wrapped env for several environments, demonstration files."""

import threading

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import mbpg  # noqa: F401  (registers the environments)
from imitation.demonstrations import Demonstrations, SpaceSpec
from mbpg.learners import GPOMDP, PPO, DDPGConfig, LikelihoodRatioConfig, PPOConfig, TD3Config
from mbpg.policies import (
    CategoricalMLPPolicy,
    DeterministicMLPPolicy,
    GaussianMLPPolicy,
    LinearFeedbackPolicy,
    LinearGaussianPolicy,
    SoftmaxPolicy,
    TanhGaussianPolicy,
)
from mbpg.rollout import Sampler, collect, evaluate, first_nonfinite_reward, make_vector_env
from tests.toy_envs import CountingEnv

LQ = "mbpg/LinearQuadratic-v0"
BOX = spaces.Box(-np.inf, np.inf, (2,), np.float64)
UNIT = spaces.Box(-1.0, 1.0, (1,), np.float64)


class FixedPolicy:
    """A non-torch Policy returning ``make(obs)`` from ``act``."""

    def __init__(self, make, action_space=UNIT):
        self.make = make
        self.observation_space = BOX
        self.action_space = action_space

    def act(self, obs, *, deterministic=False):
        return self.make(np.asarray(obs))

    def reset(self):
        pass


class RewardAt(gym.Wrapper):
    """Replaces the reward of step ``at`` (from 0, counted over the env's life) by ``value``."""

    def __init__(self, env, at, value):
        super().__init__(env)
        self.at, self.value, self.t = at, value, 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if self.t == self.at:
            reward = self.value
        self.t += 1
        return obs, reward, terminated, truncated, info


# -- actions -----------------------------------------------------------------------------------


@pytest.mark.parametrize("num_envs", [1, 3])
def test_an_action_of_the_wrong_shape_is_refused_naming_the_policy_and_both_shapes(num_envs):
    wide = FixedPolicy(lambda obs: np.zeros((len(obs), 3)))
    message = rf"FixedPolicy: expected shape \({num_envs}, 1\).*got shape \({num_envs}, 3\)"
    with pytest.raises(ValueError, match=message):
        collect(wide, CountingEnv() if num_envs == 1 else "test/Counting-v0", steps=5, num_envs=num_envs)
    flat = FixedPolicy(lambda obs: np.zeros(len(obs)))  # [N] for a Box (1,): one dimension short
    with pytest.raises(ValueError, match=r"action from the policy FixedPolicy: expected shape"):
        collect(flat, "test/Counting-v0", steps=5, num_envs=num_envs)
    # A Discrete action space wants [N] integers.
    env = gym.make("CartPole-v1")
    column = FixedPolicy(lambda obs: np.zeros((len(obs), 1), dtype=np.int64), action_space=env.action_space)
    column.observation_space = env.observation_space
    with pytest.raises(ValueError, match=r"FixedPolicy: expected shape \(1,\).*got shape \(1, 1\)"):
        collect(column, env, steps=5)


def test_a_nan_action_is_blamed_on_the_policy_not_on_the_observation():
    nan = FixedPolicy(lambda obs: np.full((len(obs), 1), np.nan))
    with pytest.raises(ValueError, match="action from the policy FixedPolicy: expected finite values") as err:
        collect(nan, CountingEnv(), steps=5)
    assert "observation" not in str(err.value).split("(")[0]
    # A torch policy whose weights diverged: its numpy rollout path is checked too.
    env = gym.make("Pendulum-v1")
    policy = GaussianMLPPolicy(env.observation_space, env.action_space)
    with torch.no_grad():
        next(policy.parameters()).fill_(float("nan"))
    with pytest.raises(ValueError, match="action from the policy GaussianMLPPolicy: expected finite"):
        collect(policy, env, steps=5, seed=0)


def test_finite_actions_of_the_right_shape_pass_unchanged():
    echo = FixedPolicy(lambda obs: np.full((len(obs), 1), 0.5))
    batch = collect(echo, "test/Counting-v0", steps=6, num_envs=2)
    assert batch.actions.shape == (3, 2, 1) and np.all(batch.actions == 0.5)


# -- rewards ------------------------------------------------------------------------------------


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_evaluate_refuses_a_non_finite_reward_naming_episode_and_step(value):
    env = RewardAt(CountingEnv(lengths=(3,)), at=4, value=value)  # step 1 of the second episode
    policy = FixedPolicy(lambda obs: np.zeros((len(obs), 1)))
    with pytest.raises(ValueError, match=rf"evaluate: reward .*got {value} at step 1 of episode 1 of env 0"):
        evaluate(policy, env, episodes=3, seed=0)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_evaluate_refuses_a_return_that_overflows():
    env = RewardAt(RewardAt(CountingEnv(lengths=(3,)), at=0, value=1e308), at=1, value=1e308)
    policy = FixedPolicy(lambda obs: np.zeros((len(obs), 1)))
    with pytest.raises(ValueError, match="return of episode 0 is inf .*overflowed"):
        evaluate(policy, env, episodes=2, seed=0)


def test_first_nonfinite_reward_locates_it_in_a_batch():
    env = RewardAt(CountingEnv(lengths=(2,)), at=3, value=np.nan)
    batch = collect(FixedPolicy(lambda obs: np.zeros((len(obs), 1))), env, steps=6, seed=0)
    assert first_nonfinite_reward(batch) == (3, 0, 1, 1)
    clean = collect(FixedPolicy(lambda obs: np.zeros((len(obs), 1))), CountingEnv(), steps=6, seed=0)
    assert first_nonfinite_reward(clean) is None


# -- observations into act() and the sampler ----------------------------------------------------

DISCRETE = spaces.Discrete(3)
POLICIES = [
    lambda: LinearGaussianPolicy(BOX, BOX),
    lambda: GaussianMLPPolicy(BOX, BOX),
    lambda: TanhGaussianPolicy(BOX, spaces.Box(-1.0, 1.0, (2,))),
    lambda: CategoricalMLPPolicy(BOX, DISCRETE),
    lambda: SoftmaxPolicy(BOX, DISCRETE),
    lambda: DeterministicMLPPolicy(BOX, spaces.Box(-1.0, 1.0, (2,))),
    lambda: LinearFeedbackPolicy(BOX, BOX),
]


@pytest.mark.parametrize("make", POLICIES, ids=lambda m: type(m()).__name__)
def test_act_refuses_non_finite_and_complex_observations_in_numpy_and_torch(make):
    policy = make()
    for bad in (torch.tensor([float("nan"), 0.0]), np.array([np.inf, 0.0]), torch.full((4, 2), float("nan"))):
        with pytest.raises(ValueError, match="obs: expected finite values"):
            policy.act(bad)
    for bad in (np.array([1.0 + 2.0j, 0.0]), torch.tensor([1.0 + 2.0j, 0.0])):
        with pytest.raises(ValueError, match="obs: expected real values, got complex"):
            policy.act(bad)
    with pytest.raises(ValueError, match="obs: expected shape"):
        policy.act(torch.zeros(3))
    # Good input, numpy or torch, one or a batch, acts as before.
    one = policy.act(torch.tensor([0.5, -0.5]), deterministic=True)
    np.testing.assert_array_equal(one, policy.act(np.array([0.5, -0.5]), deterministic=True))
    assert len(policy.act(torch.zeros(4, 2))) == 4


class ComplexObs(gym.ObservationWrapper):
    def observation(self, obs):
        return obs.astype(np.complex128) * (1 + 1j)


def test_a_complex_observation_from_the_environment_is_refused():
    policy = FixedPolicy(lambda obs: np.zeros((len(obs), 1)))
    with pytest.raises(ValueError, match="observation from the environment: expected real values"):
        collect(policy, ComplexObs(CountingEnv()), steps=3)


# -- several environments from a wrapped env ----------------------------------------------------


class ScaleReward(gym.RewardWrapper):
    def __init__(self, env, scale):
        super().__init__(env)
        self.scale = scale

    def reward(self, reward):
        return self.scale * reward


def _first_returns(env, num_envs, kind):
    policy = LinearGaussianPolicy(gym.make(LQ).observation_space, gym.make(LQ).action_space)
    if kind == "episodes":
        learner = GPOMDP(policy, LikelihoodRatioConfig(batch_episodes=4, num_envs=num_envs, seed=1))
    else:
        learner = PPO(policy, PPOConfig(n_steps=128, batch_size=64, num_envs=num_envs, seed=1))
    result = learner.learn(env, total_steps=128 * num_envs if kind == "steps" else 1, progress=False)
    return result.updates[0].episode_return_mean


@pytest.mark.parametrize("kind", ["episodes", "steps"])
@pytest.mark.parametrize("num_envs", [2, 6])
def test_a_reward_wrapper_is_kept_with_several_environments(num_envs, kind):
    # Both wrapped (scale 1 and 10), so both are copied: the same environments, the same seeds.
    plain = _first_returns(ScaleReward(gym.make(LQ), 1.0), num_envs, kind)
    scaled = _first_returns(ScaleReward(gym.make(LQ), 10.0), num_envs, kind)
    assert np.isfinite(plain)
    np.testing.assert_allclose(scaled, 10.0 * plain, rtol=1e-12)
    vec = make_vector_env(ScaleReward(gym.make(LQ), 10.0), num_envs=num_envs)
    assert vec.num_envs == num_envs and all(isinstance(e, ScaleReward) for e in getattr(vec, "envs", []))
    vec.close()


def test_a_fault_injecting_wrapper_is_kept_with_several_environments():
    env = RewardAt(gym.make(LQ), at=2, value=np.nan)
    policy = LinearGaussianPolicy(env.observation_space, env.action_space)
    learner = GPOMDP(policy, LikelihoodRatioConfig(batch_episodes=4, num_envs=2))
    with pytest.raises(mbpg.learners.NonFiniteUpdateError, match="non-finite reward"):
        learner.learn(env, total_steps=1, progress=False)


def test_an_env_not_made_by_gym_make_is_copied_and_an_uncopyable_one_is_refused():
    vec = make_vector_env(CountingEnv(lengths=(4,)), num_envs=3)
    assert vec.num_envs == 3
    vec.close()
    env = CountingEnv()
    env.lock = threading.Lock()  # cannot be deep-copied
    message = "num_envs=2: .*copying it failed.*pass num_envs=1, an environment id"
    with pytest.raises(ValueError, match=message):
        Sampler(env, num_envs=2)


def test_an_env_as_made_is_rebuilt_from_its_id_as_before():
    policy = FixedPolicy(lambda o: np.zeros((len(o), 1)))
    by_id = collect(policy, "test/Counting-v0", steps=8, num_envs=2, seed=0)
    by_env = collect(policy, gym.make("test/Counting-v0"), steps=8, num_envs=2, seed=0)
    np.testing.assert_array_equal(by_id.rewards, by_env.rewards)
    np.testing.assert_array_equal(by_id.obs, by_env.obs)


# -- files and specs ----------------------------------------------------------------------------


def test_demonstrations_load_of_an_npy_file_says_what_it_expects(tmp_path):
    path = tmp_path / "arr.npy"
    np.save(path, np.zeros((3, 2)))
    message = r"arr\.npy: expected an \.npz archive written by Demonstrations\.save"
    with pytest.raises(ValueError, match=message):
        Demonstrations.load(path)


def test_space_spec_refuses_an_unknown_kind():
    message = r"SpaceSpec\.kind: expected one of \('box', 'discrete'\), got 'boxx'"
    with pytest.raises(ValueError, match=message):
        SpaceSpec("boxx", (1,), "float32", np.zeros(1), np.ones(1))
    assert SpaceSpec.of(spaces.Discrete(3)).kind == "discrete"


@pytest.mark.parametrize("cls", [DDPGConfig, TD3Config])
def test_a_replay_buffer_smaller_than_a_minibatch_is_refused(cls):
    with pytest.raises(ValueError, match=rf"{cls.__name__}\.buffer_size: expected at least batch_size \(256"):
        cls(buffer_size=100, batch_size=256)
    assert cls(buffer_size=256, batch_size=256).buffer_size == 256
