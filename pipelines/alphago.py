"""AlphaGo's training pipeline on a small Connect Four board: SL policy, RL policy, value net, PUCT.

Silver et al. 2016, "Mastering the game of Go with deep neural networks and tree search", Nature 529,
484-489 (main text and Methods), with the search expert of a game far smaller than Go standing in for
the human games:

1. **SL policy network** ``p_sigma``: behaviour cloning (:class:`imitation.BehaviorCloning`,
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

:func:`run_alphago` runs the stages in turn (:func:`train_sl_policy`, :func:`train_rl_policy`,
:func:`train_value_net`, :func:`play_matches`); the networks, players, matches and the training
step of each stage are in :mod:`pipelines.alphago_players` and re-exported here.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
import torch
from torch import nn

from imitation.bc import BCConfig, BehaviorCloning
from imitation.demonstrations import Demonstrations
from mbpg.checkpoint import atomic_write, save_checkpoint
from mbpg.results import write_csv
from pipelines.alphago_players import (
    Actor,
    BoardPolicy,
    BoardValueNet,
    MatchResult,
    _NetPlayer,
    _policy_actor,
    _SearchPlayer,
    expert_demonstrations,
    fit_value,
    mirror_demonstrations,
    mirror_positions,
    play_batch,
    policy_match,
    reinforce_step,
    sequential_match,
    value_positions,
)
from planners.games import ConnectFour
from planners.mcts import MCTS, MCTSConfig

__all__ = [
    "NET_PLAY",
    "QUICK_BUDGET",
    "Actor",
    "AlphaGoConfig",
    "AlphaGoJob",
    "AlphaGoResult",
    "BoardPolicy",
    "BoardValueNet",
    "MatchResult",
    "RLStage",
    "SLStage",
    "ValueStage",
    "_policy_actor",
    "alphago_job",
    "expert_demonstrations",
    "fit_value",
    "mirror_demonstrations",
    "mirror_positions",
    "play_batch",
    "play_matches",
    "policy_match",
    "reinforce_step",
    "run_alphago",
    "run_alphago_seeds",
    "sequential_match",
    "train_rl_policy",
    "train_sl_policy",
    "train_value_net",
    "value_positions",
]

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


# -- the pipeline -------------------------------------------------------------------------------------


def _init(factory: Callable[[], nn.Module], seed: int) -> nn.Module:
    # Initialisation draws from torch's global generator; fork it so the caller's stream is untouched.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return factory()


class SLStage(NamedTuple):
    """What :func:`train_sl_policy` gives: the SL net, the expert's games, the BC metrics and the
    SL net's NLL of the expert's moves in the held-out games (NaN without any)."""

    policy: BoardPolicy
    demos: Demonstrations
    metrics: Any
    heldout_nll: float


class RLStage(NamedTuple):
    """What :func:`train_rl_policy` gives: the RL net, the evaluated iterations with its win rate
    against the SL net (and its standard error) there, and the REINFORCE loss of every iteration."""

    policy: BoardPolicy
    iterations: list[int]
    win_rate: list[float]
    win_rate_se: list[float]
    loss: list[float]


class ValueStage(NamedTuple):
    """What :func:`train_value_net` gives: the value net, its train and validation MSE per epoch
    and the outcomes it was fitted to."""

    net: BoardValueNet
    train_loss: list[float]
    validation_loss: list[float]
    targets: np.ndarray


def train_sl_policy(
    game: ConnectFour, cfg: AlphaGoConfig, *, expert_seed: int, init_seed: int, bar: Any
) -> SLStage:
    """Stage 1: the SL policy by behaviour cloning of the UCT expert's games (the last
    ``heldout_fraction`` of them held out); ``bar`` (a tqdm bar) advances once per expert game."""
    demos = expert_demonstrations(
        game,
        games=cfg.expert_games,
        simulations=cfg.expert_simulations,
        sample_plies=cfg.expert_sample_plies,
        seed=expert_seed,
        on_game=lambda: bar.update(1),
    )
    bar.set_description("behaviour cloning")
    held = max(1, round(cfg.heldout_fraction * cfg.expert_games)) if cfg.heldout_fraction > 0 else 0
    held = min(held, cfg.expert_games - 1)
    train_demos = demos.slice(slice(0, cfg.expert_games - held))
    if cfg.mirror:
        train_demos = mirror_demonstrations(game, train_demos)
    sl = _init(lambda: BoardPolicy(game, hidden_sizes=cfg.hidden_sizes), init_seed)
    bc = BehaviorCloning(
        sl,
        BCConfig(learning_rate=cfg.bc_learning_rate, epochs=cfg.bc_epochs, batch_size=64, seed=init_seed),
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
    return SLStage(sl, demos, bc_metrics, heldout_nll)


def train_rl_policy(
    game: ConnectFour, cfg: AlphaGoConfig, sl: BoardPolicy, *, seed: int, bar: Any
) -> RLStage:
    """Stage 2: the RL policy, from the SL net, by REINFORCE against a pool of its earlier versions
    (one added every ``pool_every`` iterations), evaluated against the SL net every ``eval_every``;
    ``bar`` advances once per iteration."""
    bar.set_description("REINFORCE self-play")
    rl = copy.deepcopy(sl)
    pool = [copy.deepcopy(sl)]
    opt = torch.optim.Adam(rl.parameters(), lr=cfg.rl_learning_rate)
    gen = torch.Generator().manual_seed(seed)
    rng = np.random.default_rng(seed)
    eval_gen = torch.Generator().manual_seed(seed + 1)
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
    return RLStage(rl, rl_iters, rl_wr, rl_se, rl_loss)


def train_value_net(
    game: ConnectFour,
    cfg: AlphaGoConfig,
    sl: BoardPolicy,
    rl: BoardPolicy,
    *,
    seed: int,
    init_seed: int,
    bar: Any,
) -> ValueStage:
    """Stage 3: the value network, fitted on one position per self-play game (:func:`value_positions`);
    ``bar`` advances once."""
    bar.set_description("value network")
    v_obs, v_z = value_positions(
        game,
        sl,
        rl,
        games=cfg.value_games,
        rng=np.random.default_rng(seed),
        generator=torch.Generator().manual_seed(seed),
    )
    value = _init(lambda: BoardValueNet(game, hidden_sizes=cfg.hidden_sizes), init_seed)
    v_train, v_val = fit_value(
        value,
        v_obs,
        v_z,
        epochs=cfg.value_epochs,
        learning_rate=cfg.value_learning_rate,
        generator=torch.Generator().manual_seed(seed + 1),
        mirror=game if cfg.mirror else None,
    )
    value.eval()
    bar.update(1)
    return ValueStage(value, v_train, v_val, v_z)


def play_matches(
    game: ConnectFour,
    cfg: AlphaGoConfig,
    sl: BoardPolicy,
    rl: BoardPolicy,
    value: BoardValueNet,
    *,
    seed: int,
    bar: Any,
) -> list[MatchResult]:
    """Stage 4: the final matches. PUCT (priors from the ``prior`` net, leaf values mixed with
    ``mixing``) against UCT with random rollouts, then with each of ``ablation_mixings``, PUCT against
    the SL and RL nets (each of ``net_play``), and last the RL net against the SL net; ``bar``
    advances once per game of the search matches and is closed before the nets' own matches."""
    s_match = seed
    prior = sl if cfg.prior == "sl" else rl

    def puct_label(lam: float) -> str:
        # lambda = 1 never calls the value net, lambda = 0 runs no rollouts.
        leaf = {0.0: "value", 1.0: "rollouts"}.get(float(lam), "value + rollouts")
        return f"PUCT-{cfg.simulations} ({cfg.prior.upper()} prior, {leaf}, lambda={lam:g})"

    puct_name = puct_label(cfg.mixing)
    uct_name = f"UCT-{cfg.simulations} (random rollouts)"
    tick = lambda: bar.update(1)  # noqa: E731

    def make_puct(seed: int, lam: float = cfg.mixing) -> _SearchPlayer:
        return _SearchPlayer(
            MCTS(
                game,
                MCTSConfig(
                    num_simulations=cfg.simulations,
                    mode="puct",
                    exploration=cfg.puct_exploration,
                    mixing=lam,
                    seed=s_match,
                ),
                prior_policy=prior,
                value_fn=value,
            )
        )

    def make_uct(seed: int) -> _SearchPlayer:
        return _SearchPlayer(MCTS(game, MCTSConfig(num_simulations=cfg.simulations, seed=seed)))

    bar.set_description("PUCT vs UCT")
    matches = [
        sequential_match(
            game,
            make_puct,
            make_uct,
            cfg.match_games,
            seed=s_match,
            names=(puct_name, uct_name),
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
                names=(puct_label(lam), uct_name),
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
    return matches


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
    sl = train_sl_policy(game, cfg, expert_seed=s_expert, init_seed=s_init, bar=bar)
    rl = train_rl_policy(game, cfg, sl.policy, seed=s_rl, bar=bar)
    value = train_value_net(game, cfg, sl.policy, rl.policy, seed=s_value, init_seed=s_init + 1, bar=bar)
    matches = play_matches(game, cfg, sl.policy, rl.policy, value.net, seed=s_match, bar=bar)
    result = AlphaGoResult(
        config=cfg,
        sl_policy=sl.policy,
        rl_policy=rl.policy,
        value_net=value.net,
        matches=matches,
        bc_train_loss=list(sl.metrics.train_loss),
        bc_validation_loss=list(sl.metrics.validation_loss),
        rl_iterations=rl.iterations,
        rl_win_rate=rl.win_rate,
        rl_win_rate_se=rl.win_rate_se,
        rl_loss=rl.loss,
        value_train_loss=value.train_loss,
        value_validation_loss=value.validation_loss,
        value_target_variance=float(np.var(value.targets)),
        bc_heldout_nll=sl.heldout_nll,
        expert_transitions=len(sl.demos),
        value_positions=len(value.targets),
    )
    result.paths = _write(out, result, game)
    return result


# -- output -------------------------------------------------------------------------------------------


def _csv(path: Path, header: Sequence[str], rows: Sequence[Sequence[Any]]) -> Path:
    return write_csv(path, rows, header)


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
        write_csv(Path(out_dir) / "win_rates.csv", rows)
    if failures:
        raise JobsFailed(failures, rows)
    return rows
