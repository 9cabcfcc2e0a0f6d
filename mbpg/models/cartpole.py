"""The cart-pole of Peters & Schaal's Natural Actor-Critic benchmark, as a known model.

Peters & Schaal 2008, "Natural Actor-Critic", Neurocomputing 71, Sec. 4.2: a point-mass pole of
mass ``m = 0.15 kg`` on a massless rod of length ``l = 0.75 m``, on a cart of mass
``m_c = 1.0 kg``, pushed by a horizontal force ``F``, sampled at 60 Hz; quadratic cost with
``Q = diag(1.25, 1, 12, 0.25)`` and ``R = 0.01``.

State ``[x, x_dot, theta, theta_dot]`` with ``theta = 0`` upright. From the Lagrangian
``T = (m_c + m) x_dot^2 / 2 + m l x_dot theta_dot cos(theta) + m l^2 theta_dot^2 / 2``,
``V = m g l cos(theta)``:

    x_ddot     = (F + m sin(theta) (l theta_dot^2 - g cos(theta))) / (m_c + m sin(theta)^2)
    theta_ddot = (g sin(theta) - cos(theta) x_ddot) / l

and linearised at the upright rest ``x_ddot = (F - m g theta) / m_c``,
``theta_ddot = ((m_c + m) g theta - F) / (m_c l)``. The discrete step is explicit Euler,
``s' = s + dt f(s, F)``, so the Jacobians of the step are exactly ``I + dt df/ds`` and
``dt df/dF``; :class:`mbpg.envs.NACCartPoleEnv` steps with this model.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from mbpg.models.linear import check_pair, unbatch
from mbpg.spaces import positive_number

NAC_STATE_COST = np.diag([1.25, 1.0, 12.0, 0.25])
NAC_ACTION_COST = np.array([[0.01]])


class CartPoleModel:
    """Explicit-Euler cart-pole, batched, for numpy (float64), torch (differentiable) and casadi.

    Args:
        pole_length: ``l``, rod length to the point mass [m].
        pole_mass: ``m`` [kg].
        cart_mass: ``m_c`` [kg].
        gravity: ``g`` [m/s^2].
        timestep: ``dt`` [s] (60 Hz by default).
        Q: state cost matrix of ``reward = -(s' Q s + F R F)`` (current state and action).
        R: action cost of that reward.
    """

    state_dim = 4
    action_dim = 1

    def __init__(
        self,
        *,
        pole_length: float = 0.75,
        pole_mass: float = 0.15,
        cart_mass: float = 1.0,
        gravity: float = 9.81,
        timestep: float = 1.0 / 60.0,
        Q: Any = NAC_STATE_COST,
        R: Any = NAC_ACTION_COST,
    ) -> None:
        from mbpg.validation import check_symmetric

        self.pole_length = positive_number(pole_length, name="pole_length")
        self.pole_mass = positive_number(pole_mass, name="pole_mass")
        self.cart_mass = positive_number(cart_mass, name="cart_mass")
        self.gravity = positive_number(gravity, name="gravity")
        self.timestep = positive_number(timestep, name="timestep")
        self.Q = check_symmetric(Q, name="Q", shape=(4, 4), definite=False)
        self.R = check_symmetric(R, name="R", shape=(1, 1), definite=True)

    def __repr__(self) -> str:
        return (
            f"CartPoleModel(pole_length={self.pole_length}, pole_mass={self.pole_mass}, "
            f"cart_mass={self.cart_mass}, gravity={self.gravity}, timestep={self.timestep})"
        )

    def _accelerations(self, theta: Any, theta_dot: Any, force: Any, sin: Any, cos: Any) -> tuple:
        """``(x_ddot, theta_ddot)`` for any array library given its ``sin`` and ``cos``."""
        m, l, g = self.pole_mass, self.pole_length, self.gravity
        s, c = sin(theta), cos(theta)
        x_ddot = (force + m * s * (l * theta_dot**2 - g * c)) / (self.cart_mass + m * s**2)
        theta_ddot = (g * s - c * x_ddot) / l
        return x_ddot, theta_ddot

    def step(self, state: Any, action: Any) -> Any:
        """Next state ``[B, 4]`` (or ``[4]``) from ``state [B, 4]`` and force ``action [B, 1]``.

        numpy in, float64 numpy out; torch in, torch out (differentiable).
        """
        s, u, batched = check_pair(state, action, 4, 1)
        if isinstance(s, torch.Tensor):
            sin, cos, stack = torch.sin, torch.cos, torch.stack
            u = u.to(s.dtype)
        else:
            sin, cos, stack = np.sin, np.cos, np.stack
        x_dot, theta, theta_dot = s[:, 1], s[:, 2], s[:, 3]
        x_ddot, theta_ddot = self._accelerations(theta, theta_dot, u[:, 0], sin, cos)
        derivative = stack([x_dot, x_ddot, theta_dot, theta_ddot], -1)
        return unbatch(s + self.timestep * derivative, batched)

    def torch_step(self, state: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """Differentiable :meth:`step` on torch tensors."""
        return self.step(state, action)

    def casadi_step(self, x: Any, u: Any) -> Any:
        """Symbolic next state for a casadi column ``x [4, 1]`` and force ``u`` (``[1, 1]``)."""
        import casadi

        x_ddot, theta_ddot = self._accelerations(x[2], x[3], u[0], casadi.sin, casadi.cos)
        return x + self.timestep * casadi.vertcat(x[1], x_ddot, x[3], theta_ddot)

    def reward(self, state: Any, action: Any, next_state: Any = None) -> Any:
        """``-(s' Q s + F R F)`` of the current state and action: ``[B]`` (or a scalar)."""
        s, u, batched = check_pair(state, action, 4, 1)
        if isinstance(s, torch.Tensor):
            Q = torch.as_tensor(self.Q, dtype=s.dtype, device=s.device)
            u = u.to(s.dtype)
            cost = ((s @ Q) * s).sum(-1) + float(self.R[0, 0]) * u[:, 0] ** 2
        else:
            cost = np.einsum("bi,ij,bj->b", s, self.Q, s) + self.R[0, 0] * u[:, 0] ** 2
        return unbatch(-cost, batched)

    def linearize(self, state: Any, action: Any) -> tuple[np.ndarray, np.ndarray]:
        """Analytic Jacobians of :meth:`step`: ``A [B, 4, 4]``, ``B [B, 4, 1]`` (or unbatched).

        With ``s = sin(theta)``, ``c = cos(theta)``, ``D = m_c + m s^2`` and
        ``N = F + m s (l theta_dot^2 - g c)`` (so ``x_ddot = N / D``):
        ``dN/dtheta = m l theta_dot^2 c - m g (c^2 - s^2)``, ``dD/dtheta = 2 m s c``.
        """
        st, u, batched = check_pair(np.asarray(state), np.asarray(action), 4, 1)
        m, l, g, dt = self.pole_mass, self.pole_length, self.gravity, self.timestep
        theta, omega, force = st[:, 2], st[:, 3], u[:, 0]
        s, c = np.sin(theta), np.cos(theta)
        D = self.cart_mass + m * s**2
        N = force + m * s * (l * omega**2 - g * c)
        x_ddot = N / D
        dN_dtheta = m * l * omega**2 * c - m * g * (c**2 - s**2)
        dxdd_dtheta = (dN_dtheta * D - N * 2.0 * m * s * c) / D**2
        dxdd_domega = 2.0 * m * s * l * omega / D
        dxdd_dforce = 1.0 / D
        dtdd_dtheta = (g * c + s * x_ddot - c * dxdd_dtheta) / l
        dtdd_domega = -c * dxdd_domega / l
        dtdd_dforce = -c * dxdd_dforce / l
        batch = st.shape[0]
        A = np.zeros((batch, 4, 4))
        A[:, 0, 1] = 1.0
        A[:, 1, 2], A[:, 1, 3] = dxdd_dtheta, dxdd_domega
        A[:, 2, 3] = 1.0
        A[:, 3, 2], A[:, 3, 3] = dtdd_dtheta, dtdd_domega
        A = np.eye(4) + dt * A
        B = np.zeros((batch, 4, 1))
        B[:, 1, 0], B[:, 3, 0] = dt * dxdd_dforce, dt * dtdd_dforce
        return unbatch(A, batched), unbatch(B, batched)

    def upright_linearization(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A [4, 4], B [4, 1])`` of the Euler step at the upright rest with zero force.

        From the closed-form linearised equations: ``A = I + dt A_c``, ``B = dt B_c`` with
        ``x_ddot = (F - m g theta) / m_c`` and ``theta_ddot = ((m_c + m) g theta - F) / (m_c l)``.
        """
        m, mc, l, g, dt = (self.pole_mass, self.cart_mass, self.pole_length, self.gravity, self.timestep)
        A_c = np.array(
            [
                [0.0, 1.0, 0.0, 0.0],
                [0.0, 0.0, -m * g / mc, 0.0],
                [0.0, 0.0, 0.0, 1.0],
                [0.0, 0.0, (mc + m) * g / (mc * l), 0.0],
            ]
        )
        B_c = np.array([[0.0], [1.0 / mc], [0.0], [-1.0 / (mc * l)]])
        return np.eye(4) + dt * A_c, dt * B_c

    def observe(self, state: Any) -> Any:
        """The observation is the state."""
        return state

    def state_from_obs(self, obs: Any) -> Any:
        """The state is the observation."""
        return obs
