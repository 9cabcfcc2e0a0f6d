"""Rollouts shared by every learner, planner and expert: :func:`collect`, :func:`evaluate`, :class:`Sampler`.

Experience is gathered from a ``gymnasium.vector.VectorEnv`` in either of gymnasium's autoreset modes:
SAME_STEP (the step that ends an episode returns the next episode's first observation and the last
one in ``info["final_obs"]``) or NEXT_STEP (the step after an episode's end is a reset step whose
action is ignored; gymnasium's fast native CartPole vector env works only this way). Reset steps
are marked invalid. Arrays in a :class:`Batch` are time-major: ``[T, N, ...]`` for ``T`` vector
steps over ``N`` environments.

Two ways to ask for experience:

* ``steps=S`` — step-based learners (actor-critic, PPO): ``S`` vector steps' worth of transitions,
  continuing from where the previous call stopped, so episodes span batches; bootstrap from
  ``next_obs``.
* ``episodes=K`` — episode-based learners (REINFORCE, eNAC, PGPE): exactly ``K`` complete episodes,
  all from a fresh reset. Each environment is given a fixed quota of episodes in advance: taking
  "the first K episodes to finish" across parallel environments would over-represent short
  episodes and bias every estimator built on the batch.

Sampled actions are stored as sampled; what is sent to the environment is clipped to a bounded Box
(the common practice of Stable-Baselines3 and CleanRL), so ``log_prob`` of the stored action stays
the density that was actually sampled from.

What comes in is checked where it comes in: each batch of actions against the action space's shape
and for NaN or inf (the error names the policy's class), each observation against the observation
space (shape, real and finite values). Rewards are stored as they come; :func:`evaluate` refuses a
non-finite one naming the episode and step, and the learners' loop (:mod:`mbpg.learners.base`)
refuses a batch holding one before it updates (:func:`first_nonfinite_reward` locates it).
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv

from mbpg.interfaces import Policy, StochasticPolicy
from mbpg.spaces import check_observation


@dataclass(frozen=True)
class Episodes:
    """Complete episodes padded to a common length ``L``.

    * ``obs [E, L, *obs_shape]``, ``actions [E, L, *act_shape]``, ``rewards [E, L]``;
    * ``log_probs [E, L]`` under the collecting policy (NaN where it was not a StochasticPolicy);
    * ``mask [E, L]`` — True for real steps; padded steps hold zeros;
    * ``lengths [E]``, ``terminated [E]`` (True if it ended in a terminal state, False if truncated);
    * ``last_obs [E, *obs_shape]`` — the final observation of each episode.
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    log_probs: np.ndarray
    mask: np.ndarray
    lengths: np.ndarray
    terminated: np.ndarray
    last_obs: np.ndarray

    def __len__(self) -> int:
        return len(self.lengths)

    @property
    def live(self) -> np.ndarray:
        """``[E, L]``: the real steps, and the steps after a terminal state up to the padded end.

        A terminated episode sits in an absorbing zero-reward state: per-step baselines must average
        over it too. Whether an episode is still running at ``t`` depends on its actions, so a
        baseline averaged over running episodes only is biased, and with a constant reward
        (CartPole's +1) it equals the reward and cancels every term of GPOMDP. Steps after a
        truncation are unknown, not absorbing, and stay out.
        """
        after = np.arange(self.mask.shape[1])[None, :] >= self.lengths[:, None]
        return self.mask | (self.terminated[:, None] & after)

    def returns(self, discount: float = 1.0) -> np.ndarray:
        """Discounted return of each episode from its first step: ``[E]``."""
        powers = discount ** np.arange(self.rewards.shape[1])
        return (self.rewards * powers).sum(axis=1)


