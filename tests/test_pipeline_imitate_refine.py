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
from pipelines.experts import ExpertSpec
from pipelines.imitate_refine import (
    BC_ALONE,
    BC_RL,
    SCRATCH,
    ImitateRefineConfig,
    NoisyExpert,
    Refiner,
    _prepare,
    clone_policy,
    demonstration_returns,
    fit_critic_to_demonstrations,
    make_expert,
    refine_factory,
    run_imitate_refine,
    scratch_factory,
    summarize,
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
            SCRATCH: {0: curve([0, 100, 200, 300], [10.0, 60.0, 100.0, 120.0])},
            BC_ALONE: {0: curve([0, 300], [90.0, 90.0])},
            BC_RL: {0: curve([0, 100, 200, 300], [90.0, 85.0, 130.0, 140.0])},
        }

    cfg = ImitateRefineConfig(tolerance=0.05, max_drop=0.1, margin=0.1)
    (fig,), claims = summarize(
        FakeComparison(), cfg, expert_returns={0: 100.0}, demo_steps={0: 7}, budget=300
    )
    assert (fig.threshold, fig.steps_scratch, fig.steps_refined, fig.demo_steps) == (95.0, 200, 200, 7)
    # Scratch ends at 120: within 5% is 114, which BC then RL first reaches at step 200 (> 300 / 3).
    assert fig.scratch_target == pytest.approx(114.0) and fig.steps_refined_to_scratch_final == 200
    assert fig.gain_over_expert == pytest.approx(0.4) and fig.gain_over_bc == pytest.approx(50.0 / 90.0)
    assert fig.min_ratio == pytest.approx(-5.0 / 90.0)
    assert claims == {"faster": False, "no_collapse": True, "beats_expert": True, "third_of_steps": False}
    # Negative returns (Pendulum): -300 is 25% above -400.
    FakeComparison.curves[BC_RL][0] = curve([0, 300], [-500.0, -300.0])
    FakeComparison.curves[BC_ALONE][0] = curve([0, 300], [-500.0, -500.0])
    (fig,), claims = summarize(FakeComparison(), cfg, expert_returns={0: -400.0}, demo_steps={}, budget=300)
    assert fig.gain_over_expert == pytest.approx(0.25) and fig.gain_over_bc == pytest.approx(0.4)
    assert claims["beats_expert"] and claims["no_collapse"]


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="handover_std"):
        ImitateRefineConfig(handover_std=0.0)
    with pytest.raises(ValueError, match="demo_episodes"):
        ImitateRefineConfig(demo_episodes=0)
    with pytest.raises(ValueError, match="anchor_decay"):
        ImitateRefineConfig(anchor_decay=2.0)
    with pytest.raises(ValueError, match="margin"):
        ImitateRefineConfig(margin=-0.1)


def test_what_cannot_work_is_refused_before_any_job(tmp_path):
    out = tmp_path / "never"
    with pytest.raises(ValueError, match="'lqr' needs a linear-quadratic environment"):
        make_expert(gym.make("Pendulum-v1"), "lqr")
    with pytest.raises(ValueError, match="expert: expected one of"):
        run_imitate_refine(out, env_id="Pendulum-v1", expert="nosuch")
    # CartPole-v1 has discrete actions: its default sampling-MPC expert cannot plan on it.
    with pytest.raises(ValueError, match="samples continuous action sequences"):
        run_imitate_refine(out, env_id="CartPole-v1", budget=100, runner="serial")
    with pytest.raises(ValueError, match="refiner: expected one of"):
        run_imitate_refine(out, env_id="Pendulum-v1", refiner="gpomdp")
    with pytest.raises(ValueError, match="env_id: cannot make 'NoSuchEnv-v0'"):
        run_imitate_refine(out, env_id="NoSuchEnv-v0", expert="mppi")
    # An expert of other spaces.
    from mbpg.policies import LinearFeedbackPolicy

    other = gym.make("mbpg/LinearQuadratic-v0", preset="cartpole")
    foreign = LinearFeedbackPolicy(
        other.observation_space, other.action_space, feedback_gain=np.zeros((1, 4))
    )
    with pytest.raises(ValueError, match="expert: its action_space .* differs"):
        run_imitate_refine(out, env_id="InvertedPendulum-v5", expert=foreign, runner="serial")
    # A deterministic clone cannot start an on-policy learner.
    from mbpg.policies import DeterministicMLPPolicy

    def deterministic(env, seed):
        return DeterministicMLPPolicy(env.observation_space, env.action_space, hidden_sizes=(8,))

    with pytest.raises(ValueError, match="learns on-policy and needs a stochastic policy"):
        run_imitate_refine(out, expert="lqr", refiner="ppo", policy=deterministic, runner="serial")
    # The process runner pickles the plan: a local function cannot go.
    with pytest.raises(ValueError, match="cannot be pickled"):
        run_imitate_refine(out, expert="lqr", refiner="td3", policy=deterministic, runner="process")
    with pytest.raises(ValueError, match="pretrain_critic"):
        run_imitate_refine(
            out, refiner="td3", runner="serial", config=ImitateRefineConfig(pretrain_critic=True)
        )
    assert not out.exists()  # nothing was started or written


