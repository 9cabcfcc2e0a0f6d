"""One row of scalars per learner update, into a CSV file and (where installed) TensorBoard.

``learner.learn(env, total_steps=..., logger=Logger("runs/ppo"))`` writes, after every update of
any :class:`~mbpg.learners.base.BatchLearner`, one row of ``runs/ppo/progress.csv`` (and, with the
``tensorboard`` package, of an event file in the same folder):

* the counters: ``steps`` (environment steps so far), ``updates``, ``episodes`` (finished so far);
* the time: ``wall_time`` and ``cpu_time`` (seconds of this process's CPU, all threads), both
  counted from the start of the run as ``TrainResult.wall_time`` is (a resumed run goes on from
  the checkpoint's);
* the return of the training episodes finished since the previous row (the rollouts the learner
  saw, not a separate evaluation): ``return_mean``, ``return_std``, ``return_min``,
  ``return_max``, ``episode_length_mean`` and their count ``episodes_finished`` (``nan`` where
  none finished, as in an off-policy learner's one-step batches);
* the learner's own figures, its :attr:`~mbpg.results.UpdateMetrics.values` (``loss``, ``kl``,
  ``loss_term/<name>`` ...), as ``update/<key>``.

Stable columns: the counters, times and returns come first, in that order, then the learner's
keys in the order they first appeared. A key that first appears in a later row widens the header:
the file is rewritten once (atomically) with an empty cell for it in every earlier row, so every
row always has the header's columns; a key missing from a row leaves its cell empty.

Resumption: the file mirrors the learner's history. When :meth:`~mbpg.learners.base.BatchLearner.learn`
starts, rows past the learner's update count are dropped: a run resumed from a checkpoint redoes
them (TensorBoard's events past the checkpoint's step are purged likewise), and a fresh learner
given the folder of an earlier run starts the file afresh.
"""

from __future__ import annotations

import csv
import importlib.util
import math
import os
import secrets
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mbpg.results import UpdateMetrics, csv_text, write_csv

FORMATS = ("csv", "tensorboard")
"""The formats a :class:`Logger` writes."""

CSV_NAME = "progress.csv"
"""The name of the CSV file inside the logger's folder."""

FIXED_COLUMNS = (
    "steps",
    "updates",
    "episodes",
    "wall_time",
    "cpu_time",
    "episodes_finished",
    "return_mean",
    "return_std",
    "return_min",
    "return_max",
    "episode_length_mean",
)
"""The columns every row has, first and in this order; the learner's ``update/<key>`` follow."""

_TAGS = {  # TensorBoard tags of the fixed columns (steps is the x axis)
    "updates": "time/updates",
    "episodes": "rollout/episodes",
    "wall_time": "time/wall_time",
    "cpu_time": "time/cpu_time",
    "episodes_finished": "rollout/episodes_finished",
    "return_mean": "rollout/return_mean",
    "return_std": "rollout/return_std",
    "return_min": "rollout/return_min",
    "return_max": "rollout/return_max",
    "episode_length_mean": "rollout/episode_length_mean",
}


def tensorboard_available() -> bool:
    """Whether the ``tensorboard`` package (the ``mbpg[tensorboard]`` extra) is installed."""
    return importlib.util.find_spec("tensorboard") is not None


