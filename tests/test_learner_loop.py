"""The shared learner loop on REINFORCE/GPOMDP: configs, fit checks, determinism, checkpoints, guards."""

import gymnasium as gym
import numpy as np
import pytest
import torch

import mbpg  # noqa: F401
from mbpg.checkpoint import CheckpointError
from mbpg.learners import GPOMDP, LikelihoodRatioConfig, NonFiniteUpdateError, Reinforce
from mbpg.policies import LinearFeedbackPolicy, LinearGaussianPolicy

ENV = "mbpg/LinearQuadratic-v0"


def make(seed=0, cls=GPOMDP, **kw):
    env = gym.make(ENV)
    pol = LinearGaussianPolicy(env.observation_space, env.action_space)
    kw = {"learning_rate": 0.05, "optimizer": "adam", "batch_episodes": 8, "discount": 0.95, **kw}
    cfg = LikelihoodRatioConfig(seed=seed, **kw)
    return cls(pol, cfg), env


@pytest.mark.parametrize(
    "field, value",
    [
        ("learning_rate", 0.0),
        ("batch_episodes", 0),
        ("discount", 1.5),
        ("num_envs", -1),
        ("optimizer", "lbfgs"),
        ("max_grad_norm", -1.0),
    ],
)
def test_nonsensical_config_raises_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        LikelihoodRatioConfig(**{field: value})


def test_baseline_must_fit_the_estimator():
    env = gym.make(ENV)
    pol = LinearGaussianPolicy(env.observation_space, env.action_space)
    with pytest.raises(ValueError, match="baseline expected one of"):
        Reinforce(pol, LikelihoodRatioConfig(baseline="time"))


def test_a_deterministic_policy_is_refused_at_construction_naming_what_fits():
    env = gym.make(ENV)
    pol = LinearFeedbackPolicy(env.observation_space, env.action_space)
    with pytest.raises(TypeError, match="StochasticPolicy"):
        GPOMDP(pol)


def test_same_seed_identical_parameters_after_training():
    a, env = make(seed=3)
    b, _ = make(seed=3)
    c, _ = make(seed=4)
    for learner in (a, b, c):
        learner.learn(env, total_steps=800, progress=False)
    pa, pb, pc = (torch.nn.utils.parameters_to_vector(x.policy.parameters()) for x in (a, b, c))
    assert torch.equal(pa, pb)
    assert not torch.equal(pa, pc)


def test_learn_reports_steps_episodes_and_a_training_curve():
    learner, env = make()
    res = learner.learn(env, total_steps=1000, progress=False)
    assert res.total_steps >= 1000 and res.total_steps == learner.total_steps
    assert res.total_episodes == 8 * len(res.updates)  # 8 complete episodes per update
    assert len(res.curve) == len(res.updates)
    assert res.updates[-1].steps == res.total_steps
    stops = []
    res2 = learner.learn(
        env, total_steps=10_000, progress=False, callback=lambda l, m: stops.append(m) or False
    )
    assert res2.stopped_early and len(stops) == 1


def test_checkpoint_round_trip_and_corruption_is_detected(tmp_path):
    learner, env = make()
    learner.learn(env, total_steps=400, progress=False, checkpoint_dir=tmp_path)
    path = tmp_path / "latest.pt"
    fresh, _ = make()
    fresh.load(path)
    va = torch.nn.utils.parameters_to_vector(learner.policy.parameters())
    vb = torch.nn.utils.parameters_to_vector(fresh.policy.parameters())
    assert torch.equal(va, vb) and fresh.total_steps == learner.total_steps
    # Training continues from the loaded state.
    fresh.learn(env, total_steps=400, progress=False)
    assert fresh.total_steps > learner.total_steps
    # Flip one byte in the middle of the file: the checksum catches it.
    data = bytearray(path.read_bytes())
    data[len(data) // 2] ^= 0xFF
    bad = tmp_path / "bad.pt"
    bad.write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="bad.pt"):
        fresh.load(bad)
    trunc = tmp_path / "trunc.pt"
    trunc.write_bytes(path.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="trunc.pt"):
        fresh.load(trunc)
    with pytest.raises(ValueError, match="REINFORCE"):
        make(cls=Reinforce)[0].load(path)


def test_a_non_finite_gradient_is_refused_and_parameters_stay(monkeypatch):
    learner, env = make(optimizer="sgd")
    before = torch.nn.utils.parameters_to_vector(learner.policy.parameters()).clone()
    monkeypatch.setattr(learner, "gradient", lambda batch: (torch.full_like(before, float("nan")), {}))
    with pytest.raises(NonFiniteUpdateError, match="GPOMDP: non-finite gradient at iteration 0"):
        learner.learn(env, total_steps=100, progress=False)
    after = torch.nn.utils.parameters_to_vector(learner.policy.parameters())
    assert torch.equal(before, after)


def test_policy_spaces_must_match_the_environment():
    learner, _ = make()
    with pytest.raises(ValueError, match="observation_space"):
        learner.learn(gym.make(ENV, preset="cartpole"), total_steps=10, progress=False)


def test_learning_moves_the_gain_towards_riccati():
    learner, env = make()
    K, _ = env.unwrapped.riccati()
    learner.learn(env, total_steps=6000, progress=False)
    gain = learner.policy.gain  # W = -K
    assert abs(gain[0, 0] + K[0, 0]) < abs(0.0 + K[0, 0]) / 2
    assert np.isfinite(gain).all()


def test_gpomdp_per_step_baselines_keep_the_signal_of_constant_rewards():
    # CartPole pays +1 a step: the information is in how long an episode lives. A per-step baseline
    # over running episodes only equals the reward and cancels every term; over running and
    # terminated (absorbing) episodes it does not.
    from mbpg.policies import SoftmaxPolicy

    env = gym.make("CartPole-v1")
    for baseline in ("average", "time", "optimal"):
        pol = SoftmaxPolicy(env.observation_space, env.action_space)
        learner = GPOMDP(pol, LikelihoodRatioConfig(baseline=baseline, batch_episodes=16, seed=0))
        from mbpg.rollout import Sampler

        batch = Sampler("CartPole-v1", num_envs=4, seed=0).sample(pol, episodes=16)
        g, _ = learner.gradient(batch)
        assert float(g.norm()) > 1e-3, baseline


def test_checkpoints_on_a_cadence_keep_latest_and_previous(tmp_path):
    from mbpg.checkpoint import load_checkpoint

    learner, env = make()
    learner.learn(env, total_steps=2000, progress=False, checkpoint_dir=tmp_path, checkpoint_every=2)
    latest, previous = load_checkpoint(tmp_path / "latest.pt"), load_checkpoint(tmp_path / "previous.pt")
    it = learner.iteration - learner.iteration % 2
    assert latest["counters"][0] == it and previous["counters"][0] == it - 2
    run = latest["run"]
    assert run["checkpoint_every"] == 2 and run["total_steps"] == 2000 and run["start_steps"] == 0
    assert len(run["points"]) == it and [u["iteration"] for u in run["updates"]] == list(range(1, it + 1))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["latest.pt", "previous.pt"]  # no temporaries left
