"""A small numpy rasteriser for the environments' ``render_mode="rgb_array"`` frames.

Frames are ``[H, W, 3]`` uint8 arrays (gymnasium's ``rgb_array`` convention), drawn in pixel
coordinates (row ``y`` down from the top, column ``x`` right from the left); every shape is clipped
to the frame, so a state far outside the picture draws what is visible and never raises. No
window system or pygame is needed.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

WHITE = (255, 255, 255)
BLACK = (0, 0, 0)
GREY = (160, 160, 160)
LIGHT_GREY = (220, 220, 220)
DARK_GREY = (80, 80, 80)
RED = (200, 40, 40)
GREEN = (40, 160, 60)
BLUE = (40, 80, 200)
GOLD = (230, 180, 30)
BROWN = (150, 100, 50)


def check_render_mode(render_mode: Any, metadata: dict[str, Any], *, where: str) -> str | None:
    """``render_mode`` if it is ``None`` or one of ``metadata["render_modes"]``, else a ValueError."""
    modes = list(metadata["render_modes"])
    if render_mode is not None and render_mode not in modes:
        raise ValueError(f"render_mode: expected None or one of {modes} for {where}, got {render_mode!r}")
    return render_mode


def warn_no_render_mode(where: str) -> None:
    """gymnasium's warning for ``render()`` on an environment built without a ``render_mode``."""
    gym.logger.warn(
        f"{where}.render() was called without a render_mode; build the environment with "
        f'render_mode="rgb_array" (e.g. gymnasium.make(id, render_mode="rgb_array")) to get frames.'
    )


def blank(height: int, width: int, color: tuple[int, int, int] = WHITE) -> np.ndarray:
    """A ``[height, width, 3]`` uint8 frame filled with ``color``."""
    frame = np.empty((height, width, 3), dtype=np.uint8)
    frame[:] = color
    return frame


def fill_rect(frame: np.ndarray, top: float, left: float, bottom: float, right: float, color: Any) -> None:
    """Fill the pixels with ``top <= y < bottom`` and ``left <= x < right`` (clipped to the frame)."""
    height, width = frame.shape[:2]
    y0, y1 = (int(np.clip(round(v), 0, height)) for v in (min(top, bottom), max(top, bottom)))
    x0, x1 = (int(np.clip(round(v), 0, width)) for v in (min(left, right), max(left, right)))
    frame[y0:y1, x0:x1] = color


def fill_disc(frame: np.ndarray, y: float, x: float, radius: float, color: Any) -> None:
    """Fill the pixels whose centres lie within ``radius`` of ``(y, x)``."""
    draw_segment(frame, y, x, y, x, 2.0 * radius, color)


def draw_segment(
    frame: np.ndarray, y0: float, x0: float, y1: float, x1: float, thickness: float, color: Any
) -> None:
    """Fill the pixels whose centres lie within ``thickness / 2`` of the segment ``(y0, x0)-(y1, x1)``."""
    height, width = frame.shape[:2]
    half = thickness / 2.0
    if not np.all(np.isfinite([y0, x0, y1, x1])):
        return
    top, bottom = max(int(np.floor(min(y0, y1) - half)), 0), min(int(np.ceil(max(y0, y1) + half)) + 1, height)
    left, right = max(int(np.floor(min(x0, x1) - half)), 0), min(int(np.ceil(max(x0, x1) + half)) + 1, width)
    if top >= bottom or left >= right:
        return
    ys, xs = np.mgrid[top:bottom, left:right] + 0.5
    dy, dx = y1 - y0, x1 - x0
    length2 = dy * dy + dx * dx
    t = np.zeros_like(ys) if length2 == 0.0 else np.clip(((ys - y0) * dy + (xs - x0) * dx) / length2, 0, 1)
    inside = (ys - y0 - t * dy) ** 2 + (xs - x0 - t * dx) ** 2 <= half * half
    frame[top:bottom, left:right][inside] = color


def value_bars(
    values: np.ndarray, scales: np.ndarray, *, height: int = 200, bar_width: int = 40, color: Any = BLUE
) -> np.ndarray:
    """One vertical bar per entry of ``values [n]`` from a middle zero line, ``values / scales``
    clipped to ``[-1, 1]`` of the half height; a clipped bar is drawn in red."""
    values, scales = np.asarray(values, dtype=np.float64), np.asarray(scales, dtype=np.float64)
    gap = bar_width // 2
    frame = blank(height, gap + len(values) * (bar_width + gap))
    middle, reach = height / 2.0, height / 2.0 - 4.0
    for i, (value, scale) in enumerate(zip(values, scales, strict=True)):
        left = gap + i * (bar_width + gap)
        fill_rect(frame, 2, left, height - 2, left + bar_width, LIGHT_GREY)
        ratio = value / scale if np.isfinite(value) else np.sign(value) if not np.isnan(value) else 0.0
        clipped = abs(ratio) > 1.0
        ratio = float(np.clip(ratio, -1.0, 1.0))
        fill_rect(frame, middle, left, middle - ratio * reach, left + bar_width, RED if clipped else color)
    fill_rect(frame, middle - 1, 0, middle + 1, frame.shape[1], BLACK)
    return frame
