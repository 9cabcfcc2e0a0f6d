"""Terms added to a learner's policy loss: anchors towards a frozen policy, behaviour cloning.

A learner that takes ``loss_terms=(...)`` (:class:`~mbpg.learners.PPO`, :class:`~mbpg.learners.A2C`,
:class:`~mbpg.learners.TRPO`, :class:`~mbpg.learners.DDPG`, :class:`~mbpg.learners.TD3`) adds the
value of every term to the loss its policy minimises, where the algorithm forms that loss (each
minibatch of PPO, the one gradient step of A2C, the surrogate of TRPO, each actor step of
DDPG/TD3). A term sees a :class:`LossContext` of the minibatch, returns a scalar tensor, and the
gradient reaches the policy through autograd. The learner

* calls :meth:`LossTerm.bind` once at construction (the term refuses a learner or policy it does
  not fit, naming itself and what does not fit);
* calls :meth:`LossTerm.after_update` after every update of the policy the term took part in (once
  per ``update`` for PPO, A2C and TRPO; after every actor step for DDPG/TD3): a decay lives there;
* logs the term's mean value over the update as ``loss_term/<name>`` and its :meth:`LossTerm.metrics`
  as ``loss_term/<name>/<key>``;
* keeps :meth:`LossTerm.state_dict` in its checkpoint (plain data and tensors only: checkpoints are
  read with ``torch.load(weights_only=True)``) and refuses a checkpoint whose terms differ.

The terms here are the imitate-then-refine pulls towards a policy cloned from demonstrations:

* :class:`KLAnchor`: ``beta_k E_s[KL(pi_anchor(.|s) || pi(.|s))]`` for stochastic policies. This
  is the reverse of the KL-control penalty ``KL(pi || prior)`` of Jaques et al. 2019 ("Way
  off-policy batch deep reinforcement learning of implicit human preferences in dialog"): up to the
  anchor's entropy it is the policy's cross-entropy on the anchor's actions, so its gradient is
  behaviour cloning on the anchor and the policy must keep covering what the anchor does;
* :class:`SquaredDistanceAnchor`: the deterministic counterpart for DDPG/TD3, scaled as TD3+BC
  (Fujimoto & Gu 2021, "A minimalist approach to offline reinforcement learning", Eq. 3);
* :class:`BehaviorCloningTerm`: behaviour cloning on a minibatch of demonstrations, the augmented
  loss of DAPG (Rajeswaran et al. 2018, "Learning complex dexterous manipulation with deep
  reinforcement learning and demonstrations", Eq. 6) for stochastic policies and TD3+BC's
  squared error for deterministic ones.

Each weight decays geometrically, ``beta_k = coef * decay^k`` after ``k`` calls of ``after_update``,
so the pull fades as the learner's own signal takes over (``decay=1``: constant).
"""

from __future__ import annotations

import abc
import copy
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from mbpg.interfaces import DeterministicPolicy, StochasticPolicy
from mbpg.policies.tanh import TanhNormal

# What each kind of learner puts into its LossContext (a learner's ``loss_context_fields``).
STOCHASTIC_FIELDS = ("distribution",)
DPG_FIELDS = ("actions", "q_values")


