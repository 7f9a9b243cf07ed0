"""Robust depth under an image point: median of the valid pixels in a growing square window.

Depth images (see ``frames.md``): ``uint16`` in millimetres with 0 = no measurement (ROS REP 118
16UC1), or floating point, where the caller states the unit with ``scale_mm`` (mm per stored
unit): REP 118 32FC1 holds metres -> ``scale_mm=1000``; the DOFBOT vendor code holds millimetres in
a float image -> ``scale_mm=1.0``. In float images 0, NaN and +-inf all mean "no measurement".
Coordinates use the pixel-centre convention: the centre of the top-left pixel is (0, 0), u right,
v down, so (u, v) lies in pixel (column, row) = (floor(u + 0.5), floor(v + 0.5)).
Pure: numpy in, a dataclass out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

_DTYPES = (np.dtype(np.uint16), np.dtype(np.float32), np.dtype(np.float64))


@dataclass(frozen=True)
class DepthReading:
    """Result of :func:`depth_at`.

    ``mm``: median depth in mm, or None when there is no valid depth (never 0); ``valid``: whether
    ``mm`` holds a value; ``radius``: half-width in px of the last window looked at (the window is
    (2 radius + 1) px square, clipped to the image); ``n_valid``: valid pixels in that window.
    """

    mm: float | None
    valid: bool
    radius: int
    n_valid: int


def _pixel_index(coord: float, size: int, name: str) -> int:
    if not math.isfinite(coord):
        raise ValueError(f"{name} must be finite, got {coord!r}")
    index = math.floor(coord + 0.5)
    if not 0 <= index < size:
        raise ValueError(f"{name}={coord} px is outside the image ({name} must lie in "
                         f"[-0.5, {size - 0.5}) for a size of {size} px)")
    return index


def depth_at(depth: np.ndarray, u: float, v: float, *, min_valid: int = 5, start_radius: int = 1,
             max_radius: int = 15, scale_mm: float = 1.0, min_mm: float = 50.0,
             max_mm: float = 10000.0) -> DepthReading:
    """Median depth (mm) around the pixel-centre image point (u, v) in px.

    The window starts at ``start_radius`` px half-width and grows by 1 px up to ``max_radius``
    until it holds at least ``min_valid`` valid pixels: finite, non-zero and, after multiplying by
    ``scale_mm``, within [``min_mm``, ``max_mm``] mm (defaults: a typical depth camera's range;
    narrow them to yours). Fewer than ``min_valid`` at ``max_radius`` gives an invalid reading
    (``mm=None``). Raises ValueError for a non-2-D image, another dtype than uint16/float32/
    float64, non-finite or out-of-image (u, v), or inconsistent parameters.
    """
    depth = np.asarray(depth)
    if depth.ndim != 2:
        raise ValueError(f"depth image must be 2-D (rows, columns), got shape {depth.shape}")
    if depth.dtype not in _DTYPES:
        raise ValueError(f"depth image dtype must be uint16 (mm) or float32/float64 (unit from "
                         f"scale_mm), got {depth.dtype}")
    rows, cols = depth.shape
    col = _pixel_index(float(u), cols, "u")
    row = _pixel_index(float(v), rows, "v")
    if min_valid < 1:
        raise ValueError(f"min_valid must be >= 1, got {min_valid}")
    if not 0 <= start_radius <= max_radius:
        raise ValueError(f"need 0 <= start_radius <= max_radius, got {start_radius}, {max_radius}")
    if not (math.isfinite(scale_mm) and scale_mm > 0):
        raise ValueError(f"scale_mm must be finite and > 0, got {scale_mm!r}")
    if not (math.isfinite(min_mm) and math.isfinite(max_mm) and 0 < min_mm <= max_mm):
        raise ValueError(f"need 0 < min_mm <= max_mm (finite), got {min_mm!r}, {max_mm!r}")

    n_valid = 0
    for radius in range(start_radius, max_radius + 1):
        window = depth[max(row - radius, 0):row + radius + 1, max(col - radius, 0):col + radius + 1]
        mm = window.astype(np.float64) * scale_mm
        good = mm[np.isfinite(mm) & (mm != 0) & (mm >= min_mm) & (mm <= max_mm)]
        n_valid = int(good.size)
        if n_valid >= min_valid:
            return DepthReading(mm=float(np.median(good)), valid=True, radius=radius,
                                n_valid=n_valid)
    return DepthReading(mm=None, valid=False, radius=max_radius, n_valid=n_valid)
