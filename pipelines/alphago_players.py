"""The pieces of the AlphaGo pipeline (:mod:`pipelines.alphago`): its networks, players and matches,
and the training step each stage is built from.

:class:`BoardPolicy` and :class:`BoardValueNet` are the masked networks on a :class:`ConnectFour`
board; :func:`play_batch`, :func:`policy_match` and :func:`sequential_match` play them (and MCTS
players) against each other into a :class:`MatchResult`; :func:`expert_demonstrations` (the UCT
expert's games), :func:`reinforce_step`, :func:`value_positions` and :func:`fit_value` are the
steps of the SL, RL and value stages.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from imitation.demonstrations import Demonstrations, SpaceSpec
from mbpg.policies import CategoricalMLPPolicy
from planners.games import ConnectFour
from planners.mcts import MCTS, MCTSConfig

# -- networks -----------------------------------------------------------------------------------------


class BoardPolicy(CategoricalMLPPolicy):
    """A :class:`~mbpg.policies.CategoricalMLPPolicy` over the moves of a :class:`ConnectFour` whose
    illegal moves (full columns; taken cells without gravity) get probability 0.

    The mask is read from the observation itself (a column is full when its top cell holds a stone),
    so the policy needs no side channel and MCTS, BC and REINFORCE all see the same distribution.
    Illegal logits are set to the dtype's lowest finite value rather than ``-inf`` so a terminal
    (full) board gives a uniform distribution instead of NaN.
    """

    def __init__(
        self, game: ConnectFour, *, hidden_sizes: Any = (128, 128), activation: Any = "relu"
    ) -> None:
        super().__init__(
            game.observation_space, game.action_space, hidden_sizes=hidden_sizes, activation=activation
        )
        self.rows, self.cols, self.gravity = game.rows, game.cols, game.gravity

    def illegal(self, x: torch.Tensor) -> torch.Tensor:
        """``bool [B, num_actions]`` from features ``[B, 2 * rows * cols]``."""
        occupied = x.reshape(-1, 2, self.rows, self.cols).sum(1) > 0
        return occupied[:, 0, :] if self.gravity else occupied.reshape(len(x), -1)

    def logits(self, obs: Any) -> torch.Tensor:
        x = self.features(obs)
        out = self.logits_net(x)
        return out.masked_fill(self.illegal(x), torch.finfo(out.dtype).min)


class BoardValueNet(nn.Module):
    """``v(s) in (-1, 1)``, the expected outcome for the player to move: an MLP with a tanh output on
    the flattened canonical observation (numpy or torch, ``[B, 2, rows, cols]`` or ``[2, rows, cols]``)."""

    def __init__(self, game: ConnectFour, *, hidden_sizes: Sequence[int] = (128, 128)) -> None:
        super().__init__()
        self.obs_dim = 2 * game.rows * game.cols
        sizes = (self.obs_dim, *[int(h) for h in hidden_sizes], 1)
        layers: list[nn.Module] = []
        for i, (n_in, n_out) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
            layers.append(nn.Linear(n_in, n_out))
            layers.append(nn.ReLU() if i < len(sizes) - 2 else nn.Tanh())
        self.net = nn.Sequential(*layers)

    def forward(self, obs: Any) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(obs, dtype=np.float32) if not isinstance(obs, torch.Tensor) else obs)
        return self.net(x.reshape(-1, self.obs_dim).float()).squeeze(-1)


# -- matches ------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class MatchResult:
    """``games`` games of ``player`` against ``opponent``, colours alternating (``player`` first in the
    even-numbered games). ``win_rate = wins / games`` and ``score = (wins + draws / 2) / games``, each
    with its binomial standard error ``sqrt(p (1 - p) / games)``."""

    player: str
    opponent: str
    games: int
    wins: int
    draws: int
    losses: int

    @property
    def win_rate(self) -> float:
        return self.wins / self.games

    @property
    def win_rate_se(self) -> float:
        p = self.win_rate
        return math.sqrt(p * (1.0 - p) / self.games)

    @property
    def score(self) -> float:
        return (self.wins + 0.5 * self.draws) / self.games

    @property
    def score_se(self) -> float:
        p = self.score
        return math.sqrt(p * (1.0 - p) / self.games)

    def row(self) -> dict[str, Any]:
        return {
            "player": self.player,
            "opponent": self.opponent,
            "games": self.games,
            "wins": self.wins,
            "draws": self.draws,
            "losses": self.losses,
            "win_rate": self.win_rate,
            "win_rate_se": self.win_rate_se,
            "score": self.score,
            "score_se": self.score_se,
        }


# -- playing ------------------------------------------------------------------------------------------

Actor = Callable[[np.ndarray, list], list[int]]


def _policy_actor(policy: BoardPolicy, *, greedy: bool, generator: torch.Generator) -> Actor:
    def act(obs: np.ndarray, states: list) -> list[int]:
        with torch.no_grad():
            x = torch.as_tensor(obs)
            a = policy.mode(x) if greedy else policy.sample(x, generator=generator)
        return [int(v) for v in a]

    return act


def _random_actor(game: ConnectFour, rng: np.random.Generator) -> Actor:
    def act(obs: np.ndarray, states: list) -> list[int]:
        out = []
        for s in states:
            legal = game.legal_actions(s)
            out.append(legal[int(rng.integers(len(legal)))])
        return out

    return act


def play_batch(
    game: ConnectFour,
    games: int,
    actors: dict[str, Actor],
    actor_of: Callable[[int, int], str],
    *,
    record: Sequence[str] = (),
) -> tuple[list[int | None], dict[str, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]]:
    """Play ``games`` games at once, each move by ``actors[actor_of(game_index, ply)]`` on the batch
    of positions where that actor moves (one forward pass per actor and ply).

    Returns the winner of each game (0 first mover, 1 second, ``None`` draw) and, for each key in
    ``record``, ``(obs [M, 2, rows, cols], actions [M], game_index [M], ply [M])`` of its moves.
    """
    states = [game.initial_state() for _ in range(games)]
    ply = 0
    live = list(range(games))
    rec: dict[str, list[list]] = {k: [[], [], [], []] for k in record}
    while live:
        groups: dict[str, list[int]] = {}
        for g in live:
            groups.setdefault(actor_of(g, ply), []).append(g)
        for key, idx in groups.items():
            obs = np.stack([game.observation(states[g]) for g in idx])
            actions = actors[key](obs, [states[g] for g in idx])
            if key in rec:
                rec[key][0].append(obs)
                rec[key][1].extend(actions)
                rec[key][2].extend(idx)
                rec[key][3].extend([ply] * len(idx))
            for g, a in zip(idx, actions, strict=True):
                states[g] = game.play(states[g], a)
        live = [g for g in live if not game.is_terminal(states[g])]
        ply += 1
    shape = (0, 2, game.rows, game.cols)
    out = {
        k: (
            np.concatenate(o) if o else np.zeros(shape, np.float32),
            np.asarray(a, np.int64),
            np.asarray(i, np.int64),
            np.asarray(p, np.int64),
        )
        for k, (o, a, i, p) in rec.items()
    }
    return [game.winner(s) for s in states], out


def _outcome(winner: int | None, player: int) -> float:
    return 0.0 if winner is None else (1.0 if winner == player else -1.0)


def mirror_positions(game: ConnectFour, obs: np.ndarray, actions: np.ndarray | None = None):
    """The left-right mirror images of observations ``[M, 2, rows, cols]`` (and of their actions:
    column ``c -> cols - 1 - c``, or cell ``(r, c) -> (r, cols - 1 - c)`` without gravity)."""
    flipped = np.ascontiguousarray(np.asarray(obs)[..., ::-1])
    if actions is None:
        return flipped
    a = np.asarray(actions, np.int64)
    c = game.cols
    return flipped, (c - 1 - a if game.gravity else (a // c) * c + (c - 1 - a % c))


def mirror_demonstrations(game: ConnectFour, demos: Demonstrations) -> Demonstrations:
    """``demos`` followed by its mirror image (same episodes, mirrored positions and moves)."""
    obs, act = mirror_positions(game, demos.observations, demos.actions)
    return demos.merge(dataclasses.replace(demos, observations=obs, actions=act))


def policy_match(
    game: ConnectFour,
    a: BoardPolicy,
    b: BoardPolicy,
    games: int,
    *,
    generator: torch.Generator,
    names: tuple[str, str] = ("A", "B"),
    greedy: bool = False,
) -> MatchResult:
    """``a`` against ``b`` (both sampling, or both greedy), ``a`` first in the even-numbered games."""
    actors = {
        "a": _policy_actor(a, greedy=greedy, generator=generator),
        "b": _policy_actor(b, greedy=greedy, generator=generator),
    }
    winners, _ = play_batch(game, games, actors, lambda g, ply: "a" if (ply + g) % 2 == 0 else "b")
    z = [_outcome(w, g % 2) for g, w in enumerate(winners)]
    return MatchResult(names[0], names[1], games, z.count(1.0), z.count(0.0), z.count(-1.0))


class _SearchPlayer:
    def __init__(self, mcts: MCTS) -> None:
        self.mcts = mcts

    def move(self, state: Any) -> int:
        return int(self.mcts.search(state).best_action)


class _NetPlayer:
    def __init__(self, game: ConnectFour, policy: BoardPolicy, greedy: bool, generator: torch.Generator):
        self.game, self.policy, self.greedy, self.generator = game, policy, greedy, generator

    def move(self, state: Any) -> int:
        x = torch.as_tensor(self.game.observation(state)[None])
        with torch.no_grad():
            a = self.policy.mode(x) if self.greedy else self.policy.sample(x, generator=self.generator)
        return int(a[0])


def sequential_match(
    game: ConnectFour,
    make_a: Callable[[int], Any],
    make_b: Callable[[int], Any],
    games: int,
    *,
    seed: int,
    names: tuple[str, str],
    on_game: Callable[[], None] | None = None,
) -> MatchResult:
    """``games`` games of players with ``move(state) -> action``, built fresh per game from a seed;
    A moves first in the even-numbered games."""
    w = d = lost = 0
    for g in range(games):
        a, b = make_a(seed + 2 * g), make_b(seed + 2 * g + 1)
        players = (a, b) if g % 2 == 0 else (b, a)
        state = game.initial_state()
        while not game.is_terminal(state):
            state = game.play(state, players[game.to_play(state)].move(state))
        z = _outcome(game.winner(state), g % 2)
        w, d, lost = w + (z == 1.0), d + (z == 0.0), lost + (z == -1.0)
        if on_game is not None:
            on_game()
    return MatchResult(names[0], names[1], games, int(w), int(d), int(lost))


# -- the training step of each stage ------------------------------------------------------------------


def expert_demonstrations(
    game: ConnectFour, *, games: int, simulations: int, sample_plies: int, seed: int, on_game=None
) -> Demonstrations:
    """Self-play games of UCT MCTS (random rollouts): every position labelled with its most visited
    move; the first ``sample_plies`` moves played are drawn from the visit counts instead."""
    obs, labels, rewards, lengths = [], [], [], []
    for g in range(games):
        mcts = MCTS(game, MCTSConfig(num_simulations=simulations, seed=seed + g))
        state, n = game.initial_state(), 0
        while not game.is_terminal(state):
            res = mcts.search(state)
            obs.append(game.observation(state))
            labels.append(int(res.best_action))
            move = int(res.best_action)
            if n < sample_plies:
                move = int(mcts.rng.choice(len(res.visit_counts), p=res.policy(1.0)))
            state, reward, _ = game.step(state, move)
            rewards.append(reward)
            n += 1
        lengths.append(n)
        if on_game is not None:
            on_game()
    return Demonstrations(
        observations=np.stack(obs),
        actions=np.asarray(labels, np.int64),
        rewards=np.asarray(rewards),
        episode_lengths=np.asarray(lengths, np.int64),
        terminated=np.ones(games, bool),
        observation_space=SpaceSpec.of(game.observation_space),
        action_space=SpaceSpec.of(game.action_space),
        name=f"UCT-{simulations}",
    )


def reinforce_step(
    game: ConnectFour,
    policy: BoardPolicy,
    opponent: BoardPolicy,
    optimizer: torch.optim.Optimizer,
    *,
    games: int,
    generator: torch.Generator,
) -> float:
    """One REINFORCE step: ``games`` sampled games of ``policy`` against ``opponent`` (colours
    alternating), ``loss = -mean_t log p(a_t | s_t) (z_t - mean z)`` over the policy's moves."""
    actors = {
        "me": _policy_actor(policy, greedy=False, generator=generator),
        "opp": _policy_actor(opponent, greedy=False, generator=generator),
    }
    winners, rec = play_batch(
        game, games, actors, lambda g, ply: "me" if (ply + g) % 2 == 0 else "opp", record=("me",)
    )
    obs, actions, idx, _ = rec["me"]
    z_game = np.array([_outcome(w, g % 2) for g, w in enumerate(winners)])
    adv = torch.as_tensor(z_game[idx] - z_game.mean(), dtype=torch.float32)
    logp = policy.log_prob(torch.as_tensor(obs), torch.as_tensor(actions))
    loss = -(logp * adv).mean()
    optimizer.zero_grad()
    loss.backward()
    grads = torch.cat([p.grad.reshape(-1) for p in policy.parameters() if p.grad is not None])
    if not (torch.isfinite(loss) and torch.isfinite(grads).all()):
        raise FloatingPointError("REINFORCE: non-finite loss or gradient; parameters left unchanged")
    optimizer.step()
    return float(loss.detach())