@dataclass(frozen=True)
class LossContext:
    """What a :class:`LossTerm` may use, for one minibatch of the learner's policy loss.

    Attributes:
        policy: the learner's policy (the one being trained; gradients flow into it).
        obs: the minibatch's observations ``[B, *obs_shape]`` (``[B]`` for a Discrete space) as a
            torch tensor, exactly as the learner passes them to the policy in its loss: the
            environment's observations, not features. Observation normalisation in this library
            lives inside the policy (:func:`mbpg.normalization.attach_observation_normalizer`, e.g.
            PPO's ``normalize_observation``), so ``policy.distribution(obs)`` / ``policy(obs)``
            apply it: ``distribution`` and ``actions`` below are the policy's outputs on the
            normalised inputs, while a term's own networks (a frozen anchor) receive ``obs`` as the
            environment produced them and apply their own normaliser, if any.
        distribution: ``policy.distribution(obs)`` with its graph (stochastic learners: PPO, A2C,
            TRPO); None for the others.
        actions: ``mu(obs) [B, act_dim]`` with its graph (deterministic policy-gradient learners:
            DDPG, TD3); None for the others.
        q_values: the critic's ``Q(s, mu(s)) [B]`` on the minibatch (DDPG, TD3: the first critic,
            the one the actor ascends); None for the others. Detach it for a scale.
        update: the learner's completed updates when the loss is formed (``learner.iteration``: 0
            during the first).
    """

    policy: Any
    obs: torch.Tensor
    distribution: torch.distributions.Distribution | None = None
    actions: torch.Tensor | None = None
    q_values: torch.Tensor | None = None
    update: int = 0


class LossTerm(abc.ABC):
    """A scalar added to a learner's policy loss (minimised); see the module docstring.

    Subclasses set :attr:`name` (unique among a learner's terms: it keys the logs and the
    checkpoint) and implement :meth:`__call__`; the other methods have do-nothing defaults.
    """

    name: str = "loss_term"

    @abc.abstractmethod
    def __call__(self, ctx: LossContext) -> torch.Tensor:
        """The term's value on the minibatch of ``ctx``: a 0-dim tensor, added to the loss."""

    def bind(self, learner: Any) -> None:  # noqa: B027 (a hook; default: nothing)
        """Check once, at the learner's construction, that the term fits ``learner`` (its
        ``policy``, its spaces, its ``loss_context_fields``); raise ``TypeError`` or ``ValueError``
        naming the term and what does not fit."""

    def after_update(self) -> None:  # noqa: B027 (a hook; default: nothing)
        """Called by the learner after every update of the policy the term took part in."""

    def state_dict(self) -> dict[str, Any]:
        """The term's state for a checkpoint: plain data and tensors only."""
        return {}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:  # noqa: B027 (a hook; default: nothing)
        """Restore what :meth:`state_dict` returned."""

    def metrics(self) -> dict[str, float]:
        """Figures to log with the update (as ``loss_term/<name>/<key>``)."""
        return {}

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r})"


class _DecayingTerm(LossTerm):
    """A term weighted by ``coef * decay^k`` after ``k`` calls of :meth:`after_update`."""

    def __init__(self, *, coef: float, decay: float, name: str) -> None:
        label = type(self).__name__
        for what, value in (("coef", coef), ("decay", decay)):
            if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
                raise TypeError(f"{label}: {what} expected a number, got {value!r}")
        if not (math.isfinite(coef) and coef >= 0):
            raise ValueError(f"{label}: coef expected a finite value >= 0, got {coef!r}")
        if not 0.0 <= decay <= 1.0:
            raise ValueError(f"{label}: decay expected a value in [0, 1], got {decay!r}")
        if not isinstance(name, str) or not name:
            raise ValueError(f"{label}: name expected a non-empty string, got {name!r}")
        self.name = name
        self.coef = float(coef)
        """The current weight ``coef_k``."""
        self.decay = float(decay)

    def after_update(self) -> None:
        self.coef *= self.decay

    def state_dict(self) -> dict[str, Any]:
        return {"coef": self.coef}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        _require_keys(self, state, ("coef",))
        self.coef = float(state["coef"])

    def metrics(self) -> dict[str, float]:
        return {"coef": self.coef}


def _require_keys(term: LossTerm, state: Mapping[str, Any], keys: tuple[str, ...]) -> None:
    missing = [k for k in keys if k not in state]
    if missing:
        raise ValueError(
            f"{type(term).__name__} {term.name!r}: the saved state lacks {missing}, got {sorted(state)}"
        )


