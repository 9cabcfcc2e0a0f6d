"""MCTS (UCT, PUCT, progressive widening) and the Connect Four family: known answers first."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from gymnasium import spaces
from gymnasium.utils.env_checker import check_env

from mbpg.interfaces import Planner
from mbpg.learners.critics import ValueNetwork
from mbpg.models import LinearModel
from mbpg.policies import CategoricalMLPPolicy, LinearGaussianPolicy
from planners.games import ConnectFour, ConnectFourEnv, GameState
from planners.mcts import (
    MCTS,
    ContinuousModelSearch,
    DiscreteModelSearch,
    MCTSConfig,
    SearchResult,
    visit_policy,
)


class Bandit:
    """A one-state DynamicsModel: action ``[i]`` pays ``means[i]``; the state never changes."""

    state_dim, action_dim = 1, 1

    def __init__(self, means):
        self.means = np.asarray(means, dtype=np.float64)

    def step(self, state, action):
        return np.array(state, dtype=np.float64)

    def reward(self, state, action, next_state):
        return self.means[np.asarray(action)[:, 0].astype(int)]


def bandit_search(means, **kwargs):
    return DiscreteModelSearch(Bandit(means), len(means), **kwargs)


# -- bandits ---------------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("mode", ["uct", "puct"])
def test_bandit_with_discount_zero_picks_the_best_arm(seed, mode):
    means = np.random.default_rng(100 + seed).uniform(0, 1, size=6)
    res = MCTS(
        bandit_search(means, discount=0.0), MCTSConfig(num_simulations=120, mode=mode, seed=seed)
    ).search(np.zeros(1))
    assert res.best_action == int(np.argmax(means))
    visited = res.visit_counts > 0
    # With discount 0 a root action's value is its reward, exactly.
    np.testing.assert_allclose(res.q_values[visited], means[visited], rtol=0, atol=1e-12)
    assert res.simulations == 120 and res.success


def _reference_ucb1(means, simulations, c):
    """UCB1 arithmetic on a deterministic bandit: each arm once, then argmax Q + c sqrt(ln N / N_a)."""
    n = np.ones(len(means))
    for _ in range(simulations - len(means)):
        n[np.argmax(means + c * np.sqrt(math.log(n.sum()) / n))] += 1
    return n


def test_uct_visits_equal_the_ucb1_arithmetic():
    means = np.array([0.2, 0.9, 0.55, 0.7])
    res = MCTS(
        bandit_search(means, discount=0.0), MCTSConfig(num_simulations=60, exploration=0.5, seed=3)
    ).search(np.zeros(1))
    np.testing.assert_array_equal(res.visit_counts, _reference_ucb1(means, 60, 0.5))


@pytest.mark.parametrize("mode", ["uct", "puct"])
def test_equal_arms_are_visited_in_turn_by_uct_and_by_puct_with_uniform_prior_and_zero_value(mode):
    # A known case where PUCT (uniform prior, V = 0) behaves like UCT: with equal rewards both
    # spread the visits evenly (counts differ by at most one).
    kwargs = {"value_fn": lambda obs: torch.zeros(len(obs))} if mode == "puct" else {}
    model = bandit_search([0.5] * 5, discount=0.9)
    config = MCTSConfig(num_simulations=23, mode=mode, max_depth=1, seed=0)
    res = MCTS(model, config, **kwargs).search(np.zeros(1))
    assert res.visit_counts.sum() == 23 and res.visit_counts.max() - res.visit_counts.min() <= 1


def test_puct_with_uniform_prior_agrees_with_uct_on_the_best_arm():
    means = [0.1, 0.3, 0.8, 0.6, 0.2]
    zero = lambda obs: np.zeros(len(obs))  # noqa: E731
    uct = MCTS(bandit_search(means), MCTSConfig(num_simulations=200, max_depth=1, seed=0)).search(np.zeros(1))
    puct = MCTS(
        bandit_search(means), MCTSConfig(num_simulations=200, max_depth=1, mode="puct", seed=0), value_fn=zero
    )
    res = puct.search(np.zeros(1))
    assert uct.best_action == res.best_action == 2
    assert np.argsort(uct.visit_counts)[-2:].tolist() == np.argsort(res.visit_counts)[-2:].tolist()


def test_visit_distribution_and_temperature():
    res = MCTS(bandit_search([0.1, 0.4, 0.3]), MCTSConfig(num_simulations=50, max_depth=2, seed=0)).search(
        np.zeros(1)
    )
    assert math.isclose(res.policy_target.sum(), 1.0)
    np.testing.assert_allclose(res.policy_target, res.visit_counts / res.visit_counts.sum())
    np.testing.assert_array_equal(res.policy(0.0), np.eye(3)[res.best_action])
    assert res.best_action == int(np.argmax(res.visit_counts))
    np.testing.assert_allclose(visit_policy(np.array([1, 3, 2]), 1.0), [1 / 6, 3 / 6, 2 / 6])
    np.testing.assert_allclose(visit_policy(np.array([1, 3, 2]), 0.5), np.array([1, 9, 4]) / 14)
    np.testing.assert_array_equal(visit_policy(np.array([1, 3, 2]), 0.0), [0, 1, 0])
    with pytest.raises(ValueError, match="temperature"):
        visit_policy(np.array([1, 2]), -1.0)


def test_dirichlet_noise_changes_root_priors_but_keeps_a_distribution():
    game = ConnectFour.preset("connect_three")
    state = game.play(game.play(game.initial_state(), 0), 0)  # columns still all legal
    plain = MCTS(game, MCTSConfig(num_simulations=5, mode="puct", seed=0)).search(state)
    np.testing.assert_allclose(plain.prior, np.full(5, 0.2))
    noisy = MCTS(game, MCTSConfig(num_simulations=5, mode="puct", dirichlet_alpha=0.3, seed=0)).search(state)
    assert not np.allclose(noisy.prior, plain.prior)
    assert (noisy.prior >= 0).all() and math.isclose(noisy.prior.sum(), 1.0)
    # Only legal actions get noise: fill column 4 and it keeps prior 0.
    for _ in range(4):
        state = game.play(state, 4)
    noisy = MCTS(game, MCTSConfig(num_simulations=5, mode="puct", dirichlet_alpha=0.3, seed=1)).search(state)
    assert noisy.prior[4] == 0 and math.isclose(noisy.prior.sum(), 1.0)


def test_same_seed_same_search_and_reset_keeps_the_generator():
    game = ConnectFour.preset("connect_three")
    a = MCTS(game, MCTSConfig(num_simulations=80, seed=7)).search(game.initial_state())
    b = MCTS(game, MCTSConfig(num_simulations=80, seed=7)).search(game.initial_state())
    np.testing.assert_array_equal(a.visit_counts, b.visit_counts)
    assert a.principal_variation == b.principal_variation and a.value == b.value


# -- games -----------------------------------------------------------------------------------------

CONNECT_THREE_WIN = [".....", ".....", "....O", "XX..O"]  # X wins at 2 (blocking 4 is worse)
CONNECT_THREE_BLOCK = [".....", ".....", "....O", "X..XO"]  # O threatens column 4
TIC_TAC_TOE_WIN = ["XX.", "OO.", "..."]  # X wins at cell 2
TIC_TAC_TOE_BLOCK = ["X..", "OO.", "..X"]  # X must take cell 5


@pytest.mark.parametrize(
    ("preset", "board", "move"),
    [
        ("connect_three", CONNECT_THREE_WIN, 2),
        ("connect_three", CONNECT_THREE_BLOCK, 4),
        ("tic_tac_toe", TIC_TAC_TOE_WIN, 2),
        ("tic_tac_toe", TIC_TAC_TOE_BLOCK, 5),
    ],
)
@pytest.mark.parametrize("mode", ["uct", "puct"])
def test_mcts_takes_a_win_in_one_and_blocks_an_immediate_loss(preset, board, move, mode):
    game = ConnectFour.preset(preset)
    state = game.from_board(board)
    assert game.to_play(state) == 0
    res = MCTS(game, MCTSConfig(num_simulations=300, mode=mode, seed=0)).search(state)
    assert res.best_action == move, (res.visit_counts, res.q_values)


def test_plan_and_act_are_a_planner_over_the_observation():
    game = ConnectFour.preset("tic_tac_toe")
    mcts = MCTS(game, MCTSConfig(num_simulations=200, seed=0))
    assert isinstance(mcts, Planner)
    obs = game.observation(game.from_board(TIC_TAC_TOE_WIN))
    plan = mcts.plan(obs)
    assert plan.success and plan.actions[0] == 2 and plan.actions.dtype == np.int64
    assert plan.states.shape == (0, 0)  # game states are not vectors
    # The root value is the visit-weighted mean, mostly the winning move's +1 (to the mover).
    assert -1.0 <= plan.cost < -0.8
    assert mcts.search(game.from_board(TIC_TAC_TOE_WIN)).q_values[2] == 1.0
    assert int(mcts.act(obs)) == 2
    np.testing.assert_array_equal(mcts.act(np.stack([obs, obs])), [2, 2])
    with pytest.raises(ValueError, match="no action"):
        mcts.act(game.observation(game.play(game.from_board(TIC_TAC_TOE_WIN), 2)))


def test_env_state_and_observation_give_the_same_search():
    env = ConnectFourEnv(preset="connect_three", opponent=None)
    obs, _ = env.reset(seed=0)
    for a in (2, 2, 3):
        obs, *_ = env.step(a)
    game = env.unwrapped.game
    assert game.state_from_obs(obs) == env.unwrapped.state
    a = MCTS(game, MCTSConfig(num_simulations=60, seed=1)).search(env.unwrapped.state)
    b = MCTS(game, MCTSConfig(num_simulations=60, seed=1))
    assert int(b.act(obs)) == a.best_action


def test_puct_with_a_policy_prior_and_a_value_network():
    game = ConnectFour.preset("connect_three")
    torch.manual_seed(0)
    prior = CategoricalMLPPolicy(game.observation_space, game.action_space, hidden_sizes=())
    with torch.no_grad():
        prior.logits_net[0].weight.zero_()
        prior.logits_net[0].bias.copy_(torch.tensor([4.0, 0, 0, 0, 0]))  # strongly prefers column 0
    value = ValueNetwork(game.observation_space, hidden_sizes=(8,))
    res = MCTS(
        game, MCTSConfig(num_simulations=40, mode="puct", seed=0), prior_policy=prior, value_fn=value
    ).search(game.initial_state())
    assert res.best_action == 0 and res.simulations == 40
    np.testing.assert_allclose(
        res.prior, torch.softmax(torch.tensor([4.0, 0, 0, 0, 0]), 0).numpy(), rtol=1e-6
    )
    assert math.isclose(res.policy_target.sum(), 1.0) and math.isfinite(res.value)
    mixed = MCTS(
        game,
        MCTSConfig(num_simulations=40, mode="puct", mixing=0.5, seed=0),
        value_fn=value,
        rollout_policy=prior,
    )
    assert mixed.search(game.initial_state()).simulations == 40
    broken = MCTS(
        game, MCTSConfig(num_simulations=5, mode="puct"), value_fn=lambda o: torch.full((len(o),), math.nan)
    )
    with pytest.raises(ValueError, match="value_fn"):
        broken.search(game.initial_state())


def test_bad_options_raise_naming_them():
    game = ConnectFour.preset("tic_tac_toe")
    for fields, message in [
        ({"num_simulations": 0}, "MCTSConfig.num_simulations: expected a positive integer, got 0"),
        ({"mode": "alphago"}, "MCTSConfig.mode: expected one of 'uct', 'puct', got 'alphago'"),
        ({"dirichlet_alpha": 0.3}, "MCTSConfig.dirichlet_alpha: .*expected mode='puct'"),  # no priors
        (
            {"exploration": -1.0},
            r"MCTSConfig.exploration: expected a finite number in \[0.0, inf\], got -1.0",
        ),
        ({"discount": 1.5}, "MCTSConfig.discount"),
        ({"max_depth": 0}, "MCTSConfig.max_depth"),
        ({"seed": 1.5}, "MCTSConfig.seed"),
    ]:
        with pytest.raises(ValueError, match=message):
            MCTSConfig(**fields)
    with pytest.raises(ValueError, match="MCTSConfig.mixing"):
        MCTS(game, MCTSConfig(mixing=0.5))  # no value_fn to mix with
    with pytest.raises(ValueError, match="widening_policy"):
        MCTS(game, widening_policy=object())
    with pytest.raises(TypeError, match="MCTS: config: expected a MCTSConfig"):
        MCTS(game, {"num_simulations": 5})
    with pytest.raises(TypeError, match="model"):
        MCTS(object())


# -- progressive widening ---------------------------------------------------------------------------


def _nodes(node):
    yield node
    for child in node.children:
        if child is not None:
            yield from _nodes(child)


@pytest.mark.parametrize(("k", "alpha"), [(1.0, 0.5), (2.0, 0.3)])
def test_progressive_widening_keeps_ceil_k_n_alpha_children(k, alpha):
    model = ContinuousModelSearch(
        Bandit([0.0]), spaces.Box(-1.0, 1.0, (1,)), reward=lambda x, u, nx: -((u[:, 0] - 0.3) ** 2)
    )
    mcts = MCTS(
        model, MCTSConfig(num_simulations=150, widening_k=k, widening_alpha=alpha, max_depth=3, seed=0)
    )
    res = mcts.search(np.zeros(1))
    root = mcts.last_root
    assert len(root.actions) == math.ceil(k * 150**alpha) == len(res.visit_counts)
    for node in _nodes(root):
        if node.visits:
            assert len(node.actions) <= math.ceil(k * node.visits**alpha)


def test_progressive_widening_finds_the_continuous_bandit_optimum():
    model = ContinuousModelSearch(
        Bandit([0.0]),
        spaces.Box(-1.0, 1.0, (1,)),
        discount=0.0,
        reward=lambda x, u, nx: -((u[:, 0] - 0.3) ** 2),
    )
    res = MCTS(model, MCTSConfig(num_simulations=300, widening_alpha=0.7, seed=0)).search(np.zeros(1))
    assert abs(float(res.best_action[0]) - 0.3) < 0.1
    assert res.actions.shape == (len(res.visit_counts), 1)


def test_progressive_widening_on_the_scalar_linear_model_two_step_optimum():
    # x' = x + u, reward -(x^2 + 0.1 u^2), two steps from x0 = 1: u0* = -1 / 1.1 (the second
    # action is 0 at the optimum; a random rollout adds a penalty that does not depend on u0).
    lin = LinearModel([[1.0]], [[1.0]], Q=[[1.0]], R=[[0.1]])
    model = ContinuousModelSearch(lin, spaces.Box(-2.0, 2.0, (1,), np.float64))
    mcts = MCTS(model, MCTSConfig(num_simulations=400, max_depth=2, normalize_values=True, seed=0))
    plan = mcts.plan(np.array([1.0]))
    assert plan.success and abs(plan.actions[0, 0] + 1 / 1.1) < 0.3
    assert plan.states.shape == (len(plan.actions) + 1, 1) and plan.states[0, 0] == 1.0
    np.testing.assert_allclose(plan.states[1], 1.0 + plan.actions[0])
    # New children from a policy: a narrow Gaussian around -0.9 x.
    policy = LinearGaussianPolicy(model.observation_space, model.action_space, gain=[[-0.9]], std=0.05)
    guided = MCTS(model, MCTSConfig(num_simulations=50, max_depth=2, seed=0), widening_policy=policy)
    res = guided.search(np.array([1.0]))
    assert (np.abs(res.actions[:, 0] + 0.9) < 0.3).all()


# -- divergence ------------------------------------------------------------------------------------


class Exploding:
    """Action 0: stay (reward 0.1); action 1: x *= 1e200 (reward 0.2), past which every step
    overflows to inf; action 2: NaN at once. The only finite course is action 0 forever."""

    state_dim, action_dim = 1, 1

    def step(self, state, action):
        a = np.asarray(action)[:, 0].astype(int)
        out = state * np.where(a == 1, 1e200, 1.0)[:, None]
        out = np.where(np.abs(state) > 1e100, state * 1e200, out)  # a blown-up system stays blown up
        return np.where((a == 2)[:, None], np.nan, out)

    def reward(self, state, action, next_state):
        a = np.asarray(action)[:, 0].astype(int)
        return np.where(a == 0, 0.1, 0.2) + 0 * next_state[:, 0]  # NaN where the next state is NaN


def test_a_diverging_model_is_cut_and_no_nan_is_backed_up():
    model = DiscreteModelSearch(Exploding(), 3, discount=0.9, divergence_threshold=1e300)
    mcts = MCTS(model, MCTSConfig(num_simulations=200, max_depth=6, rollout_depth=6, seed=0))
    res = mcts.search(np.ones(1))
    assert res.success and res.diverged > 0 and res.best_action == 0
    assert res.visit_counts[2] == 0  # the NaN edge is pruned at once
    assert not mcts.last_root.alive[1]  # every edge below it diverges, so it is pruned too
    assert math.isfinite(res.value) and np.isfinite(res.q_values[res.visit_counts > 0]).all()
    for node in _nodes(mcts.last_root):
        assert np.isfinite(node.W).all() and np.isfinite(node.N).all()
    assert not mcts.last_root.alive[2] and mcts.last_root.alive[0]
    plan = mcts.plan(np.ones(1))
    assert np.isfinite(plan.states).all() and np.isfinite(plan.cost)


def test_every_action_diverging_is_a_reported_failure():
    model = DiscreteModelSearch(Exploding(), np.array([[2.0]]))
    mcts = MCTS(model, MCTSConfig(num_simulations=10, seed=0))
    res = mcts.search(np.ones(1))
    assert not res.success and "diverged" in res.status and res.simulations == 0
    assert math.isnan(mcts.plan(np.ones(1)).cost) and not mcts.plan(np.ones(1)).success


# -- the game and its environment ------------------------------------------------------------------


@pytest.mark.parametrize(
    "moves",
    [
        [0, 1, 0, 1, 0, 1, 0],  # vertical
        [0, 0, 1, 1, 2, 2, 3],  # horizontal
        [0, 1, 1, 2, 2, 3, 2, 3, 3, 6, 3],  # diagonal /
        [6, 5, 5, 4, 4, 3, 4, 3, 3, 0, 3],  # diagonal \
    ],
)
def test_connect_four_detects_every_line_direction(moves):
    game = ConnectFour()
    state = game.initial_state()
    for a in moves[:-1]:
        state, reward, done = game.step(state, a)
        assert reward == 0 and not done
    state, reward, done = game.step(state, moves[-1])
    assert reward == 1.0 and done and game.winner(state) == 0 and game.legal_actions(state) == []
    assert game.state_from_obs(game.observation(state)) == state


def test_full_board_is_a_draw_and_illegal_moves_name_the_column():
    game = ConnectFour.preset("tic_tac_toe")
    state = game.from_board(["XOX", "XOO", "OX."])
    state, reward, done = game.step(state, 8)
    assert done and reward == 0 and game.winner(state) is None
    c4 = ConnectFour()
    full = c4.initial_state()
    for _ in range(6):
        full = c4.play(full, 3)
    with pytest.raises(ValueError, match="column 3 is full"):
        c4.play(full, 3)
    with pytest.raises(ValueError, match="column"):
        c4.play(full, 7)
    with pytest.raises(ValueError, match="cell 0"):
        game.play(game.from_board(["X..", "...", "..."]), 0)
    with pytest.raises(ValueError, match="obs"):
        c4.state_from_obs(np.zeros((2, 5, 7)))
    assert isinstance(full, GameState) and c4.to_play(full) == 0


@pytest.mark.parametrize(
    "kwargs",
    [{}, {"preset": "tic_tac_toe", "opponent": None}, {"preset": "connect_three", "agent_first": False}],
)
def test_connect_four_env_passes_check_env(kwargs):
    check_env(ConnectFourEnv(**kwargs, render_mode="ansi"), skip_render_check=True)


def test_env_rewards_opponent_and_illegal_moves():
    env = ConnectFourEnv(preset="connect_three", agent_first=True)
    obs, info = env.reset(seed=0)
    assert obs.shape == (2, 4, 5) and obs.sum() == 0 and info["action_mask"].all()
    total, done = 0.0, False
    while not done:
        action = int(np.flatnonzero(info["action_mask"])[0])
        obs, reward, done, truncated, info = env.step(action)
        total += reward
    assert total in (-1.0, 0.0, 1.0) and not truncated
    second = ConnectFourEnv(preset="connect_three", agent_first=False)
    obs, _ = second.reset(seed=0)
    assert obs[1].sum() == 1 and obs[0].sum() == 0  # the opponent opened
    lose = ConnectFourEnv(preset="connect_three", opponent=None, illegal="lose")
    lose.reset(seed=0)
    for _ in range(4):
        lose.step(0)
    _, reward, done, _, info = lose.step(0)
    assert reward == -1.0 and done and info["illegal"]
    strict = ConnectFourEnv(preset="connect_three", opponent=None)
    strict.reset(seed=0)
    for _ in range(4):
        strict.step(1)
    with pytest.raises(ValueError, match="column 1 is full"):
        strict.step(1)


def test_mcts_as_the_env_opponent_beats_a_first_column_player():
    game = ConnectFour.preset("connect_three")
    env = ConnectFourEnv(preset="connect_three", opponent=MCTS(game, MCTSConfig(num_simulations=100, seed=0)))
    returns = []
    for seed in range(2):
        obs, info = env.reset(seed=seed)
        done, total = False, 0.0
        while not done:
            obs, reward, done, _, info = env.step(int(np.flatnonzero(info["action_mask"])[0]))
            total += reward
        returns.append(total)
    assert returns == [-1.0, -1.0]


def test_search_result_is_typed():
    res = MCTS(bandit_search([0.0, 1.0]), MCTSConfig(num_simulations=4, max_depth=1, seed=0)).search(
        np.zeros(1)
    )
    assert isinstance(res, SearchResult) and res.visit_counts.dtype == np.int64
    assert res.tree_depth == 1 and res.num_nodes == 3
