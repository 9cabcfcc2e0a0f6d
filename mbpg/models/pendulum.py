"""gymnasium's Pendulum-v1, as a known model: the same equations, step for step.

gymnasium ``envs/classic_control/pendulum.py`` (v1): state ``(theta, theta_dot)`` with
``theta = 0`` upright, torque ``u`` clipped to ``[-max_torque, max_torque]``, explicit
semi-implicit Euler with ``dt = 0.05``:

    theta_dot' = clip(theta_dot + (3 g / (2 l) sin(theta) + 3 / (m l^2) u) dt, -max_speed, max_speed)
    theta'     = theta + theta_dot' dt

and reward ``-(angle_normalize(theta)^2 + 0.1 theta_dot^2 + 0.001 u^2)`` of the state *before* the
step and the clipped torque, with ``angle_normalize(x) = ((x + pi) mod 2 pi) - pi``. The
observation is ``(cos theta, sin theta, theta_dot)``.

Both clips make the step non-smooth. For gradient-based MPC, :meth:`PendulumModel.casadi_step`
takes ``clip=False``: the unclipped step, with ``|u| <= max_torque`` and
``|theta_dot| <= max_speed`` imposed as box constraints of the NLP instead. Wherever those
constraints hold the clipped and unclipped steps agree exactly, so the NLP's dynamics are the
environment's on the feasible set while ipopt sees smooth functions.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from mbpg.models.linear import check_pair, unbatch
from mbpg.spaces import positive_number


def angle_normalize(x: Any) -> Any:
    """``((x + pi) mod 2 pi) - pi`` in ``[-pi, pi)``, as gymnasium computes it (numpy or torch)."""
    if isinstance(x, torch.Tensor):
        # torch.remainder takes the sign of the divisor, like numpy's % that gymnasium uses.
        return torch.remainder(x + np.pi, 2 * np.pi) - np.pi
    return ((x + np.pi) % (2 * np.pi)) - np.pi


def pendulum_reward(theta: Any, theta_dot: Any, torque: Any, *, max_torque: float = 2.0) -> Any:
    """Pendulum-v1's reward ``-(angle_normalize(theta)^2 + 0.1 theta_dot^2 + 0.001 u^2)``.

    ``u = clip(torque, -max_torque, max_torque)``, as gymnasium computes it, of the state *before*
    the step. Elementwise over ``theta``, ``theta_dot``, ``torque`` of one shape (e.g. ``[B]``):
    numpy in, numpy out; torch in, torch out (differentiable; the clip has zero gradient where it is
    active). The one implementation of this reward: :meth:`PendulumModel.reward` (on states) and
    :func:`mbpg.learners.pets.pendulum_observation_reward` (on observations) both call it.
    """
    if isinstance(torque, torch.Tensor):
        u = torch.clamp(torque, -max_torque, max_torque)
    else:
        u = np.clip(torque, -max_torque, max_torque)
    return -(angle_normalize(theta) ** 2 + 0.1 * theta_dot**2 + 0.001 * (u**2))


class PendulumModel:
    """gymnasium Pendulum-v1's dynamics and reward: numpy (batched, float64), torch, casadi.

    Args:
        gravity: ``g`` [m/s^2]; gymnasium's default is 10.0 (``gym.make("Pendulum-v1", g=...)``).
        mass: ``m`` [kg].
        length: ``l`` [m].
        timestep: ``dt`` [s].
        max_speed: bound of the clip on ``theta_dot`` [rad/s].
        max_torque: bound of the clip on ``u`` [N m].
    """

    state_dim = 2
    action_dim = 1
    #: State dimensions that are angles: dynamics and reward are 2 pi-periodic in them.
    angle_dims = (0,)

    def __init__(
        self,
        *,
        gravity: float = 10.0,
        mass: float = 1.0,
        length: float = 1.0,
        timestep: float = 0.05,
        max_speed: float = 8.0,
        max_torque: float = 2.0,
    ) -> None:
        self.gravity = positive_number(gravity, name="gravity")
        self.mass = positive_number(mass, name="mass")
        self.length = positive_number(length, name="length")
        self.timestep = positive_number(timestep, name="timestep")
        self.max_speed = positive_number(max_speed, name="max_speed")
        self.max_torque = positive_number(max_torque, name="max_torque")
        # Box bounds for planners: theta is free, theta_dot and u are clipped by the env.
        self.state_low = np.array([-np.inf, -self.max_speed])
        self.state_high = np.array([np.inf, self.max_speed])
        self.action_low = np.array([-self.max_torque])
        self.action_high = np.array([self.max_torque])

    def __repr__(self) -> str:
        return (
            f"PendulumModel(gravity={self.gravity}, mass={self.mass}, length={self.length}, "
            f"timestep={self.timestep}, max_speed={self.max_speed}, max_torque={self.max_torque})"
        )

    def _acceleration(self, theta: Any, u: Any, sin: Any) -> Any:
        g, m, l = self.gravity, self.mass, self.length
        # Same operation order as gymnasium, so results agree to rounding.
        return 3 * g / (2 * l) * sin(theta) + 3.0 / (m * l**2) * u

    def step(self, state: Any, action: Any) -> Any:
        """Next state ``[B, 2]`` (or ``[2]``) from ``state [B, 2]`` and torque ``action [B, 1]``.

        numpy in, float64 numpy out; torch in, torch out (differentiable almost everywhere: the
        clips have zero gradient where they are active).
        """
        s, u, batched = check_pair(state, action, 2, 1)
        if isinstance(s, torch.Tensor):
            u = torch.clamp(u[:, 0].to(s.dtype), -self.max_torque, self.max_torque)
            theta, theta_dot = s[:, 0], s[:, 1]
            new_dot = theta_dot + self._acceleration(theta, u, torch.sin) * self.timestep
            new_dot = torch.clamp(new_dot, -self.max_speed, self.max_speed)
            return unbatch(torch.stack([theta + new_dot * self.timestep, new_dot], -1), batched)
        u = np.clip(u[:, 0], -self.max_torque, self.max_torque)
        theta, theta_dot = s[:, 0], s[:, 1]
        new_dot = theta_dot + self._acceleration(theta, u, np.sin) * self.timestep
        new_dot = np.clip(new_dot, -self.max_speed, self.max_speed)
        return unbatch(np.stack([theta + new_dot * self.timestep, new_dot], -1), batched)

    def torch_step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Differentiable :meth:`step` on torch tensors (clips as ``torch.clamp``)."""
        if not isinstance(state, torch.Tensor):
            raise TypeError(f"state: expected a torch.Tensor, got {type(state).__name__}")
        return self.step(state, action)

    def casadi_step(self, x: Any, u: Any, *, clip: bool = True) -> Any:
        """Symbolic next state for a casadi column ``x [2, 1]`` and torque ``u [1, 1]``.

        ``clip=True`` is the environment's step exactly (clips as ``fmin``/``fmax``, which are
        non-smooth). ``clip=False`` leaves both clips out: use it in an NLP that bounds
        ``|u| <= max_torque`` and ``|theta_dot'| <= max_speed`` as constraints, where the two agree.
        """
        import casadi

        torque = u[0]
        if clip:
            torque = casadi.fmin(casadi.fmax(torque, -self.max_torque), self.max_torque)
        new_dot = x[1] + self._acceleration(x[0], torque, casadi.sin) * self.timestep
        if clip:
            new_dot = casadi.fmin(casadi.fmax(new_dot, -self.max_speed), self.max_speed)
        return casadi.vertcat(x[0] + new_dot * self.timestep, new_dot)

    def reward(self, state: Any, action: Any, next_state: Any = None) -> Any:
        """``-(angle_normalize(theta)^2 + 0.1 theta_dot^2 + 0.001 u^2)``: ``[B]`` (or a scalar).

        Of the current state and the clipped torque, as gymnasium computes it (:func:`pendulum_reward`);
        ``next_state`` is accepted for the :class:`~mbpg.interfaces.DynamicsModel` contract and not needed.
        """
        s, u, batched = check_pair(state, action, 2, 1)
        torque = u[:, 0].to(s.dtype) if isinstance(s, torch.Tensor) else u[:, 0]
        return unbatch(pendulum_reward(s[:, 0], s[:, 1], torque, max_torque=self.max_torque), batched)

    def casadi_cost(self, x: Any, u: Any) -> Any:
        """Symbolic stage cost ``-reward`` for casadi ``x [2, 1]``, ``u [1, 1]`` (no torque clip).

        The angle is wrapped with ``atan2(sin theta, cos theta)``: equal to ``angle_normalize``
        except at ``theta = pi`` exactly (``pi`` vs ``-pi``, the same square), smooth elsewhere.
        """
        import casadi

        wrapped = casadi.atan2(casadi.sin(x[0]), casadi.cos(x[0]))
        return wrapped**2 + 0.1 * x[1] ** 2 + 0.001 * u[0] ** 2

    def energy(self, state: Any) -> Any:
        """Mechanical energy ``m l^2 theta_dot^2 / 6 + m g l cos(theta) / 2`` (rod about its end).

        The equation of motion is the uniform rod's, ``(m l^2 / 3) theta_ddot = (m g l / 2) sin``
        plus torque; the upright rest has the largest potential energy, ``m g l / 2``. Works on
        numpy, torch and casadi columns (``state[0]``, ``state[1]`` indexing on the last axis).
        """
        m, g, l = self.mass, self.gravity, self.length
        if isinstance(state, torch.Tensor):
            theta, theta_dot, cos = state[..., 0], state[..., 1], torch.cos
        elif isinstance(state, np.ndarray):
            theta, theta_dot, cos = state[..., 0], state[..., 1], np.cos
        else:
            import casadi

            theta, theta_dot, cos = state[0], state[1], casadi.cos
        return m * l**2 * theta_dot**2 / 6.0 + m * g * l * cos(theta) / 2.0

    @property
    def upright_energy(self) -> float:
        """:meth:`energy` at the upright rest, ``m g l / 2``."""
        return self.mass * self.gravity * self.length / 2.0

    def linearize(self, state: Any, action: Any) -> tuple[np.ndarray, np.ndarray]:
        """Analytic Jacobians of :meth:`step`: ``A [B, 2, 2]``, ``B [B, 2, 1]`` (or unbatched).

        Where a clip is active its output does not depend on its input, so the corresponding
        derivatives are zero (a clipped torque has no effect; a clipped speed is a constant).
        At the clip boundary the unclipped (interior) derivative is taken.
        """
        st, u, batched = check_pair(np.asarray(state), np.asarray(action), 2, 1)
        g, m, l, dt = self.gravity, self.mass, self.length, self.timestep
        theta, theta_dot, torque = st[:, 0], st[:, 1], u[:, 0]
        torque_live = (np.abs(torque) <= self.max_torque).astype(np.float64)
        clipped_u = np.clip(torque, -self.max_torque, self.max_torque)
        raw_dot = theta_dot + self._acceleration(theta, clipped_u, np.sin) * dt
        speed_live = (np.abs(raw_dot) <= self.max_speed).astype(np.float64)
        # d new_dot / d(theta, theta_dot, u) before the speed clip.
        d_theta = 3 * g / (2 * l) * np.cos(theta) * dt
        d_dot = np.ones_like(theta)
        d_u = 3.0 / (m * l**2) * dt * torque_live
        batch = st.shape[0]
        A = np.zeros((batch, 2, 2))
        B = np.zeros((batch, 2, 1))
        A[:, 1, 0], A[:, 1, 1], B[:, 1, 0] = speed_live * d_theta, speed_live * d_dot, speed_live * d_u
        A[:, 0, 0] = 1.0 + dt * A[:, 1, 0]
        A[:, 0, 1] = dt * A[:, 1, 1]
        B[:, 0, 0] = dt * B[:, 1, 0]
        return unbatch(A, batched), unbatch(B, batched)

    def upright_linearization(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A [2, 2], B [2, 1])`` of the step at the upright rest with zero torque."""
        A, B = self.linearize(np.zeros(2), np.zeros(1))
        return A, B

    def observe(self, state: Any) -> Any:
        """``(cos theta, sin theta, theta_dot)``: ``[B, 3]`` (or ``[3]``), float64 numpy or torch."""
        if isinstance(state, torch.Tensor):
            if state.shape[-1] != 2:
                raise ValueError(f"state: expected last dimension 2, got shape {tuple(state.shape)}")
            return torch.stack([torch.cos(state[..., 0]), torch.sin(state[..., 0]), state[..., 1]], -1)
        s = np.asarray(state, dtype=np.float64)
        if s.ndim not in (1, 2) or s.shape[-1] != 2:
            raise ValueError(f"state: expected shape [2] or [batch, 2], got shape {s.shape}")
        return np.stack([np.cos(s[..., 0]), np.sin(s[..., 0]), s[..., 1]], -1)

    def state_from_obs(self, obs: Any) -> Any:
        """``(atan2(sin, cos), theta_dot)`` from observations ``[B, 3]`` (or ``[3]``).

        The angle comes back in ``[-pi, pi]``: the observation does not carry the winding number.
        """
        if isinstance(obs, torch.Tensor):
            if obs.shape[-1] != 3:
                raise ValueError(f"obs: expected last dimension 3, got shape {tuple(obs.shape)}")
            return torch.stack([torch.atan2(obs[..., 1], obs[..., 0]), obs[..., 2]], -1)
        o = np.asarray(obs, dtype=np.float64)
        if o.ndim not in (1, 2) or o.shape[-1] != 3:
            raise ValueError(f"obs: expected shape [3] or [batch, 3], got shape {o.shape}")
        return np.stack([np.arctan2(o[..., 1], o[..., 0]), o[..., 2]], -1)
