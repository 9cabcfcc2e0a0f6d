"""One parametrised contract test per interface: every Policy, DynamicsModel and Learner goes through it.

Add each new implementation to the lists below (dm_env's EnvironmentTestMixin and gymnasium's
check_env play the same part for environments; see test_envs.py for those).
"""

import dataclasses
import functools

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

import mbpg
import planners
from mbpg import zoo
from mbpg.interfaces import capabilities
from mbpg.models import (
    CartPoleModel,
    EnsembleModel,
    GymCartPoleModel,
    LinearModel,
    LinearRegressionModel,
    MujocoModel,
    PendulumModel,
    Transitions,
)
from mbpg.policies import (
    CategoricalMLPPolicy,
    DeterministicMLPPolicy,
    GaussianMLPPolicy,
    LinearFeedbackPolicy,
    LinearGaussianPolicy,
    LinearThresholdPolicy,
    SoftmaxPolicy,
    TanhGaussianPolicy,
)

BOX_OBS = spaces.Box(-np.inf, np.inf, (3,), np.float64)
BOX_ACT = spaces.Box(-2.0, 2.0, (2,), np.float64)
DISC_ACT = spaces.Discrete(3)

POLICIES = {
    "linear-gaussian": lambda: LinearGaussianPolicy(BOX_OBS, BOX_ACT),
    "softmax": lambda: SoftmaxPolicy(BOX_OBS, DISC_ACT),
    "softmax-tabular": lambda: SoftmaxPolicy(spaces.Discrete(4), DISC_ACT),
    "gaussian-mlp": lambda: GaussianMLPPolicy(BOX_OBS, BOX_ACT),
    "categorical-mlp": lambda: CategoricalMLPPolicy(BOX_OBS, DISC_ACT),
    "tanh-gaussian": lambda: TanhGaussianPolicy(BOX_OBS, BOX_ACT),
    "deterministic-mlp": lambda: DeterministicMLPPolicy(BOX_OBS, BOX_ACT),
    "linear-feedback": lambda: LinearFeedbackPolicy(BOX_OBS, BOX_ACT, feedback_gain=np.ones((2, 3))),
    "random": lambda: zoo.RandomPolicy(BOX_OBS, BOX_ACT, seed=0),
    "linear-threshold": lambda: LinearThresholdPolicy(BOX_OBS, spaces.Discrete(2), weight=np.ones(3)),
}


@pytest.mark.parametrize("name", sorted(POLICIES))
def test_policy_contract(name):
    policy = POLICIES[name]()
    assert isinstance(policy, mbpg.Policy)
    obs_space = policy.observation_space
    one = obs_space.sample() if isinstance(obs_space, spaces.Discrete) else np.zeros(obs_space.shape) + 0.3
    batch = np.stack([one] * 5)
    a1 = policy.act(one)
    ab = policy.act(batch)
    act_shape = () if isinstance(policy.action_space, spaces.Discrete) else policy.action_space.shape
    assert np.shape(a1) == act_shape
    assert ab.shape == (5, *act_shape)
    det = policy.act(batch, deterministic=True)
    if not isinstance(policy, zoo.RandomPolicy):
        # float32 networks may differ in the last bit between batch sizes (BLAS blocking)
        np.testing.assert_allclose(
            det, np.stack([policy.act(one, deterministic=True)] * 5), rtol=1e-5, atol=1e-7
        )
    policy.reset()  # a no-op or a real reset, but always callable
    if isinstance(policy, mbpg.StochasticPolicy):
        x = torch.as_tensor(batch)
        lp = policy.log_prob(x, torch.as_tensor(ab))
        assert lp.shape == (5,) and torch.isfinite(lp).all()
        # The one-pass sample_and_log_prob draws what sample draws, with the density log_prob gives.
        a = policy.sample(x, generator=torch.Generator().manual_seed(7))
        a2, lp2 = policy.sample_and_log_prob(x, generator=torch.Generator().manual_seed(7))
        torch.testing.assert_close(a2, a)
        torch.testing.assert_close(lp2, policy.log_prob(x, a2))


def _fitted(model):
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(400, 2)), rng.normal(size=(400, 1))
    nxt = LinearModel(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])).step(x, u)
    model.fit(Transitions(x, u, nxt), **({"epochs": 2} if isinstance(model, EnsembleModel) else {}))
    return model


