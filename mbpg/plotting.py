"""Plots of comparisons: the mean over seeds of each entry's evaluation return, with a band."""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from mbpg.checkpoint import atomic_write

if TYPE_CHECKING:  # pragma: no cover
    from mbpg.experiment import Comparison
    from mbpg.results import Curve


def mean_and_band(curves: Sequence[Curve], grid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Curves interpolated on ``grid`` (steps): mean, min and max over seeds, each ``[len(grid)]``.

    Each seed's curve is defined only up to its last evaluation; beyond it the grid is NaN.
    """
    ys = np.array([np.interp(grid, c.steps, c.return_mean, left=np.nan, right=np.nan) for c in curves])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN columns past every seed's end
        return np.nanmean(ys, axis=0), np.nanmin(ys, axis=0), np.nanmax(ys, axis=0)


def plot_comparison(
    comparison: Comparison,
    path: str | Path,
    *,
    title: str | None = None,
    xscale: str = "linear",
    hlines: dict[str, float] | None = None,
) -> Path:
    """Write a PNG: evaluation return against environment steps, mean over seeds, min-max band.

    ``xscale`` is matplotlib's (``"symlog"`` puts curves of 10^3 and 10^5 steps on one axis and
    keeps step 0); ``hlines`` draws labelled horizontal lines (a return threshold, an expert).
    """
    if xscale not in ("linear", "log", "symlog"):
        raise ValueError(f"xscale: expected 'linear', 'log' or 'symlog', got {xscale!r}")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2), dpi=120)
    # Entries that sit on one another (a clone at its expert's return) stay visible: each later
    # entry is drawn thinner and in another dash pattern on top of the earlier ones, with its own
    # marker at positions staggered against the other entries' markers.
    n = max(len(comparison.curves) - 1, 1)
    markers = ("o", "s", "^", "D", "v", "P", "X", "*")
    stride = 4 * len(markers)
    for i, (entry, by_seed) in enumerate(comparison.curves.items()):
        curves = list(by_seed.values())
        if not curves:
            continue
        last = max(int(c.steps[-1]) for c in curves)
        grid = np.unique(np.concatenate([c.steps for c in curves] + [np.linspace(0, last, 100)]))
        mean, lo, hi = mean_and_band(curves, grid)
        style = ("-", "--", "-.", ":")[i % 4]
        width = 3.5 - 2.0 * i / n
        (line,) = ax.plot(
            grid,
            mean,
            style,
            linewidth=width,
            marker=markers[i % len(markers)],
            markersize=5,
            markevery=(4 * (i % len(markers)), stride),
            label=f"{entry} ({len(curves)} seeds)",
        )
        ax.fill_between(grid, lo, hi, color=line.get_color(), alpha=0.2, linewidth=0)
    for label, y in (hlines or {}).items():
        ax.axhline(y, color="0.4", linestyle="--", linewidth=1, label=label)
    if xscale == "symlog":
        ax.set_xscale("symlog", linthresh=100)
        ax.set_xlim(left=0)
    else:
        ax.set_xscale(xscale)
    ax.set_xlabel("environment steps")
    ax.set_ylabel("evaluation return")
    ax.set_title(title or comparison.env_id)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    try:
        return atomic_write(path, lambda fh: fig.savefig(fh, format="png"))
    finally:
        plt.close(fig)
