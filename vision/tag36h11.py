"""Bitmaps of the official tag36h11 AprilTags, for rendering test targets and printouts.

The bitmaps come from OpenCV's ``cv2.aruco.DICT_APRILTAG_36h11``, whose markers are the official
AprilTags rotated by 180°; :func:`tag_bitmap` rotates them back, so that the result matches the
official ``tag36_11_<id>.png`` images and dt-apriltags reports ``corners[0]`` at the bottom-left of
the upright rendering (AprilTag corner order: bottom-left, bottom-right, top-right, top-left).

Layout of the 10 x 10 cells: an outer white ring (1 cell), the black ring (1 cell), the 6 x 6 data
cells. The tag *size* in the project (frames.md) is the edge of the black square: 8 of the 10 cells.
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np

#: Number of tags in the family (ids 0 .. FAMILY_SIZE - 1).
FAMILY_SIZE = 587
#: Cells across the whole bitmap, including the white outer ring.
TOTAL_CELLS = 10
#: Cells across the black square (the edge that defines the tag size).
BLACK_CELLS = 8


def tag_family_size() -> int:
    """Number of distinct tag36h11 ids (587: valid ids are 0 .. 586)."""
    return FAMILY_SIZE


@lru_cache(maxsize=1)
def _dictionary() -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)


def _check_id(tag_id: int) -> int:
    if isinstance(tag_id, bool) or not isinstance(tag_id, (int, np.integer)):
        raise ValueError(f"tag id must be an integer, got {tag_id!r}")
    if not 0 <= int(tag_id) < FAMILY_SIZE:
        raise ValueError(f"tag36h11 id must be in 0..{FAMILY_SIZE - 1}, got {tag_id}")
    return int(tag_id)


def tag_bitmap(tag_id: int) -> np.ndarray:
    """The official upright tag36h11 tag ``tag_id`` as a 10 x 10 uint8 array, 0 black, 1 white.

    Row 0 is the top of the upright tag. The array includes the white outer ring and the black
    ring. Raises ValueError for an id outside 0..586.
    """
    tag_id = _check_id(tag_id)
    # 8 x 8 cells (black ring + data), one pixel per cell, 0 or 255, aruco orientation.
    inner = cv2.aruco.generateImageMarker(_dictionary(), tag_id, BLACK_CELLS, borderBits=1)
    inner = np.rot90(inner, 2)  # aruco's bitmaps are the official tags rotated by 180°
    bitmap = np.ones((TOTAL_CELLS, TOTAL_CELLS), dtype=np.uint8)
    bitmap[1:-1, 1:-1] = (inner > 127).astype(np.uint8)
    return bitmap


def render_tag(tag_id: int, cell_px: int, border_cells: int = 1) -> np.ndarray:
    """Image (uint8, 0 black, 255 white) of the upright tag ``tag_id``, ``cell_px`` px per cell.

    ``border_cells`` is the width of the white margin *outside the black square*, in cells; the
    official tag has 1 (the default, giving exactly the 10 x 10 cell bitmap), larger values add
    white around it, 0 drops the white ring. The image is ``(8 + 2 * border_cells) * cell_px``
    pixels square and the black square spans pixels ``border_cells * cell_px`` to
    ``(border_cells + 8) * cell_px - 1``; in OpenCV's pixel-centre convention its outer corners lie
    at ``border_cells * cell_px - 0.5`` and ``(border_cells + 8) * cell_px - 0.5``.
    """
    if int(cell_px) < 1:
        raise ValueError(f"cell_px must be >= 1, got {cell_px}")
    if int(border_cells) < 0:
        raise ValueError(f"border_cells must be >= 0, got {border_cells}")
    cells = tag_bitmap(tag_id)[1:-1, 1:-1]
    cells = np.pad(cells, int(border_cells), constant_values=1)
    block = np.ones((int(cell_px), int(cell_px)), dtype=np.uint8)
    return np.kron(cells, block).astype(np.uint8) * np.uint8(255)


def black_square_corners(cell_px: int, border_cells: int = 1) -> np.ndarray:
    """Corners (4 x 2, float, OpenCV pixel-centre (x, y)) of the black square of :func:`render_tag`.

    In AprilTag order: bottom-left, bottom-right, top-right, top-left of the upright tag.
    """
    lo = border_cells * cell_px - 0.5
    hi = (border_cells + BLACK_CELLS) * cell_px - 0.5
    return np.array([[lo, hi], [hi, hi], [hi, lo], [lo, lo]], dtype=float)