def value_positions(
    game: ConnectFour,
    sl_policy: BoardPolicy,
    rl_policy: BoardPolicy,
    *,
    games: int,
    rng: np.random.Generator,
    generator: torch.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """One ``(position, outcome for its mover)`` per game, by the paper's recipe: ``U`` uniform in
    ``[0, num_cells - 2]``, ``U`` moves of the SL policy, one random move, the RL policy to the end;
    the position after the random move is kept. Games over before it give none."""
    U = rng.integers(0, game.num_cells - 1, size=games)
    actors = {
        "sl": _policy_actor(sl_policy, greedy=False, generator=generator),
        "random": _random_actor(game, rng),
        "rl": _policy_actor(rl_policy, greedy=False, generator=generator),
        "rl_first": _policy_actor(rl_policy, greedy=False, generator=generator),
    }

    def actor_of(g: int, ply: int) -> str:
        u = int(U[g])
        return "sl" if ply < u else "random" if ply == u else "rl_first" if ply == u + 1 else "rl"

    winners, rec = play_batch(game, games, actors, actor_of, record=("rl_first",))
    obs, _, idx, ply = rec["rl_first"]
    z = np.array([_outcome(winners[g], p % 2) for g, p in zip(idx, ply, strict=True)], np.float32)
    return obs, z


def fit_value(
    net: BoardValueNet,
    obs: np.ndarray,
    z: np.ndarray,
    *,
    epochs: int,
    learning_rate: float,
    generator: torch.Generator,
    batch_size: int = 128,
    patience: int = 10,
    mirror: ConnectFour | None = None,
) -> tuple[list[float], list[float]]:
    """MSE regression of ``net`` on ``z`` with a seeded 10% validation split and early stopping (the
    best parameters restored); ``mirror`` (the game) adds the mirror image of each TRAINING position
    after the split. Returns the per-epoch train and validation MSE."""
    M = len(obs)
    if M < 10:
        raise ValueError(f"value positions: expected at least 10, got {M}; raise value_games")
    perm = torch.randperm(M, generator=generator)
    n_val = max(1, M // 10)
    x, y = torch.as_tensor(obs), torch.as_tensor(z)
    val, train = perm[:n_val], perm[n_val:]
    if mirror is not None:
        x = torch.cat([x, torch.as_tensor(mirror_positions(mirror, obs[train.numpy()]))])
        y = torch.cat([y, y[train]])
        train = torch.cat([train, torch.arange(M, M + len(train))])
    opt = torch.optim.Adam(net.parameters(), lr=learning_rate)
    train_curve, val_curve = [], []
    best, best_state, since = math.inf, copy.deepcopy(net.state_dict()), 0
    for _ in range(epochs):
        order = train[torch.randperm(len(train), generator=generator)]
        total = 0.0
        for s in range(0, len(order), batch_size):
            i = order[s : s + batch_size]
            loss = ((net(x[i]) - y[i]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            total += float(loss.detach()) * len(i)
        train_curve.append(total / len(order))
        with torch.no_grad():
            v = float(((net(x[val]) - y[val]) ** 2).mean())
        val_curve.append(v)
        if v < best:
            best, best_state, since = v, copy.deepcopy(net.state_dict()), 0
        else:
            since += 1
            if since >= patience:
                break
    net.load_state_dict(best_state)
    return train_curve, val_curve