@dataclass(frozen=True)
class Batch:
    """Transitions from a vector environment, time-major.

    * ``obs``, ``next_obs`` — ``[T, N, *obs_shape]``; ``next_obs`` is the true next observation,
      also at episode ends (the final one, not the reset one), so truncated episodes bootstrap right;
    * ``actions [T, N, *act_shape]`` as sampled (Discrete actions as indices from 0, whatever the
      space's ``start``, as the policies' distributions index them); ``rewards [T, N]`` (float64);
    * ``terminated``, ``truncated``, ``valid`` — ``[T, N]`` bool; ``valid`` is False for steps an
      environment took after delivering its quota of episodes (``episodes=`` mode);
    * ``log_probs [T, N]`` of the actions under the collecting policy (NaN unless StochasticPolicy);
    * ``episode_returns``, ``episode_lengths`` — ``[E]``, the episodes finished inside the batch;
    * ``starts_fresh [N]`` — whether env ``n`` began the batch at the start of an episode (in
      ``steps=`` mode the first segment of a column may be the tail of an earlier batch's episode).
    """

    obs: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    next_obs: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    valid: np.ndarray
    log_probs: np.ndarray
    episode_returns: np.ndarray
    episode_lengths: np.ndarray
    starts_fresh: np.ndarray

    @property
    def num_steps(self) -> int:
        """Number of valid transitions."""
        return int(self.valid.sum())

    @property
    def num_episodes(self) -> int:
        return len(self.episode_returns)

    @property
    def dones(self) -> np.ndarray:
        """``terminated | truncated``: ``[T, N]``."""
        return self.terminated | self.truncated

    def flat(self) -> dict[str, np.ndarray]:
        """The valid transitions as flat arrays ``[M, ...]`` (time-major order within each env column)."""
        v = self.valid
        return {
            "obs": self.obs[v],
            "actions": self.actions[v],
            "rewards": self.rewards[v],
            "next_obs": self.next_obs[v],
            "terminated": self.terminated[v],
            "truncated": self.truncated[v],
            "log_probs": self.log_probs[v],
        }

    def episodes(self) -> Episodes:
        """The complete episodes of the batch (those that started and ended inside it), padded."""
        segments = []  # (env index, first step, last step inclusive)
        N = self.rewards.shape[1]
        dones = self.dones & self.valid
        for n in range(N):
            valid_steps = np.flatnonzero(self.valid[:, n])
            start = valid_steps[0] if self.starts_fresh[n] and len(valid_steps) else None
            for end in np.flatnonzero(dones[:, n]):
                if start is not None:
                    segments.append((n, start, end))
                # The next episode begins at the next valid step (after a NEXT_STEP reset step).
                later = valid_steps[valid_steps > end]
                start = later[0] if len(later) else None
        E = len(segments)
        L = max((e - s + 1 for _, s, e in segments), default=0)
        obs = np.zeros((E, L, *self.obs.shape[2:]), dtype=self.obs.dtype)
        actions = np.zeros((E, L, *self.actions.shape[2:]), dtype=self.actions.dtype)
        rewards = np.zeros((E, L))
        log_probs = np.full((E, L), np.nan)
        mask = np.zeros((E, L), dtype=bool)
        lengths = np.zeros(E, dtype=np.int64)
        terminated = np.zeros(E, dtype=bool)
        last_obs = np.zeros((E, *self.obs.shape[2:]), dtype=self.obs.dtype)
        for i, (n, s, e) in enumerate(segments):
            k = e - s + 1
            obs[i, :k] = self.obs[s : e + 1, n]
            actions[i, :k] = self.actions[s : e + 1, n]
            rewards[i, :k] = self.rewards[s : e + 1, n]
            log_probs[i, :k] = self.log_probs[s : e + 1, n]
            mask[i, :k] = True
            lengths[i] = k
            terminated[i] = self.terminated[e, n]
            last_obs[i] = self.next_obs[e, n]
        return Episodes(obs, actions, rewards, log_probs, mask, lengths, terminated, last_obs)


