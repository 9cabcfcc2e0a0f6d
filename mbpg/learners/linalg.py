"""Linear algebra shared by the natural-gradient learners (NPG, eNAC, NAC, TRPO): damped solves.

A Fisher matrix estimated from scores is singular whenever a parameter's score is zero on the
batch, and ill-conditioned whenever parameters act on very different scales, so it is never
inverted raw: every solve here is of the damped system ``(F + lambda I) x = b`` (Tikhonov; Martens
2010, Sec. 4.1, and Schulman et al. 2015, App. C, damp their Fisher the same way).

* :func:`conjugate_gradient` — CG on a matrix-vector product, for large ``D`` where ``F`` is never
  formed (Hestenes & Stiefel 1952; Nocedal & Wright 2006, Algorithm 5.2).
* :func:`damped_solve` — a direct solve for small ``D``: Cholesky of ``F + lambda I``, falling back
  to a symmetric eigendecomposition with the eigenvalues floored at ``lambda`` when round-off makes
  the damped matrix indefinite.
"""

from __future__ import annotations

from collections.abc import Callable

import torch


def conjugate_gradient(
    matvec: Callable[[torch.Tensor], torch.Tensor],
    b: torch.Tensor,
    max_iterations: int = 10,
    tolerance: float = 1e-10,
) -> torch.Tensor:
    """Approximate ``x = M^-1 b`` for a symmetric positive-definite ``M`` given only ``v -> M v``.

    ``b [D]``; at most ``max_iterations`` iterations (exact after ``D`` in exact arithmetic); stops
    when the squared residual ``|b - M x|^2`` falls below ``tolerance``. Starts from ``x = 0``, so after one
    iteration ``x`` is the steepest-descent step along ``b`` and ``b' x > 0`` always. A direction of
    non-positive curvature (``p' M p <= 0``, impossible for a damped Fisher but possible for a buggy
    ``matvec``) stops the iteration with the current ``x`` rather than dividing by it.
    """
    if max_iterations < 1:
        raise ValueError(f"max_iterations: expected a positive integer, got {max_iterations}")
    if tolerance < 0:
        raise ValueError(f"tolerance: expected a non-negative number, got {tolerance}")
    x = torch.zeros_like(b)
    r = b.clone()
    p = b.clone()
    rr = torch.dot(r, r)
    for _ in range(max_iterations):
        if rr <= tolerance:
            break
        Mp = matvec(p)
        curvature = torch.dot(p, Mp)
        if not curvature > 0:
            break
        alpha = rr / curvature
        x = x + alpha * p
        r = r - alpha * Mp
        rr_new = torch.dot(r, r)
        p = r + (rr_new / rr) * p
        rr = rr_new
    return x


def damped_solve(matrix: torch.Tensor, b: torch.Tensor, damping: float) -> torch.Tensor:
    """``(matrix + damping I)^-1 b`` for a symmetric positive semi-definite ``matrix [D, D]``.

    ``damping > 0`` keeps a singular ``matrix`` solvable. Cholesky first; if the damped matrix is
    numerically indefinite (round-off on a rank-deficient estimate), the eigenvalues of the
    symmetrised matrix are floored at 0 before the damping is added, so the result is always finite
    and ``b' x >= 0``.
    """
    if not damping > 0:
        raise ValueError(f"damping: expected a positive number, got {damping}")
    sym = 0.5 * (matrix + matrix.T)
    eye = torch.eye(sym.shape[0], dtype=sym.dtype)
    factor, info = torch.linalg.cholesky_ex(sym + damping * eye)
    if int(info) == 0:
        return torch.cholesky_solve(b[:, None], factor)[:, 0]
    values, vectors = torch.linalg.eigh(sym)
    return vectors @ ((vectors.T @ b) / (values.clamp(min=0.0) + damping))
