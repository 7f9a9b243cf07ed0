"""Camera intrinsics from chessboard images (OpenCV ``calibrateCamera``).

Units and frames (``shared/reference/frames.md``): pixels in OpenCV's pixel-centre convention
(the centre of the top-left pixel is (0, 0); OpenCV's corner finder and camera matrix already use
it, so nothing is shifted), board squares in mm, distortion in OpenCV's order k1 k2 p1 p2 k3.
``board`` is the number of *inner* corners (columns x rows), as ``findChessboardCorners`` takes it:
a board of 10 x 7 squares is ``(9, 6)``. ``model="fisheye"`` fits the equidistant
(Kannala-Brandt) model with ``cv2.fisheye.calibrate`` (distortion k1..k4; written as ROS's
``distortion_model: equidistant``).

In-sample RMS says little about a model fitted to few or similar views (three boards in the
middle of the image fit to 0.02 px and can still be 15 px wrong at the image corners), so every
calibration also reports:

* **coverage** (``Coverage``): which cells of a ``grid`` over the image hold a detected corner
  (the four corner cells named apart), the board tilts (angle between the board's normal and the
  optical axis, degrees), the boards' sizes (fraction of the image) and the number of views;
* **held-out errors**: each view's reprojection error under a model fitted *without* it
  (leave-one-view-out; grouped into ``MAX_FOLDS`` folds for many views) and their RMS;
* **the estimated model error at the image corners** (px): the jackknife standard error, over
  those held-out fits, of the direction of each image corner's viewing ray (the angle times the
  focal length; the largest of the four). It measures how well the views pin the model down,
  not a wrong model choice (a fisheye lens fitted as ``plumb_bob`` is consistently wrong).

``assess`` turns these into warnings and a refusal (``COVERAGE_LIMITS``).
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
MODELS = ("plumb_bob", "fisheye")
#: folds of the held-out (cross-validated) fits: leave-one-view-out up to this many views
MAX_FOLDS = 12


@dataclass(frozen=True)
class CoverageLimits:
    """Where ``assess`` warns (``warn_*``) and refuses (``min_*`` / ``max_*``).

    Fractions are of the ``grid`` cells; tilts in degrees; errors in px."""

    warn_cells: float = 0.6
    warn_corner_cells: int = 4
    warn_tilt_spread_deg: float = 20.0
    warn_views: int = 8
    warn_corner_error_px: float = 1.0
    min_cells: float = 0.4
    min_corner_cells: int = 1
    max_corner_error_px: float = 8.0


COVERAGE_LIMITS = CoverageLimits()


@dataclass
class Coverage:
    """How well the views cover the image: ``grid`` (columns, rows) of cells over the image,
    ``covered`` the (column, row) cells with at least one detected corner, ``tilts_deg`` each
    view's board tilt (angle between the board normal and the optical axis, degrees),
    ``sizes`` each board's area as a fraction of the image's (its corners' convex hull)."""

    grid: tuple[int, int]
    covered: set[tuple[int, int]]
    tilts_deg: list[float]
    sizes: list[float]

    @property
    def views(self) -> int:
        return len(self.tilts_deg)

    @property
    def fraction(self) -> float:
        """Fraction of the grid's cells holding a detected corner."""
        return len(self.covered) / float(self.grid[0] * self.grid[1])

    @property
    def corner_cells(self) -> int:
        """How many of the image's four corner cells hold a detected corner."""
        gx, gy = self.grid[0] - 1, self.grid[1] - 1
        return sum((c in self.covered) for c in ((0, 0), (gx, 0), (0, gy), (gx, gy)))

    @property
    def missing(self) -> list[tuple[int, int]]:
        """The cells (column, row) without a detected corner, row by row."""
        return [(i, j) for j in range(self.grid[1]) for i in range(self.grid[0])
                if (i, j) not in self.covered]

    @property
    def tilt_spread_deg(self) -> float:
        return (max(self.tilts_deg) - min(self.tilts_deg)) if self.tilts_deg else 0.0

    def map(self) -> str:
        """The grid as text, one line per row: ``#`` covered, ``.`` missing."""
        return "\n".join("".join("#" if (i, j) in self.covered else "."
                                 for i in range(self.grid[0])) for j in range(self.grid[1]))


def cells_of(points: np.ndarray, size: tuple[int, int], grid: tuple[int, int]
             ) -> set[tuple[int, int]]:
    """The (column, row) cells of a ``grid`` over an image of ``size`` (width, height px) that
    hold at least one of ``points`` (N x 2 px, pixel-centre)."""
    pts = np.asarray(points, float).reshape(-1, 2)
    w, h = size
    i = np.clip(np.floor((pts[:, 0] + 0.5) * grid[0] / w), 0, grid[0] - 1).astype(int)
    j = np.clip(np.floor((pts[:, 1] + 0.5) * grid[1] / h), 0, grid[1] - 1).astype(int)
    return set(zip(i.tolist(), j.tolist()))


def coverage_of(corner_sets: Sequence[np.ndarray], size: tuple[int, int],
                rvecs: Sequence[np.ndarray] = (), grid: tuple[int, int] = (5, 5)) -> Coverage:
    """``Coverage`` of detected corners (one N x 2 px array per view) in an image of ``size``
    (width, height px); ``rvecs``: the boards' rotations (Rodrigues, board to camera) for the
    tilts."""
    covered: set[tuple[int, int]] = set()
    sizes = []
    for c in corner_sets:
        covered |= cells_of(c, size, grid)
        hull = cv2.convexHull(np.asarray(c, np.float32).reshape(-1, 1, 2))
        sizes.append(float(cv2.contourArea(hull)) / float(size[0] * size[1]))
    tilts = []
    for rv in rvecs:
        r, _ = cv2.Rodrigues(np.asarray(rv, float).reshape(3))
        tilts.append(math.degrees(math.acos(min(1.0, abs(float(r[2, 2]))))))
    return Coverage(tuple(grid), covered, tilts, sizes)


@dataclass
class CalibrationResult:
    """What ``calibrate_camera`` found.

    ``model``: the intrinsics (``rms_px`` set); ``rms_px``: RMS reprojection error over all
    corners of the used images (px); ``per_image``: ``(name, found, error_px)`` for every input in
    order, ``error_px`` the image's RMS reprojection error or None where no board was found;
    ``rejected``: names of the images without a board; ``coverage``: see ``Coverage``;
    ``held_out``: (name, px) each used view's RMS error under the model fitted without it (its
    fold), ``held_out_rms_px`` their RMS; ``corner_error_px``: the estimated model error at the
    image corners (px, jackknife over the held-out fits; NaN when it cannot be estimated);
    ``views``: (name, found corners N x 2 px, their reprojection N x 2 px) of each used view,
    for pictures (``vision.overlay.draw_residuals``).
    """

    model: CameraModel
    rms_px: float
    per_image: list[tuple[str, bool, float | None]] = field(default_factory=list)
    rejected: list[str] = field(default_factory=list)
    coverage: Coverage | None = None
    held_out: list[tuple[str, float]] = field(default_factory=list)
    held_out_rms_px: float = float("nan")
    corner_error_px: float = float("nan")
    views: list[tuple[str, np.ndarray, np.ndarray]] = field(default_factory=list)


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


def as_gray(name: str, image: np.ndarray) -> np.ndarray:
    """``image`` as an 8-bit grey array (BGR, BGRA and one-channel images converted, 16-bit
    shifted to 8); ``ValueError`` naming ``name`` for anything else."""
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


def _fit(obj: np.ndarray, views: Sequence[np.ndarray], size: tuple[int, int], model: str,
         fix_k3: bool) -> tuple[float, np.ndarray, np.ndarray, list, list]:
    """One calibration: (rms px, K, distortion, rvecs, tvecs); ``size`` (width, height)."""
    crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    if model == "fisheye":
        flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
        try:
            rms, k, dist, rvecs, tvecs = cv2.fisheye.calibrate(
                [obj.reshape(1, -1, 3).astype(np.float64)] * len(views),
                [c.reshape(1, -1, 2).astype(np.float64) for c in views], size,
                np.eye(3), np.zeros(4), flags=flags, criteria=crit)
        except cv2.error:
            raise ValueError("the fisheye calibration did not converge (ill-conditioned "
                             "views); use more, varied views") from None
        return float(rms), np.asarray(k, float), np.asarray(dist, float).ravel()[:4], \
            list(rvecs), list(tvecs)
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    rms, k, dist, rvecs, tvecs = cv2.calibrateCamera(
        [obj] * len(views), [c.reshape(-1, 1, 2).astype(np.float32) for c in views],
        size, None, None, flags=flags, criteria=crit)
    return float(rms), np.asarray(k, float), np.asarray(dist, float).ravel()[:5], \
        list(rvecs), list(tvecs)


def _as_model(k: np.ndarray, dist: np.ndarray, size: tuple[int, int], model: str
              ) -> CameraModel:
    return CameraModel(k, dist, int(size[0]), int(size[1]),
                       distortion_model="equidistant" if model == "fisheye" else "plumb_bob")


def _rms(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((np.asarray(a) - np.asarray(b)) ** 2, axis=1))))


