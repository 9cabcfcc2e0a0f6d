"""Learned dynamics models: least squares (known answers) and the probabilistic ensemble."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mbpg.checkpoint import CheckpointError
from mbpg.interfaces import DynamicsModel, capabilities
from mbpg.models.learned import EnsembleModel, FitMetrics, LinearRegressionModel, Transitions
from mbpg.models.pendulum import PendulumModel
from mbpg.rollout import Batch
from planners.sampling_mpc import CEM, CEMConfig
from tests.toy_envs import BoundedDriftEnv


def random_linear_system(seed: int, n: int = 3, m: int = 2, num: int = 200, noise: float = 0.0):
    rng = np.random.default_rng(seed)
    A, B, c = rng.normal(size=(n, n)) * 0.5, rng.normal(size=(n, m)), rng.normal(size=n)
    x, u = rng.normal(size=(num, n)), rng.normal(size=(num, m))
    y = x @ A.T + u @ B.T + c + noise * rng.normal(size=(num, n))
    return A, B, c, Transitions(x, u, y)


def pendulum_transitions(seed: int, num: int = 2000, speed: float = 6.0) -> Transitions:
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.uniform(-np.pi, np.pi, num), rng.uniform(-speed, speed, num)])
    u = rng.uniform(-2.0, 2.0, (num, 1))
    return Transitions(x, u, PendulumModel().step(x, u))


def small_ensemble(seed: int = 0, **kwargs) -> EnsembleModel:
    options = dict(ensemble_size=3, hidden_sizes=(32, 32), batch_size=64, learning_rate=3e-3, seed=seed)
    options.update(kwargs)
    return EnsembleModel(2, 1, **options)


@pytest.fixture(scope="module")
def fitted():
    """A small ensemble on 2,000 random pendulum transitions (about 1 s)."""
    model = small_ensemble()
    metrics = model.fit(pendulum_transitions(0), epochs=30, seed=0)
    return model, metrics


# -- Transitions --------------------------------------------------------------------------------------


def test_transitions_validation_names_the_field():
    x, u = np.zeros((5, 2)), np.zeros((5, 1))
    with pytest.raises(ValueError, match=r"actions: expected 5 rows.*\(4, 1\)"):
        Transitions(x, np.zeros((4, 1)), x)
    with pytest.raises(ValueError, match=r"next_states: expected shape \(5, 2\).*\(5, 3\)"):
        Transitions(x, u, np.zeros((5, 3)))
    with pytest.raises(ValueError, match=r"rewards: expected shape \(5,\)"):
        Transitions(x, u, x, np.zeros(4))
    bad = x.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match=r"states: expected finite values.*1 of 5 rows"):
        Transitions(bad, u, x)
    with pytest.raises(ValueError, match=r"next_states: expected finite"):
        Transitions(x, u, np.where(bad == bad, x, np.inf))
    with pytest.raises(ValueError, match=r"states: expected shape \[N, dim\]"):
        Transitions(np.zeros((5, 2, 1)), u, x)
    assert Transitions(x, np.zeros(5), x).actions.shape == (5, 1)
    with pytest.raises(ValueError, match=r"terminated: expected shape \(5,\), got \(4,\)"):
        Transitions(x, u, x, np.zeros(5), np.zeros(4, bool))
    with pytest.raises(ValueError, match=r"terminated: expected booleans"):
        Transitions(x, u, x, None, np.full(5, 0.5))
    flags = Transitions(x, u, x, None, np.array([0, 1, 0, 0, 1]))
    assert flags.terminated.dtype == bool and flags.subset(np.array([1, 2])).terminated.tolist() == [
        True,
        False,
    ]


def test_transitions_from_batch_takes_the_valid_steps():
    T, N = 3, 2
    obs = np.arange(T * N * 2, dtype=float).reshape(T, N, 2)
    valid = np.array([[True, True], [True, False], [False, False]])
    batch = Batch(
        obs=obs,
        actions=np.arange(T * N, dtype=float).reshape(T, N, 1),
        rewards=np.arange(T * N, dtype=float).reshape(T, N),
        next_obs=obs + 100.0,
        terminated=np.array([[False, True], [True, False], [False, False]]),
        truncated=np.zeros((T, N), bool),
        valid=valid,
        log_probs=np.full((T, N), np.nan),
        episode_returns=np.zeros(0),
        episode_lengths=np.zeros(0, int),
        starts_fresh=np.ones(N, bool),
    )
    tr = Transitions.from_batch(batch)
    assert len(tr) == 3
    np.testing.assert_array_equal(tr.states, obs[valid])
    np.testing.assert_array_equal(tr.next_states, obs[valid] + 100.0)
    np.testing.assert_array_equal(tr.actions[:, 0], [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(tr.rewards, [0.0, 1.0, 2.0])
    np.testing.assert_array_equal(tr.terminated, [False, True, True])


# -- least squares ------------------------------------------------------------------------------------


def test_linear_regression_recovers_a_noise_free_system_exactly():
    A, B, c, tr = random_linear_system(0)
    model = LinearRegressionModel(ridge=0.0)
    metrics = model.fit(tr, holdout_fraction=0.2, seed=1)
    np.testing.assert_allclose(model.A, A, atol=1e-8)
    np.testing.assert_allclose(model.B, B, atol=1e-8)
    np.testing.assert_allclose(model.c, c, atol=1e-8)
    assert metrics.holdout_normalized_mse < 1e-16 and metrics.epochs == 1
    # The default tiny ridge is still within 1e-8 on this well-conditioned data.
    ridge = LinearRegressionModel()
    ridge.fit(tr)
    np.testing.assert_allclose(ridge.linearize(np.zeros(3), np.zeros(2))[0], A, atol=1e-8)
    assert np.isnan(ridge.fit(tr).holdout_loss)  # no holdout, no holdout metrics


def test_linear_regression_with_noise_within_standard_errors():
    noise = 0.1
    A, B, c, tr = random_linear_system(3, num=400, noise=noise)
    model = LinearRegressionModel(ridge=0.0)
    metrics = model.fit(tr)
    phi = np.hstack([tr.states, tr.actions, np.ones((len(tr), 1))])
    se = noise * np.sqrt(np.diag(np.linalg.inv(phi.T @ phi)))  # [p], same for every output row
    theta_hat = np.hstack([model.A, model.B, model.c[:, None]])
    theta = np.hstack([A, B, c[:, None]])
    z = np.abs(theta_hat - theta) / se[None, :]
    assert z.max() < 4.0, z
    np.testing.assert_allclose(model.residual_var, noise**2, rtol=0.25)
    assert metrics.train_loss == pytest.approx(noise**2, rel=0.25)
    # Predictive variance: noise near the data, more far from it.
    _, var_near = model.predict(np.zeros(3), np.zeros(2))
    _, var_far = model.predict(np.full(3, 50.0), np.zeros(2))
    assert (var_near < 1.1 * noise**2).all() and (var_far > 2 * var_near).all()


def test_linear_regression_step_torch_save_load(tmp_path):
    _, _, _, tr = random_linear_system(1, noise=0.01)
    model = LinearRegressionModel()
    model.fit(tr)
    assert isinstance(model, DynamicsModel)
    assert {"fit", "predict", "linearize", "torch_step"} <= capabilities(model)
    x, u = tr.states[:7], tr.actions[:7]
    xt = torch.tensor(x, requires_grad=True)
    out = model.torch_step(xt, torch.tensor(u))
    np.testing.assert_allclose(out.detach().numpy(), model.step(x, u), rtol=1e-12)
    out.sum().backward()
    np.testing.assert_allclose(xt.grad.numpy(), np.tile(model.A.sum(0), (7, 1)), rtol=1e-12)
    np.testing.assert_allclose(model.step(x[0], u[0]), model.step(x, u)[0])
    path = model.save(tmp_path / "lin.ckpt")
    loaded = LinearRegressionModel.load(path)
    np.testing.assert_array_equal(loaded.step(x, u), model.step(x, u))
    np.testing.assert_array_equal(loaded.predict(x, u)[1], model.predict(x, u)[1])


def test_linear_regression_bad_input():
    with pytest.raises(ValueError, match="ridge: expected a non-negative"):
        LinearRegressionModel(ridge=-1.0)
    with pytest.raises(RuntimeError, match="not fitted"):
        LinearRegressionModel().step(np.zeros(2), np.zeros(1))
    _, _, _, tr = random_linear_system(0, num=5)
    with pytest.raises(
        ValueError, match=r"transitions: expected at least 6 training samples for ridge=0, got 5"
    ):
        LinearRegressionModel(ridge=0.0).fit(tr)
    with pytest.raises(
        ValueError, match=r"transitions: expected at least 20 samples for holdout_fraction=0.1"
    ):
        LinearRegressionModel().fit(tr, holdout_fraction=0.1)
    with pytest.raises(ValueError, match=r"holdout_fraction: expected a number in \[0, 1\)"):
        LinearRegressionModel().fit(tr, holdout_fraction=1.0)


# -- ensemble -----------------------------------------------------------------------------------------


def test_ensemble_layers_are_batched_with_member_weights():
    model = small_ensemble()
    shapes = [tuple(layer.weight.shape) for layer in (*model.hidden, model.head)]
    assert shapes == [(3, 3, 32), (3, 32, 32), (3, 32, 4)]


def test_ensemble_fits_the_pendulum(fitted):
    model, metrics = fitted
    assert isinstance(metrics, FitMetrics)
    # Measured 0.0006, 0.0074, 0.0015 over seeds 0-2 (these settings): 1 - R^2 of the state change.
    assert metrics.holdout_normalized_mse < 0.02
    assert np.isfinite(metrics.train_loss) and np.isfinite(metrics.holdout_loss)
    assert 0.9 <= metrics.calibration <= 1.0  # noise-free data: residuals well inside 2 std
    test = pendulum_transitions(7, num=300)
    pred = model.step(test.states, test.actions)
    delta = test.next_states - test.states
    assert ((pred - test.next_states) ** 2).mean(0).max() < 0.05 * delta.var(0).max()


def test_ensemble_variance_larger_away_from_the_data(fitted):
    model, _ = fitted
    rng = np.random.default_rng(5)
    near = np.column_stack([rng.uniform(-1, 1, 200), rng.uniform(-1, 1, 200)])
    far = np.column_stack([rng.uniform(8, 10, 200), rng.uniform(15, 20, 200)])  # data: |theta_dot| <= 6
    u = rng.uniform(-2, 2, (200, 1))
    mean, var = model.predict(near, u)
    assert mean.shape == var.shape == (200, 2) and (var > 0).all()
    # Measured ratios 28, 217, 278 over seeds 0-2.
    assert model.predict(far, u)[1].mean() > 5.0 * var.mean()
    # Total variance = mean aleatoric + spread of the member means.
    means, variances = model.predict_members(near, u)
    np.testing.assert_allclose(var, variances.mean(0) + means.var(0), rtol=1e-5)


def test_ensemble_step_members_matches_each_member(fitted):
    model, _ = fitted
    rng = np.random.default_rng(2)
    x = np.column_stack([rng.uniform(-2, 2, 11), rng.uniform(-3, 3, 11)])
    u = rng.uniform(-2, 2, (11, 1))
    members = rng.integers(0, 3, 11)
    means, _ = model.predict_members(x, u)
    out = model.step_members(x, u, members)
    np.testing.assert_allclose(out, means[members, np.arange(11)], rtol=1e-5, atol=1e-6)
    out_t = model.step_members(torch.tensor(x), torch.tensor(u), torch.tensor(members))
    assert out_t.dtype == torch.float64
    np.testing.assert_allclose(out_t.detach().numpy(), out, rtol=1e-6)
    drawn = model.step_members(x, u, members, sample=True)
    assert np.isfinite(drawn).all() and not np.allclose(drawn, out)
    with pytest.raises(ValueError, match=r"members: expected indices in \[0, 3\)"):
        model.step_members(x, u, np.full(11, 3))
    with pytest.raises(ValueError, match=r"members: expected integers of shape \(11,\)"):
        model.step_members(x, u, np.zeros(10, int))


def test_ensemble_torch_step_is_differentiable():
    model = small_ensemble(dtype=torch.float64, hidden_sizes=(8,))
    model.fit(pendulum_transitions(1, num=200), epochs=2, seed=0)
    x = torch.tensor([[0.3, -0.5], [1.0, 2.0]], dtype=torch.float64, requires_grad=True)
    u = torch.tensor([[0.1], [-1.0]], dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(model.torch_step, (x, u))
    np.testing.assert_allclose(
        model.torch_step(x, u).detach().numpy(), model.step(x.detach().numpy(), u.detach().numpy())
    )


def test_ensemble_fit_is_deterministic_and_save_load_round_trips(tmp_path):
    data = pendulum_transitions(3, num=400)
    a, b = small_ensemble(seed=4), small_ensemble(seed=4)
    ma, mb = a.fit(data, epochs=3, seed=9), b.fit(data, epochs=3, seed=9)
    assert ma == mb
    for pa, pb in zip(a.state_dict().values(), b.state_dict().values(), strict=True):
        assert torch.equal(pa, pb)
    x, u = data.states[:20], data.actions[:20]
    path = a.save(tmp_path / "ens.ckpt")
    loaded = EnsembleModel.load(path)
    np.testing.assert_array_equal(loaded.predict(x, u)[0], a.predict(x, u)[0])
    np.testing.assert_array_equal(loaded.predict(x, u)[1], a.predict(x, u)[1])
    # A flipped byte in the middle of the file is caught by the checksum (or the container).
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError):
        EnsembleModel.load(path)
    lin = LinearRegressionModel()
    lin.fit(random_linear_system(0)[3])
    with pytest.raises(CheckpointError, match="expected a EnsembleModel checkpoint"):
        EnsembleModel.load(lin.save(tmp_path / "lin.ckpt"))


def test_ensemble_bad_input_is_named():
    model = small_ensemble()
    with pytest.raises(RuntimeError, match="not fitted"):
        model.predict(np.zeros(2), np.zeros(1))
    with pytest.raises(
        ValueError, match=r"transitions: expected at least 10 samples for holdout_fraction=0.2"
    ):
        model.fit(pendulum_transitions(0, num=9))
    with pytest.raises(ValueError, match=r"holdout_fraction: expected a number in \(0, 1\), got 0"):
        model.fit(pendulum_transitions(0, num=50), holdout_fraction=0.0)
    with pytest.raises(ValueError, match=r"transitions: expected state/action dims \(2, 1\), got \(3, 2\)"):
        model.fit(random_linear_system(0)[3])
    with pytest.raises(ValueError, match="hidden_sizes: expected a non-empty tuple"):
        EnsembleModel(2, 1, hidden_sizes=())
    with pytest.raises(ValueError, match="ensemble_size: expected a positive integer"):
        EnsembleModel(2, 1, ensemble_size=0)
    assert not model.fitted  # nothing was trained on the rejected inputs


def test_cem_plans_on_the_ensemble_with_trajectory_sampling(fitted):
    model, _ = fitted
    calls = []
    original = model.step_members

    def spy(state, action, members):
        calls.append(np.asarray(members).copy())
        return original(state, action, members)

    model.step_members = spy
    try:
        planner = CEM(
            model,
            CEMConfig(horizon=5, num_samples=20, num_elites=5, iterations=2, particles=3, seed=0),
            reward=PendulumModel().reward,
            action_low=-2.0,
            action_high=2.0,
        )
        result = planner.plan(np.array([0.5, 0.0]))
    finally:
        del model.step_members
    assert result.actions.shape == (5, 1) and np.isfinite(result.actions).all()
    assert (np.abs(result.actions) <= 2.0).all() and np.isfinite(result.cost)
    assert result.states.shape == (6, 2) and np.isfinite(result.states).all()
    assert calls and set(np.concatenate(calls).tolist()) == {0, 1, 2}


def test_ensemble_early_stopping_restores_and_reports():
    model = small_ensemble(patience=2, min_improvement=0.5)
    metrics = model.fit(pendulum_transitions(4, num=300), epochs=200, seed=0)
    # Halving the holdout MSE every 2 epochs cannot last 200 epochs.
    assert metrics.stopped_early and metrics.epochs < 200
    full = small_ensemble().fit(pendulum_transitions(4, num=300), epochs=2, seed=0)
    assert not full.stopped_early and full.epochs == 2


def test_ensemble_non_finite_loss_leaves_the_model_unchanged():
    data = pendulum_transitions(5, num=200)
    model = small_ensemble(learning_rate=1e30)
    with pytest.raises(FloatingPointError, match="non-finite training loss"):
        model.fit(data, epochs=20, seed=0)
    assert not model.fitted
    fresh = small_ensemble(learning_rate=1e30)
    for p, q in zip(model.state_dict().values(), fresh.state_dict().values(), strict=True):
        assert torch.equal(p, q)


# -- reward and termination heads ---------------------------------------------------------------------


def pendulum_reward_transitions(seed: int, num: int = 2000) -> Transitions:
    """Random pendulum transitions with Pendulum-v1's reward, the fixed quadratic
    ``-(theta^2 + 0.1 theta_dot^2 + 0.001 u^2)`` of the state (theta in [-pi, pi]) and torque."""
    data = pendulum_transitions(seed, num=num)
    return Transitions(
        data.states, data.actions, data.next_states, PendulumModel().reward(data.states, data.actions)
    )


def drift_transitions(seed: int, num: int = 2000) -> Transitions:
    """BoundedDriftEnv steps from states spread over the termination boundary ``|x_0| = 1``."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.3, 1.3, (num, 2))
    a = rng.uniform(-1.0, 1.0, (num, 2))
    nxt = x + BoundedDriftEnv.STEP * a
    return Transitions(x, a, nxt, BoundedDriftEnv.reward(x, a), BoundedDriftEnv.terminated(x, a, nxt))


