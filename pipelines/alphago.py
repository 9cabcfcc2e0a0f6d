"""AlphaGo's training pipeline on a small Connect Four board: SL policy, RL policy, value net, PUCT.

Silver et al. 2016, "Mastering the game of Go with deep neural networks and tree search", Nature 529,
484-489 (main text and Methods), with the search expert of a game far smaller than Go standing in for
the human games:

1. **SL policy network** ``p_sigma``: behaviour cloning (:class:`imitation.BehaviourCloning`,
   maximum likelihood ``Delta sigma ~ d log p_sigma(a | s) / d sigma``) of the moves of a search
   expert, UCT MCTS with random rollouts (:class:`planners.mcts.MCTS`) playing itself. The label of
   a position is the expert's most visited move; the first ``expert_sample_plies`` moves played are
   sampled from the visit counts so that the games do not all repeat one opening.
2. **RL policy network** ``p_rho``: initialised to ``p_sigma`` and trained by REINFORCE on game
   outcomes against an opponent drawn uniformly from a pool of earlier versions of itself (the
   paper's guard against overfitting to the current policy), ``Delta rho ~ sum_t d log
   p_rho(a_t | s_t) / d rho (z_t - b)``, ``z_t = +1 / 0 / -1`` the outcome for the mover; ``b`` is
   the mean outcome of the iteration's games (a constant baseline, as the paper's first version
   used none; it lowers the variance and keeps the expectation of the step).
3. **Value network** ``v_theta``: regression on outcomes, ``Delta theta ~ d v / d theta (z - v)``,
   on ONE position per self-play game (successive positions of one game are strongly correlated
   and the paper's net overfitted on whole games): draw ``U``, let ``p_sigma`` play ``U`` moves,
   one uniformly random move, then ``p_rho`` to the end; the position after the random move and the
   final outcome, from its mover's perspective, are one example.
4. **Search**: PUCT MCTS (``mode="puct"``) with priors from ``p_sigma`` (the paper found the SL
   network the better prior: it keeps a spread of moves where the RL net concentrates) and leaf
   values ``(1 - lambda) v_theta(s) + lambda z_rollout`` (the paper's ``lambda = 0.5``).

Networks are masked MLPs (:class:`BoardPolicy`, :class:`BoardValueNet`) on the canonical
``[2, rows, cols]`` observation of :mod:`planners.games` (the mover's stones, then the opponent's).
Matches alternate colours game by game; win rates carry the binomial standard error
``sqrt(p (1 - p) / N)``. Everything is drawn from ``AlphaGoConfig.seed`` (a numpy SeedSequence, torch
generators, network initialisation inside :func:`torch.random.fork_rng` so the global generator is
left as it was): the same seed gives the same networks and the same tables.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import io
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from imitation.bc import BCConfig, BehaviourCloning
from imitation.demonstrations import Demonstrations, SpaceSpec
from mbpg.checkpoint import atomic_write, save_checkpoint
from mbpg.policies import CategoricalMLPPolicy
from planners.games import ConnectFour
from planners.mcts import MCTS

NET_PLAY = ("sample", "greedy")
QUICK_BUDGET = {
    "expert_games": 80,
    "expert_simulations": 200,
    "rl_iterations": 60,
    "eval_every": 10,
    "eval_games": 200,
    "value_games": 10000,
    "value_epochs": 40,
    "simulations": 100,
    "match_games": 40,
}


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


# -- configuration and results ------------------------------------------------------------------------


@dataclass(frozen=True)
class AlphaGoConfig:
    """Settings of :func:`run_alphago`."""

    rows: int = 5
    """Board rows (default a 6-column, 5-row board: small enough for 2 CPU cores, not trivially solved)."""
    cols: int = 6
    """Board columns."""
    connect: int = 4
    """Stones in a row that win."""
    expert_games: int = 160
    """Self-play games of the UCT expert whose moves are cloned."""
    expert_simulations: int = 300
    """Simulations per move of the expert."""
    expert_sample_plies: int = 4
    """Opening plies of each expert game played by sampling the visit counts (temperature 1)."""
    hidden_sizes: tuple[int, ...] = (128, 128)
    """Hidden widths of the policy and value networks."""
    bc_epochs: int = 60
    """Behaviour-cloning epochs at most (early stopping on a 10% validation split)."""
    bc_learning_rate: float = 1e-3
    """Adam step size of behaviour cloning."""
    rl_iterations: int = 150
    """REINFORCE iterations (one gradient step each)."""
    rl_games: int = 128
    """Games per REINFORCE iteration (the paper's minibatch: 128 games)."""
    rl_learning_rate: float = 1e-3
    """Adam step size of REINFORCE."""
    pool_every: int = 5
    """Add the current RL policy to the opponent pool every this many iterations."""
    eval_every: int = 10
    """Measure the RL policy against the SL policy every this many iterations (and before the first)."""
    eval_games: int = 200
    """Games (both sampling, colours alternating) of each self-play evaluation."""
    value_games: int = 30000
    """Self-play games for the value network, one position from each."""
    value_epochs: int = 60
    """Value-regression epochs at most (early stopping on a 10% validation split)."""
    value_learning_rate: float = 1e-3
    """Adam step size of the value regression."""
    simulations: int = 200
    """Simulations per move of both searchers in the final matches (equal for PUCT and UCT)."""
    mixing: float = 0.5
    """AlphaGo's ``lambda``: leaf value ``(1 - lambda) v + lambda z_rollout``."""
    ablation_mixings: tuple[float, ...] = ()
    """More PUCT-vs-UCT matches with these ``lambda`` (1: prior and rollouts, the value net unused;
    0: prior and value net, no rollouts), to see what each part brings."""
    mirror: bool = True
    """Add the left-right mirror image of every training position (BC and value net), as the paper
    augmented its data with the board's symmetries. Held-out positions are not mirrored."""
    heldout_fraction: float = 0.1
    """Share of expert games kept out of behaviour cloning (whole games, not mirrored): the honest
    held-out NLL of the SL net (BC's own validation split, over positions, is used to stop early)."""
    puct_exploration: float = 1.25
    """``c`` of the PUCT rule."""
    prior: str = "sl"
    """Which network gives the PUCT priors: ``"sl"`` (the paper's choice) or ``"rl"``."""
    match_games: int = 100
    """Games of each final match (colours alternating)."""
    net_play: tuple[str, ...] = ("sample",)
    """How the lone networks play in the final matches: ``"sample"`` and/or ``"greedy"`` (argmax)."""
    seed: int = 0
    """Seeds everything."""

    def __post_init__(self) -> None:
        for name in (
            "rows", "cols", "expert_games", "expert_simulations", "bc_epochs", "rl_iterations", "rl_games",
            "pool_every", "eval_every", "eval_games", "value_games", "value_epochs", "simulations",
            "match_games", "connect",
        ):  # fmt: skip
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
                raise ValueError(f"AlphaGoConfig.{name}: expected a positive integer, got {value!r}")
        plies = self.expert_sample_plies
        if isinstance(plies, bool) or not isinstance(plies, (int, np.integer)) or plies < 0:
            raise ValueError(f"AlphaGoConfig.expert_sample_plies: expected an integer >= 0, got {plies!r}")
        for name in ("bc_learning_rate", "rl_learning_rate", "value_learning_rate", "puct_exploration"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0):
                raise ValueError(f"AlphaGoConfig.{name}: expected a finite number > 0, got {value!r}")
        for lam in (self.mixing, *self.ablation_mixings):
            if isinstance(lam, bool) or not (isinstance(lam, (int, float)) and 0.0 <= lam <= 1.0):
                raise ValueError(
                    f"AlphaGoConfig.mixing, ablation_mixings: expected numbers in [0, 1], got {lam!r}"
                )
        frac = self.heldout_fraction
        if isinstance(frac, bool) or not isinstance(frac, (int, float)) or not 0.0 <= frac < 0.5:
            raise ValueError(
                f"AlphaGoConfig.heldout_fraction: expected a value in [0, 0.5), got {self.heldout_fraction!r}"
            )
        if self.heldout_fraction > 0 and self.expert_games < 2:
            raise ValueError(
                f"AlphaGoConfig.heldout_fraction: holding out games needs expert_games >= 2, "
                f"got {self.expert_games}; pass heldout_fraction=0.0"
            )
        if self.prior not in ("sl", "rl"):
            raise ValueError(f"AlphaGoConfig.prior: expected 'sl' or 'rl', got {self.prior!r}")
        if not self.net_play or any(p not in NET_PLAY for p in self.net_play):
            raise ValueError(
                f"AlphaGoConfig.net_play: expected a non-empty subset of {NET_PLAY}, got {self.net_play!r}"
            )
        if not self.hidden_sizes or any(
            isinstance(h, bool) or not isinstance(h, int) or h < 1 for h in self.hidden_sizes
        ):
            raise ValueError(
                f"AlphaGoConfig.hidden_sizes: expected positive integers, got {self.hidden_sizes!r}"
            )
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"AlphaGoConfig.seed: expected an integer, got {self.seed!r}")
        ConnectFour(self.rows, self.cols, self.connect)  # raises naming rows, cols or connect

    @classmethod
    def quick(cls, **overrides: Any) -> AlphaGoConfig:
        """The short budget of ``bench/alphago_connect_four.py --quick`` (a few minutes on 2 cores)."""
        return cls(**{**QUICK_BUDGET, **overrides})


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


