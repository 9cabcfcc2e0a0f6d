"""Demonstrations: complete episodes of any policy, with their spaces, saved as ``.npz`` without pickle.

A :class:`Demonstrations` holds ``M`` transitions of ``E`` complete episodes laid end to end
(episode ``e`` is rows ``episode_starts[e] : episode_starts[e] + episode_lengths[e]``), the spaces
they came from (as plain arrays, enough to check that a policy or an environment fits), and the
expert's name. Actions are stored as :class:`mbpg.rollout.Batch` stores them: a Box action as the
policy returned it (before the sampler clips it to the bounds), a Discrete action as an index from 0
whatever the space's ``start``, which is how the policies' distributions index actions.

Files are ``numpy.savez`` archives of plain arrays (loaded with ``allow_pickle=False``, so a file
cannot run code), written atomically: a crash leaves the old file or none, never half of one.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from gymnasium.vector import VectorEnv

from mbpg.checkpoint import atomic_write
from mbpg.interfaces import Policy
from mbpg.rollout import Sampler

FORMAT = "imitation-demonstrations-v1"
SPACE_KINDS = ("box", "discrete")


@dataclass(frozen=True)
class SpaceSpec:
    """A Box or Discrete space as plain values: ``kind`` ("box" | "discrete"), ``shape``, ``dtype``
    (a numpy dtype name), ``low``/``high`` (Box bounds, ``shape``; empty for Discrete), ``n`` and
    ``start`` (Discrete; 0 for Box)."""

    kind: str
    shape: tuple[int, ...]
    dtype: str
    low: np.ndarray = field(repr=False)
    high: np.ndarray = field(repr=False)
    n: int = 0
    start: int = 0

    def __post_init__(self) -> None:
        if self.kind not in SPACE_KINDS:
            raise ValueError(f"SpaceSpec.kind: expected one of {SPACE_KINDS}, got {self.kind!r}")

    @classmethod
    def of(cls, space: spaces.Space, *, name: str = "space") -> SpaceSpec:
        if isinstance(space, spaces.Box):
            return cls(
                "box",
                tuple(int(s) for s in space.shape),
                np.dtype(space.dtype).name,
                np.asarray(space.low, dtype=np.float64).copy(),
                np.asarray(space.high, dtype=np.float64).copy(),
            )
        if isinstance(space, spaces.Discrete):
            empty = np.zeros(0)
            return cls(
                "discrete", (), np.dtype(space.dtype).name, empty, empty, int(space.n), int(space.start)
            )
        raise TypeError(f"{name}: expected gymnasium.spaces.Box or Discrete, got {space!r}")

    def mismatch(self, other: SpaceSpec) -> str | None:
        """A description of the first difference from ``other``, or None when they match."""
        for attr in ("kind", "shape", "dtype", "n", "start"):
            if getattr(self, attr) != getattr(other, attr):
                return f"{attr} {getattr(self, attr)!r} != {getattr(other, attr)!r}"
        for attr in ("low", "high"):
            a, b = getattr(self, attr), getattr(other, attr)
            if a.shape != b.shape or not np.array_equal(a, b):
                return f"{attr} {a.tolist()} != {b.tolist()}"
        return None

    def to_arrays(self, prefix: str) -> dict[str, np.ndarray]:
        return {
            f"{prefix}_kind": np.array(self.kind),
            f"{prefix}_shape": np.asarray(self.shape, dtype=np.int64),
            f"{prefix}_dtype": np.array(self.dtype),
            f"{prefix}_low": self.low,
            f"{prefix}_high": self.high,
            f"{prefix}_n": np.array(self.n, dtype=np.int64),
            f"{prefix}_start": np.array(self.start, dtype=np.int64),
        }

    @classmethod
    def from_arrays(cls, data: Any, prefix: str) -> SpaceSpec:
        return cls(
            str(data[f"{prefix}_kind"][()]),
            tuple(int(s) for s in data[f"{prefix}_shape"]),
            str(data[f"{prefix}_dtype"][()]),
            np.asarray(data[f"{prefix}_low"], dtype=np.float64),
            np.asarray(data[f"{prefix}_high"], dtype=np.float64),
            int(data[f"{prefix}_n"][()]),
            int(data[f"{prefix}_start"][()]),
        )


_ARRAY_KEYS = ("observations", "actions", "rewards", "episode_lengths", "terminated")


@dataclass(frozen=True)
class Demonstrations:
    """``E`` complete episodes, ``M`` transitions in all.

    * ``observations [M, *obs_shape]``, ``actions [M, *act_shape]`` (Discrete: indices from 0),
      ``rewards [M]`` (float64);
    * ``episode_lengths [E]`` (int64, each >= 1, summing to ``M``), ``terminated [E]`` (bool:
      ended in a terminal state rather than truncated);
    * ``observation_space``, ``action_space``: :class:`SpaceSpec` of the spaces they came from;
    * ``name``: who demonstrated (the expert's name).

    Construction validates everything: empty demonstrations, NaN or inf anywhere, observations or
    actions outside their space's shape, lengths that do not add up, all raise ``ValueError``.
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    episode_lengths: np.ndarray
    terminated: np.ndarray
    observation_space: SpaceSpec
    action_space: SpaceSpec
    name: str = "expert"

    def __post_init__(self) -> None:
        obs, act = np.asarray(self.observations), np.asarray(self.actions)
        rew = np.asarray(self.rewards, dtype=np.float64)
        lengths = np.asarray(self.episode_lengths)
        term = np.asarray(self.terminated, dtype=bool)
        M = len(obs)
        if M == 0 or len(lengths) == 0:
            raise ValueError("demonstrations: expected at least one transition, got none (empty)")
        if lengths.ndim != 1 or not np.issubdtype(lengths.dtype, np.integer) or np.any(lengths < 1):
            raise ValueError(f"episode_lengths: expected positive integers [E], got {lengths!r}")
        if int(lengths.sum()) != M:
            raise ValueError(
                f"episode_lengths: expected them to sum to {M} transitions, got {int(lengths.sum())}"
            )
        if term.shape != lengths.shape:
            raise ValueError(f"terminated: expected shape {lengths.shape}, got {term.shape}")
        for what, arr, spec in (
            ("observations", obs, self.observation_space),
            ("actions", act, self.action_space),
        ):
            if arr.shape != (M, *spec.shape):
                raise ValueError(f"{what}: expected shape {(M, *spec.shape)} for its space, got {arr.shape}")
            if not np.issubdtype(arr.dtype, np.number):
                raise ValueError(f"{what}: expected a numeric array, got dtype {arr.dtype}")
            if not np.all(np.isfinite(arr)):
                bad = int(np.flatnonzero(~np.isfinite(arr.reshape(M, -1)).all(axis=1))[0])
                raise ValueError(f"{what}: NaN or inf at transition {bad}")
        if rew.shape != (M,):
            raise ValueError(f"rewards: expected shape ({M},), got {rew.shape}")
        if not np.all(np.isfinite(rew)):
            raise ValueError(f"rewards: NaN or inf at transition {int(np.flatnonzero(~np.isfinite(rew))[0])}")
        if self.action_space.kind == "discrete" and (
            np.any(act != np.round(act)) or np.any(act < 0) or np.any(act >= self.action_space.n)
        ):
            raise ValueError(
                f"actions: expected indices in [0, {self.action_space.n}) for a Discrete action space"
            )
        object.__setattr__(self, "observations", obs)
        object.__setattr__(self, "actions", act)
        object.__setattr__(self, "rewards", rew)
        object.__setattr__(self, "episode_lengths", lengths.astype(np.int64))
        object.__setattr__(self, "terminated", term)
        object.__setattr__(self, "name", str(self.name))

    def __len__(self) -> int:
        return len(self.observations)

    @property
    def num_episodes(self) -> int:
        return len(self.episode_lengths)

    @property
    def episode_starts(self) -> np.ndarray:
        """Row of each episode's first transition: ``[E]``."""
        return np.concatenate([[0], np.cumsum(self.episode_lengths)[:-1]]).astype(np.int64)

    def episode_returns(self, discount: float = 1.0) -> np.ndarray:
        """Discounted return of each episode from its first step: ``[E]``."""
        t = np.arange(len(self)) - np.repeat(self.episode_starts, self.episode_lengths)
        episode = np.repeat(np.arange(self.num_episodes), self.episode_lengths)
        return np.bincount(episode, weights=self.rewards * discount**t, minlength=self.num_episodes)

    def transitions(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(obs, actions, rewards, next_obs, terminated)`` of every transition whose next
        observation is known, for a replay buffer (:meth:`mbpg.learners.DDPG.add_transitions`).

        The next observation of step ``t`` is the observation of step ``t + 1``. No final
        observation is kept, so the last step of a truncated episode is left out; the last step of
        a terminated episode is kept with its own observation as ``next_obs`` (a terminal
        transition's target does not look at it) and ``terminated`` 1.
        """
        last = self.episode_starts + self.episode_lengths - 1
        is_last = np.zeros(len(self), dtype=bool)
        is_last[last] = True
        keep = ~is_last
        keep[last[self.terminated]] = True
        rows = np.flatnonzero(keep)
        nxt = np.minimum(rows + 1, len(self) - 1)
        nxt = np.where(is_last[rows], rows, nxt)
        return (
            self.observations[rows],
            self.actions[rows],
            self.rewards[rows],
            self.observations[nxt],
            is_last[rows].astype(np.float64),
        )

    def returns_summary(self, discount: float = 1.0) -> dict[str, float]:
        """``mean``, ``std``, ``min``, ``max`` of :meth:`episode_returns`, and ``episodes``."""
        r = self.episode_returns(discount)
        return {
            "mean": float(r.mean()),
            "std": float(r.std()),
            "min": float(r.min()),
            "max": float(r.max()),
            "episodes": float(len(r)),
        }

    def slice(self, episodes: Any) -> Demonstrations:
        """The episodes selected by ``episodes`` (a ``slice``, an index or a sequence of indices)."""
        idx = np.arange(self.num_episodes)[episodes]
        idx = np.atleast_1d(idx)
        if len(idx) == 0:
            raise ValueError(f"episodes: selects no episode out of {self.num_episodes}")
        starts, lengths = self.episode_starts, self.episode_lengths
        rows = np.concatenate([np.arange(starts[e], starts[e] + lengths[e]) for e in idx])
        return Demonstrations(
            self.observations[rows],
            self.actions[rows],
            self.rewards[rows],
            lengths[idx],
            self.terminated[idx],
            self.observation_space,
            self.action_space,
            self.name,
        )

    def merge(self, other: Demonstrations) -> Demonstrations:
        """``self``'s episodes followed by ``other``'s; the spaces must match. The name is kept when
        both agree, else joined with ``+``."""
        if not isinstance(other, Demonstrations):
            raise TypeError(f"other: expected Demonstrations, got {type(other).__name__}")
        for what in ("observation_space", "action_space"):
            diff = getattr(self, what).mismatch(getattr(other, what))
            if diff is not None:
                raise ValueError(f"merge: {what} does not match: {diff}")
        name = self.name if self.name == other.name else f"{self.name}+{other.name}"
        return Demonstrations(
            np.concatenate([self.observations, other.observations]),
            np.concatenate([self.actions, other.actions]),
            np.concatenate([self.rewards, other.rewards]),
            np.concatenate([self.episode_lengths, other.episode_lengths]),
            np.concatenate([self.terminated, other.terminated]),
            self.observation_space,
            self.action_space,
            name,
        )

    def check_fits(self, target: Any) -> None:
        """Raise ``ValueError`` naming the mismatch unless ``target``'s spaces are these.

        ``target``: anything with ``observation_space`` and ``action_space`` (a policy, a
        ``gymnasium.Env``, a :class:`mbpg.rollout.Sampler`), or a pair ``(observation_space,
        action_space)``. A ``VectorEnv`` is checked through its single spaces.
        """
        if isinstance(target, VectorEnv):
            pair = (target.single_observation_space, target.single_action_space)
        elif isinstance(target, tuple) and len(target) == 2:
            pair = target
        elif hasattr(target, "observation_space") and hasattr(target, "action_space"):
            pair = (target.observation_space, target.action_space)
        else:
            raise TypeError(
                "target: expected a policy or environment (with observation_space and action_space) or a "
                f"pair of spaces, got {type(target).__name__}"
            )
        who = type(target).__name__ if not isinstance(target, tuple) else "the given spaces"
        for what, mine, space in (
            ("observation_space", self.observation_space, pair[0]),
            ("action_space", self.action_space, pair[1]),
        ):
            diff = mine.mismatch(SpaceSpec.of(space, name=f"{who}.{what}"))
            if diff is not None:
                raise ValueError(
                    f"demonstrations {self.name!r} do not fit {who}: {what} differs "
                    f"(demonstrations vs {who}): {diff}"
                )

    def save(self, path: str | Path, *, overwrite: bool = False) -> Path:
        """Write to ``path`` (used as given) atomically; refuse an existing file unless ``overwrite``."""
        path = Path(path)
        if path.exists() and not overwrite:
            raise FileExistsError(f"{path}: file exists; pass overwrite=True to replace it")
        arrays = {
            "format": np.array(FORMAT),
            "name": np.array(self.name),
            **{k: getattr(self, k) for k in _ARRAY_KEYS},
            **self.observation_space.to_arrays("obs"),
            **self.action_space.to_arrays("act"),
        }
        return atomic_write(path, lambda fh: np.savez(fh, **arrays))

    @classmethod
    def load(cls, path: str | Path) -> Demonstrations:
        """Read a file written by :meth:`save`; ``ValueError`` naming the file and the reason for a
        file of another format, a truncated one, or one whose contents do not validate."""
        path = Path(path)
        if not path.is_file():
            raise FileNotFoundError(f"{path}: no such demonstrations file")
        try:
            data = np.load(path, allow_pickle=False)
        except (ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
            raise ValueError(f"{path}: not a demonstrations file of format {FORMAT!r}: {exc}") from exc
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError(
                f"{path}: expected an .npz archive written by Demonstrations.save (format {FORMAT!r}), "
                f"got a single .npy array of shape {np.shape(data)}"
            )
        try:
            with data:
                found = str(data["format"][()]) if "format" in data.files else None
                if found != FORMAT:
                    raise ValueError(f"expected format {FORMAT!r}, got {found!r}")
                arrays = {k: data[k] for k in _ARRAY_KEYS}
                obs_spec, act_spec = SpaceSpec.from_arrays(data, "obs"), SpaceSpec.from_arrays(data, "act")
                name = str(data["name"][()])
        except (ValueError, KeyError, OSError, EOFError, zipfile.BadZipFile) as exc:
            raise ValueError(f"{path}: not a demonstrations file of format {FORMAT!r}: {exc}") from exc
        try:
            return cls(**arrays, observation_space=obs_spec, action_space=act_spec, name=name)
        except ValueError as exc:
            raise ValueError(f"{path}: invalid demonstrations: {exc}") from exc


def expert_name(expert: Any) -> str:
    """``expert.name`` when it is a string, else the class name."""
    name = getattr(expert, "name", None)
    return name if isinstance(name, str) else type(expert).__name__


def collect_demonstrations(
    expert: Policy,
    env: Any,
    *,
    episodes: int,
    seed: int | None,
    num_envs: int = 1,
    deterministic: bool = True,
    name: str | None = None,
    env_kwargs: dict[str, Any] | None = None,
) -> Demonstrations:
    """``episodes`` complete episodes of ``expert`` on ``env`` (an id, an ``Env`` or a ``VectorEnv``).

    Rolled out by :class:`mbpg.rollout.Sampler` (fixed per-environment quotas, so short episodes
    are not over-represented); ``deterministic`` takes a stochastic expert's mode. ``env_kwargs``
    go to ``gymnasium.make`` for an environment id (``{"preset": "cartpole"}``).
    """
    if not isinstance(expert, Policy):
        raise TypeError(
            f"expert: expected an mbpg Policy (act, observation_space, action_space), got {expert!r}"
        )
    demos, _ = record_episodes(
        expert,
        env,
        episodes=episodes,
        seed=seed,
        num_envs=num_envs,
        deterministic=deterministic,
        name=expert_name(expert) if name is None else name,
        env_kwargs=env_kwargs,
    )
    return demos


def record_episodes(
    policy: Policy,
    env: Any,
    *,
    episodes: int,
    seed: int | None,
    num_envs: int,
    deterministic: bool,
    name: str,
    env_kwargs: dict[str, Any] | None = None,
) -> tuple[Demonstrations, Any]:
    """:func:`collect_demonstrations`'s rollout: the :class:`Demonstrations` and the sampler's
    padded episodes (``.log_probs``, ``.mask``, ``[E, L]``) they were cut from."""
    sampler = Sampler(env, num_envs=num_envs, seed=seed, **(env_kwargs or {}))
    try:
        batch = sampler.sample(policy, episodes=episodes, deterministic=deterministic)
    finally:
        if not isinstance(env, (gym.Env, VectorEnv)):
            sampler.close()
    eps = batch.episodes()
    mask = eps.mask
    demos = Demonstrations(
        observations=eps.obs[mask],
        actions=eps.actions[mask],
        rewards=eps.rewards[mask],
        episode_lengths=eps.lengths,
        terminated=eps.terminated,
        observation_space=SpaceSpec.of(sampler.observation_space, name="env.observation_space"),
        action_space=SpaceSpec.of(sampler.action_space, name="env.action_space"),
        name=name,
    )
    return demos, eps
