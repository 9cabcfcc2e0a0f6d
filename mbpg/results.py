"""Typed results: frozen dataclasses with named fields that turn into dicts for logging and CSV."""

from __future__ import annotations

import csv
import dataclasses
import io
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mbpg.checkpoint import atomic_write


def _as_array(values: Sequence[float] | np.ndarray, name: str, dtype: Any = np.float64) -> np.ndarray:
    arr = np.asarray(values, dtype=dtype)
    if arr.ndim != 1:
        raise ValueError(f"{name}: expected a 1-d sequence, got shape {arr.shape}")
    arr.setflags(write=False)
    return arr


def _shown(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def csv_columns(rows: Iterable[Mapping[str, Any]]) -> list[str]:
    """The keys of the mapping ``rows`` in the order they first appear (the union over the rows)."""
    return list(dict.fromkeys(k for row in rows for k in row))


def csv_text(
    rows: Iterable[Mapping[str, Any] | Sequence[Any]],
    columns: Sequence[str] | None = None,
    *,
    header: bool = True,
) -> str:
    """``rows`` as CSV text: the one formatter behind every CSV file the library writes.

    ``rows`` are mappings (column -> value; a missing key leaves its cell empty; ``columns``
    defaults to :func:`csv_columns`) or sequences of ``len(columns)`` values in column order
    (``columns`` then required). Cells are ``str(value)`` (Python floats round-trip exactly),
    ``None`` an empty cell, quoted only where needed; lines end in ``"\n"``. ``header``: start with
    the column names. A mapping with a key outside ``columns`` or a sequence of another length is
    refused with ``ValueError`` naming ``rows[i]``.
    """
    rows = list(rows)
    if columns is None:
        if any(not isinstance(row, Mapping) for row in rows):
            raise ValueError("columns: needed for rows given as sequences (only mappings name their columns)")
        columns = csv_columns(rows)
    columns = list(columns)
    known = set(columns)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    if header:
        writer.writerow(columns)
    for i, row in enumerate(rows):
        if isinstance(row, Mapping):
            extra = [k for k in row if k not in known]
            if extra:
                raise ValueError(f"rows[{i}]: keys {extra} are not among the columns {columns}")
            writer.writerow([row.get(c) for c in columns])
        else:
            if isinstance(row, (str, bytes)) or len(row) != len(columns):
                raise ValueError(f"rows[{i}]: expected {len(columns)} values (one per column), got {row!r}")
            writer.writerow(list(row))
    return buf.getvalue()


def write_csv(
    path: str | Path,
    rows: Iterable[Mapping[str, Any] | Sequence[Any]],
    columns: Sequence[str] | None = None,
) -> Path:
    """Write :func:`csv_text` of ``rows`` (header first) to ``path`` atomically (a crash leaves the
    old file or the new one, :func:`mbpg.checkpoint.atomic_write`); return ``path``."""
    text = csv_text(rows, columns)
    return atomic_write(path, lambda fh: fh.write(text.encode()))


CURVE_COLUMNS = ("steps", "episodes", "wall_time", "return_mean", "return_std")


@dataclass(frozen=True)
class Curve:
    """Evaluation return against experience, the one curve every learner and planner reports.

    All arrays have shape ``[P]`` (one entry per evaluation point):

    * ``steps`` — environment steps taken so far (real steps for model-based methods);
    * ``episodes`` — episodes finished so far;
    * ``wall_time`` — seconds since the run started;
    * ``return_mean``, ``return_std`` — mean and standard deviation of the evaluation return.
    """

    steps: np.ndarray
    episodes: np.ndarray
    wall_time: np.ndarray
    return_mean: np.ndarray
    return_std: np.ndarray
    label: str = ""

    def __post_init__(self) -> None:
        n = None
        for name in CURVE_COLUMNS:
            arr = _as_array(
                getattr(self, name), name, np.int64 if name in ("steps", "episodes") else np.float64
            )
            object.__setattr__(self, name, arr)
            if n is None:
                n = len(arr)
            elif len(arr) != n:
                raise ValueError(f"Curve.{name}: expected {n} points like 'steps', got {len(arr)}")

    def __len__(self) -> int:
        return len(self.steps)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Curve):
            return NotImplemented
        return self.label == other.label and all(
            np.array_equal(getattr(self, c), getattr(other, c)) for c in CURVE_COLUMNS
        )

    __hash__ = None  # type: ignore[assignment]

    @classmethod
    def from_points(cls, points: Sequence[Mapping[str, float]], label: str = "") -> Curve:
        """Build from a list of dicts with the keys of :data:`CURVE_COLUMNS`."""
        return cls(**{c: [p[c] for p in points] for c in CURVE_COLUMNS}, label=label)

    def to_dict(self) -> dict[str, Any]:
        return {"label": self.label, **{c: getattr(self, c).tolist() for c in CURVE_COLUMNS}}

    @classmethod
    def from_dict(cls, data: Any) -> Curve:
        """The inverse of :meth:`to_dict`, every field checked: a ``ValueError`` names the first
        field that is missing or wrong (``steps[3]: expected an integer, got 100.7``).

        ``steps`` and ``episodes`` are integers >= 0 (``steps`` non-decreasing), ``wall_time``,
        ``return_mean`` and ``return_std`` finite numbers (``wall_time`` and ``return_std`` >= 0:
        :func:`mbpg.rollout.evaluate` refuses non-finite returns), all ``[P]`` lists of one length
        ``P >= 1``.
        """
        if not isinstance(data, Mapping):
            raise ValueError(f"expected a mapping of {', '.join(CURVE_COLUMNS)}, got {type(data).__name__}")
        missing = [c for c in CURVE_COLUMNS if c not in data]
        if missing:
            raise ValueError(f"{missing[0]}: missing (a curve has {', '.join(CURVE_COLUMNS)})")
        label = data.get("label", "")
        if not isinstance(label, str):
            raise ValueError(f"label: expected a string, got {label!r}")
        n = None
        for name in CURVE_COLUMNS:
            values = data[name]
            if not isinstance(values, list) or not values:
                raise ValueError(f"{name}: expected a non-empty list, got {_shown(values)}")
            if n is None:
                n = len(values)
            elif len(values) != n:
                raise ValueError(f"{name}: expected {n} points like steps, got {len(values)}")
            for i, v in enumerate(values):
                if name in ("steps", "episodes"):
                    ok = isinstance(v, int) and not isinstance(v, bool) and v >= 0
                    what = "an integer >= 0"
                else:
                    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    what = "a finite number"
                    if name in ("wall_time", "return_std"):
                        ok = ok and v >= 0
                        what = "a finite number >= 0"
                if not ok:
                    raise ValueError(f"{name}[{i}]: expected {what}, got {_shown(v)}")
        steps = data["steps"]
        for i in range(1, len(steps)):
            if steps[i] < steps[i - 1]:
                raise ValueError(f"steps[{i}]: {steps[i]} after {steps[i - 1]}; expected non-decreasing")
        return cls(**{c: data[c] for c in CURVE_COLUMNS}, label=label)

    def steps_to(self, threshold: float) -> int | None:
        """Environment steps at the first evaluation whose mean return is at least ``threshold``;
        ``None`` if no evaluation reached it."""
        reached = np.flatnonzero(self.return_mean >= threshold)
        return int(self.steps[reached[0]]) if len(reached) else None

    def rows(self) -> list[dict[str, Any]]:
        """One dict per evaluation point, for CSV."""
        return [
            {"label": self.label, **{c: getattr(self, c)[i].item() for c in CURVE_COLUMNS}}
            for i in range(len(self))
        ]