class EnvListVector(VectorEnv):
    """A few ``gymnasium.Env`` stepped in turn as a SAME_STEP vector, without ``SyncVectorEnv``'s
    per-step cost (the same idea as Stable-Baselines3's ``DummyVecEnv``).

    For up to four small environments faster than a ``SyncVectorEnv`` and than gymnasium's native
    vector CartPole (timings: ``bench/vector_env_step.py``).
    ``reset(seed=s)`` seeds env ``i`` with ``s + i``; infos are merged as ``SyncVectorEnv`` does.
    """

    def __init__(self, envs: list[gym.Env]) -> None:
        if not envs:
            raise ValueError("envs: expected at least one environment, got none")
        self.envs = list(envs)
        first = self.envs[0]
        self.num_envs = len(self.envs)
        self.single_observation_space = first.observation_space
        self.single_action_space = first.action_space
        self.observation_space = gym.vector.utils.batch_space(first.observation_space, self.num_envs)
        self.action_space = gym.vector.utils.batch_space(first.action_space, self.num_envs)
        self.metadata = {**getattr(first, "metadata", {}), "autoreset_mode": AutoresetMode.SAME_STEP}
        self.spec = first.spec

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        if self.num_envs == 1:
            obs, info = self.envs[0].reset(seed=seed, options=options)
            return np.asarray(obs)[None], info
        obs, infos = [], {}
        for i, env in enumerate(self.envs):
            o, info = env.reset(seed=None if seed is None else seed + i, options=options)
            obs.append(o)
            if info:
                infos = self._add_info(infos, info, i)
        return np.stack(obs), infos

    def step(self, actions: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict]:
        actions = np.asarray(actions)
        if self.num_envs == 1:
            obs, reward, terminated, truncated, info = self.envs[0].step(actions[0])
            info = dict(info)
            if terminated or truncated:
                final = np.empty(1, dtype=object)
                final[0] = obs
                info["final_obs"], info["_final_obs"] = final, np.ones(1, dtype=bool)
                obs, _ = self.envs[0].reset()
            return (
                np.asarray(obs)[None],
                np.array([reward], dtype=np.float64),
                np.array([terminated]),
                np.array([truncated]),
                info,
            )
        n = self.num_envs
        obs_list = []
        rewards = np.empty(n, dtype=np.float64)
        terminated = np.zeros(n, dtype=bool)
        truncated = np.zeros(n, dtype=bool)
        infos: dict = {}
        final = None
        for i, env in enumerate(self.envs):
            o, rewards[i], terminated[i], truncated[i], info = env.step(actions[i])
            if info:
                infos = self._add_info(infos, info, i)
            if terminated[i] or truncated[i]:
                if final is None:
                    final, has_final = np.empty(n, dtype=object), np.zeros(n, dtype=bool)
                final[i], has_final[i] = o, True
                o, _ = env.reset()
            obs_list.append(o)
        if final is not None:
            infos["final_obs"], infos["_final_obs"] = final, has_final
        return np.stack(obs_list), rewards, terminated, truncated, infos

    def close(self, **kwargs: Any) -> None:
        for env in self.envs:
            env.close()


