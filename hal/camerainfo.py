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
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

CAMERA_FILE_VERSION = 1


class CalibrationFileError(ValueError):
    """A calibration file that is missing, unreadable, of another version or incomplete; the
    message is one line naming the file and what is wrong with it."""


@dataclass
class CameraModel:
    """Pinhole intrinsics (``camera_matrix``, 3 x 3, pixels) and distortion (OpenCV order k1 k2
    p1 p2 [k3 ...]) of an image ``width`` x ``height`` pixels; ``rms_px`` the calibration's
    reprojection error when known."""

    camera_matrix: np.ndarray
    distortion: np.ndarray
    width: int
    height: int
    name: str = "camera"
    rms_px: float | None = None
    extra: dict = field(default_factory=dict)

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


def _matrix(doc: dict, key: str, rows: int | None, cols: int | None, path: str) -> np.ndarray:
    m = doc.get(key)
    if not isinstance(m, dict) or "data" not in m:
        raise CalibrationFileError(f"{path}: missing field {key!r} (with rows, cols, data)")
    try:
        data = np.asarray(m["data"], dtype=float)
        r, c = int(m.get("rows", rows or 1)), int(m.get("cols", cols or data.size))
        data = data.reshape(r, c)
    except (TypeError, ValueError) as exc:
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
        return yaml.safe_load(Path(path).read_text())
    except OSError as exc:
        raise CalibrationFileError(f"{path}: cannot read ({exc.strerror or exc})") from None
    except yaml.YAMLError as exc:
        raise CalibrationFileError(f"{path}: not valid YAML ({exc})") from None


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
        if not isinstance(doc.get(key), int) or doc[key] <= 0:
            raise CalibrationFileError(f"{p}: missing or bad field {key!r}")
    k = _matrix(doc, "camera_matrix", 3, 3, p)
    if k[0, 0] <= 0 or k[1, 1] <= 0:
        raise CalibrationFileError(f"{p}: focal lengths must be positive")
    d = _matrix(doc, "distortion_coefficients", 1, None, p).ravel()
    return CameraModel(k, d, doc["image_width"], doc["image_height"],
                       str(doc.get("camera_name", "camera")), doc.get("rms_px"))