@dataclass(frozen=True)
class UpdateMetrics:
    """What one learner update reports to callbacks and logs.

    ``values`` holds the algorithm's own figures (``loss``, ``kl``, ``grad_norm``, ...).
    """

    iteration: int
    steps: int
    episodes: int
    wall_time: float
    episode_return_mean: float = float("nan")
    values: Mapping[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        out = {k: v for k, v in dataclasses.asdict(self).items() if k != "values"}
        out.update(self.values)
        return out


@dataclass(frozen=True)
class TrainResult:
    """What ``Learner.learn`` returns.

    ``curve`` holds the returns of the training episodes finished in each update (what the learner
    saw, not a separate evaluation); ``updates`` the :class:`UpdateMetrics` of the
    latest updates (at most the learner's ``max_update_records``; the counters and the curve count
    every update).
    """

    curve: Curve
    updates: tuple[UpdateMetrics, ...]
    total_steps: int
    total_episodes: int
    wall_time: float
    stopped_early: bool = False

    def to_dict(self) -> dict[str, Any]:
        return {
            "curve": self.curve.to_dict(),
            "updates": [u.to_dict() for u in self.updates],
            "total_steps": self.total_steps,
            "total_episodes": self.total_episodes,
            "wall_time": self.wall_time,
            "stopped_early": self.stopped_early,
        }


@dataclass(frozen=True)
class PlanResult:
    """One plan from a :class:`~mbpg.interfaces.Planner`.

    * ``actions`` — ``[H, act_dim]`` planned actions (the first is applied), or ``[H]`` action
      indices for a Discrete action space (MCTS's principal variation);
    * ``states`` — ``[H + 1, state_dim]`` predicted states, the first the current one (``[0, 0]``
      where states are not vectors, as for board games);
    * ``cost`` — the objective value of the plan;
    * ``success`` and ``status`` — the solver's verdict in its own words (ipopt's status string);
    * ``fallback`` — which fallback produced ``actions`` when the solver failed (``""`` if none).
    """

    actions: np.ndarray
    states: np.ndarray
    cost: float
    success: bool
    status: str
    fallback: str = ""
    solve_time: float = float("nan")

    def to_dict(self) -> dict[str, Any]:
        return {
            "actions": np.asarray(self.actions).tolist(),
            "states": np.asarray(self.states).tolist(),
            "cost": float(self.cost),
            "success": bool(self.success),
            "status": self.status,
            "fallback": self.fallback,
            "solve_time": float(self.solve_time),
        }
