"""The AlphaGo pipeline (pipelines/alphago.py): its pieces on known answers, a tiny end-to-end run."""

from __future__ import annotations

import csv
import io
import math

import numpy as np
import pytest
import torch

from pipelines.alphago import (
    AlphaGoConfig,
    BoardPolicy,
    BoardValueNet,
    MatchResult,
    mirror_positions,
    play_batch,
    policy_match,
    reinforce_step,
    run_alphago,
    value_positions,
)
from planners.games import ConnectFour
from planners.mcts import MCTS, MCTSConfig

GAME = ConnectFour(5, 6, 4)
TINY = AlphaGoConfig(
    expert_games=3,
    expert_simulations=30,
    bc_epochs=3,
    rl_iterations=2,
    rl_games=8,
    pool_every=1,
    eval_every=1,
    eval_games=10,
    value_games=60,
    value_epochs=3,
    simulations=10,
    match_games=2,
    net_play=("sample",),
    hidden_sizes=(16,),
)


def _policy(seed: int = 0, game: ConnectFour = GAME) -> BoardPolicy:
    torch.manual_seed(seed)
    return BoardPolicy(game, hidden_sizes=(16,))


def test_policy_gives_full_columns_probability_zero():
    state = GAME.from_board(
        [
            "X.....",
            "O.....",
            "X.....",
            "O.....",
            "X....O",
        ]
    )
    assert GAME.legal_actions(state) == [1, 2, 3, 4, 5]
    with torch.no_grad():
        probs = _policy().distribution(GAME.observation(state)[None]).probs[0]
    assert probs[0] == 0.0
    assert float(probs[1:].sum()) == pytest.approx(1.0)


@torch.no_grad()
def test_policy_without_gravity_masks_taken_cells_and_a_full_board_gives_no_nan():
    ttt = ConnectFour(3, 3, 3, gravity=False)
    pol = _policy(game=ttt)
    state = ttt.from_board(["X..", ".O.", "..."])
    probs = pol.distribution(ttt.observation(state)[None]).probs[0]
    assert probs[0] == 0.0 and probs[4] == 0.0 and float(probs.sum()) == pytest.approx(1.0)
    full = ttt.from_board(["XOX", "XOO", "OXX"])
    probs = pol.distribution(ttt.observation(full)[None]).probs[0]
    assert torch.isfinite(probs).all()


def test_value_net_is_bounded_and_takes_single_or_batched_observations():
    torch.manual_seed(0)
    net = BoardValueNet(GAME, hidden_sizes=(8,))
    obs = GAME.observation(GAME.initial_state())
    assert net(obs).shape == (1,)
    v = net(np.stack([obs, obs]) * 50.0)
    assert v.shape == (2,) and bool((v.abs() < 1).all())


def test_mirror_maps_moves_to_their_mirror_images():
    state = GAME.from_board(["......", "......", "......", "......", "XO...."])
    obs, act = mirror_positions(GAME, GAME.observation(state)[None], np.array([1]))
    # X at column 0 and O at column 1 become column 5 and column 4; move 1 becomes move 4.
    assert act.tolist() == [4]
    expected = GAME.from_board(["......", "......", "......", "......", "....OX"])
    np.testing.assert_array_equal(obs[0], GAME.observation(expected))
    ttt = ConnectFour(3, 3, 3, gravity=False)
    _, act = mirror_positions(ttt, np.zeros((3, 2, 3, 3), np.float32), np.array([0, 4, 5]))
    assert act.tolist() == [2, 4, 3]


def test_match_result_standard_errors_are_binomial():
    m = MatchResult("a", "b", games=4, wins=3, draws=0, losses=1)
    assert m.win_rate == 0.75 and m.win_rate_se == pytest.approx(math.sqrt(0.75 * 0.25 / 4))
    m = MatchResult("a", "b", games=10, wins=2, draws=6, losses=2)
    assert m.score == 0.5 and m.score_se == pytest.approx(math.sqrt(0.25 / 10))


def test_play_batch_alternates_colours_and_plays_legal_games():
    pol = _policy()
    gen = torch.Generator().manual_seed(0)
    from pipelines.alphago import _policy_actor

    act = _policy_actor(pol, greedy=False, generator=gen)
    winners, rec = play_batch(
        GAME, 6, {"a": act, "b": act}, lambda g, ply: "a" if (ply + g) % 2 == 0 else "b", record=("a", "b")
    )
    assert len(winners) == 6
    obs_a, _, idx_a, ply_a = rec["a"]
    # A moves at even plies in even games (first) and odd plies in odd games (second).
    assert np.all((ply_a + idx_a) % 2 == 0)
    assert np.all(obs_a[:, :, 0, :].sum(1)[np.arange(len(obs_a)), rec["a"][1]] == 0)  # never a full column
    # Canonical observations: the mover never has more stones than the opponent.
    assert np.all(obs_a[:, 0].sum((1, 2)) <= obs_a[:, 1].sum((1, 2)))


def test_policy_against_itself_counts_every_game_once():
    pol = _policy()
    m = policy_match(GAME, pol, pol, 20, generator=torch.Generator().manual_seed(1))
    assert m.wins + m.draws + m.losses == 20


