"""Sampling-based MPC: the cross-entropy method (CEM) and model-predictive path integral (MPPI).

Both plan an action sequence ``u_0..u_{H-1}`` by sampling sequences around a mean, rolling every
sample through a batched model (numpy ``step``, or torch with ``torch_model=True``), and scoring it
by the model's reward (plus an optional terminal reward). Receding horizon: the first action is
applied and the mean, shifted by one step, warm-starts the next plan.

* CEM (Rubinstein 1999; as used for MPC by PETS, Chua et al. 2018, NeurIPS, Sec. 5): per
  iteration, sample ``N`` sequences from ``N(mu, sigma^2)`` clipped to the action bounds, keep the
  ``E`` elites of highest return, and move ``mu, sigma`` to their mean and standard deviation,
  smoothed ``mu <- alpha mu + (1 - alpha) mu_elite``. The current mean is always one of the samples.
* MPPI (Williams et al. 2017, "Information theoretic MPC for model-based RL", ICRA, Alg. 2):
  sample perturbations ``eps``, weight sample ``i`` by ``w_i ~ exp((S_i - max S) / lambda)``
  (``S`` the return, ``lambda`` the temperature) and update ``mu <- mu + sum_i w_i eps_i``. The
  control-cost term ``lambda u' Sigma^-1 eps`` of the paper is left out, as in most implementations.

Ensembles (trajectory sampling, TS-infinity of PETS): a model with an integer ``ensemble_size`` and
``step_members(state [B, n], action [B, m], members [B]) -> [B, n]`` is rolled out with
``particles`` copies of each sample, particle ``p`` propagated by member ``p % ensemble_size`` for
the whole horizon; a sample's return is the mean over its particles.

Batched rollouts: a model with ``rollout(states [B, n], actions [B, H, m]) -> [B, H, n]`` (the
states after each step, e.g. :meth:`mbpg.models.MujocoModel.rollout`, one ``mujoco.rollout`` call)
is rolled out over the whole horizon in one call instead of ``H`` calls of ``step``
(``use_model_rollout=None`` in the config decides by that capability; ensembles and
``torch_model=True`` always step). The returns are computed from the states the same way, so a
model whose ``rollout`` agrees with its ``step`` gives the same plan on either path.

Divergence: a rollout whose state becomes non-finite or exceeds ``divergence_threshold`` in
absolute value is cut at that step and gets return ``-inf`` (the worst), so it is never an elite
and has weight 0; nothing non-finite reaches the mean. If every sample diverges the plan fails
(``success=False``) and the fallback is the shifted previous mean (``fallback="shifted_mean"``).

Termination: with ``termination(state, action, next_state) -> bool [B]`` (a task whose episodes
end, e.g. a pendulum that falls), the episode of a rollout ends at the first step where it is
true: that step's reward counts, ``termination_penalty`` is subtracted once, and nothing after it
(rewards, divergence, the terminal reward) counts. Such a rollout is not diverged.

:func:`simulator_mpc` builds either planner on the simulator of a gymnasium MuJoCo env
(:class:`~mbpg.models.MujocoModel`) with the task's reward and termination.
"""

from __future__ import annotations

import abc
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from gymnasium import spaces

from mbpg.results import PlanResult
from planners._config import Configured, check_integers, check_number, check_seed, check_stds
from planners._rows import first_actions_by_row, observation_state

SHIFTED_MEAN = "shifted_mean"
#: The ``method`` names of :func:`simulator_mpc`.
SIMULATOR_MPC_METHODS = ("mppi", "cem")
#: The config fields of :func:`simulator_mpc` when no config is given.
SIMULATOR_DEFAULTS = {"horizon": 30, "num_samples": 200}


