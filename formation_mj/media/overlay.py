"""Text on video frames: the run's name, time and conditions, a legend.

`draw_text` writes lines into an RGB frame with Pillow (a requirement of matplotlib) on a
translucent box, so the text reads on any floor; only the box's pixels go through Pillow.
(MuJoCo's own ``mjr_overlay`` would need the ``mujoco.Renderer``'s private GL context and
its own render/read-back sequence.)
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np


@functools.lru_cache(maxsize=8)
def _font(size: int, bold: bool):
    """DejaVu Sans (shipped with matplotlib) at ``size`` px; Pillow's own font otherwise."""
    import matplotlib
    from PIL import ImageFont

    name = "DejaVuSans-Bold.ttf" if bold else "DejaVuSans.ttf"
    try:
        return ImageFont.truetype(str(Path(matplotlib.get_data_path()) / "fonts" / "ttf" / name), size)
    except OSError:
        return ImageFont.load_default(size)


def draw_text(frame: np.ndarray, lines: Sequence[str], origin: tuple[int, int] = (10, 8), *,
              size: int = 18, color: tuple = (255, 255, 255), bold_first: bool = True,
              background: tuple = (0, 0, 0, 150), padding: int = 6,
              colors: Sequence[tuple] | None = None) -> np.ndarray:
    """Write ``lines`` (top to bottom, the first in bold when ``bold_first``; each in
    ``color``, or in its own of ``colors``) into the RGB
    ``frame`` ([H, W, 3] uint8, changed in place and returned) at pixel ``origin`` (x, y of
    the top-left corner), on a translucent ``background`` box (RGBA; alpha 0 for none) so
    that the text reads on any floor. Only the box's pixels go through Pillow (about a
    millisecond for a few lines)."""
    from PIL import Image, ImageDraw

    lines = [str(line) for line in lines]
    if not lines:
        return frame
    fonts = [_font(size, bold_first and i == 0) for i in range(len(lines))]
    step = int(round(size * 1.3))
    width = max(int(math.ceil(f.getlength(line))) for f, line in zip(fonts, lines))
    x0, y0 = int(origin[0]), int(origin[1])
    x1 = min(frame.shape[1], x0 + width + 2 * padding)
    y1 = min(frame.shape[0], y0 + step * len(lines) + 2 * padding)
    if x1 <= x0 or y1 <= y0:
        return frame
    region = frame[y0:y1, x0:x1]
    alpha = background[3] / 255.0 if len(background) == 4 else 1.0
    if alpha > 0:
        region[:] = (region * (1.0 - alpha) + np.asarray(background[:3]) * alpha).astype(np.uint8)
    image = Image.fromarray(np.ascontiguousarray(region))
    draw = ImageDraw.Draw(image)
    for i, (line, font) in enumerate(zip(lines, fonts)):
        fill = tuple(colors[i]) if colors is not None and i < len(colors) else tuple(color)
        draw.text((padding, padding + i * step), line, fill=fill, font=font)
    region[:] = np.asarray(image)
    return frame


# what the videos draw beside the robots, in Markers' and Polyline's default colours
LEGEND = "red discs: each robot's target place; blue line: the reference path"


def conditions_caption(conditions, payload: bool = False) -> str:
    """A video's line for the physical conditions `formation_mj.physics.conditions.Conditions`,
    e.g. "μ = 0.05, battery 100 %" (", box 3 kg" with ``payload``)."""
    text = f"μ = {conditions.floor_friction:g}, battery {100 * conditions.voltage_scale:.0f} %"
    return text + (f", box {conditions.payload_mass:g} kg" if payload else "")
