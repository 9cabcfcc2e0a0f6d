"""Rollouts: episode quotas, continuing batches, final observations, truncation, seeding, errors."""

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from mbpg.rollout import Sampler, collect, evaluate, make_vector_env
from tests.toy_envs import CountingEnv


class ConstantPolicy:
    """A plain (non-torch) Policy: always the same action."""

    def __init__(self, action, observation_space=None, action_space=None):
        self.action = np.asarray(action, dtype=np.float64)
        self.observation_space = observation_space
        self.action_space = action_space

    def act(self, obs, *, deterministic=False):
        obs = np.asarray(obs)
        return np.broadcast_to(self.action, (obs.shape[0], *self.action.shape)).copy()

    def reset(self):
        pass


def test_episodes_mode_gives_exactly_k_complete_episodes_with_hand_computed_returns():
    batch = collect(ConstantPolicy([0.0]), "test/Counting-v0", episodes=7, num_envs=3, seed=0)
    assert batch.num_episodes == 7
    lengths = batch.episode_lengths
    np.testing.assert_allclose(batch.episode_returns, lengths * (lengths + 1) / 2)
    eps = batch.episodes()
    assert len(eps) == 7
    np.testing.assert_array_equal(np.sort(eps.lengths), np.sort(lengths))
    np.testing.assert_allclose(eps.returns(), eps.lengths * (eps.lengths + 1) / 2)
    assert eps.terminated.all()
    # Each episode's last observation is its final one ([L, L]), not the next episode's reset.
    np.testing.assert_allclose(eps.last_obs[:, 0], eps.lengths)
    assert batch.num_steps == lengths.sum()


def test_quotas_are_fixed_per_env_so_short_episodes_are_not_favoured():
    # With 2 envs and 4 episodes every env delivers exactly 2, whatever their lengths.
    batch = collect(ConstantPolicy([0.0]), "test/Counting-v0", episodes=4, num_envs=2, seed=3)
    per_env = (batch.dones & batch.valid).sum(axis=0)
    np.testing.assert_array_equal(per_env, [2, 2])


def test_steps_mode_continues_episodes_across_batches():
    sampler = Sampler("test/Counting-v0", num_envs=1, seed=1)
    pol = ConstantPolicy([0.0])
    first = sampler.sample(pol, steps=4)
    second = sampler.sample(pol, steps=4)
    obs = np.concatenate([first.obs[:, 0, 0], second.obs[:, 0, 0]])
    # Observations count 0, 1, ... within each episode without restarting at the batch boundary.
    for t in range(1, 8):
        assert obs[t] == obs[t - 1] + 1 or obs[t] == 0
    assert sampler.total_steps == 8
    complete = second.episodes()
    # An episode begun in the first batch is not reported as complete by the second.
    if not second.starts_fresh[0]:
        assert all(ep_obs[0, 0] == 0 for ep_obs in complete.obs)


def test_truncation_is_flagged_and_next_obs_is_the_final_observation():
    env = gym.wrappers.TimeLimit(CountingEnv(lengths=(5,)), max_episode_steps=3)
    batch = collect(ConstantPolicy([0.0]), env, episodes=2, seed=0)
    assert batch.truncated.sum() == 2 and not batch.terminated.any()
    ends = np.flatnonzero(batch.truncated[:, 0])
    np.testing.assert_allclose(batch.next_obs[ends, 0, 0], [3.0, 3.0])
    np.testing.assert_allclose(batch.episode_returns, [6.0, 6.0])
    assert not batch.episodes().terminated.any()


def test_same_seed_same_batch():
    a = collect(ConstantPolicy([0.0]), "test/Counting-v0", episodes=6, num_envs=2, seed=42)
    b = collect(ConstantPolicy([0.0]), "test/Counting-v0", episodes=6, num_envs=2, seed=42)
    np.testing.assert_array_equal(a.episode_lengths, b.episode_lengths)
    np.testing.assert_array_equal(a.obs, b.obs)


def test_actions_outside_a_bounded_box_are_clipped_for_the_env_and_stored_as_sampled():
    batch = collect(ConstantPolicy([3.0]), "test/Counting-v0", steps=2, seed=0)
    np.testing.assert_allclose(batch.actions[:, 0, 0], [3.0, 3.0])  # as sampled
    # CountingEnv asserts the action it receives is inside [-1, 1]; reaching here means it was.


def test_nan_observation_from_the_environment_raises_naming_it():
    with pytest.raises(ValueError, match="observation from the environment.*NaN"):
        collect(ConstantPolicy([0.0]), CountingEnv(nan_at=1), steps=3, seed=0)


def test_vector_env_without_autoreset_is_refused_with_the_fix():
    venv = gym.vector.SyncVectorEnv([CountingEnv], autoreset_mode=AutoresetMode.DISABLED)
    with pytest.raises(ValueError, match="SAME_STEP"):
        make_vector_env(venv)


def test_bad_arguments_name_themselves():
    with pytest.raises(ValueError, match="exactly one of steps or episodes"):
        collect(ConstantPolicy([0.0]), "test/Counting-v0")
    with pytest.raises(ValueError, match="episodes"):
        collect(ConstantPolicy([0.0]), "test/Counting-v0", episodes=0)
    with pytest.raises(ValueError, match="num_envs"):
        make_vector_env("test/Counting-v0", num_envs=0)
    with pytest.raises(TypeError, match="env"):
        make_vector_env(12)