def test_clone_fits_the_mean_and_sets_the_handover_std():
    env = gym.make("InvertedPendulum-v5")
    expert = make_expert(env, "lqr")
    from imitation import collect_demonstrations
    from mbpg.policies import GaussianMLPPolicy

    demos = collect_demonstrations(expert, env, episodes=1, seed=0)
    cfg = ImitateRefineConfig(handover_std=0.25, bc_epochs=30)
    torch.manual_seed(0)
    policy = clone_policy(GaussianMLPPolicy(env.observation_space, env.action_space), demos, cfg, seed=0)
    np.testing.assert_allclose(policy.log_std.detach().exp().numpy(), [0.25], rtol=1e-6)
    assert policy.log_std.requires_grad  # the refiner learns it after the hand-over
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
    # PPO with the critic fit, so the KL-anchored and the critic-fitting paths both run.
    cfg = ImitateRefineConfig(
        demo_episodes=1, bc_epochs=20, pretrain_critic=True, critic_rounds=1, critic_epochs=2
    )
    result = run_imitate_refine(
        tmp_path, budget=512, seeds=(0,), eval_episodes=1, config=cfg, runner="serial", progress=False
    )
    for name in ("csv", "png", "summary"):
        assert result.paths[name].is_file() and result.paths[name].stat().st_size > 0
    summary = json.loads(result.paths["summary"].read_text())
    assert summary["imitate_refine"]["seeds"][0]["seed"] == 0
    assert summary["imitate_refine"]["refiner"] == "ppo"
    (fig,) = result.seeds
    assert fig.expert_return == 1000.0  # the LQR balances for the whole episode
    assert fig.demo_steps == 1000 and len(list(tmp_path.glob("demos_*/demos_seed0.npz"))) == 1
    assert set(result.comparison.entries) == {SCRATCH, BC_ALONE, BC_RL, "expert (LQR)"}
    assert "faster to the expert's return" in result.table()


def test_td3_refiner_starts_from_the_clone_with_the_demonstrations_in_its_buffer(tmp_path):
    from imitation import collect_demonstrations
    from mbpg.learners import TD3, SquaredDistanceAnchor
    from mbpg.policies import DeterministicMLPPolicy

    cfg = ImitateRefineConfig(demo_episodes=1, bc_epochs=30, actor_warmup_updates=50)
    env = gym.make("InvertedPendulum-v5")
    plan = _prepare(
        env,
        expert=ExpertSpec.parse("lqr"),
        refiner=Refiner.parse("td3"),
        policy=None,
        config=cfg,
        seed=0,
        runner="serial",
        cache_dir=str(tmp_path),
    )
    assert plan.handover == {"learning_starts": 0, "warmup_actions": "policy", "actor_warmup_updates": 50}
    learner = refine_factory(env, 0, plan=plan)
    assert isinstance(learner, TD3) and isinstance(learner.policy, DeterministicMLPPolicy)
    # One terminated-free LQR episode of 1000 steps: 999 transitions with a known next observation.
    assert learner.buffer.size == 999 and learner.total_steps == 0
    assert learner.config.warmup_actions == "policy" and learner.config.actor_warmup_updates == 50
    (term,) = learner.loss_terms
    assert isinstance(term, SquaredDistanceAnchor) and term.coef == 0.4
    demos = collect_demonstrations(make_expert(env, "lqr"), env, episodes=1, seed=1)
    err = np.abs(learner.policy.act(demos.observations[:200]) - demos.actions[:200])
    assert float(err.mean()) < 0.1, float(err.mean())  # the clone acts like the expert
    scratch = scratch_factory(env, 0, plan=plan)
    assert (
        isinstance(scratch, TD3) and scratch.config.warmup_actions == "uniform" and scratch.buffer.size == 0
    )