def _require_fields(term: LossTerm, learner: Any, fields: tuple[str, ...], fits: str) -> None:
    offered = tuple(getattr(learner, "loss_context_fields", ()))
    if not set(fields) <= set(offered):
        raise TypeError(
            f"{type(term).__name__} {term.name!r}: needs a learner whose loss context has {list(fields)} "
            f"({fits}); {getattr(learner, 'name', type(learner).__name__)} offers {list(offered)}"
        )


def _same_spaces(term: LossTerm, policy: Any, other: Any, what: str) -> None:
    for space in ("observation_space", "action_space"):
        mine, theirs = getattr(policy, space), getattr(other, space)
        if mine != theirs:
            raise ValueError(
                f"{type(term).__name__} {term.name!r}: {what}.{space} {theirs} does not match the "
                f"policy's {space} {mine}"
            )


def _frozen(policy: Any) -> Any:
    copied = copy.deepcopy(policy)
    copied.requires_grad_(False)
    copied.eval()
    return copied


def _action_half_width(term: LossTerm, space: Any) -> torch.Tensor:
    if not isinstance(space, spaces.Box) or not np.all(np.isfinite(space.low) & np.isfinite(space.high)):
        raise TypeError(
            f"{type(term).__name__} {term.name!r}: needs a Box action space with finite bounds (the "
            f"distance is in units of the half-width), got {space!r}"
        )
    return torch.as_tensor((space.high - space.low).reshape(-1) / 2, dtype=torch.float64)


def _probe_observation(space: Any) -> Any:
    probe_space = copy.deepcopy(space)  # seeding a copy leaves the caller's space RNG alone
    probe_space.seed(0)
    return probe_space.sample()


def closed_form_kl(p: torch.distributions.Distribution, q: torch.distributions.Distribution) -> torch.Tensor:
    """``KL(p || q)`` per row ``[B]`` in closed form (``torch.distributions.kl_divergence``).

    Two tanh-squashed Gaussians on the same bounds share the squashing bijection, and a KL is
    invariant under a bijection, so theirs is the KL of the pre-tanh Gaussians (summed over action
    dimensions). A pair without a registered closed form raises ``NotImplementedError``.
    """
    if isinstance(p, TanhNormal) and isinstance(q, TanhNormal):
        return torch.distributions.kl_divergence(p.base, q.base).sum(-1)
    return torch.distributions.kl_divergence(p, q)


class _AnchorTerm(_DecayingTerm):
    """A decaying term towards a frozen copy of a policy, ``self.anchor``; the copy's weights and the
    current weight are its checkpointed state."""

    anchor: torch.nn.Module

    def state_dict(self) -> dict[str, Any]:
        return {"coef": self.coef, "anchor": self.anchor.state_dict()}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        _require_keys(self, state, ("coef", "anchor"))
        self.anchor.load_state_dict(state["anchor"])
        self.coef = float(state["coef"])