class SingleEnvVector(EnvListVector):
    """One ``gymnasium.Env`` as a SAME_STEP vector of one (an :class:`EnvListVector` of one)."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__([env])
        self.env = env


# Up to this many environments from an id whose native vector env autoresets NEXT_STEP (gymnasium's
# classic control), stepping them in turn is faster (see EnvListVector, bench/vector_env_step.py).
_LIST_VECTOR_MAX_ENVS = 4


def make_vector_env(env: Any, *, num_envs: int = 1, **env_kwargs: Any) -> VectorEnv:
    """A ``VectorEnv`` (SAME_STEP or NEXT_STEP autoreset) from an id, an ``Env`` or a ``VectorEnv``.

    One environment is stepped directly (:class:`SingleEnvVector`). Several from an id use the
    environment's native vector implementation when it registers one (``vector_entry_point``) that
    autoresets SAME_STEP (mbpg's batched environments) or there are more than four of them; up to
    four are otherwise stepped in turn (:class:`EnvListVector`), more by a SAME_STEP
    ``SyncVectorEnv``: for these small environments a process pool's communication costs more than
    the stepping it parallelizes.

    Several from a ``gymnasium.Env``: an env exactly as ``gymnasium.make(id, **kwargs)`` builds it
    (its spec, with no wrappers added and the registered time limit, and its wrapper stack equal
    to a fresh one's) is rebuilt from its id as above; any other one (wrapped by the user, made
    with other ``make`` options, or not made by ``make``) is deep-copied ``num_envs`` times, so the
    copies keep its wrappers (an observation or reward change, a fault injection) and its state.
    An env that cannot be deep-copied raises ``ValueError`` saying what to pass instead. The
    rebuild does not see attributes of the base environment changed after ``make``: pass a
    wrapped env, or build the ``VectorEnv`` yourself, where that matters.
    """
    if num_envs < 1:
        raise ValueError(f"num_envs: expected a positive integer, got {num_envs}")
    if isinstance(env, VectorEnv):
        if env_kwargs:
            raise TypeError(f"env_kwargs {sorted(env_kwargs)} cannot be applied to an existing VectorEnv")
        mode = env.metadata.get("autoreset_mode")
        if mode not in (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP):
            raise ValueError(
                f"env: expected a VectorEnv with autoreset_mode SAME_STEP or NEXT_STEP, got {mode!r}; "
                "create it with gymnasium.make_vec(..., vector_kwargs={'autoreset_mode': "
                "gymnasium.vector.AutoresetMode.SAME_STEP}) or pass the environment id instead"
            )
        return env
    if isinstance(env, str):
        spec = gym.spec(env)
        if num_envs == 1:
            return SingleEnvVector(gym.make(env, **env_kwargs))
        if spec.vector_entry_point is not None:
            native = gym.make_vec(
                env, num_envs=num_envs, vectorization_mode="vector_entry_point", **env_kwargs
            )
            mode = native.metadata.get("autoreset_mode")
            if mode == AutoresetMode.SAME_STEP or num_envs > _LIST_VECTOR_MAX_ENVS:
                return native
            native.close()
            return EnvListVector([gym.make(env, **env_kwargs) for _ in range(num_envs)])
        if num_envs <= _LIST_VECTOR_MAX_ENVS:
            return EnvListVector([gym.make(env, **env_kwargs) for _ in range(num_envs)])
        fns = [lambda: gym.make(env, **env_kwargs) for _ in range(num_envs)]
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    if isinstance(env, gym.Env):
        if env_kwargs:
            raise TypeError(f"env_kwargs {sorted(env_kwargs)} cannot be applied to an existing Env")
        if num_envs == 1:
            return SingleEnvVector(env)
        if _as_made(env):
            return make_vector_env(env.spec.id, num_envs=num_envs, **dict(env.spec.kwargs))
        copies = _copies(env, num_envs)
        if num_envs <= _LIST_VECTOR_MAX_ENVS:
            return EnvListVector(copies)
        fns = [lambda e=e: e for e in copies]
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    raise TypeError(
        f"env: expected an environment id, a gymnasium.Env or a VectorEnv, got {type(env).__name__}"
    )


def _wrapper_types(env: gym.Env) -> list[type]:
    types = [type(env)]
    while isinstance(env, gym.Wrapper):
        env = env.env
        types.append(type(env))
    return types


def _as_made(env: gym.Env) -> bool:
    """Whether ``env`` is what ``gymnasium.make(env.spec.id, **env.spec.kwargs)`` builds: same spec
    (no wrappers added, the same make options) and the same stack of wrapper classes."""
    spec = env.spec
    if spec is None or spec.additional_wrappers:
        return False
    try:
        fresh = gym.make(spec.id, **dict(spec.kwargs))
    except Exception:  # an id that is not (or no longer) registered: copy the env instead
        return False
    try:
        return fresh.spec == spec and _wrapper_types(fresh) == _wrapper_types(env)
    finally:
        fresh.close()


def _copies(env: gym.Env, num_envs: int) -> list[gym.Env]:
    """``num_envs`` deep copies of ``env`` (its wrappers and state included)."""
    try:
        return [copy.deepcopy(env) for _ in range(num_envs)]
    except Exception as exc:
        raise ValueError(
            f"num_envs={num_envs}: env {env!r} is wrapped or not made by gymnasium.make, so it is "
            f"deep-copied for each environment, and copying it failed ({type(exc).__name__}: {exc}); "
            "pass num_envs=1, an environment id (with env_kwargs), or a VectorEnv of your wrapped envs "
            "(e.g. gymnasium.vector.SyncVectorEnv([make_wrapped] * n, autoreset_mode=SAME_STEP))"
        ) from exc


def _finite_one(a: np.ndarray) -> bool:
    # One number (one env, one action dimension): math.isfinite, far cheaper than a numpy reduction.
    return math.isfinite(a.item())


def _finite_many(a: np.ndarray) -> bool:
    return bool(np.isfinite(a).all())


def _shift(out: tuple[np.ndarray, np.ndarray], start: int) -> tuple[np.ndarray, np.ndarray]:
    # Discrete(n, start): act() returns start.., as the environment wants them.
    return (out[0] + start if start else out[0]), out[1]


class Sampler:
    """Gathers experience from a vector environment, keeping the running episodes between calls.

    ``seed`` seeds the environments (env ``i`` with ``seed + i``, gymnasium's convention) and the
    generator of the policy's action noise, so the same seed gives the same batches.

    :attr:`step_limit` caps ``steps=`` requests: the learners' loop sets it to what is left of the
    budget of ``learn(total_steps=...)`` so that the last batch stops there.
    """

    def __init__(self, env: Any, *, num_envs: int = 1, seed: int | None = None, **env_kwargs: Any) -> None:
        self.env = make_vector_env(env, num_envs=num_envs, **env_kwargs)
        self.num_envs = self.env.num_envs
        self.observation_space = self.env.single_observation_space
        self.action_space = self.env.single_action_space
        self._seed = seed
        self.generator = torch.Generator()
        if seed is not None:
            self.generator.manual_seed(int(seed))
        self._obs: np.ndarray | None = None
        self._last_mode = ""
        self._running_return = np.zeros(self.num_envs)
        self._running_length = np.zeros(self.num_envs, dtype=np.int64)
        self._fresh = np.ones(self.num_envs, dtype=bool)
        self._next_step_reset = self.env.metadata.get("autoreset_mode") == AutoresetMode.NEXT_STEP
        self._low, self._high, self._start = self._action_bounds()  # fixed per env: computed once
        self._pending_reset = np.zeros(self.num_envs, dtype=bool)  # NEXT_STEP: next step is a reset
        space = self.observation_space
        self._obs_shape = (self.num_envs, *space.shape) if isinstance(space, spaces.Box) else None
        space = self.action_space
        self._act_shape = (self.num_envs, *space.shape) if isinstance(space, spaces.Box) else (self.num_envs,)
        self._finite = _finite_one if math.prod(self._act_shape) == 1 else _finite_many
        self.step_limit: int | None = None
        """At most this many steps for a ``steps=`` request (whole vector steps, so up to
        ``num_envs - 1`` more); ``None``: no cap. ``episodes=`` requests are not capped."""
        self.total_steps = 0
        self.total_episodes = 0

    def close(self) -> None:
        self.env.close()

    def reset(self) -> None:
        """Start new episodes in every environment (the first call uses the seed)."""
        obs, _ = self.env.reset(seed=self._seed)
        self._seed = None  # later resets continue the environments' own generators
        self._obs = self._checked_obs(obs)
        self._running_return[:] = 0.0
        self._running_length[:] = 0
        self._fresh[:] = True
        self._pending_reset[:] = False

    def _checked_obs(self, obs: np.ndarray) -> np.ndarray:
        obs = np.asarray(obs)
        # The common case (a float Box batch of the right shape, all finite) in two cheap tests;
        # anything else goes through the full check, which names what is wrong.
        if not (obs.shape == self._obs_shape and obs.dtype.kind == "f" and np.isfinite(obs).all()):
            check_observation(self.observation_space, obs, name="observation from the environment")
        return obs

    def _refuse_actions(self, policy: Policy, action: np.ndarray, t: int) -> None:
        """Raise ``ValueError`` naming the policy's class: ``action`` (one vector step's actions) has
        the wrong shape or holds NaN or inf."""
        who = type(policy).__name__
        if action.shape != self._act_shape:
            space = self.action_space
            box = isinstance(space, spaces.Box)
            one = f"an action of shape {space.shape}" if box else "an integer action"
            raise ValueError(
                f"action from the policy {who}: expected shape {self._act_shape} ({one} for each of the "
                f"{self.num_envs} environments, action space {space}), got shape {action.shape}"
            )
        bad = np.flatnonzero(~np.isfinite(action).reshape(self.num_envs, -1).all(axis=1))
        raise ValueError(
            f"action from the policy {who}: expected finite values, got {action[bad[0]]!r} for env "
            f"{bad[0]} at vector step {t} of the batch (the observation it acted on was finite)"
        )

    def _actions(self, policy: Policy, obs: np.ndarray, deterministic: bool) -> tuple[np.ndarray, np.ndarray]:
        if isinstance(policy, StochasticPolicy):
            with torch.no_grad():
                x = torch.as_tensor(obs)  # raw observations, checked on arrival; features() inside
                if deterministic:
                    a = policy.mode(x)
                    logp = policy.log_prob(x, a)
                else:
                    a, logp = policy.sample_and_log_prob(x, generator=self.generator)
            return policy.to_numpy_action(a, batched=True), logp.double().numpy()
        return np.asarray(policy.act(obs, deterministic=deterministic)), np.full(self.num_envs, np.nan)

    def _acting(self, policy: Policy, deterministic: bool) -> Any:
        """``obs -> (actions as the policy's act() returns them, log-probs [N])`` for one batch.

        Policies with a ``rollout_actor(generator)`` (the MLP policies: a numpy forward pass on views
        of their weights, see :mod:`mbpg.policies._common`) act through it, made afresh per batch;
        the others through :meth:`_actions`.
        """
        make = getattr(policy, "rollout_actor", None) if isinstance(policy, StochasticPolicy) else None
        actor = make(self.generator) if make is not None else None
        if actor is None:
            return lambda obs: self._actions(policy, obs, deterministic)
        space = self.action_space
        if isinstance(space, spaces.Discrete):
            start = int(space.start)
            return lambda obs: _shift(actor(obs, deterministic), start)
        shape, dtype = (-1, *space.shape), space.dtype

        def act(obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            a, logp = actor(obs, deterministic)
            return a.astype(dtype, copy=False).reshape(shape), logp

        return act

    def sample(
        self,
        policy: Policy,
        *,
        steps: int | None = None,
        episodes: int | None = None,
        deterministic: bool = False,
    ) -> Batch:
        """Collect ``steps`` transitions (continuing) or exactly ``episodes`` fresh episodes.

        ``steps`` is capped by :attr:`step_limit` when that is set. Each vector step's actions are
        checked (shape ``[N, *action_shape]``, finite values) before they reach the environments.
        """
        steps, quota = self._start_batch(policy, steps, episodes)
        starts_fresh = self._fresh.copy()
        done_count = np.zeros(self.num_envs, dtype=np.int64)
        active = quota > 0 if quota is not None else np.ones(self.num_envs, dtype=bool)
        low, high, start = self._low, self._high, self._start
        act_shape, finite = self._act_shape, self._finite
        act = self._acting(policy, deterministic)
        single = self.num_envs == 1
        next_step_reset = self._next_step_reset

        cols: dict[str, list[np.ndarray]] = {
            k: [] for k in ("obs", "act", "rew", "next", "term", "trunc", "valid", "logp")
        }
        ep_returns: list[float] = []
        ep_lengths: list[int] = []
        t = 0
        while True:
            if quota is not None and not active.any():
                break
            if steps is not None and t * self.num_envs >= steps:
                break
            obs = self._obs
            action, logp = act(obs)
            if action.shape != act_shape or (action.dtype.kind == "f" and not finite(action)):
                self._refuse_actions(policy, action, t)
            if low is not None:
                env_action = np.clip(action, low, high)
            elif start:  # Discrete(n, start): the batch keeps indices from 0, the env wants start..
                env_action, action = action, action - start
            else:
                env_action = action
            next_obs, reward, terminated, truncated, info = self.env.step(env_action)
            next_obs = self._checked_obs(next_obs)
            reward = np.asarray(reward, dtype=np.float64)
            terminated = np.asarray(terminated, dtype=bool)
            truncated = np.asarray(truncated, dtype=bool)
            done = terminated | truncated
            any_done = done.any()
            true_next = next_obs
            if any_done and not next_step_reset:
                true_next = next_obs.copy()
                final = info["final_obs"]
                for i in np.flatnonzero(done):
                    true_next[i] = final[i]
            if next_step_reset:
                valid = active & ~self._pending_reset
                self._pending_reset = done
            else:
                valid = active
            cols["obs"].append(obs)
            cols["act"].append(action)
            cols["rew"].append(reward)
            cols["next"].append(true_next)
            cols["term"].append(terminated)
            cols["trunc"].append(truncated)
            cols["valid"].append(valid)
            cols["logp"].append(logp)

            self._running_return += np.where(valid, reward, 0.0)
            self._running_length += valid
            if any_done:
                for i in np.flatnonzero(done & valid):
                    ep_returns.append(float(self._running_return[i]))
                    ep_lengths.append(int(self._running_length[i]))
                if single and done[0]:
                    # One env: episode boundaries are the policy's too. With several envs a stateful
                    # policy sees a batch of interleaved episodes and keeps its state per batch row.
                    policy.reset()
                self._running_return[done] = 0.0
                self._running_length[done] = 0
                # Whether the next valid step of each env begins an episode (a reset step leaves it).
                self._fresh = np.where(valid, done, self._fresh)
                if quota is not None:
                    done_count += done & valid
                    active = done_count < quota
            else:
                self._fresh = self._fresh & ~valid
            self._obs = next_obs
            t += 1

        batch = _stacked_batch(cols, ep_returns, ep_lengths, starts_fresh)
        self.total_steps += batch.num_steps
        self.total_episodes += batch.num_episodes
        return batch

    def _start_batch(
        self, policy: Policy, steps: int | None, episodes: int | None
    ) -> tuple[int | None, np.ndarray | None]:
        """Check :meth:`sample`'s budget and reset where the batch starts afresh; returns ``(steps,
        quota)``: ``steps`` capped by :attr:`step_limit`, each env's number of episodes (None in steps
        mode)."""
        if (steps is None) == (episodes is None):
            raise ValueError(f"give exactly one of steps or episodes, got steps={steps}, episodes={episodes}")
        if steps is not None and steps < 1:
            raise ValueError(f"steps: expected a positive integer, got {steps}")
        if episodes is not None and episodes < 1:
            raise ValueError(f"episodes: expected a positive integer, got {episodes}")
        if steps is not None and self.step_limit is not None:
            steps = max(1, min(steps, int(self.step_limit)))
        # Episodes mode starts from fresh resets; so does steps mode after an episodes-mode batch,
        # whose surplus steps were not counted into the running episodes.
        if episodes is not None or self._obs is None or self._last_mode == "episodes":
            self.reset()
            policy.reset()  # a planner's warm start belongs to the episodes it planned for
        self._last_mode = "episodes" if episodes is not None else "steps"
        if episodes is None:
            return steps, None
        # Fixed per-env quotas (see the module docstring for why).
        quota = np.full(self.num_envs, episodes // self.num_envs)
        quota[: episodes % self.num_envs] += 1
        return steps, quota

    def _action_bounds(self) -> tuple[np.ndarray | None, np.ndarray | None, int]:
        """``(low, high)`` to clip Box actions to (None if unbounded) and a Discrete space's start."""
        space = self.action_space
        if isinstance(space, spaces.Box) and (np.isfinite(space.low).any() or np.isfinite(space.high).any()):
            return space.low, space.high, 0
        return None, None, int(space.start) if isinstance(space, spaces.Discrete) else 0