@pytest.fixture(scope="module")
def fitted_reward():
    """A small ensemble with a reward head on 2,000 random pendulum transitions."""
    model = small_ensemble(predict_reward=True)
    metrics = model.fit(pendulum_reward_transitions(0), epochs=30, seed=0)
    return model, metrics


def test_the_learned_reward_matches_the_known_quadratic_on_held_out_transitions(fitted_reward):
    model, metrics = fitted_reward
    # The fit's own holdout, and fresh transitions from another seed: 1 - R^2 of the reward below
    # 0.01, and the error within 0.15 of the reward's range (about 10) on nearly every row.
    assert metrics.holdout_reward_normalized_mse < 0.01, metrics
    assert metrics.holdout_normalized_mse < 0.05, metrics  # the dynamics are learned as well
    test = pendulum_reward_transitions(7, num=500)
    mean, var = model.reward_prediction(test.states, test.actions)
    assert mean.shape == var.shape == (500,) and np.all(var > 0)
    error = mean - test.rewards
    assert np.mean(error**2) / np.var(test.rewards) < 0.01
    assert np.quantile(np.abs(error), 0.95) < 0.15, np.quantile(np.abs(error), 0.95)


def test_the_termination_head_learns_a_known_rule():
    model = EnsembleModel(
        2,
        2,
        ensemble_size=2,
        hidden_sizes=(32, 32),
        batch_size=128,
        learning_rate=3e-3,
        predict_termination=True,
    )
    metrics = model.fit(drift_transitions(0, num=1500), epochs=40, seed=0)
    test = drift_transitions(1, num=1000)
    assert 0.15 < test.terminated.mean() < 0.5  # both classes well represented
    predicted = model.termination_probability(test.states, test.actions) > 0.5
    accuracy = float((predicted == test.terminated).mean())
    recall = float(predicted[test.terminated].mean())
    # Errors only within a thin band around the boundary |x_0 + 0.2 a_0| = 1: accuracy above 0.95,
    # and above 0.85 on the terminal transitions alone.
    assert accuracy > 0.95 and recall > 0.85, (accuracy, recall)
    assert (
        metrics.holdout_termination_accuracy > 0.95 and metrics.holdout_termination_balanced_accuracy > 0.85
    )
    assert np.isnan(metrics.holdout_reward_normalized_mse)  # no reward head


