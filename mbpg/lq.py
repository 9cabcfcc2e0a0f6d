"""Closed-form linear-quadratic mathematics: discounted Riccati, Lyapunov values, policy costs.

The system is ``x_{t+1} = A x_t + B u_t + w_t`` with ``w_t ~ N(0, Sigma_w)``, start
``x_0 ~ N(mu_0, Sigma_0)``, and the cost ``c_t = x_t' Q x_t + u_t' R u_t`` of the *current* state
and action. The objective is the expected discounted cost ``J = E[sum_t gamma^t c_t]``.

* :func:`dlqr` — the optimal stationary gain of the discounted problem. Substituting
  ``x~_t = gamma^(t/2) x_t`` and ``u~_t = gamma^(t/2) u_t`` turns it into the undiscounted problem
  for ``(sqrt(gamma) A, sqrt(gamma) B)``, which python-control solves (Bertsekas, *Dynamic
  Programming and Optimal Control*, Vol. I, Sec. 4.1).
* :func:`lyapunov_value` — ``P = M + gamma A_cl' P A_cl``, the value matrix of a fixed linear
  closed loop.
* :func:`linear_policy_cost` — the exact ``J`` of the linear-Gaussian policy
  ``u = -K x + eps``, ``eps ~ N(0, Sigma_u)``, for an infinite or a finite horizon. It is the oracle
  against which the policy-gradient learners are tested (Peters & Schaal 2008, "Natural
  Actor-Critic", Neurocomputing 71, Sec. 4, use this LQR problem as their first benchmark).

All functions take and return numpy float64 arrays; shapes: ``A [n, n]``, ``B [n, m]``,
``Q [n, n]``, ``R [m, m]``, ``K [m, n]``.
"""

from __future__ import annotations

from typing import Any

import control
import numpy as np
import scipy.linalg

_SYMMETRY_TOL = 1e-9


def _matrix(value: Any, *, name: str, shape: tuple[int, int] | None = None) -> np.ndarray:
    """``value`` as a finite float64 matrix (scalars become ``[1, 1]``), shape-checked."""
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 0:
        arr = arr.reshape(1, 1)
    if arr.ndim != 2:
        raise ValueError(f"{name}: expected a matrix (2-d array), got shape {arr.shape}")
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got {arr!r}")
    return arr


def _symmetric(arr: np.ndarray, *, name: str, definite: bool) -> np.ndarray:
    """Check that ``arr`` is symmetric positive semi-definite (or definite) and symmetrise it."""
    if arr.shape[0] != arr.shape[1]:
        raise ValueError(f"{name}: expected a square matrix, got shape {arr.shape}")
    scale = max(1.0, float(np.max(np.abs(arr))))
    if np.max(np.abs(arr - arr.T)) > _SYMMETRY_TOL * scale:
        raise ValueError(f"{name}: expected a symmetric matrix, got {arr!r}")
    arr = 0.5 * (arr + arr.T)
    smallest = float(np.min(np.linalg.eigvalsh(arr)))
    if definite and smallest <= 0.0:
        raise ValueError(
            f"{name}: expected a positive definite matrix, got smallest eigenvalue {smallest:.3g}"
        )
    if not definite and smallest < -_SYMMETRY_TOL * scale:
        raise ValueError(
            f"{name}: expected a positive semi-definite matrix, got smallest eigenvalue "
            f"{smallest:.3g}"
        )
    return arr


def _discount(discount: float) -> float:
    discount = float(discount)
    if not 0.0 < discount <= 1.0:
        raise ValueError(f"discount: expected a number in (0, 1], got {discount}")
    return discount


def check_system(A: Any, B: Any, Q: Any, R: Any) -> tuple[np.ndarray, ...]:
    """Validate an LQ problem and return ``(A, B, Q, R)`` as float64 matrices.

    ``A [n, n]``, ``B [n, m]``, ``Q [n, n]`` symmetric PSD, ``R [m, m]`` symmetric PD, all finite;
    scalars are read as ``[1, 1]`` matrices.
    """
    A = _matrix(A, name="A")
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A: expected a square matrix, got shape {A.shape}")
    B = _matrix(B, name="B")
    if B.shape[0] != n:
        raise ValueError(f"B: expected {n} rows (the state dimension of A), got shape {B.shape}")
    m = B.shape[1]
    Q = _symmetric(_matrix(Q, name="Q", shape=(n, n)), name="Q", definite=False)
    R = _symmetric(_matrix(R, name="R", shape=(m, m)), name="R", definite=True)
    return A, B, Q, R