def test_evaluate_returns_every_episode():
    ev = evaluate(ConstantPolicy([0.0]), "test/Counting-v0", episodes=5, seed=0)
    assert len(ev.returns) == 5
    np.testing.assert_allclose(ev.returns, ev.lengths * (ev.lengths + 1) / 2)
    assert ev.mean == pytest.approx(np.mean(ev.returns))


def test_cartpole_batch_is_consistent():
    # A standard gymnasium environment works unchanged.
    space = spaces.Discrete(2)

    class Zero:
        observation_space = None
        action_space = space

        def act(self, obs, *, deterministic=False):
            return np.zeros(len(obs), dtype=np.int64)

        def reset(self):
            pass

    batch = collect(Zero(), "CartPole-v1", episodes=4, num_envs=2, seed=0)
    eps = batch.episodes()
    np.testing.assert_allclose(eps.returns(), eps.lengths)  # reward 1 per step
    assert eps.terminated.all() and (eps.lengths < 20).all()  # pushing left falls fast


def test_next_step_autoreset_marks_reset_steps_invalid():
    venv = gym.vector.SyncVectorEnv(
        [lambda: CountingEnv(lengths=(2,))], autoreset_mode=AutoresetMode.NEXT_STEP
    )
    sampler = Sampler(venv, seed=0)
    batch = sampler.sample(ConstantPolicy([0.0]), steps=7)
    # Steps: ep1 (2 steps), reset step, ep2 (2 steps), reset step, ep3 (1 step so far).
    np.testing.assert_array_equal(batch.valid[:, 0], [1, 1, 0, 1, 1, 0, 1])
    np.testing.assert_allclose(batch.episode_returns, [3.0, 3.0])
    eps = batch.episodes()
    np.testing.assert_array_equal(eps.lengths, [2, 2])
    np.testing.assert_allclose(eps.obs[:, :, 0], [[0, 1], [0, 1]])
    np.testing.assert_allclose(eps.last_obs[:, 0], [2, 2])
    episodes = sampler.sample(ConstantPolicy([0.0]), episodes=3)
    assert episodes.num_episodes == 3 and episodes.num_steps == 6


def test_discrete_actions_with_a_start_are_stored_as_indices_from_zero():
    import torch

    from mbpg.policies import SoftmaxPolicy

    class Shifted(gym.Env):
        observation_space = spaces.Discrete(1)
        action_space = spaces.Discrete(2, start=5)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            return 0, {}

        def step(self, action):
            assert action in (5, 6), action
            return 0, float(action), True, False, {}

    pol = SoftmaxPolicy(Shifted.observation_space, Shifted.action_space)
    batch = collect(pol, Shifted(), episodes=20, seed=0)
    assert set(np.unique(batch.actions)) <= {0, 1}
    np.testing.assert_allclose(batch.rewards[batch.valid], batch.actions[batch.valid] + 5)
    lp = pol.log_prob(torch.as_tensor(batch.obs[batch.valid]), torch.as_tensor(batch.actions[batch.valid]))
    np.testing.assert_allclose(lp.detach().numpy(), batch.log_probs[batch.valid])


def test_env_list_vector_seeds_steps_and_reports_final_observations_like_sync_vector_env():
    from mbpg.rollout import EnvListVector

    ours = make_vector_env("CartPole-v1", num_envs=3)
    assert isinstance(ours, EnvListVector)  # a few NEXT_STEP-native envs are stepped in turn
    sync = gym.vector.SyncVectorEnv(
        [lambda: gym.make("CartPole-v1") for _ in range(3)], autoreset_mode=AutoresetMode.SAME_STEP
    )
    o1, _ = ours.reset(seed=4)
    o2, _ = sync.reset(seed=4)
    np.testing.assert_array_equal(o1, o2)
    finals = 0
    for t in range(60):
        a = np.array([t % 2, 1, 0])
        r1, r2 = ours.step(a), sync.step(a)
        for x, y in zip(r1[:4], r2[:4], strict=True):
            np.testing.assert_array_equal(x, y)
        if r1[2].any() or r1[3].any():
            finals += 1
            np.testing.assert_array_equal(r1[4]["_final_obs"], r2[4]["_final_obs"])
            for i in np.flatnonzero(r1[4]["_final_obs"]):
                np.testing.assert_array_equal(r1[4]["final_obs"][i], r2[4]["final_obs"][i])
    assert finals > 0


def test_mlp_policy_rollouts_store_the_log_probs_of_the_stored_actions():
    from mbpg.policies import CategoricalMLPPolicy

    env = gym.make("CartPole-v1")
    torch.manual_seed(0)
    pol = CategoricalMLPPolicy(env.observation_space, env.action_space)
    with torch.no_grad():
        pol.logits_net[-1].weight.mul_(100.0)
    batch = collect(pol, "CartPole-v1", steps=200, num_envs=2, seed=0)
    v = batch.valid
    lp = pol.log_prob(torch.as_tensor(batch.obs[v]), torch.as_tensor(batch.actions[v])).detach().numpy()
    np.testing.assert_allclose(batch.log_probs[v], lp, rtol=1e-5, atol=1e-6)
    again = collect(pol, "CartPole-v1", steps=200, num_envs=2, seed=0)
    np.testing.assert_array_equal(again.actions, batch.actions)
