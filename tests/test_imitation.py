"""Demonstrations, behaviour cloning and DAgger (imitation): known answers and bad input."""

from __future__ import annotations

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import mbpg.envs  # noqa: F401  (registers the ids)
from imitation.bc import BCConfig, BehaviorCloning
from imitation.dagger import DAgger, DAggerConfig, MixturePolicy
from imitation.demonstrations import Demonstrations, collect_demonstrations
from mbpg.policies import LinearFeedbackPolicy, LinearGaussianPolicy, SoftmaxPolicy
from mbpg.rollout import evaluate

LQ = "mbpg/LinearQuadratic-v0"


def lq_expert(preset: str = "scalar") -> tuple[gym.Env, LinearFeedbackPolicy, np.ndarray]:
    env = gym.make(LQ, preset=preset)
    K, _ = env.unwrapped.riccati()
    return env, LinearFeedbackPolicy(env.observation_space, env.action_space, feedback_gain=K), K


@pytest.fixture(scope="module")
def scalar_demos() -> tuple[Demonstrations, np.ndarray]:
    env, expert, K = lq_expert()
    return collect_demonstrations(expert, env, episodes=3, seed=0), K


FAST_BC = BCConfig(learning_rate=0.05, epochs=200, batch_size=256, validation_fraction=0.0)


def test_collect_records_complete_episodes_and_returns(scalar_demos):
    demos, K = scalar_demos
    assert demos.num_episodes == 3 and len(demos) == 150  # horizon 50, truncated
    assert demos.name == "LinearFeedbackPolicy"
    # Noise-free labels: every action is exactly -K x of its observation.
    np.testing.assert_allclose(demos.actions, -demos.observations @ K.T, rtol=0, atol=1e-12)
    returns = demos.episode_returns()
    starts = demos.episode_starts
    np.testing.assert_allclose(returns[1], demos.rewards[starts[1] : starts[2]].sum())
    summary = demos.returns_summary()
    assert summary["mean"] == pytest.approx(returns.mean()) and summary["min"] == pytest.approx(returns.min())
    one = demos.slice([1])
    np.testing.assert_array_equal(one.observations, demos.observations[50:100])
    merged = demos.slice(slice(0, 1)).merge(demos.slice(slice(1, 3)))
    np.testing.assert_array_equal(merged.actions, demos.actions)
    np.testing.assert_array_equal(merged.episode_lengths, demos.episode_lengths)


def test_collect_passes_env_kwargs_to_an_environment_id():
    _, expert, K = lq_expert("cartpole")
    demos = collect_demonstrations(expert, LQ, episodes=2, seed=0, env_kwargs={"preset": "cartpole"})
    assert demos.observation_space.shape == (4,) and demos.num_episodes == 2
    np.testing.assert_allclose(demos.actions, -demos.observations @ K.T, rtol=0, atol=1e-12)


@pytest.mark.parametrize("kind", ["gaussian", "feedback"])
def test_bc_recovers_the_lqr_gain(scalar_demos, kind):
    demos, K = scalar_demos
    env = gym.make(LQ)
    if kind == "gaussian":
        # Fixed sigma: the likelihood of noise-free data has its maximum at W = -K; a learned sigma
        # would run to 0 and the loss to -inf.
        policy = LinearGaussianPolicy(env.observation_space, env.action_space, std=1.0, learn_std=False)
    else:
        policy = LinearFeedbackPolicy(env.observation_space, env.action_space)
    metrics = BehaviorCloning(policy, FAST_BC).fit(demos)
    W = policy.gain if kind == "gaussian" else -policy.feedback_gain
    np.testing.assert_allclose(W, -K, atol=1e-3)
    assert len(metrics.train_loss) == 200 and metrics.validation_loss == () and not metrics.stopped_early


