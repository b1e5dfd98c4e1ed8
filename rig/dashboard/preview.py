"""The camera preview in a terminal: a JPEG decoded with OpenCV, drawn with half blocks.

Each character cell shows two pixels stacked vertically: '▀' with the upper pixel as foreground colour
and the lower one as background. Any truecolor terminal shows it; others get the nearest colours.
"""

from __future__ import annotations

import cv2
import numpy as np
from rich.style import Style
from rich.text import Text

UPPER_HALF = "▀"


def decode_jpeg(jpeg: bytes) -> np.ndarray | None:
    """An RGB image, or None when the bytes are not a decodable image."""
    if not jpeg:
        return None
    bgr = cv2.imdecode(np.frombuffer(jpeg, dtype=np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        return None
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def fit_size(image_shape: tuple[int, ...], columns: int, rows: int) -> tuple[int, int]:
    """(columns, pixel rows) keeping the aspect ratio; a character cell is about twice as tall as wide."""
    height, width = image_shape[:2]
    columns, rows = max(1, columns), max(1, rows)
    scale = min(columns / width, (2 * rows) / height)
    out_w = max(1, int(width * scale))
    out_h = max(2, int(height * scale) // 2 * 2)  # an even number of pixel rows: two per line
    return out_w, min(out_h, 2 * rows)


def half_blocks(rgb: np.ndarray, columns: int, rows: int) -> Text:
    """`rgb` downscaled to fit `columns` x `rows` characters."""
    out_w, out_h = fit_size(rgb.shape, columns, rows)
    small = cv2.resize(rgb, (out_w, out_h), interpolation=cv2.INTER_AREA)
    text = Text(no_wrap=True, overflow="crop")
    for y in range(0, out_h, 2):
        for x in range(out_w):
            top, bottom = small[y, x], small[y + 1, x]
            text.append(UPPER_HALF, Style(color=_hex(top), bgcolor=_hex(bottom)))
        if y + 2 < out_h:
            text.append("\n")
    return text


def _hex(pixel: np.ndarray) -> str:
    r, g, b = (int(v) for v in pixel[:3])
    return f"#{r:02x}{g:02x}{b:02x}"
