"""gymnasium's CartPole-v1, as a known model: the same equations, step for step.

gymnasium ``envs/classic_control/cartpole.py`` (after Barto, Sutton & Anderson 1983, with the
equations of Florian 2007, "Correct equations for the dynamics of the cart-pole system"): a pole of
mass ``m_p = 0.1 kg`` and *half*-length ``l = 0.5 m`` on a cart of mass ``m_c = 1.0 kg``, ``M = m_c + m_p``,
pushed by a force ``F``, sampled every ``tau = 0.02 s``. State ``[x, x_dot, theta, theta_dot]``,
``theta = 0`` upright:

    temp       = (F + m_p l theta_dot^2 sin(theta)) / M
    theta_ddot = (g sin(theta) - cos(theta) temp) / (l (4/3 - m_p cos(theta)^2 / M))
    x_ddot     = temp - m_p l theta_ddot cos(theta) / M

integrated by explicit Euler (the env's default ``kinematics_integrator = "euler"``: positions
from the old velocities) or, with ``integrator="semi-implicit euler"``, velocities first and positions
from the new velocities, as the env does for any other value of ``kinematics_integrator``.

Actions. By default the action is the env's: ``0`` pushes left (``F = -force_mag``), ``1`` pushes
right (``F = +force_mag``), given as ``[B, 1]`` with values exactly 0 or 1; anything else is an
error. With ``continuous=True`` the action is the force ``F`` itself, in newtons, unclipped (the
env has no such mode; it is the same plant with a continuous input, for LQR and gradient MPC).
:meth:`GymCartPoleModel.casadi_step` and :meth:`GymCartPoleModel.linearize` always work with the
force: a discrete action has no derivative, so ``B`` is ``d s' / d F`` in both modes.

Termination and reward. The env terminates when the *new* state has ``|x| > 2.4`` or
``|theta| > 12 deg`` (``12 * 2 pi / 360`` rad); :meth:`GymCartPoleModel.terminated` is that test,
and also counts non-finite states as terminated (the env would not, its comparisons with NaN being
false; a NaN state is no state to continue from). The reward of a transition is ``1`` when it starts
from a non-terminated state -- including the step that terminates, as in the env -- and ``0`` from a
terminated one (gymnasium gives 0 for such steps too, once it has reported termination; stepping on
is "undefined behaviour" there). With ``sutton_barto_reward=True`` (the env's option of that name)
the reward is ``-1`` when the new state is terminated and ``0`` otherwise.

The env returns the float64 state cast to float32 as its observation; ``observe`` and
``state_from_obs`` are the identity on the float64 state (``env.unwrapped.state``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch

from mbpg.models.linear import check_pair, unbatch
from mbpg.spaces import positive_number

INTEGRATORS = ("euler", "semi-implicit euler")


class GymCartPoleModel:
    """gymnasium CartPole-v1's dynamics, termination and reward: numpy (batched), torch, casadi.

    Args:
        continuous: ``False``: actions are the env's ``{0, 1}``; ``True``: actions are the force [N].
        integrator: ``"euler"`` (the env's default) or ``"semi-implicit euler"``.
        sutton_barto_reward: the env's option: reward ``-1`` on termination, ``0`` otherwise.
        gravity: ``g`` [m/s^2].
        cart_mass: ``m_c`` [kg].
        pole_mass: ``m_p`` [kg].
        half_length: ``l``, half the pole's length [m] (the env's ``length``).
        force_mag: the force of a discrete action [N].
        timestep: ``tau`` [s].
        x_threshold: termination bound on ``|x|`` [m].
        theta_threshold: termination bound on ``|theta|`` [rad].
    """

    state_dim = 4
    action_dim = 1

    def __init__(
        self,
        *,
        continuous: bool = False,
        integrator: str = "euler",
        sutton_barto_reward: bool = False,
        gravity: float = 9.8,
        cart_mass: float = 1.0,
        pole_mass: float = 0.1,
        half_length: float = 0.5,
        force_mag: float = 10.0,
        timestep: float = 0.02,
        x_threshold: float = 2.4,
        theta_threshold: float = 12 * 2 * math.pi / 360,
    ) -> None:
        if not isinstance(continuous, bool):
            raise TypeError(f"continuous: expected a bool, got {continuous!r}")
        if not isinstance(sutton_barto_reward, bool):
            raise TypeError(f"sutton_barto_reward: expected a bool, got {sutton_barto_reward!r}")
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator: expected one of {list(INTEGRATORS)}, got {integrator!r}")
        self.continuous = continuous
        self.integrator = integrator
        self.sutton_barto_reward = sutton_barto_reward
        self.gravity = positive_number(gravity, name="gravity")
        self.cart_mass = positive_number(cart_mass, name="cart_mass")
        self.pole_mass = positive_number(pole_mass, name="pole_mass")
        self.half_length = positive_number(half_length, name="half_length")
        self.force_mag = positive_number(force_mag, name="force_mag")
        self.timestep = positive_number(timestep, name="timestep")
        self.x_threshold = positive_number(x_threshold, name="x_threshold")
        self.theta_threshold = positive_number(theta_threshold, name="theta_threshold")
        # The env's derived constants, formed the same way so that the floating-point results agree.
        self.total_mass = self.pole_mass + self.cart_mass
        self.polemass_length = self.pole_mass * self.half_length

    def __repr__(self) -> str:
        return (
            f"GymCartPoleModel(continuous={self.continuous}, integrator={self.integrator!r}, "
            f"sutton_barto_reward={self.sutton_barto_reward}, gravity={self.gravity}, "
            f"cart_mass={self.cart_mass}, pole_mass={self.pole_mass}, half_length={self.half_length}, "
            f"force_mag={self.force_mag}, timestep={self.timestep})"
        )

    # -- the equations, for any array library ------------------------------------------------------

    def _accelerations(self, theta: Any, theta_dot: Any, force: Any, sin: Any, cos: Any) -> tuple:
        """``(x_ddot, theta_ddot)``, in the env's order of operations."""
        costheta, sintheta = cos(theta), sin(theta)
        temp = (force + self.polemass_length * theta_dot**2 * sintheta) / self.total_mass
        thetaacc = (self.gravity * sintheta - costheta * temp) / (
            self.half_length * (4.0 / 3.0 - self.pole_mass * costheta**2 / self.total_mass)
        )
        xacc = temp - self.polemass_length * thetaacc * costheta / self.total_mass
        return xacc, thetaacc

    def _integrate(self, x: Any, x_dot: Any, theta: Any, theta_dot: Any, xacc: Any, thetaacc: Any) -> tuple:
        tau = self.timestep
        if self.integrator == "euler":
            return x + tau * x_dot, x_dot + tau * xacc, theta + tau * theta_dot, theta_dot + tau * thetaacc
        x_dot = x_dot + tau * xacc
        theta_dot = theta_dot + tau * thetaacc
        return x + tau * x_dot, x_dot, theta + tau * theta_dot, theta_dot

    def force(self, action: Any) -> Any:
        """The force ``[B]`` (or scalar) of ``action [B, 1]`` (or ``[1]``): ``-+force_mag`` or itself.

        Raises ``ValueError`` for a discrete action that is not exactly 0 or 1.
        """
        is_torch = isinstance(action, torch.Tensor)
        u = action if is_torch else np.asarray(action, dtype=np.float64)
        if u.ndim not in (1, 2) or u.shape[-1] != 1:
            raise ValueError(f"action: expected shape [1] or [batch, 1], got shape {tuple(u.shape)}")
        u = u[..., 0]
        if self.continuous:
            return u
        valid = (u == 0) | (u == 1)
        if not bool(valid.all()):
            bad = u[~valid]
            raise ValueError(
                f"action: expected the discrete actions 0 (push left) or 1 (push right) of CartPole-v1, "
                f"got {bad.tolist()} (pass continuous=True for a force action)"
            )
        if is_torch:
            return torch.where(u == 1, self.force_mag, -self.force_mag).to(u.dtype)
        return np.where(u == 1, self.force_mag, -self.force_mag)

    # -- the DynamicsModel -------------------------------------------------------------------------

    def step(self, state: Any, action: Any) -> Any:
        """Next state ``[B, 4]`` (or ``[4]``) from ``state [B, 4]`` and ``action [B, 1]``.

        numpy in, float64 numpy out; torch in, torch out (differentiable in the state and, with
        ``continuous=True``, in the force).
        """
        s, u, batched = check_pair(state, action, 4, 1)
        if isinstance(s, torch.Tensor):
            sin, cos, stack = torch.sin, torch.cos, torch.stack
            force = self.force(u.to(s.dtype))
        else:
            sin, cos, stack = np.sin, np.cos, np.stack
            force = self.force(u)
        x, x_dot, theta, theta_dot = s[:, 0], s[:, 1], s[:, 2], s[:, 3]
        xacc, thetaacc = self._accelerations(theta, theta_dot, force, sin, cos)
        return unbatch(stack(self._integrate(x, x_dot, theta, theta_dot, xacc, thetaacc), -1), batched)

    def torch_step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Differentiable :meth:`step` on torch tensors."""
        if not isinstance(state, torch.Tensor):
            raise TypeError(f"state: expected a torch tensor, got {type(state).__name__}")
        return self.step(state, action)

    def casadi_step(self, x: Any, u: Any) -> Any:
        """Symbolic next state for a casadi column ``x [4, 1]`` and the *force* ``u [1, 1]``, any mode."""
        import casadi

        xacc, thetaacc = self._accelerations(x[2], x[3], u[0], casadi.sin, casadi.cos)
        return casadi.vertcat(*self._integrate(x[0], x[1], x[2], x[3], xacc, thetaacc))

    def linearize(self, state: Any, action: Any) -> tuple[np.ndarray, np.ndarray]:
        """Analytic Jacobians of :meth:`step`: ``A [B, 4, 4]``, ``B [B, 4, 1]`` = ``d s'/d F`` (or unbatched).

        With ``c = cos(theta)``, ``s = sin(theta)``, ``T = temp``, ``D = l (4/3 - m_p c^2 / M)``,
        ``N = g s - c T`` (so ``theta_ddot = N / D``) and ``x_ddot = T - m_p l theta_ddot c / M``.
        """
        st, u, batched = check_pair(np.asarray(state), np.asarray(action), 4, 1)
        F = self.force(u)
        g, mp, M, l, pml, tau = (
            self.gravity,
            self.pole_mass,
            self.total_mass,
            self.half_length,
            self.polemass_length,
            self.timestep,
        )
        theta, omega = st[:, 2], st[:, 3]
        s, c = np.sin(theta), np.cos(theta)
        T = (F + pml * omega**2 * s) / M
        D = l * (4.0 / 3.0 - mp * c**2 / M)
        N = g * s - c * T
        thetaacc = N / D
        # Partial derivatives of (T, theta_ddot, x_ddot) in (theta, theta_dot, F).
        dT = np.stack([pml * omega**2 * c / M, 2.0 * pml * omega * s / M, np.full_like(s, 1.0 / M)], -1)
        dD_dtheta = l * 2.0 * mp * c * s / M
        dN = np.stack([g * c + s * T, np.zeros_like(s), np.zeros_like(s)], -1) - c[:, None] * dT
        dthetaacc = dN / D[:, None]
        dthetaacc[:, 0] -= N * dD_dtheta / D**2
        dxacc = dT - pml / M * c[:, None] * dthetaacc
        dxacc[:, 0] += pml / M * thetaacc * s
        batch = st.shape[0]
        # Jacobians of the velocity updates x_dot' = x_dot + tau x_ddot, theta_dot' = ...: [B, 5] on (s, F).
        J_xdot = np.zeros((batch, 5))
        J_xdot[:, 1] = 1.0
        J_xdot[:, [2, 3, 4]] += tau * dxacc
        J_omega = np.zeros((batch, 5))
        J_omega[:, 3] = 1.0
        J_omega[:, [2, 3, 4]] += tau * dthetaacc
        J_x = np.zeros((batch, 5))
        J_theta = np.zeros((batch, 5))
        J_x[:, 0] = 1.0
        J_theta[:, 2] = 1.0
        if self.integrator == "euler":
            J_x[:, 1] += tau
            J_theta[:, 3] += tau
        else:  # positions move with the new velocities
            J_x += tau * J_xdot
            J_theta += tau * J_omega
        J = np.stack([J_x, J_xdot, J_theta, J_omega], 1)
        return unbatch(J[:, :, :4], batched), unbatch(J[:, :, 4:], batched)

    def terminated(self, state: Any) -> Any:
        """Whether the env ends the episode in ``state [B, 4]`` (or ``[4]``): ``[B]`` bool (or a bool).

        ``|x| > x_threshold`` or ``|theta| > theta_threshold``, as the env tests it, or non-finite.
        """
        is_torch = isinstance(state, torch.Tensor)
        s = state if is_torch else np.asarray(state, dtype=np.float64)
        if s.ndim not in (1, 2) or s.shape[-1] != 4:
            raise ValueError(f"state: expected shape [4] or [batch, 4], got shape {tuple(s.shape)}")
        x, theta = s[..., 0], s[..., 2]
        out = (
            (x < -self.x_threshold)
            | (x > self.x_threshold)
            | (theta < -self.theta_threshold)
            | (theta > self.theta_threshold)
        )
        finite = torch.isfinite(s).all(-1) if is_torch else np.isfinite(s).all(-1)
        out = out | ~finite
        return out if is_torch or s.ndim == 2 else bool(out)

    def reward(self, state: Any, action: Any, next_state: Any = None) -> Any:
        """The env's reward of the transition: ``[B]`` float (or a float); see the module docstring.

        Default: ``1`` where ``state`` is not terminated, else ``0`` (``next_state`` is not needed).
        ``sutton_barto_reward=True``: ``-1`` where ``next_state`` (computed by :meth:`step` when not
        given) is terminated, else ``0``.
        """
        s, u, batched = check_pair(state, action, 4, 1)
        if self.sutton_barto_reward:
            nxt = self.step(s, u) if next_state is None else check_pair(next_state, action, 4, 1)[0]
            r = -1.0 * self.terminated(nxt) + 0.0  # + 0.0 turns -0.0 into 0.0
        else:
            r = 1.0 * ~self.terminated(s)
        if isinstance(r, torch.Tensor):
            r = r.to(s.dtype)
        return unbatch(r, batched) if batched or isinstance(r, torch.Tensor) else float(r[0])

    def observe(self, state: Any) -> Any:
        """The observation is the state (the env returns it cast to float32)."""
        return state

    def state_from_obs(self, obs: Any) -> Any:
        """The state is the observation."""
        return obs
