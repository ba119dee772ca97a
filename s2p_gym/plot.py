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
    font, title_font = _font(13), _font(16)

    # Data ranges over points, bands and reference levels.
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
    y_ticks = nice_ticks(min(ys, default=0.0), max(ys, default=1.0))
    x_low, x_high, y_low, y_high = x_ticks[0], x_ticks[-1], y_ticks[0], y_ticks[-1]
    x_step = x_ticks[1] - x_ticks[0]
    y_step = y_ticks[1] - y_ticks[0]

    y_labels = [_format_tick(v, y_step) for v in y_ticks]
    label_width = max(_text_size(draw, text, font)[0] for text in y_labels)
    left = 20 + (18 if ylabel else 0) + label_width + 8
    right, top = width - 20, 20 + (24 if title else 6)
    bottom = height - 30 - (20 if xlabel else 0)
    if right - left < 50 or bottom - top < 50:
        raise ValueError(f"A plot of size {size} leaves no room for the axes.")

    def px(x: float) -> float:
        return left + (x - x_low) / (x_high - x_low) * (right - left)

    def py(y: float) -> float:
        return bottom - (y - y_low) / (y_high - y_low) * (bottom - top)

    grid, axis, ink = (230, 230, 230), (60, 60, 60), (20, 20, 20)
    for value, text in zip(y_ticks, y_labels, strict=True):
        y = py(value)
        draw.line([(left, y), (right, y)], fill=grid)
        draw.line([(left - 4, y), (left, y)], fill=axis)
        text_width, text_height = _text_size(draw, text, font)
        draw.text((left - 8 - text_width, y - text_height / 2 - 2), text, fill=ink, font=font)
    for value in x_ticks:
        x = px(value)
        draw.line([(x, top), (x, bottom)], fill=grid)
        draw.line([(x, bottom), (x, bottom + 4)], fill=axis)
        text = _format_tick(value, x_step)
        text_width, _ = _text_size(draw, text, font)
        draw.text((x - text_width / 2, bottom + 7), text, fill=ink, font=font)
    draw.rectangle([left, top, right, bottom], outline=axis)

    # Bands first (translucent, on their own layer), then lines on top of every band.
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
        upper = [(px(x), py(y + s)) for x, y, s in points]
        lower = [(px(x), py(y - s)) for x, y, s in reversed(points)]
        layer = Image.new("RGBA", size, (0, 0, 0, 0))
        ImageDraw.Draw(layer).polygon(upper + lower, fill=(*PALETTE[index % 10], 50))
        image.alpha_composite(layer)
    draw = ImageDraw.Draw(image)
    for index, line in enumerate(series):
        colour = PALETTE[index % len(PALETTE)]
        points = [
            (px(float(x)), py(float(y)))
            for x, y in zip(line.x, line.y, strict=True)
            if _finite(x) and _finite(y)
        ]
        if len(points) > 1:
            draw.line(points, fill=colour, width=2, joint="curve")
        for x, y in points if len(points) <= MAX_MARKED_POINTS else ():
            draw.ellipse([x - 2.5, y - 2.5, x + 2.5, y + 2.5], fill=colour)
        if _finite(line.reference):
            level = py(float(line.reference))
            _dashed_line(draw, (left, level), (right, level), colour, width=1)

    # Legend, top-left inside the axes, on a white box so that it stays readable.
    labelled = [(i, line) for i, line in enumerate(series) if line.label]
    if labelled:
        row = max(_text_size(draw, line.label, font)[1] for _, line in labelled) + 6
        box_width = max(_text_size(draw, line.label, font)[0] for _, line in labelled) + 36
        x0, y0 = left + 8, top + 8
        draw.rectangle(
            [x0, y0, x0 + box_width, y0 + row * len(labelled) + 6],
            fill=(255, 255, 255),
            outline=(200, 200, 200),
        )
        for slot, (index, line) in enumerate(labelled):
            y = y0 + 6 + slot * row + row / 2 - 3
            colour = PALETTE[index % len(PALETTE)]
            draw.line([(x0 + 6, y), (x0 + 24, y)], fill=colour, width=3)
            draw.text((x0 + 30, y - row / 2 + 2), line.label, fill=ink, font=font)

    if title:
        text_width, _ = _text_size(draw, title, title_font)
        draw.text(((left + right - text_width) / 2, 8), title, fill=ink, font=title_font)
    if xlabel:
        text_width, _ = _text_size(draw, xlabel, font)
        draw.text(((left + right - text_width) / 2, height - 24), xlabel, fill=ink, font=font)
    if ylabel:
        text_width, text_height = _text_size(draw, ylabel, font)
        label = Image.new("RGBA", (text_width + 4, text_height + 6), (255, 255, 255, 0))
        ImageDraw.Draw(label).text((2, 0), ylabel, fill=ink, font=font)
        label = label.rotate(90, expand=True)
        image.alpha_composite(label, (8, int((top + bottom - label.height) / 2)))

    with atomic_path(path, overwrite=True) as temp:
        image.convert("RGB").save(temp, format="PNG")
    return Path(path)