def test_heads_shapes_numpy_and_torch(fitted_reward):
    model, _ = fitted_reward
    x, u = pendulum_transitions(3, num=6).states, pendulum_transitions(3, num=6).actions
    members = np.array([0, 1, 2, 0, 1, 2])
    nxt, reward, prob = model.transition_members(x, u, members, sample=False)
    assert nxt.shape == (6, 2) and reward.shape == (6,) and prob is None
    # The next state is step_members'; the reward that of the same member.
    np.testing.assert_array_equal(nxt, model.step_members(x, u, members, sample=False))
    for e in range(3):
        alone = model.transition_members(x, u, np.full(6, e), sample=False)[1]
        np.testing.assert_allclose(reward[members == e], alone[members == e], rtol=1e-5, atol=1e-5)
    mean, var = model.reward_prediction(x[0], u[0])
    assert np.ndim(mean) == 0 and np.ndim(var) == 0
    # torch in, torch out, differentiable in the action.
    ut = torch.as_tensor(u, dtype=torch.float64).requires_grad_(True)
    _, rt, _ = model.transition_members(torch.as_tensor(x), ut, torch.as_tensor(members), sample=False)
    assert rt.dtype == torch.float64 and rt.shape == (6,)
    rt.sum().backward()
    assert ut.grad is not None and torch.isfinite(ut.grad).all()
    np.testing.assert_allclose(rt.detach().numpy(), reward, rtol=1e-5, atol=1e-5)
    # Sampling draws reward and next state jointly from the model's generator.
    a = model.transition_members(x, u, members, sample=True)
    assert not np.array_equal(a[1], reward) and a[0].shape == (6, 2)