@dataclass
class AlphaGoResult:
    """What :func:`run_alphago` trained and measured.

    * ``sl_policy``, ``rl_policy``: :class:`BoardPolicy`; ``value_net``: :class:`BoardValueNet`;
    * ``matches``: the final matches (:class:`MatchResult`), PUCT against pure UCT first;
    * ``bc_train_loss``, ``bc_validation_loss`` per epoch; ``rl_iterations``, ``rl_win_rate``,
      ``rl_win_rate_se`` (RL against SL, both sampling) at the evaluated iterations; ``rl_loss`` per
      iteration; ``value_train_loss``, ``value_validation_loss`` (MSE) per epoch and
      ``value_target_variance`` (the MSE of predicting the mean outcome, for scale);
      ``bc_heldout_nll``: the SL net's NLL of the expert's moves in held-out games;
    * ``expert_transitions``, ``value_positions``; ``paths``: the files written.
    """

    config: AlphaGoConfig
    sl_policy: BoardPolicy
    rl_policy: BoardPolicy
    value_net: BoardValueNet
    matches: list[MatchResult]
    bc_train_loss: list[float]
    bc_validation_loss: list[float]
    rl_iterations: list[int]
    rl_win_rate: list[float]
    rl_win_rate_se: list[float]
    rl_loss: list[float]
    value_train_loss: list[float]
    value_validation_loss: list[float]
    value_target_variance: float
    bc_heldout_nll: float
    expert_transitions: int
    value_positions: int
    paths: dict[str, Path] = field(default_factory=dict)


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


