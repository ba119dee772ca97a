"""Line plots with Pillow alone (matplotlib is deliberately not a dependency).

Enough for learning curves: axes with round-number ticks, axis labels, a title, several
series with optional +-std bands and dashed reference levels, and a legend. Points that are
``None`` or not finite are skipped (a series may start later than the others).
"""

from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from s2p_gym.io import atomic_path

__all__ = ["PALETTE", "Series", "line_plot", "nice_ticks"]

# Tableau-10 colours: distinct for up to ten series and readable on white.
PALETTE = [
    (31, 119, 180),
    (255, 127, 14),
    (44, 160, 44),
    (214, 39, 40),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (127, 127, 127),
    (188, 189, 34),
    (23, 190, 207),
]

# A series of more points than this is drawn as a line alone: dots that close together merge
# into a thick band that hides the line's shape (e.g. a score at every step of an episode).
MAX_MARKED_POINTS = 60


@dataclass
class Series:
    """One line of a plot.

    Attributes:
        label: Legend text.
        x, y: The points (``None``/NaN values are skipped).
        std: Optional half-width of a shaded band around ``y``.
        reference: Optional level drawn as a dashed horizontal line in the series' colour
            (e.g. the paper's result for this series).
    """

    label: str
    x: Sequence[float]
    y: Sequence[float | None]
    std: Sequence[float | None] | None = None
    reference: float | None = None


def _finite(value) -> bool:
    return value is not None and math.isfinite(float(value))


def nice_ticks(low: float, high: float, count: int = 6) -> list[float]:
    """Round-number ticks (1, 2, 2.5 or 5 times a power of ten) covering ``[low, high]``."""
    if not (math.isfinite(low) and math.isfinite(high)):
        raise ValueError(f"Tick range must be finite, got [{low}, {high}].")
    if high <= low:
        low, high = low - 1.0, high + 1.0
    raw = (high - low) / max(1, count - 1)
    power = 10 ** math.floor(math.log10(raw))
    step = next(m * power for m in (1, 2, 2.5, 5, 10) if m * power >= raw)
    first = math.floor(low / step) * step
    ticks, value = [], first
    while value < high + step * 0.5:
        ticks.append(round(value, 10))
        value += step
    if ticks[-1] < high:
        ticks.append(round(value, 10))
    return ticks


def _format_tick(value: float, step: float) -> str:
    if abs(value) >= 10_000 and step >= 1000:
        return f"{value / 1000:g}k"
    decimals = max(0, -math.floor(math.log10(step))) if step > 0 else 0
    return f"{value:.{decimals + (1 if step * 10**decimals % 1 else 0)}f}"


def _font(size: int):
    from PIL import ImageFont

    try:  # Pillow >= 10.1 ships a scalable default font when FreeType is available.
        return ImageFont.load_default(size=size)
    except (TypeError, OSError, ImportError):
        return ImageFont.load_default()


def _text_size(draw, text: str, font) -> tuple[int, int]:
    left, top, right, bottom = draw.textbbox((0, 0), text, font=font)
    return right - left, bottom - top


def _dashed_line(draw, start, end, fill, width: int = 1, dash: int = 8) -> None:
    (x0, y0), (x1, y1) = start, end
    length = math.hypot(x1 - x0, y1 - y0)
    if length == 0:
        return
    for offset in range(0, int(length), 2 * dash):
        a, b = offset / length, min(offset + dash, length) / length
        draw.line(
            [(x0 + (x1 - x0) * a, y0 + (y1 - y0) * a), (x0 + (x1 - x0) * b, y0 + (y1 - y0) * b)],
            fill=fill,
            width=width,
        )


_GRID, _AXIS, _INK = (230, 230, 230), (60, 60, 60), (20, 20, 20)


