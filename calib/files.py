"""Calibration files, written: camera intrinsics in the YAML layout that ROS
``camera_calibration`` writes (never pickled), written atomically (``hal.atomic``).

The layout, the ``CameraModel`` it holds and the one reader (``load_camera``,
``camera_from_dict``, ``read_yaml``, ``CalibrationFileError``) live in ``hal.camerainfo``, beside
the camera backend that undistorts with them; they are re-exported here, so
``calib.files.load_camera`` and ``calib.files.CameraModel`` are the same objects.
"""

from __future__ import annotations

import os

import numpy as np

from hal.atomic import write_text_atomic
from hal.camerainfo import (
    CAMERA_FILE_VERSION,
    CalibrationFileError,
    CameraModel,
    camera_from_dict,
    load_camera,
    read_yaml,
)

__all__ = [
    "CAMERA_FILE_VERSION", "CalibrationFileError", "CameraModel", "camera_from_dict",
    "camera_to_dict", "load_camera", "read_yaml", "rectified_camera_matrix", "save_camera",
    "write_yaml_atomic",
]


def rectified_camera_matrix(cam: CameraModel) -> np.ndarray:
    """The camera matrix of the undistorted (rectified) image, as ROS's ``camera_calibration``
    writes it into ``projection_matrix`` for a monocular camera: OpenCV's optimal new camera
    matrix with alpha 0 (every pixel of the rectified image valid). Equal to the camera matrix
    when there is no distortion."""
    import cv2

    k = np.asarray(cam.camera_matrix, dtype=float)
    d = np.asarray(cam.distortion, dtype=float).ravel()
    if not np.any(d):
        return k.copy()
    if cam.fisheye:  # balance 0: every pixel of the rectified image valid, as alpha 0 above
        new = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(
            k, d, (int(cam.width), int(cam.height)), np.eye(3), balance=0.0)
        return np.asarray(new, dtype=float)
    new, _ = cv2.getOptimalNewCameraMatrix(k, d, (int(cam.width), int(cam.height)), 0.0)
    return np.asarray(new, dtype=float)


def camera_to_dict(cam: CameraModel) -> dict:
    """The ROS layout of a camera model (plus ``armsm_version`` and ``rms_px``)."""
    k = np.asarray(cam.camera_matrix, dtype=float)
    d = np.asarray(cam.distortion, dtype=float).ravel()
    proj = np.hstack([rectified_camera_matrix(cam), np.zeros((3, 1))])
    doc = {
        "armsm_version": CAMERA_FILE_VERSION,
        "image_width": int(cam.width),
        "image_height": int(cam.height),
        "camera_name": cam.name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in k.ravel()]},
        "distortion_model": cam.distortion_model,
        "distortion_coefficients": {"rows": 1, "cols": int(d.size),
                                    "data": [float(v) for v in d]},
        "rectification_matrix": {"rows": 3, "cols": 3,
                                 "data": [float(v) for v in np.eye(3).ravel()]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": [float(v) for v in proj.ravel()]},
    }
    if cam.rms_px is not None:
        doc["rms_px"] = float(cam.rms_px)
    return doc


def write_yaml_atomic(path: str | os.PathLike, doc: dict) -> None:
    """Write ``doc`` as YAML to ``path`` atomically (``hal.atomic``): the file is either the
    old one or the complete new one, never half-written."""
    import yaml  # here: loading the calibration classes needs no YAML

    write_text_atomic(path, yaml.safe_dump(doc, sort_keys=False))


def save_camera(path: str | os.PathLike, cam: CameraModel) -> None:
    """Write a camera file atomically."""
    write_yaml_atomic(path, camera_to_dict(cam))