# -- the stages ---------------------------------------------------------------------------------------


def expert_demonstrations(
    game: ConnectFour, *, games: int, simulations: int, sample_plies: int, seed: int, on_game=None
) -> Demonstrations:
    """Self-play games of UCT MCTS (random rollouts): every position labelled with its most visited
    move; the first ``sample_plies`` moves played are drawn from the visit counts instead."""
    obs, labels, rewards, lengths = [], [], [], []
    for g in range(games):
        mcts = MCTS(game, num_simulations=simulations, seed=seed + g)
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


# -- the pipeline -------------------------------------------------------------------------------------


def _init(factory: Callable[[], nn.Module], seed: int) -> nn.Module:
    # Initialisation draws from torch's global generator; fork it so the caller's stream is untouched.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return factory()


def run_alphago(
    out_dir: str | Path,
    config: AlphaGoConfig | None = None,
    *,
    progress: bool = True,
) -> AlphaGoResult:
    """Train the SL policy, the RL policy and the value network, then play the final matches.

    Writes into ``out_dir``: ``win_rates.csv`` (one row per match), ``curves.csv`` (``stage, step,
    metric, value``: BC train/validation loss per epoch, RL win rate against SL (with its standard
    error) and REINFORCE loss per iteration, value train/validation MSE per epoch), ``alphago.png``
    (the curves and the win rates), ``config.csv`` and ``networks.pt`` (checksummed state dicts).
    """
    from tqdm.auto import tqdm

    cfg = AlphaGoConfig() if config is None else config
    if not isinstance(cfg, AlphaGoConfig):
        raise TypeError(f"config: expected AlphaGoConfig, got {type(cfg).__name__}")
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    game = ConnectFour(cfg.rows, cfg.cols, cfg.connect)
    seeds = np.random.SeedSequence(cfg.seed).generate_state(8)
    s_expert, s_init, s_rl, s_value, s_match = (int(s) for s in seeds[:5])
    n_nets = len(cfg.net_play) * 2
    bar = tqdm(
        total=cfg.expert_games
        + cfg.rl_iterations
        + 1
        + cfg.match_games * (1 + n_nets + len(cfg.ablation_mixings)),
        desc="expert games",
        unit="step",
        disable=not progress,
    )
    tick = lambda: bar.update(1)  # noqa: E731

    # 1. SL policy by behaviour cloning of the UCT expert.
    demos = expert_demonstrations(
        game,
        games=cfg.expert_games,
        simulations=cfg.expert_simulations,
        sample_plies=cfg.expert_sample_plies,
        seed=s_expert,
        on_game=tick,
    )
    bar.set_description("behaviour cloning")
    held = max(1, round(cfg.heldout_fraction * cfg.expert_games)) if cfg.heldout_fraction > 0 else 0
    held = min(held, cfg.expert_games - 1)
    train_demos = demos.slice(slice(0, cfg.expert_games - held))
    if cfg.mirror:
        train_demos = mirror_demonstrations(game, train_demos)
    sl = _init(lambda: BoardPolicy(game, hidden_sizes=cfg.hidden_sizes), s_init)
    bc = BehaviourCloning(
        sl,
        BCConfig(learning_rate=cfg.bc_learning_rate, epochs=cfg.bc_epochs, batch_size=64, seed=s_init),
    )
    bc_metrics = bc.fit(train_demos)
    sl.eval()
    heldout_nll = float("nan")
    if held:
        test = demos.slice(slice(cfg.expert_games - held, cfg.expert_games))
        with torch.no_grad():
            heldout_nll = float(
                -sl.log_prob(torch.as_tensor(test.observations), torch.as_tensor(test.actions)).mean()
            )

    # 2. RL policy: REINFORCE against a pool of its earlier versions.
    bar.set_description("REINFORCE self-play")
    rl = copy.deepcopy(sl)
    pool = [copy.deepcopy(sl)]
    opt = torch.optim.Adam(rl.parameters(), lr=cfg.rl_learning_rate)
    gen = torch.Generator().manual_seed(s_rl)
    rng = np.random.default_rng(s_rl)
    eval_gen = torch.Generator().manual_seed(s_rl + 1)
    rl_iters, rl_wr, rl_se, rl_loss = [], [], [], []

    def evaluate(it: int) -> None:
        m = policy_match(game, rl, sl, cfg.eval_games, generator=eval_gen, names=("RL", "SL"))
        rl_iters.append(it)
        rl_wr.append(m.win_rate)
        rl_se.append(m.win_rate_se)

    evaluate(0)
    for it in range(1, cfg.rl_iterations + 1):
        opponent = pool[int(rng.integers(len(pool)))]
        rl_loss.append(reinforce_step(game, rl, opponent, opt, games=cfg.rl_games, generator=gen))
        if it % cfg.pool_every == 0:
            pool.append(copy.deepcopy(rl))
        if it % cfg.eval_every == 0:
            evaluate(it)
        bar.update(1)

    # 3. Value network on one position per self-play game.
    bar.set_description("value network")
    v_obs, v_z = value_positions(
        game,
        sl,
        rl,
        games=cfg.value_games,
        rng=np.random.default_rng(s_value),
        generator=torch.Generator().manual_seed(s_value),
    )
    value = _init(lambda: BoardValueNet(game, hidden_sizes=cfg.hidden_sizes), s_init + 1)
    v_train, v_val = fit_value(
        value,
        v_obs,
        v_z,
        epochs=cfg.value_epochs,
        learning_rate=cfg.value_learning_rate,
        generator=torch.Generator().manual_seed(s_value + 1),
        mirror=game if cfg.mirror else None,
    )
    value.eval()
    bar.update(1)

    # 4. The matches.
    prior = sl if cfg.prior == "sl" else rl

    def puct_label(lam: float) -> str:
        # lambda = 1 never calls the value net, lambda = 0 runs no rollouts.
        leaf = {0.0: "value", 1.0: "rollouts"}.get(float(lam), "value + rollouts")
        return f"PUCT-{cfg.simulations} ({cfg.prior.upper()} prior, {leaf}, lambda={lam:g})"

    puct_name = puct_label(cfg.mixing)

    def make_puct(seed: int, lam: float = cfg.mixing) -> _SearchPlayer:
        return _SearchPlayer(
            MCTS(
                game,
                num_simulations=cfg.simulations,
                mode="puct",
                exploration=cfg.puct_exploration,
                prior_policy=prior,
                value_fn=value,
                mixing=lam,
                seed=seed,
            )
        )

    def make_uct(seed: int) -> _SearchPlayer:
        return _SearchPlayer(MCTS(game, num_simulations=cfg.simulations, seed=seed))

    bar.set_description("PUCT vs UCT")
    matches = [
        sequential_match(
            game,
            make_puct,
            make_uct,
            cfg.match_games,
            seed=s_match,
            names=(puct_name, f"UCT-{cfg.simulations} (random rollouts)"),
            on_game=tick,
        )
    ]
    for lam in cfg.ablation_mixings:
        bar.set_description(f"PUCT lambda={lam:g} vs UCT")
        matches.append(
            sequential_match(
                game,
                lambda seed, lam=lam: make_puct(seed, lam),
                make_uct,
                cfg.match_games,
                seed=s_match,
                names=(puct_label(lam), f"UCT-{cfg.simulations} (random rollouts)"),
                on_game=tick,
            )
        )
    net_gen = torch.Generator().manual_seed(s_match + 1)
    for play in cfg.net_play:
        for label, net in (("SL", sl), ("RL", rl)):
            bar.set_description(f"PUCT vs {label} net")
            matches.append(
                sequential_match(
                    game,
                    make_puct,
                    lambda seed, net=net, play=play: _NetPlayer(game, net, play == "greedy", net_gen),
                    cfg.match_games,
                    seed=s_match + 100_000 * (len(matches) + 1),
                    names=(puct_name, f"{label} net ({play})"),
                    on_game=tick,
                )
            )
    bar.close()
    for play in cfg.net_play:
        matches.append(
            policy_match(
                game,
                rl,
                sl,
                cfg.match_games,
                generator=torch.Generator().manual_seed(s_match + 2),
                names=(f"RL net ({play})", f"SL net ({play})"),
                greedy=play == "greedy",
            )
        )

    result = AlphaGoResult(
        config=cfg,
        sl_policy=sl,
        rl_policy=rl,
        value_net=value,
        matches=matches,
        bc_train_loss=list(bc_metrics.train_loss),
        bc_validation_loss=list(bc_metrics.validation_loss),
        rl_iterations=rl_iters,
        rl_win_rate=rl_wr,
        rl_win_rate_se=rl_se,
        rl_loss=rl_loss,
        value_train_loss=v_train,
        value_validation_loss=v_val,
        value_target_variance=float(np.var(v_z)),
        bc_heldout_nll=heldout_nll,
        expert_transitions=len(demos),
        value_positions=len(v_z),
    )
    result.paths = _write(out, result, game)
    return result


