"""Chessboard calibration targets rendered through a ``PinholeCamera`` with exact lens distortion,
and their ground-truth corners.

Pure: arrays in, an image and corner pixels out; no file I/O.

Board frame (mm): origin at the centre of the printed squares, +x along the ``cols`` direction
(a row of squares), +y along the ``rows`` direction, z = x × y; the squares lie in z = 0. Square
(0, 0) (the one at -x, -y) is black. A pose is ``board_R_w`` (the board's axes in world
coordinates, as columns) and ``board_t_w`` (the board origin in world mm), the same convention as
the camera's ``R_wc``/``t_wc`` in ``vision.render``. Images use OpenCV's pixel-centre convention.

Rendering: every (super-)sample's viewing ray comes from ``vision.render.camera_rays`` (the
pixel undistorted iteratively to 1e-10), so distortion is exact; it is intersected with the board
plane and takes the grey of the square, the white margin or the background there, anti-aliased
analytically (the covered fraction of the sample from its distance to the nearest edge), so edges
are unbiased even without supersampling; an optional symmetric blur and noise follow. The truth
is ``camera.project`` of the inner corners. Rendered corners found by ``cv2.cornerSubPix`` (with
a 1 px blur) agree with the truth to about 0.03 px RMS, 0.1 px at worst; that residual is the
corner finder's own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from vision.render import PinholeCamera, camera_rays

BLACK, WHITE, BACKGROUND = 20.0, 235.0, 110.0


def inner_corners_board(cols: int, rows: int, square_mm: float) -> np.ndarray:
    """Inner corners ((cols-1)*(rows-1) x 3, board frame mm): rows of ``cols-1`` corners along +x,
    the rows stepping along +y. Seen from the front (board +z pointing away from the camera) this
    is the order OpenCV's ``findChessboardCorners`` reports for a ``(cols-1, rows-1)`` pattern
    (see ``render_chessboard`` for the other cases)."""
    if cols < 2 or rows < 2 or square_mm <= 0:
        raise ValueError("a chessboard needs at least 2 x 2 squares and a positive square size")
    a, b = np.meshgrid(np.arange(1, cols), np.arange(1, rows))
    x = (a.ravel() - cols / 2) * square_mm
    y = (b.ravel() - rows / 2) * square_mm
    return np.stack([x, y, np.zeros_like(x)], axis=1)


def _opencv_order(grid: np.ndarray, front: bool) -> np.ndarray:
    """Reorder corners (``ny`` x ``nx`` x 2, ``inner_corners_board`` order) as OpenCV reports
    them; ``front``: the camera is on the board's -z side (board +z points away from it).

    What OpenCV does (checked by ``tests/test_intrinsics.py``): the first corner is next to an
    outer black corner square, rows run along the ``nx`` direction, and the grid keeps the image's
    handedness (rows left to right, then top to bottom on a board seen upright). With one odd and
    one even inner dimension the colours fix the order at every in-plane rotation; seen from the
    front that is ``inner_corners_board`` order, from behind its mirror. With both dimensions even
    the colours leave a 180° ambiguity, which OpenCV resolves by putting the first row above the
    last. With both odd, or a square pattern, OpenCV's choice among the symmetric orders is not
    defined and may differ from this one.
    """
    nx = grid.shape[1]
    if not front:  # mirror, keeping the start next to a black corner square
        grid = grid[::-1, :] if nx % 2 == 1 else grid[:, ::-1]
    if grid.shape[0] % 2 == 0 and nx % 2 == 0 and grid[-1, 0, 1] < grid[0, 0, 1]:
        grid = grid[::-1, ::-1]
    return grid.reshape(-1, 2)


def _coverage(dist_in: np.ndarray) -> np.ndarray:
    """Fraction of a one-sample box on the inside of a straight edge ``dist_in`` samples away."""
    return np.clip(0.5 + dist_in, 0.0, 1.0)


def _shade(x: np.ndarray, y: np.ndarray, hit: np.ndarray, half_w: float, half_h: float,
           square: float, margin: float) -> np.ndarray:
    """Grey level of each sample from its board coordinates (mm), anti-aliased analytically:
    the distance to the nearest edge, in samples (from the local gradient of the board
    coordinates), gives the covered fraction of the sample, so edges come out unbiased."""
    gx = np.hypot(*np.gradient(x))
    gy = np.hypot(*np.gradient(y))
    ok = hit & np.isfinite(gx) & np.isfinite(gy) & (gx > 0) & (gy > 0)
    gx, gy = np.where(ok, gx, 1.0), np.where(ok, gy, 1.0)
    fx, fy = (x + half_w) / square, (y + half_h) / square
    # signed chequer value in [-1, 1]: +1 deep inside a black square, 0 on an edge
    sx = np.where(np.floor(fx) % 2 == 0, 1.0, -1.0) * np.minimum(
        1.0, 2.0 * np.abs(fx - np.rint(fx)) * square / gx)
    sy = np.where(np.floor(fy) % 2 == 0, 1.0, -1.0) * np.minimum(
        1.0, 2.0 * np.abs(fy - np.rint(fy)) * square / gy)
    inside = _coverage((half_w - np.abs(x)) / gx) * _coverage((half_h - np.abs(y)) / gy)
    paper = (_coverage((half_w + margin - np.abs(x)) / gx)
             * _coverage((half_h + margin - np.abs(y)) / gy))
    black = 0.5 * (1.0 + sx * sy) * inside
    img = BACKGROUND + (WHITE - BACKGROUND) * paper - (WHITE - BLACK) * black
    return np.where(ok, img, BACKGROUND).astype(np.float32)


def render_chessboard(camera: PinholeCamera, board_R_w: np.ndarray,  # noqa: N803
                      board_t_w: Sequence[float], cols: int, rows: int, square_mm: float, *,
                      margin_squares: float = 1, supersample: int = 2, blur_sigma_px: float = 0,
                      noise_sigma: float = 0, rng: np.random.Generator | None = None
                      ) -> tuple[np.ndarray, np.ndarray]:
    """Render a ``cols`` x ``rows``-square chessboard (``square_mm`` edge, mm) at pose
    (``board_R_w``, ``board_t_w`` mm) seen by ``camera``.

    The squares are surrounded by a white margin ``margin_squares`` squares wide, and that by a
    grey background. ``supersample``: samples per pixel along each axis (each sample is also
    anti-aliased analytically, so 1 already gives unbiased edges). ``blur_sigma_px`` applies a
    Gaussian lens blur (pixels; symmetric, so it does not move the corners), ``noise_sigma`` then
    adds Gaussian noise (grey levels, from ``rng``, default a fixed seed).

    Returns ``(gray, corners)``: a uint8 image ``camera.height`` x ``camera.width`` and the
    ``(cols-1)*(rows-1)`` x 2 inner-corner pixels (pixel-centre convention) in the order OpenCV's
    ``findChessboardCorners(gray, (cols-1, rows-1))`` reports them: seen from the front
    (board +z away from the camera) ``inner_corners_board`` order, from behind its mirror; for
    an even x even inner pattern the first row is the upper one. Odd x odd and square inner
    patterns are symmetric and OpenCV's order among the symmetric ones is not defined: prefer
    one odd and one even dimension (9 x 6).
    """
    r_bw = np.asarray(board_R_w, float)
    t_bw = np.asarray(board_t_w, float).reshape(3)
    if not np.allclose(r_bw @ r_bw.T, np.eye(3), atol=1e-6):
        raise ValueError("board_R_w must be a rotation matrix")
    s = int(supersample)
    if s < 1:
        raise ValueError("supersample must be >= 1")
    corners_b = inner_corners_board(cols, rows, square_mm)
    rays_c = camera_rays(camera, s)
    # rays in board coordinates: camera frame -> world -> board
    d = rays_c @ (camera.R_wc.T @ r_bw)
    o = (camera.t_wc - t_bw) @ r_bw
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -o[2] / d[..., 2]
    hit = np.isfinite(t) & (t > 0)
    t = np.where(hit, t, 0.0)
    x = o[0] + t * d[..., 0]
    y = o[1] + t * d[..., 1]
    img = _shade(x, y, hit, cols * square_mm / 2, rows * square_mm / 2, square_mm,
                 margin_squares * square_mm)
    if s > 1:
        img = cv2.resize(img, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    if blur_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), blur_sigma_px)
    if noise_sigma > 0:
        rng = rng or np.random.default_rng(0)
        img = img + rng.normal(0.0, noise_sigma, img.shape)
    gray = np.clip(np.rint(img), 0, 255).astype(np.uint8)
    uv = camera.project(corners_b @ r_bw.T + t_bw)
    front = float(r_bw[:, 2] @ (t_bw - camera.t_wc)) > 0
    return gray, _opencv_order(uv.reshape(rows - 1, cols - 1, 2), front)


def normalized_coords(k: np.ndarray, dist: Sequence[float], px: np.ndarray, *,
                      fisheye: bool = False) -> np.ndarray:
    """Undistorted normalised image coordinates (N x 2, x/z and y/z in the camera frame) of
    pixels ``px`` (N x 2, pixel-centre), iterated to 1e-12 (OpenCV 4 and 5); ``fisheye``: ``dist``
    is the equidistant model's k1..k4 (``cv2.fisheye``)."""
    pts = np.asarray(px, float).reshape(-1, 1, 2)
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 60, 1e-12)
    k, d = np.asarray(k, float), np.asarray(dist, float)
    if fisheye:
        xy = cv2.fisheye.undistortPoints(pts, k, d, None, None, None, crit)
    elif hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
        xy = cv2.undistortPointsIter(pts, k, d, None, None, crit)
    else:  # OpenCV 5: undistortPoints takes the criteria
        xy = cv2.undistortPoints(pts, k, d, R=None, P=None, criteria=crit)
    return xy.reshape(-1, 2)