class Logger:
    """Writes one row of scalars per learner update (see the module's docstring for the columns).

    ``folder``: where ``progress.csv`` and the TensorBoard event files go (created if missing;
    ``ValueError`` naming ``folder`` if it cannot be written). ``formats``: a sequence among
    :data:`FORMATS`; ``None`` (the default) is CSV, plus TensorBoard where the ``tensorboard``
    package is installed. Naming ``"tensorboard"`` without the package raises ``ImportError``.
    ``every``: write a row every ``every`` updates (and after the last update of each
    ``learn()`` call); its returns cover every episode finished since the previous row, its
    ``update/<key>`` figures are those of the update it is written at. An online learner updates
    at every environment step: ``every=1000`` keeps its log small.

    Pass it to ``learn(..., logger=logger)``; :meth:`write` adds a row of any scalars directly.
    The CSV file is flushed after every row; :meth:`close` (or ``with Logger(...) as logger:``)
    closes the files.
    """

    def __init__(self, folder: str | Path, *, formats: Sequence[str] | None = None, every: int = 1) -> None:
        self.formats = _checked_formats(formats)
        if isinstance(every, bool) or not isinstance(every, (int, np.integer)) or every < 1:
            raise ValueError(f"Logger.every: expected a positive integer, got {every!r}")
        self.every = int(every)
        self.folder = _writable_folder(folder)
        self.csv_path = self.folder / CSV_NAME
        self.columns: list[str] = list(FIXED_COLUMNS)
        """The CSV's columns so far (the header of :attr:`csv_path`)."""
        self._csv: Any = None  # the CSV file, open for appending once it has its header
        self._tensorboard: Any = None
        self._returns: list[float] = []  # episodes finished since the last row
        self._lengths: list[float] = []
        self._pending: dict[str, float] | None = None  # the latest update's row, not yet written

    # -- what learn() calls ---------------------------------------------------------------------

    def start(self, updates: int, steps: int) -> None:
        """Start (or resume) a run at the learner's ``updates`` and ``steps``: rows of ``progress.csv``
        past ``updates`` are dropped and TensorBoard events past ``steps`` purged."""
        self._returns, self._lengths, self._pending = [], [], None
        if "csv" in self.formats:
            self._close_csv()
            rows = self._read_rows()
            kept = [r for r in rows if _as_number(r.get("updates")) <= updates]
            if len(kept) != len(rows) or not self.csv_path.exists():
                write_csv(self.csv_path, kept, self.columns)
        if "tensorboard" in self.formats:
            self._open_tensorboard(purge_step=steps + 1 if steps else None)

    def record_update(
        self,
        metrics: UpdateMetrics,
        episode_returns: np.ndarray,
        episode_lengths: np.ndarray,
        *,
        cpu_time: float,
    ) -> None:
        """Take one update: its ``metrics``, the returns ``[E]`` and lengths ``[E]`` of the episodes it
        finished, the CPU seconds of the run so far; write the row when it is due (``every``)."""
        self._returns.extend(float(r) for r in episode_returns)
        self._lengths.extend(float(n) for n in episode_lengths)
        returns = np.asarray(self._returns, dtype=np.float64)
        found = len(returns) > 0

        def stat(fn: Any) -> float:
            return float(fn(returns)) if found else float("nan")

        row = {
            "steps": metrics.steps,
            "updates": metrics.iteration,
            "episodes": metrics.episodes,
            "wall_time": metrics.wall_time,
            "cpu_time": float(cpu_time),
            "episodes_finished": len(returns),
            "return_mean": stat(np.mean),
            "return_std": stat(np.std),
            "return_min": stat(np.min),
            "return_max": stat(np.max),
            "episode_length_mean": float(np.mean(self._lengths)) if found else float("nan"),
            **{f"update/{k}": float(v) for k, v in metrics.values.items()},
        }
        self._pending = row
        if metrics.iteration % self.every == 0:
            self.finish()

    def finish(self) -> None:
        """Write the row of the latest update if it is still due, and flush the files (the end of a
        ``learn()`` call)."""
        if self._pending is not None:
            row, self._pending = self._pending, None
            self._returns, self._lengths = [], []
            self.write(row, step=int(row["steps"]))
        if self._tensorboard is not None:
            self._tensorboard.flush()

    # -- rows -----------------------------------------------------------------------------------

    def write(self, row: Mapping[str, Any], *, step: int) -> None:
        """Append ``row`` (column -> number) to the CSV and each scalar to TensorBoard at ``step``
        (the x axis: environment steps for the rows of ``learn``). New keys widen the CSV's header
        (the module's docstring says how); non-finite values are written to the CSV as ``nan``/``inf``
        and left out of TensorBoard."""
        if "csv" in self.formats:
            self._write_csv(row)
        if "tensorboard" in self.formats:
            if self._tensorboard is None:
                self._open_tensorboard(purge_step=None)
            for key, value in row.items():
                if key == "steps" or value is None:
                    continue
                value = float(value)
                if math.isfinite(value):
                    self._tensorboard.add_scalar(_TAGS.get(key, key), value, global_step=step)

    def _write_csv(self, row: Mapping[str, Any]) -> None:
        if self._csv is None:  # (re)opening: the header on disk is the truth
            if self.csv_path.exists():
                self._read_rows()
            else:
                write_csv(self.csv_path, [], self.columns)
        new = [k for k in row if k not in self.columns]
        if new:  # widen the header: rewrite the file once, earlier rows with empty cells
            self._close_csv()
            rows = self._read_rows()
            self.columns.extend(new)
            write_csv(self.csv_path, rows, self.columns)
        if self._csv is None:
            self._csv = open(self.csv_path, "a", newline="")  # kept open across rows
        self._csv.write(csv_text([dict(row)], self.columns, header=False))
        self._csv.flush()

    def _read_rows(self) -> list[dict[str, str]]:
        """The rows of an existing ``progress.csv`` (its header becomes :attr:`columns`)."""
        if not self.csv_path.exists():
            return []
        with open(self.csv_path, newline="") as fh:
            reader = csv.DictReader(fh)
            header = list(reader.fieldnames or [])
            rows = list(reader)
        missing = [c for c in FIXED_COLUMNS if c not in header]
        if missing:
            raise ValueError(
                f"Logger.folder: {self.csv_path} is not a learner log (its header lacks {missing}); "
                "choose another folder"
            )
        self.columns = header
        return [{k: v for k, v in r.items() if v not in (None, "")} for r in rows]

    # -- files ----------------------------------------------------------------------------------

    def _open_tensorboard(self, *, purge_step: int | None) -> None:
        from torch.utils.tensorboard import SummaryWriter

        if self._tensorboard is not None:
            self._tensorboard.close()
        self._tensorboard = SummaryWriter(log_dir=str(self.folder), purge_step=purge_step)

    def _close_csv(self) -> None:
        if self._csv is not None:
            self._csv.close()
            self._csv = None

    def close(self) -> None:
        """Write a pending row and close the files (a later row opens them again)."""
        self.finish()
        self._close_csv()
        if self._tensorboard is not None:
            self._tensorboard.close()
            self._tensorboard = None

    def __enter__(self) -> Logger:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Logger({str(self.folder)!r}, formats={self.formats}, every={self.every})"