# -- output -------------------------------------------------------------------------------------------


def _csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> Path:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    return atomic_write(path, lambda fh: fh.write(buf.getvalue().encode()))


def _write(out: Path, r: AlphaGoResult, game: ConnectFour) -> dict[str, Path]:
    paths = {}
    rows = [m.row() for m in r.matches]
    paths["win_rates"] = _csv(out / "win_rates.csv", list(rows[0]), [list(x.values()) for x in rows])
    curves: list[tuple[str, int, str, float]] = []
    curves += [("bc", i, "train_loss", v) for i, v in enumerate(r.bc_train_loss)]
    curves += [("bc", i, "validation_loss", v) for i, v in enumerate(r.bc_validation_loss)]
    curves += [("rl", i, "win_rate_vs_sl", v) for i, v in zip(r.rl_iterations, r.rl_win_rate, strict=True)]
    curves += [
        ("rl", i, "win_rate_vs_sl_se", v) for i, v in zip(r.rl_iterations, r.rl_win_rate_se, strict=True)
    ]
    curves += [("rl", i + 1, "reinforce_loss", v) for i, v in enumerate(r.rl_loss)]
    curves += [("value", i, "train_mse", v) for i, v in enumerate(r.value_train_loss)]
    curves += [("value", i, "validation_mse", v) for i, v in enumerate(r.value_validation_loss)]
    curves += [("value", 0, "target_variance", r.value_target_variance)]
    curves += [("bc", len(r.bc_train_loss), "heldout_games_nll", r.bc_heldout_nll)]
    paths["curves"] = _csv(out / "curves.csv", ["stage", "step", "metric", "value"], curves)
    paths["config"] = _csv(out / "config.csv", ["field", "value"], list(asdict(r.config).items()))
    paths["networks"] = save_checkpoint(
        out / "networks.pt",
        {
            "sl_policy": r.sl_policy.state_dict(),
            "rl_policy": r.rl_policy.state_dict(),
            "value_net": r.value_net.state_dict(),
            "board": [game.rows, game.cols, game.connect],
        },
    )
    paths["plot"] = _plot(out / "alphago.png", r, game)
    return paths


