"""Monte-Carlo tree search: UCT, PUCT (AlphaGo/AlphaZero) and progressive widening, as a Planner.

Each simulation walks the tree from the root (*selection*), adds one node (*expansion*), estimates
its value (*simulation*: a rollout, a value function, or a mix) and adds the return to every edge
on its path (*backup*).

* UCT (Kocsis & Szepesvari 2006, "Bandit based Monte-Carlo planning", ECML; UCB1 of Auer et al.
  2002): select ``argmax_a Q(s, a) + c sqrt(ln N(s) / N(s, a))``, each untried action first (in
  random order); leaves are valued by random (or policy) rollouts.
* PUCT (Silver et al. 2016, Nature 529, "Mastering the game of Go", Methods eq. 5; Silver et al.
  2017/2018, AlphaZero): select ``argmax_a Q(s, a) + c P(s, a) sqrt(1 + N(s)) / (1 + N(s, a))``
  with priors ``P`` from a policy network (uniform without one) and ``Q = 0`` for untried actions;
  ``1 + N(s)`` counts the node's own evaluation, as the AlphaZero pseudocode does. Leaves are valued
  ``V = (1 - lambda) v(s) + lambda z`` (AlphaGo's mixing of the value network ``v`` with a rollout
  return ``z``; AlphaZero: ``lambda = 0``). Dirichlet noise at the root,
  ``P <- (1 - eps) P + eps Dir(alpha)``, explores in self-play. The visit distribution
  ``N(s0, a) / N(s0)`` is the improved policy target a learner is trained on; acting samples
  ``N^(1/tau)`` (temperature ``tau``; ``tau = 0`` plays the most visited action).
* Progressive widening for continuous actions (Coulom 2007, "Computing Elo ratings of move
  patterns", ICGA J. 30; Couetoux et al. 2011, "Continuous upper confidence trees", LION 5): a node
  visited ``n`` times has at most ``ceil(k n^alpha)`` children; before each selection at a node a
  new action is sampled (from a policy with a Box action space, or uniformly in the box) while it
  has fewer. Children are then chosen by the rule above with uniform priors.
* Two-player zero-sum games use negamax values: a node's value is from the perspective of the player
  to move there, and a child where the other player moves contributes ``-V``:
  ``G = r + discount * (+-) G_child``.
* Values may be min-max normalised over the tree for the selection rule (MuZero, Schrittwieser et
  al. 2020, Appendix B) when rewards are not in [-1, 1] (``MCTSConfig(normalize_values=True)``).

Search model protocol (what ``MCTS(model)`` needs; :class:`planners.games.ConnectFour` has it all):

* ``step(state, action) -> (next_state, reward, done)``, deterministic. The reward goes to the
  player who moved. A non-finite reward means the model diverged (adapters report a non-finite or
  exploding next state this way).
* Discrete actions: ``num_actions`` and ``legal_actions(state)`` -> indices in
  ``[0, num_actions)``, none when the state is terminal. Continuous actions: ``action_space`` (a
  Box) and ``sample_action(state, rng) -> [m]`` (uniform in the box); progressive widening is used.
* Optional: ``discount`` (default 1; ``MCTSConfig(discount=)`` overrides); ``to_play(state) -> int``
  (present: a two-player zero-sum game with negamax backup); ``observation(state)`` (what the prior
  policy, rollout policy and value function see, e.g. the canonical board of the player to move;
  required with any of them); ``state_from_obs(obs)`` (used by ``plan``/``act``; without it the
  observation is the state); ``state_vector(state) -> [n]`` (fills ``PlanResult.states``);
  ``observation_space`` and ``action_space`` (the Policy's spaces).

:class:`DiscreteModelSearch` and :class:`ContinuousModelSearch` adapt any single-agent
:class:`~mbpg.interfaces.DynamicsModel` with a ``reward`` (a list of candidate action vectors, or a
Box of actions).

Divergence: a transition with a non-finite reward prunes its edge (the model is deterministic, so
it would diverge again) and the simulation is discarded; a node whose edges are all pruned prunes
the edge into it. A rollout that meets a non-finite reward is cut there and its simulation is
discarded (nothing is backed up). Both are counted in ``SearchResult.diverged``; no NaN is ever
backed up. A value function or prior policy that returns NaN raises ``ValueError`` (a broken
network is an error, not a model divergence).

Randomness (tie-breaking, rollouts, Dirichlet noise, widening samples, acting with a temperature)
comes from one seeded ``numpy.random.Generator``: the same seed gives the same searches.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from mbpg.interfaces import StochasticPolicy
from mbpg.results import PlanResult
from planners._config import (
    Configured,
    check_choice,
    check_integers,
    check_number,
    check_seed,
    finite_number,
    positive_int,
)
from planners.search_models import ContinuousModelSearch, DiscreteModelSearch

MODES = ("uct", "puct")

__all__ = [
    "MCTS",
    "MCTSConfig",
    "ContinuousModelSearch",
    "DiscreteModelSearch",
    "Node",
    "SearchResult",
    "visit_policy",
]


def visit_policy(visit_counts: np.ndarray, temperature: float) -> np.ndarray:
    """``pi(a) ~ N(a)^(1 / temperature)``: ``[A]``, summing to 1. Temperature 0 is the argmax
    (one-hot at the first most visited action; :class:`SearchResult.policy` breaks ties by Q)."""
    n = np.asarray(visit_counts, dtype=np.float64)
    if n.ndim != 1 or n.size == 0 or (n < 0).any() or n.sum() <= 0:
        raise ValueError(f"visit_counts: expected non-negative counts with a positive sum, got {n}")
    t = finite_number(temperature, name="temperature", low=0.0)
    if t == 0.0:
        out = np.zeros_like(n)
        out[int(np.argmax(n))] = 1.0
        return out
    # Powers of counts / max keep N^(1/t) finite for small t.
    p = (n / n.max()) ** (1.0 / t)
    return p / p.sum()


@dataclass(frozen=True)
class SearchResult:
    """What one :meth:`MCTS.search` found at the root.

    Discrete models: arrays are ``[A]`` over all ``num_actions`` (illegal actions have 0 visits);
    continuous models: ``[K]`` over the root's sampled children ``actions [K, m]``.

    * ``visit_counts`` — ``N(s0, a)``, int64;
    * ``policy_target`` — ``N(s0, a) / sum N``: the improved policy (AlphaZero's target, temperature 1);
    * ``value`` — the root's mean backed-up return, from the perspective of the player to move;
    * ``q_values`` — mean backed-up return per root action; NaN where never backed up (unvisited,
      illegal or pruned): a marker, never an input to the search;
    * ``prior`` — root priors used by selection (after Dirichlet noise; uniform for UCT);
    * ``best_action`` — the most visited action (ties: higher Q, then lower index);
    * ``principal_variation`` — actions along the most visited path, ``best_action`` first;
    * ``simulations`` — simulations backed up; ``diverged`` — simulations discarded by divergence;
    * ``tree_depth`` — the deepest node reached; ``num_nodes`` — nodes in the tree.
    """

    visit_counts: np.ndarray
    policy_target: np.ndarray
    value: float
    q_values: np.ndarray
    prior: np.ndarray
    best_action: Any
    actions: np.ndarray
    principal_variation: tuple = ()
    simulations: int = 0
    diverged: int = 0
    tree_depth: int = 0
    num_nodes: int = 0
    search_time: float = float("nan")
    success: bool = True
    status: str = "ok"

    def policy(self, temperature: float) -> np.ndarray:
        """``N^(1/temperature)`` normalised; temperature 0 is one-hot at ``best_action``."""
        if finite_number(temperature, name="temperature", low=0.0) == 0.0:
            out = np.zeros(len(self.visit_counts))
            out[self.best_index] = 1.0
            return out
        return visit_policy(self.visit_counts, temperature)

    @property
    def best_index(self) -> int:
        """Index of ``best_action`` in the arrays (the action itself for discrete models)."""
        if self.actions.ndim == 1:
            return int(self.best_action)
        return int(np.flatnonzero((self.actions == self.best_action).all(-1))[0])


@dataclass(eq=False)
class Node:
    """A tree node; its edges (one per legal or sampled action) are parallel arrays.

    ``N [K]`` visits, ``W [K]`` summed returns (``Q = W / N``), ``R [K]`` rewards of the transitions,
    ``P [K]`` priors, ``alive [K]`` False for pruned (diverged) edges, ``children [K]``.
    """

    state: Any
    depth: int
    terminal: bool
    player: int
    actions: Any
    P: np.ndarray
    N: np.ndarray = field(init=False)
    W: np.ndarray = field(init=False)
    R: np.ndarray = field(init=False)
    alive: np.ndarray = field(init=False)
    children: list = field(init=False)

    def __post_init__(self) -> None:
        k = len(self.P)
        self.N, self.W, self.R = np.zeros(k), np.zeros(k), np.zeros(k)
        self.alive = np.ones(k, dtype=bool)
        self.children = [None] * k

    @property
    def visits(self) -> int:
        return int(self.N.sum())

    def add_edge(self, action: Any, prior: float) -> None:
        """Progressive widening: one more child action."""
        self.actions.append(action)
        self.P, self.N = np.append(self.P, prior), np.append(self.N, 0.0)
        self.W, self.R = np.append(self.W, 0.0), np.append(self.R, 0.0)
        self.alive = np.append(self.alive, True)
        self.children.append(None)


@dataclass(frozen=True)
class MCTSConfig:
    """Tuning of :class:`MCTS`: the search budget, the selection rule, the leaf values, the root
    noise, progressive widening and the seed (the model and the networks are given to :class:`MCTS`)."""

    num_simulations: int = 100
    """Simulations per search."""
    mode: str = "uct"
    """``"uct"`` (UCB1) or ``"puct"`` (priors; AlphaZero's rule)."""
    exploration: float | None = None
    """``c`` of the selection rule (None: sqrt(2) for UCT, 1.25 for PUCT)."""
    discount: float | None = None
    """In [0, 1]; None: ``model.discount`` (default 1). With discount 0 no rollouts are run."""
    max_depth: int | None = None
    """Planning horizon: nodes this deep are leaves of value 0 (None: none)."""
    rollout_depth: int = 100
    """Steps of each rollout at most (also cut at ``max_depth``)."""
    mixing: float | None = None
    """AlphaGo's ``lambda`` in ``(1 - lambda) v + lambda z``, in [0, 1] (None: 0 with a value_fn, no
    rollouts; 1 without, rollouts only)."""
    dirichlet_alpha: float | None = None
    """Root noise ``(1 - eps) P + eps Dir(alpha)``, > 0 (None: no noise); PUCT on discrete models."""
    dirichlet_epsilon: float = 0.25
    """``eps`` of the root noise, in [0, 1]."""
    temperature: float = 0.0
    """``tau`` of ``act`` (samples ``N^(1/tau)``; 0 plays the most visited action)."""
    widening_k: float = 1.0
    """``k`` of progressive widening ``ceil(k n^alpha)`` (continuous models), > 0."""
    widening_alpha: float = 0.5
    """``alpha`` of progressive widening, in [0, 1]."""
    normalize_values: bool = False
    """Min-max normalize Q over the tree in the selection rule (MuZero)."""
    seed: int | None = None
    """Seed of tie-breaking, rollouts, noise, widening and acting (None: fresh entropy)."""

    def __post_init__(self) -> None:
        check_integers(self, "num_simulations", "rollout_depth")
        check_integers(self, "max_depth", allow_none=True)
        check_choice(self, "mode", MODES)
        check_number(self, "exploration", low=0.0, allow_none=True)
        check_number(self, "discount", low=0.0, high=1.0, allow_none=True)
        check_number(self, "mixing", low=0.0, high=1.0, allow_none=True)
        check_number(self, "dirichlet_alpha", low=0.0, open_low=True, allow_none=True)
        check_number(self, "dirichlet_epsilon", low=0.0, high=1.0)
        check_number(self, "temperature", low=0.0)
        check_number(self, "widening_k", low=0.0, open_low=True)
        check_number(self, "widening_alpha", low=0.0, high=1.0)
        check_seed(self)
        if self.dirichlet_alpha is not None and self.mode != "puct":
            raise ValueError(
                f"MCTSConfig.dirichlet_alpha: root noise perturbs PUCT priors; expected mode='puct', got "
                f"mode={self.mode!r}"
            )


class MCTS(Configured):
    """Monte-Carlo tree search over a search model (see the module docstring), usable as a Planner.

    Args:
        model: a search model: a game (:class:`planners.games.ConnectFour`), a
            :class:`DiscreteModelSearch` or a :class:`ContinuousModelSearch`.
        config: :class:`MCTSConfig` (None: its defaults).
        rollout_policy: ``"random"`` (uniform over legal actions) or a StochasticPolicy over Discrete
            actions, fed ``model.observation(state)``; its probabilities are masked to legal actions.
        prior_policy: PUCT priors: a StochasticPolicy over Discrete actions (its ``distribution``'s
            ``probs``, masked to legal actions and renormalized); ``None``: uniform.
        value_fn: leaf values ``V(obs [B, ...]) -> [B]`` (torch or numpy), from the perspective of
            the player to move, e.g. :class:`mbpg.learners.critics.ValueNetwork`.
        widening_policy: a StochasticPolicy with a Box action space to sample new children from
            (clipped to the box); ``None``: ``model.sample_action`` (uniform).
        observation_space: the Policy's observation space (default the model's).
        action_space: the Policy's action space (default the model's).
    """

    config_class = MCTSConfig

    def __init__(
        self,
        model: Any,
        config: MCTSConfig | None = None,
        *,
        rollout_policy: Any = "random",
        prior_policy: StochasticPolicy | None = None,
        value_fn: Any = None,
        widening_policy: StochasticPolicy | None = None,
        observation_space: spaces.Space | None = None,
        action_space: spaces.Space | None = None,
    ) -> None:
        config = self.checked_config(config)
        self.config = config
        self.model = model
        if not callable(getattr(model, "step", None)):
            raise TypeError(f"model: expected a search model with step(state, action), got {model!r}")
        self.continuous = not callable(getattr(model, "legal_actions", None))
        if self.continuous and not callable(getattr(model, "sample_action", None)):
            raise TypeError(
                f"model: expected legal_actions(state) (discrete actions) or sample_action(state, rng) "
                f"(continuous actions, progressive widening), {type(model).__name__} has neither"
            )
        if not self.continuous:
            self.num_actions = positive_int(getattr(model, "num_actions", None), name="model.num_actions")
        self.num_simulations, self.mode = config.num_simulations, config.mode
        default_c = math.sqrt(2.0) if config.mode == "uct" else 1.25
        self.exploration = float(default_c if config.exploration is None else config.exploration)
        model_discount = getattr(model, "discount", 1.0) if config.discount is None else config.discount
        self.discount = finite_number(model_discount, name="model.discount", low=0.0, high=1.0)
        self.max_depth, self.rollout_depth = config.max_depth, config.rollout_depth
        self._to_play = getattr(model, "to_play", None) if callable(getattr(model, "to_play", None)) else None
        self._observation = getattr(model, "observation", None)
        self._init_networks(rollout_policy, prior_policy, value_fn, widening_policy)
        self.dirichlet_alpha = None if config.dirichlet_alpha is None else float(config.dirichlet_alpha)
        if self.dirichlet_alpha is not None and self.continuous:
            raise ValueError(
                "MCTSConfig.dirichlet_alpha: root noise needs a discrete-action model (legal_actions)"
            )
        self.dirichlet_epsilon = float(config.dirichlet_epsilon)
        self.temperature = float(config.temperature)
        self.widening_k, self.widening_alpha = float(config.widening_k), float(config.widening_alpha)
        self.normalize_values = bool(config.normalize_values)
        self.observation_space = observation_space or getattr(model, "observation_space", None)
        self.action_space = action_space or getattr(model, "action_space", None)
        if self.observation_space is None or self.action_space is None:
            raise ValueError("observation_space, action_space: the model has none; pass them")
        self.rng = np.random.default_rng(config.seed)
        self.last_root: Node | None = None
        self._lo, self._hi = math.inf, -math.inf

    def _init_networks(
        self, rollout_policy: Any, prior_policy: Any, value_fn: Any, widening_policy: Any
    ) -> None:
        """Checks the policies and the value function against the model and the config."""
        for name, pol in (("rollout_policy", rollout_policy), ("prior_policy", prior_policy)):
            if pol is None or (name == "rollout_policy" and pol == "random"):
                continue
            if not isinstance(pol, StochasticPolicy) or not isinstance(pol.action_space, spaces.Discrete):
                raise TypeError(f"{name}: expected a StochasticPolicy over Discrete actions, got {pol!r}")
            if self.continuous:
                raise TypeError(f"{name}: a policy over Discrete actions needs a model with legal_actions")
            self._require_observation(name)
        if rollout_policy is None:
            raise ValueError("rollout_policy: expected 'random' or a StochasticPolicy, got None")
        self.rollout_policy = None if rollout_policy == "random" else rollout_policy
        if prior_policy is not None and self.mode != "puct":
            raise ValueError(
                "prior_policy: priors are used by mode='puct' only; pass MCTSConfig(mode='puct')"
            )
        self.prior_policy = prior_policy
        if value_fn is not None:
            if not callable(value_fn):
                raise TypeError(f"value_fn: expected a callable obs [B, ...] -> [B], got {value_fn!r}")
            self._require_observation("value_fn")
        self.value_fn = value_fn
        mixing = self.config.mixing
        self.mixing = float((0.0 if value_fn is not None else 1.0) if mixing is None else mixing)
        if value_fn is None and self.mixing != 1.0:
            raise ValueError(
                f"MCTSConfig.mixing: without a value_fn leaves are valued by rollouts only (1.0), "
                f"got {mixing!r}"
            )
        if widening_policy is not None:
            if not self.continuous:
                raise ValueError("widening_policy: progressive widening is for continuous-action models")
            if not isinstance(widening_policy, StochasticPolicy) or not isinstance(
                widening_policy.action_space, spaces.Box
            ):
                raise TypeError(
                    f"widening_policy: expected a StochasticPolicy with a Box action space, "
                    f"got {widening_policy!r}"
                )
            self._require_observation("widening_policy")
        self.widening_policy = widening_policy

    def _require_observation(self, name: str) -> None:
        if not callable(getattr(self.model, "observation", None)):
            raise TypeError(
                f"{name}: needs the model's observation(state) to feed it; "
                f"{type(self.model).__name__} has none"
            )

    # -- Planner interface -------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the last tree (the random generator continues)."""
        self.last_root = None

    def state_of(self, obs: Any) -> Any:
        from_obs = getattr(self.model, "state_from_obs", None)
        return from_obs(obs) if callable(from_obs) else obs

    def plan(self, obs: Any) -> PlanResult:
        """Search from the state ``obs`` shows.

        ``actions``: the principal variation (``[H]`` action indices for discrete models,
        ``[H, m]`` for continuous ones); ``states``: ``[H + 1, n]`` along it where the model has
        ``state_vector`` (the adapters), else an empty ``[0, 0]`` array (game states are not
        vectors); ``cost``: minus the root value.
        """
        return self._plan_result(self.search(self.state_of(obs)))

    def _plan_result(self, res: SearchResult) -> PlanResult:
        pv = list(res.principal_variation)
        if self.continuous:
            actions = np.asarray(pv, dtype=np.float64).reshape(len(pv), -1)
        else:
            actions = np.asarray(pv, dtype=np.int64)
        states = np.empty((0, 0))
        vec = getattr(self.model, "state_vector", None)
        if callable(vec) and self.last_root is not None:
            path, node = [vec(self.last_root.state)], self.last_root
            for i in self._pv_edges(node):
                node = node.children[i]
                path.append(vec(node.state))
            states = np.stack([np.asarray(s, dtype=np.float64) for s in path])
        return PlanResult(
            actions=actions,
            states=states,
            cost=-res.value if res.success else float("nan"),
            success=res.success,
            status=res.status,
            solve_time=res.search_time,
        )

    def act(self, obs: Any, *, deterministic: bool = False) -> Any:
        """The action for the state ``obs`` shows (one, or a batch along the leading axis).

        ``deterministic``: the most visited action; otherwise a sample of ``N^(1/temperature)``
        (with the default temperature 0 also the most visited action). For a game the observation
        determines the state (``model.state_from_obs``); to act from an environment's exact state
        use ``search(env.unwrapped.state)``. Discrete models return action indices.
        """
        shape = getattr(self.observation_space, "shape", None)
        o = np.asarray(obs)
        if shape is not None and o.ndim == len(shape) + 1 and o.shape[1:] == shape:
            return np.stack([self._act_one(r, deterministic) for r in o])
        return self._act_one(o, deterministic)

    def _act_one(self, obs: Any, deterministic: bool) -> Any:
        res = self.search(self.state_of(obs))
        if not res.success and res.simulations == 0:
            raise ValueError(f"obs: no action to take ({res.status})")
        if deterministic or self.temperature == 0.0:
            return np.asarray(res.best_action)
        i = int(self.rng.choice(len(res.visit_counts), p=res.policy(self.temperature)))
        return np.asarray(res.actions[i])

    # -- search ------------------------------------------------------------------------------------

    def search(self, state: Any, *, num_simulations: int | None = None) -> SearchResult:
        """Run ``num_simulations`` (default the planner's) simulations from ``state``."""
        sims = (
            self.num_simulations
            if num_simulations is None
            else positive_int(num_simulations, name="num_simulations")
        )
        start = time.perf_counter()
        self._lo, self._hi = math.inf, -math.inf
        self._diverged = 0
        self._max_depth_seen = 0
        self._nodes = 0
        root = self._new_node(state, depth=0, done=False)
        self.last_root = root
        if root.terminal:
            return self._result(root, 0, start, "the state is terminal: no action to search")
        if self.dirichlet_alpha is not None and self.dirichlet_epsilon > 0 and len(root.P) > 0:
            noise = self.rng.dirichlet(np.full(len(root.P), self.dirichlet_alpha))
            root.P = (1 - self.dirichlet_epsilon) * root.P + self.dirichlet_epsilon * noise
        done = 0
        for _ in range(sims):
            done += self._simulate(root)
            if not root.alive.any() and not self.continuous:
                break
        if done == 0:
            return self._result(root, 0, start, f"every simulation diverged ({self._diverged} of {sims})")
        return self._result(root, done, start, "")

    def _new_node(self, state: Any, *, depth: int, done: bool) -> Node:
        self._nodes += 1
        self._max_depth_seen = max(self._max_depth_seen, depth)
        player = self._to_play(state) if self._to_play is not None else 0
        if self.continuous:
            return Node(state, depth, bool(done), player, [], np.zeros(0))
        legal = [] if done else list(self.model.legal_actions(state))
        actions = np.asarray(legal, dtype=np.int64)
        if not legal:
            return Node(state, depth, True, player, actions, np.zeros(0))
        if self.prior_policy is not None:
            prior = self._policy_probs(self.prior_policy, state, actions, name="prior_policy")
        else:
            prior = np.full(len(actions), 1.0 / len(actions))
        return Node(state, depth, False, player, actions, prior)

    def _policy_probs(
        self, policy: StochasticPolicy, state: Any, legal: np.ndarray, *, name: str
    ) -> np.ndarray:
        obs = np.asarray(self.model.observation(state))[None]
        with torch.no_grad():
            probs = policy.distribution(obs).probs[0].double().cpu().numpy()
        p = probs[legal]
        total = p.sum()
        if not (np.isfinite(p).all() and total > 0):
            raise ValueError(
                f"{name}: expected finite probabilities with mass on a legal action, got {probs}"
            )
        return p / total

    def _value(self, state: Any) -> float:
        obs = np.asarray(self.model.observation(state))[None]
        with torch.no_grad():
            v = self.value_fn(obs)
        v = float(
            np.asarray(
                v.detach().cpu().numpy() if isinstance(v, torch.Tensor) else v, dtype=np.float64
            ).reshape(-1)[0]
        )
        if not math.isfinite(v):
            raise ValueError(f"value_fn: returned {v} for a state; expected a finite value")
        return v

    def _widen(self, node: Node) -> None:
        allowed = math.ceil(self.widening_k * (node.visits + 1) ** self.widening_alpha)
        while len(node.actions) < allowed:
            if self.widening_policy is not None:
                gen = torch.Generator().manual_seed(int(self.rng.integers(2**63)))
                obs = np.asarray(self.model.observation(node.state))[None]
                with torch.no_grad():
                    a = self.widening_policy.sample(obs, generator=gen)[0].double().cpu().numpy()
                a = self.model.clip_action(a) if callable(getattr(self.model, "clip_action", None)) else a
            else:
                a = np.asarray(self.model.sample_action(node.state, self.rng), dtype=np.float64)
            node.add_edge(a, 0.0)
            node.P = np.full(len(node.actions), 1.0 / len(node.actions))

    def _normalized_q(self, node: Node) -> np.ndarray:
        N = node.N
        q = np.divide(node.W, N, out=np.zeros_like(node.W), where=N > 0)
        if self.normalize_values and self._hi > self._lo:
            q = np.where(N > 0, (q - self._lo) / (self._hi - self._lo), 0.0)
        return q

    def _select(self, node: Node) -> int:
        """The edge to follow, or -1 when every edge is pruned."""
        alive = node.alive
        if not alive.any():
            return -1
        N, c = node.N, self.exploration
        if self.mode == "uct":
            untried = np.flatnonzero(alive & (N == 0))
            if untried.size:
                return int(untried[self.rng.integers(untried.size)])
            score = self._normalized_q(node) + c * np.sqrt(math.log(N.sum()) / np.maximum(N, 1.0))
        else:
            score = self._normalized_q(node) + c * node.P * math.sqrt(1.0 + N.sum()) / (1.0 + N)
        score = np.where(alive, score, -np.inf)
        best = np.flatnonzero(score == score.max())
        return int(best[0] if best.size == 1 else best[self.rng.integers(best.size)])

    def _prune(self, path: list[tuple[Node, int]]) -> None:
        """Prune the last edge of ``path``, and upwards every edge into a node left with none."""
        while path:
            node, i = path.pop()
            node.alive[i] = False
            # A widening node can still grow new children, so it stays alive.
            if node.alive.any() or self.continuous:
                return

    def _simulate(self, root: Node) -> int:
        """One simulation; 1 if it was backed up, 0 if divergence discarded it."""
        path: list[tuple[Node, int]] = []
        node = root
        while True:
            if node.terminal or (self.max_depth is not None and node.depth >= self.max_depth):
                value = 0.0
                break
            if self.continuous:
                self._widen(node)
            i = self._select(node)
            if i < 0:
                self._diverged += 1
                self._prune(path)
                return 0
            path.append((node, i))
            child = node.children[i]
            if child is not None:
                node = child
                continue
            action = node.actions[i] if self.continuous else int(node.actions[i])
            nxt, reward, done = self.model.step(node.state, action)
            if not math.isfinite(reward):
                self._diverged += 1
                self._prune(path)
                return 0
            node.R[i] = reward
            child = node.children[i] = self._new_node(nxt, depth=node.depth + 1, done=done)
            value = self._evaluate(child)
            if value is None:
                self._diverged += 1
                return 0
            break
        self._backup(path, value)
        return 1

    def _evaluate(self, leaf: Node) -> float | None:
        """Value of a new leaf from its mover's perspective; ``None`` if its rollout diverged."""
        if leaf.terminal or (self.max_depth is not None and leaf.depth >= self.max_depth):
            return 0.0
        if self.discount == 0.0:
            return 0.0  # nothing beyond the first reward counts
        v = self._value(leaf.state) if self.value_fn is not None and self.mixing < 1.0 else 0.0
        if self.mixing == 0.0:
            return v
        z = self._rollout(leaf)
        if z is None:
            return None
        return (1.0 - self.mixing) * v + self.mixing * z

    def _rollout(self, leaf: Node) -> float | None:
        steps = self.rollout_depth
        if self.max_depth is not None:
            steps = min(steps, self.max_depth - leaf.depth)
        model, to_play, g = self.model, self._to_play, self.discount
        state, player = leaf.state, leaf.player
        total, weight = 0.0, 1.0
        uniforms = self.rng.random(steps)
        for t in range(steps):
            if self.continuous:
                action = model.sample_action(state, self.rng)
            else:
                legal = model.legal_actions(state)
                if not legal:
                    break
                if self.rollout_policy is None:
                    action = legal[int(uniforms[t] * len(legal))]
                else:
                    p = self._policy_probs(
                        self.rollout_policy, state, np.asarray(legal), name="rollout_policy"
                    )
                    action = legal[
                        min(int(np.searchsorted(np.cumsum(p), uniforms[t], side="right")), len(legal) - 1)
                    ]
            mover = to_play(state) if to_play is not None else player
            state, reward, done = model.step(state, action)
            if not math.isfinite(reward):
                return None  # cut: a diverged rollout is discarded, never backed up
            total += weight * (reward if mover == player else -reward)
            weight *= g
            if done:
                break
        return total

    def _backup(self, path: list[tuple[Node, int]], value: float) -> None:
        g = value  # from the perspective of the player to move at the last child
        for node, i in reversed(path):
            child = node.children[i]
            g = node.R[i] + self.discount * (g if child.player == node.player else -g)
            node.N[i] += 1.0
            node.W[i] += g
            q = node.W[i] / node.N[i]
            self._lo, self._hi = min(self._lo, q), max(self._hi, q)

    # -- results -----------------------------------------------------------------------------------

    def _best_edge(self, node: Node) -> int:
        """Most visited edge; ties: higher Q, then the first."""
        N = node.N
        if N.size == 0 or N.max() <= 0:
            return -1
        q = np.divide(node.W, N, out=np.full_like(node.W, -np.inf), where=N > 0)
        tied = np.flatnonzero(N == N.max())
        return int(tied[np.argmax(q[tied])])

    def _pv_edges(self, node: Node) -> list[int]:
        edges = []
        while node is not None:
            i = self._best_edge(node)
            if i < 0:
                break
            edges.append(i)
            node = node.children[i]
        return edges

    def _result(self, root: Node, simulations: int, start: float, failure: str) -> SearchResult:
        k = len(root.N)
        q_edges = np.divide(root.W, root.N, out=np.full(k, np.nan), where=root.N > 0)
        if self.continuous:
            actions = np.asarray(root.actions, dtype=np.float64).reshape(k, -1)
            counts, q, prior = root.N.astype(np.int64), q_edges, root.P.copy()
        else:
            actions = np.arange(self.num_actions)
            counts = np.zeros(self.num_actions, dtype=np.int64)
            q, prior = np.full(self.num_actions, np.nan), np.zeros(self.num_actions)
            counts[root.actions] = root.N.astype(np.int64)
            q[root.actions] = q_edges
            prior[root.actions] = root.P
        total = counts.sum()
        pv_edges, pv, node = self._pv_edges(root), [], root
        for i in pv_edges:
            pv.append(node.actions[i] if self.continuous else int(node.actions[i]))
            node = node.children[i]
        success = not failure
        if success:
            best = pv[0]
            status = (
                f"ok: {simulations} simulations, depth {self._max_depth_seen}, {self._nodes} nodes, "
                f"{self._diverged} diverged"
            )
        else:
            # Fallback: the first edge still alive, else the first legal action (said in the status).
            alive = np.flatnonzero(root.alive)
            j = int(alive[0]) if alive.size else 0
            best = None if k == 0 else (root.actions[j] if self.continuous else int(root.actions[j]))
            status = failure if k == 0 else f"{failure}; fallback: action {best!r}"
        return SearchResult(
            visit_counts=counts,
            policy_target=counts / total if total > 0 else np.zeros(len(counts)),
            value=float(root.W.sum() / total) if total > 0 else float("nan"),
            q_values=q,
            prior=prior,
            best_action=best,
            actions=actions,
            principal_variation=tuple(pv),
            simulations=simulations,
            diverged=self._diverged,
            tree_depth=self._max_depth_seen,
            num_nodes=self._nodes,
            search_time=time.perf_counter() - start,
            success=success,
            status=status,
        )
