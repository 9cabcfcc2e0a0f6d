"""The seed environments: gymnasium contract, seeding, validation, known-answer dynamics."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, SyncVectorEnv

import mbpg.envs
from mbpg.envs import (
    AliasedGridworldEnv,
    LinearQuadraticEnv,
    LinearQuadraticVectorEnv,
    NACCartPoleEnv,
    RockPaperScissorsEnv,
    TwoStateEnv,
)
from mbpg.envs.linear_quadratic import DEFAULT_DISCOUNT, DEFAULT_HORIZON
from mbpg.models import CartPoleModel, LinearModel

IDS = mbpg.envs.registered_ids()


def test_registered_ids_and_descriptions():
    assert IDS == [
        "mbpg/LinearQuadratic-v0",
        "mbpg/TwoState-v0",
        "mbpg/AliasedGridworld-v0",
        "mbpg/RockPaperScissors-v0",
        "mbpg/NACCartPole-v0",
        "mbpg/ApprenticeshipGridworld-v0",
        "mbpg/ContinuousBandit-v0",
    ]
    for env_id in IDS:
        assert env_id in gym.registry
        assert mbpg.envs.describe(env_id)
    with pytest.raises(ValueError, match="env_id"):
        mbpg.envs.describe("mbpg/Nope-v0")
    mbpg.envs.register_all()  # a second registration is a no-op, not a warning or an error


@pytest.mark.parametrize("env_id", IDS)
def test_check_env(env_id):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # infinite Box bounds and wrapper notices are expected
        check_env(gym.make(env_id).unwrapped)
        check_env(gym.make(env_id))


def _trajectory(env: gym.Env, seed: int, steps: int = 30) -> list:
    obs, _ = env.reset(seed=seed)
    env.action_space.seed(seed)
    out = [np.asarray(obs).copy()]
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(env.action_space.sample())
        out.append((np.asarray(obs).copy(), reward, terminated, truncated))
        if terminated or truncated:
            obs, _ = env.reset()
            out.append(np.asarray(obs).copy())
    return out


def _same(a, b) -> bool:
    def equal(x, y):
        if isinstance(x, tuple):
            return np.array_equal(x[0], y[0]) and x[1:] == y[1:]
        return np.array_equal(x, y)

    return all(equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.parametrize("env_id", IDS)
def test_same_seed_same_trajectory(env_id):
    kwargs = {"opponent": "biased"} if "Rock" in env_id else {}
    first = _trajectory(gym.make(env_id, **kwargs), seed=7)
    second = _trajectory(gym.make(env_id, **kwargs), seed=7)
    assert _same(first, second)
    assert not _same(first, _trajectory(gym.make(env_id, **kwargs), seed=8))


BAD_ACTIONS = {
    "mbpg/LinearQuadratic-v0": [np.zeros(2), np.array([np.nan]), np.array([21.0]), 0.5],
    "mbpg/TwoState-v0": [2, -1, 0.5, np.array([0])],
    "mbpg/AliasedGridworld-v0": [4, -1, 1.0],
    "mbpg/RockPaperScissors-v0": [3, -1, 1.5],
    "mbpg/NACCartPole-v0": [np.array([31.0]), np.array([np.nan]), np.zeros(2)],
    "mbpg/ContinuousBandit-v0": [np.full(10, 11.0), np.full(10, np.nan), np.zeros(3)],
    "mbpg/ApprenticeshipGridworld-v0": [4, -1, 1.5],
}


@pytest.mark.parametrize("env_id", IDS)
def test_bad_actions_raise_naming_the_action(env_id):
    env = gym.make(env_id).unwrapped
    env.reset(seed=0)
    for action in BAD_ACTIONS[env_id]:
        with pytest.raises(ValueError, match="^action"):
            env.step(action)


@pytest.mark.parametrize("env_id", IDS)
def test_unknown_kwargs_and_reset_options_raise_type_error(env_id):
    with pytest.raises(TypeError, match="bogus"):
        gym.make(env_id, bogus=1)
    with pytest.raises(TypeError, match="bogus"):
        gym.make(env_id).unwrapped.reset(seed=0, options={"bogus": 1})


@pytest.mark.parametrize(
    ("env_id", "kwargs", "name"),
    [
        ("mbpg/LinearQuadratic-v0", dict(horizon=0), "horizon"),
        ("mbpg/LinearQuadratic-v0", dict(discount=1.5), "discount"),
        ("mbpg/LinearQuadratic-v0", dict(Q=[[-1.0]]), "Q"),
        ("mbpg/LinearQuadratic-v0", dict(preset="pendulum"), "preset"),
        ("mbpg/LinearQuadratic-v0", dict(action_bound=-1.0), "action_bound"),
        ("mbpg/LinearQuadratic-v0", dict(noise_std=0.1, noise_cov=[[1.0]]), "noise_std"),
        ("mbpg/LinearQuadratic-v0", dict(A=np.eye(2)), "B"),
        ("mbpg/TwoState-v0", dict(variant="episodic"), "variant"),
        ("mbpg/TwoState-v0", dict(variant="average", discount=0.9), "discount"),
        ("mbpg/TwoState-v0", dict(start_state=2), "start_state"),
        ("mbpg/AliasedGridworld-v0", dict(horizon=-1), "horizon"),
        ("mbpg/RockPaperScissors-v0", dict(opponent=[0.5, 0.5, 0.5]), "opponent"),
        ("mbpg/RockPaperScissors-v0", dict(opponent="random"), "opponent"),
        ("mbpg/RockPaperScissors-v0", dict(rounds=0), "rounds"),
        ("mbpg/NACCartPole-v0", dict(force_bound=-1.0), "force_bound"),
        ("mbpg/NACCartPole-v0", dict(pole_mass=0.0), "pole_mass"),
    ],
)
def test_bad_constructor_values_name_the_argument(env_id, kwargs, name):
    with pytest.raises(ValueError, match=f"^{name}:"):
        gym.make(env_id, **kwargs)


# ---------------------------------------------------------------- linear-quadratic


def test_lq_step_known_answer():
    env = LinearQuadraticEnv(
        A=[[2.0]], B=[[1.0]], Q=[[3.0]], R=[[5.0]], init_mean=[1.0], init_cov=[[0.0]], horizon=3
    )
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float64 and obs.tolist() == [1.0] and info == {}
    # r = -(3 * 1^2 + 5 * 0.5^2) = -4.25 of the current state; x' = 2 * 1 + 0.5.
    obs, reward, terminated, truncated, _ = env.step(np.array([0.5]))
    assert obs.tolist() == [2.5] and reward == -4.25 and not terminated and not truncated
    obs, reward, _, truncated, _ = env.step(np.array([-5.0]))
    assert obs.tolist() == [0.0] and reward == -(3 * 6.25 + 5 * 25.0) and not truncated
    _, reward, _, truncated, _ = env.step(np.array([0.0]))
    assert reward == 0.0 and truncated  # third step: the horizon


def test_lq_presets():
    scalar = gym.make("mbpg/LinearQuadratic-v0").unwrapped
    p = scalar.problem
    assert (p.A, p.B, p.Q, p.R) == ([[0.9]], [[1.0]], [[1.0]], [[1.0]])
    assert p.noise_cov[0, 0] == pytest.approx(0.01)
    assert (p.horizon, p.discount, p.action_bound) == (50, 0.95, 20.0)
    assert scalar.action_space.high.tolist() == [20.0]
    unbounded = gym.make("mbpg/LinearQuadratic-v0", action_bound=None).unwrapped
    assert np.isinf(unbounded.action_space.high).all()
    assert np.isinf(unbounded.action_space.low).all()
    cart = gym.make("mbpg/LinearQuadratic-v0", preset="cartpole").unwrapped
    np.testing.assert_array_equal(cart.problem.Q, np.diag([1.25, 1.0, 12.0, 0.25]))
    assert cart.problem.R.tolist() == [[0.01]]
    assert cart.action_space.high.tolist() == [30.0]
    dt, m, mc, l, g = 1 / 60, 0.15, 1.0, 0.75, 9.81
    assert cart.problem.A[1, 2] == pytest.approx(-dt * m * g / mc)
    assert cart.problem.A[3, 2] == pytest.approx(dt * (mc + m) * g / (mc * l))
    assert cart.problem.B[:, 0] == pytest.approx([0.0, dt / mc, 0.0, -dt / (mc * l)])
    # Overrides on top of a preset, and noise_std.
    env = gym.make("mbpg/LinearQuadratic-v0", preset="scalar", noise_std=0.5, horizon=7).unwrapped
    assert env.problem.noise_cov.tolist() == [[0.25]] and env.horizon == 7
    assert isinstance(env.model, LinearModel) and env.model.noise_cov.tolist() == [[0.25]]


def test_lq_system_without_a_preset_takes_documented_defaults_and_shows_them():
    # The textbook LQR setting: undiscounted, 100-step episodes, no noise, x0 ~ N(0, I), unbounded.
    env = LinearQuadraticEnv(A=[[2.0]], B=[[1.0]], Q=[[3.0]], R=[[5.0]], horizon=3)
    p = env.problem
    assert (p.horizon, p.discount, p.action_bound, p.preset) == (3, 1.0, None, None)
    assert p.defaulted == ("noise_cov", "discount", "init_mean", "init_cov", "action_bound")
    assert "horizon=3," in repr(env) and "discount=1.0 [default]" in repr(env)
    bare = gym.make("mbpg/LinearQuadratic-v0", A=np.eye(2), B=np.ones((2, 1)), Q=np.eye(2), R=[[1.0]])
    assert (
        (bare.unwrapped.horizon, bare.unwrapped.discount) == (DEFAULT_HORIZON, DEFAULT_DISCOUNT) == (100, 1.0)
    )
    assert "horizon=100 [default], discount=1.0 [default]" in repr(bare)  # also through the wrappers
    noisy = LinearQuadraticVectorEnv(
        2, A=[[0.5]], B=[[1.0]], Q=[[1.0]], R=[[1.0]], noise_std=0.1, discount=0.9
    )
    assert "noise_cov" not in noisy.problem.defaulted and "discount=0.9," in repr(noisy)
    assert "num_envs=2" in repr(noisy) and "horizon=100 [default]" in repr(noisy)
    # A preset's values are the preset's, not defaults.
    scalar = gym.make("mbpg/LinearQuadratic-v0").unwrapped
    assert scalar.problem.defaulted == () and "[default]" not in repr(scalar)
    assert "preset='scalar'" in repr(scalar) and "discount=0.95" in repr(scalar)
    with pytest.raises(
        ValueError, match=r"^B: .*without a preset \(or preset= one of \['scalar', 'cartpole'\]\)"
    ):
        LinearQuadraticEnv(A=np.eye(2))


def test_lq_overflow_is_an_error_not_an_inf_observation():
    env = LinearQuadraticEnv(A=[[1e300]], B=[[1.0]], Q=[[1.0]], R=[[1.0]], init_mean=[1e10], init_cov=[[0.0]])
    env.reset(seed=0)
    with pytest.raises(FloatingPointError, match="overflowed"):
        env.step(np.array([0.0]))


def test_lq_closed_forms_on_the_env():
    env = LinearQuadraticEnv(preset="scalar", noise_std=0.0)
    K, P = env.riccati()
    np.testing.assert_array_equal(K, env.optimal_gain())
    assert env.optimal_cost(np.array([2.0])) == pytest.approx(4.0 * P[0, 0])
    assert env.optimal_cost() == pytest.approx(P[0, 0])  # x0 ~ N(0, 1)
    assert env.policy_cost(K) == pytest.approx(env.optimal_cost())


def _deterministic_lq(**kwargs):
    return dict(
        preset="cartpole", init_mean=[0.1, 0.0, -0.05, 0.2], init_cov=np.zeros((4, 4)), horizon=5, **kwargs
    )


def test_vector_env_is_numpy_batched_and_matches_single_env():
    vec = gym.make_vec(
        "mbpg/LinearQuadratic-v0", num_envs=8, vectorization_mode="vector_entry_point", **_deterministic_lq()
    )
    assert isinstance(vec.unwrapped, LinearQuadraticVectorEnv)
    assert vec.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    singles = [LinearQuadraticEnv(**_deterministic_lq()) for _ in range(8)]
    vec.reset(seed=0)
    for single in singles:
        single.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(4):
        actions = rng.uniform(-5, 5, size=(8, 1))
        obs_v, rew_v, _, _, _ = vec.step(actions)
        for i, single in enumerate(singles):  # copy i follows its own action
            obs_s, rew_s, _, _, _ = single.step(actions[i])
            np.testing.assert_allclose(obs_v[i], obs_s, rtol=0, atol=1e-12)
            assert rew_v[i] == pytest.approx(rew_s, abs=1e-12)
    assert obs_v.shape == (8, 4) and rew_v.shape == (8,)


def test_vector_env_scalar_path_matches_single_env():
    kwargs = dict(preset="scalar", noise_std=0.0, init_cov=[[0.0]], init_mean=[1.5])
    vec = LinearQuadraticVectorEnv(3, **kwargs)
    single = LinearQuadraticEnv(**kwargs)
    vec.reset(seed=0)
    single.reset(seed=0)
    obs_v, rew_v, _, _, _ = vec.step(np.array([[0.5], [0.5], [0.5]]))
    obs_s, rew_s, _, _, _ = single.step(np.array([0.5]))
    assert obs_v[:, 0].tolist() == [obs_s[0]] * 3 == [0.9 * 1.5 + 0.5] * 3
    assert rew_v.tolist() == [rew_s] * 3 == [-(1.5**2 + 0.25)] * 3


def test_vector_env_same_step_autoreset_layout_matches_sync_vector_env():
    kwargs = _deterministic_lq()
    native = LinearQuadraticVectorEnv(3, **kwargs)
    sync = SyncVectorEnv([lambda: LinearQuadraticEnv(**kwargs)] * 3, autoreset_mode=AutoresetMode.SAME_STEP)
    native.reset(seed=0)
    sync.reset(seed=0)
    actions = np.array([[1.0], [-2.0], [0.5]])
    for t in range(1, 6):
        obs_n, rew_n, term_n, trunc_n, info_n = native.step(actions)
        obs_s, rew_s, term_s, trunc_s, info_s = sync.step(actions)
        np.testing.assert_allclose(obs_n, obs_s, atol=1e-12)
        np.testing.assert_allclose(rew_n, rew_s, atol=1e-12)
        np.testing.assert_array_equal(term_n, term_s)
        np.testing.assert_array_equal(trunc_n, trunc_s)
        assert sorted(info_n) == sorted(info_s)
        if t < 5:
            assert info_n == {} and not trunc_n.any()
    # The horizon (5): obs is already the reset state, final_obs holds the last one.
    assert trunc_n.all()
    np.testing.assert_array_equal(obs_n, np.tile(kwargs["init_mean"], (3, 1)))
    assert info_n["final_obs"].dtype == object and info_n["final_obs"].shape == (3,)
    np.testing.assert_array_equal(info_n["_final_obs"], info_s["_final_obs"])
    for i in range(3):
        np.testing.assert_allclose(info_n["final_obs"][i], info_s["final_obs"][i], atol=1e-12)
    assert info_n["final_info"] == info_s["final_info"] == {}
    np.testing.assert_array_equal(info_n["_final_info"], info_s["_final_info"])
    # And the episode after the reset starts over.
    obs_n, *_ = native.step(actions)
    obs_s, *_ = sync.step(actions)
    np.testing.assert_allclose(obs_n, obs_s, atol=1e-12)


def test_vector_env_options():
    with pytest.raises(ValueError, match="autoreset_mode"):
        LinearQuadraticVectorEnv(2, autoreset_mode=AutoresetMode.NEXT_STEP)
    with pytest.raises(ValueError, match="num_envs"):
        LinearQuadraticVectorEnv(0)
    with pytest.raises(TypeError, match="bogus"):
        LinearQuadraticVectorEnv(2, bogus=1)
    vec = LinearQuadraticVectorEnv(2, autoreset_mode="SameStep", preset="cartpole")
    vec.reset(seed=0)
    for bad in (np.zeros((3, 1)), np.full((2, 1), np.nan), np.full((2, 1), 31.0)):
        with pytest.raises(ValueError, match="^actions"):
            vec.step(bad)
    first, _ = vec.reset(seed=5)
    second, _ = vec.reset(seed=5)
    np.testing.assert_array_equal(first, second)
    assert vec.optimal_gain().shape == (1, 4)


# ---------------------------------------------------------------- two-state


def test_two_state_dynamics_and_tables():
    env = TwoStateEnv(horizon=4)
    obs, _ = env.reset(seed=0)
    assert obs == 0  # default start: state 0
    steps = [env.step(a)[:4] for a in (0, 1, 0, 1)]  # stay, switch, stay, switch
    assert steps == [
        (0, 1.0, False, False),
        (1, 0.0, False, False),
        (1, 2.0, False, False),
        (0, 0.0, False, True),
    ]
    assert env.P.shape == (2, 2, 2) and env.R.tolist() == [[1.0, 0.0], [2.0, 0.0]]


def test_two_state_exact_values():
    env = TwoStateEnv(discount=0.95)
    stay = [[1.0, 0.0], [1.0, 0.0]]
    go_and_stay = [[0.0, 1.0], [1.0, 0.0]]
    np.testing.assert_allclose(env.discounted_value(stay), [20.0, 40.0])  # 1/(1-g), 2/(1-g)
    np.testing.assert_allclose(env.discounted_value(go_and_stay), [0.95 * 40.0, 40.0])
    assert env.objective(go_and_stay) == pytest.approx(38.0)
    average = TwoStateEnv(variant="average")
    assert average.discount == 1.0
    assert average.average_reward(stay).tolist() == [1.0, 2.0]  # reducible: depends on start
    # Uniform policy: stationary (1/2, 1/2), r_pi = (0.5, 1.0) -> 0.75.
    assert average.objective([[0.5, 0.5], [0.5, 0.5]]) == pytest.approx(0.75)
    assert average.objective(go_and_stay) == pytest.approx(2.0)
    # Always switch: periodic, half the time in each state, reward 0.
    assert average.objective([[0.0, 1.0], [0.0, 1.0]]) == pytest.approx(0.0)


def test_two_state_start_distribution():
    env = TwoStateEnv(start_distribution=[0.0, 1.0])
    assert env.reset(seed=0)[0] == 1
    with pytest.raises(ValueError, match="start_state"):
        TwoStateEnv(start_state=0, start_distribution=[0.5, 0.5])


# ---------------------------------------------------------------- aliased gridworld


def test_gridworld_features_alias_the_grey_cells():
    env = AliasedGridworldEnv()
    f = env.features
    assert f[0].tolist() == [1, 0, 0, 1]  # walls N, W
    assert f[1].tolist() == f[3].tolist() == [1, 0, 1, 0]  # the grey cells: N and S
    assert f[2].tolist() == [1, 0, 0, 0]
    assert f[4].tolist() == [1, 1, 0, 0]
    assert env.observation_space.dtype == np.float32


def test_gridworld_moves_and_rewards():
    env = AliasedGridworldEnv()
    env.reset(seed=0)
    env._state = 0  # noqa: SLF001  (place the agent for a known-answer walk)
    obs, reward, terminated, _, info = env.step(3)  # W into the wall: stay
    assert info["true_state"] == 0 and reward == 0.0 and not terminated
    obs, reward, terminated, _, info = env.step(1)  # E to the grey cell
    assert info["true_state"] == 1 and obs.tolist() == [1, 0, 1, 0]
    env.step(2)  # S into the grey cell's wall: stay
    env.step(1)
    _, reward, terminated, _, info = env.step(2)  # from the middle S: the money
    assert (info["true_state"], reward, terminated) == (6, 1.0, True)
    env.reset(seed=0)
    env._state = 4  # noqa: SLF001
    _, reward, terminated, _, info = env.step(2)  # a skull
    assert (info["true_state"], reward, terminated) == (7, -1.0, True)


def test_gridworld_starts_never_in_the_middle():
    env = AliasedGridworldEnv()
    starts = {env.reset(seed=s)[1]["true_state"] for s in range(200)}
    assert starts == {0, 1, 3, 4}


def _observation_policy(env, grey_east):
    """pi[s, a] from a policy over observations: E at 0, W at 4, S at 2, grey: E w.p. grey_east."""
    pi = np.zeros((8, 4))
    pi[0, 1] = pi[4, 3] = pi[2, 2] = 1.0
    pi[[1, 3], 1], pi[[1, 3], 3] = grey_east, 1.0 - grey_east
    pi[5:, 0] = 1.0
    return pi


def test_gridworld_exact_returns_deterministic_vs_stochastic():
    env = AliasedGridworldEnv()
    deterministic = _observation_policy(env, grey_east=1.0)
    # From 0 (E, E, S) and 1 (E, S) the money; from 3 and 4 it cycles 3 <-> 4 for ever.
    assert env.expected_return(deterministic) == pytest.approx(0.5)
    assert env.expected_return(deterministic, horizon=2) == pytest.approx(0.25)  # only from 1
    stochastic = _observation_policy(env, grey_east=0.5)
    assert env.expected_return(stochastic) > 0.999


def test_gridworld_monte_carlo_matches_exact_return():
    # Discounted and short, so the return varies with the length of the walk.
    env = AliasedGridworldEnv(horizon=6)
    pi = _observation_policy(env, grey_east=0.5)
    rng = np.random.default_rng(0)
    returns = []
    for seed in range(2000):
        _, info = env.reset(seed=seed)
        total, weight, done = 0.0, 1.0, False
        while not done:
            a = int(rng.choice(4, p=pi[info["true_state"]]))
            _, r, terminated, truncated, info = env.step(a)
            total += weight * r
            weight *= 0.9
            done = terminated or truncated
        returns.append(total)
    returns = np.asarray(returns)
    se = returns.std(ddof=1) / np.sqrt(len(returns))
    assert se > 0.005
    assert abs(returns.mean() - env.expected_return(pi, discount=0.9)) < 4 * se


# ---------------------------------------------------------------- rock-paper-scissors


def test_rps_fixed_opponent_known_answers():
    env = RockPaperScissorsEnv(opponent=[1.0, 0.0, 0.0], rounds=3)  # always rock
    obs, _ = env.reset(seed=0)
    assert obs == 3  # no previous move yet
    assert env.step(1)[:4] == (0, 1.0, False, False)  # paper beats rock
    assert env.step(2)[:4] == (0, -1.0, False, False)  # rock beats scissors
    assert env.step(0)[:4] == (0, 0.0, True, False)  # draw; the game is over
    biased = RockPaperScissorsEnv(opponent="biased")
    assert biased.expected_reward([0.0, 1.0, 0.0]) == pytest.approx(0.3)
    assert RockPaperScissorsEnv().expected_reward([1.0, 0.0, 0.0]) == pytest.approx(0.0)


def test_rps_reactive_opponents():
    env = RockPaperScissorsEnv(opponent="beats_last", rounds=5)
    env.reset(seed=0)
    env.step(0)  # the opponent's answer to our rock comes next round: paper
    obs, reward, *_, info = env.step(0)
    assert (obs, reward, info["opponent_action"]) == (1, -1.0, 1)
    obs, reward, *_ = env.step(2)  # we anticipated paper with scissors; it plays paper again
    assert (obs, reward) == (1, 1.0)
    copycat = RockPaperScissorsEnv(opponent="copycat")
    copycat.reset(seed=0)
    copycat.step(2)
    assert copycat.step(0)[:2] == (2, 1.0)  # it copies our scissors; our rock wins
    assert copycat.opponent_probabilities(1).tolist() == [0.0, 1.0, 0.0]


# ---------------------------------------------------------------- NAC cart-pole


def test_cartpole_step_known_answer():
    env = NACCartPoleEnv(start_std=np.zeros(4))
    obs, _ = env.reset(seed=0)
    assert obs.tolist() == [0.0] * 4
    # At rest upright: x_ddot = F / m_c, theta_ddot = -F / (m_c l); Euler at 60 Hz.
    obs, reward, terminated, truncated, _ = env.step(np.array([6.0]))
    np.testing.assert_allclose(obs, [0.0, 6.0 / 60.0, 0.0, -6.0 / 0.75 / 60.0], atol=1e-15)
    assert reward == pytest.approx(-0.01 * 36.0) and not terminated and not truncated
    assert isinstance(env.model, CartPoleModel)


def test_cartpole_termination_and_failure_penalty():
    env = NACCartPoleEnv(start_std=np.zeros(4), horizon=600)
    env.reset(seed=0)
    t = 0
    terminated = False
    while not terminated:
        obs, reward, terminated, truncated, info = env.step(np.array([30.0]))
        t += 1
    assert terminated and not truncated and abs(obs[2]) > np.pi / 6
    expected = (600 - t) * float(obs @ env.model.Q @ obs)
    assert info["failure_penalty"] == pytest.approx(expected)
    free = NACCartPoleEnv(start_std=np.zeros(4), failure_cost=0.0)
    free.reset(seed=0)
    for _ in range(t):
        _, reward_free, terminated_free, _, info_free = free.step(np.array([30.0]))
    assert terminated_free and info_free["failure_penalty"] == 0.0
    assert reward == pytest.approx(reward_free - expected)


def test_cartpole_truncates_at_horizon():
    env = NACCartPoleEnv(start_std=np.zeros(4), horizon=3)
    env.reset(seed=0)
    flags = [env.step(np.array([0.0]))[3] for _ in range(3)]
    assert flags == [False, False, True]