def dlqr(
    A: Any, B: Any, Q: Any, R: Any, *, discount: float = 1.0
) -> tuple[np.ndarray, np.ndarray]:
    """Optimal gain and value matrix of the discounted infinite-horizon LQR problem.

    Minimises ``sum_t gamma^t (x_t' Q x_t + u_t' R u_t)`` subject to ``x_{t+1} = A x_t + B u_t``.
    Returns ``(K [m, n], P [n, n])`` with the optimal control ``u = -K x`` and the optimal cost
    ``x_0' P x_0``, where ``P`` solves the discounted Riccati equation

        P = Q + gamma A' P A - gamma^2 A' P B (R + gamma B' P B)^{-1} B' P A,
        K = gamma (R + gamma B' P B)^{-1} B' P A,

    i.e. the undiscounted Riccati equation of ``(sqrt(gamma) A, sqrt(gamma) B)``, solved by
    ``control.dlqr``. Raises ``ValueError`` for invalid matrices or when no stabilising solution
    exists (``(sqrt(gamma) A, B)`` not stabilisable).
    """
    A, B, Q, R = check_system(A, B, Q, R)
    root = np.sqrt(_discount(discount))
    try:
        K, P, _ = control.dlqr(root * A, root * B, Q, R)
    except (ValueError, np.linalg.LinAlgError) as error:
        raise ValueError(
            f"dlqr: no stabilising solution for (sqrt(discount) A, sqrt(discount) B) with "
            f"discount={discount}: {error}"
        ) from error
    P = np.asarray(P, dtype=np.float64)
    return np.asarray(K, dtype=np.float64), 0.5 * (P + P.T)


def spectral_radius(matrix: Any) -> float:
    """Largest absolute eigenvalue of a square matrix."""
    return float(np.max(np.abs(np.linalg.eigvals(np.asarray(matrix, dtype=np.float64)))))


def lyapunov_value(A_cl: Any, M: Any, *, discount: float = 1.0) -> np.ndarray:
    """Value matrix ``P [n, n]`` of the closed loop ``x_{t+1} = A_cl x_t`` under cost ``x' M x``.

    Solves ``P = M + gamma A_cl' P A_cl`` (so ``sum_t gamma^t x_t' M x_t = x_0' P x_0``) with
    ``scipy.linalg.solve_discrete_lyapunov``. Raises ``ValueError`` when
    ``sqrt(gamma) A_cl`` is not stable (spectral radius >= 1): the discounted sum then diverges.
    """
    A_cl = _matrix(A_cl, name="A_cl")
    n = A_cl.shape[0]
    if A_cl.shape != (n, n):
        raise ValueError(f"A_cl: expected a square matrix, got shape {A_cl.shape}")
    M = _symmetric(_matrix(M, name="M", shape=(n, n)), name="M", definite=False)
    scaled = np.sqrt(_discount(discount)) * A_cl
    radius = spectral_radius(scaled)
    if radius >= 1.0:
        raise ValueError(
            f"A_cl: the discounted closed loop sqrt(discount) * A_cl is unstable (spectral radius "
            f"{radius:.6g} >= 1), so the infinite-horizon cost is infinite"
        )
    # solve_discrete_lyapunov(a, q) solves X = a X a' + q; with a = sqrt(gamma) A_cl' this is ours.
    P = scipy.linalg.solve_discrete_lyapunov(scaled.T, M)
    return 0.5 * (P + P.T)


def action_noise_cov(sigma: Any, action_dim: int) -> np.ndarray:
    """Action-noise covariance ``Sigma_u [m, m]`` from ``sigma``.

    ``sigma`` is a standard deviation (a scalar: the same on every action dimension), a vector of
    ``m`` standard deviations, or an ``[m, m]`` covariance matrix.
    """
    arr = np.asarray(sigma, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"sigma: expected finite values, got {arr!r}")
    if arr.ndim == 0 or arr.ndim == 1:
        std = np.broadcast_to(arr, (action_dim,)) if arr.ndim == 0 else arr
        if std.shape != (action_dim,):
            raise ValueError(
                f"sigma: expected a scalar, {action_dim} standard deviations or an "
                f"[{action_dim}, {action_dim}] covariance, got shape {arr.shape}"
            )
        if np.any(std < 0):
            raise ValueError(f"sigma: expected non-negative standard deviations, got {std!r}")
        return np.diag(std**2)
    return _symmetric(
        _matrix(arr, name="sigma", shape=(action_dim, action_dim)), name="sigma", definite=False
    )


def _optional_cov(value: Any, dim: int, *, name: str) -> np.ndarray:
    if value is None:
        return np.zeros((dim, dim))
    return _symmetric(_matrix(value, name=name, shape=(dim, dim)), name=name, definite=False)