def view_error(cam: CameraModel, obj: np.ndarray, corners: np.ndarray) -> float:
    """RMS reprojection error (px) of one view under ``cam`` with the board's pose solved for
    that view alone (PnP on the undistorted corners, refined): how well a model fitted without
    the view predicts it."""
    ideal = cam.undistort_points(corners)
    o = np.asarray(obj, float).reshape(-1, 1, 3)
    ok, rv, tv = cv2.solvePnP(o, ideal.reshape(-1, 1, 2), np.eye(3), np.zeros(5))
    if not ok:
        return float("inf")
    rv, tv = cv2.solvePnPRefineLM(o, ideal.reshape(-1, 1, 2), np.eye(3), np.zeros(5), rv, tv)
    if cam.fisheye:
        return _rms(cam.project(obj, rv, tv), corners)
    # refine in raw pixels, through the lens model (what calibrateCamera minimises)
    rv, tv = cv2.solvePnPRefineLM(o, np.asarray(corners, float).reshape(-1, 1, 2),
                                  cam.camera_matrix, cam.distortion, rv, tv)
    return _rms(cam.project(obj, rv, tv), corners)


def _cross_validate(obj: np.ndarray, views: list[np.ndarray], size: tuple[int, int], model: str,
                    fix_k3: bool, full: CameraModel) -> tuple[list[float], float]:
    """Held-out error of every view (px) and the jackknife standard error (px) of where the
    image corners' rays fall, over fits that each leave one fold of views out."""
    n = len(views)
    folds = [list(range(i, n, min(n, MAX_FOLDS))) for i in range(min(n, MAX_FOLDS))]
    errors = [float("nan")] * n
    w, h = size
    corners_px = np.array([[0, 0], [w - 1, 0], [0, h - 1], [w - 1, h - 1]], float)
    k = full.camera_matrix
    est = []
    for fold in folds:
        rest = [v for i, v in enumerate(views) if i not in fold]
        if len(rest) < 2:
            return errors, float("nan")
        try:
            _, kf, df, _, _ = _fit(obj, rest, size, model, fix_k3)
        except (ValueError, cv2.error):
            return errors, float("inf")
        if not (np.all(np.isfinite(kf)) and np.all(np.isfinite(df))):
            return errors, float("inf")
        cam = _as_model(kf, df, size, model)
        for i in fold:
            errors[i] = view_error(cam, obj, views[i])
        xy = cam.undistort_points(corners_px)
        ray = np.hstack([xy, np.ones((4, 1))])
        est.append(ray / np.linalg.norm(ray, axis=1, keepdims=True))
    est = np.asarray(est)  # folds x 4 corners x 3: unit viewing rays
    if not np.all(np.isfinite(est)):
        return errors, float("inf")
    g = len(est)
    mean = est.mean(axis=0)
    mean /= np.linalg.norm(mean, axis=1, keepdims=True)
    # angles from the mean ray, in px at the focal length (fisheye-safe: no tan blow-up)
    dev = np.arccos(np.clip(np.sum(est * mean[None], axis=2), -1.0, 1.0)) * float(k[0, 0])
    return errors, float(np.sqrt((g - 1) / g * np.sum(dev ** 2, axis=0)).max())


