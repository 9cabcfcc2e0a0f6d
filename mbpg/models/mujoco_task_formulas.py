"""The formulas of :mod:`mbpg.models.mujoco_tasks`, written once for numpy and torch.

Reward, termination and state <-> observation maps of gymnasium's MuJoCo tasks
(``gymnasium/envs/mujoco/<task>_v5.py``), as module-level functions over frozen parameter
dataclasses (so the ``functools.partial`` objects built from them pickle). Every function takes
numpy arrays or torch tensors with any leading batch axes ``[..., n]`` and returns the same kind;
the torch results are differentiable by autograd. :func:`mbpg.models.mujoco_tasks.task_functions`
reads the parameters from the env's model and options.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

#: The bound of the velocity clip in Hopper's, Walker2d's and InvertedDoublePendulum's observation.
_VEL_CLIP = 10.0


# ----------------------------------------------------------------------------------------------
# The operations the maths uses, for numpy and for torch.


class _NumpyOps:
    sin = staticmethod(np.sin)
    cos = staticmethod(np.cos)
    sqrt = staticmethod(np.sqrt)
    abs = staticmethod(np.abs)
    atan2 = staticmethod(np.arctan2)
    isfinite = staticmethod(np.isfinite)

    @staticmethod
    def clip(x: np.ndarray, lo: float, hi: float) -> np.ndarray:
        return np.clip(x, lo, hi)

    @staticmethod
    def sum(x: np.ndarray) -> np.ndarray:
        return np.sum(x, axis=-1)

    @staticmethod
    def all(x: np.ndarray) -> np.ndarray:
        return np.all(x, axis=-1)

    @staticmethod
    def cat(parts: list[np.ndarray]) -> np.ndarray:
        return np.concatenate(parts, axis=-1)

    @staticmethod
    def stack(parts: list[np.ndarray]) -> np.ndarray:
        return np.stack(parts, axis=-1)

    @staticmethod
    def zeros(like: np.ndarray, n: int) -> np.ndarray:
        return np.zeros((*like.shape[:-1], n), dtype=like.dtype)

    @staticmethod
    def as_float(mask: np.ndarray, like: np.ndarray) -> np.ndarray:
        return np.asarray(mask).astype(like.dtype)

    @staticmethod
    def false(like: np.ndarray) -> np.ndarray:
        return np.zeros(like.shape[:-1], dtype=bool)


class _TorchOps:
    sin = staticmethod(torch.sin)
    cos = staticmethod(torch.cos)
    sqrt = staticmethod(torch.sqrt)
    abs = staticmethod(torch.abs)
    atan2 = staticmethod(torch.atan2)
    isfinite = staticmethod(torch.isfinite)

    @staticmethod
    def clip(x: torch.Tensor, lo: float, hi: float) -> torch.Tensor:
        return torch.clamp(x, lo, hi)

    @staticmethod
    def sum(x: torch.Tensor) -> torch.Tensor:
        return torch.sum(x, dim=-1)

    @staticmethod
    def all(x: torch.Tensor) -> torch.Tensor:
        return torch.all(x, dim=-1)

    @staticmethod
    def cat(parts: list[torch.Tensor]) -> torch.Tensor:
        return torch.cat(parts, dim=-1)

    @staticmethod
    def stack(parts: list[torch.Tensor]) -> torch.Tensor:
        return torch.stack(parts, dim=-1)

    @staticmethod
    def zeros(like: torch.Tensor, n: int) -> torch.Tensor:
        return torch.zeros((*like.shape[:-1], n), dtype=like.dtype, device=like.device)

    @staticmethod
    def as_float(mask: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return mask.to(like.dtype)

    @staticmethod
    def false(like: torch.Tensor) -> torch.Tensor:
        return torch.zeros(like.shape[:-1], dtype=torch.bool, device=like.device)


def _inputs(*named: tuple[str, Any, int]) -> tuple[Any, list[Any]]:
    """The ops for ``(name, array, last-axis size)`` triples and the arrays, checked.

    All arrays must be torch tensors or all array-likes (made numpy arrays; integer ones become
    float64); their last axes must have the given sizes and their leading axes must agree.
    """
    is_tensor = [isinstance(value, torch.Tensor) for _, value, _ in named]
    if any(is_tensor) and not all(is_tensor):
        kinds = ", ".join(
            f"{name}: {type(value).__name__}" for (name, value, _), t in zip(named, is_tensor, strict=True)
        )
        raise TypeError(f"expected all torch tensors or all numpy arrays, got {kinds}")
    ops: Any = _TorchOps if all(is_tensor) else _NumpyOps
    arrays = []
    for name, value, size in named:
        if ops is _NumpyOps:
            value = np.asarray(value)
            if not np.issubdtype(value.dtype, np.floating):
                value = value.astype(np.float64)
        if value.ndim < 1 or value.shape[-1] != size:
            raise ValueError(f"{name}: expected shape [..., {size}], got shape {tuple(value.shape)}")
        arrays.append(value)
    lead = {tuple(a.shape[:-1]) for a in arrays}
    if len(lead) > 1:
        shapes = ", ".join(f"{name} {tuple(a.shape)}" for (name, _, _), a in zip(named, arrays, strict=True))
        raise ValueError(f"expected the same leading (batch) axes, got {shapes}")
    return ops, arrays


def _ctrl_cost(ops: Any, weight: float, action: Any) -> Any:
    """``weight * sum(action^2)`` over the last axis (of the action as given, before MuJoCo's clamp)."""
    return weight * ops.sum(action * action)


def _inside(lo: float, x: Any, hi: float) -> Any:
    """``lo < x < hi`` elementwise (the strict test of Hopper's and Walker2d's ``is_healthy``)."""
    return (lo < x) & (x < hi)


def _never(first: Any, action: Any, second: Any, *, dim: int, action_dim: int, label: str = "obs") -> Any:
    """Always False, shape ``first.shape[:-1]`` (the termination of a task that never terminates)."""
    ops, (first, _, _) = _inputs(
        (label, first, dim), ("action", action, action_dim), (f"next_{label}", second, dim)
    )
    return ops.false(first)


# ----------------------------------------------------------------------------------------------
# InvertedPendulum-v5.


def _pendulum_alive(ops: Any, next_obs: Any) -> Any:
    """inverted_pendulum_v5.py: ``not (not isfinite(obs).all() or |obs[1]| > 0.2)``."""
    return ops.all(ops.isfinite(next_obs)) & ~(ops.abs(next_obs[..., 1]) > 0.2)


def _pendulum_reward(obs: Any, action: Any, next_obs: Any, *, label: str = "obs") -> Any:
    """``int(not terminated)`` as a float of the input's dtype, shape ``[...]``."""
    ops, (_, _, next_obs) = _inputs((label, obs, 4), ("action", action, 1), (f"next_{label}", next_obs, 4))
    return ops.as_float(_pendulum_alive(ops, next_obs), next_obs)


def _pendulum_termination(obs: Any, action: Any, next_obs: Any, *, label: str = "obs") -> Any:
    ops, (_, _, next_obs) = _inputs((label, obs, 4), ("action", action, 1), (f"next_{label}", next_obs, 4))
    return ~_pendulum_alive(ops, next_obs)


def _identity(x: Any, *, name: str, dim: int) -> Any:
    """The observation of InvertedPendulum-v5 is its state ``(qpos, qvel)``: a copy."""
    ops, (x,) = _inputs((name, x, dim))
    return ops.cat([x])


# ----------------------------------------------------------------------------------------------
# InvertedDoublePendulum-v5.


@dataclass(frozen=True)
class _DoublePendulum:
    """The tip site ``(x0 + x + l1 sin th1 + l2 sin(th1 + th2), z0 + l1 cos th1 + l2 cos(th1 + th2))``."""

    x0: float
    z0: float
    l1: float
    l2: float
    healthy_reward: float


def _dp_tip(p: _DoublePendulum, x: Any, s1: Any, c1: Any, s2: Any, c2: Any) -> tuple[Any, Any]:
    s12 = s1 * c2 + c1 * s2
    c12 = c1 * c2 - s1 * s2
    return p.x0 + x + p.l1 * s1 + p.l2 * s12, p.z0 + p.l1 * c1 + p.l2 * c12


def _dp_reward_terms(p: _DoublePendulum, ops: Any, tip_x: Any, tip_y: Any, v1: Any, v2: Any) -> Any:
    """inverted_double_pendulum_v5.py ``_get_rew``: alive bonus - distance and velocity penalties."""
    terminated = tip_y <= 1
    dist_penalty = 0.01 * tip_x**2 + (tip_y - 2) ** 2
    vel_penalty = 1e-3 * v1**2 + 5e-3 * v2**2
    return p.healthy_reward * ops.as_float(~terminated, tip_y) - dist_penalty - vel_penalty


def _dp_obs_tip(p: _DoublePendulum, o: Any) -> tuple[Any, Any]:
    return _dp_tip(p, o[..., 0], o[..., 1], o[..., 3], o[..., 2], o[..., 4])


def _dp_state_tip(p: _DoublePendulum, ops: Any, s: Any) -> tuple[Any, Any]:
    th1, th2 = s[..., 1], s[..., 2]
    return _dp_tip(p, s[..., 0], ops.sin(th1), ops.cos(th1), ops.sin(th2), ops.cos(th2))


def _dp_reward(obs: Any, action: Any, next_obs: Any, *, p: _DoublePendulum) -> Any:
    ops, (_, _, o) = _inputs(("obs", obs, 9), ("action", action, 1), ("next_obs", next_obs, 9))
    return _dp_reward_terms(p, ops, *_dp_obs_tip(p, o), o[..., 6], o[..., 7])


def _dp_termination(obs: Any, action: Any, next_obs: Any, *, p: _DoublePendulum) -> Any:
    ops, (_, _, o) = _inputs(("obs", obs, 9), ("action", action, 1), ("next_obs", next_obs, 9))
    return _dp_obs_tip(p, o)[1] <= 1


def _dp_state_reward(state: Any, action: Any, next_state: Any, *, p: _DoublePendulum) -> Any:
    ops, (_, _, s) = _inputs(("state", state, 6), ("action", action, 1), ("next_state", next_state, 6))
    return _dp_reward_terms(p, ops, *_dp_state_tip(p, ops, s), s[..., 4], s[..., 5])


def _dp_state_termination(state: Any, action: Any, next_state: Any, *, p: _DoublePendulum) -> Any:
    ops, (_, _, s) = _inputs(("state", state, 6), ("action", action, 1), ("next_state", next_state, 6))
    return _dp_state_tip(p, ops, s)[1] <= 1


def _dp_observe(state: Any) -> Any:
    """``(x, sin th, cos th, clip(qvel, -10, 10), 0)``: the constraint force written as 0."""
    ops, (s,) = _inputs(("state", state, 6))
    th = s[..., 1:3]
    vel = ops.clip(s[..., 3:6], -_VEL_CLIP, _VEL_CLIP)
    return ops.cat([s[..., :1], ops.sin(th), ops.cos(th), vel, ops.zeros(s, 1)])


def _dp_state_from_obs(obs: Any) -> Any:
    ops, (o,) = _inputs(("obs", obs, 9))
    th = ops.atan2(o[..., 1:3], o[..., 3:5])
    return ops.cat([o[..., :1], th, o[..., 5:8]])


# ----------------------------------------------------------------------------------------------
# Reacher-v5.


@dataclass(frozen=True)
class _Reacher:
    """Fingertip ``base + l1 (cos th0, sin th0) + l2 (cos(th0 + th1), sin(th0 + th1))``, target
    ``qpos[2:4] + target_offset``, ``dz`` the fingertip's height above the target's."""

    base_x: float
    base_y: float
    l1: float
    l2: float
    target_x: float
    target_y: float
    dz: float
    dist_weight: float
    ctrl_weight: float


def _reacher_vec(p: _Reacher, ops: Any, s: Any) -> Any:
    """``(fingertip - target)[:2]`` of states ``s [..., 8]``, shape ``[..., 2]``."""
    th0, th01 = s[..., 0], s[..., 0] + s[..., 1]
    dx = p.base_x + p.l1 * ops.cos(th0) + p.l2 * ops.cos(th01) - (s[..., 2] + p.target_x)
    dy = p.base_y + p.l1 * ops.sin(th0) + p.l2 * ops.sin(th01) - (s[..., 3] + p.target_y)
    return ops.stack([dx, dy])


def _reacher_terms(p: _Reacher, ops: Any, vec: Any, action: Any) -> Any:
    """reacher_v5.py ``_get_rew``: ``-|fingertip - target| * w_dist - |a|^2 * w_ctrl``."""
    dist = ops.sqrt(ops.sum(vec * vec) + p.dz**2)
    return -dist * p.dist_weight - _ctrl_cost(ops, p.ctrl_weight, action)


def _reacher_reward(obs: Any, action: Any, next_obs: Any, *, p: _Reacher) -> Any:
    ops, (_, a, o) = _inputs(("obs", obs, 10), ("action", action, 2), ("next_obs", next_obs, 10))
    return _reacher_terms(p, ops, o[..., 8:10], a)


def _reacher_state_reward(state: Any, action: Any, next_state: Any, *, p: _Reacher) -> Any:
    ops, (_, a, s) = _inputs(("state", state, 8), ("action", action, 2), ("next_state", next_state, 8))
    return _reacher_terms(p, ops, _reacher_vec(p, ops, s), a)


def _reacher_observe(state: Any, *, p: _Reacher) -> Any:
    ops, (s,) = _inputs(("state", state, 8))
    th = s[..., 0:2]
    return ops.cat([ops.cos(th), ops.sin(th), s[..., 2:4], s[..., 4:6], _reacher_vec(p, ops, s)])


def _reacher_state_from_obs(obs: Any) -> Any:
    """``th = atan2(sin, cos)``, the target's velocity (not observed) 0."""
    ops, (o,) = _inputs(("obs", obs, 10))
    th = ops.atan2(o[..., 2:4], o[..., 0:2])
    return ops.cat([th, o[..., 4:6], o[..., 6:8], ops.zeros(o, 2)])


# ----------------------------------------------------------------------------------------------
# The locomotion tasks: Swimmer, HalfCheetah, Hopper, Walker2d, Ant.


@dataclass(frozen=True)
class _Locomotion:
    """Layout and reward options of a locomotion task (see :func:`_loco_terms`).

    ``skip`` leading ``qpos`` entries are left out of the observation; ``vel_clip`` bounds the
    observed ``qvel`` (``None``: unclipped); ``n_cfrc`` trailing observation entries are Ant's
    clipped contact forces; ``health`` is ``"none"``, ``"hopper"``, ``"walker"`` or ``"ant"``.
    """

    nq: int
    nv: int
    nu: int
    skip: int
    vel_clip: float | None
    n_cfrc: int
    dt: float
    forward_weight: float
    ctrl_weight: float
    health: str = "none"
    healthy_reward: float = 0.0
    terminate: bool = False
    z_range: tuple[float, float] = (-np.inf, np.inf)
    angle_range: tuple[float, float] = (-np.inf, np.inf)
    state_range: tuple[float, float] = (-np.inf, np.inf)
    contact_weight: float = 0.0

    @property
    def obs_dim(self) -> int:
        return self.nq - self.skip + self.nv + self.n_cfrc


def _loco_healthy(p: _Locomotion, ops: Any, qpos: Any, qvel: Any, skip: int) -> Any:
    """The env's ``is_healthy`` from ``qpos[skip:]`` and ``qvel`` (hopper/walker2d/ant_v5.py)."""
    if p.health == "ant":  # isfinite(state_vector()).all() and min_z <= qpos[2] <= max_z
        z = qpos[..., 2 - skip]
        finite = ops.all(ops.isfinite(qpos)) & ops.all(ops.isfinite(qvel))
        return finite & (p.z_range[0] <= z) & (z <= p.z_range[1])
    healthy = _inside(p.z_range[0], qpos[..., 1 - skip], p.z_range[1])
    healthy = healthy & _inside(p.angle_range[0], qpos[..., 2 - skip], p.angle_range[1])
    if p.health == "hopper":  # every entry of state_vector()[2:] = (qpos[2:], qvel) inside
        lo, hi = p.state_range
        healthy = healthy & ops.all(_inside(lo, qpos[..., 2 - skip :], hi)) & ops.all(_inside(lo, qvel, hi))
    return healthy


def _loco_terms(
    p: _Locomotion, ops: Any, x_velocity: Any, action: Any, qpos: Any, qvel: Any, skip: int, contact: Any
) -> Any:
    """``forward_weight * x_velocity + healthy_reward * healthy - ctrl cost - contact cost``."""
    reward = p.forward_weight * x_velocity - _ctrl_cost(ops, p.ctrl_weight, action)
    if p.health != "none":
        reward = reward + p.healthy_reward * ops.as_float(_loco_healthy(p, ops, qpos, qvel, skip), reward)
    if contact is not None:
        reward = reward - p.contact_weight * ops.sum(contact * contact)
    return reward


def _loco_obs_parts(p: _Locomotion, o: Any) -> tuple[Any, Any, Any]:
    """``(qpos[skip:], observed qvel, contact forces or None)`` of observations."""
    n = p.nq - p.skip
    contact = o[..., n + p.nv :] if p.n_cfrc else None
    return o[..., :n], o[..., n : n + p.nv], contact


def _loco_obs_inputs(p: _Locomotion, obs: Any, action: Any, next_obs: Any) -> tuple[Any, Any, Any, Any]:
    return _inputs(("obs", obs, p.obs_dim), ("action", action, p.nu), ("next_obs", next_obs, p.obs_dim))


def _loco_state_inputs(p: _Locomotion, state: Any, action: Any, next_state: Any) -> tuple[Any, Any, Any, Any]:
    n = p.nq + p.nv
    return _inputs(("state", state, n), ("action", action, p.nu), ("next_state", next_state, n))


def _loco_reward(obs: Any, action: Any, next_obs: Any, *, p: _Locomotion) -> Any:
    """With ``skip == 0`` the exact ``(x' - x) / dt``, else the mean observed x velocity."""
    ops, (o, a, o2) = _loco_obs_inputs(p, obs, action, next_obs)
    qpos, qvel, contact = _loco_obs_parts(p, o2)
    if p.skip == 0:
        x_velocity = (o2[..., 0] - o[..., 0]) / p.dt
    else:
        vx = p.nq - p.skip  # qvel[0] in the observation
        x_velocity = 0.5 * (o[..., vx] + o2[..., vx])
    return _loco_terms(p, ops, x_velocity, a, qpos, qvel, p.skip, contact)


def _loco_termination(obs: Any, action: Any, next_obs: Any, *, p: _Locomotion) -> Any:
    ops, (_, _, o2) = _loco_obs_inputs(p, obs, action, next_obs)
    qpos, qvel, _ = _loco_obs_parts(p, o2)
    return ~_loco_healthy(p, ops, qpos, qvel, p.skip)


def _loco_state_reward(state: Any, action: Any, next_state: Any, *, p: _Locomotion) -> Any:
    """``(qpos'[0] - qpos[0]) / dt`` exactly; Ant's contact cost (not a function of the state) left out."""
    ops, (s, a, s2) = _loco_state_inputs(p, state, action, next_state)
    x_velocity = (s2[..., 0] - s[..., 0]) / p.dt
    return _loco_terms(p, ops, x_velocity, a, s2[..., : p.nq], s2[..., p.nq :], 0, None)


def _loco_state_termination(state: Any, action: Any, next_state: Any, *, p: _Locomotion) -> Any:
    ops, (_, _, s2) = _loco_state_inputs(p, state, action, next_state)
    return ~_loco_healthy(p, ops, s2[..., : p.nq], s2[..., p.nq :], 0)


def _loco_observe(state: Any, *, p: _Locomotion) -> Any:
    """``(qpos[skip:], qvel clipped as the env does, contact forces as 0)``."""
    ops, (s,) = _inputs(("state", state, p.nq + p.nv))
    qvel = s[..., p.nq :]
    if p.vel_clip is not None:
        qvel = ops.clip(qvel, -p.vel_clip, p.vel_clip)
    parts = [s[..., p.skip : p.nq], qvel]
    if p.n_cfrc:
        parts.append(ops.zeros(s, p.n_cfrc))
    return ops.cat(parts)


def _loco_state_from_obs(obs: Any, *, p: _Locomotion) -> Any:
    """The hidden leading positions as 0, the observed (possibly clipped) velocities."""
    ops, (o,) = _inputs(("obs", obs, p.obs_dim))
    qpos, qvel, _ = _loco_obs_parts(p, o)
    parts = [ops.zeros(o, p.skip)] if p.skip else []
    return ops.cat([*parts, qpos, qvel])
