"""Backpropagation through a differentiable model: analytic policy gradients over a short horizon.

PILCO (Deisenroth & Rasmussen 2011, "PILCO: a model-based and data-efficient approach to policy
search", ICML, Sec. 2.3) and SVG(inf) (Heess, Wayne, Silver, Lillicrap, Tassa & Erez 2015,
"Learning continuous control policies by stochastic value gradients", NeurIPS, SVG(inf)): the
``H``-step return from a start state ``s_0``,

    J(theta) = E[ sum_{t<H} gamma^t r(s_t, a_t, s_{t+1}) ],
    a_t = pi_theta(s_t, eps_t),   s_{t+1} = f(s_t, a_t),

is a differentiable function of the policy parameters when the model ``f``, the reward ``r`` and
the policy are (a stochastic policy through its reparameterisation ``a = mu(s) + sigma eps``, as
in SVG), so ``dJ/dtheta`` is computed exactly by backpropagating through the rolled-out chain
(backpropagation through time), averaged
over start states drawn from the real states visited so far (PILCO's and SVG's start
distribution is the data's).

The model is either known and differentiable (``torch_step``: :class:`mbpg.models.LinearModel`,
:class:`mbpg.models.PendulumModel`, ...; where it has ``state_from_obs``/``observe`` the rollout is
in its state and the policy and reward see observations) or a probabilistic
:class:`mbpg.models.EnsembleModel` on observations refitted on every real transition after each
batch (as :mod:`mbpg.learners.pets`), each imagined rollout following one member drawn at random
for its whole horizon (mean heads; trajectory sampling TS-infinity of PETS Sec. 4.3) so that the
policy is trained against the ensemble's disagreement rather than its average.

The reward is known and differentiable (``reward_fn(obs, action, next_obs)`` on torch tensors), or,
with ``reward_fn=None`` and a learned ensemble, learned with the dynamics (the ensemble predicts
``[x' - x, r]`` as one Gaussian, MBPO, Janner et al. 2019): the return then differentiates
through the mean reward predicted by the member that moves the rollout.

Optionally (``terminal_value=True``) the return is bootstrapped at the horizon with a learned
``gamma^H V(o_H)``, ``V`` regressed on those bootstrapped returns (as Dreamer's actor-critic,
Hafner et al. 2020, with lambda = 1). Guard: the gradient is clipped, and a non-finite return,
gradient or value loss restores the policy, the value and their optimisers to their state at the
start of the update before :class:`~mbpg.learners.base.NonFiniteUpdateError` is raised.

``learn(env, total_steps=...)`` counts real environment steps only; imagined steps are free.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from mbpg.checkpoint import numpy_generator_state, restore_numpy_generator
from mbpg.interfaces import DeterministicPolicy, StochasticPolicy
from mbpg.learners._model_based import (
    check_learned_heads,
    check_reward_fn,
    concat_transitions,
    enough_for_holdout,
    ensemble_from_config,
    refit_ensemble,
    transitions_from_state,
    transitions_state,
)
from mbpg.learners.base import (
    BatchLearner,
    NonFiniteUpdateError,
    check_finite,
    check_positive,
    check_seed,
    check_unit_interval,
)
from mbpg.models.learned import EnsembleModel, Transitions
from mbpg.rollout import Batch

_CFG = "BackpropThroughModelConfig"


@dataclass(frozen=True)
class BackpropThroughModelConfig:
    """Configuration of :class:`BackpropThroughModel`."""

    horizon: int = 30
    """Imagined steps ``H`` per rollout (the gradient's variance and the model's compounding error
    grow with it; SVG(inf) and PILCO roll out whole episodes on smooth models)."""
    discount: float = 0.99
    """``gamma`` of the imagined return."""
    rollouts: int = 64
    """Start states (imagined rollouts) per gradient step."""
    gradient_steps: int = 20
    """Policy gradient steps after each real batch (and each refit of a learned model)."""
    learning_rate: float = 3e-3
    """Adam step size of the policy."""
    max_grad_norm: float = 10.0
    """Clip the policy gradient to this Euclidean norm (backpropagation through time explodes
    easily: a chaotic or unstable closed loop multiplies Jacobians over the horizon)."""
    batch_steps: int = 200
    """Real steps per batch (one Pendulum-v1 episode)."""
    initial_steps: int = 0
    """Uniformly random real actions for the first ``initial_steps`` steps (needs finite action
    bounds); useful for a learned model, whose first fit then sees the whole action range."""
    exploration_std: float = 0.0
    """Gaussian noise added to a deterministic policy's real actions, as a fraction of the action
    half-range (clipped to the bounds); 0 acts with the policy itself. A stochastic policy explores
    by its own noise."""
    terminal_value: bool = False
    """Bootstrap the imagined return with a learned value ``gamma^H V(o_H)`` (a critic at the
    horizon, as in Dreamer: Hafner et al. 2020, with lambda = 1): ``V`` is an
    MLP regressed on the bootstrapped imagined returns of the start states after each gradient
    step, and the policy's gradient flows through ``V(o_H)`` too. Lets a short horizon see past its
    end. Off by default: on Pendulum-v1 it did not free the seeds stuck hanging at the bottom."""
    value_hidden_sizes: tuple[int, ...] = (64, 64)
    """Hidden layers (tanh) of the terminal value's MLP."""
    value_learning_rate: float = 1e-3
    """Adam step size of the terminal value."""
    fit_epochs: int = 50
    """Learned model only: most epochs per refit (early stopping on the holdout; weights warm-start)."""
    holdout_fraction: float = 0.1
    """Learned model only: share of the transitions held out for early stopping."""
    ensemble_size: int = 5
    """Learned model only: members of the ensemble."""
    hidden_sizes: tuple[int, ...] = (200, 200)
    """Learned model only: hidden layers of each member."""
    model_learning_rate: float = 1e-3
    """Learned model only: Adam step size of the ensemble."""
    model_batch_size: int = 64
    """Learned model only: minibatch per member per gradient step of the ensemble."""
    num_envs: int = 1
    """Parallel real environments."""
    seed: int = 0
    """Seeds the environments, the random actions, the start states, the members and the policy's
    noise in imagination, and the ensemble."""

    def __post_init__(self) -> None:
        check_positive(
            self,
            "horizon",
            "rollouts",
            "gradient_steps",
            "batch_steps",
            "fit_epochs",
            "ensemble_size",
            "model_batch_size",
            "num_envs",
            integer=True,
        )
        check_positive(self, "learning_rate", "max_grad_norm", "model_learning_rate", "value_learning_rate")
        for name in (
            "learning_rate",
            "max_grad_norm",
            "model_learning_rate",
            "value_learning_rate",
            "exploration_std",
        ):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value)):
                raise ValueError(f"{_CFG}.{name}: expected a finite number, got {value!r}")
        check_unit_interval(self, "discount")
        if self.exploration_std < 0:
            raise ValueError(f"{_CFG}.exploration_std: expected a value >= 0, got {self.exploration_std!r}")
        if isinstance(self.initial_steps, bool) or not isinstance(self.initial_steps, (int, np.integer)):
            raise ValueError(f"{_CFG}.initial_steps: expected an integer >= 0, got {self.initial_steps!r}")
        if self.initial_steps < 0:
            raise ValueError(f"{_CFG}.initial_steps: expected an integer >= 0, got {self.initial_steps!r}")
        if not 0.0 < self.holdout_fraction < 1.0:
            raise ValueError(
                "BackpropThroughModelConfig.holdout_fraction: expected a value in (0, 1), got "
                f"{self.holdout_fraction!r}"
            )
        sizes = tuple(self.hidden_sizes)
        if not sizes or any(
            isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1 for h in sizes
        ):
            raise ValueError(
                "BackpropThroughModelConfig.hidden_sizes: expected a non-empty tuple of positive integers, "
                f"got {self.hidden_sizes!r}"
            )
        object.__setattr__(self, "hidden_sizes", sizes)
        value_sizes = tuple(self.value_hidden_sizes)
        if any(isinstance(h, bool) or not isinstance(h, (int, np.integer)) or h < 1 for h in value_sizes):
            raise ValueError(
                f"{_CFG}.value_hidden_sizes: expected a tuple of positive integers, got "
                f"{self.value_hidden_sizes!r}"
            )
        object.__setattr__(self, "value_hidden_sizes", value_sizes)
        if not isinstance(self.terminal_value, bool):
            raise ValueError(f"{_CFG}.terminal_value: expected a bool, got {self.terminal_value!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"BackpropThroughModelConfig.seed: expected an integer, got {self.seed!r}")


def imagined_return(
    policy: Any,
    model: Any,
    reward_fn: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor] | None,
    start_obs: torch.Tensor,
    *,
    horizon: int,
    discount: float,
    generator: torch.Generator | None = None,
    members: torch.Tensor | None = None,
    terminal_value: Callable[[torch.Tensor], torch.Tensor] | None = None,
) -> torch.Tensor:
    """The discounted imagined return ``sum_{t<H} gamma^t r(o_t, a_t, o_{t+1})`` of each start:
    ``[B]``, plus ``gamma^H terminal_value(o_H)`` (``[B, 1]`` or ``[B]``) where one is given.

    Differentiable in the policy's parameters (and in ``start_obs``). ``model`` is a known model
    with ``torch_step(state, action)`` (its ``state_from_obs``/``observe`` map observations to its
    state and back where it has them) or a fitted :class:`EnsembleModel` on observations, row ``i``
    then following member ``members[i]`` (required). ``reward_fn(obs, action, next_obs) -> [B]``
    on torch tensors, or None for the ensemble's predicted mean reward of member ``members[i]``
    (an ensemble with ``predict_reward=True``). A :class:`StochasticPolicy` acts by its
    reparameterised ``sample(obs, generator=)``; a :class:`DeterministicPolicy` by ``forward``.
    """
    if not isinstance(horizon, (int, np.integer)) or isinstance(horizon, bool) or horizon < 1:
        raise ValueError(f"horizon: expected a positive integer, got {horizon!r}")
    ensemble = isinstance(model, EnsembleModel)
    if ensemble and members is None:
        raise ValueError("members: expected member indices [B] for an EnsembleModel, got None")
    if reward_fn is None and not (ensemble and model.predict_reward):
        raise ValueError(
            "reward_fn: expected a function (obs, action, next_obs) -> [B], or None with an EnsembleModel "
            f"built with predict_reward=True, got None with {type(model).__name__}"
            + (" (predict_reward=False)" if ensemble else "")
        )
    to_state = getattr(model, "state_from_obs", None) if not ensemble else None
    to_obs = getattr(model, "observe", None) if not ensemble else None
    state = to_state(start_obs) if to_state is not None else start_obs
    obs = to_obs(state) if to_obs is not None else state
    total = start_obs.new_zeros(start_obs.shape[0])
    weight = 1.0
    for _ in range(int(horizon)):
        if isinstance(policy, StochasticPolicy):
            action = policy.sample(obs, generator=generator)
        else:
            action = policy(obs)
        action = action.to(obs.dtype)
        if reward_fn is None:
            state, reward, _ = model.transition_members(state, action, members, sample=False)
            next_obs = state
        else:
            state = (
                model.step_members(state, action, members, sample=False)
                if ensemble
                else model.torch_step(state, action)
            )
            next_obs = to_obs(state) if to_obs is not None else state
            reward = reward_fn(obs, action, next_obs)
            if reward.shape != total.shape:
                raise ValueError(
                    f"reward_fn: expected rewards of shape {tuple(total.shape)}, got {tuple(reward.shape)}"
                )
        total = total + weight * reward
        weight *= discount
        obs = next_obs
    if terminal_value is not None:
        final = terminal_value(obs).reshape(-1)
        total = total + weight * final.to(total.dtype)
    return total