def rotation_deg(tilt_deg: float = 0.0, tilt_axis_deg: float = 0.0,
                 roll_deg: float = 0.0) -> np.ndarray:
    """A rotation: ``roll_deg`` about z, then ``tilt_deg`` about the in-plane axis at
    ``tilt_axis_deg`` from +x (degrees). Used to place boards."""
    cr, sr = math.cos(math.radians(roll_deg)), math.sin(math.radians(roll_deg))
    roll = np.array([[cr, -sr, 0], [sr, cr, 0], [0, 0, 1.0]])
    a = math.radians(tilt_axis_deg)
    axis = np.array([math.cos(a), math.sin(a), 0.0])
    tilt, _ = cv2.Rodrigues(axis * math.radians(tilt_deg))
    return tilt @ roll


def facing_pose(camera: PinholeCamera, center_px: Sequence[float], distance_mm: float,
                tilt_deg: float = 0.0, tilt_axis_deg: float = 0.0,
                roll_deg: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """A board pose (``board_R_w``, ``board_t_w``) whose centre is seen at pixel ``center_px``
    (distortion included), ``distance_mm`` along the optical axis, facing the camera (board +x
    along image right, +y along image down, before ``rotation_deg(tilt, tilt_axis, roll)``
    is applied in the camera frame)."""
    xy = normalized_coords(camera.K, camera.dist, center_px,
                           fisheye=camera.distortion_model == "equidistant")[0]
    p_c = np.array([xy[0], xy[1], 1.0]) * distance_mm
    r_bc = rotation_deg(tilt_deg, tilt_axis_deg, roll_deg)
    return camera.R_wc @ r_bc, camera.t_wc + camera.R_wc @ p_c
