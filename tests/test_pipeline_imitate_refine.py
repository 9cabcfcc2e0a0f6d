"""The imitate-then-refine pipeline: known answers for its pieces, and a smoke run with a tiny budget."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from imitation import Demonstrations, SpaceSpec
from mbpg.learners.critics import ValueNetwork
from mbpg.results import Curve
from pipelines.imitate_refine import (
    BC_ALONE,
    BC_RL,
    SCRATCH,
    ImitateRefineConfig,
    NoisyExpert,
    clone_policy,
    demonstration_returns,
    fit_critic_to_demonstrations,
    make_expert,
    run_imitate_refine,
    summarise,
)


def _demos(rewards, lengths, terminated):
    M = len(rewards)
    box = gym.spaces.Box(-10.0, 10.0, (1,), np.float32)
    spec = SpaceSpec.of(box)
    obs = np.arange(M, dtype=np.float32).reshape(M, 1) / M
    return Demonstrations(
        obs,
        np.zeros((M, 1), np.float32),
        np.asarray(rewards, float),
        np.asarray(lengths),
        terminated,
        spec,
        spec,
    )


def test_demonstration_returns_by_hand():
    # Episode 0 terminates after rewards (1, 2); episode 1 is truncated after (3,) and bootstraps from 10.
    demos = _demos([1.0, 2.0, 3.0], [2, 1], [True, False])
    got = demonstration_returns(demos, discount=0.5, bootstrap=np.array([99.0, 10.0]))
    np.testing.assert_allclose(got, [1.0 + 0.5 * 2.0, 2.0, 3.0 + 0.5 * 10.0])
    with pytest.raises(ValueError, match="bootstrap"):
        demonstration_returns(demos, discount=0.5, bootstrap=np.zeros(3))
    with pytest.raises(ValueError, match="discount"):
        demonstration_returns(demos, discount=0.0)


def test_fit_critic_to_demonstrations_learns_the_returns():
    # One terminated episode of 50 unit rewards: G_t = (1 - g^(50 - t)) / (1 - g).
    demos = _demos(np.ones(50), [50], [True])
    torch.manual_seed(0)
    critic = ValueNetwork(gym.spaces.Box(-10.0, 10.0, (1,), np.float32), hidden_sizes=(32,))
    metrics = fit_critic_to_demonstrations(
        critic, demos, discount=0.9, rounds=1, epochs=400, batch_size=50, learning_rate=1e-2
    )
    truth = (1 - 0.9 ** (50 - np.arange(50))) / (1 - 0.9)
    with torch.no_grad():
        pred = critic(torch.as_tensor(demos.observations)).double().numpy()
    assert metrics["explained_variance"] > 0.95
    err = np.abs(pred - truth)
    assert float(err.mean()) < 0.3 and float(err.max()) < 1.5, err  # the largest at the sharp end


def test_steps_to_reach_and_summary_by_hand():
    def curve(steps, returns):
        n = len(steps)
        return Curve(steps, np.zeros(n), np.zeros(n), returns, np.zeros(n))

    assert curve([0, 10, 20], [1.0, 5.0, 9.0]).steps_to(5.0) == 10
    assert curve([0, 10], [1.0, 2.0]).steps_to(5.0) is None

    class FakeComparison:
        curves = {
            SCRATCH: {0: curve([0, 100, 200], [10.0, 60.0, 100.0])},
            BC_ALONE: {0: curve([0, 200], [90.0, 90.0])},
            BC_RL: {0: curve([0, 100, 200], [90.0, 85.0, 100.0])},
            "expert": {0: curve([0, 200], [100.0, 100.0])},
        }

    cfg = ImitateRefineConfig(tolerance=0.05, max_drop=0.1)
    (fig,), faster, no_collapse = summarise(FakeComparison(), cfg, expert_entry="expert", demo_steps={0: 7})
    assert (fig.threshold, fig.steps_scratch, fig.steps_refined, fig.demo_steps) == (95.0, 200, 200, 7)
    assert fig.min_ratio == pytest.approx(-5.0 / 90.0)
    assert not faster and no_collapse  # equal steps are not fewer


def test_config_and_expert_errors_name_the_problem():
    with pytest.raises(ValueError, match="handover_std"):
        ImitateRefineConfig(handover_std=0.0)
    with pytest.raises(ValueError, match="demo_episodes"):
        ImitateRefineConfig(demo_episodes=0)
    with pytest.raises(ValueError, match="anchor_kl_decay"):
        ImitateRefineConfig(anchor_kl_decay=2.0)
    with pytest.raises(ValueError, match="not available"):
        make_expert(gym.make("Pendulum-v1"), "lqr")
    with pytest.raises(ValueError, match="no default expert"):
        run_imitate_refine("unused", env_id="CartPole-v1")


def test_clone_fits_the_mean_and_sets_the_handover_std():
    env = gym.make("InvertedPendulum-v5")
    expert = make_expert(env, "lqr")
    from imitation import collect_demonstrations

    demos = collect_demonstrations(expert, env, episodes=1, seed=0)
    cfg = ImitateRefineConfig(handover_std=0.25, bc_epochs=30)
    policy = clone_policy(env, demos, cfg, seed=0)
    np.testing.assert_allclose(policy.log_std.detach().exp().numpy(), [0.25], rtol=1e-6)
    assert policy.log_std.requires_grad  # PPO learns it after the hand-over
    obs = demos.observations[:200]
    err = np.abs(policy.act(obs, deterministic=True) - expert.act(obs))
    assert float(err.mean()) < 0.05, float(err.mean())


def test_noisy_expert_labels_are_the_expert_plus_zero_mean_noise():
    env = gym.make("InvertedPendulum-v5")
    expert = make_expert(env, "lqr")
    noisy = NoisyExpert(expert, 0.1, seed=0)
    obs = np.zeros((4000, 4))
    np.testing.assert_array_equal(noisy.act(obs, deterministic=True), expert.act(obs))
    noise = noisy.act(obs) - expert.act(obs)
    # 0.1 of the half-range 3: std 0.3, mean 0 (to a few standard errors of 0.3 / sqrt(4000)).
    assert abs(float(noise.std()) - 0.3) < 0.02 and abs(float(noise.mean())) < 0.02
    with pytest.raises(ValueError, match="noise_std"):
        NoisyExpert(expert, -1.0, seed=0)


def test_pipeline_smoke_writes_the_run_folder(tmp_path):
    # The defaults plus the critic fit, so the KL-anchored and the critic-fitting paths both run.
    cfg = ImitateRefineConfig(
        demo_episodes=1, bc_epochs=20, pretrain_critic=True, critic_rounds=1, critic_epochs=2, n_steps=256
    )
    result = run_imitate_refine(
        tmp_path, budget=512, seeds=(0,), eval_episodes=1, config=cfg, runner="serial", progress=False
    )
    for name in ("csv", "png", "summary"):
        assert result.paths[name].is_file() and result.paths[name].stat().st_size > 0
    summary = json.loads(result.paths["summary"].read_text())
    assert summary["imitate_refine"]["seeds"][0]["seed"] == 0
    (fig,) = result.seeds
    assert fig.expert_return == 1000.0  # the LQR balances for the whole episode
    assert fig.demo_steps == 1000 and (tmp_path / "demos_lqr_seed0_1_noise0.1.npz").is_file()
    assert set(result.comparison.entries) == {SCRATCH, BC_ALONE, BC_RL, "expert (LQR)"}
    assert "faster on every seed" in result.table()


def test_td3_refiner_starts_from_the_clone_with_the_demonstrations_in_its_buffer(tmp_path):
    from imitation import collect_demonstrations
    from mbpg.learners import TD3
    from mbpg.policies import DeterministicMLPPolicy
    from pipelines.imitate_refine import refine_factory, scratch_factory

    cfg = ImitateRefineConfig(refiner="td3", demo_episodes=1, bc_epochs=30, actor_warmup_updates=50)
    env = gym.make("InvertedPendulum-v5")
    learner = refine_factory(env, 0, config=cfg, expert="lqr", cache_dir=str(tmp_path))
    assert isinstance(learner, TD3) and isinstance(learner.policy, DeterministicMLPPolicy)
    # One terminated-free LQR episode of 1000 steps: 999 transitions with a known next observation.
    assert learner.buffer.size == 999 and learner.total_steps == 0
    assert learner.config.warmup_actions == "policy" and learner.config.actor_warmup_updates == 50
    assert learner.anchor is not None and learner.anchor_coef == cfg.td3_anchor_coef == 0.4
    demos = collect_demonstrations(make_expert(env, "lqr"), env, episodes=1, seed=1)
    err = np.abs(learner.policy.act(demos.observations[:200]) - demos.actions[:200])
    assert float(err.mean()) < 0.1, float(err.mean())  # the clone acts like the expert
    scratch = scratch_factory(env, 0, config=cfg)
    assert (
        isinstance(scratch, TD3) and scratch.config.warmup_actions == "uniform" and scratch.buffer.size == 0
    )
    with pytest.raises(ValueError, match="ImitateRefineConfig.refiner: expected one of"):
        ImitateRefineConfig(refiner="sac")


def test_pipeline_smoke_with_the_td3_refiner(tmp_path):
    cfg = ImitateRefineConfig(refiner="td3", demo_episodes=1, bc_epochs=10, actor_warmup_updates=20)
    result = run_imitate_refine(
        tmp_path,
        budget=300,
        seeds=(0,),
        eval_every=150,
        eval_episodes=1,
        config=cfg,
        runner="serial",
        progress=False,
    )
    (fig,) = result.seeds
    assert fig.expert_return == 1000.0 and fig.demo_steps == 1000
    assert result.comparison.curves[BC_RL][0].steps[-1] >= 300