@dataclass
class _Axes:
    """The plot area in pixels and the data range it shows."""

    left: float
    right: float
    top: float
    bottom: float
    x_ticks: list[float]
    y_ticks: list[float]

    def px(self, x: float) -> float:
        low, high = self.x_ticks[0], self.x_ticks[-1]
        return self.left + (x - low) / (high - low) * (self.right - self.left)

    def py(self, y: float) -> float:
        low, high = self.y_ticks[0], self.y_ticks[-1]
        return self.bottom - (y - low) / (high - low) * (self.bottom - self.top)


def _ticks(series: Sequence[Series]) -> tuple[list[float], list[float]]:
    """Round-number ticks over every point, band and reference level of ``series``."""
    xs, ys = [], []
    for line in series:
        stds = line.std if line.std is not None else [None] * len(line.y)
        for x, y, s in zip(line.x, line.y, stds, strict=True):
            if _finite(x) and _finite(y):
                xs.append(float(x))
                spread = float(s) if _finite(s) else 0.0
                ys += [float(y) - spread, float(y) + spread]
        if _finite(line.reference):
            ys.append(float(line.reference))
    x_ticks = nice_ticks(min(xs, default=0.0), max(xs, default=1.0))
    return x_ticks, nice_ticks(min(ys, default=0.0), max(ys, default=1.0))


def _draw_grid(draw, axes: _Axes, font) -> None:
    x_step = axes.x_ticks[1] - axes.x_ticks[0]
    y_step = axes.y_ticks[1] - axes.y_ticks[0]
    left, right, top, bottom = axes.left, axes.right, axes.top, axes.bottom
    for value in axes.y_ticks:
        y, text = axes.py(value), _format_tick(value, y_step)
        draw.line([(left, y), (right, y)], fill=_GRID)
        draw.line([(left - 4, y), (left, y)], fill=_AXIS)
        text_width, text_height = _text_size(draw, text, font)
        draw.text((left - 8 - text_width, y - text_height / 2 - 2), text, fill=_INK, font=font)
    for value in axes.x_ticks:
        x, text = axes.px(value), _format_tick(value, x_step)
        draw.line([(x, top), (x, bottom)], fill=_GRID)
        draw.line([(x, bottom), (x, bottom + 4)], fill=_AXIS)
        text_width, _ = _text_size(draw, text, font)
        draw.text((x - text_width / 2, bottom + 7), text, fill=_INK, font=font)
    draw.rectangle([left, top, right, bottom], outline=_AXIS)


def _draw_bands(image, series: Sequence[Series], axes: _Axes) -> None:
    """The +-std bands, each translucent on its own layer."""
    from PIL import Image, ImageDraw

    for index, line in enumerate(series):
        if line.std is None:
            continue
        points = [
            (float(x), float(y), float(s))
            for x, y, s in zip(line.x, line.y, line.std, strict=True)
            if _finite(x) and _finite(y) and _finite(s)
        ]
        if len(points) < 2:
            continue
        upper = [(axes.px(x), axes.py(y + s)) for x, y, s in points]
        lower = [(axes.px(x), axes.py(y - s)) for x, y, s in reversed(points)]
        layer = Image.new("RGBA", image.size, (0, 0, 0, 0))
        ImageDraw.Draw(layer).polygon(upper + lower, fill=(*PALETTE[index % 10], 50))
        image.alpha_composite(layer)


def _draw_lines(draw, series: Sequence[Series], axes: _Axes) -> None:
    """Lines (dots where they are sparse) and dashed reference levels."""
    for index, line in enumerate(series):
        colour = PALETTE[index % len(PALETTE)]
        points = [
            (axes.px(float(x)), axes.py(float(y)))
            for x, y in zip(line.x, line.y, strict=True)
            if _finite(x) and _finite(y)
        ]
        if len(points) > 1:
            draw.line(points, fill=colour, width=2, joint="curve")
        for x, y in points if len(points) <= MAX_MARKED_POINTS else ():
            draw.ellipse([x - 2.5, y - 2.5, x + 2.5, y + 2.5], fill=colour)
        if _finite(line.reference):
            level = axes.py(float(line.reference))
            _dashed_line(draw, (axes.left, level), (axes.right, level), colour, width=1)


