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

* :func:`linear_policy_gradient`, :func:`linear_policy_fisher`, :func:`policy_gradient_oracle`,
  :func:`linear_policy_kl` — the exact gradient of that cost in ``K`` and ``log sigma``, the Fisher
  matrix of the scores under a chosen step weighting, the natural gradient, eNAC's large-batch
  limit and the expected KL between two such policies, over the finite horizon the environment
  truncates at or an infinite one (derivation in the comment above :func:`linear_policy_gradient`).

All functions take and return numpy float64 arrays; shapes: ``A [n, n]``, ``B [n, m]``,
``Q [n, n]``, ``R [m, m]``, ``K [m, n]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from mbpg.validation import check_covariance, check_discount, check_matrix, check_mean, check_symmetric


def check_system(A: Any, B: Any, Q: Any, R: Any) -> tuple[np.ndarray, ...]:
    """Validate an LQ problem and return ``(A, B, Q, R)`` as float64 matrices.

    ``A [n, n]``, ``B [n, m]``, ``Q [n, n]`` symmetric PSD, ``R [m, m]`` symmetric PD, all finite;
    scalars are read as ``[1, 1]`` matrices.
    """
    A = check_matrix(A, name="A")
    n = A.shape[0]
    if A.shape != (n, n):
        raise ValueError(f"A: expected a square matrix, got shape {A.shape}")
    B = check_matrix(B, name="B")
    if B.shape[0] != n:
        raise ValueError(f"B: expected {n} rows (the state dimension of A), got shape {B.shape}")
    m = B.shape[1]
    Q = check_symmetric(Q, name="Q", shape=(n, n), definite=False)
    R = check_symmetric(R, name="R", shape=(m, m), definite=True)
    return A, B, Q, R