def _plot(path: Path, r: AlphaGoResult, game: ConnectFour) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(2, 2, figsize=(11, 7.5), dpi=110)
    a = ax[0, 0]
    a.plot(r.bc_train_loss, label="train")
    if r.bc_validation_loss:
        a.plot(r.bc_validation_loss, label="validation")
    a.set(xlabel="epoch", ylabel="negative log-likelihood", title="1. SL policy: behaviour cloning")
    a.legend()
    a = ax[0, 1]
    wr, se = np.asarray(r.rl_win_rate), np.asarray(r.rl_win_rate_se)
    a.errorbar(r.rl_iterations, wr, yerr=se, marker="o", capsize=3)
    a.axhline(0.5, color="grey", lw=0.8, ls="--")
    a.set(
        xlabel="REINFORCE iteration", ylabel="win rate vs SL net (sampled)", title="2. RL policy: self-play"
    )
    a = ax[1, 0]
    a.plot(r.value_train_loss, label="train")
    a.plot(r.value_validation_loss, label="validation")
    a.axhline(r.value_target_variance, color="grey", lw=0.8, ls="--", label="predict the mean")
    a.set(xlabel="epoch", ylabel="MSE", title="3. value network (one position per game)")
    a.legend()
    a = ax[1, 1]

    def short(name: str) -> str:
        lam = name.split("lambda=")[1].rstrip(")") if "lambda=" in name else None
        return name.split(" (")[0] + (f" lambda={lam}" if lam is not None else "")

    labels = [f"{short(m.player)} vs\n{m.opponent}" for m in r.matches]
    y = np.arange(len(r.matches))
    a.barh(y, [m.win_rate for m in r.matches], xerr=[m.win_rate_se for m in r.matches], capsize=3)
    a.set_yticks(y, labels, fontsize=7)
    a.invert_yaxis()
    a.axvline(0.5, color="grey", lw=0.8, ls="--")
    a.set(xlim=(0, 1), xlabel=f"win rate ({r.matches[0].games} games, +- 1 SE)", title="4. matches")
    fig.suptitle(f"AlphaGo pipeline on {game.cols}x{game.rows} connect-{game.connect}, seed {r.config.seed}")
    fig.tight_layout()
    try:
        return atomic_write(path, lambda fh: fig.savefig(fh, format="png"))
    finally:
        plt.close(fig)