class KLAnchor(_AnchorTerm):
    """``coef_k * mean_s KL(pi_anchor(.|s) || pi(.|s))`` on the minibatch states, for stochastic
    policies (PPO, A2C, TRPO).

    Args:
        anchor_policy: a :class:`~mbpg.interfaces.StochasticPolicy` on the policy's spaces, of a
            family with a closed-form KL to the policy's (Gaussian to Gaussian — linear or MLP —,
            categorical to categorical, tanh-Gaussian to tanh-Gaussian). It is deep-copied and frozen
            here, so later changes to ``anchor_policy`` (training it further, a normaliser attached
            by the learner) do not reach the copy; the copy is checkpointed.
        coef: the initial weight ``coef_0 >= 0``.
        decay: ``coef_{k+1} = decay * coef_k`` after every update (in [0, 1]; 1: constant).
        name: the key of the logs and the checkpoint.

    The KL is closed-form (:func:`closed_form_kl`), averaged over the ``B`` rows of
    ``ctx.distribution``; the anchor's distribution is computed without a graph.
    """

    def __init__(
        self, anchor_policy: StochasticPolicy, *, coef: float, decay: float = 1.0, name: str = "kl_anchor"
    ) -> None:
        super().__init__(coef=coef, decay=decay, name=name)
        if not isinstance(anchor_policy, StochasticPolicy):
            raise TypeError(
                f"KLAnchor {name!r}: anchor_policy expected a StochasticPolicy (a distribution to take the "
                f"KL to), got {type(anchor_policy).__name__}"
            )
        self.anchor = _frozen(anchor_policy)

    def bind(self, learner: Any) -> None:
        _require_fields(self, learner, STOCHASTIC_FIELDS, "a stochastic-policy learner: PPO, A2C, TRPO")
        policy = learner.policy
        if not isinstance(policy, StochasticPolicy):
            raise TypeError(f"KLAnchor {self.name!r}: needs a StochasticPolicy, got {type(policy).__name__}")
        _same_spaces(self, policy, self.anchor, "anchor_policy")
        probe = _probe_observation(policy.observation_space)
        with torch.no_grad():
            try:
                closed_form_kl(self.anchor.distribution(probe), policy.distribution(probe))
            except NotImplementedError as exc:
                raise TypeError(
                    f"KLAnchor {self.name!r}: no closed-form KL from the action distribution of "
                    f"{type(self.anchor).__name__} (anchor_policy) to that of {type(policy).__name__} "
                    "(the policy); the anchor needs a policy of the same family"
                ) from exc

    def __call__(self, ctx: LossContext) -> torch.Tensor:
        with torch.no_grad():
            anchor = self.anchor.distribution(ctx.obs)
        return self.coef * closed_form_kl(anchor, ctx.distribution).mean()


class SquaredDistanceAnchor(_AnchorTerm):
    """``coef_k * mean|Q(s, mu(s))|.detach() * mean(((mu(s) - mu_anchor(s)) / h)^2)`` on the
    minibatch states, for deterministic policy-gradient learners (DDPG, TD3).

    ``h [act_dim]`` is the half-width of the action box, so the distance is in the units of
    actions scaled to [-1, 1]; the mean is over rows and action dimensions. The scale
    ``mean|Q|`` is TD3+BC's (Fujimoto & Gu 2021, Eq. 3: the actor maximises
    ``lambda Q - (pi(s) - a)^2`` with ``lambda = alpha / mean|Q|``; dividing by ``lambda`` gives
    ``-Q + mean|Q| / alpha * distance``, so ``coef = 1 / alpha``, e.g. 0.4 for their ``alpha =
    2.5``), which keeps the pull comparable to ``Q`` whatever the reward scale.

    Args:
        anchor_policy: a :class:`~mbpg.interfaces.DeterministicPolicy` on the policy's spaces;
            deep-copied and frozen here, and checkpointed.
        coef: the initial weight ``coef_0 >= 0``.
        decay: ``coef_{k+1} = decay * coef_k`` after every actor step (in [0, 1]; 1: constant).
        name: the key of the logs and the checkpoint.
    """

    def __init__(
        self,
        anchor_policy: DeterministicPolicy,
        *,
        coef: float,
        decay: float = 1.0,
        name: str = "squared_distance_anchor",
    ) -> None:
        super().__init__(coef=coef, decay=decay, name=name)
        if not isinstance(anchor_policy, DeterministicPolicy):
            raise TypeError(
                f"SquaredDistanceAnchor {name!r}: anchor_policy expected a DeterministicPolicy, "
                f"got {type(anchor_policy).__name__}"
            )
        self.anchor = _frozen(anchor_policy)
        self.half_width = _action_half_width(self, anchor_policy.action_space)

    def bind(self, learner: Any) -> None:
        _require_fields(self, learner, DPG_FIELDS, "a deterministic policy-gradient learner: DDPG, TD3")
        _same_spaces(self, learner.policy, self.anchor, "anchor_policy")

    def __call__(self, ctx: LossContext) -> torch.Tensor:
        with torch.no_grad():
            anchor_actions = self.anchor(ctx.obs)
        half = self.half_width.to(ctx.actions.dtype)
        distance = (((ctx.actions - anchor_actions) / half) ** 2).mean()
        return self.coef * ctx.q_values.detach().abs().mean() * distance


