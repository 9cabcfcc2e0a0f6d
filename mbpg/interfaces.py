"""The shared contracts: policies, dynamics models, learners and planners.

Everything in the library meets through these few names:

* :class:`Policy` — anything that acts on numpy observations (learners' policies, planners, experts).
* :class:`StochasticPolicy` — a torch module with ``distribution(obs)``; ``log_prob`` and
  ``entropy`` follow from the distribution.
* :class:`DeterministicPolicy` — a torch module mapping observations to actions (for DPG).
* :class:`DynamicsModel` — batched one-step prediction; optional capabilities are methods that are
  present or not (see :func:`capabilities`).
* :class:`Learner` and :class:`Planner`.
"""

from __future__ import annotations

import abc
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

import numpy as np
import torch
from gymnasium import spaces
from torch import nn

from mbpg.spaces import (
    SUPPORTED_ACTION_SPACES,
    SUPPORTED_OBSERVATION_SPACES,
    check_space,
    flat_dim,
    obs_to_tensor,
)

if TYPE_CHECKING:  # pragma: no cover
    import gymnasium as gym

    from mbpg.results import PlanResult, TrainResult


@runtime_checkable
class Policy(Protocol):
    """Anything that acts.

    ``act(obs)`` takes one observation (shape ``observation_space.shape``) and returns one action,
    or a batch ``[B, *shape]`` and returns ``[B, *action_shape]``. Numpy in, numpy out.
    """

    observation_space: spaces.Space
    action_space: spaces.Space

    def act(self, obs: Any, *, deterministic: bool = False) -> np.ndarray: ...

    def reset(self) -> None:
        """Clear internal state (a planner's warm start); a no-op for memoryless policies."""
        ...


class _TorchPolicy(nn.Module):
    """Plumbing shared by the torch policies: spaces, numpy <-> torch at the boundary, batching."""

    def __init__(self, observation_space: spaces.Space, action_space: spaces.Space) -> None:
        super().__init__()
        check_space(observation_space, name="observation_space", allowed=SUPPORTED_OBSERVATION_SPACES)
        check_space(action_space, name="action_space", allowed=SUPPORTED_ACTION_SPACES)
        self.observation_space = observation_space
        self.action_space = action_space
        self.obs_dim = flat_dim(observation_space)
        # Optional running normalisation of observations (mbpg.normalization), inside the policy so
        # that it is saved with it and every user of the policy sees what training saw.
        self.obs_normalizer: nn.Module | None = None

    def features(self, obs: Any) -> torch.Tensor:
        """Observations (numpy or torch, single or batched) as a float tensor ``[B, obs_dim]``.

        Idempotent: features ``[B, obs_dim]`` pass through (cast to the policy's dtype), so
        ``mode``/``sample``/``distribution`` accept what :meth:`act` hands them. For a Discrete
        space that means a 2-d tensor ``[B, n]`` is taken as one-hot rows, a 1-d one as indices.
        """
        if (
            isinstance(obs, torch.Tensor)
            and isinstance(self.observation_space, spaces.Discrete)
            and obs.ndim == 2
            and obs.shape[-1] == self.obs_dim
        ):
            return obs.to(self._dtype())
        x = obs_to_tensor(self.observation_space, obs, dtype=self._dtype())[0]
        return x if self.obs_normalizer is None else self.obs_normalizer(x)

    def _dtype(self) -> torch.dtype:
        # Cached: walking the parameters on every call cost more than the forward pass of a small
        # policy in a rollout step. ``_apply`` (behind .to(), .double(), ...) clears the cache.
        dtype = self.__dict__.get("_param_dtype")
        if dtype is None:
            dtype = self.__dict__["_param_dtype"] = next(self.parameters(), torch.empty(0)).dtype
        return dtype

    def _apply(self, fn: Any, recurse: bool = True) -> Any:
        self.__dict__.pop("_param_dtype", None)
        return super()._apply(fn, recurse)

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def _act_input(self, obs: Any) -> tuple[torch.Tensor, bool]:
        """What :meth:`act` was given as a float tensor ``[B, obs_dim]`` and whether it was batched.

        ``act`` is where observations enter from outside, so numpy and torch input alike are
        checked by :func:`~mbpg.spaces.check_observation` (shape, real and finite values, a
        Discrete space's range), each error naming ``obs``.
        """
        if isinstance(obs, torch.Tensor):
            obs = obs.detach().cpu()
            obs = (obs.float() if obs.dtype == torch.bfloat16 else obs).numpy()
        return obs_to_tensor(self.observation_space, obs, dtype=self._dtype())

    def to_numpy_action(self, action: torch.Tensor, batched: bool) -> np.ndarray:
        """Torch actions `[B, ...]` as numpy in the action space's dtype (one if not `batched`)."""
        out = action.detach().cpu().numpy()
        if isinstance(self.action_space, spaces.Discrete):
            out = out.astype(np.int64) + self.action_space.start
        else:
            out = out.astype(self.action_space.dtype).reshape((-1, *self.action_space.shape))
        return out if batched else out[0]