def _optional_mean(value: Any, dim: int, *, name: str) -> np.ndarray:
    if value is None:
        return np.zeros(dim)
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (dim,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected {dim} finite numbers, got {value!r}")
    return arr


def linear_policy_cost(
    A: Any,
    B: Any,
    Q: Any,
    R: Any,
    K: Any,
    *,
    sigma: Any = 0.0,
    noise_cov: Any = None,
    discount: float = 1.0,
    init_mean: Any = None,
    init_cov: Any = None,
    horizon: int | None = None,
) -> float:
    """Exact expected discounted cost of the linear-Gaussian policy ``u = -K x + eps``.

    ``J = E[sum_{t=0}^{H-1} gamma^t (x_t' Q x_t + u_t' R u_t)]`` with ``eps ~ N(0, Sigma_u)``
    (``Sigma_u`` from ``sigma``, see :func:`action_noise_cov`), process noise ``N(0, noise_cov)``
    (``None``: none) and ``x_0 ~ N(init_mean, init_cov)`` (``None``: zero mean, zero covariance).
    The policy's reward-maximising return is ``-J``.

    With ``M = Q + K' R K``, ``A_cl = A - B K`` and the second moment ``S_t = E[x_t x_t']``:

        E[c_t] = tr(M S_t) + tr(R Sigma_u),
        S_{t+1} = A_cl S_t A_cl' + B Sigma_u B' + Sigma_w,   S_0 = Sigma_0 + mu_0 mu_0'.

    ``horizon=None`` (infinite) sums in closed form with ``P = lyapunov_value(A_cl, M, gamma)``:

        J = tr(P S_0) + gamma / (1 - gamma) tr(P (B Sigma_u B' + Sigma_w))
            + tr(R Sigma_u) / (1 - gamma);

    a finite ``horizon`` H (the number of rewards, as in an environment truncated after H steps)
    runs the recursion exactly. Raises ``ValueError`` when the infinite-horizon cost is infinite:
    ``sqrt(gamma) A_cl`` unstable, or ``gamma = 1`` with any noise.
    """
    A, B, Q, R = check_system(A, B, Q, R)
    n, m = B.shape
    K = _matrix(K, name="K", shape=(m, n))
    gamma = _discount(discount)
    sigma_u = action_noise_cov(sigma, m)
    sigma_w = _optional_cov(noise_cov, n, name="noise_cov")
    mean0 = _optional_mean(init_mean, n, name="init_mean")
    second0 = _optional_cov(init_cov, n, name="init_cov") + np.outer(mean0, mean0)
    A_cl = A - B @ K
    M = Q + K.T @ R @ K
    injected = B @ sigma_u @ B.T + sigma_w
    action_cost = float(np.trace(R @ sigma_u))
    if horizon is not None:
        horizon = int(horizon)
        if horizon < 0:
            raise ValueError(f"horizon: expected a non-negative integer or None, got {horizon}")
        total, weight, second = 0.0, 1.0, second0
        for _ in range(horizon):
            total += weight * (float(np.sum(M * second)) + action_cost)
            second = A_cl @ second @ A_cl.T + injected
            weight *= gamma
        return total
    noisy = bool(np.any(injected != 0.0) or action_cost != 0.0)
    if gamma == 1.0 and noisy:
        raise ValueError(
            "discount: with discount=1 and non-zero noise the infinite-horizon cost is infinite; "
            "use discount < 1 or a finite horizon"
        )
    try:
        P = lyapunov_value(A_cl, M, discount=gamma)
    except ValueError as error:
        raise ValueError(
            f"K: the closed loop A - B K is unstable under discount {gamma}: {error}"
        ) from error
    cost = float(np.sum(P * second0))
    if noisy:
        cost += gamma / (1.0 - gamma) * float(np.sum(P * injected)) + action_cost / (1.0 - gamma)
    return cost


def optimal_cost(
    P: Any,
    *,
    noise_cov: Any = None,
    discount: float = 1.0,
    init_mean: Any = None,
    init_cov: Any = None,
) -> float:
    """Expected optimal discounted cost ``tr(P S_0) + gamma / (1 - gamma) tr(P Sigma_w)``.

    ``P [n, n]`` from :func:`dlqr`; ``S_0 = init_cov + init_mean init_mean'``. For a fixed start
    ``x_0`` pass ``init_mean=x_0`` and no ``init_cov``: the first term is then ``x_0' P x_0``.
    """
    P = _matrix(P, name="P")
    n = P.shape[0]
    gamma = _discount(discount)
    mean0 = _optional_mean(init_mean, n, name="init_mean")
    second0 = _optional_cov(init_cov, n, name="init_cov") + np.outer(mean0, mean0)
    sigma_w = _optional_cov(noise_cov, n, name="noise_cov")
    cost = float(np.sum(P * second0))
    if np.any(sigma_w != 0.0):
        if gamma == 1.0:
            raise ValueError(
                "discount: with discount=1 and process noise the infinite-horizon cost is infinite"
            )
        cost += gamma / (1.0 - gamma) * float(np.sum(P * sigma_w))
    return cost