def test_bc_categorical_recovers_the_greedy_tabular_expert():
    env = gym.make("mbpg/TwoState-v0", horizon=10)
    expert = SoftmaxPolicy(env.observation_space, env.action_space)
    expert.theta = np.array([[-2.0, 3.0], [2.0, -3.0]])  # theta[a, s]: switch in state 0, stay in 1
    demos = collect_demonstrations(expert, env, episodes=4, seed=1)
    assert set(np.unique(demos.observations)) == {0, 1}
    learner = SoftmaxPolicy(env.observation_space, env.action_space)
    BehaviorCloning(learner, BCConfig(learning_rate=0.1, epochs=50, validation_fraction=0.0)).fit(demos)
    states = np.array([0, 1])
    np.testing.assert_array_equal(
        learner.act(states, deterministic=True), expert.act(states, deterministic=True)
    )


def test_bc_early_stopping_restores_the_best_epoch(scalar_demos):
    demos, _ = scalar_demos
    env = gym.make(LQ)
    policy = LinearGaussianPolicy(env.observation_space, env.action_space, std=0.5)
    cfg = BCConfig(
        learning_rate=0.05, epochs=300, validation_fraction=0.2, patience=3, entropy_coef=0.01, seed=3
    )
    metrics = BehaviorCloning(policy, cfg).fit(demos)
    assert metrics.num_validation == 30 and metrics.num_train == 120
    assert len(metrics.validation_loss) == len(metrics.train_loss)
    assert metrics.validation_loss[metrics.best_epoch] == min(metrics.validation_loss)
    if metrics.stopped_early:
        assert len(metrics.train_loss) == metrics.best_epoch + 1 + cfg.patience


def test_bc_is_deterministic_given_the_seed(scalar_demos):
    demos, _ = scalar_demos
    env = gym.make(LQ)
    gains = []
    for _ in range(2):
        policy = LinearGaussianPolicy(env.observation_space, env.action_space)
        BehaviorCloning(policy, BCConfig(epochs=5, seed=7)).fit(demos)
        gains.append(torch.nn.utils.parameters_to_vector(policy.parameters()).detach().numpy())
    np.testing.assert_array_equal(gains[0], gains[1])


def test_save_load_round_trip_and_overwrite(tmp_path, scalar_demos):
    demos, _ = scalar_demos
    path = demos.save(tmp_path / "demos.npz")
    loaded = Demonstrations.load(path)
    for f in ("observations", "actions", "rewards", "episode_lengths", "terminated"):
        np.testing.assert_array_equal(getattr(loaded, f), getattr(demos, f))
        assert getattr(loaded, f).dtype == getattr(demos, f).dtype
    assert loaded.name == demos.name
    assert loaded.observation_space.mismatch(demos.observation_space) is None
    assert loaded.action_space.mismatch(demos.action_space) is None
    with pytest.raises(FileExistsError, match="demos.npz"):
        demos.slice([0]).save(path)
    assert len(Demonstrations.load(path)) == 150  # untouched
    demos.slice([0]).save(path, overwrite=True)
    assert len(Demonstrations.load(path)) == 50
    assert [p.name for p in tmp_path.iterdir()] == ["demos.npz"]  # no temporary left behind


def test_foreign_files_are_refused(tmp_path):
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match="other.npz.*format"):
        Demonstrations.load(other)
    text = tmp_path / "notes.txt"
    text.write_text("not an archive")
    with pytest.raises(ValueError, match="notes.txt"):
        Demonstrations.load(text)


def test_nan_and_empty_are_refused(scalar_demos):
    demos, _ = scalar_demos
    obs = demos.observations.copy()
    obs[7] = np.nan
    with pytest.raises(ValueError, match="observations: NaN or inf at transition 7"):
        dataclasses.replace(demos, observations=obs)
    with pytest.raises(ValueError, match="empty"):
        dataclasses.replace(
            demos,
            observations=obs[:0],
            actions=demos.actions[:0],
            rewards=demos.rewards[:0],
            episode_lengths=np.zeros(0, dtype=np.int64),
            terminated=np.zeros(0, dtype=bool),
        )


