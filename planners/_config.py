"""Validators of the planners' config fields: each raises ``ValueError`` naming ``<Config>.<field>``,
what was expected and the value got (the learners' configs word them the same way)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from mbpg.validation import Configured, check_discount

__all__ = [
    "check_choice",
    "check_discount_field",
    "check_integers",
    "check_number",
    "check_seed",
    "Configured",
    "check_stds",
    "finite_number",
    "positive_int",
]


def _field(config: Any, name: str) -> str:
    return f"{type(config).__name__}.{name}"


def check_integers(config: Any, *names: str, allow_none: bool = False) -> None:
    """Each field in ``names`` is an integer ``>= 1`` (not a bool); ``None`` too with ``allow_none``."""
    for name in names:
        value = getattr(config, name)
        if value is None and allow_none:
            continue
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{_field(config, name)}: expected a positive integer, got {value!r}")


def check_number(
    config: Any,
    name: str,
    *,
    low: float = -math.inf,
    high: float = math.inf,
    open_low: bool = False,
    open_high: bool = False,
    allow_none: bool = False,
) -> None:
    """Field ``name`` is a finite real number in the interval from ``low`` to ``high`` (each end
    closed unless ``open_low``/``open_high``); ``None`` too with ``allow_none``."""
    value = getattr(config, name)
    if value is None and allow_none:
        return
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))
    ok = ok and math.isfinite(value)
    ok = ok and (value > low if open_low else value >= low) and (value < high if open_high else value <= high)
    if not ok:
        left = "(" if open_low else "["
        right = ")" if open_high else "]"
        raise ValueError(
            f"{_field(config, name)}: expected a finite number in {left}{low}, {high}{right}, got {value!r}"
        )


def check_choice(config: Any, name: str, choices: tuple[Any, ...]) -> None:
    """Field ``name`` is one of ``choices``."""
    value = getattr(config, name)
    if value not in choices:
        raise ValueError(
            f"{_field(config, name)}: expected one of {', '.join(map(repr, choices))}, got {value!r}"
        )


def check_discount_field(config: Any, name: str = "discount") -> None:
    """Field ``name`` is a discount in ``(0, 1]`` (:func:`mbpg.validation.check_discount`)."""
    check_discount(getattr(config, name), name=_field(config, name))


def check_seed(config: Any) -> None:
    """Field ``seed`` is ``None`` or an integer in ``[0, 2**32 - 1]`` (numpy's seeds; not a bool)."""
    seed = config.seed
    if seed is None:
        return
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not 0 <= seed <= 2**32 - 1:
        raise ValueError(
            f"{_field(config, 'seed')}: expected None or an integer in [0, 2**32 - 1], got {seed!r}"
        )


def check_stds(config: Any, name: str) -> None:
    """Field ``name`` is ``None``, one positive finite number, or a sequence of them (one per action)."""
    value = getattr(config, name)
    if value is None:
        return
    arr = np.asarray(value, dtype=object if isinstance(value, str) else None)
    ok = arr.dtype.kind in "iuf" and arr.ndim <= 1 and arr.size >= 1
    ok = ok and bool(np.all(np.isfinite(arr.astype(np.float64))) and np.all(arr > 0))
    if not ok:
        raise ValueError(
            f"{_field(config, name)}: expected None, a positive finite number or one per action "
            f"dimension, got {value!r}"
        )


def positive_int(value: Any, *, name: str, allow_none: bool = False) -> int | None:
    """``value`` as an int ``>= 1`` (not a bool; ``None`` passes with ``allow_none``); the
    ``ValueError`` names ``name``."""
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
        raise ValueError(f"{name}: expected a positive integer, got {value!r}")
    return int(value)


def finite_number(
    value: Any, *, name: str, low: float, high: float = math.inf, open_low: bool = False
) -> float:
    """``value`` as a finite float ``>= low`` (``> low`` with ``open_low``) and ``<= high``; the
    ``ValueError`` names ``name``."""
    ok = not isinstance(value, bool) and isinstance(value, (int, float, np.integer, np.floating))
    ok = ok and math.isfinite(value) and (value > low if open_low else value >= low) and value <= high
    if not ok:
        bound = f"{'>' if open_low else '>='} {low}" + (f" and <= {high}" if high < math.inf else "")
        raise ValueError(f"{name}: expected a finite number {bound}, got {value!r}")
    return float(value)
