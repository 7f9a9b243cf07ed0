"""Camera calibration files (intrinsics), read: the YAML layout that ROS ``camera_calibration``
writes (the ``sensor_msgs/CameraInfo`` fields), with an ``armsm_version`` key. Read here, beside
the camera backends that undistort with it (``opencv://N?calibration=FILE``); written by
``calib.files.save_camera``. Never pickled.

Camera file::

    armsm_version: 1
    image_width: 640
    image_height: 480
    camera_name: webcam
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}
    projection_matrix: {rows: 3, cols: 4, data: [...]}   # [K' | 0], K' of the rectified image

Units: pixels (focal lengths and principal point), distortion coefficients in OpenCV's order
(k1 k2 p1 p2 [k3 ...]). The principal point is in OpenCV's pixel-centre convention (as ROS and
OpenCV use it). A file without ``armsm_version`` (as ROS writes it) is read as version 1.

Distortion models (``distortion_model``, as ROS names them; ``DISTORTION_MODELS``):

=====================  ====================  ============================================
``plumb_bob``          4 or 5 coefficients   k1 k2 p1 p2 [k3]: OpenCV's ``cv2.projectPoints``
``rational_polynomial``  8 (or 12, 14)       k1 k2 p1 p2 k3 k4 k5 k6 [s1..s4 [tx ty]]
``equidistant``        4 coefficients        k1 k2 k3 k4 of the Kannala-Brandt (fisheye) model,
                                             ``cv2.fisheye``: r = f·θ(1 + k1θ² + k2θ⁴ + k3θ⁶ + k4θ⁸)
=====================  ====================  ============================================

A file without the field is read as ``plumb_bob`` (older armsm files); any other name, or a
coefficient count the model does not take, is refused naming the field — a camera file is never
used with the wrong model. Code that projects or undistorts goes through the model's methods
(``project``, ``undistort_points``, ``undistort_maps``), which pick the model's OpenCV functions.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CAMERA_FILE_VERSION = 1

#: The distortion models a camera file can name -> the coefficient counts each takes.
DISTORTION_MODELS: dict[str, tuple[int, ...]] = {
    "plumb_bob": (0, 4, 5),
    "rational_polynomial": (8, 12, 14),
    "equidistant": (4,),
}
FISHEYE = "equidistant"


class CalibrationFileError(ValueError):
    """A calibration file that is missing, unreadable, of another version or incomplete; the
    message is one line naming the file and what is wrong with it."""


@dataclass
class CameraModel:
    """Pinhole intrinsics (``camera_matrix``, 3 x 3, pixels) and distortion (OpenCV order k1 k2
    p1 p2 [k3 ...], or k1..k4 of the fisheye model) of an image ``width`` x ``height`` pixels;
    ``rms_px`` the calibration's reprojection error when known; ``distortion_model`` the ROS
    name of the lens model (``DISTORTION_MODELS``; ``equidistant`` is OpenCV's fisheye)."""

    camera_matrix: np.ndarray
    distortion: np.ndarray
    width: int
    height: int
    name: str = "camera"
    rms_px: float | None = None
    extra: dict = field(default_factory=dict)
    distortion_model: str = "plumb_bob"

    def __post_init__(self) -> None:
        n = np.asarray(self.distortion).size
        if self.distortion_model == "plumb_bob" and n in DISTORTION_MODELS["rational_polynomial"]:
            self.distortion_model = "rational_polynomial"  # OpenCV's model for that many
        check_distortion(self.distortion_model, n, "camera")

    @property
    def fisheye(self) -> bool:
        """True for the equidistant (Kannala-Brandt, ``cv2.fisheye``) model."""
        return self.distortion_model == FISHEYE

    def project(self, points_c: np.ndarray, rvec: np.ndarray | None = None,
                tvec: np.ndarray | None = None) -> np.ndarray:
        """Raw (distorted) pixels (N x 2, pixel-centre) of points (N x 3, mm) in the camera frame,
        or in a frame ``rvec``/``tvec`` (Rodrigues, mm) away from it, through this lens model."""
        import cv2

        pts = np.asarray(points_c, float).reshape(-1, 1, 3)
        rv = np.zeros(3) if rvec is None else np.asarray(rvec, float).reshape(3)
        tv = np.zeros(3) if tvec is None else np.asarray(tvec, float).reshape(3)
        k = np.asarray(self.camera_matrix, float)
        d = np.asarray(self.distortion, float).ravel()
        if self.fisheye:
            uv, _ = cv2.fisheye.projectPoints(pts, rv.reshape(1, 1, 3), tv.reshape(1, 1, 3), k, d)
        else:
            uv, _ = cv2.projectPoints(pts, rv, tv, k, d)
        return uv.reshape(-1, 2)

    def undistort_points(self, px: np.ndarray, new_matrix: np.ndarray | None = None
                         ) -> np.ndarray:
        """Undistorted points (N x 2) of raw pixels ``px`` (N x 2, pixel-centre): normalised
        camera coordinates (x/z, y/z) when ``new_matrix`` is None, else pixels of a distortion-free
        camera with that 3 x 3 matrix (``camera_matrix`` for the same pinhole). Iterated to 1e-12
        in normalised coordinates with this lens model's inverse."""
        import cv2

        pts = np.asarray(px, float).reshape(-1, 1, 2)
        if pts.size == 0:
            return np.zeros((0, 2))
        k = np.asarray(self.camera_matrix, float)
        d = np.asarray(self.distortion, float).ravel()
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        p = None if new_matrix is None else np.asarray(new_matrix, float)
        if self.fisheye:
            out = cv2.fisheye.undistortPoints(pts, k, d, None, None, p, crit)
        elif hasattr(cv2, "undistortPointsIter"):  # OpenCV 4.x
            out = cv2.undistortPointsIter(pts, k, d, None, p, crit)
        else:  # OpenCV 5: undistortPoints takes the criteria
            out = cv2.undistortPoints(pts, k, d, R=None, P=p, criteria=crit)
        return out.reshape(-1, 2)

    def undistort_maps(self, new_matrix: np.ndarray | None = None,
                       size: tuple[int, int] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``cv2.remap`` maps (CV_16SC2) that undistort a raw image of ``size`` (width, height;
        default the model's) into a distortion-free one with camera matrix ``new_matrix``
        (default ``camera_matrix``), with this lens model."""
        import cv2

        k = np.asarray(self.camera_matrix, float)
        d = np.asarray(self.distortion, float).ravel()
        p = k if new_matrix is None else np.asarray(new_matrix, float)
        wh = (int(self.width), int(self.height)) if size is None else tuple(int(v) for v in size)
        if self.fisheye:
            return cv2.fisheye.initUndistortRectifyMap(k, d, np.eye(3), p, wh, cv2.CV_16SC2)
        return cv2.initUndistortRectifyMap(k, d, None, p, wh, cv2.CV_16SC2)

    @property
    def fx(self) -> float:
        """Focal length along x, pixels."""
        return float(self.camera_matrix[0, 0])

    @property
    def fy(self) -> float:
        """Focal length along y, pixels."""
        return float(self.camera_matrix[1, 1])

    @property
    def cx(self) -> float:
        """Principal point x, pixels (pixel-centre convention)."""
        return float(self.camera_matrix[0, 2])

    @property
    def cy(self) -> float:
        """Principal point y, pixels (pixel-centre convention)."""
        return float(self.camera_matrix[1, 2])

    @property
    def params(self) -> tuple[float, float, float, float]:
        """(fx, fy, cx, cy) in pixels, as plain floats."""
        return self.fx, self.fy, self.cx, self.cy


def check_distortion(model: object, count: int, p: str = "camera") -> None:
    """``CalibrationFileError`` (one line naming ``distortion_model``) unless ``model`` is a
    known distortion model that takes ``count`` coefficients."""
    if not isinstance(model, str) or model not in DISTORTION_MODELS:
        raise CalibrationFileError(
            f"{p}: distortion_model {model!r} is not supported (supported: "
            f"{', '.join(DISTORTION_MODELS)}; 'equidistant' is the fisheye model)")
    if count not in DISTORTION_MODELS[model]:
        want = " or ".join(str(n) for n in DISTORTION_MODELS[model] if n)
        raise CalibrationFileError(f"{p}: distortion_model {model} takes {want} "
                                   f"distortion_coefficients, the file has {count}")


def _matrix(doc: dict, key: str, rows: int | None, cols: int | None, path: str) -> np.ndarray:
    m = doc.get(key)
    if not isinstance(m, dict) or "data" not in m:
        raise CalibrationFileError(f"{path}: missing field {key!r} (with rows, cols, data)")
    try:
        data = np.asarray(m["data"], dtype=float)
        r, c = int(m.get("rows", rows or 1)), int(m.get("cols", cols or data.size))
        if r < 1 or c < 1:
            raise ValueError(f"rows {r} and cols {c} must be >= 1")
        data = data.reshape(r, c)
    except (TypeError, ValueError, OverflowError) as exc:
        raise CalibrationFileError(f"{path}: field {key!r} is malformed ({exc})") from None
    if (rows and r != rows) or (cols and c != cols):
        raise CalibrationFileError(f"{path}: {key} must be {rows}x{cols}, is {r}x{c}")
    if not np.all(np.isfinite(data)):
        raise CalibrationFileError(f"{path}: {key} has non-finite values")
    return data


def read_yaml(path: str | os.PathLike) -> object:
    """The YAML document in ``path`` (safe loader); ``CalibrationFileError`` naming the file
    when it cannot be read or parsed."""
    import yaml  # here: the camera model's users need no YAML until a file is read

    try:
        loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)  # libyaml's: 4x faster
        return yaml.load(Path(path).read_text(), Loader=loader)  # noqa: S506 - a safe loader
    except OSError as exc:
        raise CalibrationFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise CalibrationFileError(f"{path}: not a text (YAML) file") from None
    except (yaml.YAMLError, RecursionError) as exc:
        raise CalibrationFileError(f"{path}: not valid YAML ({' '.join(str(exc).split())})"
                                   ) from None


def load_camera(path: str | os.PathLike) -> CameraModel:
    """Read a camera file; ``CalibrationFileError`` names what is wrong."""
    return camera_from_dict(read_yaml(path), str(path))


def camera_from_dict(doc: object, p: str = "camera") -> CameraModel:
    """Validate a camera document (ROS layout); ``p`` names its source in errors."""
    if not isinstance(doc, dict):
        raise CalibrationFileError(f"{p}: not a camera calibration file")
    version = doc.get("armsm_version", CAMERA_FILE_VERSION)
    if version != CAMERA_FILE_VERSION:
        raise CalibrationFileError(f"{p}: file version {version!r}, this armsm reads "
                                   f"version {CAMERA_FILE_VERSION}")
    for key in ("image_width", "image_height"):
        if isinstance(doc.get(key), bool) or not isinstance(doc.get(key), int) \
                or not 0 < doc[key] <= 100_000:
            raise CalibrationFileError(f"{p}: missing or bad field {key!r}")
    k = _matrix(doc, "camera_matrix", 3, 3, p)
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationFileError(f"{p}: focal lengths must be positive")
    if k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0 or k[2, 2] != 1:
        raise CalibrationFileError(f"{p}: camera_matrix must be [fx, s, cx, 0, fy, cy, 0, 0, 1]")
    for key, rows, cols in (("rectification_matrix", 3, 3), ("projection_matrix", 3, 4)):
        if key in doc:  # not used here, but a file with garbage in them is not a good file
            _matrix(doc, key, rows, cols, p)
    rms = doc.get("rms_px")
    if rms is not None and (isinstance(rms, bool) or not isinstance(rms, (int, float))
                            or not np.isfinite(rms) or rms < 0):
        raise CalibrationFileError(f"{p}: field 'rms_px' must be a finite number >= 0")
    d = _matrix(doc, "distortion_coefficients", 1, None, p).ravel()
    model = doc.get("distortion_model", "plumb_bob")
    check_distortion(model, d.size, p)
    return CameraModel(k, d, doc["image_width"], doc["image_height"],
                       str(doc.get("camera_name", "camera")), doc.get("rms_px"),
                       distortion_model=model)