def assess(result: CalibrationResult, limits: CoverageLimits = COVERAGE_LIMITS
           ) -> tuple[list[str], str | None]:
    """(warnings, refusal) of a calibration from its coverage and held-out errors: one-line
    warnings, and the reason to refuse it (None: acceptable). See ``CoverageLimits``."""
    cov, warn = result.coverage, []
    corner = result.corner_error_px
    if cov is not None:
        if cov.fraction < limits.warn_cells:
            warn.append(f"the boards cover {len(cov.covered)} of {cov.grid[0] * cov.grid[1]} "
                        f"image cells ({cov.fraction:.0%}); show the board all over the image")
        if cov.corner_cells < limits.warn_corner_cells:
            warn.append(f"only {cov.corner_cells} of the 4 image corners have a board in them: "
                        "the distortion there is extrapolated")
        if cov.tilts_deg and cov.tilt_spread_deg < limits.warn_tilt_spread_deg:
            warn.append(f"the board tilts span only {cov.tilt_spread_deg:.0f} deg "
                        f"({min(cov.tilts_deg):.0f}-{max(cov.tilts_deg):.0f}); tilt it "
                        "30-50 deg in several directions")
        if cov.views < limits.warn_views:
            warn.append(f"only {cov.views} views; {limits.warn_views} or more are advised")
    if not math.isfinite(corner):
        warn.append("the model error at the image corners cannot be estimated from so few "
                    "views")
    elif corner > limits.warn_corner_error_px:
        warn.append(f"the model may be {corner:.1f} px wrong at the image corners (held-out "
                    "estimate)")
    refuse = None
    if cov is not None and cov.fraction < limits.min_cells:
        refuse = (f"the boards cover only {cov.fraction:.0%} of the image (at least "
                  f"{limits.min_cells:.0%} needed)")
    elif cov is not None and cov.corner_cells < limits.min_corner_cells:
        refuse = "no view has the board in an image corner"
    elif math.isfinite(corner) and corner > limits.max_corner_error_px:
        refuse = (f"the model may be {corner:.1f} px wrong at the image corners (more than "
                  f"{limits.max_corner_error_px} px)")
    elif math.isinf(corner):
        refuse = "the held-out fits diverged: the views do not determine the model"
    if refuse:
        refuse += "; add views (or --force to write it anyway)"
    return warn, refuse