def _draw_legend(draw, series: Sequence[Series], axes: _Axes, font) -> None:
    """Top-left inside the axes, on a white box so that it stays readable."""
    labelled = [(i, line) for i, line in enumerate(series) if line.label]
    if not labelled:
        return
    row = max(_text_size(draw, line.label, font)[1] for _, line in labelled) + 6
    box_width = max(_text_size(draw, line.label, font)[0] for _, line in labelled) + 36
    x0, y0 = axes.left + 8, axes.top + 8
    draw.rectangle(
        [x0, y0, x0 + box_width, y0 + row * len(labelled) + 6],
        fill=(255, 255, 255),
        outline=(200, 200, 200),
    )
    for slot, (index, line) in enumerate(labelled):
        y = y0 + 6 + slot * row + row / 2 - 3
        colour = PALETTE[index % len(PALETTE)]
        draw.line([(x0 + 6, y), (x0 + 24, y)], fill=colour, width=3)
        draw.text((x0 + 30, y - row / 2 + 2), line.label, fill=_INK, font=font)


def _draw_titles(image, draw, axes: _Axes, title: str, xlabel: str, ylabel: str) -> None:
    from PIL import Image, ImageDraw

    font, title_font = _font(13), _font(16)
    centre = (axes.left + axes.right) / 2
    if title:
        text_width, _ = _text_size(draw, title, title_font)
        draw.text((centre - text_width / 2, 8), title, fill=_INK, font=title_font)
    if xlabel:
        text_width, _ = _text_size(draw, xlabel, font)
        draw.text((centre - text_width / 2, image.height - 24), xlabel, fill=_INK, font=font)
    if ylabel:
        text_width, text_height = _text_size(draw, ylabel, font)
        label = Image.new("RGBA", (text_width + 4, text_height + 6), (255, 255, 255, 0))
        ImageDraw.Draw(label).text((2, 0), ylabel, fill=_INK, font=font)
        label = label.rotate(90, expand=True)
        image.alpha_composite(label, (8, int((axes.top + axes.bottom - label.height) / 2)))


def line_plot(
    path: str | os.PathLike,
    series: Sequence[Series],
    title: str = "",
    xlabel: str = "",
    ylabel: str = "",
    size: tuple[int, int] = (800, 500),
) -> Path:
    """Draws ``series`` into a PNG of ``size`` (width, height) at ``path``, atomically."""
    from PIL import Image, ImageDraw

    width, height = size
    image = Image.new("RGBA", size, (255, 255, 255, 255))
    draw = ImageDraw.Draw(image)
    font = _font(13)
    x_ticks, y_ticks = _ticks(series)
    y_step = y_ticks[1] - y_ticks[0]
    label_width = max(_text_size(draw, _format_tick(v, y_step), font)[0] for v in y_ticks)
    left = 20 + (18 if ylabel else 0) + label_width + 8
    right, top = width - 20, 20 + (24 if title else 6)
    bottom = height - 30 - (20 if xlabel else 0)
    if right - left < 50 or bottom - top < 50:
        raise ValueError(f"A plot of size {size} leaves no room for the axes.")
    axes = _Axes(left, right, top, bottom, x_ticks, y_ticks)
    _draw_grid(draw, axes, font)
    _draw_bands(image, series, axes)  # bands first, so that every line is drawn on top
    draw = ImageDraw.Draw(image)
    _draw_lines(draw, series, axes)
    _draw_legend(draw, series, axes, font)
    _draw_titles(image, draw, axes, title, xlabel, ylabel)
    with atomic_path(path, overwrite=True) as temp:
        image.convert("RGB").save(temp, format="PNG")
    return Path(path)