def _stacked_batch(
    cols: dict[str, list[np.ndarray]],
    ep_returns: list[float],
    ep_lengths: list[int],
    starts_fresh: np.ndarray,
) -> Batch:
    """The :class:`Batch` of the per-step columns :meth:`Sampler.sample` collected."""
    return Batch(
        obs=np.stack(cols["obs"]),
        actions=np.stack(cols["act"]),
        rewards=np.stack(cols["rew"]),
        next_obs=np.stack(cols["next"]),
        terminated=np.stack(cols["term"]),
        truncated=np.stack(cols["trunc"]),
        valid=np.stack(cols["valid"]),
        log_probs=np.stack(cols["logp"]),
        episode_returns=np.asarray(ep_returns),
        episode_lengths=np.asarray(ep_lengths, dtype=np.int64),
        starts_fresh=starts_fresh,
    )


def collect(
    policy: Policy,
    env: Any,
    *,
    steps: int | None = None,
    episodes: int | None = None,
    num_envs: int = 1,
    seed: int | None = None,
    deterministic: bool = False,
) -> Batch:
    """One batch from a fresh :class:`Sampler` (``steps=`` or ``episodes=``; see the module docstring)."""
    sampler = Sampler(env, num_envs=num_envs, seed=seed)
    try:
        return sampler.sample(policy, steps=steps, episodes=episodes, deterministic=deterministic)
    finally:
        # Environments made here (from an id, or copies of an Env) are closed; the caller's are not.
        if not isinstance(env, VectorEnv) and (not isinstance(env, gym.Env) or num_envs > 1):
            sampler.close()