def _positive_int(value: Any, *, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class SamplingMPCConfig:
    """Tuning shared by :class:`CEM` and :class:`MPPI` (their configs add their own knobs)."""

    horizon: int = 30
    """Planned steps ``H``."""
    num_samples: int = 400
    """Sequences sampled per iteration ``N``."""
    iterations: int = 1
    """Distribution updates per plan."""
    particles: int = 1
    """Rollouts per sample (``> 1`` for ensembles or stochastic models)."""
    divergence_threshold: float = 1e6
    """``|state|`` beyond which a rollout is cut as diverged."""
    termination_penalty: float = 0.0
    """Subtracted once from the return of a rollout whose episode ends (see the module docstring)."""
    use_model_rollout: bool | None = None
    """``None``: roll out with ``model.rollout(states [B, n], actions [B, H, m]) -> [B, H, n]`` in one
    call where the model has it (not for ensembles or torch models); ``False`` always steps;
    ``True`` requires it."""
    seed: int | None = None
    """Seed of the sampling noise (None: fresh entropy)."""

    def __post_init__(self) -> None:
        check_integers(self, "horizon", "num_samples", "iterations", "particles")
        check_number(self, "divergence_threshold", low=0.0, open_low=True)
        check_number(self, "termination_penalty")
        if self.use_model_rollout not in (None, True, False):
            raise ValueError(
                f"{type(self).__name__}.use_model_rollout: expected None, True or False, got "
                f"{self.use_model_rollout!r}"
            )
        check_seed(self)


@dataclass(frozen=True)
class CEMConfig(SamplingMPCConfig):
    """Tuning of :class:`CEM` (PETS' optimizer, Chua et al. 2018): the shared sampling knobs and the
    elite refit ``mu <- alpha mu + (1 - alpha) mu_elite``."""

    iterations: int = 5
    """Refits per plan."""
    num_elites: int | None = None
    """The best ``E`` samples that refit the distribution, at most ``num_samples`` (None:
    ``num_samples // 10``, at least 1)."""
    smoothing: float = 0.1
    """``alpha`` of the refit (the same for ``sigma``), in [0, 1)."""
    init_std: float | tuple[float, ...] | None = None
    """Sampling standard deviation at the start of each plan, one or ``[m]`` (None: a quarter of
    the action range)."""
    min_std: float = 1e-3
    """Floor of the refitted standard deviation (keeps exploring)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_integers(self, "num_elites", allow_none=True)
        if self.num_elites is not None and self.num_elites > self.num_samples:
            raise ValueError(
                f"CEMConfig.num_elites: expected at most num_samples={self.num_samples}, "
                f"got {self.num_elites}"
            )
        check_number(self, "smoothing", low=0.0, high=1.0, open_high=True)
        check_number(self, "min_std", low=0.0)
        check_stds(self, "init_std")

    @property
    def std(self) -> Any:
        """The initial sampling standard deviation (``init_std``)."""
        return self.init_std

    @property
    def elites(self) -> int:
        """``num_elites``, or ``max(1, num_samples // 10)`` where it is None."""
        return self.num_elites if self.num_elites is not None else max(1, self.num_samples // 10)


@dataclass(frozen=True)
class MPPIConfig(SamplingMPCConfig):
    """Tuning of :class:`MPPI` (Williams et al. 2017): the shared sampling knobs, the temperature and
    the perturbations' standard deviation."""

    iterations: int = 1
    """Weighted updates per plan (1 in the paper's receding-horizon form)."""
    temperature: float = 1.0
    """``lambda`` of the weights ``exp((S_i - max S) / lambda)``; smaller is greedier."""
    noise_std: float | tuple[float, ...] | None = None
    """Standard deviation of the perturbations, one or ``[m]`` (None: a quarter of the action range)."""

    def __post_init__(self) -> None:
        super().__post_init__()
        check_number(self, "temperature", low=0.0, open_low=True)
        check_stds(self, "noise_std")

    @property
    def std(self) -> Any:
        """The sampling standard deviation (``noise_std``)."""
        return self.noise_std


class _SamplingMPC(Configured, abc.ABC):
    """Shared plumbing of :class:`CEM` and :class:`MPPI`: spaces, rollouts, warm starts, slots.

    Args (both planners):
        model: ``state_dim``, ``action_dim``, batched ``step`` (numpy, or torch with
            ``torch_model=True``); ``reward(state, action, next_state)`` unless ``reward`` is given;
            ``state_from_obs`` where observations are not states; optionally an ensemble
            (``ensemble_size`` and ``step_members``, see the module docstring).
        config: the planner's config (:class:`CEMConfig`, :class:`MPPIConfig`; None: its defaults).
        observation_space, action_space: the env's Boxes (default: unbounded states, the bounds).
        reward: ``(state [B, n], action [B, m], next_state [B, n]) -> [B]``, in place of the model's.
        terminal_reward: ``state [B, n] -> [B]`` added at the end of the horizon.
        action_low, action_high: sampling bounds ``[m]`` (default the model's, else the space's).
        torch_model: call ``model.step`` / ``reward`` with torch tensors (float64, no grad).
        termination: ``(state [B, n], action [B, m], next_state [B, n]) -> bool [B]``, where the
            task's episodes end (see the module docstring); ``None``: they never do.
        state_from_obs: ``obs -> state [n]``, in place of the model's ``state_from_obs``.
        read_state: ``() -> state [n]``: the planner plans from the state this returns (e.g. an
            env's exact simulator state) instead of mapping the observation; ``act`` then takes
            one observation at a time.
    """

    name = "sampling"
    config_class: type[SamplingMPCConfig] = SamplingMPCConfig

    def __init__(
        self,
        model: Any,
        config: SamplingMPCConfig | None = None,
        *,
        observation_space: spaces.Box | None = None,
        action_space: spaces.Box | None = None,
        reward: Any = None,
        terminal_reward: Any = None,
        action_low: Any = None,
        action_high: Any = None,
        torch_model: bool = False,
        termination: Any = None,
        state_from_obs: Any = None,
        read_state: Any = None,
    ) -> None:
        config = self.checked_config(config)
        self.config = config
        self.model = model
        self.horizon, self.num_samples, self.iterations = (
            config.horizon,
            config.num_samples,
            config.iterations,
        )
        self.particles = config.particles
        self.divergence_threshold = float(config.divergence_threshold)
        self.termination_penalty = float(config.termination_penalty)
        self.torch_model = bool(torch_model)
        self.n, self.m = int(model.state_dim), int(model.action_dim)
        self._init_functions(reward, terminal_reward, termination)
        self._init_rollouts(config.use_model_rollout)
        self._init_actions(action_space, action_low, action_high, config.std)
        self.observation_space = (
            observation_space
            if observation_space is not None
            else spaces.Box(-np.inf, np.inf, (self.n,), np.float64)
        )
        for name, fn in (("state_from_obs", state_from_obs), ("read_state", read_state)):
            if fn is not None and not callable(fn):
                raise TypeError(f"{name}: expected a function, got {fn!r}")
        self._state_from_obs = (
            state_from_obs if state_from_obs is not None else getattr(model, "state_from_obs", None)
        )
        self.read_state = read_state
        self.rng = np.random.default_rng(config.seed)
        self._means: dict[int, np.ndarray] = {}
        self.last_diverged = 0
        self.fallback_count = 0

    def _init_functions(self, reward: Any, terminal_reward: Any, termination: Any) -> None:
        model = self.model
        if reward is None:
            reward = getattr(model, "reward", None)
            if not callable(reward):
                raise TypeError(
                    f"reward: the model {type(model).__name__} has no reward(state, action, next_state); "
                    f"pass reward="
                )
        self.reward = reward
        if terminal_reward is not None and not callable(terminal_reward):
            raise TypeError(f"terminal_reward: expected a function state -> [B], got {terminal_reward!r}")
        self.terminal_reward = terminal_reward
        if termination is not None and not callable(termination):
            raise TypeError(
                f"termination: expected a function (state, action, next_state) -> bool [B], got "
                f"{termination!r}"
            )
        self.termination = termination

    def _init_rollouts(self, use_model_rollout: bool | None) -> None:
        model = self.model
        self.ensemble_size = getattr(model, "ensemble_size", None)
        if self.ensemble_size is not None:
            self.ensemble_size = _positive_int(self.ensemble_size, name="model.ensemble_size")
            if not callable(getattr(model, "step_members", None)):
                raise TypeError("model: has ensemble_size but no step_members(state, action, members)")
        has_rollout = callable(getattr(model, "rollout", None))
        if use_model_rollout is None:
            use_model_rollout = has_rollout and self.ensemble_size is None and not self.torch_model
        elif use_model_rollout:
            name = f"{type(self.config).__name__}.use_model_rollout"
            if not has_rollout:
                raise TypeError(
                    f"{name}: the model {type(model).__name__} has no rollout(states, actions); pass "
                    f"SamplingMPCConfig(use_model_rollout=None or False)"
                )
            if self.ensemble_size is not None or self.torch_model:
                raise ValueError(
                    f"{name}: expected None or False for an ensemble or a torch model (those are "
                    f"stepped), got True"
                )
        #: Whether rollouts call ``model.rollout`` once (True) or ``model.step`` per step.
        self.use_model_rollout = bool(use_model_rollout)

    def _init_actions(self, action_space: Any, action_low: Any, action_high: Any, init_std: Any) -> None:
        model, m = self.model, self.m
        low, high = np.full(m, -np.inf), np.full(m, np.inf)
        if action_space is not None:
            if not isinstance(action_space, spaces.Box) or action_space.shape != (m,):
                raise ValueError(f"action_space: expected a Box of shape ({m},), got {action_space}")
            low, high = action_space.low.astype(np.float64), action_space.high.astype(np.float64)
        low = getattr(model, "action_low", low) if action_low is None else action_low
        high = getattr(model, "action_high", high) if action_high is None else action_high
        self.action_low = np.broadcast_to(np.asarray(low, dtype=np.float64), (m,)).copy()
        self.action_high = np.broadcast_to(np.asarray(high, dtype=np.float64), (m,)).copy()
        if (
            np.isnan(self.action_low).any()
            or np.isnan(self.action_high).any()
            or (self.action_low > self.action_high).any()
        ):
            raise ValueError(
                f"action_low, action_high: expected low <= high, got {self.action_low}, {self.action_high}"
            )
        field = "init_std" if isinstance(self.config, CEMConfig) else "noise_std"
        std_name = f"{type(self.config).__name__}.{field}"
        if init_std is None:
            span = self.action_high - self.action_low
            if not np.isfinite(span).all():
                raise ValueError(f"{std_name}: expected a value when the action bounds are not finite")
            init_std = span / 4.0
        if np.ndim(init_std) == 1 and np.size(init_std) not in (1, m):
            raise ValueError(f"{std_name}: expected one value or {m} (one per action), got {init_std!r}")
        self.init_std = np.broadcast_to(np.asarray(init_std, dtype=np.float64), (m,)).copy()
        self.action_space = (
            action_space
            if action_space is not None
            else spaces.Box(self.action_low, self.action_high, (m,), np.float64)
        )

    # -- Planner interface -------------------------------------------------------------------------

    def reset(self) -> None:
        """Forget the warm starts (the random generator continues)."""
        self._means.clear()

    def state_of(self, obs: Any) -> np.ndarray:
        """The model state ``[n]`` of one observation: ``read_state()`` where given (the observation
        is then only shape-checked), else ``state_from_obs`` (the argument, or the model's), else
        the observation itself."""
        if self.read_state is None:
            return observation_state(obs, self.observation_space, self._state_from_obs, self.n)
        observation_state(obs, self.observation_space, None, int(np.prod(self.observation_space.shape)))
        state = np.array(self.read_state(), dtype=np.float64)
        if state.shape != (self.n,):
            raise ValueError(f"read_state: expected a state of shape ({self.n},), got shape {state.shape}")
        return state

    def plan(self, obs: Any) -> PlanResult:
        """Plan from one observation: ``actions [H, m]`` (the mean), ``states [H + 1, n]``."""
        return self._plan(self.state_of(obs), slot=0)

    def act(self, obs: Any, *, deterministic: bool = True) -> np.ndarray:
        """The first planned action; row ``i`` of a batch keeps its own warm start (slot ``i``).

        The sampling noise comes from the planner's seeded generator whatever ``deterministic``
        says (it is accepted for the Policy contract). With ``read_state`` (one env's state) only
        one observation at a time.
        """
        if self.read_state is not None and np.shape(obs) != self.observation_space.shape:
            raise ValueError(
                f"obs: expected one observation of shape {self.observation_space.shape} (read_state "
                f"reads one env's state), got shape {np.shape(obs)}"
            )
        return first_actions_by_row(
            self._plan, self.state_of, obs, self.observation_space, self.action_space.dtype
        )

    # -- rollouts ----------------------------------------------------------------------------------

    def _step(self, state: np.ndarray, action: np.ndarray, members: np.ndarray | None) -> np.ndarray:
        if self.torch_model:
            with torch.no_grad():
                s, a = torch.as_tensor(state), torch.as_tensor(action)
                out = (
                    self.model.step(s, a)
                    if members is None
                    else self.model.step_members(s, a, torch.as_tensor(members))
                )
            return out.double().cpu().numpy()
        if members is None:
            return np.asarray(self.model.step(state, action), dtype=np.float64)
        return np.asarray(self.model.step_members(state, action, members), dtype=np.float64)

    def _reward(self, state: np.ndarray, action: np.ndarray, nxt: np.ndarray) -> np.ndarray:
        if self.torch_model:
            with torch.no_grad():
                r = self.reward(torch.as_tensor(state), torch.as_tensor(action), torch.as_tensor(nxt))
            return r.double().cpu().numpy()
        return np.asarray(self.reward(state, action, nxt), dtype=np.float64)

    def _terminated(self, state: np.ndarray, action: np.ndarray, nxt: np.ndarray) -> np.ndarray:
        done = np.asarray(self.termination(state, action, nxt))
        if done.shape != (state.shape[0],):
            raise ValueError(
                f"termination: expected a bool array of shape ({state.shape[0]},), got shape {done.shape}"
            )
        return done.astype(bool)

    def _model_rollout(self, states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        out = np.asarray(self.model.rollout(states, actions), dtype=np.float64)
        expected = (actions.shape[0], actions.shape[1], self.n)
        if out.shape != expected:
            raise ValueError(
                f"model.rollout: expected states of shape {expected} (batch, horizon, state_dim), got "
                f"shape {out.shape}"
            )
        return out

    def rollout(self, x0: np.ndarray, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Returns ``[N]`` (mean over particles; ``-inf`` where diverged), diverged ``[N]`` bool, and
        the first particle's states ``[N, H + 1, n]`` of the ``N`` sequences ``actions [N, H, m]``
        (held at the last state that counts once a rollout is cut or its episode ends).
        """
        N, H = actions.shape[0], self.horizon
        P = self.particles
        members = None
        if self.ensemble_size is not None:
            # TS-infinity: particle p keeps member p % E for the whole horizon.
            members = np.tile(np.arange(P) % self.ensemble_size, N)
        state = np.tile(x0, (N * P, 1))
        acts = np.repeat(actions, P, axis=0)  # [N P, H, m], particles of a sample adjacent
        predicted = None
        if self.use_model_rollout:
            with np.errstate(over="ignore", invalid="ignore"):  # divergence is detected below
                predicted = self._model_rollout(state.copy(), acts)  # [N P, H, n], one call
        total = np.zeros(N * P)
        alive = np.ones(N * P, dtype=bool)
        done = np.zeros(N * P, dtype=bool)  # the episode ended (termination): nothing more counts
        states = np.empty((N, H + 1, self.n))
        states[:, 0] = x0
        for k in range(H):
            with np.errstate(over="ignore", invalid="ignore"):  # divergence is detected just below
                nxt = predicted[:, k] if predicted is not None else self._step(state, acts[:, k], members)
                good = np.isfinite(nxt).all(-1) & (np.abs(nxt) <= self.divergence_threshold).all(-1)
                # Rows already cut get their held state: reward functions never see non-finite input.
                safe = np.where(good[:, None], nxt, state)
                r = self._reward(state, acts[:, k], safe)
                ended = self._terminated(state, acts[:, k], safe) if self.termination is not None else None
            live = alive & ~done
            alive &= (good & np.isfinite(r)) | done
            total = np.where(alive, total + np.where(alive & live, r, 0.0), -np.inf)
            counted = alive & live
            if ended is not None:
                ended &= counted
                total = total - np.where(ended, self.termination_penalty, 0.0)
                done |= ended
            # A cut rollout stays at its last finite state, so no NaN is propagated further.
            state = np.where(counted[:, None], nxt, state)
            states[:, k + 1] = state[::P]
        if self.terminal_reward is not None:
            term = np.asarray(self.terminal_reward(state), dtype=np.float64)
            add = alive & ~done
            alive &= np.isfinite(term) | done
            total = np.where(alive, total + np.where(add & alive, term, 0.0), -np.inf)
        per_sample = total.reshape(N, P)
        diverged = ~alive.reshape(N, P).all(-1)
        returns = np.where(diverged, -np.inf, per_sample.mean(-1) if P > 1 else per_sample[:, 0])
        return returns, diverged, states

    # -- one plan ----------------------------------------------------------------------------------

    def _initial_mean(self, slot: int) -> np.ndarray:
        mean = self._means.get(slot)
        if mean is None:
            mid = np.clip(np.zeros(self.m), self.action_low, self.action_high)
            return np.tile(mid, (self.horizon, 1))
        return np.vstack([mean[1:], mean[-1:]])  # shifted: receding horizon

    def _sample(self, mean: np.ndarray, std: np.ndarray) -> np.ndarray:
        noise = self.rng.standard_normal((self.num_samples, self.horizon, self.m))
        return np.clip(mean + std * noise, self.action_low, self.action_high)

    def _plan(self, x0: np.ndarray, *, slot: int) -> PlanResult:
        start = time.perf_counter()
        mean = self._initial_mean(slot)
        if not np.isfinite(x0).all():
            return self._failure(x0, mean, slot, "non-finite initial state (no rollout)", start)
        mean, diverged, iterations = self._optimize(x0, mean)
        self.last_diverged = diverged
        if mean is None:
            return self._failure(
                x0,
                self._initial_mean(slot),
                slot,
                f"every sample diverged ({self.num_samples} of {self.num_samples})",
                start,
            )
        self._means[slot] = mean
        returns, _, states = self.rollout(x0, mean[None])
        status = (
            f"ok: {iterations} iterations, {diverged} of {self.num_samples * iterations} samples diverged"
        )
        success = bool(np.isfinite(returns[0]))
        if not success:
            status = "the planned mean diverges in the model; " + status
        return PlanResult(
            actions=mean.copy(),
            states=states[0],
            cost=float(-returns[0]),
            success=success,
            status=status,
            solve_time=time.perf_counter() - start,
        )

    def _failure(self, x0: np.ndarray, mean: np.ndarray, slot: int, status: str, start: float) -> PlanResult:
        self.fallback_count += 1
        self._means[slot] = mean
        states = np.full((self.horizon + 1, self.n), np.nan)
        states[0] = x0
        return PlanResult(
            actions=mean.copy(),
            states=states,
            cost=float("nan"),
            success=False,
            status=status,
            fallback=SHIFTED_MEAN,
            solve_time=time.perf_counter() - start,
        )

    @abc.abstractmethod
    def _optimize(self, x0: np.ndarray, mean: np.ndarray) -> tuple[np.ndarray | None, int, int]:
        """Improve the sequence ``mean [H, m]`` from ``x0``: ``(mean or None if every sample
        diverged, number of diverged samples, iterations run)``."""


class CEM(_SamplingMPC):
    """Cross-entropy-method MPC (PETS' optimizer; Rubinstein 1999) on any batched model.

    ``CEM(model, CEMConfig(...), reward=..., ...)``: the arguments are those of the shared base
    (model, spaces, reward, termination, ``read_state``, ...; see :class:`_SamplingMPC`), the
    tuning is :class:`CEMConfig`.
    """

    name = "CEM"
    config_class = CEMConfig

    def __init__(self, model: Any, config: CEMConfig | None = None, **kwargs: Any) -> None:
        super().__init__(model, config, **kwargs)
        self.num_elites = self.config.elites
        self.smoothing = float(self.config.smoothing)
        self.min_std = float(self.config.min_std)

    def _optimize(self, x0: np.ndarray, mean: np.ndarray) -> tuple[np.ndarray | None, int, int]:
        std = np.tile(self.init_std, (self.horizon, 1))
        diverged_total = 0
        for it in range(self.iterations):
            samples = self._sample(mean, std)
            samples[0] = mean  # never lose the incumbent
            returns, diverged, _ = self.rollout(x0, samples)
            diverged_total += int(diverged.sum())
            finite = np.flatnonzero(np.isfinite(returns))
            if finite.size == 0:
                return None, diverged_total, it + 1
            elites = finite[np.argsort(returns[finite])[::-1][: self.num_elites]]
            a = self.smoothing
            mean = a * mean + (1 - a) * samples[elites].mean(0)
            std = np.maximum(a * std + (1 - a) * samples[elites].std(0), self.min_std)
        return mean, diverged_total, self.iterations


class MPPI(_SamplingMPC):
    """Model-predictive path integral control (Williams et al. 2017, Alg. 2) on any batched model.

    ``MPPI(model, MPPIConfig(...), reward=..., ...)``: the arguments are those of :class:`CEM`, the
    tuning is :class:`MPPIConfig`.
    """

    name = "MPPI"
    config_class = MPPIConfig

    def __init__(self, model: Any, config: MPPIConfig | None = None, **kwargs: Any) -> None:
        super().__init__(model, config, **kwargs)
        self.temperature = float(self.config.temperature)

    def _optimize(self, x0: np.ndarray, mean: np.ndarray) -> tuple[np.ndarray | None, int, int]:
        diverged_total = 0
        for it in range(self.iterations):
            samples = self._sample(mean, self.init_std)
            samples[0] = mean
            returns, diverged, _ = self.rollout(x0, samples)
            diverged_total += int(diverged.sum())
            finite = np.isfinite(returns)
            if not finite.any():
                return None, diverged_total, it + 1
            best = returns[finite].max()
            # Diverged samples (-inf) get weight exactly 0; exp of finite values <= 0 never overflows.
            weights = np.where(
                finite, np.exp((np.where(finite, returns, best) - best) / self.temperature), 0.0
            )
            weights /= weights.sum()
            mean = mean + np.einsum("n,nhm->hm", weights, samples - mean)  # clipped perturbations
        return mean, diverged_total, self.iterations


def _inverted_pendulum_terminated(
    state: np.ndarray, action: np.ndarray, next_state: np.ndarray
) -> np.ndarray:
    """inverted_pendulum_v5.py: ``terminated = not isfinite(obs).all() or |obs[1]| > 0.2``."""
    return ~np.isfinite(next_state).all(-1) | (np.abs(next_state[:, 1]) > 0.2)


def _simulator_task(env: Any, model: Any) -> tuple[Any, Any, Any]:
    """``(state_reward, state_termination or None, state_from_obs or None)`` of a MuJoCo task."""
    try:
        from mbpg.models.mujoco_tasks import task_functions
    except ImportError:  # without the task module: the rewards MujocoModel.from_env knows
        if model.reward_env is None:
            model.reward  # noqa: B018 -- raises the AttributeError naming the env and the supported ones
        termination = _inverted_pendulum_terminated if model.reward_env == "InvertedPendulum-v5" else None
        return model.reward, termination, getattr(model, "state_from_obs", None)
    try:
        task = task_functions(env)
    except ValueError as error:
        raise ValueError(
            f"env: simulator_mpc needs the task's reward and termination on MuJoCo states; {error}"
        ) from error
    if task.state_dim != model.state_dim:
        raise ValueError(
            f"env: the task functions of {task.env_id} are on states of size {task.state_dim}, the "
            f"simulator's state has size {model.state_dim}"
        )
    return task.state_reward, task.state_termination if task.can_terminate else None, task.state_from_obs


def _simulator_config(method: str, config: SamplingMPCConfig | None) -> SamplingMPCConfig:
    """``config``, checked against ``method``; None: the method's config with :data:`SIMULATOR_DEFAULTS`."""
    cls = CEMConfig if method == "cem" else MPPIConfig
    if config is None:
        return cls(**SIMULATOR_DEFAULTS)
    if not isinstance(config, cls):
        raise TypeError(f"config: method={method!r} takes a {cls.__name__}, got {type(config).__name__}")
    return config


def _state_reader(state_env: Any, model: Any) -> Any:
    """``() -> concat(qpos, qvel, act)`` of ``state_env``'s simulator, checked against ``model``."""
    import mujoco

    base = getattr(state_env, "unwrapped", state_env)
    data = getattr(base, "data", None)
    if not isinstance(data, mujoco.MjData) or (data.qpos.size, data.qvel.size, data.act.size) != (
        model.nq,
        model.nv,
        model.na,
    ):
        raise TypeError(
            f"state_env: expected a MuJoCo env with nq={model.nq}, nv={model.nv}, na={model.na} "
            f"(the simulator of env), got {type(base).__name__}"
        )

    def read_state() -> np.ndarray:
        d = base.data  # looked up at every call: the env owns it
        return np.concatenate([d.qpos, d.qvel, d.act])

    return read_state


def simulator_mpc(
    env: Any,
    method: str = "mppi",
    config: SamplingMPCConfig | None = None,
    *,
    state_env: Any = None,
    state_from_obs: Any = None,
    nthread: int = 1,
) -> CEM | MPPI:
    """MPPI or CEM on the true simulator of a gymnasium MuJoCo env: a :class:`~mbpg.Planner` (a
    Policy, ``act(obs) -> action``), e.g. an expert for behavior cloning.

    The model is :meth:`mbpg.models.MujocoModel.from_env` with ``on_warning="nan"`` (a sample on
    which MuJoCo warns is cut as diverged) and ``nthread`` threads; every plan rolls all samples'
    whole horizon out in one ``mujoco.rollout`` call. The reward and termination are the task's
    on MuJoCo states (``state_reward``, ``state_termination`` of
    :func:`mbpg.models.mujoco_tasks.task_functions`; a terminating rollout is cut there, see the
    module docstring).

    Observations need not determine the state (HalfCheetah's leaves out the x position, on which
    its dynamics and reward do not depend): by default the planner maps ``obs`` to a state with
    the task's ``state_from_obs`` (or the ``state_from_obs`` given here). With ``state_env`` (an
    env, usually ``env`` itself, stepped by the caller) it plans from that env's exact simulator
    state ``concat(qpos, qvel, act)`` at every ``act`` instead, the observation only
    shape-checked, and takes one observation at a time.

    Args:
        env: a made gymnasium MuJoCo env (wrappers allowed) of a task ``task_functions`` supports.
        method: ``"mppi"`` (:class:`MPPI`, Williams et al. 2017) or ``"cem"`` (:class:`CEM`, the
            optimizer of PETS, Chua et al. 2018).
        config: an :class:`MPPIConfig` or :class:`CEMConfig` matching ``method``; None: the
            method's config with :data:`SIMULATOR_DEFAULTS`.
        state_env: plan from this env's simulator state (see above).
        state_from_obs: ``obs -> state``, in place of the task's.
        nthread: threads of the simulator's rollouts.

    Raises:
        ValueError: for a ``method`` other than :data:`SIMULATOR_MPC_METHODS`, or an env whose task
            is not supported (naming it and the supported ones).
        TypeError: for an env that is not a MuJoCo env, a ``state_env`` whose simulator differs, or
            a config of the other method.
    """
    from mbpg.models.mujoco_model import MujocoModel

    if method not in SIMULATOR_MPC_METHODS:
        raise ValueError(f"method: expected one of {list(SIMULATOR_MPC_METHODS)}, got {method!r}")
    config = _simulator_config(method, config)
    model = MujocoModel.from_env(env, on_warning="nan", nthread=nthread)
    reward, termination, task_state_from_obs = _simulator_task(env, model)
    read_state = None if state_env is None else _state_reader(state_env, model)
    if state_from_obs is None:
        state_from_obs = task_state_from_obs
    if state_from_obs is None and read_state is None:
        raise ValueError(
            "state_from_obs: the observation of this env does not determine the state and the task "
            "has no state_from_obs; pass state_from_obs= or state_env="
        )
    cls = CEM if method == "cem" else MPPI
    return cls(
        model,
        config,
        observation_space=env.observation_space,
        action_space=env.action_space,
        reward=reward,
        termination=termination,
        state_from_obs=state_from_obs,
        read_state=read_state,
    )