def test_heads_errors_are_named(fitted):
    plain, _ = fitted
    x, u = np.zeros((3, 2)), np.zeros((3, 1))
    with pytest.raises(
        RuntimeError, match="reward_prediction: expected a model built with predict_reward=True"
    ):
        plain.reward_prediction(x, u)
    with pytest.raises(RuntimeError, match="termination_probability.*predict_termination=True"):
        plain.termination_probability(x, u)
    assert plain.transition_members(x, u, np.zeros(3, int))[1:] == (None, None)
    with pytest.raises(ValueError, match="predict_reward: expected a bool"):
        EnsembleModel(2, 1, predict_reward="yes")
    with_reward = small_ensemble(predict_reward=True)
    with pytest.raises(ValueError, match=r"transitions: expected rewards \[N\].*predict_reward=True"):
        with_reward.fit(pendulum_transitions(0, num=50))
    with_done = small_ensemble(predict_termination=True)
    with pytest.raises(ValueError, match=r"transitions: expected terminated \[N\]"):
        with_done.fit(pendulum_reward_transitions(0, num=50))
    assert not with_reward.fitted and not with_done.fitted
    with pytest.raises(
        ValueError, match="state_dict: expected the state of an EnsembleModel with predict_reward=False"
    ):
        small_ensemble().load_state_dict(with_reward.state_dict())
    with pytest.raises(ValueError, match="predict_termination=True, got one with predict_termination=False"):
        with_done.load_state_dict(small_ensemble().state_dict())


