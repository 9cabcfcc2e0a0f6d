"""Evaluating many parameter vectors of one policy at once, for the episode-based learners.

Episode-based policy search (policy-search lecture after Deisenroth, Neumann & Peters 2013,
"episode-based vs step-based"; finite differences, PGPE, NES) scores whole parameter vectors
``theta_i`` by the return of complete episodes. :class:`PopulationPolicy` acts with ``theta_i`` on
the observation of environment column ``i`` (``torch.func.vmap`` over ``functional_call``), so

    Sampler(env, num_envs=N, seed=s).sample(PopulationPolicy(policy, thetas), episodes=N * k)

runs ``k`` episodes of each of the ``N`` candidates in one vectorised rollout: the Sampler gives
every column a fixed quota of exactly ``k`` episodes (:mod:`mbpg.rollout`), and
:func:`column_returns` attributes each episode to its column from the batch's ``valid`` and
``dones`` masks.

Also here: :func:`require_parameter_policy`, the check of what the episode-based learners accept
(for two discrete actions, :class:`mbpg.policies.LinearThresholdPolicy` is the linear deterministic
policy the CartPole benchmark searches over).
"""

from __future__ import annotations

import abc
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.func import functional_call, vmap

from mbpg.interfaces import DeterministicPolicy, StochasticPolicy
from mbpg.learners.base import BatchLearner, check_finite, flat_parameters, set_flat_parameters
from mbpg.rollout import Batch, Sampler


def require_parameter_policy(policy: Any, name: str) -> None:
    """Refuse, naming what fits, a policy whose parameter vector does not define its actions.

    Episode-based learners explore in parameter space and act deterministically: a
    :class:`DeterministicPolicy`, or a :class:`StochasticPolicy` acted at its mode (mean of a
    Gaussian, argmax of a softmax). A learnable ``log_std`` does not change the mode, so searching
    over it would waste evaluations and drift at random: such a policy is refused.
    """
    fits = (
        "a DeterministicPolicy (LinearFeedbackPolicy, DeterministicMLPPolicy, LinearThresholdPolicy for "
        "Discrete(2) actions) or a StochasticPolicy acted at its mode without a learnable log_std "
        "(LinearGaussianPolicy(..., learn_std=False), SoftmaxPolicy)"
    )
    if not isinstance(policy, (DeterministicPolicy, StochasticPolicy)):
        raise TypeError(f"{name}: needs {fits}, got {type(policy).__name__}")
    names = [n for n, _ in policy.named_parameters()]
    if not names:
        raise TypeError(f"{name}: the policy {type(policy).__name__} has no parameters to search over")
    if isinstance(policy, StochasticPolicy) and any(n.split(".")[-1] == "log_std" for n in names):
        raise TypeError(
            f"{name}: {type(policy).__name__} has a learnable log_std, which does not change the mode "
            f"that episode-based learners act with; pass learn_std=False. What fits: {fits}"
        )


class _Act(nn.Module):
    # functional_call needs a module whose forward is the action map to evaluate.
    def __init__(self, policy: nn.Module) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if isinstance(self.policy, StochasticPolicy):
            return self.policy.mode(x)
        return self.policy(x)