def first_nonfinite_reward(batch: Batch) -> tuple[int, int, int, int] | None:
    """Where the first NaN or inf reward of ``batch``'s valid steps is, or ``None`` if all are finite.

    Returns ``(t, n, episode, step)``: vector step ``t`` of the batch, environment ``n``, the
    ``episode``-th episode (from 0) of that environment's column in the batch (in ``steps=`` mode
    the first may have begun in an earlier batch) and its ``step``-th valid step (from 0) in it.
    """
    bad = batch.valid & ~np.isfinite(batch.rewards)
    if not bad.any():
        return None
    t, n = (int(i) for i in np.argwhere(bad)[0])
    valid, done = batch.valid[:t, n], batch.dones[:t, n] & batch.valid[:t, n]
    ends = np.flatnonzero(done)
    episode = len(ends)
    step = int(valid[ends[-1] + 1 :].sum()) if len(ends) else int(valid.sum())
    return t, n, episode, step


@dataclass(frozen=True)
class Evaluation:
    """Returns ``[E]`` and lengths ``[E]`` of evaluation episodes, with their mean and std."""

    returns: np.ndarray
    lengths: np.ndarray

    @property
    def mean(self) -> float:
        return float(np.mean(self.returns))

    @property
    def std(self) -> float:
        return float(np.std(self.returns))