def test_mismatched_spaces_are_refused(scalar_demos):
    demos, _ = scalar_demos
    env = gym.make(LQ, preset="cartpole")
    policy = LinearGaussianPolicy(env.observation_space, env.action_space)
    with pytest.raises(ValueError, match="observation_space differs.*shape"):
        BehaviorCloning(policy).fit(demos)
    bounded = spaces.Box(-1.0, 1.0, (1,), np.float64)
    scalar = gym.make(LQ)
    with pytest.raises(ValueError, match="action_space differs.*low"):
        demos.check_fits((scalar.observation_space, bounded))
    _, cart_expert, _ = lq_expert("cartpole")
    cart = collect_demonstrations(cart_expert, env, episodes=1, seed=0)
    with pytest.raises(ValueError, match="merge: observation_space does not match"):
        demos.merge(cart)


def test_config_validation_names_the_field():
    with pytest.raises(ValueError, match="BCConfig.validation_fraction"):
        BCConfig(validation_fraction=1.0)
    with pytest.raises(ValueError, match="BCConfig.batch_size"):
        BCConfig(batch_size=0)
    with pytest.raises(ValueError, match="DAggerConfig.beta_decay"):
        DAggerConfig(beta_decay=1.5)
    with pytest.raises(ValueError, match="DAggerConfig.beta_schedule"):
        DAggerConfig(beta_schedule="linear")
    env = gym.make(LQ)
    with pytest.raises(ValueError, match="entropy_coef"):
        BehaviorCloning(
            LinearFeedbackPolicy(env.observation_space, env.action_space), BCConfig(entropy_coef=0.1)
        )


def test_beta_schedules():
    assert [DAggerConfig(beta0=1.0, beta_decay=0.5).beta(i) for i in range(3)] == [1.0, 0.5, 0.25]
    assert [DAggerConfig(beta_schedule="expert_first").beta(i) for i in range(3)] == [1.0, 0.0, 0.0]


def test_mixture_is_seeded_and_picks_per_step():
    env, expert, K = lq_expert()
    learner = LinearFeedbackPolicy(env.observation_space, env.action_space)  # acts 0
    obs = np.ones((1000, 1))
    a = MixturePolicy(expert, learner, 0.3, np.random.default_rng(0), learner_deterministic=True).act(obs)
    b = MixturePolicy(expert, learner, 0.3, np.random.default_rng(0), learner_deterministic=True).act(obs)
    np.testing.assert_array_equal(a, b)
    from_expert = np.isclose(a[:, 0], -K[0, 0])
    assert np.all(from_expert | (a[:, 0] == 0.0))
    assert 0.25 < from_expert.mean() < 0.35


def test_dagger_aggregates_expert_labels_and_recovers_the_gain():
    env, expert, K = lq_expert()
    policy = LinearFeedbackPolicy(env.observation_space, env.action_space)
    cfg = DAggerConfig(rounds=3, episodes_per_round=1, beta_decay=0.5, eval_episodes=2, seed=0)
    result = DAgger(expert, policy, env, config=cfg, bc_config=FAST_BC).run()
    totals = [r.total_labels for r in result.rounds]
    assert totals == [50, 100, 150] and [r.new_labels for r in result.rounds] == [50, 50, 50]
    assert [r.beta for r in result.rounds] == [1.0, 0.5, 0.25]
    assert result.rounds[0].expert_step_fraction == 1.0
    data = result.demonstrations
    assert len(data) == 150 and data.num_episodes == 3
    # Every visited state, whoever acted there, is labelled with the expert's action.
    np.testing.assert_allclose(data.actions, -data.observations @ K.T, rtol=0, atol=1e-12)
    np.testing.assert_allclose(policy.feedback_gain, K, atol=1e-3)
    expert_return = evaluate(expert, env, episodes=2, seed=cfg.seed + 10_000).mean
    assert result.rounds[-1].eval_return == pytest.approx(expert_return, rel=1e-3)