def _checked_formats(formats: Sequence[str] | None) -> tuple[str, ...]:
    if formats is None:
        return ("csv", "tensorboard") if tensorboard_available() else ("csv",)
    if isinstance(formats, str) or not isinstance(formats, Sequence) or not formats:
        raise ValueError(f"Logger.formats: expected a non-empty sequence among {FORMATS}, got {formats!r}")
    unknown = [f for f in formats if f not in FORMATS]
    if unknown:
        raise ValueError(f"Logger.formats: unknown format(s) {unknown}; expected some of {FORMATS}")
    if "tensorboard" in formats and not tensorboard_available():
        raise ImportError(
            "Logger.formats: 'tensorboard' needs the tensorboard package (pip install 'mbpg[tensorboard]'), "
            "which is not installed"
        )
    return tuple(dict.fromkeys(formats))


def _writable_folder(folder: Any) -> Path:
    """``folder`` as a Path, created if missing; ``ValueError`` naming ``folder`` unless files can be
    written into it."""
    if not isinstance(folder, (str, os.PathLike)):
        raise TypeError(f"Logger.folder: expected a path, got {type(folder).__name__}")
    path = Path(folder)
    probe = path / f".mbpg-logger-probe-{secrets.token_hex(4)}"
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as exc:
        raise ValueError(f"Logger.folder: cannot write into {str(path)!r} ({exc.strerror or exc})") from exc
    return path


def _as_number(text: Any) -> float:
    try:
        return float(text)
    except (TypeError, ValueError):
        return math.inf