def test_reinforce_raises_the_probability_of_an_immediate_win():
    # A 1-row board with connect 2: whoever plays next to a stone of their own wins. Against a random
    # opponent, REINFORCE must learn to play beside its own stone.
    game = ConnectFour(1, 4, 2)
    torch.manual_seed(0)
    pol = BoardPolicy(game, hidden_sizes=(32,))
    opp = BoardPolicy(game, hidden_sizes=(32,))
    gen = torch.Generator().manual_seed(0)
    opt = torch.optim.Adam(pol.parameters(), lr=1e-2)
    m0 = policy_match(game, pol, opp, 400, generator=torch.Generator().manual_seed(5))
    for _ in range(40):
        reinforce_step(game, pol, opp, opt, games=64, generator=gen)
    m1 = policy_match(game, pol, opp, 400, generator=torch.Generator().manual_seed(5))
    assert m1.score > m0.score + 0.1


def test_value_positions_are_live_and_labelled_from_the_mover():
    sl = _policy(0)
    winners_z = value_positions(
        GAME, sl, sl, games=50, rng=np.random.default_rng(0), generator=torch.Generator().manual_seed(0)
    )
    obs, z = winners_z
    assert 0 < len(z) <= 50 and set(np.unique(z)) <= {-1.0, 0.0, 1.0}
    for o in obs:
        assert not GAME.is_terminal(GAME.state_from_obs(o))


def test_config_errors_name_the_field():
    with pytest.raises(ValueError, match="AlphaGoConfig.rl_games"):
        AlphaGoConfig(rl_games=0)
    with pytest.raises(ValueError, match="AlphaGoConfig.prior"):
        AlphaGoConfig(prior="value")
    with pytest.raises(ValueError, match="AlphaGoConfig.mixing"):
        AlphaGoConfig(mixing=1.5)
    with pytest.raises(ValueError, match="connect"):
        AlphaGoConfig(rows=3, cols=3, connect=4)


def test_tiny_run_writes_its_files_and_is_deterministic(tmp_path):
    torch.manual_seed(123)
    before = torch.rand(1)
    torch.manual_seed(123)
    a = run_alphago(tmp_path / "a", TINY, progress=False)
    assert torch.rand(1) == before  # the global torch generator is left alone
    b = run_alphago(tmp_path / "b", TINY, progress=False)
    for name in ("win_rates.csv", "curves.csv", "alphago.png", "networks.pt", "config.csv"):
        assert (tmp_path / "a" / name).stat().st_size > 0
    assert (tmp_path / "a" / "win_rates.csv").read_text() == (tmp_path / "b" / "win_rates.csv").read_text()
    assert (tmp_path / "a" / "curves.csv").read_text() == (tmp_path / "b" / "curves.csv").read_text()
    for p, q in zip(a.value_net.parameters(), b.value_net.parameters(), strict=True):
        assert torch.equal(p, q)
    rows = list(csv.DictReader(io.StringIO((tmp_path / "a" / "win_rates.csv").read_text())))
    # PUCT vs UCT, PUCT vs SL and RL nets (sampled), RL vs SL (sampled).
    assert len(rows) == 4 and rows[0]["opponent"].startswith("UCT-10")
    for r in rows:
        assert int(r["wins"]) + int(r["draws"]) + int(r["losses"]) == 2
        assert 0.0 <= float(r["win_rate"]) <= 1.0
    stages = {
        (r["stage"], r["metric"])
        for r in csv.DictReader(io.StringIO((tmp_path / "a" / "curves.csv").read_text()))
    }
    assert {("bc", "train_loss"), ("rl", "win_rate_vs_sl"), ("value", "validation_mse")} <= stages
    assert a.rl_iterations == [0, 1, 2]


def test_puct_searches_with_the_trained_networks():
    sl = _policy()
    torch.manual_seed(0)
    value = BoardValueNet(GAME, hidden_sizes=(8,))
    mcts = MCTS(
        GAME, MCTSConfig(num_simulations=20, mode="puct", mixing=0.5, seed=0), prior_policy=sl, value_fn=value
    )
    res = mcts.search(GAME.initial_state())
    assert res.success and res.visit_counts.sum() == 20


def test_seeds_run_as_saved_jobs_and_a_rerun_reads_them_back(tmp_path, monkeypatch):
    import pipelines.alphago as ag

    rows = ag.run_alphago_seeds(tmp_path, TINY, seeds=(0, 1), runner="serial", progress=False)
    assert sorted({r["seed"] for r in rows}) == [0, 1] and len(rows) == 8
    assert (tmp_path / "seed1" / "win_rates.csv").is_file()
    assert len(list(csv.DictReader(open(tmp_path / "win_rates.csv")))) == 8

    def must_not_run(job):
        raise AssertionError(f"seed {job.seed} was finished")

    monkeypatch.setattr(ag, "alphago_job", must_not_run)
    again = ag.run_alphago_seeds(tmp_path, TINY, seeds=(0, 1), runner="serial", progress=False, resume=True)
    assert again == rows