def dlqr(A: Any, B: Any, Q: Any, R: Any, *, discount: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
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
    root = np.sqrt(check_discount(discount))
    # Imported here, not at module level: python-control pulls in matplotlib and scipy.signal,
    # about 1 s of every `import mbpg`.
    import control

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
    A_cl = check_matrix(A_cl, name="A_cl")
    n = A_cl.shape[0]
    if A_cl.shape != (n, n):
        raise ValueError(f"A_cl: expected a square matrix, got shape {A_cl.shape}")
    M = check_symmetric(M, name="M", shape=(n, n), definite=False)
    scaled = np.sqrt(check_discount(discount)) * A_cl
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
    return check_symmetric(arr, name="sigma", shape=(action_dim, action_dim), definite=False)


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
    K = check_matrix(K, name="K", shape=(m, n))
    gamma = check_discount(discount)
    sigma_u = action_noise_cov(sigma, m)
    sigma_w = check_covariance(noise_cov, n, name="noise_cov")
    mean0 = check_mean(init_mean, n, name="init_mean")
    second0 = check_covariance(init_cov, n, name="init_cov") + np.outer(mean0, mean0)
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
        raise ValueError(f"K: the closed loop A - B K is unstable under discount {gamma}: {error}") from error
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
    P = check_matrix(P, name="P")
    n = P.shape[0]
    gamma = check_discount(discount)
    mean0 = check_mean(init_mean, n, name="init_mean")
    second0 = check_covariance(init_cov, n, name="init_cov") + np.outer(mean0, mean0)
    sigma_w = check_covariance(noise_cov, n, name="noise_cov")
    cost = float(np.sum(P * second0))
    if np.any(sigma_w != 0.0):
        if gamma == 1.0:
            raise ValueError(
                "discount: with discount=1 and process noise the infinite-horizon cost is infinite"
            )
        cost += gamma / (1.0 - gamma) * float(np.sum(P * sigma_w))
    return cost


# ---------------------------------------------------------------------------------------------------
# Exact policy gradient and Fisher information of the linear-Gaussian policy (the test oracle).
#
# Policy ``u = W x + diag(sigma) z``, ``z ~ N(0, I)``, with parameters ``theta = (log sigma, vec W)``
# (``log sigma [m]``, then ``W = -K`` flattened row-major: the order of ``LinearGaussianPolicy``'s
# ``parameters()``, where torch lists the module's own ``log_std`` before ``linear.weight``).
# With ``eps = u - W x``, ``Sigma_u = diag(sigma^2)``, the per-step score is
#
#     psi_W = Sigma_u^-1 eps x',     psi_{log sigma_i} = eps_i^2 / sigma_i^2 - 1.
#
# Over ``H`` steps, with ``S_t = E[x_t x_t']`` (recursion above), the time-varying cost-to-go
# matrices ``P_H = 0``, ``P_t = M + gamma A_cl' P_{t+1} A_cl`` and
#
#     E_t = R + gamma B' P_{t+1} B,     G_t = E_t K - gamma B' P_{t+1} A,
#
# the cost-advantage of step t is ``A_t(x, u) = -2 eps' G_t x + eps' E_t eps - tr(E_t Sigma_u)``
# (expand ``Q_t(x, u) = x'Qx + u'Ru + gamma E[V_{t+1}(Ax + Bu + w)]``). Hence, for any step weights
# ``omega_t``, the Gaussian moments ``E[eps eps'] = Sigma_u``, ``E[(z^2 - 1) z^2] = 2`` and the odd
# moments vanishing give
#
#     sum_t omega_t E[psi_t psi_t'] = blockdiag(2 sum_t omega_t I, kron(Sigma_u^-1, sum_t omega_t S_t))
#     sum_t omega_t E[psi_t A^ret_t] = (-2 sigma^2 * diag(sum_t omega_t E_t), vec(2 sum_t omega_t G_t S_t))
#
# (``A^ret = -A``: the return is the negative cost). ``omega_t = gamma^t`` is the policy-gradient
# theorem: the second line is then ``grad J_return`` (Sutton et al. 2000), i.e.
# ``dcost/dK = 2 sum_t gamma^t G_t S_t`` (Fazel et al. 2018, Lemma 1, with the discount and the finite
# horizon) and ``dcost/dSigma_u = sum_t gamma^t E_t``. The infinite-horizon limit replaces the sums
# by discounted Lyapunov solutions (stationary ``P``; ``sum_t rho^t S_t`` solves
# ``X = S_0 + rho A_cl X A_cl' + rho/(1 - rho) N``).


def _std_vector(sigma: Any, action_dim: int) -> np.ndarray:
    arr = np.asarray(sigma, dtype=np.float64)
    std = np.broadcast_to(arr, (action_dim,)).copy() if arr.ndim == 0 else arr.reshape(-1)
    if arr.ndim > 1 or std.shape != (action_dim,) or not np.all(np.isfinite(std)) or np.any(std <= 0):
        raise ValueError(
            f"sigma: expected a positive scalar or {action_dim} positive standard deviations (the "
            f"gradient is taken with respect to log sigma), got {sigma!r}"
        )
    return std


def _weighted_moments(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    K: np.ndarray,
    sigma_u: np.ndarray,
    sigma_w: np.ndarray,
    second0: np.ndarray,
    gamma: float,
    weight_discount: float,
    horizon: int | None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """``(sum_t w_t S_t, sum_t w_t G_t S_t, sum_t w_t E_t, sum_t w_t)`` with ``w_t = weight_discount^t``."""
    n, m = B.shape
    A_cl = A - B @ K
    M = Q + K.T @ R @ K
    injected = B @ sigma_u @ B.T + sigma_w
    rho = weight_discount
    if horizon is not None:
        # Backward pass for the value matrices P_{t+1}, forward pass for the second moments S_t.
        P_next = [np.zeros((n, n))] * horizon
        P = np.zeros((n, n))
        for t in range(horizon - 1, -1, -1):
            P_next[t] = P
            P = M + gamma * A_cl.T @ P @ A_cl
        sum_S, sum_GS, sum_E, total = np.zeros((n, n)), np.zeros((m, n)), np.zeros((m, m)), 0.0
        S, w = second0, 1.0
        for t in range(horizon):
            E = R + gamma * B.T @ P_next[t] @ B
            G = E @ K - gamma * B.T @ P_next[t] @ A
            sum_S += w * S
            sum_GS += w * G @ S
            sum_E += w * E
            total += w
            S = A_cl @ S @ A_cl.T + injected
            w *= rho
        return sum_S, sum_GS, sum_E, total
    if rho >= 1.0:
        raise ValueError(
            f"weight_discount: expected a value < 1 for an infinite horizon (the weighted sums diverge), "
            f"got {rho}"
        )
    try:
        P = lyapunov_value(A_cl, M, discount=gamma)
    except ValueError as error:
        raise ValueError(f"K: the closed loop A - B K is unstable under discount {gamma}: {error}") from error
    scaled = np.sqrt(rho) * A_cl
    if spectral_radius(scaled) >= 1.0:
        raise ValueError("K: sqrt(weight_discount) (A - B K) is unstable, the weighted state sum diverges")
    sum_S = scipy.linalg.solve_discrete_lyapunov(scaled, second0 + rho / (1.0 - rho) * injected)
    sum_S = 0.5 * (sum_S + sum_S.T)
    E = R + gamma * B.T @ P @ B
    G = E @ K - gamma * B.T @ P @ A
    return sum_S, G @ sum_S, E / (1.0 - rho), 1.0 / (1.0 - rho)


def _problem(A, B, Q, R, K, sigma, noise_cov, discount, init_mean, init_cov, horizon):
    """Validated ``(A, B, Q, R, K, std, gamma, Sigma_w, S_0, horizon)``; ``Q, R = None``: state
    statistics only (Fisher, KL), for which the cost matrices and the discount do not matter."""
    if Q is None:
        A_arr = check_matrix(A, name="A")
        Q, R = np.zeros((A_arr.shape[0],) * 2), np.eye(check_matrix(B, name="B").shape[1])
    A, B, Q, R = check_system(A, B, Q, R)
    n, m = B.shape
    K = check_matrix(K, name="K", shape=(m, n))
    std = _std_vector(sigma, m)
    gamma = check_discount(discount)
    sigma_w = check_covariance(noise_cov, n, name="noise_cov")
    mean0 = check_mean(init_mean, n, name="init_mean")
    second0 = check_covariance(init_cov, n, name="init_cov") + np.outer(mean0, mean0)
    if horizon is not None:
        if isinstance(horizon, bool) or int(horizon) != horizon or horizon < 1:
            raise ValueError(f"horizon: expected a positive integer or None, got {horizon!r}")
        horizon = int(horizon)
    elif gamma == 1.0:
        raise ValueError("discount: with discount=1 and action noise the infinite-horizon cost is infinite")
    return A, B, Q, R, K, std, gamma, sigma_w, second0, horizon


def linear_policy_gradient(
    A: Any,
    B: Any,
    Q: Any,
    R: Any,
    K: Any,
    *,
    sigma: Any,
    noise_cov: Any = None,
    discount: float = 1.0,
    init_mean: Any = None,
    init_cov: Any = None,
    horizon: int | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Exact gradient of :func:`linear_policy_cost` in the gain and the log standard deviations.

    Returns ``(dJ/dK [m, n], dJ/dlog sigma [m])`` of the expected discounted *cost* ``J`` of
    ``u = -K x + diag(sigma) z`` (``sigma``: a positive scalar or ``[m]`` values)::

        dJ/dK = 2 sum_t gamma^t [(R + gamma B' P_{t+1} B) K - gamma B' P_{t+1} A] S_t,
        dJ/dlog sigma_i = 2 sigma_i^2 sum_t gamma^t [R + gamma B' P_{t+1} B]_ii,

    over ``horizon`` steps (``P_H = 0``), or with the stationary ``P`` and
    ``Sigma_K = sum_t gamma^t S_t`` (a discounted Lyapunov equation) for ``horizon=None``. The
    learners ascend the return ``-J``: its gradient in ``W = -K`` is ``+dJ/dK``, in ``log sigma``
    ``-dJ/dlog sigma`` (see :func:`policy_gradient_oracle`).
    """
    A, B, Q, R, K, std, gamma, sigma_w, second0, horizon = _problem(
        A, B, Q, R, K, sigma, noise_cov, discount, init_mean, init_cov, horizon
    )
    _, sum_GS, sum_E, _ = _weighted_moments(
        A, B, Q, R, K, np.diag(std**2), sigma_w, second0, gamma, gamma, horizon
    )
    return 2.0 * sum_GS, 2.0 * std**2 * np.diag(sum_E)


def linear_policy_fisher(
    A: Any,
    B: Any,
    K: Any,
    *,
    sigma: Any,
    weight_discount: float,
    noise_cov: Any = None,
    init_mean: Any = None,
    init_cov: Any = None,
    horizon: int | None = None,
) -> np.ndarray:
    """Exact ``F = sum_t w_t E[psi_t psi_t']``, ``w_t = weight_discount^t``: ``[D, D]``, ``D = m + m n``.

    ``psi_t`` is the score of step ``t`` in ``(log sigma, vec W)`` (``W = -K`` row-major); ``F`` is
    ``blockdiag(2 sum_t w_t I_m, kron(diag(sigma^-2), sum_t w_t S_t))``. The weighting decides which
    Fisher it is: ``weight_discount = discount`` is the (unnormalised) Fisher of the discounted
    state distribution (Kakade 2001; Peters & Schaal 2008, Eq. 16), for which ``F^-1 grad J`` are
    the compatible-function-approximation weights; ``1`` (finite horizon only) is the Fisher of the
    ``H``-step trajectory distribution ``E[grad log p(tau) grad log p(tau)']`` (the cross terms of
    different steps vanish), so ``dtheta' F dtheta / 2`` is the trajectory KL to second order;
    ``discount^2`` is the matrix eNAC's regression on discounted summed scores estimates.
    """
    A, B, Q, R, K, std, _, sigma_w, second0, horizon = _problem(
        A, B, None, None, K, sigma, noise_cov, 0.5, init_mean, init_cov, horizon
    )
    rho = check_discount(weight_discount, name="weight_discount")
    # The cost matrices and the discount (of the value matrices) do not enter the state sums.
    sum_S, _, _, total = _weighted_moments(
        A, B, Q, R, K, np.diag(std**2), sigma_w, second0, 0.5, rho, horizon
    )
    return _fisher_blocks(std, sum_S, total)


def _fisher_blocks(std: np.ndarray, sum_S: np.ndarray, total: float) -> np.ndarray:
    m, n = len(std), sum_S.shape[0]
    F = np.zeros((m + m * n, m + m * n))
    F[:m, :m] = 2.0 * total * np.eye(m)
    F[m:, m:] = np.kron(np.diag(std**-2), sum_S)
    return F


@dataclass(frozen=True)
class PolicyGradientOracle:
    """Exact figures of a linear-Gaussian policy on an LQ problem (see :func:`policy_gradient_oracle`).

    All vectors are in the order of ``LinearGaussianPolicy(...).parameters()`` (``log sigma [m]``,
    then ``vec W`` row-major with ``W = -K``), ``D = m + m n``:

    * ``cost`` — ``J``, the expected discounted cost; ``return_`` = ``-J``;
    * ``gradient [D]`` — ``grad_theta`` of the return (what the learners ascend);
    * ``fisher [D, D]`` — ``sum_t gamma^t E[psi_t psi_t']`` (discounted state distribution);
    * ``trajectory_fisher [D, D]`` — ``sum_t E[psi_t psi_t']`` (finite horizon only, else None);
    * ``natural_gradient [D]`` — ``fisher^-1 gradient`` (the compatible weights ``w``);
    * ``enac_weights [D]`` — the large-batch limit of eNAC's regression of ``sum_t gamma^t r_t``
      on ``[sum_t gamma^t psi_t, 1]``: ``F_2^-1 g_2`` with ``F_2 = sum_t gamma^2t E[psi psi']``,
      ``g_2 = sum_t gamma^2t E[psi_t A_t]``. It equals ``natural_gradient`` when the advantage is
      exactly compatible (stationary, ``m = 1``); over a finite horizon the time-varying ``P_t``
      make them differ slightly.
    """

    cost: float
    return_: float
    gradient: np.ndarray
    fisher: np.ndarray
    trajectory_fisher: np.ndarray | None
    natural_gradient: np.ndarray
    enac_weights: np.ndarray


def policy_gradient_oracle(
    A: Any,
    B: Any,
    Q: Any,
    R: Any,
    K: Any,
    *,
    sigma: Any,
    noise_cov: Any = None,
    discount: float = 1.0,
    init_mean: Any = None,
    init_cov: Any = None,
    horizon: int | None = None,
) -> PolicyGradientOracle:
    """The exact return, gradient, Fisher matrices and natural gradient of ``u = -K x + diag(sigma) z``.

    Over ``horizon`` steps (``horizon=None``: infinite), the H-step discounted return
    ``-E[sum_{t<H} gamma^t (x'Qx + u'Ru)]`` that the episodes of ``mbpg/LinearQuadratic-v0`` (truncated
    after ``env.horizon`` steps) estimate. See :class:`PolicyGradientOracle` for the fields.
    """
    A, B, Q, R, K, std, gamma, sigma_w, second0, horizon = _problem(
        A, B, Q, R, K, sigma, noise_cov, discount, init_mean, init_cov, horizon
    )
    sigma_u = np.diag(std**2)
    args = (A, B, Q, R, K, sigma_u, sigma_w, second0, gamma)

    def weighted(rho: float) -> tuple[np.ndarray, np.ndarray]:
        sum_S, sum_GS, sum_E, total = _weighted_moments(*args, rho, horizon)
        g = np.concatenate([-2.0 * std**2 * np.diag(sum_E), (2.0 * sum_GS).reshape(-1)])
        return g, _fisher_blocks(std, sum_S, total)

    gradient, fisher = weighted(gamma)
    g2, f2 = weighted(gamma**2)
    trajectory = weighted(1.0)[1] if horizon is not None else None
    cost = linear_policy_cost(
        A, B, Q, R, K, sigma=std, noise_cov=sigma_w, discount=gamma, init_cov=second0, horizon=horizon
    )
    return PolicyGradientOracle(
        cost=cost,
        return_=-cost,
        gradient=gradient,
        fisher=fisher,
        trajectory_fisher=trajectory,
        natural_gradient=np.linalg.solve(fisher, gradient),
        enac_weights=np.linalg.solve(f2, g2),
    )


def linear_policy_kl(
    A: Any,
    B: Any,
    K: Any,
    K_new: Any,
    *,
    sigma: Any,
    sigma_new: Any,
    weight_discount: float,
    noise_cov: Any = None,
    init_mean: Any = None,
    init_cov: Any = None,
    horizon: int | None = None,
) -> float:
    """Exact ``sum_t w_t E_{x_t}[KL(pi(.|x_t) || pi_new(.|x_t))]``, states from the old policy.

    ``pi = N(-K x, diag(sigma^2))``, ``pi_new = N(-K_new x, diag(sigma_new^2))``,
    ``w_t = weight_discount^t``. With ``weight_discount = 1`` over a finite horizon this is the KL
    between the two trajectory distributions (chain rule); its second-order expansion in the
    parameters is ``dtheta' F dtheta / 2`` with :func:`linear_policy_fisher` of the same weighting.
    """
    A, B, Q, R, K, std, _, sigma_w, second0, horizon = _problem(
        A, B, None, None, K, sigma, noise_cov, 0.5, init_mean, init_cov, horizon
    )
    K_new = check_matrix(K_new, name="K_new", shape=K.shape)
    std_new = _std_vector(sigma_new, B.shape[1])
    rho = check_discount(weight_discount, name="weight_discount")
    sum_S, _, _, total = _weighted_moments(
        A, B, Q, R, K, np.diag(std**2), sigma_w, second0, 0.5, rho, horizon
    )
    D = K - K_new
    per_state = np.sum(np.log(std_new / std) + std**2 / (2 * std_new**2) - 0.5)
    return float(total * per_state + 0.5 * np.trace(np.diag(std_new**-2) @ D @ sum_S @ D.T))