class StochasticPolicy(_TorchPolicy, abc.ABC):
    """A torch policy with an action distribution.

    Subclasses implement :meth:`distribution` for a batch ``[B, obs_dim]`` of features; actions
    of a Box space have shape ``[B, act_dim]`` in the distribution (``log_prob`` sums over
    action dimensions), actions of a Discrete space are integer indices ``[B]`` from 0.
    """

    @abc.abstractmethod
    def distribution(self, obs: Any) -> torch.distributions.Distribution:
        """Action distribution for observations ``obs`` (numpy or torch; single or ``[B, ...]``)."""

    def log_prob(self, obs: Any, actions: torch.Tensor) -> torch.Tensor:
        """``log pi(a | s)`` summed over action dimensions: ``[B]``."""
        return self.distribution(obs).log_prob(actions)

    def entropy(self, obs: Any) -> torch.Tensor:
        """Entropy of the action distribution at each observation: ``[B]``."""
        return self.distribution(obs).entropy()

    @abc.abstractmethod
    def mode(self, obs: Any) -> torch.Tensor:
        """The most likely action (mean of a Gaussian, argmax of a categorical): ``[B, ...]``."""

    def act(
        self, obs: Any, *, deterministic: bool = False, generator: torch.Generator | None = None
    ) -> np.ndarray:
        """Sample an action (or take the mode when ``deterministic``) for numpy observations.

        ``obs``: one observation or a batch ``[B, ...]``, numpy or torch, checked as it comes in (a
        NaN, a complex value or a wrong shape raises ``ValueError`` naming ``obs``). ``generator``
        makes sampling reproducible; without it torch's global generator is used.
        """
        x, batched = self._act_input(obs)
        with torch.no_grad():
            action = self.mode(x) if deterministic else self.sample(x, generator=generator)
        return self.to_numpy_action(action, batched)

    @abc.abstractmethod
    def sample(self, obs: Any, *, generator: torch.Generator | None = None) -> torch.Tensor:
        """Draw actions for a batch of observations with ``generator``: ``[B, ...]``."""

    def sample_and_log_prob(
        self, obs: Any, *, generator: torch.Generator | None = None
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(actions, log_prob [B])``: what a rollout needs per step. Policies override this to
        share one forward pass; the default takes two."""
        actions = self.sample(obs, generator=generator)
        return actions, self.log_prob(obs, actions)


class DeterministicPolicy(_TorchPolicy, abc.ABC):
    """A torch policy ``a = mu(s)``: ``forward(obs [B, obs_dim]) -> actions [B, act_dim]``."""

    @abc.abstractmethod
    def forward(self, obs: torch.Tensor) -> torch.Tensor: ...

    def act(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """The action ``mu(obs)`` as numpy; ``deterministic`` is accepted for the Policy contract.

        ``obs`` (numpy or torch, one or a batch) is checked as in :meth:`StochasticPolicy.act`.
        """
        x, batched = self._act_input(obs)
        with torch.no_grad():
            action = self.forward(x)
        return self.to_numpy_action(action, batched)


@runtime_checkable
class DynamicsModel(Protocol):
    """Batched one-step prediction on states.

    ``step(state [B, state_dim], action [B, act_dim]) -> next_state [B, state_dim]``, numpy in and
    numpy out, or torch in and torch out. Optional capabilities, present or not
    (see :func:`capabilities`):

    * ``reward(state, action, next_state) -> [B]`` where the reward is known;
    * ``linearize(state, action) -> (A, B)``;
    * ``casadi_step(x, u)`` — a symbolic casadi expression, for MPC;
    * ``torch_step(state, action)`` — differentiable, for backpropagation through the model;
    * ``fit(transitions) -> FitMetrics`` and ``predict(state, action) -> (mean, var)``;
    * ``observe(state) -> obs`` and ``state_from_obs(obs) -> state``;
    * ``rollout(states [B, n], actions [B, H, m]) -> next states [B, H, n]`` — a whole horizon of a
      batch in one call (the MuJoCo simulator's), which the sampling planners use when present.
    """

    state_dim: int
    action_dim: int

    def step(self, state: Any, action: Any) -> Any: ...


OPTIONAL_MODEL_CAPABILITIES = (
    "reward",
    "linearize",
    "casadi_step",
    "torch_step",
    "fit",
    "predict",
    "observe",
    "state_from_obs",
    "rollout",
)


def capabilities(model: Any) -> frozenset[str]:
    """The optional :class:`DynamicsModel` capabilities that ``model`` has."""
    return frozenset(c for c in OPTIONAL_MODEL_CAPABILITIES if callable(getattr(model, c, None)))


@runtime_checkable
class Learner(Protocol):
    """Improves a policy from experience.

    ``policy`` is a :class:`Policy` at any time, so a learner can be evaluated mid-run.
    ``callback(learner, metrics)`` is called after every update; returning ``False`` stops training
    (:class:`mbpg.learners.base.EvalCallback` evaluates on a separate environment every so many
    steps). ``load(path, config=...)`` refuses by default a checkpoint written with another config
    (``config="checkpoint"`` takes the checkpoint's, ``"current"`` keeps the learner's).
    ``logger`` (:class:`mbpg.logger.Logger`) writes the same scalars after every update for every
    learner: CSV, and TensorBoard where it is installed.
    """

    @property
    def policy(self) -> Policy: ...

    def learn(
        self,
        env: gym.Env | str,
        *,
        total_steps: int,
        callback: Any = None,
        progress: bool = True,
        checkpoint_dir: str | Path | None = None,
        checkpoint_every: int | None = None,
        resume: bool = False,
        logger: Any = None,
    ) -> TrainResult: ...

    def save(self, path: str | Path) -> None: ...

    def load(self, path: str | Path, *, config: str = "check") -> None: ...


@runtime_checkable
class Planner(Policy, Protocol):
    """Plans with a model: ``plan(obs) -> PlanResult``; ``act(obs)`` is the first planned action."""

    def plan(self, obs: Any) -> PlanResult: ...