class BehaviorCloningTerm(_DecayingTerm):
    """Behaviour cloning on a minibatch of demonstrations, drawn anew at every call.

    Each call draws ``batch_size`` rows ``(s_d, a_d)`` uniformly with replacement from the
    demonstrations, with the term's own seeded generator, and returns

    * stochastic policies: ``coef_k * -mean log pi(a_d | s_d)``, the demonstration part of DAPG's
      augmented gradient (Rajeswaran et al. 2018, Eq. 6) with the constant weight ``coef_k`` in
      place of ``lambda_0 lambda_1^k max A``;
    * deterministic policies: ``coef_k * scale * mean(((mu(s_d) - a_d) / h)^2)`` (TD3+BC, Fujimoto &
      Gu 2021, Eq. 3), ``h`` the half-width of the action box and ``scale`` TD3+BC's
      ``mean|Q(s, mu(s))|.detach()`` on the learner's minibatch where the learner offers
      ``q_values`` (DDPG, TD3; as :class:`SquaredDistanceAnchor`), else 1.

    Args:
        demonstrations: an object with ``observations [N, *obs_shape]`` and ``actions [N, ...]``
            attributes (an ``imitation.Demonstrations``), or a pair of arrays ``(observations,
            actions)``. Box actions are ``[N, *act_shape]`` as the policy's distribution takes
            them; Discrete actions are indices ``[N]`` from 0 (as ``Demonstrations`` stores them).
            Copied into tensors here.
        coef: the initial weight ``coef_0 >= 0``.
        decay: ``coef_{k+1} = decay * coef_k`` after every update (in [0, 1]; 1: constant).
        batch_size: demonstration rows per call.
        seed: seeds the term's generator (its state is checkpointed, so a resumed run draws the
            same rows).
        name: the key of the logs and the checkpoint.
    """

    def __init__(
        self,
        demonstrations: Any,
        *,
        coef: float,
        decay: float = 1.0,
        batch_size: int = 256,
        seed: int,
        name: str = "behavior_cloning",
    ) -> None:
        super().__init__(coef=coef, decay=decay, name=name)
        label = f"BehaviorCloningTerm {name!r}"
        if isinstance(batch_size, bool) or not isinstance(batch_size, (int, np.integer)) or batch_size < 1:
            raise ValueError(f"{label}: batch_size expected a positive integer, got {batch_size!r}")
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
            raise TypeError(f"{label}: seed expected an integer, got {seed!r}")
        if hasattr(demonstrations, "observations") and hasattr(demonstrations, "actions"):
            obs, actions = demonstrations.observations, demonstrations.actions
        elif isinstance(demonstrations, (tuple, list)) and len(demonstrations) == 2:
            obs, actions = demonstrations
        else:
            raise TypeError(
                f"{label}: demonstrations expected an object with observations and actions (an "
                f"imitation.Demonstrations) or a pair (observations [N, n], actions [N, m]), "
                f"got {type(demonstrations).__name__}"
            )
        obs, actions = np.asarray(obs), np.asarray(actions)
        if obs.ndim < 1 or len(obs) == 0 or actions.ndim < 1 or len(actions) != len(obs):
            raise ValueError(
                f"{label}: demonstrations expected N >= 1 observations and as many actions, got "
                f"observations of shape {obs.shape} and actions of shape {actions.shape}"
            )
        for what, arr in (("observations", obs), ("actions", actions)):
            if not np.issubdtype(arr.dtype, np.number) or not np.all(np.isfinite(arr)):
                raise ValueError(
                    f"{label}: demonstrations' {what} expected finite numbers, got NaN, inf or {arr.dtype}"
                )
        self.observations = torch.as_tensor(obs)
        self.actions = torch.as_tensor(actions)
        self.batch_size = int(batch_size)
        self.generator = torch.Generator().manual_seed(int(seed))
        self._deterministic: bool | None = None
        self.half_width: torch.Tensor | None = None

    @property
    def num_demonstrations(self) -> int:
        """``N``, the demonstration rows."""
        return len(self.observations)

    def bind(self, learner: Any) -> None:
        policy = learner.policy
        label = f"BehaviorCloningTerm {self.name!r}"
        obs_space, act_space = policy.observation_space, policy.action_space
        if isinstance(obs_space, spaces.Discrete):
            obs_shape: tuple[int, ...] = ()
        else:
            obs_shape = tuple(obs_space.shape)
        if tuple(self.observations.shape[1:]) != obs_shape:
            raise ValueError(
                f"{label}: demonstrations' observations expected shape [N, {', '.join(map(str, obs_shape))}] "
                f"for the policy's {obs_space}, got {list(self.observations.shape)}"
            )
        if isinstance(act_space, spaces.Discrete):
            a = self.actions
            integral = not torch.is_floating_point(a) or bool(torch.all(a == a.round()))
            if a.ndim != 1 or not integral or bool((a < 0).any()) or bool((a >= act_space.n).any()):
                raise ValueError(
                    f"{label}: demonstrations' actions expected indices [N] in [0, {act_space.n}) for the "
                    f"policy's {act_space}, got shape {list(self.actions.shape)}"
                )
            self.actions = self.actions.to(torch.int64)
        else:
            act_shape = tuple(act_space.shape)
            if tuple(self.actions.shape[1:]) != act_shape:
                raise ValueError(
                    f"{label}: demonstrations' actions expected shape [N, {', '.join(map(str, act_shape))}] "
                    f"for the policy's {act_space}, got {list(self.actions.shape)}"
                )
        dtype = next(policy.parameters()).dtype
        if torch.is_floating_point(self.actions):
            self.actions = self.actions.to(dtype)
        if isinstance(policy, StochasticPolicy):
            _require_fields(self, learner, STOCHASTIC_FIELDS, "a stochastic-policy learner: PPO, A2C, TRPO")
            self._deterministic = False
        elif isinstance(policy, DeterministicPolicy):
            _require_fields(self, learner, ("actions",), "a deterministic policy-gradient learner: DDPG, TD3")
            self.half_width = _action_half_width(self, act_space).to(dtype)
            self._deterministic = True
        else:
            raise TypeError(
                f"{label}: needs a StochasticPolicy or a DeterministicPolicy, got {type(policy).__name__}"
            )

    def sample(self) -> tuple[torch.Tensor, torch.Tensor]:
        """One minibatch ``(observations [batch_size, ...], actions [batch_size, ...])`` of the
        demonstrations, drawn with the term's generator."""
        idx = torch.randint(self.num_demonstrations, (self.batch_size,), generator=self.generator)
        return self.observations[idx], self.actions[idx]

    def __call__(self, ctx: LossContext) -> torch.Tensor:
        if self._deterministic is None:
            raise RuntimeError(f"BehaviorCloningTerm {self.name!r}: used before bind(learner)")
        obs, actions = self.sample()
        if not self._deterministic:
            return self.coef * -ctx.policy.log_prob(obs, actions).mean()
        error = (((ctx.policy(obs) - actions) / self.half_width) ** 2).mean()
        scale = ctx.q_values.detach().abs().mean() if ctx.q_values is not None else 1.0
        return self.coef * scale * error

    def state_dict(self) -> dict[str, Any]:
        return {"coef": self.coef, "generator": self.generator.get_state(), "rows": self.num_demonstrations}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        _require_keys(self, state, ("coef", "generator", "rows"))
        if int(state["rows"]) != self.num_demonstrations:
            raise ValueError(
                f"BehaviorCloningTerm {self.name!r}: the saved state was drawn from {int(state['rows'])} "
                f"demonstration rows, this term has {self.num_demonstrations}"
            )
        self.generator.set_state(state["generator"])
        self.coef = float(state["coef"])
