"""Replay buffers of the off-policy learners, and the gradient-step plumbing they share.

* :class:`ReplayBuffer` — the ring buffer of :class:`~mbpg.learners.DDPG`, :class:`~mbpg.learners.TD3`
  and :class:`~mbpg.learners.SAC` (float32 torch tensors allocated once, with numpy views of the
  same memory; minibatches are gathered with one ``index_select`` per field).
* :class:`MixedReplay` — the inner learner's buffer under :class:`~mbpg.learners.DynaPG`: real
  transitions in one :class:`ReplayBuffer`, model rollouts in another, minibatches drawn from both
  in a fixed ratio.

Both have ``size``, ``add(obs, actions, rewards, next_obs, terminated)``,
``sample(batch_size, rng) -> (obs, actions, rewards, next_obs, terminated)`` and
``state()`` / ``load_state(state)`` for checkpoints.

The shared mechanics of a gradient step, written once for DDPG, TD3 and SAC (profiled on
Pendulum-v1: the matrix products of the 256-256 networks take most of the time, then Adam's
per-parameter loops and the Python around each step):

* :func:`adam` — Adam with ``fused=True`` (one kernel for all parameters instead of a loop of small
  tensor operations per parameter);
* :func:`parameter_pairs` and :func:`polyak_update` — ``theta' <- tau theta + (1 - tau) theta'`` as
  one ``lerp_`` per tensor under ``torch.no_grad``, over pairs listed once;
* :func:`actor_backward` — backpropagate the actor's loss into the actor's parameters only: the
  critic's weight gradients, which the actor step throws away, are never computed.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import torch


def adam(parameters: Iterable[torch.nn.Parameter], learning_rate: float) -> torch.optim.Adam:
    """``torch.optim.Adam`` over ``parameters`` with the fused implementation (public on CPU since
    torch 2.4): the same update rule (Kingma & Ba 2015, Algorithm 1) in one kernel per step."""
    return torch.optim.Adam(list(parameters), lr=learning_rate, fused=True)


def parameter_pairs(
    *modules: tuple[torch.nn.Module, torch.nn.Module],
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """``(parameter, target parameter)`` of each ``(net, target)`` pair, listed once at construction
    (walking a module's parameters costs more than averaging them; loading a state dict copies into
    the same tensors, so the list stays valid)."""
    return [
        (p, tp)
        for net, target in modules
        for p, tp in zip(net.parameters(), target.parameters(), strict=True)
    ]


def polyak_update(pairs: Iterable[tuple[torch.Tensor, torch.Tensor]], tau: float) -> None:
    """Polyak averaging ``theta' <- theta' + tau (theta - theta')`` of each ``(parameter, target)``
    pair of :func:`parameter_pairs` (Lillicrap et al. 2016, Algorithm 1), without building a graph."""
    with torch.no_grad():
        for p, tp in pairs:
            tp.lerp_(p, tau)


def actor_backward(loss: torch.Tensor, actor_parameters: Sequence[torch.Tensor]) -> None:
    """``loss.backward()`` accumulating gradients into ``actor_parameters`` only.

    The actor losses of DDPG, TD3 and SAC go through the critic ``Q(s, pi(s))``; backpropagating
    with ``inputs=`` the actor's parameters computes the critic's input gradients but not its weight
    gradients (a third of the critic's backward pass), and leaves the critic's ``.grad`` untouched.
    """
    loss.backward(inputs=list(actor_parameters))


class ReplayBuffer:
    """A ring buffer of transitions (numpy): ``obs, actions, rewards, next_obs, terminated``."""

    def __init__(self, capacity: int, obs_shape: tuple[int, ...], act_dim: int) -> None:
        self.capacity = capacity
        # Torch storage allocated once; the numpy attributes are views of the same memory (adding
        # writes through them, sampling gathers from the tensors without a copy to torch).
        self._tensors = {
            "obs": torch.zeros((capacity, *obs_shape), dtype=torch.float32),
            "actions": torch.zeros((capacity, act_dim), dtype=torch.float32),
            "rewards": torch.zeros(capacity, dtype=torch.float32),
            "next_obs": torch.zeros((capacity, *obs_shape), dtype=torch.float32),
            "terminated": torch.zeros(capacity, dtype=torch.float32),
        }
        self.obs = self._tensors["obs"].numpy()
        self.next_obs = self._tensors["next_obs"].numpy()
        self.actions = self._tensors["actions"].numpy()
        self.rewards = self._tensors["rewards"].numpy()
        self.terminated = self._tensors["terminated"].numpy()
        self.size = 0
        self.pos = 0

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> None:
        """Append ``M`` transitions (leading axis); past ``capacity`` the oldest are overwritten."""
        count = len(rewards)
        if count == 0:
            return
        if count > self.capacity:  # only the newest rows fit
            obs, actions, rewards, next_obs, terminated = (
                x[-self.capacity :] for x in (obs, actions, rewards, next_obs, terminated)
            )
            self.pos = (self.pos + count - self.capacity) % self.capacity
            count = self.capacity
        idx = (self.pos + np.arange(count)) % self.capacity
        self.obs[idx] = obs
        self.actions[idx] = actions
        self.rewards[idx] = rewards
        self.next_obs[idx] = next_obs
        self.terminated[idx] = terminated
        self.pos = int((self.pos + count) % self.capacity)
        self.size = min(self.size + count, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        """``batch_size`` stored rows drawn uniformly with replacement with ``rng``: ``(obs, actions,
        rewards, next_obs, terminated)`` as float32 tensors (leading axis ``batch_size``)."""
        idx = torch.from_numpy(rng.integers(0, self.size, size=batch_size))
        t = self._tensors
        return tuple(
            t[name].index_select(0, idx) for name in ("obs", "actions", "rewards", "next_obs", "terminated")
        )

    def state(self) -> dict[str, Any]:
        """The stored rows (tensors) and the write position, for a checkpoint."""
        n = self.size
        # Tensors over the first n rows alone (from the numpy views), so a checkpoint holds n rows.
        return {name: torch.from_numpy(getattr(self, name)[:n]) for name in self._tensors} | {"pos": self.pos}

    def load_state(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state` returned (into a buffer of at least that many rows)."""
        n = len(state["rewards"])
        for name in ("obs", "actions", "rewards", "next_obs", "terminated"):
            self._tensors[name][:n] = state[name]
        self.size, self.pos = n, int(state["pos"])


class MixedReplay:
    """The inner learner's replay buffer under DynaPG: real transitions are added to ``real``;
    minibatches are ``round(real_ratio * B)`` real rows and the rest model rows (all real while
    the model buffer is empty). ``size`` is the real size, so the inner learner's warm-up checks
    count real data."""

    def __init__(self, real: ReplayBuffer, model: ReplayBuffer, real_ratio: float) -> None:
        self.real, self.model, self.real_ratio = real, model, float(real_ratio)

    @property
    def size(self) -> int:
        return self.real.size

    def add(self, obs, actions, rewards, next_obs, terminated) -> None:
        self.real.add(obs, actions, rewards, next_obs, terminated)

    def sample(self, batch_size: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        if self.model.size == 0:
            return self.real.sample(batch_size, rng)
        num_real = int(round(self.real_ratio * batch_size))
        if num_real == 0:
            return self.model.sample(batch_size, rng)
        if num_real == batch_size:
            return self.real.sample(batch_size, rng)
        real = self.real.sample(num_real, rng)
        model = self.model.sample(batch_size - num_real, rng)
        return tuple(torch.cat([a, b]) for a, b in zip(real, model, strict=True))

    def state(self) -> dict[str, Any]:
        return {"real": self.real.state(), "model": self.model.state()}

    def load_state(self, state: dict[str, Any]) -> None:
        self.real.load_state(state["real"])
        self.model.load_state(state["model"])


def checked_transitions(
    obs_shape: tuple[int, ...],
    act_dim: int,
    obs: Any,
    actions: Any,
    rewards: Any,
    next_obs: Any,
    terminated: Any,
) -> dict[str, np.ndarray]:
    """``M`` given transitions (e.g. demonstrations) as float64 arrays keyed as
    :meth:`ReplayBuffer.add` takes them, checked: ``obs``, ``next_obs`` ``[M, *obs_shape]``,
    ``actions [M, act_dim]``, ``rewards [M]``, ``terminated [M]``, all finite; a wrong shape or a
    NaN/inf raises ``ValueError`` naming the array."""
    count = len(np.atleast_1d(rewards))
    shapes = {
        "obs": (count, *obs_shape),
        "actions": (count, act_dim),
        "rewards": (count,),
        "next_obs": (count, *obs_shape),
        "terminated": (count,),
    }
    arrays = {}
    for name, value in zip(shapes, (obs, actions, rewards, next_obs, terminated), strict=True):
        arr = np.asarray(value, dtype=np.float64)
        if arr.shape != shapes[name]:
            raise ValueError(f"{name}: expected shape {shapes[name]} (M = {count} rewards), got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: expected finite values, got NaN or inf")
        arrays[name] = arr
    return arrays


def check_buffer_holds_batch(config: Any) -> None:
    """``config.buffer_size >= config.batch_size`` (a minibatch is drawn from the buffer), else a
    ``ValueError`` naming the config's field."""
    if config.buffer_size < config.batch_size:
        raise ValueError(
            f"{type(config).__name__}.buffer_size: expected at least batch_size ({config.batch_size}: a "
            f"minibatch is drawn from the buffer), got {config.buffer_size}"
        )
