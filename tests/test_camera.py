"""Cameras: the recorded-frame fake and its recorder, and opencv:// over a video file."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

import hal
from hal.camera import Camera, CameraError, CameraFrame, RecordedCamera, record
from hal.clock import ManualClock


class ListCamera(Camera):
    def __init__(self, frames):
        self.frames = list(frames)

    def read(self):
        return self.frames.pop(0) if self.frames else None


def synthetic(n=5, depth=True):
    rng = np.random.default_rng(3)
    out = []
    for i in range(n):
        img = rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)
        d = rng.integers(0, 4000, (48, 64)).astype(np.uint16) if depth else None
        out.append(CameraFrame(img, 10.0 + i / 30, i, d, {"tags": [{"id": i, "center": [i, i]}]}))
    return out


def test_record_and_replay_round_trip(tmp_path):
    frames = synthetic()
    assert record(ListCamera(frames), tmp_path / "rec") == 5
    cam = hal.open_camera(f"recorded://{tmp_path / 'rec'}")
    got = list(cam)
    assert len(got) == 5
    for a, b in zip(frames, got):
        assert np.array_equal(a.image, b.image) and np.array_equal(a.depth, b.depth)
        assert b.depth.dtype == np.uint16
        assert a.timestamp == b.timestamp and a.index == b.index and a.truth == b.truth
    assert cam.read() is None  # explicit "no frame" at the end, not an exception or a hang


def test_frames_limit_jpeg_and_loop(tmp_path):
    assert record(ListCamera(synthetic(depth=False)), tmp_path / "r", frames=3,
                  image_format="jpg") == 3
    cam = hal.open_camera(f"recorded://{tmp_path / 'r'}?loop=1")
    frames = [cam.read() for _ in range(7)]
    assert [f.index for f in frames] == [0, 1, 2, 3, 4, 5, 6]
    assert np.array_equal(frames[3].image, frames[0].image)  # the same frames again
    ts = [f.timestamp for f in frames]
    assert all(b > a for a, b in zip(ts, ts[1:]))  # time keeps increasing across the loop
    assert ts[3] - ts[2] == pytest.approx(1 / 30)


def test_recorded_speed_uses_the_clock(tmp_path):
    record(ListCamera(synthetic()), tmp_path / "r")
    clock = ManualClock(100.0)
    cam = RecordedCamera(tmp_path / "r", realtime=True, clock=clock)
    cam.read()
    t0 = clock.now()
    cam.read()
    cam.read()
    assert clock.now() - t0 == pytest.approx(2 / 30)


def test_recorder_refuses_non_empty_dir(tmp_path):
    (tmp_path / "x").mkdir()
    (tmp_path / "x" / "keep.txt").write_text("mine")
    with pytest.raises(CameraError, match="not empty"):
        record(ListCamera(synthetic()), tmp_path / "x")
    assert (tmp_path / "x" / "keep.txt").read_text() == "mine"


@pytest.mark.parametrize(
    ("damage", "message"),
    [
        (lambda d: (d / "meta.json").unlink(), "no meta.json"),
        (lambda d: (d / "meta.json").write_text('{"format": "armsm-recording", "version": 9}'),
         "version 9"),
        (lambda d: (d / "meta.json").write_text("{not json"), "unreadable"),
        (lambda d: (d / "frames.jsonl").write_text('{"t": 1}\n'), "lacks"),
    ],
)
def test_damaged_recordings_are_refused(tmp_path, damage, message):
    record(ListCamera(synthetic()), tmp_path / "r")
    damage(tmp_path / "r")
    with pytest.raises(CameraError, match=message):
        hal.open_camera(f"recorded://{tmp_path / 'r'}")


def test_missing_frame_file_is_a_clear_error(tmp_path):
    record(ListCamera(synthetic()), tmp_path / "r")
    (tmp_path / "r" / "000001.png").unlink()
    cam = hal.open_camera(f"recorded://{tmp_path / 'r'}")
    cam.read()
    with pytest.raises(CameraError, match="000001.png"):
        cam.read()


def test_missing_recording_dir():
    with pytest.raises(CameraError, match="not a directory"):
        hal.open_camera("recorded:///nonexistent/armsm/rec")
    with pytest.raises(hal.UriError, match="speed"):
        hal.open_camera("recorded:///tmp?speed=fast")


def test_meta_records_size(tmp_path):
    record(ListCamera(synthetic()), tmp_path / "r", meta={"source": "test"})
    meta = json.loads((tmp_path / "r" / "meta.json").read_text())
    assert (meta["width"], meta["height"], meta["frames"], meta["source"]) == (64, 48, 5, "test")


def test_opencv_camera_over_a_video_file(tmp_path):
    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    for i in range(4):
        writer.write(np.full((48, 64, 3), 40 * i, np.uint8))
    writer.release()
    with hal.open_camera(f"opencv://{path}") as cam:
        frames = list(cam)
    assert len(frames) == 4 and frames[0].size == (64, 48)
    assert [f.index for f in frames] == [0, 1, 2, 3]
    assert abs(int(frames[3].image.mean()) - 120) < 6


def test_opencv_camera_stamps_the_exposure(tmp_path):
    """``latency=S``: a frame's timestamp is the clock at the capture minus the camera's
    exposure-to-delivery delay (what the track machine takes the joints at)."""
    from hal.clock import ManualClock

    path = tmp_path / "clip.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    for _ in range(2):
        writer.write(np.zeros((48, 64, 3), np.uint8))
    writer.release()
    from hal.camera import OpenCVCamera

    clock = ManualClock(10.0)
    with OpenCVCamera(str(path), clock=clock, latency_s=0.05) as cam:
        assert cam.read().timestamp == pytest.approx(9.95)
        clock.advance(1 / 30)
        assert cam.read().timestamp == pytest.approx(9.95 + 1 / 30)
    with hal.open_camera(f"opencv://{path}?latency=0.05") as cam:
        assert cam.latency_s == 0.05
    with pytest.raises(CameraError, match="latency"):
        hal.open_camera(f"opencv://{path}?latency=-1")


def test_opencv_camera_that_cannot_open():
    with pytest.raises(CameraError, match="cannot open"):
        hal.open_camera("opencv:///nonexistent/armsm/video.avi")


def _camera_file(path, k1):
    path.write_text(
        "image_width: 64\nimage_height: 48\ncamera_name: clip\n"
        "camera_matrix: {rows: 3, cols: 3, data: [60.0, 0, 31.5, 0, 60.0, 23.5, 0, 0, 1]}\n"
        "distortion_model: plumb_bob\n"
        f"distortion_coefficients: {{rows: 1, cols: 5, data: [{k1}, 0, 0, 0, 0]}}\n")
    return path


def test_opencv_camera_undistorts_with_a_camera_file(tmp_path):
    """``calibration=FILE`` (a ROS camera-info YAML, read by ``hal.camerainfo``): each frame is
    the raw frame undistorted with that file's intrinsics."""
    from hal.camerainfo import load_camera

    path = tmp_path / "clip.avi"
    yy, xx = np.mgrid[0:48, 0:64]
    pattern = (((xx // 8 + yy // 8) % 2) * 200 + 20).astype(np.uint8)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 30, (64, 48))
    for _ in range(2):
        writer.write(cv2.cvtColor(pattern, cv2.COLOR_GRAY2BGR))
    writer.release()
    cal = _camera_file(tmp_path / "camera.yaml", -0.4)
    with hal.open_camera(f"opencv://{path}") as cam:
        raw = cam.read().image
    with hal.open_camera(f"opencv://{path}?calibration={cal}") as cam:
        fixed = cam.read().image
    model = load_camera(cal)
    maps = cv2.initUndistortRectifyMap(model.camera_matrix, model.distortion, None,
                                       model.camera_matrix, (64, 48), cv2.CV_16SC2)
    assert np.array_equal(fixed, cv2.remap(raw, *maps, cv2.INTER_LINEAR))
    assert np.abs(fixed.astype(int) - raw.astype(int)).mean() > 5  # it did change the picture


def test_opencv_camera_with_a_bad_camera_file(tmp_path):
    """A missing or broken camera file is refused before any device is opened, with a one-line
    ``CalibrationFileError`` (a ``ValueError``, which the CLI reports) naming the file."""
    from hal.camerainfo import CalibrationFileError

    missing = tmp_path / "none.yaml"
    with pytest.raises(CalibrationFileError, match="cannot read") as err:
        hal.open_camera(f"opencv://0?calibration={missing}")
    assert isinstance(err.value, ValueError) and "\n" not in str(err.value)
    assert str(missing) in str(err.value)
    bad = _camera_file(tmp_path / "bad.yaml", "x")
    with pytest.raises(CalibrationFileError, match="distortion_coefficients"):
        hal.open_camera(f"opencv://0?calibration={bad}")
