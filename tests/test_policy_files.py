"""save_policy / load_policy: every policy class round-trips, normaliser included; bad files are refused."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch import nn

from mbpg.checkpoint import CheckpointError, load_checkpoint, save_checkpoint
from mbpg.interfaces import StochasticPolicy
from mbpg.learners.ppo import PPO, PPOConfig
from mbpg.normalization import RunningNormalizer, attach_observation_normalizer
from mbpg.policies import (
    POLICY_CLASSES,
    CategoricalMLPPolicy,
    DeterministicMLPPolicy,
    GaussianMLPPolicy,
    LinearFeedbackPolicy,
    LinearGaussianPolicy,
    LinearThresholdPolicy,
    PolicyFileError,
    SoftmaxPolicy,
    TanhGaussianPolicy,
    load_policy,
    save_policy,
)
from mbpg.policies.files import policy_spec

BOX3 = spaces.Box(low=-2.0, high=2.0, shape=(3,), dtype=np.float32)
ACT2 = spaces.Box(low=np.array([-1.0, 0.0]), high=np.array([1.0, 3.0]), dtype=np.float64)
UNBOUNDED2 = spaces.Box(low=-np.inf, high=np.inf, shape=(2,), dtype=np.float32)
DISCRETE_OBS = spaces.Discrete(5, start=1)

CASES = {
    "LinearGaussianPolicy": lambda: LinearGaussianPolicy(
        BOX3, UNBOUNDED2, std=[0.5, 2.0], learn_std=False, bias=True
    ),
    "SoftmaxPolicy": lambda: SoftmaxPolicy(DISCRETE_OBS, spaces.Discrete(3, start=-1), bias=True),
    "GaussianMLPPolicy": lambda: GaussianMLPPolicy(
        BOX3, ACT2, hidden_sizes=(8, 4), activation=nn.ReLU, std=0.3, dtype=torch.float64
    ),
    "CategoricalMLPPolicy": lambda: CategoricalMLPPolicy(
        BOX3, spaces.Discrete(4), hidden_sizes=[6], activation="elu"
    ),
    "TanhGaussianPolicy": lambda: TanhGaussianPolicy(
        BOX3, ACT2, hidden_sizes=(8,), state_dependent_std=True, std=[0.5, 0.7]
    ),
    "DeterministicMLPPolicy": lambda: DeterministicMLPPolicy(
        BOX3, ACT2, hidden_sizes=(8,), activation="tanh"
    ),
    "LinearFeedbackPolicy": lambda: LinearFeedbackPolicy(BOX3, ACT2, clip=True, dtype="float32"),
    "LinearThresholdPolicy": lambda: LinearThresholdPolicy(BOX3, spaces.Discrete(2), bias=False),
}


def _randomised(policy: nn.Module, seed: int) -> nn.Module:
    """``policy`` with every parameter and float buffer but the bounds set to random values."""
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for name, t in list(policy.named_parameters()) + list(policy.named_buffers()):
            if t.is_floating_point() and name.split(".")[-1] not in ("low", "high", "centre", "radius"):
                t.copy_(0.5 * torch.randn(t.shape, generator=gen, dtype=t.dtype))
    return policy


def _observations(space: spaces.Space, n: int = 16) -> np.ndarray:
    rng = np.random.default_rng(0)
    if isinstance(space, spaces.Discrete):
        return rng.integers(space.start, space.start + space.n, size=n)
    return rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(space.dtype)


def _assert_same(policy: nn.Module, loaded: nn.Module, obs: np.ndarray) -> None:
    assert type(loaded) is type(policy)
    assert loaded.observation_space == policy.observation_space
    assert loaded.action_space == policy.action_space
    np.testing.assert_array_equal(loaded.act(obs, deterministic=True), policy.act(obs, deterministic=True))
    if isinstance(policy, StochasticPolicy):
        with torch.no_grad():
            actions = policy.sample(obs, generator=torch.Generator().manual_seed(1))
            np.testing.assert_array_equal(
                loaded.log_prob(obs, actions).numpy(), policy.log_prob(obs, actions).numpy()
            )


def test_cases_cover_every_registered_class():
    assert set(CASES) == set(POLICY_CLASSES)


@pytest.mark.parametrize("name", sorted(CASES))
def test_every_policy_class_round_trips(name, tmp_path):
    policy = _randomised(CASES[name](), seed=3)
    path = save_policy(policy, tmp_path / "policy.pt")
    loaded = load_policy(path)
    _assert_same(policy, loaded, _observations(policy.observation_space))
    assert loaded._spec == policy._spec
    for key, value in policy.state_dict().items():
        assert torch.equal(loaded.state_dict()[key], value), key


def test_an_attached_normaliser_travels_with_the_policy(tmp_path):
    policy = _randomised(GaussianMLPPolicy(BOX3, ACT2, hidden_sizes=(4,)), seed=0)
    norm = attach_observation_normalizer(policy, clip=3.0)
    norm.update(np.random.default_rng(1).normal(2.0, 5.0, size=(50, 3)))
    loaded = load_policy(save_policy(policy, tmp_path / "p.pt"))
    assert type(loaded.obs_normalizer) is RunningNormalizer and loaded.obs_normalizer.clip == 3.0
    assert torch.equal(loaded.obs_normalizer.mean, norm.mean) and float(loaded.obs_normalizer.count) == 50
    _assert_same(policy, loaded, _observations(BOX3))


def test_a_trained_ppo_policy_with_observation_normalisation_round_trips(tmp_path):
    env = gym.make("Pendulum-v1")
    torch.manual_seed(0)
    policy = GaussianMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(16, 16))
    cfg = PPOConfig(n_steps=128, batch_size=64, n_epochs=1, normalize_observation=True, seed=0)
    learner = PPO(policy, cfg)
    learner.learn(env, total_steps=256, progress=False)
    assert learner.policy.obs_normalizer is not None
    loaded = load_policy(save_policy(learner.policy, tmp_path / "pendulum.pt"))
    assert float(loaded.obs_normalizer.count) == 256
    obs = np.stack([env.observation_space.sample() for _ in range(32)])
    _assert_same(learner.policy, loaded, obs)

    # A learner checkpoint carries how to build the library's policies: one call reads it.
    learner.save(tmp_path / "learner.pt")
    assert load_checkpoint(tmp_path / "learner.pt")["policy_spec"] == policy_spec(learner.policy)
    _assert_same(learner.policy, load_policy(tmp_path / "learner.pt"), obs)
    # One without the description (a user's policy class) is refused, saying how.
    state = load_checkpoint(tmp_path / "learner.pt")
    del state["policy_spec"]
    save_checkpoint(tmp_path / "bare.pt", state)
    with pytest.raises(PolicyFileError, match=r"bare\.pt.*'PPO'.*save_policy\(learner\.policy"):
        load_policy(tmp_path / "bare.pt")


def _tampered(tmp_path, **changes):
    path = save_policy(CASES["GaussianMLPPolicy"](), tmp_path / "p.pt")
    state = load_checkpoint(path)
    for key, value in changes.items():
        if key == "spec_update":
            state["spec"].update(value)
        else:
            state[key] = value
    return save_checkpoint(tmp_path / "tampered.pt", state)


def test_bad_files_are_refused_naming_the_file_and_what_was_expected(tmp_path):
    torch.save({"weights": torch.zeros(3)}, tmp_path / "foreign.pt")
    with pytest.raises(CheckpointError, match=r"foreign\.pt.*mbpg-checkpoint-v1"):
        load_policy(tmp_path / "foreign.pt")
    save_checkpoint(tmp_path / "other.pt", {"format": "something-else"})
    with pytest.raises(PolicyFileError, match=r"other\.pt.*mbpg-policy-v1.*something-else"):
        load_policy(tmp_path / "other.pt")
    with pytest.raises(PolicyFileError, match=r"tampered\.pt.*unknown policy class 'os\.system'"):
        load_policy(_tampered(tmp_path, **{"class": "os.system"}))
    with pytest.raises(PolicyFileError, match=r"tampered\.pt.*keyword arguments"):
        load_policy(_tampered(tmp_path, spec_update={"evil": 1}))
    with pytest.raises(
        PolicyFileError, match=r"(?s)tampered\.pt.*cannot rebuild the GaussianMLPPolicy.*size"
    ):
        load_policy(_tampered(tmp_path, spec_update={"hidden_sizes": [9, 4]}))
    with pytest.raises(PolicyFileError, match=r"tampered\.pt.*Box space"):
        load_policy(_tampered(tmp_path, observation_space={"type": "Box", "shape": [3], "dtype": "object"}))
    with pytest.raises(CheckpointError, match=r"missing\.pt: no such"):
        load_policy(tmp_path / "missing.pt")


def test_policies_a_file_cannot_rebuild_are_refused_on_save(tmp_path):
    with pytest.raises(PolicyFileError, match=r"features=.*not plain data"):
        save_policy(SoftmaxPolicy(BOX3, spaces.Discrete(2), features=lambda x: x[:, :2]), tmp_path / "a.pt")
    with pytest.raises(PolicyFileError, match=r"activation=.*Softplus"):
        save_policy(GaussianMLPPolicy(BOX3, ACT2, activation=nn.Softplus), tmp_path / "b.pt")

    class Custom(GaussianMLPPolicy):
        pass

    with pytest.raises(PolicyFileError, match=r"Custom is not one of the library's policy classes"):
        save_policy(Custom(BOX3, ACT2), tmp_path / "c.pt")
    policy = GaussianMLPPolicy(BOX3, ACT2)
    policy.obs_normalizer = nn.Identity()
    with pytest.raises(PolicyFileError, match=r"normaliser is a Identity.*not saved without it"):
        save_policy(policy, tmp_path / "d.pt")
    assert not any(tmp_path.iterdir())