@dataclass(frozen=True)
class AlphaGoJob:
    """One seed of :func:`run_alphago` as a job of :func:`mbpg.experiment.run_saved_jobs`."""

    config: AlphaGoConfig
    out_dir: str
    entry: str = "alphago"

    @property
    def seed(self) -> int:
        return int(self.config.seed)

    @property
    def result_path(self) -> Path:
        return Path(self.out_dir) / "jobs" / f"alphago__seed{self.seed}.json"

    def key(self) -> dict[str, Any]:
        """The whole configuration: a finished seed is reused only under the same settings."""
        return json.loads(json.dumps(dataclasses.asdict(self.config), default=repr))


def alphago_job(job: AlphaGoJob) -> list[dict[str, Any]]:
    """Run one seed into ``out_dir/seed<k>/``; its match rows (JSON) are the job's result."""
    result = run_alphago(Path(job.out_dir) / f"seed{job.seed}", job.config, progress=False)
    return [{"seed": job.seed, **m.row()} for m in result.matches]


def run_alphago_seeds(
    out_dir: str | Path,
    config: AlphaGoConfig | None = None,
    *,
    seeds: Sequence[int] = (0,),
    runner: str = "process",
    workers: int | None = None,
    resume: bool = False,
    ray_address: str | None = None,
    progress: bool = True,
) -> list[dict[str, Any]]:
    """:func:`run_alphago` for every seed, each an independent job on a runner (``serial``,
    ``process`` or ``ray``), its run folder ``out_dir/seed<k>/``; a rerun with ``resume=True`` skips
    the seeds already finished. Writes every seed's matches into ``out_dir/win_rates.csv`` and
    returns those rows; a failed seed raises :class:`mbpg.experiment.JobsFailed` after the others
    are written."""
    from mbpg.experiment import JobFailure, JobsFailed, run_saved_jobs

    config = AlphaGoConfig() if config is None else config
    seeds = [int(s) for s in seeds]
    if not seeds or len(set(seeds)) != len(seeds):
        raise ValueError(f"seeds: expected distinct integers, got {seeds}")
    jobs = [AlphaGoJob(dataclasses.replace(config, seed=s), str(out_dir)) for s in seeds]
    results = run_saved_jobs(
        alphago_job,
        jobs,
        resume=resume,
        out_dir=out_dir,
        runner=runner,
        workers=workers,
        ray_address=ray_address,
        progress=progress,
    )
    failures = [r for r in results if isinstance(r, JobFailure)]
    rows = [row for r in results if not isinstance(r, JobFailure) for row in r]
    if rows:
        text = io.StringIO()
        writer = csv.DictWriter(text, fieldnames=list(rows[0]), lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write(Path(out_dir) / "win_rates.csv", lambda fh: fh.write(text.getvalue().encode()))
    if failures:
        raise JobsFailed(failures, rows)
    return rows