def test_pipeline_smoke_with_the_td3_refiner(tmp_path):
    cfg = ImitateRefineConfig(demo_episodes=1, bc_epochs=10, actor_warmup_updates=20)
    result = run_imitate_refine(
        tmp_path,
        refiner="td3",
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


def test_a_task_expert_and_learner_it_was_not_built_around(tmp_path):
    # The LQ cart-pole with its Riccati feedback as the user's own expert object, refined by A2C.
    from mbpg.policies import LinearFeedbackPolicy

    env = gym.make("mbpg/LinearQuadratic-v0", preset="scalar")
    K, _ = env.unwrapped.riccati()
    expert = LinearFeedbackPolicy(env.observation_space, env.action_space, feedback_gain=K)
    result = run_imitate_refine(
        tmp_path,
        env_id="mbpg/LinearQuadratic-v0",
        env_kwargs={"preset": "scalar"},
        expert=expert,
        refiner="a2c",
        budget=400,
        seeds=(0,),
        eval_episodes=10,
        # The action box is +-20: noise of 1% of it still shows the clone states off the expert's path.
        config=ImitateRefineConfig(demo_episodes=3, bc_epochs=200, demo_noise=0.01),
        runner="serial",
        progress=False,
    )
    (fig,) = result.seeds
    assert result.refiner == "a2c" and result.expert == "expert (LinearFeedbackPolicy)"
    # The clone of a linear gain on a scalar system is close to the expert.
    assert fig.bc_return == pytest.approx(fig.expert_return, rel=0.25), (fig.bc_return, fig.expert_return)


def test_demonstrations_from_a_file(tmp_path):
    from imitation import collect_demonstrations

    env = gym.make("InvertedPendulum-v5")
    demos = collect_demonstrations(NoisyExpert(make_expert(env, "lqr"), 0.1, seed=0), env, episodes=2, seed=0)
    path = demos.save(tmp_path / "mine.npz")
    result = run_imitate_refine(
        tmp_path / "run",
        expert=str(path),
        budget=256,
        seeds=(0,),
        eval_episodes=1,
        config=ImitateRefineConfig(bc_epochs=10),
        runner="serial",
        progress=False,
    )
    (fig,) = result.seeds
    assert fig.expert_return == pytest.approx(float(demos.episode_returns().mean()))
    assert fig.demo_steps == len(demos)
    assert set(result.comparison.entries) == {SCRATCH, BC_ALONE, BC_RL}  # the file is a line, not a job
    with pytest.raises(ValueError, match="holds 2 episodes"):
        run_imitate_refine(tmp_path / "x", expert=str(path), config=ImitateRefineConfig(demo_episodes=3))
    with pytest.raises(ValueError, match="does not fit"):
        run_imitate_refine(tmp_path / "x", env_id="Pendulum-v1", expert=str(path))


def _plan(tmp_path, env, refiner, config, expert="lqr"):
    return _prepare(
        env,
        expert=ExpertSpec.parse(expert),
        refiner=Refiner.parse(refiner),
        policy=None,
        config=config,
        seed=0,
        runner="serial",
        cache_dir=str(tmp_path),
    )


def test_ppo_refine_stage_defaults_leave_scratch_at_the_zoo_settings(tmp_path):
    from mbpg.learners import PPO, KLAnchor

    env = gym.make("InvertedPendulum-v5")
    plan = _plan(tmp_path, env, "ppo", ImitateRefineConfig(demo_episodes=1, bc_epochs=5, critic_epochs=2))
    # The critic is fitted by default for a refiner with a state-value critic; PPO's vf_coef is halved.
    assert plan.config.pretrain_critic is True and plan.handover == {"vf_coef": 0.25} and not plan.off_policy
    learner = refine_factory(env, 0, plan=plan)
    assert isinstance(learner, PPO) and learner.config.vf_coef == 0.25
    (term,) = learner.loss_terms
    assert isinstance(term, KLAnchor) and term.coef == 1.0 and term.decay == 0.7
    assert scratch_factory(env, 0, plan=plan).config.vf_coef == 0.5
    # Off for a refiner without one; given explicitly, kept (and the anchor's settings too).
    td3 = _plan(tmp_path, env, "td3", ImitateRefineConfig(demo_episodes=1))
    assert td3.config.pretrain_critic is False and td3.off_policy
    cfg = ImitateRefineConfig(
        demo_episodes=1, bc_epochs=5, pretrain_critic=False, anchor_coef=0.5, anchor_decay=0.9
    )
    learner = refine_factory(env, 0, plan=_plan(tmp_path, env, "ppo", cfg))
    assert (learner.loss_terms[0].coef, learner.loss_terms[0].decay) == (0.5, 0.9)


def test_sac_refiner_starts_from_the_clone_with_the_demonstrations_in_its_buffer(tmp_path):
    from mbpg.learners import SAC, KLAnchor

    env = gym.make("InvertedPendulum-v5")
    plan = _plan(tmp_path, env, "sac", ImitateRefineConfig(demo_episodes=1, bc_epochs=30))
    assert plan.off_policy and plan.handover == {"learning_starts": 0, "actor_warmup_updates": 1000}
    assert plan.config.pretrain_critic is False
    learner = refine_factory(env, 0, plan=plan)
    assert isinstance(learner, SAC) and learner.config.learning_starts == 0
    assert learner.buffer.size == 999 and learner.total_steps == 0  # 1000 steps, 999 known next states
    # The KL anchor decays per gradient step, as slowly as TD3's squared distance.
    (term,) = learner.loss_terms
    assert isinstance(term, KLAnchor) and term.coef == 1.0 and term.decay == 0.9998
    scratch = scratch_factory(env, 0, plan=plan)
    assert scratch.buffer.size == 0 and scratch.config.learning_starts == SAC.default_config().learning_starts
    with pytest.raises(ValueError, match="needs an on-policy refiner"):
        _plan(tmp_path, env, "sac", ImitateRefineConfig(imitation="gail"))


def test_td3_refiner_updates_on_the_demonstrations_before_its_first_step(tmp_path):
    env = gym.make("InvertedPendulum-v5")
    cfg = ImitateRefineConfig(demo_episodes=1, bc_epochs=5, actor_warmup_updates=50, demo_updates=7)
    plan = _plan(tmp_path, env, "td3", cfg)
    assert plan.handover["actor_warmup_updates"] == 57  # the actor still waits 50 updates online
    learner = refine_factory(env, 0, plan=plan)
    assert learner.critic_updates == 7 and learner.total_steps == 0 and learner.buffer.size == 999
    # The actor did not move: its Polyak target, a copy of the clone, still equals it.
    pairs = zip(learner.actor_target.parameters(), learner.policy.parameters(), strict=True)
    assert all(torch.equal(a, b) for a, b in pairs)
    assert not all(
        torch.equal(a, b)
        for a, b in zip(*(c.parameters() for c in (learner.critics, learner.critic_target)), strict=True)
    )
    assert learner.loss_terms[0].coef == 0.4  # no actor step yet, so the anchor has not decayed
    with pytest.raises(ValueError, match="demo_updates"):
        ImitateRefineConfig(demo_updates=-1)


def test_the_clone_is_fitted_once_per_seed_and_kept_for_the_other_job(tmp_path):
    import dataclasses

    from pipelines.imitate_refine import bc_factory

    env = gym.make("InvertedPendulum-v5")
    plan = _plan(tmp_path, env, "ppo", ImitateRefineConfig(demo_episodes=1, bc_epochs=5))
    torch.manual_seed(0)
    first = bc_factory(env, 0, plan=plan).state_dict()  # fits, keeps the weights
    (kept,) = tmp_path.glob("clone_seed0_*.pt")
    torch.manual_seed(0)
    second = bc_factory(env, 0, plan=plan).state_dict()  # reads them back
    torch.manual_seed(0)
    fresh = bc_factory(env, 0, plan=dataclasses.replace(plan, cache_dir=None)).state_dict()  # fits again
    for key, value in first.items():
        assert torch.equal(value, second[key]) and torch.equal(value, fresh[key]), key
    other = dataclasses.replace(plan, config=dataclasses.replace(plan.config, bc_epochs=6))
    bc_factory(env, 0, plan=other)  # other BC settings: another clone, not the kept one
    assert len(list(tmp_path.glob("clone_seed0_*.pt"))) == 2 and kept.is_file()