class _Behavior:
    """The real-world behaviour: uniformly random actions first, then the policy (a deterministic
    one plus Gaussian noise if configured), with the learner's seeded generators."""

    def __init__(self, learner: BackpropThroughModel) -> None:
        self.learner = learner
        self.observation_space = learner.policy.observation_space
        self.action_space = learner.policy.action_space

    def reset(self) -> None:
        """Stateless."""

    def act(self, obs: Any, *, deterministic: bool = False) -> np.ndarray:
        lr = self.learner
        pol = lr.policy
        if lr.total_steps < lr.config.initial_steps:
            size = (len(obs), *self.action_space.shape)
            return lr.rng.uniform(lr.low, lr.high, size=size).astype(self.action_space.dtype)
        if isinstance(pol, StochasticPolicy):
            return pol.act(obs, deterministic=deterministic, generator=lr.act_generator)
        action = pol.act(obs)
        if lr.config.exploration_std > 0 and not deterministic:
            scale = lr.config.exploration_std * (lr.high - lr.low) / 2
            action = np.clip(action + lr.rng.normal(size=action.shape) * scale, lr.low, lr.high)
        return np.asarray(action, dtype=self.action_space.dtype)


class BackpropThroughModel(BatchLearner):
    """Policy gradients by backpropagation through a known or learned differentiable model.

    Args:
        policy: a :class:`DeterministicPolicy` (``DeterministicMLPPolicy``, ``LinearFeedbackPolicy``)
            or a reparameterisable :class:`StochasticPolicy` with Box actions (``GaussianMLPPolicy``,
            ``TanhGaussianPolicy``, ``LinearGaussianPolicy``), on a 1-d Box observation space.
        reward_fn: the known differentiable reward ``reward_fn(obs [B, n], action [B, m], next_obs
            [B, n]) -> [B]`` on torch tensors (for Pendulum-v1
            :func:`mbpg.learners.pets.pendulum_observation_reward`; a known model's ``reward``); or
            None to learn it with a learned model (the ensemble's reward head).
        model: a known model with ``torch_step`` (and ``state_from_obs``/``observe`` if its state is
            not the observation); or an :class:`EnsembleModel` on the observations, refitted on the
            real transitions after every batch (with ``predict_reward=True`` for ``reward_fn=None``);
            or None for such an ensemble built from the config's model fields.
        config: :class:`BackpropThroughModelConfig`.
    """

    name = "BackpropThroughModel"
    config_class = BackpropThroughModelConfig

    def __init__(
        self,
        policy: Any,
        *,
        reward_fn: Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor] | None,
        model: Any = None,
        config: BackpropThroughModelConfig | None = None,
    ) -> None:
        config = self.checked_config(config)
        check_seed(config)  # before the seed makes any generator
        if not isinstance(policy, (DeterministicPolicy, StochasticPolicy)) or not isinstance(
            policy.action_space, spaces.Box
        ):
            raise TypeError(
                f"{self.name}: needs a DeterministicPolicy (DeterministicMLPPolicy, LinearFeedbackPolicy) "
                "or a reparameterised StochasticPolicy with Box actions (GaussianMLPPolicy, "
                f"TanhGaussianPolicy, LinearGaussianPolicy), got {type(policy).__name__}"
            )
        obs_space = policy.observation_space
        if not isinstance(obs_space, spaces.Box) or len(obs_space.shape) != 1:
            raise TypeError(
                f"{self.name}: expected a policy on a 1-d Box observation space, got {obs_space!r}"
            )
        check_reward_fn(reward_fn)
        act_space = policy.action_space
        self.low = act_space.low.astype(np.float64).reshape(-1)
        self.high = act_space.high.astype(np.float64).reshape(-1)
        if config.initial_steps > 0 and not np.all(np.isfinite(self.low) & np.isfinite(self.high)):
            raise ValueError(
                f"config.initial_steps={config.initial_steps}: random actions need finite action bounds, "
                f"got {act_space!r}"
            )
        if config.exploration_std > 0 and not np.all(np.isfinite(self.low) & np.isfinite(self.high)):
            raise ValueError(
                f"config.exploration_std={config.exploration_std}: the noise scale is a fraction of the "
                f"action half-range, which is infinite in {act_space!r}"
            )
        n, m = obs_space.shape[0], int(np.prod(act_space.shape))
        self.learned = model is None or isinstance(model, EnsembleModel)
        if reward_fn is None and not self.learned:
            raise TypeError(
                f"reward_fn: expected a differentiable function (obs, action, next_obs) -> [B] with the "
                f"known model {type(model).__name__} (None learns the reward, with a learned model only), "
                "got None"
            )
        if model is None:
            model = ensemble_from_config(config, n, m, predict_reward=reward_fn is None)
        elif isinstance(model, EnsembleModel):
            if (model.state_dim, model.action_dim) != (n, m):
                raise ValueError(
                    f"model: expected an EnsembleModel on ({n}, {m}) observations/actions, got "
                    f"({model.state_dim}, {model.action_dim})"
                )
            check_learned_heads(model, reward=reward_fn is None)
        elif not callable(getattr(model, "torch_step", None)):
            raise TypeError(
                f"model: expected a differentiable model with torch_step(state, action), an EnsembleModel or "
                f"None (learn one), got {type(model).__name__}"
            )
        self.model = model
        self.reward_fn = reward_fn
        self.optimizer = torch.optim.Adam(policy.parameters(), lr=config.learning_rate)
        self.value: torch.nn.Module | None = None
        self.value_optimizer: torch.optim.Optimizer | None = None
        if config.terminal_value:
            dtype = next(policy.parameters()).dtype
            gen = torch.Generator().manual_seed(config.seed + 5)
            self.value = _value_mlp(n, config.value_hidden_sizes, dtype=dtype, generator=gen)
            self.value_optimizer = torch.optim.Adam(self.value.parameters(), lr=config.value_learning_rate)
        self.rng = np.random.default_rng(config.seed + 2)
        self.act_generator = torch.Generator().manual_seed(config.seed + 3)
        self.imagination_generator = torch.Generator().manual_seed(config.seed + 4)
        self.fit_count = 0
        self._data: Transitions | None = None
        super().__init__(policy, config)
        self._behavior = _Behavior(self)

    @property
    def transitions(self) -> Transitions | None:
        """Every real transition seen so far (None before the first update)."""
        return self._data

    def collect(self, sampler: Any) -> Batch:
        # A batch is sampled at once, so the switch from random actions to the policy happens at a
        # batch boundary (initial_steps is rounded up to whole batches).
        return sampler.sample(self._behavior, steps=self.config.batch_steps)

    def update(self, batch: Batch) -> dict[str, float]:
        new = Transitions.from_batch(batch)
        data = concat_transitions(self._data, new)
        out: dict[str, float] = {"transitions": float(len(data))}
        if self.learned:
            if enough_for_holdout(data, self.config.holdout_fraction):
                out.update(refit_ensemble(self, data))
            if not bool(self.model.fitted):
                self._data = data
                return out  # too few transitions for a holdout yet
        dtype = next(self._policy.parameters()).dtype
        starts_all = torch.as_tensor(data.states, dtype=dtype)
        params = [p for p in self._policy.parameters() if p.requires_grad]
        # Kept so that a non-finite step later in this update can restore everything before raising.
        saved = (copy.deepcopy(self._policy.state_dict()), copy.deepcopy(self.optimizer.state_dict()))
        if self.value is not None:
            saved += (
                copy.deepcopy(self.value.state_dict()),
                copy.deepcopy(self.value_optimizer.state_dict()),
            )
        cfg = self.config
        returns, norms, value_losses = [], [], []
        for k in range(cfg.gradient_steps):
            gen = self.imagination_generator
            index = torch.randint(len(starts_all), (cfg.rollouts,), generator=gen)
            members = None
            if isinstance(self.model, EnsembleModel):
                members = torch.randint(self.model.ensemble_size, (cfg.rollouts,), generator=gen)
            starts = starts_all[index]
            per_start = imagined_return(
                self._policy,
                self.model,
                self.reward_fn,
                starts,
                horizon=cfg.horizon,
                discount=cfg.discount,
                generator=gen,
                members=members,
                terminal_value=self.value,
            )
            ret = per_start.mean()
            self.optimizer.zero_grad()
            (-ret).backward()
            norm = torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            finite = {"imagined_return": ret, "gradient_norm": norm}
            if self.value is not None:
                # Regress V(o_0) on the bootstrapped return (the backward above also reached V's
                # parameters through V(o_H): cleared first, V moves by its own loss only).
                self.value_optimizer.zero_grad()
                value_loss = ((self.value(starts).reshape(-1) - per_start.detach()) ** 2).mean()
                value_loss.backward()
                finite["value_loss"] = value_loss
            try:
                check_finite(self.name, self.iteration, **finite)
            except NonFiniteUpdateError as error:
                self._policy.load_state_dict(saved[0])
                self.optimizer.load_state_dict(saved[1])
                self.optimizer.zero_grad()
                if self.value is not None:
                    self.value.load_state_dict(saved[2])
                    self.value_optimizer.load_state_dict(saved[3])
                    self.value_optimizer.zero_grad()
                raise NonFiniteUpdateError(f"{error} (at gradient step {k} of this update)") from None
            self.optimizer.step()
            if self.value is not None:
                self.value_optimizer.step()
                value_losses.append(float(value_loss.detach()))
            returns.append(float(ret.detach()))
            norms.append(float(norm))
        out.update(
            imagined_return_first=returns[0],
            imagined_return_last=returns[-1],
            gradient_norm=float(np.mean(norms)),
        )
        if value_losses:
            out["value_loss"] = float(np.mean(value_losses))
        # Stored only now: a refused update leaves the data as the counters say (the batch is not
        # counted either); a learned model keeps its refit, which the next update redoes anyway.
        self._data = data
        return out

    def extra_state(self) -> dict[str, Any]:
        stored = transitions_state(self._data)
        state = {
            "transitions": stored,
            "optimizer": self.optimizer.state_dict(),
            "fit_count": self.fit_count,
            "rng": numpy_generator_state(self.rng),
            "act_generator": self.act_generator.get_state(),
            "imagination_generator": self.imagination_generator.get_state(),
        }
        if self.value is not None:
            state["value"] = self.value.state_dict()
            state["value_optimizer"] = self.value_optimizer.state_dict()
        if isinstance(self.model, EnsembleModel):
            state["model"] = self.model.state_dict()
            state["model_sample_generator"] = self.model._sample_generator.get_state()
        return state

    def load_extra_state(self, state: dict[str, Any]) -> None:
        self._data = transitions_from_state(state["transitions"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.fit_count = int(state["fit_count"])
        restore_numpy_generator(self.rng, state["rng"])
        self.act_generator.set_state(state["act_generator"])
        self.imagination_generator.set_state(state["imagination_generator"])
        if (self.value is None) != ("value" not in state):
            raise ValueError(
                f"{self.name}: the checkpoint's terminal_value ({'value' in state}) differs from this "
                f"learner's ({self.value is not None})"
            )
        if self.value is not None:
            self.value.load_state_dict(state["value"])
            self.value_optimizer.load_state_dict(state["value_optimizer"])
        if isinstance(self.model, EnsembleModel):
            if "model" not in state:
                raise ValueError(f"{self.name}: the checkpoint holds no ensemble, but this learner has one")
            self.model.load_state_dict(state["model"])
            self.model._sample_generator.set_state(state["model_sample_generator"])


def _value_mlp(
    obs_dim: int, hidden_sizes: tuple[int, ...], *, dtype: torch.dtype, generator: torch.Generator
) -> torch.nn.Sequential:
    """``V(o)``: tanh MLP ``[B, obs_dim] -> [B, 1]``, initialised from ``generator`` (not torch's global)."""
    layers: list[torch.nn.Module] = []
    sizes = (obs_dim, *hidden_sizes)
    for a, b in zip(sizes[:-1], sizes[1:], strict=True):
        layers += [torch.nn.Linear(a, b, dtype=dtype), torch.nn.Tanh()]
    layers.append(torch.nn.Linear(sizes[-1], 1, dtype=dtype))
    net = torch.nn.Sequential(*layers)
    with torch.no_grad():
        for layer in net:
            if isinstance(layer, torch.nn.Linear):
                bound = 1.0 / math.sqrt(layer.in_features)  # torch's default range, drawn reproducibly
                layer.weight.uniform_(-bound, bound, generator=generator)
                layer.bias.zero_()
    return net