MODELS = {
    "linear-regression": lambda: _fitted(LinearRegressionModel()),
    "ensemble": lambda: _fitted(EnsembleModel(2, 1, ensemble_size=2, hidden_sizes=(16,))),
    "linear": lambda: LinearModel(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])),
    "cartpole": lambda: CartPoleModel(),
    "pendulum": lambda: PendulumModel(),
    "gym-cartpole": lambda: GymCartPoleModel(continuous=True),
    "mujoco-inverted-pendulum": lambda: MujocoModel.from_env(
        gym.make("InvertedPendulum-v5"), linearize_integrator="euler"
    ),
}


@pytest.mark.parametrize("name", sorted(MODELS))
def test_dynamics_model_contract(name):
    model = MODELS[name]()
    assert isinstance(model, mbpg.DynamicsModel)
    caps = capabilities(model)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(4, model.state_dim)) * 0.1
    u = rng.normal(size=(4, model.action_dim))
    nxt = model.step(x, u)
    assert isinstance(nxt, np.ndarray) and nxt.shape == x.shape and np.isfinite(nxt).all()
    # numpy and torch agree, batch and single agree
    if "torch_step" in caps:
        nxt_t = model.torch_step(torch.as_tensor(x), torch.as_tensor(u))
        np.testing.assert_allclose(
            nxt_t.detach().numpy(), nxt, atol=1e-12 if nxt_t.dtype == torch.float64 else 1e-5
        )
    np.testing.assert_allclose(model.step(x[0], u[0]), nxt[0], atol=1e-6)
    if "linearize" in caps:
        A, B = model.linearize(x[0], u[0])
        assert A.shape == (model.state_dim, model.state_dim) and B.shape == (
            model.state_dim,
            model.action_dim,
        )
    if "rollout" in caps:  # the horizon in one call equals the steps one by one
        plan = rng.normal(size=(4, 3, model.action_dim))
        rolled = model.rollout(x, plan)
        state = x
        for t in range(3):
            state = model.step(state, plan[:, t])
            np.testing.assert_allclose(rolled[:, t], state, atol=1e-6)
    if "predict" in caps:
        mean, var = model.predict(x, u)
        assert mean.shape == x.shape and var.shape == x.shape and np.all(np.asarray(var) >= 0)


# Every learner, through its zoo factory (the defaults a user gets), on the scalar LQ problem; PETS
# plans with CEM at every real step, so it runs with a small planner and ensemble here.
SMALL_PETS = {
    "horizon": 5,
    "num_samples": 20,
    "num_elites": 4,
    "iterations": 2,
    "particles": 2,
    "hidden_sizes": (16, 16),
    "initial_steps": 50,
    "steps_per_fit": 100,
    "fit_epochs": 3,
}
LEARNERS = {
    name: functools.partial(factory, **SMALL_PETS) if name.startswith("pets") else factory
    for name, factory in zoo.ENTRIES.items()
    if name not in ("random", "lqr")
}


def _learned_tensors(learner):
    """The policy's parameters; for a planning learner (PETS), its model's."""
    policy = learner.policy
    return list(policy.parameters()) if hasattr(policy, "parameters") else list(learner.model.parameters())


@pytest.mark.parametrize("name", sorted(LEARNERS))
def test_learner_contract(name, tmp_path):
    env = gym.make("mbpg/LinearQuadratic-v0")
    learner = LEARNERS[name](env, 0)
    assert isinstance(learner, mbpg.Learner)
    assert isinstance(learner.policy, mbpg.Policy)
    calls = []
    result = learner.learn(env, total_steps=200, progress=False, callback=lambda lr, m: calls.append(m))
    assert isinstance(result, mbpg.TrainResult) and result.total_steps >= 200
    assert calls and isinstance(calls[0], mbpg.UpdateMetrics)
    learner.save(tmp_path / "ck.pt")
    other = LEARNERS[name](env, 1)
    other.load(tmp_path / "ck.pt", config="checkpoint")
    for p, q in zip(_learned_tensors(learner), _learned_tensors(other), strict=True):
        assert torch.equal(p, q)
    assert isinstance(learner.policy.act(env.observation_space.sample()), np.ndarray)


def _lqr():
    env = gym.make("mbpg/LinearQuadratic-v0", preset="cartpole")
    p = env.unwrapped
    return planners.LQR(
        p.problem.A,
        p.problem.B,
        p.problem.Q,
        p.problem.R,
        discount=p.discount,
        observation_space=env.observation_space,
        action_space=env.action_space,
    )


def _finite_lqr():
    env = gym.make("mbpg/LinearQuadratic-v0", preset="cartpole")
    p = env.unwrapped
    return planners.FiniteHorizonLQR(
        p.problem.A,
        p.problem.B,
        p.problem.Q,
        p.problem.R,
        horizon=10,
        past_horizon="restart",
        observation_space=env.observation_space,
        action_space=env.action_space,
    )


