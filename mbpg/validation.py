"""Argument validators shared by the LQ mathematics, the LQ environment, the models and the planners.

Each function checks one kind of argument and returns it as float64 numpy (a matrix, a symmetrised
matrix, a vector, a number), so callers validate and convert in one call. Every failure is a
``ValueError`` whose message names the argument (the ``name`` passed, or ``discount``), says what
was expected and what was got, e.g. ``"Q: expected shape (2, 2), got shape (3, 3)"``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = [
    "Configured",
    "SYMMETRY_TOL",
    "check_covariance",
    "check_discount",
    "check_matrix",
    "check_mean",
    "check_symmetric",
]

#: Relative tolerance of the symmetry and semi-definiteness checks (times ``max(1, max |entry|)``).
SYMMETRY_TOL = 1e-9


def check_matrix(value: Any, *, name: str, shape: tuple[int, int] | None = None) -> np.ndarray:
    """``value`` as a finite float64 matrix ``[rows, cols]``.

    A scalar becomes a ``[1, 1]`` matrix. Checked: the value is 2-d (after that promotion), has
    exactly ``shape`` when one is given, and every entry is finite. Raises ``ValueError`` naming
    ``name``, the expectation and what was got.
    """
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


def check_symmetric(
    value: Any, *, name: str, definite: bool, shape: tuple[int, int] | None = None
) -> np.ndarray:
    """``value`` as a finite, square, symmetric, positive (semi-)definite float64 matrix ``[n, n]``,
    returned symmetrised, ``(arr + arr') / 2``.

    Checked: everything :func:`check_matrix` checks (with ``shape``, when given), that the matrix is
    square, symmetric to :data:`SYMMETRY_TOL` (relative to ``max(1, max |entry|)``), and that its
    smallest eigenvalue is ``> 0`` (``definite=True``) or ``>= -SYMMETRY_TOL`` relative
    (``definite=False``, semi-definite). Raises ``ValueError`` naming ``name``, the expectation and
    what was got (the shape, the matrix or its smallest eigenvalue).
    """
    arr = check_matrix(value, name=name, shape=shape)
    if arr.shape[0] != arr.shape[1]:
        raise ValueError(f"{name}: expected a square matrix, got shape {arr.shape}")
    scale = max(1.0, float(np.max(np.abs(arr))))
    if np.max(np.abs(arr - arr.T)) > SYMMETRY_TOL * scale:
        raise ValueError(f"{name}: expected a symmetric matrix, got {arr!r}")
    arr = 0.5 * (arr + arr.T)
    smallest = float(np.min(np.linalg.eigvalsh(arr)))
    if definite and smallest <= 0.0:
        raise ValueError(
            f"{name}: expected a positive definite matrix, got smallest eigenvalue {smallest:.3g}"
        )
    if not definite and smallest < -SYMMETRY_TOL * scale:
        raise ValueError(
            f"{name}: expected a positive semi-definite matrix, got smallest eigenvalue {smallest:.3g}"
        )
    return arr


def check_discount(discount: Any, *, name: str = "discount") -> float:
    """``discount`` as a float in ``(0, 1]`` (NaN is refused); ``name`` names it in the error
    (e.g. ``"weight_discount"``). Raises ``ValueError`` with the expected range and the value got."""
    value = float(discount)
    if not 0.0 < value <= 1.0:
        raise ValueError(f"{name}: expected a number in (0, 1], got {value}")
    return value


def check_covariance(value: Any, dim: int, *, name: str) -> np.ndarray:
    """An optional covariance ``[dim, dim]``: ``None`` is the zero matrix; otherwise a finite,
    symmetric positive semi-definite ``[dim, dim]`` matrix, symmetrised (:func:`check_symmetric` with
    ``definite=False``; errors name ``name``)."""
    if value is None:
        return np.zeros((dim, dim))
    return check_symmetric(value, name=name, shape=(dim, dim), definite=False)


def check_mean(value: Any, dim: int, *, name: str) -> np.ndarray:
    """An optional mean vector ``[dim]``: ``None`` is the zero vector; otherwise ``dim`` finite numbers
    in any shape (flattened to ``[dim]``). Raises ``ValueError`` naming ``name``, the expected count
    and the value got."""
    if value is None:
        return np.zeros(dim)
    arr = np.asarray(value, dtype=np.float64).reshape(-1)
    if arr.shape != (dim,) or not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected {dim} finite numbers, got {value!r}")
    return arr


class Configured:
    """Tuned by a config dataclass named in :attr:`config_class` (the learners and the planners):
    ``config=None`` means :meth:`default_config`, and a config of another class is refused."""

    config_class: type | None = None
    """The config dataclass (``None``: an abstract base, which checks nothing)."""

    @classmethod
    def default_config(cls) -> Any:
        """The configuration with every field at its default: ``config_class()``."""
        if cls.config_class is None:
            raise TypeError(f"{cls.__name__}: config: no default (config_class is not set); pass a config")
        return cls.config_class()

    @classmethod
    def checked_config(cls, config: Any) -> Any:
        """``config`` itself, or :meth:`default_config` where it is ``None``; ``TypeError`` naming
        ``config``, the expected class and the given one unless it is a :attr:`config_class`."""
        if config is None:
            return cls.default_config()
        expected = cls.config_class
        if expected is not None and not isinstance(config, expected):
            raise TypeError(
                f"{cls.__name__}: config: expected a {expected.__name__} (or None for its defaults), "
                f"got a {type(config).__name__}"
            )
        return config
