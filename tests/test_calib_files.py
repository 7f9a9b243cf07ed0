"""Camera calibration files: ROS layout round trip, validation, atomic writes."""

from __future__ import annotations

import os

import numpy as np
import pytest
import yaml

from calib.files import CalibrationFileError, CameraModel, load_camera, save_camera


def model() -> CameraModel:
    k = np.array([[600.0, 0, 319.5], [0, 605.0, 239.5], [0, 0, 1]])
    return CameraModel(k, np.array([0.1, -0.2, 0.001, 0.002, 0.05]), 640, 480, "webcam", 0.21)


def test_round_trip_in_ros_layout(tmp_path):
    path = tmp_path / "camera.yaml"
    save_camera(path, model())
    doc = yaml.safe_load(path.read_text())
    assert doc["camera_matrix"]["rows"] == 3 and len(doc["camera_matrix"]["data"]) == 9
    assert doc["distortion_model"] == "plumb_bob"
    assert len(doc["projection_matrix"]["data"]) == 12
    cam = load_camera(path)
    assert cam.params == (600.0, 605.0, 319.5, 239.5)
    assert np.allclose(cam.distortion, model().distortion)
    assert (cam.width, cam.height, cam.name, cam.rms_px) == (640, 480, "webcam", 0.21)


def test_reads_a_file_written_by_ros(tmp_path):
    path = tmp_path / "ost.yaml"
    path.write_text(
        "image_width: 640\nimage_height: 480\ncamera_name: narrow_stereo\n"
        "camera_matrix:\n  rows: 3\n  cols: 3\n  data: [477.574, 0, 319.382, 0, 477.557, 238.641,"
        " 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n"
        "  data: [0, 0, 0, 0, 0]\n"
    )
    cam = load_camera(path)
    assert cam.fx == pytest.approx(477.574) and cam.cy == pytest.approx(238.641)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (lambda d: d.pop("camera_matrix"), "camera_matrix"),
        (lambda d: d.update(image_width=0), "image_width"),
        (lambda d: d.update(armsm_version=7), "version 7"),
        (lambda d: d["camera_matrix"].update(data=[1, 2, 3]), "malformed"),
        (lambda d: d["camera_matrix"]["data"].__setitem__(0, -5.0), "positive"),
        (lambda d: d["distortion_coefficients"]["data"].__setitem__(0, float("nan")), "finite"),
    ],
)
def test_bad_files_name_the_problem(tmp_path, edit, message):
    path = tmp_path / "c.yaml"
    save_camera(path, model())
    doc = yaml.safe_load(path.read_text())
    edit(doc)
    path.write_text(yaml.safe_dump(doc))
    with pytest.raises(CalibrationFileError, match=message):
        load_camera(path)


def test_missing_and_invalid_yaml(tmp_path):
    with pytest.raises(CalibrationFileError, match="cannot read"):
        load_camera(tmp_path / "none.yaml")
    (tmp_path / "bad.yaml").write_text("a: [1, 2\n")
    with pytest.raises(CalibrationFileError, match="not valid YAML"):
        load_camera(tmp_path / "bad.yaml")


def test_one_reader_shared_with_hal(tmp_path):
    """calib reads camera files with hal's reader (``hal.camerainfo``, which ``opencv://``
    uses): the same model class and error, and what calib writes hal reads back."""
    import calib.files
    import hal.camerainfo

    for name in ("CameraModel", "CalibrationFileError", "load_camera", "camera_from_dict",
                 "read_yaml", "CAMERA_FILE_VERSION"):
        assert getattr(calib.files, name) is getattr(hal.camerainfo, name), name
    save_camera(tmp_path / "c.yaml", model())
    cam = hal.camerainfo.load_camera(tmp_path / "c.yaml")
    assert isinstance(cam, CameraModel) and cam.params == model().params
    assert issubclass(CalibrationFileError, ValueError)


def test_failed_write_leaves_the_old_file(tmp_path, monkeypatch):
    path = tmp_path / "camera.yaml"
    save_camera(path, model())
    before = path.read_text()

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        save_camera(path, CameraModel(np.eye(3) * 2, np.zeros(5), 10, 10))
    assert path.read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["camera.yaml"]  # no temp file left


@pytest.mark.parametrize("k1", [0.3, -0.3])
def test_projection_matrix_is_the_rectified_camera_as_ros_writes_it(tmp_path, k1):
    """ROS's P for a monocular camera: the rectified image's camera matrix with alpha 0 — the
    largest rectified view in which every pixel samples the source image. With the raw K, a
    pincushion camera's rectified image has invalid borders and a barrel camera's throws away
    part of what the camera saw."""
    import cv2

    k = np.array([[500.0, 0, 319.5], [0, 500.0, 239.5], [0, 0, 1]])
    d = np.array([k1, 0.0, 0.0, 0.0, 0.0])
    path = tmp_path / "camera.yaml"
    save_camera(path, CameraModel(k, d, 640, 480, "lens"))
    p = np.array(yaml.safe_load(path.read_text())["projection_matrix"]["data"]).reshape(3, 4)
    assert np.allclose(p[:, 3], 0) and not np.allclose(p[:, :3], k)

    def sampled(newk):
        mx, my = cv2.initUndistortRectifyMap(k, d, np.eye(3), newk, (640, 480), cv2.CV_32FC1)
        outside = np.mean((mx < -0.5) | (mx > 639.5) | (my < -0.5) | (my > 479.5))
        return outside, float(np.max(np.hypot(mx - 319.5, my - 239.5)))

    out_p, reach_p = sampled(p[:, :3])
    out_k, reach_k = sampled(k)
    assert out_p < 1e-3
    if k1 > 0:
        assert out_k > 0.02
    else:
        assert out_k == 0 and reach_p > reach_k + 10
    save_camera(path, CameraModel(k, np.zeros(5), 640, 480))  # no distortion: P = [K | 0]
    p = np.array(yaml.safe_load(path.read_text())["projection_matrix"]["data"]).reshape(3, 4)
    assert np.allclose(p[:, :3], k)