def evaluate(
    policy: Policy,
    env: Any,
    *,
    episodes: int = 10,
    seed: int | None = None,
    deterministic: bool = True,
    num_envs: int | None = None,
) -> Evaluation:
    """Undiscounted return of ``episodes`` complete episodes of ``policy`` on ``env``.

    ``deterministic=True`` takes each policy's mode (the mean of a Gaussian); pass False for
    problems whose optimum is stochastic (rock-paper-scissors, the aliased gridworld).

    A NaN or inf reward raises ``ValueError`` naming the environment, episode and step where it
    came, and so does a return that overflowed; a non-finite action raises naming the policy.
    """
    if num_envs is None:
        num_envs = min(episodes, 8) if not isinstance(env, (gym.Env, VectorEnv)) else 1
    batch = collect(policy, env, episodes=episodes, num_envs=num_envs, seed=seed, deterministic=deterministic)
    where = first_nonfinite_reward(batch)
    if where is not None:
        t, n, episode, step = where
        raise ValueError(
            f"evaluate: reward from the environment: expected finite values, got "
            f"{batch.rewards[t, n]} at step {step} of episode {episode} of env {n}; the returns would be "
            "meaningless"
        )
    overflow = np.flatnonzero(~np.isfinite(batch.episode_returns))
    if len(overflow):
        raise ValueError(
            f"evaluate: the return of episode {int(overflow[0])} is {batch.episode_returns[overflow[0]]} "
            "although each of its rewards is finite (their sum overflowed)"
        )
    return Evaluation(returns=batch.episode_returns, lengths=batch.episode_lengths)
