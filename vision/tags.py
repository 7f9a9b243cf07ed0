"""Tag geometry: where a flat tag's corners lie, from its centre, yaw and size.

Shared by the scene renderer (``vision.render``) and the table calibration (``calib.table``),
so that a tag is rendered exactly where calibration expects it.

Tag frame: a tag lying face up on a horizontal plane has its +x axis at ``yaw_deg`` from the
frame's +x axis (counter-clockwise seen from above, z up) and its +y axis (bottom → top of the
printed tag) 90° further. Corners are in the AprilTag order: bottom-left, bottom-right,
top-right, top-left of the upright tag. ``size_mm`` is the edge of the black square (8 of the
10 cells of a tag36h11 tag); give the whole bitmap's edge to get its outline instead.
"""

from __future__ import annotations

import math

import numpy as np


def tag_corners(x_mm: float, y_mm: float, yaw_deg: float, size_mm: float,
                z_mm: float = 0.0) -> np.ndarray:
    """Corners (4 x 3, mm, in the frame the centre is given in) of a square of edge ``size_mm``
    centred at (``x_mm``, ``y_mm``, ``z_mm``) with yaw ``yaw_deg`` (degrees about +z), in the
    AprilTag order (bottom-left, bottom-right, top-right, top-left)."""
    c, s = math.cos(math.radians(yaw_deg)), math.sin(math.radians(yaw_deg))
    ex, ey = np.array([c, s, 0.0]), np.array([-s, c, 0.0])
    h = size_mm / 2
    ctr = np.array([x_mm, y_mm, z_mm], dtype=float)
    return np.array([ctr - h * ex - h * ey, ctr + h * ex - h * ey,
                     ctr + h * ex + h * ey, ctr - h * ex + h * ey])