def test_bc_on_discrete_observations_with_a_start():
    import gymnasium as gym
    from gymnasium import spaces as sp

    from imitation import BCConfig, BehaviorCloning, collect_demonstrations
    from mbpg.policies import SoftmaxPolicy

    class Shifted(gym.Env):
        observation_space = sp.Discrete(2, start=3)
        action_space = sp.Discrete(2)

        def reset(self, *, seed=None, options=None):
            super().reset(seed=seed)
            self.s = int(self.np_random.integers(3, 5))
            return self.s, {}

        def step(self, action):
            return self.s, 0.0, True, False, {}

    class Expert:  # action 1 in observation 3, action 0 in observation 4
        observation_space, action_space = Shifted.observation_space, Shifted.action_space

        def act(self, obs, *, deterministic=False):
            return (np.asarray(obs) == 3).astype(np.int64)

        def reset(self):
            pass

    demos = collect_demonstrations(Expert(), Shifted(), episodes=40, seed=0)
    student = SoftmaxPolicy(Shifted.observation_space, Shifted.action_space)
    BehaviorCloning(student, BCConfig(learning_rate=0.5, epochs=50, seed=0)).fit(demos)
    np.testing.assert_array_equal(student.act(np.array([3, 4]), deterministic=True), [1, 0])


def test_bc_counts_its_optimizer_steps(scalar_demos):
    demos, _ = scalar_demos
    env = gym.make(LQ)
    policy = LinearFeedbackPolicy(env.observation_space, env.action_space)
    cfg = BCConfig(epochs=3, batch_size=64, validation_fraction=0.0, patience=None)
    metrics = BehaviorCloning(policy, cfg).fit(demos)
    assert metrics.optimizer_steps == 3 * 3  # 150 transitions in batches of 64: 3 per epoch
    lstsq = BehaviorCloning(policy, BCConfig(method="lstsq", validation_fraction=0.0)).fit(demos)
    assert lstsq.optimizer_steps == 0


def test_dagger_evaluates_on_eval_env():
    env, expert, K = lq_expert()
    short = gym.make(LQ, horizon=10)
    policy = LinearFeedbackPolicy(env.observation_space, env.action_space)
    cfg = DAggerConfig(rounds=2, episodes_per_round=1, eval_episodes=2, seed=0)
    result = DAgger(expert, policy, short, config=cfg, bc_config=FAST_BC, eval_env=env).run()
    assert [r.new_labels for r in result.rounds] == [10, 10]  # rolled out on the short copy
    assert result.rounds[-1].eval_return == pytest.approx(evaluate(policy, env, episodes=2, seed=10_000).mean)
    assert result.rounds[-1].eval_return != pytest.approx(
        evaluate(policy, short, episodes=2, seed=10_000).mean
    )


@pytest.mark.slow
def test_dagger_beats_bc_at_equal_labels_and_equal_optimizer_steps(tmp_path):
    """bench/dagger_vs_bc.py --quick (CartPole-v1, LQR expert, MLP learner, 4 seeds): at the first
    budgets past the expert's own episode DAgger's policy returns more than BC's fitted with as many
    Adam steps; BC with only one DAgger round's epochs is worse still (the optimiser-step confound)."""
    import json
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    subprocess.run(
        [sys.executable, str(root / "bench" / "dagger_vs_bc.py"), "--quick", "--output", str(tmp_path)],
        check=True,
        cwd=root,
        capture_output=True,
        timeout=900,
    )
    data = json.loads((tmp_path / "results.json").read_text())
    runs = data["runs"]
    assert len(runs) == 4 and all(len(r["rounds"]) == 5 for r in runs)
    for run in runs:
        first = run["rounds"][0]  # round 0: the same expert episode, the same steps, the same result
        assert (
            first["dagger"] == first["bc_equal_steps"]
            and first["dagger_steps"] == first["bc_equal_steps_steps"]
        )
        for r in run["rounds"]:
            assert r["bc_equal_steps_steps"] >= r["dagger_steps"]  # BC never gets fewer steps
    # Rounds 1-2 (about 250-500 labels), before both saturate at 500: DAgger ahead on average and on
    # at least 3 of the 4 seeds (6 of 6 in the full benchmark; the gap is about 1.5 standard errors
    # per round, so a single seed may go either way).
    advantage = [sum(r["dagger"] - r["bc_equal_steps"] for r in run["rounds"][1:3]) for run in runs]
    assert np.mean(advantage) > 0 and sum(a > 0 for a in advantage) >= 3, advantage
    one_fit = np.mean([r["bc_one_fit"] for run in runs for r in run["rounds"][1:]])
    equal = np.mean([r["bc_equal_steps"] for run in runs for r in run["rounds"][1:]])
    assert one_fit < equal