def _ilqr():
    model = PendulumModel()
    return planners.ILQR(
        model,
        planners.pendulum_swing_up_cost(),
        planners.ILQRConfig(horizon=10, max_iterations=5),
        action_low=-2.0,
        action_high=2.0,
    )


PENDULUM = gym.make("Pendulum-v1")


def _mpc():
    return planners.pendulum_swing_up_mpc(
        config=planners.MPCConfig(horizon=8),
        observation_space=PENDULUM.observation_space,
        action_space=PENDULUM.action_space,
    )


def _cem():
    return planners.CEM(
        PendulumModel(),
        planners.CEMConfig(horizon=8, num_samples=32, num_elites=4, iterations=2, seed=0),
        observation_space=PENDULUM.observation_space,
        action_space=PENDULUM.action_space,
    )


def _mppi():
    return planners.MPPI(
        PendulumModel(),
        planners.MPPIConfig(horizon=8, num_samples=32, seed=0),
        observation_space=PENDULUM.observation_space,
        action_space=PENDULUM.action_space,
    )


def _mcts():
    env = planners.ConnectFourEnv(preset="connect_three")
    return planners.MCTS(
        env.unwrapped.game,
        planners.MCTSConfig(num_simulations=30, seed=0),
        observation_space=env.observation_space,
        action_space=env.action_space,
    )


PLANNERS = {
    "mcts": _mcts,
    "lqr": _lqr,
    "finite-horizon-lqr": _finite_lqr,
    "ilqr": _ilqr,
    "mpc": _mpc,
    "cem": _cem,
    "mppi": _mppi,
}


@pytest.mark.parametrize("name", sorted(PLANNERS))
def test_planner_contract(name):
    planner = PLANNERS[name]()
    assert isinstance(planner, mbpg.Planner) and isinstance(planner, mbpg.Policy)
    space = planner.observation_space
    obs = np.zeros(space.shape, dtype=space.dtype) + (0 if name == "mcts" else 0.05)
    if space.shape == (3,):  # the pendulum observes (cos, sin, velocity)
        obs = np.array([np.cos(0.3), np.sin(0.3), 0.1])
    result = planner.plan(obs)
    assert isinstance(result, mbpg.PlanResult)
    if isinstance(planner.action_space, spaces.Discrete):  # a plan of action indices [H]
        assert result.actions.ndim == 1 and all(planner.action_space.contains(int(a)) for a in result.actions)
    else:
        assert result.actions.ndim == 2 and result.actions.shape[1] == planner.action_space.shape[0]
        assert result.states.shape[0] == result.actions.shape[0] + 1
    assert isinstance(result.success, bool) and isinstance(result.status, str)
    planner.reset()
    action = planner.act(obs)
    if name in ("cem", "mppi", "mcts"):  # sampling planners draw new samples on every plan
        assert planner.action_space.contains(np.asarray(action).astype(planner.action_space.dtype))
    else:
        np.testing.assert_allclose(action, result.actions[0], atol=1e-8)
    planner.reset()


# The learned-reward variants are the same learners with a reward head: their bitwise resume is
# tested in tests/test_pets.py (round trip), test_dyna.py and test_bptt.py, so not repeated here.
@pytest.mark.parametrize("name", sorted(n for n in LEARNERS if not n.endswith("-learned-reward")))
def test_training_continues_identically_after_a_load(name, tmp_path):
    # A checkpoint holds the learner's whole state (policy, critics, optimisers, buffers, generators,
    # counters); episodes running in the environment at save time are not part of it, so both runs
    # continue on a freshly made environment.
    def fresh_env():
        return gym.make("mbpg/LinearQuadratic-v0")

    def small(learner):
        # Shorter batches than the zoo's defaults keep the test fast; the mechanism is the same.
        cfg = learner.config
        sizes = {
            k: v
            for k, v in (("n_steps", 64), ("batch_size", 32), ("learning_starts", 100))
            if hasattr(cfg, k)
        }
        learner.config = dataclasses.replace(cfg, **sizes)
        return learner

    original = small(LEARNERS[name](fresh_env(), 0))
    original.learn(fresh_env(), total_steps=300, progress=False)
    original.save(tmp_path / "ck.pt")
    restored = LEARNERS[name](fresh_env(), 5)  # another seed and sizes: everything must come from the file
    restored.load(tmp_path / "ck.pt", config="checkpoint")
    original.learn(fresh_env(), total_steps=300, progress=False)
    restored.learn(fresh_env(), total_steps=300, progress=False)
    for p, q in zip(_learned_tensors(original), _learned_tensors(restored), strict=True):
        assert torch.equal(p, q)
    assert original.total_steps == restored.total_steps