def test_heads_save_load_and_leave_the_state_part_alone(tmp_path):
    data = drift_transitions(2, num=300)
    model = EnsembleModel(
        2, 2, ensemble_size=2, hidden_sizes=(8,), predict_reward=True, predict_termination=True
    )
    plain = EnsembleModel(2, 2, ensemble_size=2, hidden_sizes=(8,))
    # The extra heads are drawn after the state head: the same initial state part.
    for name in ("hidden.0.weight", "head.weight", "max_logvar"):
        assert torch.equal(model.state_dict()[name], plain.state_dict()[name])
    metrics = model.fit(data, epochs=3, seed=1)
    assert np.isfinite(metrics.holdout_reward_normalized_mse) and np.isfinite(
        metrics.holdout_termination_accuracy
    )
    loaded = EnsembleModel.load(model.save(tmp_path / "heads.ckpt"))
    assert loaded.predict_reward and loaded.predict_termination
    x, u = data.states[:10], data.actions[:10]
    for a, b in zip(
        loaded.transition_members(x, u, np.arange(10) % 2, sample=False),
        model.transition_members(x, u, np.arange(10) % 2, sample=False),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)
    np.testing.assert_array_equal(loaded.termination_probability(x, u), model.termination_probability(x, u))


def test_interleaved_members_take_the_reshape_path_with_the_sorted_paths_results(fitted_reward, monkeypatch):
    # Row i on member i % E (PETS's particles) is grouped by a reshape instead of a sort; the rows,
    # their order within each member, and so the draws of the generator, are the same.
    import mbpg.models.ensemble as ensemble

    model, _ = fitted_reward
    rng = np.random.default_rng(3)
    E = model.ensemble_size
    x, u = rng.uniform(-1, 1, (4 * E, 2)), rng.uniform(-2, 2, (4 * E, 1))
    members = np.arange(4 * E) % E

    def run():
        model._sample_generator.manual_seed(11)
        return model.transition_members(x, u, members, sample=True)

    fast = run()
    with monkeypatch.context() as m:
        m.setattr(ensemble.torch, "equal", lambda a, b: False)  # take the general, sorting path
        slow = run()
    for a, b in zip(fast[:2], slow[:2], strict=True):
        np.testing.assert_array_equal(a, b)
    # And each row is its own member's mean prediction.
    means, _ = model.predict_members(x, u)
    rows = model.step_members(x, u, members, sample=False)
    np.testing.assert_allclose(rows, means[members, np.arange(4 * E)], rtol=1e-5, atol=1e-6)  # float32