class PopulationPolicy:
    """``policy`` with parameter vector ``parameters[i]`` acting in environment column ``i``.

    Args:
        policy: a torch policy (:class:`DeterministicPolicy`, or :class:`StochasticPolicy`, which
            acts at its mode: exploration is in parameter space). Its own parameters are untouched.
        parameters: ``[N, D]`` in the order of ``torch.nn.utils.parameters_to_vector``.

    ``act(obs [N, *obs_shape]) -> actions [N, *act_shape]`` (numpy); observations must come one per
    column, ``N`` of them. ``deterministic`` is accepted for the Policy contract: the population
    always acts deterministically.
    """

    def __init__(self, policy: nn.Module, parameters: torch.Tensor) -> None:
        if not isinstance(policy, (DeterministicPolicy, StochasticPolicy)):
            raise TypeError(
                f"policy: expected a DeterministicPolicy or StochasticPolicy, got {type(policy).__name__}"
            )
        named = list(policy.named_parameters())
        D = sum(p.numel() for _, p in named)
        parameters = torch.as_tensor(parameters)
        if parameters.ndim != 2 or parameters.shape[1] != D:
            raise ValueError(f"parameters: expected shape [N, {D}], got {tuple(parameters.shape)}")
        self.policy = policy
        self.observation_space = policy.observation_space
        self.action_space = policy.action_space
        self.num_candidates = parameters.shape[0]
        self._module = _Act(policy)
        # Split the flat rows [N, D] into the parameters' shapes [N, *shape], in vector order.
        self._params: dict[str, torch.Tensor] = {}
        offset = 0
        for n, p in named:
            chunk = parameters[:, offset : offset + p.numel()]
            self._params[f"policy.{n}"] = chunk.reshape(-1, *p.shape).to(p.dtype).detach()
            offset += p.numel()

        def one(params: dict[str, torch.Tensor], x: torch.Tensor) -> torch.Tensor:
            return functional_call(self._module, params, (x[None],), strict=False)[0]

        self._act = vmap(one, in_dims=(0, 0))

    def reset(self) -> None:
        """Stateless: nothing to reset."""

    def actions(self, obs: Any) -> torch.Tensor:
        """Torch actions ``[N, ...]``: row ``i`` from parameter vector ``i`` on ``obs[i]``."""
        x = self.policy.features(obs)  # [N, obs_dim], numpy input checked here
        if x.shape[0] != self.num_candidates:
            raise ValueError(
                f"obs: expected one observation per candidate ({self.num_candidates}), got {x.shape[0]}"
            )
        with torch.no_grad():
            return self._act(self._params, x)

    def act(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """Numpy actions ``[N, *act_shape]`` for ``obs [N, *obs_shape]``."""
        return self.policy.to_numpy_action(self.actions(obs), batched=True)


def column_returns(batch: Batch, episodes_per_column: int, *, discount: float = 1.0) -> np.ndarray:
    """Return of each episode, attributed to its environment column: ``[N, k]``, in order of ending.

    ``batch`` must come from ``Sampler(..., num_envs=N).sample(policy, episodes=N * k)``, which gives
    every column exactly ``k = episodes_per_column`` fresh episodes; an episode is the run of valid
    steps of a column up to and including a valid done. ``discount`` weighs step ``t`` of an
    episode (counted from its start) by ``discount ** t``.
    """
    T, N = batch.rewards.shape
    out = np.zeros((N, episodes_per_column))
    dones = batch.dones & batch.valid
    for n in range(N):
        if not batch.starts_fresh[n]:
            raise ValueError(
                f"batch: column {n} did not start at an episode's start (not an episodes= batch)"
            )
        valid = np.flatnonzero(batch.valid[:, n])
        ends = np.flatnonzero(dones[:, n])
        if len(ends) != episodes_per_column:
            raise ValueError(
                f"batch: column {n} holds {len(ends)} complete episodes, expected {episodes_per_column}; "
                f"sample with num_envs=N and episodes=N * {episodes_per_column}"
            )
        start = 0
        for j, end in enumerate(ends):
            steps = valid[(valid >= start) & (valid <= end)]
            out[n, j] = float((batch.rewards[steps, n] * discount ** np.arange(len(steps))).sum())
            start = end + 1
    return out


def evaluate_population(
    sampler: Sampler, policy: nn.Module, parameters: torch.Tensor, episodes_per_candidate: int
) -> Batch:
    """Run ``episodes_per_candidate`` episodes of each row of ``parameters [N, D]`` in one rollout.

    ``sampler`` must have ``N`` environments (candidate ``i`` runs in column ``i``).
    """
    if sampler.num_envs != parameters.shape[0]:
        raise ValueError(
            f"sampler: expected {parameters.shape[0]} environments (one per candidate), "
            f"got {sampler.num_envs}"
        )
    population = PopulationPolicy(policy, parameters)
    return sampler.sample(population, episodes=parameters.shape[0] * episodes_per_candidate)


def candidate_fitness(batch: Batch, episodes_per_candidate: int, *, discount: float = 1.0) -> np.ndarray:
    """Mean return of each candidate's episodes: ``[N]`` (see :func:`column_returns`)."""
    return column_returns(batch, episodes_per_candidate, discount=discount).mean(axis=1)


class EpisodeBasedLearner(BatchLearner):
    """The plumbing of the episode-based learners; subclasses write the maths.

    Each iteration :meth:`collect` reads ``theta`` (the policy's parameters, float64), asks
    :meth:`sample_candidates` for the parameter vectors ``[N, D]`` to score, and runs them in one
    rollout; :meth:`update` (the subclass) turns :meth:`fitness` into a step. Perturbations come
    from ``self.generator`` (seeded with ``config.seed``, checkpointed in ``extra_state``).
    The config provides ``seed``, ``episodes_per_candidate``, ``discount`` and ``num_envs = N``.
    """

    def __init__(self, policy: Any, config: Any) -> None:
        require_parameter_policy(policy, self.name)
        super().__init__(policy, config)
        self.generator = torch.Generator().manual_seed(int(config.seed))
        self._theta = flat_parameters(policy).double()
        self._candidates: torch.Tensor | None = None

    @abc.abstractmethod
    def sample_candidates(self) -> torch.Tensor:
        """The parameter vectors ``[N, D]`` (float64) to evaluate this iteration."""

    def collect(self, sampler: Sampler) -> Batch:
        self._theta = flat_parameters(self._policy).double()
        self._candidates = self.sample_candidates()
        return evaluate_population(
            sampler, self._policy, self._candidates, self.config.episodes_per_candidate
        )

    def fitness(self, batch: Batch) -> np.ndarray:
        """Mean return of each candidate ``[N]``; refuses non-finite returns before any change."""
        J = candidate_fitness(batch, self.config.episodes_per_candidate, discount=self.config.discount)
        check_finite(self.name, self.iteration, returns=J)
        return J

    def set_parameters(self, new: torch.Tensor) -> None:
        """Write ``new [D]`` into the policy, refusing a non-finite vector (parameters then unchanged)."""
        check_finite(self.name, self.iteration, parameters=new)
        set_flat_parameters(self._policy, new)

    def extra_state(self) -> dict[str, Any]:
        return {"generator": self.generator.get_state()}

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self.generator.set_state(state["generator"])
