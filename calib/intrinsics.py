"""Camera intrinsics from chessboard images (OpenCV ``calibrateCamera``).

Units and frames (``shared/reference/frames.md``): pixels in OpenCV's pixel-centre convention
(the centre of the top-left pixel is (0, 0); OpenCV's corner finder and camera matrix already use
it, so nothing is shifted), board squares in mm, distortion in OpenCV's order k1 k2 p1 p2 k3.
``board`` is the number of *inner* corners (columns x rows), as ``findChessboardCorners`` takes it:
a board of 10 x 7 squares is ``(9, 6)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from calib.files import CameraModel

#: Corner finder flags (the ones ROS camera_calibration uses).
FIND_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_FAST_CHECK
_SUBPIX = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 60, 1e-4)

ImageInput = np.ndarray | tuple[str, np.ndarray]


@dataclass
class CalibrationResult:
    """What ``calibrate_camera`` found.

    ``model``: the intrinsics (``rms_px`` set); ``rms_px``: RMS reprojection error over all
    corners of the used images (px); ``per_image``: ``(name, found, error_px)`` for every input in
    order, ``error_px`` the image's RMS reprojection error or None where no board was found;
    ``rejected``: names of the images without a board.
    """

    model: CameraModel
    rms_px: float
    per_image: list[tuple[str, bool, float | None]] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)


def board_points(board: tuple[int, int], square_mm: float) -> np.ndarray:
    """Object points (N x 3, board frame mm, z = 0) in ``findChessboardCorners`` order: rows of
    ``board[0]`` corners along +x, rows stepping along +y, the first corner at the origin."""
    nx, ny = board
    a, b = np.meshgrid(np.arange(nx), np.arange(ny))
    return np.stack([a.ravel(), b.ravel(), np.zeros(a.size)], axis=1).astype(np.float32) * square_mm


def find_corners(gray: np.ndarray, board: tuple[int, int]) -> np.ndarray | None:
    """Inner chessboard corners (N x 2 px, pixel-centre, OpenCV order) refined to subpixel, or
    None when the whole pattern is not found."""
    ok, corners = cv2.findChessboardCorners(gray, board, flags=FIND_FLAGS)
    if not ok or corners is None:
        return None
    grid = corners.reshape(board[1], board[0], 2)
    spacing = min(np.linalg.norm(np.diff(grid, axis=0), axis=2).min(),
                  np.linalg.norm(np.diff(grid, axis=1), axis=2).min())
    # half-window: under half the smallest corner spacing, so no window holds a second corner
    half = int(max(2, min(11, math.floor(0.45 * spacing))))
    corners = cv2.cornerSubPix(gray, corners, (half, half), (-1, -1), _SUBPIX)
    return corners.reshape(-1, 2)


def _as_gray(name: str, image: np.ndarray) -> np.ndarray:
    img = np.asarray(image)
    if img.ndim == 3 and img.shape[2] == 1:
        img = img[:, :, 0]
    if img.ndim == 3 and img.shape[2] in (3, 4):
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.ndim != 2 or img.size == 0:
        raise ValueError(f"{name}: not a grey or BGR image (shape {img.shape})")
    if img.dtype != np.uint8:
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        else:
            raise ValueError(f"{name}: images must be 8- or 16-bit, not {img.dtype}")
    return img


def calibrate_camera(images: Sequence[ImageInput], board: tuple[int, int], square_mm: float, *,
                     progress: Callable[[int, int, str], None] | None = None,
                     min_images: int = 3, max_rms_px: float = 2.0, fix_k3: bool = True,
                     name: str = "camera") -> CalibrationResult:
    """Calibrate a camera from chessboard views.

    ``images``: arrays (grey or BGR, all one size) or ``(name, array)`` pairs; unnamed images are
    called ``image 1``, ``image 2``... ``board``: inner corners (columns, rows); ``square_mm``:
    square edge (mm; it scales only the board poses, not the intrinsics). ``progress(done,
    total, name)`` is called after each image's corner search. ``fix_k3`` keeps k3 = 0 (as ROS
    camera_calibration does by default; free it only for wide lenses with boards in the image
    corners). Raises ``ValueError`` when images differ in size, when fewer than ``min_images``
    show the whole board (naming the rejected ones), or when the RMS error exceeds ``max_rms_px``.
    """
    nx, ny = (int(v) for v in board)
    if nx < 2 or ny < 2:
        raise ValueError(f"board must have at least 2 x 2 inner corners, not {nx}x{ny}")
    if not square_mm > 0:
        raise ValueError(f"square size must be positive, not {square_mm} mm")
    if min_images < 1:
        raise ValueError("min_images must be at least 1")
    named: list[tuple[str, np.ndarray]] = []
    for i, item in enumerate(images):
        if isinstance(item, (tuple, list)) and len(item) == 2 and isinstance(item[0], str):
            label, img = item
        else:
            label, img = f"image {i + 1}", item
        named.append((label, _as_gray(label, img)))
    if not named:
        raise ValueError("no images given")
    size = named[0][1].shape
    for label, img in named[1:]:
        if img.shape != size:
            raise ValueError(f"images differ in size: {label} is {img.shape[1]}x{img.shape[0]}, "
                             f"{named[0][0]} is {size[1]}x{size[0]}")

    found: list[tuple[int, np.ndarray]] = []
    rejected: list[str] = []
    for i, (label, img) in enumerate(named):
        corners = find_corners(img, (nx, ny))
        if corners is None:
            rejected.append(label)
        else:
            found.append((i, corners))
        if progress is not None:
            progress(i + 1, len(named), label)
    if len(found) < min_images:
        what = f"; not found in: {', '.join(rejected)}" if rejected else ""
        raise ValueError(f"the {nx}x{ny} chessboard was found in {len(found)} of {len(named)} "
                         f"images, at least {min_images} needed{what}")

    obj = board_points((nx, ny), square_mm)
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(
        [obj] * len(found), [c.reshape(-1, 1, 2).astype(np.float32) for _, c in found],
        (size[1], size[0]), None, None, flags=flags, criteria=crit)
    dist = np.asarray(dist, float).ravel()[:5]
    if not (math.isfinite(rms) and np.all(np.isfinite(k)) and np.all(np.isfinite(dist))):
        raise ValueError("calibration diverged (non-finite result); use more, varied views")
    if rms > max_rms_px:
        raise ValueError(f"calibration RMS error {rms:.2f} px exceeds {max_rms_px} px: wrong "
                         "--board size, a mis-detected board or a blurred image; check the "
                         "per-image errors")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError("calibration gave a non-positive focal length; use more, varied views")

    errors: dict[int, float] = {}
    for (i, corners), rv, tv in zip(found, rvecs, tvecs):
        proj, _ = cv2.projectPoints(obj, rv, tv, k, dist)
        errors[i] = float(np.sqrt(np.mean(np.sum((proj.reshape(-1, 2) - corners) ** 2, axis=1))))
    per_image = [(label, i in errors, errors.get(i)) for i, (label, _) in enumerate(named)]
    model = CameraModel(np.asarray(k, float), dist, int(size[1]), int(size[0]), name,
                        float(rms), extra={"board": [nx, ny], "square_mm": float(square_mm),
                                           "views": len(found)})
    return CalibrationResult(model, float(rms), per_image, rejected)