def calibrate_camera(images: Sequence[ImageInput], board: tuple[int, int], square_mm: float, *,
                     progress: Callable[[int, int, str], None] | None = None,
                     min_images: int = 3, max_rms_px: float = 2.0, fix_k3: bool = True,
                     name: str = "camera", model: str = "plumb_bob",
                     grid: tuple[int, int] = (5, 5), cross_validate: bool = True
                     ) -> CalibrationResult:
    """Calibrate a camera from chessboard views.

    ``images``: arrays (grey or BGR, all one size) or ``(name, array)`` pairs; unnamed images are
    called ``image 1``, ``image 2``... ``board``: inner corners (columns, rows); ``square_mm``:
    square edge (mm; it scales only the board poses, not the intrinsics). ``progress(done,
    total, name)`` is called after each image's corner search. ``fix_k3`` keeps k3 = 0 (as ROS
    camera_calibration does by default; free it only for wide lenses with boards in the image
    corners). ``model``: ``plumb_bob`` or ``fisheye`` (equidistant, ``cv2.fisheye``; ``fix_k3``
    does not apply). ``grid``: the coverage cells (columns, rows); ``cross_validate``: also
    fit without each view (held-out errors, the corner-error estimate). Raises ``ValueError``
    when images differ in size, when fewer than ``min_images`` show the whole board (naming the
    rejected ones), or when the RMS error exceeds ``max_rms_px``. Coverage is reported, not
    enforced: see ``assess``.
    """
    if model not in MODELS:
        raise ValueError(f"model must be one of {', '.join(MODELS)}, not {model!r}")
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
        named.append((label, as_gray(label, img)))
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
    wh = (int(size[1]), int(size[0]))
    views = [c for _, c in found]
    rms, k, dist, rvecs, tvecs = _fit(obj, views, wh, model, fix_k3)
    if not (math.isfinite(rms) and np.all(np.isfinite(k)) and np.all(np.isfinite(dist))):
        raise ValueError("calibration diverged (non-finite result); use more, varied views")
    if rms > max_rms_px:
        raise ValueError(f"calibration RMS error {rms:.2f} px exceeds {max_rms_px} px: wrong "
                         "--board size, a mis-detected board or a blurred image; check the "
                         "per-image errors")
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise ValueError("calibration gave a non-positive focal length; use more, varied views")

    cam = _as_model(k, dist, wh, model)
    errors: dict[int, float] = {}
    shown = []
    for (i, corners), rv, tv in zip(found, rvecs, tvecs):
        proj = cam.project(obj, rv, tv)
        errors[i] = _rms(proj, corners)
        shown.append((named[i][0], corners, proj))
    per_image = [(label, i in errors, errors.get(i)) for i, (label, _) in enumerate(named)]
    cam.name, cam.rms_px = name, float(rms)
    cam.extra = {"board": [nx, ny], "square_mm": float(square_mm), "views": len(found)}
    result = CalibrationResult(cam, float(rms), per_image, rejected,
                               coverage=coverage_of(views, wh, rvecs, grid), views=shown)
    if cross_validate:
        held, corner = _cross_validate(obj, views, wh, model, fix_k3, cam)
        result.held_out = [(named[i][0], e) for (i, _), e in zip(found, held)]
        fin = [e for e in held if math.isfinite(e)]
        result.held_out_rms_px = (float(np.sqrt(np.mean(np.square(fin)))) if fin
                                  else float("nan"))
        result.corner_error_px = corner
    return result
